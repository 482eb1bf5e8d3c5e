//! Robustness sweeps and tables over pairs folders: RR per rotation of the source, RR per noise
//! level, the non-overlapping pairs that must fail and how well the confidence predicts success
//! (AUROC), and the ablation rows of SGNet's Table (SPEC §12.9).

use super::{evaluate_pairs, load_pair, summarize, EvalOptions, Kind, PairResult, Progress, Summary};
use crate::registrar::Registrar;
use crate::{Error, Result};
use sgnet_model::config::ModelConfig;
use sgnet_model::geotr::GeoTransformer;
use sgnet_train::trainer::Rng;
use std::path::{Path, PathBuf};
use std::time::Instant;

/// Seed salt of the rotation draws.
pub(super) const ROTATION_STREAM: u64 = 0x5EED_0FA0_7A7E;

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
        let (confidence, status, winner, verification, transform) = match reg.register(&src, &tgt) {
            Ok(r) => (
                r.confidence,
                r.status.as_str(),
                Some(r.method.as_str()),
                Some(r.verification),
                Some(super::matrix_rows(&r.transform)),
            ),
            // refused outright (e.g. no superpoints at any scale): as good as failed
            Err(Error::Pipeline(_) | Error::Pyramid(_) | Error::Classical(_)) => (0.0, "failed", None, None, None),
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
            winner,
            verification,
            transform,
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
