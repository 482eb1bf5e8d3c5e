//! `sgnet eval`: arguments in, tables/JSON/CSV/Markdown/PNG out; the evaluation itself is
//! `sgnet::evaluate` (SPEC §9; the ablation rows of SPEC §12.9; noise sweeps).

use crate::progress::Bar;
use crate::CliError;
use sgnet::evaluate::{
    ablation, benchmark_3dmatch, benchmark_kitti, confidence_report, evaluate_pairs, noise_sweep,
    non_overlapping_pairs, rotation_sweep, summarize, BenchPair, BenchmarkReport, EvalOptions, PairResult, Progress,
};
use sgnet::{Method, ModelConfig, Refine, Registrar};
use std::path::PathBuf;

#[derive(clap::Args)]
pub struct EvalArgs {
    /// Pairs folders (src_xyz.ply/tgt_xyz.ply or src.npy/ref.npy, and gt.txt).
    #[arg(long, num_args = 1.., required_unless_present_any = ["benchmark", "reconstruct"])]
    pub pairs: Vec<PathBuf>,
    /// A folder of scans with their ground-truth poses (`poses.log`, 3DMatch .log format):
    /// reconstructed as `sgnet reconstruct` does, then per-scan errors, ATE and edge verdicts.
    #[arg(long, conflicts_with_all = ["pairs", "benchmark"])]
    pub reconstruct: Option<PathBuf>,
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
    /// Checkpoint (default: the bundled weights, or $SGNET_WEIGHTS).
    #[arg(long)]
    pub weights: Option<PathBuf>,
    /// Configuration (default: the checkpoint's own; 3dmatch with --oracle).
    #[arg(long)]
    pub config: Option<String>,
    /// Use the ground truth as the prediction (checks the harness: RR must be 100%).
    #[arg(long)]
    pub oracle: bool,
    #[arg(long)]
    pub json: bool,
    #[arg(long)]
    pub csv: Option<PathBuf>,
    #[arg(long)]
    pub markdown: Option<PathBuf>,
    /// `auto` (the model's trained superpoint density) or a factor for both clouds.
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
    /// Rotation robustness: comma-separated angles (degrees, 0–180); each source is rotated about
    /// a seeded random axis through its centroid (ground truth updated); RR per angle, plotted to
    /// --plot, and how well the confidence predicts success, non-overlapping pairs included.
    #[arg(long, value_delimiter = ',', num_args = 1.., conflicts_with = "noise")]
    pub rotate: Option<Vec<f64>>,
    /// PNG of RR against the noise level or rotation angle (default noise.png / rotation.png).
    #[arg(long)]
    pub plot: Option<PathBuf>,
    /// Seed of the noise.
    #[arg(long, default_value_t = 7351)]
    pub seed: u64,
    /// The refinement after the global step, as `register --refine`: fine (default), none, icp.
    #[arg(long, value_parser = ["fine", "none", "icp"], default_value = "fine")]
    pub refine: String,
    /// Comma-separated methods, one row (table) each: auto (the network, and FPFH + SC² unless
    /// the network's pose verifies), sgnet (the paper's pipeline), fpfh (FPFH + SC²).
    #[arg(long, value_delimiter = ',', num_args = 1.., default_value = "auto", value_parser = ["auto", "sgnet", "fpfh"])]
    pub method: Vec<String>,
    /// A report folder: index.html with the per-method table, each pair's row (failures first)
    /// linking to its interactive registration page (before / after / truth) under pairs/.
    #[arg(long)]
    pub html: Option<PathBuf>,
    /// Points each pair's page keeps over both clouds.
    #[arg(long, default_value_t = sgnet::page::DEFAULT_POINTS)]
    pub html_points: usize,
    /// The estimator on the network's correspondences: lgr (the paper's) or sc2.
    #[arg(long, value_parser = ["lgr", "sc2"], default_value = "lgr")]
    pub estimator: String,
    /// Sign of the classical path's normals: centroid (any pose), origin (sensor at the origin), none.
    #[arg(long, value_parser = ["centroid", "origin", "none"], default_value = "centroid")]
    pub normals: String,
    /// The classical path's wider search, as `register --search`: wide, none, or generators joined by '+'.
    #[arg(long, default_value = "wide")]
    pub search: String,
}

