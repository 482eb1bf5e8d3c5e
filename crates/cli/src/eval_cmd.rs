//! `sgnet eval --pairs DIR...`: register pairs folders and score them against their gt.txt
//! (SPEC §9 rules by kind; per-pair table and summary; JSON/CSV/Markdown).

use crate::CliError;
use sgnet_eval::{kitti_success, point_rmse, rre_deg, rte_m};
use sgnet_geom::Rigid;
use sgnet_model::config::ModelConfig;
use sgnet_model::geotr::GeoTransformer;
use std::path::{Path, PathBuf};
use std::time::Instant;

#[derive(clap::Args)]
pub struct EvalArgs {
    /// Pairs folders (src_xyz.ply/tgt_xyz.ply or src.npy/ref.npy, and gt.txt).
    #[arg(long, num_args = 1.., required_unless_present = "benchmark")]
    pub pairs: Vec<PathBuf>,
    /// A benchmark in its official layout under --data: 3DMatch, 3DLoMatch (SPEC §9.1) or KITTI
    /// (odometry test split, SPEC §9.2).
    #[arg(long, value_parser = ["3DMatch", "3DLoMatch", "KITTI"], requires = "data")]
    pub benchmark: Option<String>,
    /// Dataset root (metadata/ and data/ as GeoTransformer expects).
    #[arg(long)]
    pub data: Option<PathBuf>,
    /// Per-pair results are kept here so an interrupted run continues.
    #[arg(long, default_value = "runs/eval-cache")]
    pub cache: PathBuf,
    #[arg(long)]
    pub weights: Option<PathBuf>,
    #[arg(long, default_value = "3dmatch")]
    pub config: String,
    /// Use the ground truth as the prediction (checks the harness: RR must be 100%).
    #[arg(long)]
    pub oracle: bool,
    #[arg(long)]
    pub json: bool,
    #[arg(long)]
    pub csv: Option<PathBuf>,
    #[arg(long)]
    pub markdown: Option<PathBuf>,
    #[arg(long, default_value = "auto")]
    pub scale: String,
    /// Run the switch combinations of the paper's ablation table (AUG/HOTR/HSE, SPEC §12.9): a row
    /// uses `--ablation-weights DIR/<row>.{bpk,safetensors,pth.tar}` when present, else the
    /// --weights checkpoint with modules switched off at inference where that is possible.
    #[arg(long, requires = "pairs")]
    pub ablation: bool,
    #[arg(long)]
    pub ablation_weights: Option<PathBuf>,
    /// Noise robustness: comma-separated Gaussian σ levels (model units, metres for the built-in
    /// configs) added to both clouds; RR per level, plotted to --plot.
    #[arg(long, value_delimiter = ',', num_args = 1..)]
    pub noise: Option<Vec<f64>>,
    /// PNG of RR against noise level (with --noise).
    #[arg(long, default_value = "noise.png")]
    pub plot: PathBuf,
    /// Seed of the noise.
    #[arg(long, default_value_t = 7351)]
    pub seed: u64,
    /// `icp`: point-to-plane ICP after LGR, as `register --refine icp`.
    #[arg(long, value_parser = ["none", "icp"], default_value = "none")]
    pub refine: String,
}

/// What a pair shows, from its SOURCE.md ("Kind: indoor|outdoor|object").
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Kind {
    Indoor,
    Outdoor,
    Object,
}

impl Kind {
    fn of(dir: &Path) -> Kind {
        let text = std::fs::read_to_string(dir.join("SOURCE.md")).unwrap_or_default().to_ascii_lowercase();
        if text.contains("kind: outdoor") {
            Kind::Outdoor
        } else if text.contains("kind: object") {
            Kind::Object
        } else {
            Kind::Indoor
        }
    }
    fn name(self) -> &'static str {
        match self {
            Kind::Indoor => "indoor",
            Kind::Outdoor => "outdoor",
            Kind::Object => "object",
        }
    }
    /// SPEC §9: indoor RMSE < 0.2 m (point RMSE of the source under both poses: pairs folders
    /// carry no gt.info); outdoor RRE < 5° and RTE < 2 m; objects RRE < 5°.
    fn success(self, rre: f64, rte: f64, rmse: f64) -> bool {
        match self {
            Kind::Indoor => rmse < 0.2,
            Kind::Outdoor => rre < sgnet_eval::KITTI_RRE_DEG && rte < sgnet_eval::KITTI_RTE_M,
            Kind::Object => rre < 5.0,
        }
    }
}

