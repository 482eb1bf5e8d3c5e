//! Evaluation (SPEC §9): pairs folders scored by their gt.txt under the rule of their kind, the
//! 3DMatch/3DLoMatch and KITTI protocols (`benchmark.rs`), reconstructions against ground-truth
//! poses (`reconstruction.rs`), the rotation and noise sweeps, the
//! non-overlapping pairs and the ablation rows (`sweeps.rs`, SPEC §12.9). No printing here:
//! results come back as data, progress through [`Progress`].

mod benchmark;
mod reconstruction;
mod sweeps;

pub use benchmark::{benchmark_3dmatch, benchmark_kitti, BenchPair, BenchmarkReport};
pub use reconstruction::{score_reconstruction, EdgeTally, ReconstructionReport, ScanError};
pub use sweeps::{
    ablation, confidence_report, noise_sweep, non_overlapping_pairs, rotation_sweep, AblationRow, ConfidenceReport,
    RotationRow, ABLATION_ROWS,
};

use crate::registrar::{Registrar, RegistrationResult};
use crate::{Error, Result};
use sgnet_eval::{kitti_success, point_rmse, rre_deg, rte_m};
use sgnet_geom::Rigid;
use sgnet_train::trainer::Rng;
use std::path::{Path, PathBuf};
use std::time::Instant;

/// Progress of a long evaluation (the CLI draws a bar; the default ignores it).
pub trait Progress {
    fn start(&mut self, _len: usize, _what: &str) {}
    /// `done` items finished; `msg` names the last one.
    fn advance(&mut self, _done: usize, _msg: &str) {}
    fn finish(&mut self) {}
    /// A pair of [`evaluate_pairs`] registered: its clouds (the source as registered, rotated
    /// when asked), the result and the truth (e.g. to write its page).
    fn registered(&mut self, _name: &str, _src: &[[f32; 3]], _tgt: &[[f32; 3]], _r: &RegistrationResult, _gt: &Rigid) {}
}

impl Progress for () {}

/// What a pair shows, from its SOURCE.md ("Kind: indoor|outdoor|object").
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Kind {
    Indoor,
    Outdoor,
    Object,
}

impl Kind {
    pub fn of(dir: &Path) -> Kind {
        let text = std::fs::read_to_string(dir.join("SOURCE.md")).unwrap_or_default().to_ascii_lowercase();
        if text.contains("kind: outdoor") {
            Kind::Outdoor
        } else if text.contains("kind: object") {
            Kind::Object
        } else {
            Kind::Indoor
        }
    }
    pub fn name(self) -> &'static str {
        match self {
            Kind::Indoor => "indoor",
            Kind::Outdoor => "outdoor",
            Kind::Object => "object",
        }
    }
    /// SPEC §9: indoor RMSE < 0.2 m (point RMSE of the source under both poses: pairs folders
    /// carry no gt.info); outdoor RRE < 5° and RTE < 2 m; objects RRE < 5°.
    pub fn success(self, rre: f64, rte: f64, rmse: f64) -> bool {
        match self {
            Kind::Indoor => rmse < 0.2,
            Kind::Outdoor => rre < sgnet_eval::KITTI_RRE_DEG && rte < sgnet_eval::KITTI_RTE_M,
            Kind::Object => rre < 5.0,
        }
    }
}

/// One scored pair.
#[derive(Debug, Clone, serde::Serialize)]
pub struct PairResult {
    pub name: String,
    pub kind: &'static str,
    pub success: bool,
    pub rre_deg: f64,
    pub rte_m: f64,
    pub rmse_m: f64,
    pub time_s: f64,
    /// The registration's confidence and status, "error" when the pipeline refused the pair
    /// (None with the oracle).
    pub confidence: Option<f64>,
    pub status: Option<&'static str>,
    /// The method whose pose was kept (`auto` runs several).
    pub winner: Option<&'static str>,
    /// The shared verification behind the confidence.
    pub verification: Option<crate::Verification>,
    /// The estimated pose (row-major 4×4, source → target; of the source as registered, i.e.
    /// after `--rotate`'s turn; None when nothing was estimated).
    pub transform: Option<[[f64; 4]; 4]>,
}

/// A pose as the row-major 4×4 of the JSON output.
pub fn matrix_rows(t: &Rigid) -> [[f64; 4]; 4] {
    let m = t.to_matrix4();
    std::array::from_fn(|i| std::array::from_fn(|j| m[(i, j)]))
}

