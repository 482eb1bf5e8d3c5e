//! Evaluation (SPEC §9): pairs folders scored by their gt.txt under the rule of their kind, the
//! 3DMatch/3DLoMatch and KITTI protocols, the ablation rows (SPEC §12.9) and noise sweeps. No
//! printing here: results come back as data, progress through [`Progress`].

use crate::registrar::{Registrar, RegistrationResult};
use crate::{Error, Result};
use sgnet_eval::{kitti_success, point_rmse, rre_deg, rte_m};
use sgnet_geom::Rigid;
use sgnet_model::config::ModelConfig;
use sgnet_model::geotr::GeoTransformer;
use sgnet_train::trainer::Rng;
use std::path::{Path, PathBuf};
use std::time::Instant;

/// Progress of a long evaluation (the CLI draws a bar; the default ignores it).
pub trait Progress {
    fn start(&mut self, _len: usize, _what: &str) {}
    /// `done` items finished; `msg` names the last one.
    fn advance(&mut self, _done: usize, _msg: &str) {}
    fn finish(&mut self) {}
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
    let n = points.len().max(1) as f64;
    let c = points
        .iter()
        .fold(nalgebra::Vector3::zeros(), |a, p| a + nalgebra::Vector3::new(p[0] as f64, p[1] as f64, p[2] as f64))
        / n;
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
    reg.register_perturbed(src, tgt, |c| add_noise(c, noise, rng))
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
        let name = dir.file_name().map(|n| n.to_string_lossy().into_owned()).unwrap_or_default();
        let (tgt, src) = load_pair(dir)?;
        let gt = Rigid::from_rows(&sgnet_io::read_transform(dir.join("gt.txt"))?).orthonormalized();
        let (src, gt) = if opts.rotate_deg != 0.0 {
            // its own stream, so that noise draws stay what they were without rotation
            let mut rng = sgnet_train::trainer::step_rng(opts.seed ^ ROTATION_STREAM, n);
            move_source(&src, &gt, &random_rotation_about_centroid(&src, opts.rotate_deg, &mut rng))
        } else {
            (src, gt)
        };
        let kind = Kind::of(dir);
        let t = Instant::now();
        let (est, confidence, status) = match reg {
            None => (Some(gt), None, None),
            Some(m) => {
                let mut rng = sgnet_train::trainer::step_rng(opts.seed, n);
                match register_pair(m, &tgt, &src, opts.noise, &mut rng) {
                    Ok(r) => {
                        timings.push(r.timings.clone());
                        (Some(r.transform), Some(r.confidence), Some(r.status.as_str()))
                    }
                    // the method refused the pair (e.g. too few superpoints): a failure, not an abort
                    Err(Error::Pipeline(_) | Error::Pyramid(_)) => (None, Some(0.0), Some("error")),
                    Err(e) => return Err(e),
                }
            }
        };
        let time_s = t.elapsed().as_secs_f64();
        let (rre, rte, rmse) = match &est {
            Some(est) => (rre_deg(est, &gt), rte_m(est, &gt), point_rmse(&src, est, &gt)),
            None => (f64::NAN, f64::NAN, f64::NAN),
        };
        debug_assert!(
            kind != Kind::Outdoor || est.is_none_or(|e| kitti_success(&e, &gt) == kind.success(rre, rte, rmse))
        );
        results.push(PairResult {
            name: name.clone(),
            kind: kind.name(),
            success: est.is_some() && kind.success(rre, rte, rmse),
            rre_deg: rre,
            rte_m: rte,
            rmse_m: rmse,
            time_s,
            confidence,
            status,
        });
        progress.advance(n + 1, &name);
    }
    Ok((results, timings))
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
fn summary_from(outcomes: &[sgnet_eval::PairOutcome]) -> Summary {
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

/// Seed salt of the rotation draws.
const ROTATION_STREAM: u64 = 0x5EED_0FA0_7A7E;

/// The pairs registered with every source rotated by each angle (degrees).
#[derive(Debug, Clone, serde::Serialize)]
pub struct RotationRow {
    pub angle_deg: f64,
    pub summary: Summary,
    pub pairs: Vec<PairResult>,
}

/// RR per rotation angle over the pairs folders.
pub fn rotation_sweep(
    reg: Option<&Registrar>,
    dirs: &[PathBuf],
    angles_deg: &[f64],
    seed: u64,
    progress: &mut dyn Progress,
) -> Result<Vec<RotationRow>> {
    if let Some(bad) = angles_deg.iter().find(|a| !a.is_finite() || **a < 0.0 || **a > 180.0) {
        return Err(Error::InvalidInput(format!("rotation {bad}: angles must lie in [0, 180] degrees")));
    }
    let mut rows = Vec::new();
    for &angle in angles_deg {
        progress.start(dirs.len(), &format!("{angle}°"));
        let (pairs, _) = evaluate_pairs(reg, dirs, &EvalOptions { noise: 0.0, seed, rotate_deg: angle }, progress)?;
        progress.finish();
        rows.push(RotationRow { angle_deg: angle, summary: summarize(&pairs), pairs });
    }
    Ok(rows)
}

/// Uniform random points in a cube of edge `edge` at `origin`: a cloud without structure.
fn random_cube(n: usize, origin: [f32; 3], edge: f32, rng: &mut Rng) -> Vec<[f32; 3]> {
    (0..n)
        .map(|_| {
            let mut p = origin;
            for v in p.iter_mut() {
                *v += edge * rng.uniform() as f32;
            }
            p
        })
        .collect()
}

/// Pairs that do not overlap, which must come back failed: each pair's source against the target
/// of the next pair of another kind (indoor / outdoor / object: different places), and two
/// disjoint cubes of random points.
#[allow(clippy::type_complexity)]
pub fn non_overlapping_pairs(reg: &Registrar, dirs: &[PathBuf], seed: u64) -> Result<Vec<PairResult>> {
    let kinds: Vec<Kind> = dirs.iter().map(|d| Kind::of(d)).collect();
    let name = |d: &PathBuf| d.file_name().map(|n| n.to_string_lossy().into_owned()).unwrap_or_default();
    // (name, source, target)
    let mut cases: Vec<(String, Vec<[f32; 3]>, Vec<[f32; 3]>)> = Vec::new();
    for i in 0..dirs.len() {
        if let Some(j) = (1..dirs.len()).map(|k| (i + k) % dirs.len()).find(|&j| kinds[j] != kinds[i]) {
            let (_, src) = load_pair(&dirs[i])?;
            let (tgt, _) = load_pair(&dirs[j])?;
            cases.push((format!("{} src vs {} tgt", name(&dirs[i]), name(&dirs[j])), src, tgt));
        }
    }
    let mut rng = Rng(seed ^ 0xC0BE);
    let a = random_cube(4000, [0.0; 3], 2.0, &mut rng);
    let b = random_cube(4000, [10.0, 0.0, 0.0], 2.0, &mut rng);
    cases.push(("two disjoint random cubes".into(), a, b));
    let mut out = Vec::new();
    for (name, src, tgt) in cases {
        let t = Instant::now();
        let (confidence, status) = match reg.register(&src, &tgt) {
            Ok(r) => (r.confidence, r.status.as_str()),
            // refused outright (e.g. no superpoints at any scale): as good as failed
            Err(Error::Pipeline(_) | Error::Pyramid(_)) => (0.0, "failed"),
            Err(e) => return Err(e),
        };
        out.push(PairResult {
            name,
            kind: "none",
            success: false,
            rre_deg: f64::NAN,
            rte_m: f64::NAN,
            rmse_m: f64::NAN,
            time_s: t.elapsed().as_secs_f64(),
            confidence: Some(confidence),
            status: Some(status),
        });
    }
    Ok(out)
}

/// How well `confidence` predicts success over a set of registrations.
#[derive(Debug, Clone, serde::Serialize)]
pub struct ConfidenceReport {
    pub registrations: usize,
    pub successes: usize,
    pub auroc: f64,
    /// Youden's threshold on these registrations and its J (TPR − FPR).
    pub best_threshold: Option<f64>,
    pub best_j: Option<f64>,
    /// The threshold behind `status: failed` and how it sorts these registrations.
    pub threshold_in_use: f64,
    pub true_positive_rate: f64,
    pub false_positive_rate: f64,
}

pub fn confidence_report(results: &[&PairResult], threshold_in_use: f64) -> ConfidenceReport {
    let rows: Vec<(f64, bool)> = results.iter().filter_map(|r| r.confidence.map(|c| (c, r.success))).collect();
    let (scores, labels): (Vec<f64>, Vec<bool>) = rows.iter().copied().unzip();
    let best = sgnet_eval::youden_threshold(&scores, &labels);
    let rate = |l: bool| {
        let n = labels.iter().filter(|&&x| x == l).count();
        rows.iter().filter(|(c, x)| *x == l && *c >= threshold_in_use).count() as f64 / n.max(1) as f64
    };
    ConfidenceReport {
        registrations: rows.len(),
        successes: labels.iter().filter(|&&l| l).count(),
        auroc: sgnet_eval::auroc(&scores, &labels),
        best_threshold: best.map(|b| b.0),
        best_j: best.map(|b| b.1),
        threshold_in_use,
        true_positive_rate: rate(true),
        false_positive_rate: rate(false),
    }
}

/// RR per Gaussian σ (model units) over the pairs folders.
pub fn noise_sweep(
    reg: Option<&Registrar>,
    dirs: &[PathBuf],
    levels: &[f64],
    seed: u64,
    progress: &mut dyn Progress,
) -> Result<Vec<(f64, Summary)>> {
    if let Some(bad) = levels.iter().find(|l| !l.is_finite() || **l < 0.0) {
        return Err(Error::InvalidInput(format!("noise level {bad}: levels must be finite and ≥ 0")));
    }
    let mut rows = Vec::new();
    for &sigma in levels {
        progress.start(dirs.len(), &format!("σ={sigma}"));
        let (results, _) = evaluate_pairs(reg, dirs, &EvalOptions { noise: sigma, seed, rotate_deg: 0.0 }, progress)?;
        progress.finish();
        rows.push((sigma, summarize(&results)));
    }
    Ok(rows)
}

/// The rows of the ablation table: (name, use_aug, use_hotr, use_hse).
pub const ABLATION_ROWS: [(&str, bool, bool, bool); 8] = [
    ("geo", false, false, false),
    ("aug", true, false, false),
    ("hotr", false, true, false),
    ("hse", false, false, true),
    ("aug_hotr", true, true, false),
    ("aug_hse", true, false, true),
    ("hotr_hse", false, true, true),
    ("sgnet", true, true, true),
];

/// One row of the ablation table: its switches, where its weights came from, its summary (None:
/// no weights for it).
#[derive(Debug, Clone, serde::Serialize)]
pub struct AblationRow {
    pub row: &'static str,
    pub aug: bool,
    pub hotr: bool,
    pub hse: bool,
    pub weights: String,
    pub summary: Option<Summary>,
}

fn row_file(dir: &Path, row: &str) -> Option<PathBuf> {
    ["bpk", "safetensors", "pth.tar"].iter().map(|e| dir.join(format!("{row}.{e}"))).find(|p| p.exists())
}

/// The switch combinations of SGNet's ablation table. A row uses `row_weights/<row>.{bpk,
/// safetensors,pth.tar}` when present, else `base` with modules switched off at inference where
/// that is possible (AUG and HOTR; HSE changes the transformer's input), else it has no weights.
/// `base` None with `oracle` scores the ground truth in every row.
pub fn ablation(
    cfg: &ModelConfig,
    base: Option<&Registrar>,
    oracle: bool,
    row_weights: Option<&Path>,
    dirs: &[PathBuf],
    opts: &EvalOptions,
    progress: &mut dyn Progress,
) -> Result<Vec<AblationRow>> {
    let mut table = Vec::new();
    for &(name, aug, hotr, hse) in &ABLATION_ROWS {
        let mut rcfg = cfg.clone();
        rcfg.sgn.use_aug = aug;
        rcfg.sgn.use_hotr = hotr;
        rcfg.sgn.use_hse = hse;
        rcfg.geotransformer.input_dim = cfg.backbone.coarse_dim() + if hse { cfg.sgn.hse.dim } else { 0 };
        let options = base.map(|b| *b.options()).unwrap_or_default();
        let device = base.map(|b| b.device().clone()).unwrap_or_else(burn::prelude::Device::flex);
        let row: Option<(String, Option<GeoTransformer>)> = if oracle {
            Some(("oracle".into(), None))
        } else if let Some(p) = row_weights.and_then(|d| row_file(d, name)) {
            Some((p.display().to_string(), Some(GeoTransformer::load(&rcfg, &p, &device)?)))
        } else {
            match base {
                Some(b) if hse == cfg.sgn.use_hse && (!aug || cfg.sgn.use_aug) && (!hotr || cfg.sgn.use_hotr) => {
                    let mut d = b.model().clone();
                    if !hotr {
                        d.hotr = None;
                        d.fusion = None;
                    }
                    Some(("the base weights, switched off at inference".into(), Some(d)))
                }
                _ => None,
            }
        };
        let Some((source, model)) = row else {
            table.push(AblationRow { row: name, aug, hotr, hse, weights: "no weights".into(), summary: None });
            continue;
        };
        let reg = match model {
            Some(m) => Some(Registrar::from_model(m, rcfg, device, options)?),
            None => None,
        };
        progress.start(dirs.len(), name);
        let (results, _) = evaluate_pairs(reg.as_ref(), dirs, opts, progress)?;
        progress.finish();
        table.push(AblationRow { row: name, aug, hotr, hse, weights: source, summary: Some(summarize(&results)) });
    }
    Ok(table)
}

/// One pair of a benchmark run (cached per pair so that an interrupted run continues).
#[derive(Debug, Clone, serde::Serialize, serde::Deserialize)]
pub struct BenchPair {
    pub name: String,
    pub scene: String,
    pub frag0: usize,
    pub frag1: usize,
    /// IR under the ground-truth pose (None: no correspondences, e.g. the oracle).
    pub inlier_ratio: Option<f64>,
    /// In the registration set (3DMatch: gt.log pair with frag1 > frag0 + 1; KITTI: all).
    pub evaluated: bool,
    pub success: bool,
    pub rmse2: f64,
    pub rre_deg: f64,
    pub rte_m: f64,
    pub time_s: f64,
}

/// A benchmark run: per-pair rows and the official summary metrics.
#[derive(Debug, Clone, serde::Serialize)]
pub struct BenchmarkReport {
    pub benchmark: String,
    pub pairs_listed: usize,
    pub pairs_on_disk: usize,
    pub registration_pairs: usize,
    /// Scene-averaged for 3DMatch/3DLoMatch, pair-averaged for KITTI (the official rules).
    pub registration_recall: f64,
    pub rre_deg: f64,
    pub rte_m: f64,
    /// Pair-averaged RR/RRE/RTE (3DMatch's second convention).
    pub pair_averaged: Summary,
    pub inlier_ratio: f64,
    pub feature_matching_recall: f64,
    pub oracle: bool,
    /// Pairs listed, on disk, skipped (what the dataset loader found).
    #[serde(skip)]
    pub dataset: String,
    #[serde(skip)]
    pub rows: Vec<BenchPair>,
}

/// Every pair of a benchmark: the cached row when `cache` holds one, else `score(i)`, written to
/// the cache at once so that an interrupted run continues where it stopped.
fn cached_rows(
    ds: &sgnet_train::datasets::Dataset,
    cache: &Path,
    what: &str,
    progress: &mut dyn Progress,
    mut score: impl FnMut(usize) -> Result<BenchPair>,
) -> Result<Vec<BenchPair>> {
    let mut rows = Vec::with_capacity(ds.pairs.len());
    progress.start(ds.pairs.len(), what);
    for (i, entry) in ds.pairs.iter().enumerate() {
        let path = cache.join(format!("{}.json", entry.name));
        let row = match std::fs::read(&path).ok().and_then(|b| serde_json::from_slice::<BenchPair>(&b).ok()) {
            Some(r) => r,
            None => {
                let r = score(i)?;
                sgnet_io::write_atomic(&path, serde_json::to_string(&r).unwrap_or_default().as_bytes())?;
                r
            }
        };
        progress.advance(i + 1, &format!("{} {}", row.name, if row.success { "ok" } else { "failed" }));
        rows.push(row);
    }
    progress.finish();
    Ok(rows)
}

fn cache_dir(cache: &Path, bench: &str, reg: Option<&Registrar>) -> Result<PathBuf> {
    let dir = cache.join(bench).join(reg.map(|r| r.config().name.as_str()).unwrap_or("oracle"));
    std::fs::create_dir_all(&dir).map_err(|source| Error::Io(sgnet_io::Error::Write { path: dir.clone(), source }))?;
    Ok(dir)
}

fn outcome(r: &BenchPair) -> sgnet_eval::PairOutcome {
    sgnet_eval::PairOutcome { scene: r.scene.clone(), success: r.success, rre_deg: r.rre_deg, rte_m: r.rte_m }
}

/// Pair-averaged RR and RRE/RTE over successes of benchmark rows.
fn summary_of(rows: &[BenchPair]) -> Summary {
    summary_from(&rows.iter().map(outcome).collect::<Vec<_>>())
}

fn mean(v: &[f64]) -> f64 {
    if v.is_empty() {
        f64::NAN
    } else {
        v.iter().sum::<f64>() / v.len() as f64
    }
}

/// IR and FMR averaged per scene, then over scenes.
fn ir_fmr(rows: &[BenchPair]) -> (f64, f64) {
    let irs: Vec<(&String, f64)> = rows.iter().filter_map(|r| r.inlier_ratio.map(|x| (&r.scene, x))).collect();
    let scenes: std::collections::BTreeSet<&String> = irs.iter().map(|x| x.0).collect();
    let per_scene = |f: &dyn Fn(f64) -> f64| {
        mean(
            &scenes
                .iter()
                .map(|s| mean(&irs.iter().filter(|x| x.0 == *s).map(|x| f(x.1)).collect::<Vec<_>>()))
                .collect::<Vec<_>>(),
        )
    };
    (per_scene(&|x| x), per_scene(&|x| (x >= sgnet_eval::THREEDMATCH_FMR_THRESHOLD) as u8 as f64))
}

/// SPEC §9.1 (3DMatch / 3DLoMatch under `root` in GeoTransformer's layout): IR/FMR on the pkl pose
/// for every pair on disk; RR by the information-matrix RMSE on the non-consecutive gt.log pairs;
/// RRE/RTE over successes; scene- and pair-averaged. `reg` None = the oracle.
pub fn benchmark_3dmatch(
    reg: Option<&Registrar>,
    root: &Path,
    bench: &str,
    cache: &Path,
    progress: &mut dyn Progress,
) -> Result<BenchmarkReport> {
    use sgnet_io::metadata::{read_gt_info, read_gt_log, InfoEntry, LogEntry};
    let ds = sgnet_train::datasets::threedmatch(root, bench)?;
    let cache = cache_dir(cache, bench, reg)?;
    let bench_dir = root.join("metadata/benchmarks").join(bench);
    let mut gt_cache: std::collections::HashMap<String, (Vec<LogEntry>, Vec<InfoEntry>)> = Default::default();
    let rows = cached_rows(&ds, &cache, bench, progress, |i| {
        let entry = &ds.pairs[i];
        let scene = entry.scene.clone();
        if !gt_cache.contains_key(&scene) {
            let d = bench_dir.join(&scene);
            gt_cache.insert(scene.clone(), (read_gt_log(d.join("gt.log"))?, read_gt_info(d.join("gt.info"))?));
        }
        let (log, info) = &gt_cache[&scene];
        let (f0, f1) = {
            let mut it = entry.name.rsplitn(3, '_');
            let f1: usize = it.next().and_then(|x| x.parse().ok()).unwrap_or(0);
            let f0: usize = it.next().and_then(|x| x.parse().ok()).unwrap_or(0);
            (f0, f1)
        };
        let log_entry = log.iter().position(|l| l.ref_id == f0 && l.src_id == f1);
        let sample = ds.load(i)?;
        let t = Instant::now();
        let (est, ir) = match reg {
            None => (log_entry.map(|k| Rigid::from_rows(&log[k].transform)).unwrap_or(sample.transform), None),
            Some(m) => {
                let r = register_pair(m, &sample.ref_points, &sample.src_points, 0.0, &mut Rng(0))?;
                let ir = sgnet_eval::inlier_ratio(
                    &r.tgt_corr_points,
                    &r.src_corr_points,
                    &sample.transform,
                    sgnet_eval::THREEDMATCH_INLIER_RADIUS,
                );
                (r.transform, ir)
            }
        };
        let time_s = t.elapsed().as_secs_f64();
        let evaluated = log_entry.is_some() && f1 > f0 + 1;
        let (mut success, mut rmse2, mut rre, mut rte) = (false, f64::NAN, f64::NAN, f64::NAN);
        if let (true, Some(k)) = (evaluated, log_entry) {
            let gt = Rigid::from_rows(&log[k].transform);
            rmse2 = sgnet_eval::information_rmse2(&est, &gt, &info[k].information);
            success = rmse2 < sgnet_eval::THREEDMATCH_RMSE_THRESHOLD.powi(2);
            rre = rre_deg(&est, &gt.orthonormalized());
            rte = rte_m(&est, &gt);
        }
        Ok(BenchPair {
            name: entry.name.clone(),
            scene,
            frag0: f0,
            frag1: f1,
            inlier_ratio: ir,
            evaluated,
            success,
            rmse2,
            rre_deg: rre,
            rte_m: rte,
            time_s,
        })
    })?;
    let reg_rows: Vec<BenchPair> = rows.iter().filter(|r| r.evaluated).cloned().collect();
    let scene_avg = sgnet_eval::scene_averaged(&reg_rows.iter().map(outcome).collect::<Vec<_>>());
    let (ir, fmr) = ir_fmr(&rows);
    Ok(BenchmarkReport {
        benchmark: bench.to_string(),
        pairs_listed: ds.listed,
        pairs_on_disk: ds.pairs.len(),
        registration_pairs: reg_rows.len(),
        registration_recall: scene_avg.registration_recall,
        rre_deg: scene_avg.rre_deg,
        rte_m: scene_avg.rte_m,
        pair_averaged: summary_of(&reg_rows),
        inlier_ratio: ir,
        feature_matching_recall: fmr,
        oracle: reg.is_none(),
        dataset: ds.summary(bench),
        rows,
    })
}

/// SPEC §9.2 (KITTI odometry test split under `root`): success iff RRE < 5° and RTE < 2 m; RR
/// over all listed test pairs on disk (pair-averaged); RRE/RTE over successes; IR/FMR at 1 m.
pub fn benchmark_kitti(
    reg: Option<&Registrar>,
    root: &Path,
    cache: &Path,
    progress: &mut dyn Progress,
) -> Result<BenchmarkReport> {
    let ds = sgnet_train::datasets::kitti(root, "test")?;
    let cache = cache_dir(cache, "KITTI", reg)?;
    let rows = cached_rows(&ds, &cache, "KITTI", progress, |i| {
        let entry = &ds.pairs[i];
        let sample = ds.load(i)?;
        let t = Instant::now();
        let (est, ir) = match reg {
            None => (sample.transform, None),
            Some(m) => {
                let r = register_pair(m, &sample.ref_points, &sample.src_points, 0.0, &mut Rng(0))?;
                (r.transform, sgnet_eval::inlier_ratio(&r.tgt_corr_points, &r.src_corr_points, &sample.transform, 1.0))
            }
        };
        let (rre, rte) = (rre_deg(&est, &sample.transform), rte_m(&est, &sample.transform));
        Ok(BenchPair {
            name: entry.name.clone(),
            scene: entry.scene.clone(),
            frag0: 0,
            frag1: 0,
            inlier_ratio: ir,
            evaluated: true,
            success: kitti_success(&est, &sample.transform),
            rmse2: f64::NAN,
            rre_deg: rre,
            rte_m: rte,
            time_s: t.elapsed().as_secs_f64(),
        })
    })?;
    let s = summary_of(&rows);
    // FMR's 5% rule is 3DMatch's; KITTI reports IR only
    let (ir, _) = ir_fmr(&rows);
    Ok(BenchmarkReport {
        benchmark: "KITTI".into(),
        pairs_listed: ds.listed,
        pairs_on_disk: ds.pairs.len(),
        registration_pairs: rows.len(),
        registration_recall: s.registration_recall,
        rre_deg: s.rre_deg,
        rte_m: s.rte_m,
        pair_averaged: s,
        inlier_ratio: ir,
        feature_matching_recall: f64::NAN,
        oracle: reg.is_none(),
        dataset: ds.summary("KITTI"),
        rows,
    })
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