#[derive(Debug, Clone, serde::Serialize)]
pub struct PairResult {
    pub name: String,
    pub kind: &'static str,
    pub success: bool,
    pub rre_deg: f64,
    pub rte_m: f64,
    pub rmse_m: f64,
    pub time_s: f64,
}

/// The model to evaluate, or none with --oracle.
fn load_model(
    a: &EvalArgs,
    cfg: &ModelConfig,
    device: &burn::prelude::Device,
) -> Result<Option<GeoTransformer>, CliError> {
    if a.oracle {
        return Ok(None);
    }
    let w = a
        .weights
        .as_ref()
        .ok_or_else(|| CliError::Usage("--weights is required (or --oracle to check the harness)".into()))?;
    Ok(Some(GeoTransformer::load(cfg, w, device)?))
}

fn parse_scale(a: &EvalArgs) -> Result<Option<f64>, CliError> {
    match a.scale.as_str() {
        "auto" => Ok(None),
        s => s.parse().map(Some).map_err(|_| CliError::Usage(format!("--scale {s:?}: expected auto or a number"))),
    }
}

/// How the pairs are fed to the model: scale (None: auto) and Gaussian noise σ (model units, after
/// scaling) drawn from a seeded generator.
#[derive(Debug, Clone, Copy)]
pub struct EvalOptions {
    pub scale: Option<f64>,
    pub noise: f64,
    pub seed: u64,
    /// Point-to-plane ICP after LGR (`--refine icp`).
    pub refine: bool,
}