/// How pairs are perturbed: Gaussian noise σ (model units, after scaling) and a rotation of each
/// source by `rotate_deg` about a random axis through its centroid (the ground truth updated to
/// match), both from generators seeded by (seed, pair index).
#[derive(Debug, Clone, Copy, Default)]
pub struct EvalOptions {
    pub noise: f64,
    pub seed: u64,
    pub rotate_deg: f64,
}

/// A rotation by `deg` about a uniformly random axis through the centroid of `points`.
pub fn random_rotation_about_centroid(points: &[[f32; 3]], deg: f64, rng: &mut Rng) -> Rigid {
    let z = 2.0 * rng.uniform() - 1.0;
    let phi = std::f64::consts::TAU * rng.uniform();
    let r = (1.0 - z * z).max(0.0).sqrt();
    let axis = nalgebra::Vector3::new(r * phi.cos(), r * phi.sin(), z);
    let c = sgnet_geom::centroid(points);
    let rot = Rigid::from_axis_angle(axis, deg.to_radians(), nalgebra::Vector3::zeros());
    Rigid::new(rot.rotation, c - rot.rotation * c)
}

/// The source moved by `a` and the ground truth that still maps it onto the target: T·A⁻¹.
pub fn move_source(src: &[[f32; 3]], gt: &Rigid, a: &Rigid) -> (Vec<[f32; 3]>, Rigid) {
    (a.apply_all(src), gt.compose(&a.inverse()))
}

/// (ref/target, src) points.
pub type Pair = (Vec<[f32; 3]>, Vec<[f32; 3]>);

/// (ref/target, src) points of a pairs folder (ref.npy/src.npy or tgt_xyz.ply/src_xyz.ply).
pub fn load_pair(dir: &Path) -> Result<Pair> {
    let pick = |names: &[&str]| names.iter().map(|n| dir.join(n)).find(|p| p.exists());
    let r = pick(&["ref.npy", "tgt_xyz.ply"])
        .ok_or_else(|| Error::InvalidInput(format!("{}: no ref.npy or tgt_xyz.ply", dir.display())))?;
    let s = pick(&["src.npy", "src_xyz.ply"])
        .ok_or_else(|| Error::InvalidInput(format!("{}: no src.npy or src_xyz.ply", dir.display())))?;
    Ok((sgnet_io::read_point_cloud(r)?.points, sgnet_io::read_point_cloud(s)?.points))
}

/// The pairs folders (holding gt.txt) at or below each root, sorted.
pub fn pair_dirs(roots: &[PathBuf]) -> Vec<PathBuf> {
    let mut out = Vec::new();
    let mut stack: Vec<PathBuf> = roots.to_vec();
    while let Some(d) = stack.pop() {
        if d.join("gt.txt").exists() {
            out.push(d);
        } else if let Ok(rd) = std::fs::read_dir(&d) {
            stack.extend(rd.flatten().map(|e| e.path()).filter(|p| p.is_dir()));
        }
    }
    out.sort();
    out
}

/// Gaussian N(0, σ²) per coordinate (Box–Muller).
pub fn add_noise(points: &mut [[f32; 3]], sigma: f64, rng: &mut Rng) {
    if sigma <= 0.0 {
        return;
    }
    for p in points.iter_mut() {
        for v in p.iter_mut() {
            let (u1, u2) = (rng.uniform().max(1e-300), rng.uniform());
            *v += (sigma * (-2.0 * u1.ln()).sqrt() * (std::f64::consts::TAU * u2).cos()) as f32;
        }
    }
}

/// Registers one pair with noise σ added to both clouds after scaling (source first).
pub fn register_pair(
    reg: &Registrar,
    tgt: &[[f32; 3]],
    src: &[[f32; 3]],
    noise: f64,
    rng: &mut Rng,
) -> Result<RegistrationResult> {
    // no noise: nothing is drawn, and the registration is the plain one
    if noise <= 0.0 {
        return reg.register(src, tgt);
    }
    reg.register_perturbed(src, tgt, Some(&mut |c: &mut [[f32; 3]]| add_noise(c, noise, rng)))
}