/// The registrar of --weights/--config/--scale/--refine (bundled weights and the checkpoint's
/// configuration by default), or none with --oracle.
pub fn registrar(a: &EvalArgs) -> Result<Option<Registrar>, CliError> {
    if a.oracle {
        return Ok(None);
    }
    let usage = |e: sgnet::Error| CliError::Usage(format!("--{e}"));
    let mut b = Registrar::builder()
        .scale(a.scale.parse().map_err(usage)?)
        .refine(a.refine.parse::<Refine>().map_err(usage)?)
        .method(a.method.first().map_or(Ok(Method::Auto), |m| m.parse()).map_err(usage)?)
        .estimator(a.estimator.parse().map_err(usage)?)
        .normals(a.normals.parse().map_err(usage)?)
        .search(a.search.parse().map_err(usage)?);
    if let Some(w) = &a.weights {
        b = b.weights(w);
    }
    if let Some(c) = &a.config {
        b = b.config(c);
    }
    Ok(Some(b.build()?))
}

/// One registrar per `--method` (the same loaded model, the method swapped).
fn per_method(a: &EvalArgs, reg: &Registrar) -> Result<Vec<(Method, Registrar)>, CliError> {
    let mut out = Vec::new();
    for m in &a.method {
        let method: Method = m.parse().map_err(|e: sgnet::Error| CliError::Usage(format!("--{e}")))?;
        let mut r = reg.clone();
        r.set_options(sgnet::Options { method, ..*reg.options() })?;
        out.push((method, r));
    }
    Ok(out)
}

/// The configuration rows are built from: the registrar's, else --config, else 3dmatch.
fn config_of(a: &EvalArgs, reg: Option<&Registrar>) -> Result<sgnet::ModelConfig, CliError> {
    match reg {
        Some(r) => Ok(r.config().clone()),
        None => Ok(sgnet::ModelConfig::load(a.config.as_deref().unwrap_or("3dmatch"))?),
    }
}