/// Registers and scores each pairs folder; `model` None = the ground truth as the prediction.
pub fn evaluate_pairs(
    model: Option<&GeoTransformer>,
    cfg: &ModelConfig,
    dirs: &[PathBuf],
    opts: &EvalOptions,
    device: &burn::prelude::Device,
    bar: &indicatif::ProgressBar,
) -> Result<(Vec<PairResult>, Vec<sgnet::Timings>), CliError> {
    let mut results = Vec::new();
    let mut timings: Vec<sgnet::Timings> = Vec::new();
    for (n, dir) in dirs.iter().enumerate() {
        let name = dir.file_name().map(|n| n.to_string_lossy().into_owned()).unwrap_or_default();
        bar.set_message(name.clone());
        let (tgt, src) = crate::bench::load_pair(dir)?;
        let gt = Rigid::from_rows(&sgnet_io::read_transform(dir.join("gt.txt"))?).orthonormalized();
        let kind = Kind::of(dir);
        let t = Instant::now();
        let est = match model {
            None => gt,
            Some(m) => {
                let mut rng = sgnet_train::trainer::step_rng(opts.seed, n);
                let r = register_pair(m, cfg, &tgt, &src, opts, &mut rng, device)?;
                timings.push(r.timings.clone());
                r.transform
            }
        };
        let time_s = t.elapsed().as_secs_f64();
        let (rre, rte, rmse) = (rre_deg(&est, &gt), rte_m(&est, &gt), point_rmse(&src, &est, &gt));
        debug_assert!(kind != Kind::Outdoor || kitti_success(&est, &gt) == kind.success(rre, rte, rmse));
        results.push(PairResult {
            name,
            kind: kind.name(),
            success: kind.success(rre, rte, rmse),
            rre_deg: rre,
            rte_m: rte,
            rmse_m: rmse,
            time_s,
        });
        bar.inc(1);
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
    let s = sgnet_eval::pair_averaged(&outcomes);
    Summary {
        pairs: results.len(),
        successes: results.iter().filter(|r| r.success).count(),
        // no pairs: 0 rather than the metric's NaN, so JSON stays a number
        registration_recall: if results.is_empty() { 0.0 } else { s.registration_recall },
        rre_deg: s.rre_deg,
        rte_m: s.rte_m,
    }
}

/// A progress bar on stderr (hidden when stderr is not a terminal, e.g. under CI or --json pipes).
pub fn progress(len: usize, what: &str) -> indicatif::ProgressBar {
    let bar = indicatif::ProgressBar::new(len as u64);
    let style =
        indicatif::ProgressStyle::with_template("{prefix} [{bar:30}] {pos}/{len} {elapsed_precise} eta {eta} {msg}")
            .unwrap_or_else(|_| indicatif::ProgressStyle::default_bar())
            .progress_chars("=> ");
    bar.set_style(style);
    bar.set_prefix(what.to_string());
    bar
}

pub fn run(a: EvalArgs) -> Result<(), CliError> {
    if a.benchmark.is_some() {
        return run_benchmark(a);
    }
    let cfg = ModelConfig::load(&a.config)?;
    let device = burn::prelude::Device::flex();
    let model = load_model(&a, &cfg, &device)?;
    let opts = EvalOptions { scale: parse_scale(&a)?, noise: 0.0, seed: a.seed, refine: a.refine == "icp" };
    if a.ablation {
        return crate::ablation::run(&a, &cfg, model, &opts, &device);
    }
    if let Some(levels) = &a.noise {
        return crate::ablation::noise(&a, &cfg, model.as_ref(), levels, &opts, &device);
    }
    let bar = progress(a.pairs.len(), "eval");
    let (results, timings) = evaluate_pairs(model.as_ref(), &cfg, &a.pairs, &opts, &device, &bar)?;
    bar.finish_and_clear();
    let sm = summarize(&results);
    let rr = sm.registration_recall;
    // the paper's runtime table: mean seconds per component over the evaluated pairs
    let mean_t = |f: fn(&sgnet::Timings) -> f64| timings.iter().map(f).sum::<f64>() / timings.len().max(1) as f64;
    let runtime = [
        ("preprocess", mean_t(|t| t.preprocess)),
        ("backbone", mean_t(|t| t.network.backbone)),
        ("AUG", mean_t(|t| t.network.aug)),
        ("HSE", mean_t(|t| t.network.hse)),
        ("attention", mean_t(|t| t.network.geometric_embedding + t.network.attention)),
        ("HOTR", mean_t(|t| t.network.hotr)),
        ("decoder", mean_t(|t| t.network.decoder)),
        ("sinkhorn", mean_t(|t| t.network.sinkhorn)),
        ("lgr", mean_t(|t| t.lgr)),
        ("total", mean_t(|t| t.total)),
    ];
    let runtime_json: serde_json::Map<String, serde_json::Value> =
        runtime.iter().map(|(k, v)| (k.to_string(), serde_json::json!(v))).collect();
    let summary = serde_json::json!({
        "runtime_s": runtime_json,
        "pairs": results.len(),
        "registration_recall": rr,
        "rre_deg": sm.rre_deg,
        "rte_m": sm.rte_m,
        "mean_time_s": results.iter().map(|r| r.time_s).sum::<f64>() / results.len().max(1) as f64,
        "oracle": a.oracle,
    });
    let header = "| pair | kind | success | RRE (°) | RTE (m) | RMSE (m) | time (s) |\n|---|---|---|---|---|---|---|\n";
    let md_rows: String = results
        .iter()
        .map(|r| {
            format!(
                "| {} | {} | {} | {:.3} | {:.3} | {:.3} | {:.2} |\n",
                r.name,
                r.kind,
                if r.success { "yes" } else { "no" },
                r.rre_deg,
                r.rte_m,
                r.rmse_m,
                r.time_s
            )
        })
        .collect();
    let md = format!(
        "{header}{md_rows}\nRR {:.1}% over {} pairs; mean RRE {:.3}°, RTE {:.3} m over successes\n",
        100.0 * rr,
        results.len(),
        sm.rre_deg,
        sm.rte_m
    );
    if let Some(p) = &a.markdown {
        sgnet_io::write_atomic(p, md.as_bytes())?;
    }
    if let Some(p) = &a.csv {
        let mut csv = String::from("name,kind,success,rre_deg,rte_m,rmse_m,time_s\n");
        for r in &results {
            csv +=
                &format!("{},{},{},{},{},{},{}\n", r.name, r.kind, r.success, r.rre_deg, r.rte_m, r.rmse_m, r.time_s);
        }
        sgnet_io::write_atomic(p, csv.as_bytes())?;
    }
    if a.json {
        println!("{}", serde_json::json!({ "summary": summary, "pairs": results }));
    } else {
        println!(
            "{:<32} {:<8} {:<8} {:>9} {:>9} {:>9} {:>8}",
            "pair", "kind", "success", "RRE(°)", "RTE(m)", "RMSE(m)", "time(s)"
        );
        for r in &results {
            println!(
                "{:<32} {:<8} {:<8} {:>9.3} {:>9.3} {:>9.3} {:>8.2}",
                r.name,
                r.kind,
                if r.success { "yes" } else { "no" },
                r.rre_deg,
                r.rte_m,
                r.rmse_m,
                r.time_s
            );
        }
        println!(
            "registration recall {:.1}% ({}/{}), mean RRE {:.3}°, RTE {:.3} m over successes",
            100.0 * rr,
            sm.successes,
            results.len(),
            sm.rre_deg,
            sm.rte_m
        );
        if !timings.is_empty() {
            let parts: Vec<String> = runtime.iter().map(|(k, v)| format!("{k} {:.0} ms", v * 1e3)).collect();
            println!("runtime (mean over {} pairs): {}", timings.len(), parts.join(", "));
        }
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::Vector3;

    #[test]
    fn added_noise_has_the_requested_sigma() {
        let mut pts = vec![[0f32; 3]; 20000];
        add_noise(&mut pts, 0.01, &mut sgnet_train::trainer::Rng(3));
        let v: Vec<f64> = pts.iter().flat_map(|p| p.iter().map(|&x| x as f64)).collect();
        let mean = v.iter().sum::<f64>() / v.len() as f64;
        let sd = (v.iter().map(|x| (x - mean).powi(2)).sum::<f64>() / v.len() as f64).sqrt();
        assert!(mean.abs() < 3e-4 && (sd - 0.01).abs() < 3e-4, "mean {mean} sd {sd}");
        let mut zero = vec![[1f32; 3]; 10];
        add_noise(&mut zero, 0.0, &mut sgnet_train::trainer::Rng(3));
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

/// Registration of one pair by the model (scale-aware), with its dense correspondences.
/// Gaussian N(0, σ²) per coordinate (Box–Muller).
pub fn add_noise(points: &mut [[f32; 3]], sigma: f64, rng: &mut sgnet_train::trainer::Rng) {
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

pub fn register_pair(
    m: &GeoTransformer,
    cfg: &ModelConfig,
    tgt: &[[f32; 3]],
    src: &[[f32; 3]],
    opts: &EvalOptions,
    rng: &mut sgnet_train::trainer::Rng,
    device: &burn::prelude::Device,
) -> Result<sgnet::Registration, CliError> {
    let scale = opts.scale.unwrap_or_else(|| sgnet::pipeline::choose_scale(tgt, src, cfg));
    let v0 = cfg.backbone.init_voxel_size;
    let (mut s_sc, mut t_sc) = (sgnet::pipeline::scale_points(src, scale), sgnet::pipeline::scale_points(tgt, scale));
    add_noise(&mut s_sc, opts.noise, rng);
    add_noise(&mut t_sc, opts.noise, rng);
    let s_in = sgnet::prepare_cloud(&s_sc, v0);
    let t_in = sgnet::prepare_cloud(&t_sc, v0);
    let mut r = sgnet::register(m, cfg, &t_in, &s_in, device)?;
    r.transform.translation /= scale;
    if opts.refine {
        // on the noisy clouds in the caller's units, as a user's refinement would see them
        let inv = 1.0 / scale;
        let (s_u, t_u) = (sgnet::pipeline::scale_points(&s_sc, inv), sgnet::pipeline::scale_points(&t_sc, inv));
        if let Err(e) = sgnet::pipeline::refine_icp(&mut r, &s_u, &t_u, v0, scale) {
            eprintln!("warning: ICP refinement skipped: {e}");
        }
    }
    let inv = 1.0 / scale as f32;
    for p in r.ref_corr_points.iter_mut().chain(r.src_corr_points.iter_mut()) {
        for v in p.iter_mut() {
            *v *= inv;
        }
    }
    Ok(r)
}

/// A benchmark pair through the pipeline (no noise).
fn register_sample(
    m: &GeoTransformer,
    cfg: &ModelConfig,
    sample: &sgnet_train::trainer::Sample,
    a: &EvalArgs,
    device: &burn::prelude::Device,
) -> Result<sgnet::Registration, CliError> {
    let opts = EvalOptions { scale: parse_scale(a)?, noise: 0.0, seed: a.seed, refine: a.refine == "icp" };
    register_pair(m, cfg, &sample.ref_points, &sample.src_points, &opts, &mut sgnet_train::trainer::Rng(0), device)
}

#[derive(Debug, Clone, serde::Serialize, serde::Deserialize)]
pub struct BenchPair {
    name: String,
    scene: String,
    frag0: usize,
    frag1: usize,
    /// IR at 10 cm under the pkl pose (None: no correspondences, e.g. --oracle).
    inlier_ratio: Option<f64>,
    /// In the registration set (gt.log pair with frag1 > frag0 + 1).
    evaluated: bool,
    success: bool,
    rmse2: f64,
    rre_deg: f64,
    rte_m: f64,
    time_s: f64,
}

/// SPEC §9.1: IR/FMR on the pkl pose for every pair on disk; RR by the information-matrix RMSE
/// on the non-consecutive gt.log pairs; RRE/RTE over successes; scene- and pair-averaged.
fn run_benchmark(a: EvalArgs) -> Result<(), CliError> {
    use sgnet_io::metadata::{read_gt_info, read_gt_log};
    let bench = a.benchmark.clone().unwrap_or_default();
    if bench == "KITTI" {
        return run_kitti(a);
    }
    let root = a.data.clone().unwrap_or_default();
    let cfg = ModelConfig::load(&a.config)?;
    let ds = sgnet_train::datasets::threedmatch(&root, &bench)?;
    eprintln!("{}", ds.summary(&bench));
    let device = burn::prelude::Device::flex();
    let model = load_model(&a, &cfg, &device)?;
    let cache = a.cache.join(&bench).join(if a.oracle { "oracle" } else { cfg.name.as_str() });
    std::fs::create_dir_all(&cache).map_err(|e| CliError::Usage(format!("{}: {e}", cache.display())))?;
    let bench_dir = root.join("metadata/benchmarks").join(&bench);
    let mut gt_cache: std::collections::HashMap<
        String,
        (Vec<sgnet_io::metadata::LogEntry>, Vec<sgnet_io::metadata::InfoEntry>),
    > = Default::default();
    let mut rows = Vec::new();
    let bar = progress(ds.pairs.len(), &bench);
    for (i, entry) in ds.pairs.iter().enumerate() {
        let cached = cache.join(format!("{}.json", entry.name));
        if let Some(r) = std::fs::read(&cached).ok().and_then(|b| serde_json::from_slice::<BenchPair>(&b).ok()) {
            rows.push(r);
            bar.inc(1);
            continue;
        }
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
        let sample = ds.load(i).map_err(|e| CliError::Usage(e.to_string()))?;
        let t = Instant::now();
        let (est, ir) = match &model {
            None => (log_entry.map(|k| Rigid::from_rows(&log[k].transform)).unwrap_or(sample.transform), None),
            Some(m) => {
                let r = register_sample(m, &cfg, &sample, &a, &device)?;
                let ir = sgnet_eval::inlier_ratio(
                    &r.ref_corr_points,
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
        let row = BenchPair {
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
        };
        sgnet_io::write_atomic(&cached, serde_json::to_string(&row).unwrap_or_default().as_bytes())?;
        bar.set_position(i as u64 + 1);
        bar.set_message(format!("{} {}", row.name, if row.success { "ok" } else { "failed" }));
        rows.push(row);
    }
    // aggregation
    let outcome = |r: &BenchPair| sgnet_eval::PairOutcome {
        scene: r.scene.clone(),
        success: r.success,
        rre_deg: r.rre_deg,
        rte_m: r.rte_m,
    };
    let reg: Vec<sgnet_eval::PairOutcome> = rows.iter().filter(|r| r.evaluated).map(outcome).collect();
    let scene_avg = sgnet_eval::scene_averaged(&reg);
    let pair_avg = sgnet_eval::pair_averaged(&reg);
    let irs: Vec<(String, f64)> = rows.iter().filter_map(|r| r.inlier_ratio.map(|x| (r.scene.clone(), x))).collect();
    let mean = |v: &[f64]| if v.is_empty() { f64::NAN } else { v.iter().sum::<f64>() / v.len() as f64 };
    let scenes: std::collections::BTreeSet<&String> = irs.iter().map(|x| &x.0).collect();
    let per_scene = |f: &dyn Fn(f64) -> f64| {
        mean(
            &scenes
                .iter()
                .map(|s| mean(&irs.iter().filter(|x| &x.0 == *s).map(|x| f(x.1)).collect::<Vec<_>>()))
                .collect::<Vec<_>>(),
        )
    };
    let ir = per_scene(&|x| x);
    let fmr = per_scene(&|x| (x >= sgnet_eval::THREEDMATCH_FMR_THRESHOLD) as u8 as f64);
    let summary = serde_json::json!({
        "benchmark": bench,
        "pairs_listed": ds.listed, "pairs_on_disk": ds.pairs.len(), "registration_pairs": reg.len(),
        "registration_recall": scene_avg.registration_recall, "rre_deg": scene_avg.rre_deg, "rte_m": scene_avg.rte_m,
        "inlier_ratio": ir, "feature_matching_recall": fmr,
        "pair_averaged": { "registration_recall": pair_avg.registration_recall, "rre_deg": pair_avg.rre_deg, "rte_m": pair_avg.rte_m },
        "oracle": a.oracle,
    });
    bar.finish_and_clear();
    let table = bench_tables(&rows);
    write_tables(&a, &table, &rows)?;
    if a.json {
        let pairs: Vec<serde_json::Value> = rows
            .iter()
            .map(|r| serde_json::json!({ "name": r.name, "success": r.success, "evaluated": r.evaluated, "rre_deg": r.rre_deg, "rte_m": r.rte_m, "rmse_m": r.rmse2.sqrt(), "inlier_ratio": r.inlier_ratio, "time_s": r.time_s }))
            .collect();
        println!("{}", serde_json::json!({ "summary": summary, "pairs": pairs }));
    } else {
        print!("{}", table.terminal);
        println!("{bench}: {} pairs on disk of {}, {} in the registration set", ds.pairs.len(), ds.listed, reg.len());
        println!(
            "  RR (scene-averaged) {:.1}%   (pair-averaged {:.1}%)",
            100.0 * scene_avg.registration_recall,
            100.0 * pair_avg.registration_recall
        );
        println!("  RRE {:.3}°  RTE {:.3} m (successes)", scene_avg.rre_deg, scene_avg.rte_m);
        println!("  IR {:.1}%  FMR {:.1}%", 100.0 * ir, 100.0 * fmr);
    }
    Ok(())
}

/// Per-scene rows of a benchmark run, as terminal text and Markdown.
struct BenchTables {
    terminal: String,
    markdown: String,
}

fn bench_tables(rows: &[BenchPair]) -> BenchTables {
    let scenes: std::collections::BTreeSet<&String> = rows.iter().map(|r| &r.scene).collect();
    let mut terminal = format!(
        "{:<40} {:>6} {:>7} {:>8} {:>8} {:>7} {:>7}\n",
        "scene", "pairs", "RR(%)", "RRE(°)", "RTE(m)", "IR(%)", "FMR(%)"
    );
    let mut markdown = String::from(
        "| scene | pairs | RR (%) | RRE (°) | RTE (m) | IR (%) | FMR (%) |\n|---|---|---|---|---|---|---|\n",
    );
    let mean = |v: &[f64]| if v.is_empty() { f64::NAN } else { v.iter().sum::<f64>() / v.len() as f64 };
    for sc in scenes {
        let in_scene: Vec<&BenchPair> = rows.iter().filter(|r| &r.scene == sc).collect();
        let reg: Vec<&&BenchPair> = in_scene.iter().filter(|r| r.evaluated).collect();
        let ok: Vec<&&&BenchPair> = reg.iter().filter(|r| r.success).collect();
        let rr = 100.0 * ok.len() as f64 / reg.len().max(1) as f64;
        let rre = mean(&ok.iter().map(|r| r.rre_deg).collect::<Vec<_>>());
        let rte = mean(&ok.iter().map(|r| r.rte_m).collect::<Vec<_>>());
        let irs: Vec<f64> = in_scene.iter().filter_map(|r| r.inlier_ratio).collect();
        let ir = 100.0 * mean(&irs);
        let fmr = 100.0
            * mean(&irs.iter().map(|&x| (x >= sgnet_eval::THREEDMATCH_FMR_THRESHOLD) as u8 as f64).collect::<Vec<_>>());
        terminal += &format!("{:<40} {:>6} {rr:>7.1} {rre:>8.3} {rte:>8.3} {ir:>7.1} {fmr:>7.1}\n", sc, in_scene.len());
        markdown += &format!("| {sc} | {} | {rr:.1} | {rre:.3} | {rte:.3} | {ir:.1} | {fmr:.1} |\n", in_scene.len());
    }
    BenchTables { terminal, markdown }
}

/// --markdown (per-scene table) and --csv (per pair) of a benchmark run.
fn write_tables(a: &EvalArgs, t: &BenchTables, rows: &[BenchPair]) -> Result<(), CliError> {
    if let Some(p) = &a.markdown {
        sgnet_io::write_atomic(p, t.markdown.as_bytes())?;
    }
    if let Some(p) = &a.csv {
        let mut csv = String::from("name,scene,evaluated,success,rre_deg,rte_m,rmse_m,inlier_ratio,time_s\n");
        for r in rows {
            csv += &format!(
                "{},{},{},{},{},{},{},{},{}\n",
                r.name,
                r.scene,
                r.evaluated,
                r.success,
                r.rre_deg,
                r.rte_m,
                r.rmse2.sqrt(),
                r.inlier_ratio.map(|x| x.to_string()).unwrap_or_default(),
                r.time_s
            );
        }
        sgnet_io::write_atomic(p, csv.as_bytes())?;
    }
    Ok(())
}

/// SPEC §9.2: success iff RRE < 5° and RTE < 2 m; RR over all listed test pairs on disk
/// (pair-averaged); RRE/RTE over successes; IR/FMR at a 1 m radius.
fn run_kitti(a: EvalArgs) -> Result<(), CliError> {
    let root = a.data.clone().unwrap_or_default();
    let cfg = ModelConfig::load(&a.config)?;
    let ds = sgnet_train::datasets::kitti(&root, "test")?;
    eprintln!("{}", ds.summary("KITTI"));
    let device = burn::prelude::Device::flex();
    let model = load_model(&a, &cfg, &device)?;
    let cache = a.cache.join("KITTI").join(if a.oracle { "oracle" } else { cfg.name.as_str() });
    std::fs::create_dir_all(&cache).map_err(|e| CliError::Usage(format!("{}: {e}", cache.display())))?;
    let mut rows = Vec::new();
    let bar = progress(ds.pairs.len(), "KITTI");
    for (i, entry) in ds.pairs.iter().enumerate() {
        bar.set_position(i as u64);
        let cached = cache.join(format!("{}.json", entry.name));
        if let Some(r) = std::fs::read(&cached).ok().and_then(|b| serde_json::from_slice::<BenchPair>(&b).ok()) {
            rows.push(r);
            continue;
        }
        let sample = ds.load(i).map_err(|e| CliError::Usage(e.to_string()))?;
        let t = Instant::now();
        let (est, ir) = match &model {
            None => (sample.transform, None),
            Some(m) => {
                let r = register_sample(m, &cfg, &sample, &a, &device)?;
                (r.transform, sgnet_eval::inlier_ratio(&r.ref_corr_points, &r.src_corr_points, &sample.transform, 1.0))
            }
        };
        let (rre, rte) = (rre_deg(&est, &sample.transform), rte_m(&est, &sample.transform));
        let row = BenchPair {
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
        };
        sgnet_io::write_atomic(&cached, serde_json::to_string(&row).unwrap_or_default().as_bytes())?;
        rows.push(row);
    }
    let outcomes: Vec<sgnet_eval::PairOutcome> = rows
        .iter()
        .map(|r| sgnet_eval::PairOutcome {
            scene: r.scene.clone(),
            success: r.success,
            rre_deg: r.rre_deg,
            rte_m: r.rte_m,
        })
        .collect();
    let s = sgnet_eval::pair_averaged(&outcomes);
    let summary = serde_json::json!({
        "benchmark": "KITTI", "pairs_listed": ds.listed, "pairs_on_disk": ds.pairs.len(),
        "registration_recall": s.registration_recall, "rre_deg": s.rre_deg, "rte_m": s.rte_m, "oracle": a.oracle,
    });
    bar.finish_and_clear();
    let table = bench_tables(&rows);
    write_tables(&a, &table, &rows)?;
    if a.json {
        println!("{}", serde_json::json!({ "summary": summary, "pairs": rows }));
    } else {
        print!("{}", table.terminal);
        println!("KITTI: {} pairs on disk of {}", ds.pairs.len(), ds.listed);
        println!(
            "  RR {:.1}%  RRE {:.3}°  RTE {:.1} cm (successes)",
            100.0 * s.registration_recall,
            s.rre_deg,
            100.0 * s.rte_m
        );
    }
    Ok(())
}