/// Registers and scores each pairs folder; `reg` None = the ground truth as the prediction
/// (checks the harness). Also returns each registration's stage times.
pub fn evaluate_pairs(
    reg: Option<&Registrar>,
    dirs: &[PathBuf],
    opts: &EvalOptions,
    progress: &mut dyn Progress,
) -> Result<(Vec<PairResult>, Vec<crate::Timings>)> {
    let mut results = Vec::new();
    let mut timings = Vec::new();
    for (n, dir) in dirs.iter().enumerate() {
        let (result, t) = evaluate_pair(reg, dir, n, opts, progress)?;
        timings.extend(t);
        progress.advance(n + 1, &result.name);
        results.push(result);
    }
    Ok((results, timings))
}

/// Registers and scores one pairs folder, the `n`-th of a list (its noise and rotation draws
/// come from (seed, n)): one row of [`evaluate_pairs`], on its own so that any executor can run
/// the rows (issue 29). The stage times come back where a registration ran. `progress` is the
/// caller's, told of the registration itself ([`Progress::registered`]; the caller `advance`s it
/// per row).
pub fn evaluate_pair(
    reg: Option<&Registrar>,
    dir: &Path,
    n: usize,
    opts: &EvalOptions,
    progress: &mut dyn Progress,
) -> Result<(PairResult, Option<crate::Timings>)> {
    let name = dir.file_name().map(|n| n.to_string_lossy().into_owned()).unwrap_or_default();
    let (tgt, src) = load_pair(dir)?;
    let gt = Rigid::from_rows(&sgnet_io::read_transform(dir.join("gt.txt"))?).orthonormalized();
    let (src, gt) = if opts.rotate_deg != 0.0 {
        // its own stream, so that noise draws stay what they were without rotation
        let mut rng = sgnet_train::trainer::step_rng(opts.seed ^ sweeps::ROTATION_STREAM, n);
        move_source(&src, &gt, &random_rotation_about_centroid(&src, opts.rotate_deg, &mut rng))
    } else {
        (src, gt)
    };
    let kind = Kind::of(dir);
    let t = Instant::now();
    let mut verification = None;
    let mut timings = None;
    let (est, confidence, status, winner) = match reg {
        None => (Some(gt), None, None, None),
        Some(m) => {
            let mut rng = sgnet_train::trainer::step_rng(opts.seed, n);
            match register_pair(m, &tgt, &src, opts.noise, &mut rng) {
                Ok(r) => {
                    progress.registered(&name, &src, &tgt, &r, &gt);
                    timings = Some(r.timings.clone());
                    verification = Some(r.verification);
                    (Some(r.transform), Some(r.confidence), Some(r.status.as_str()), Some(r.method.as_str()))
                }
                // the method refused the pair (e.g. too few superpoints): a failure, not an abort
                Err(Error::Pipeline(_) | Error::Pyramid(_) | Error::Classical(_)) => {
                    (None, Some(0.0), Some("error"), None)
                }
                Err(e) => return Err(e),
            }
        }
    };
    let time_s = t.elapsed().as_secs_f64();
    let (rre, rte, rmse) = match &est {
        Some(est) => (rre_deg(est, &gt), rte_m(est, &gt), point_rmse(&src, est, &gt)),
        None => (f64::NAN, f64::NAN, f64::NAN),
    };
    debug_assert!(kind != Kind::Outdoor || est.is_none_or(|e| kitti_success(&e, &gt) == kind.success(rre, rte, rmse)));
    let result = PairResult {
        name,
        kind: kind.name(),
        success: est.is_some() && kind.success(rre, rte, rmse),
        rre_deg: rre,
        rte_m: rte,
        rmse_m: rmse,
        time_s,
        confidence,
        status,
        winner,
        verification,
        transform: est.as_ref().map(matrix_rows),
    };
    Ok((result, timings))
}

/// RR and mean RRE/RTE over successes.
#[derive(Debug, Clone, Copy, serde::Serialize)]
pub struct Summary {
    pub pairs: usize,
    pub successes: usize,
    pub registration_recall: f64,
    pub rre_deg: f64,
    pub rte_m: f64,
}

pub fn summarize(results: &[PairResult]) -> Summary {
    let outcomes: Vec<sgnet_eval::PairOutcome> = results
        .iter()
        .map(|r| sgnet_eval::PairOutcome {
            scene: r.kind.to_string(),
            success: r.success,
            rre_deg: r.rre_deg,
            rte_m: r.rte_m,
        })
        .collect();
    summary_from(&outcomes)
}