pub fn run(a: EvalArgs) -> Result<(), CliError> {
    let reg = registrar(&a)?;
    if let Some(bench) = &a.benchmark {
        let root = a.data.clone().unwrap_or_default();
        let mut bar = Bar::new();
        let report = if bench == "KITTI" {
            benchmark_kitti(reg.as_ref(), &root, &a.cache, &mut bar)?
        } else {
            benchmark_3dmatch(reg.as_ref(), &root, bench, &a.cache, &mut bar)?
        };
        return print_benchmark(&a, &report);
    }
    if let Some(dir) = &a.reconstruct {
        let Some(reg) = reg.as_ref() else {
            return Err(CliError::Usage("--reconstruct measures a method: drop --oracle".into()));
        };
        let (_, reg) = per_method(&a, reg)?.swap_remove(0);
        return crate::reconstruct_cmd::run_eval(&reg, dir, a.json);
    }
    let opts = EvalOptions { noise: 0.0, seed: a.seed, rotate_deg: 0.0 };
    if a.ablation {
        let cfg = config_of(&a, reg.as_ref())?;
        return run_ablation(&a, &cfg, reg.as_ref(), &opts);
    }
    if let Some(angles) = &a.rotate {
        let Some(reg) = reg.as_ref() else {
            return Err(CliError::Usage("--rotate measures a model: drop --oracle".into()));
        };
        return run_rotate(&a, &per_method(&a, reg)?, angles);
    }
    if let Some(levels) = &a.noise {
        let label = config_of(&a, reg.as_ref())?.name;
        return run_noise(&a, reg.as_ref(), levels, &label);
    }
    let Some(base) = reg.as_ref() else {
        let mut bar = Bar::new();
        bar.start(a.pairs.len(), "oracle");
        let (results, timings) = evaluate_pairs(None, &a.pairs, &opts, &mut bar)?;
        bar.finish();
        if let Some(dir) = &a.html {
            crate::html_cmd::write_plots_index(dir, &[("oracle".into(), results.clone(), Vec::new())], &[])?;
        }
        return print_pairs(&a, &[("oracle".into(), results, timings)]);
    };
    if let Some(dir) = &a.html {
        // before the (long) run, not after it
        std::fs::create_dir_all(dir.join("pairs")).map_err(|e| CliError::Usage(format!("{}: {e}", dir.display())))?;
    }
    let mut rows = Vec::new();
    let mut pages = Vec::new();
    for (method, r) in per_method(&a, base)? {
        let mut bar = crate::html_cmd::EvalPages {
            bar: Bar::new(),
            dir: a.html.clone().unwrap_or_default(),
            method: method.as_str().to_string(),
            reg: &r,
            budget: a.html_points,
            written: Vec::new(),
            error: None,
            enabled: a.html.is_some(),
        };
        bar.start(a.pairs.len(), method.as_str());
        let (results, timings) = evaluate_pairs(Some(&r), &a.pairs, &opts, &mut bar)?;
        bar.finish();
        if let Some(e) = bar.error {
            return Err(e);
        }
        pages.push((method.as_str().to_string(), results.clone(), bar.written));
        rows.push((method.as_str().to_string(), results, timings));
    }
    print_pairs(&a, &rows)?;
    if let Some(dir) = &a.html {
        let index = crate::html_cmd::write_index(dir, &pages, &[])?;
        eprintln!("report {}", index.display());
    }
    Ok(())
}

