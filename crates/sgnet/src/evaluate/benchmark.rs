//! The official benchmark protocols: 3DMatch / 3DLoMatch (SPEC §9.1: IR, FMR, RR by the
//! information-matrix RMSE, scene- and pair-averaged) and KITTI odometry (SPEC §9.2), with a
//! per-pair cache so that an interrupted run continues.

use super::{register_pair, summary_from, Progress, Summary};
use crate::registrar::Registrar;
use crate::{Error, Result};
use sgnet_eval::{kitti_success, rre_deg, rte_m};
use sgnet_geom::Rigid;
use sgnet_train::trainer::Rng;
use std::path::{Path, PathBuf};
use std::time::Instant;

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