/// Pair-averaged RR and RRE/RTE over successes.
pub(crate) fn summary_from(outcomes: &[sgnet_eval::PairOutcome]) -> Summary {
    let s = sgnet_eval::pair_averaged(outcomes);
    Summary {
        pairs: outcomes.len(),
        successes: outcomes.iter().filter(|r| r.success).count(),
        // no pairs: 0 rather than the metric's NaN, so JSON stays a number
        registration_recall: if outcomes.is_empty() { 0.0 } else { s.registration_recall },
        rre_deg: s.rre_deg,
        rte_m: s.rte_m,
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::Vector3;

    #[test]
    fn a_rotated_source_keeps_its_ground_truth() {
        let src: Vec<[f32; 3]> = (0..50).map(|i| [i as f32 * 0.1, (i % 7) as f32, (i % 3) as f32 + 5.0]).collect();
        let gt = Rigid::from_axis_angle(Vector3::new(0.2, 1.0, 0.1), 0.4, Vector3::new(1.0, -2.0, 0.5));
        for deg in [0.0, 90.0, 180.0] {
            let a = random_rotation_about_centroid(&src, deg, &mut Rng(deg as u64));
            // acos is ill-conditioned at 180°: 1e-3° is the f64 limit there
            assert!((rre_deg(&a, &Rigid::identity()) - deg).abs() < 1e-3, "{deg}");
            let (moved, gt2) = move_source(&src, &gt, &a);
            // the new pose maps the moved source where the old one mapped the original
            for (p, q) in gt2.apply_all(&moved).iter().zip(gt.apply_all(&src)) {
                assert!((0..3).all(|k| (p[k] - q[k]).abs() < 1e-4), "{p:?} {q:?}");
            }
        }
    }

    #[test]
    fn added_noise_has_the_requested_sigma() {
        let mut pts = vec![[0f32; 3]; 20000];
        add_noise(&mut pts, 0.01, &mut Rng(3));
        let v: Vec<f64> = pts.iter().flat_map(|p| p.iter().map(|&x| x as f64)).collect();
        let mean = v.iter().sum::<f64>() / v.len() as f64;
        let sd = (v.iter().map(|x| (x - mean).powi(2)).sum::<f64>() / v.len() as f64).sqrt();
        assert!(mean.abs() < 3e-4 && (sd - 0.01).abs() < 3e-4, "mean {mean} sd {sd}");
        let mut zero = vec![[1f32; 3]; 10];
        add_noise(&mut zero, 0.0, &mut Rng(3));
        assert!(zero.iter().all(|p| *p == [1.0; 3]));
    }

    #[test]
    fn a_wrong_transform_fails_each_rule() {
        let src: Vec<[f32; 3]> =
            (0..100).map(|i| [(i % 10) as f32 * 0.3, (i / 10) as f32 * 0.3, (i % 7) as f32 * 0.1]).collect();
        let gt = Rigid::from_axis_angle(Vector3::z(), 0.3, Vector3::new(0.5, 0.0, 0.1));
        let off = |deg: f64, t: f64| {
            gt.compose(&Rigid::from_axis_angle(
                Vector3::new(1.0, 1.0, 0.0),
                deg.to_radians(),
                Vector3::new(t, 0.0, 0.0),
            ))
        };
        let score =
            |kind: Kind, est: &Rigid| kind.success(rre_deg(est, &gt), rte_m(est, &gt), point_rmse(&src, est, &gt));
        assert!(score(Kind::Indoor, &gt) && score(Kind::Outdoor, &gt) && score(Kind::Object, &gt));
        assert!(!score(Kind::Indoor, &off(25.0, 0.0)), "25° over a 3 m grid is far above 0.2 m RMSE");
        assert!(!score(Kind::Indoor, &off(0.0, 0.25)));
        assert!(score(Kind::Indoor, &off(0.0, 0.15)));
        assert!(!score(Kind::Outdoor, &off(6.0, 0.0)) && !score(Kind::Outdoor, &off(0.0, 2.5)));
        assert!(score(Kind::Outdoor, &off(4.0, 1.5)));
        assert!(!score(Kind::Object, &off(5.5, 0.0)) && score(Kind::Object, &off(4.5, 0.0)));
    }
}