/// The pairs table of each method (terminal, Markdown, CSV, JSON).
fn print_pairs(a: &EvalArgs, methods: &[(String, Vec<PairResult>, Vec<sgnet::Timings>)]) -> Result<(), CliError> {
    let mut md = String::new();
    let mut csv = String::from("method,name,kind,success,rre_deg,rte_m,rmse_m,time_s,confidence,winner\n");
    let mut json_methods = Vec::new();
    let mut text = String::new();
    let mut overview = String::from("method    RR(%)  successes  mean time(s)\n");
    for (method, results, timings) in methods {
        let sm = summarize(results);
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
            ("fpfh", mean_t(|t| t.fpfh)),
            ("verify", mean_t(|t| t.verify)),
            ("total", mean_t(|t| t.total)),
        ];
        let runtime_json: serde_json::Map<String, serde_json::Value> =
            runtime.iter().map(|(k, v)| (k.to_string(), serde_json::json!(v))).collect();
        let mean_time = results.iter().map(|r| r.time_s).sum::<f64>() / results.len().max(1) as f64;
        let summary = serde_json::json!({
            "runtime_s": runtime_json,
            "pairs": results.len(),
            "successes": sm.successes,
            "registration_recall": rr,
            "rre_deg": sm.rre_deg,
            "rte_m": sm.rte_m,
            "mean_time_s": mean_time,
            "oracle": a.oracle,
        });
        json_methods.push(serde_json::json!({ "method": method, "summary": summary, "pairs": results }));
        md += &format!(
            "**{method}**\n\n| pair | kind | success | RRE (°) | RTE (m) | RMSE (m) | time (s) | confidence | won |\n\
             |---|---|---|---|---|---|---|---|---|\n"
        );
        text += &format!(
            "method {method}\n{:<32} {:<8} {:<8} {:>9} {:>9} {:>9} {:>8} {:>6} {:<6}\n",
            "pair", "kind", "success", "RRE(°)", "RTE(m)", "RMSE(m)", "time(s)", "conf", "won"
        );
        for r in results {
            let yes = if r.success { "yes" } else { "no" };
            let conf = r.confidence.map(|c| format!("{c:.3}")).unwrap_or("-".into());
            let won = r.winner.unwrap_or("-");
            md += &format!(
                "| {} | {} | {yes} | {:.3} | {:.3} | {:.3} | {:.2} | {conf} | {won} |\n",
                r.name, r.kind, r.rre_deg, r.rte_m, r.rmse_m, r.time_s
            );
            text += &format!(
                "{:<32} {:<8} {:<8} {:>9.3} {:>9.3} {:>9.3} {:>8.2} {:>6} {:<6}\n",
                r.name, r.kind, yes, r.rre_deg, r.rte_m, r.rmse_m, r.time_s, conf, won
            );
            csv += &format!(
                "{method},{},{},{},{},{},{},{},{},{}\n",
                r.name,
                r.kind,
                r.success,
                r.rre_deg,
                r.rte_m,
                r.rmse_m,
                r.time_s,
                r.confidence.map(|c| c.to_string()).unwrap_or_default(),
                r.winner.unwrap_or("")
            );
        }
        let line = format!(
            "registration recall {:.1}% ({}/{}), mean RRE {:.3}°, RTE {:.3} m over successes, {mean_time:.2} s per pair",
            100.0 * rr,
            sm.successes,
            results.len(),
            sm.rre_deg,
            sm.rte_m
        );
        md += &format!("\n{line}\n\n");
        text += &format!("{line}\n");
        if !timings.is_empty() {
            let parts: Vec<String> =
                runtime.iter().filter(|(_, v)| *v > 0.0).map(|(k, v)| format!("{k} {:.0} ms", v * 1e3)).collect();
            text += &format!("runtime (mean over {} pairs): {}\n", timings.len(), parts.join(", "));
        }
        text += "\n";
        overview +=
            &format!("{method:<8} {:>6.1}  {:>4}/{:<4}  {mean_time:>12.2}\n", 100.0 * rr, sm.successes, results.len());
    }
    if let Some(p) = &a.markdown {
        sgnet_io::write_atomic(p, md.as_bytes())?;
    }
    if let Some(p) = &a.csv {
        sgnet_io::write_atomic(p, csv.as_bytes())?;
    }
    if a.json {
        let mut j = serde_json::json!({ "methods": json_methods });
        // one method: also its summary and pairs at the top level, as before --method existed
        if let [one] = json_methods.as_slice() {
            j["summary"] = one["summary"].clone();
            j["pairs"] = one["pairs"].clone();
        }
        println!("{j}");
    } else {
        print!("{text}");
        if methods.len() > 1 {
            print!("{overview}");
        }
    }
    Ok(())
}

fn run_ablation(a: &EvalArgs, cfg: &ModelConfig, reg: Option<&Registrar>, opts: &EvalOptions) -> Result<(), CliError> {
    let table = ablation(cfg, reg, a.oracle, a.ablation_weights.as_deref(), &a.pairs, opts, &mut Bar::new())?;
    let tick = |b: bool| if b { "✓" } else { "" };
    let mut md = String::from(
        "| row | AUG | HOTR | HSE | RR (%) | RRE (°) | RTE (m) | weights |\n|---|---|---|---|---|---|---|---|\n",
    );
    for r in &table {
        if r.summary.is_none() {
            eprintln!("ablation row {}: no weights (put {}.bpk in --ablation-weights); skipped", r.row, r.row);
        }
        let (rr, rre, rte) = r.summary.map(|s| (100.0 * s.registration_recall, s.rre_deg, s.rte_m)).unwrap_or((
            f64::NAN,
            f64::NAN,
            f64::NAN,
        ));
        md += &format!(
            "| {} | {} | {} | {} | {rr:.1} | {rre:.3} | {rte:.3} | {} |\n",
            r.row,
            tick(r.aug),
            tick(r.hotr),
            tick(r.hse),
            r.weights
        );
    }
    if let Some(p) = &a.markdown {
        sgnet_io::write_atomic(p, md.as_bytes())?;
    }
    if a.json {
        println!("{}", serde_json::json!({ "ablation": table }));
    } else {
        print!("{md}");
    }
    Ok(())
}

fn run_noise(a: &EvalArgs, reg: Option<&Registrar>, levels: &[f64], label: &str) -> Result<(), CliError> {
    let rows = noise_sweep(reg, &a.pairs, levels, a.seed, &mut Bar::new()).map_err(|e| match e {
        sgnet::Error::InvalidInput(m) => CliError::Usage(format!("--{m}")),
        e => e.into(),
    })?;
    let plot = crate::html_cmd::plot_path(a.plot.as_ref(), a.html.as_ref(), "noise.png")?;
    crate::pictures::plot_noise(&plot, &rows, label)?;
    if let Some(dir) = &a.html {
        crate::html_cmd::write_plots_index(dir, &[], std::slice::from_ref(&plot))?;
    }
    if a.json {
        let j: Vec<_> = rows.iter().map(|(s, sm)| serde_json::json!({ "sigma": s, "summary": sm })).collect();
        println!("{}", serde_json::json!({ "noise": j, "plot": plot }));
    } else {
        println!("{:>10} {:>8} {:>9} {:>9}", "sigma", "RR(%)", "RRE(°)", "RTE(m)");
        for (s, sm) in &rows {
            println!("{s:>10.4} {:>8.1} {:>9.3} {:>9.3}", 100.0 * sm.registration_recall, sm.rre_deg, sm.rte_m);
        }
        println!("plot: {}", plot.display());
    }
    Ok(())
}

/// `--rotate`: RR per angle, the non-overlapping pairs, and the confidence's AUROC over all, per method.
fn run_rotate(a: &EvalArgs, regs: &[(Method, Registrar)], angles: &[f64]) -> Result<(), CliError> {
    let usage = |e: sgnet::Error| match e {
        sgnet::Error::InvalidInput(m) => CliError::Usage(format!("--rotate: {m}")),
        e => e.into(),
    };
    let mut json = Vec::new();
    let mut curves = Vec::new();
    let mut tables = Vec::new();
    for (method, reg) in regs {
        let rows = rotation_sweep(Some(reg), &a.pairs, angles, a.seed, &mut Bar::new()).map_err(usage)?;
        for r in &rows {
            tables.push((format!("{method} at {}°", r.angle_deg), r.pairs.clone(), Vec::new()));
        }
        let negatives = non_overlapping_pairs(reg, &a.pairs, a.seed)?;
        let all: Vec<&PairResult> = rows.iter().flat_map(|r| &r.pairs).chain(&negatives).collect();
        let conf = confidence_report(&all, reg.options().min_confidence);
        curves.push((method.as_str().to_string(), rows.iter().map(|r| (r.angle_deg, r.summary)).collect::<Vec<_>>()));
        if a.json {
            json.push(serde_json::json!({ "method": method, "rotation": rows, "non_overlapping": negatives, "confidence": conf }));
            continue;
        }
        println!("method {method}");
        println!("{:>9} {:>8} {:>9} {:>9} {:>8}  per pair", "angle(°)", "RR(%)", "RRE(°)", "RTE(m)", "time(s)");
        for r in &rows {
            let marks: String = r.pairs.iter().map(|p| if p.success { '✓' } else { '·' }).collect();
            let time = r.pairs.iter().map(|p| p.time_s).sum::<f64>() / r.pairs.len().max(1) as f64;
            println!(
                "{:>9.1} {:>8.1} {:>9.3} {:>9.3} {time:>8.2}  {marks}",
                r.angle_deg,
                100.0 * r.summary.registration_recall,
                r.summary.rre_deg,
                r.summary.rte_m
            );
        }
        println!("non-overlapping pairs (must fail):");
        for n in &negatives {
            println!("  {:<60} confidence {:.3} → {}", n.name, n.confidence.unwrap_or(0.0), n.status.unwrap_or("-"));
        }
        println!(
            "confidence vs success over {} registrations ({} successes): AUROC {:.3}; best threshold {} (J {}); \
             at the threshold in use ({:.3}) TPR {:.2}, FPR {:.2}\n",
            conf.registrations,
            conf.successes,
            conf.auroc,
            conf.best_threshold.map(|t| format!("{t:.3}")).unwrap_or("-".into()),
            conf.best_j.map(|j| format!("{j:.2}")).unwrap_or("-".into()),
            conf.threshold_in_use,
            conf.true_positive_rate,
            conf.false_positive_rate
        );
    }
    let plot = crate::html_cmd::plot_path(a.plot.as_ref(), a.html.as_ref(), "rotation.png")?;
    let label = regs.first().map(|(_, r)| r.config().name.clone()).unwrap_or_default();
    let mut plots = Vec::new();
    for (i, (method, pts)) in curves.iter().enumerate() {
        // one PNG per method: rotation.png, rotation-fpfh.png, ...
        let path = if i == 0 {
            plot.clone()
        } else {
            plot.with_file_name(format!("{}-{method}.png", plot.file_stem().unwrap_or_default().to_string_lossy()))
        };
        crate::pictures::plot_recall(
            &path,
            pts,
            &format!("{label} ({method})"),
            "Registration recall against the source's rotation",
            "rotation of the source (degrees)",
        )?;
        plots.push(path);
    }
    if let Some(dir) = &a.html {
        crate::html_cmd::write_plots_index(dir, &tables, &plots)?;
    }
    if a.json {
        let mut j = serde_json::json!({ "methods": json, "plot": plot });
        if let [one] = json.as_slice() {
            for k in ["rotation", "non_overlapping", "confidence"] {
                j[k] = one[k].clone();
            }
        }
        println!("{j}");
    } else {
        println!("plot: {}", plot.display());
    }
    Ok(())
}

fn print_benchmark(a: &EvalArgs, report: &BenchmarkReport) -> Result<(), CliError> {
    eprintln!("{}", report.dataset);
    let rows = &report.rows;
    let table = bench_tables(rows);
    write_tables(a, &table, rows)?;
    if a.json {
        let pairs: Vec<serde_json::Value> = rows
            .iter()
            .map(|r| serde_json::json!({ "name": r.name, "scene": r.scene, "success": r.success, "evaluated": r.evaluated, "rre_deg": r.rre_deg, "rte_m": r.rte_m, "rmse_m": r.rmse2.sqrt(), "inlier_ratio": r.inlier_ratio, "time_s": r.time_s }))
            .collect();
        println!("{}", serde_json::json!({ "summary": report, "pairs": pairs }));
        return Ok(());
    }
    print!("{}", table.terminal);
    let b = &report.benchmark;
    if b == "KITTI" {
        println!("KITTI: {} pairs on disk of {}", report.pairs_on_disk, report.pairs_listed);
        println!(
            "  RR {:.1}%  RRE {:.3}°  RTE {:.1} cm (successes)",
            100.0 * report.registration_recall,
            report.rre_deg,
            100.0 * report.rte_m
        );
    } else {
        println!(
            "{b}: {} pairs on disk of {}, {} in the registration set",
            report.pairs_on_disk, report.pairs_listed, report.registration_pairs
        );
        println!(
            "  RR (scene-averaged) {:.1}%   (pair-averaged {:.1}%)",
            100.0 * report.registration_recall,
            100.0 * report.pair_averaged.registration_recall
        );
        println!("  RRE {:.3}°  RTE {:.3} m (successes)", report.rre_deg, report.rte_m);
        println!("  IR {:.1}%  FMR {:.1}%", 100.0 * report.inlier_ratio, 100.0 * report.feature_matching_recall);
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
