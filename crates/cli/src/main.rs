//! `sgnet`: the command-line front end. It only parses arguments, shows progress and writes
//! output; the work lives in the stage crates (io → geom → model → reg → eval).

mod alloc;
mod bench;
mod bench_train;
mod demo;
mod eval_cmd;
mod html_cmd;
mod info;
mod pictures;
mod progress;
mod pseudo_cmd;
mod reconstruct_cmd;
mod register_cmd;
mod train_cmd;

use clap::{Parser, Subcommand};
use std::path::PathBuf;
use std::process::ExitCode;

#[derive(Parser)]
#[command(name = "sgnet", version, about = "SGNet / GeoTransformer point cloud registration", propagate_version = true)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand)]
enum Command {
    /// Points, bounds and estimated spacing of point cloud files.
    Info {
        /// Files in any supported format (.ply .pcd .npy .pth .bin .xyz/.txt/.csv).
        #[arg(required = true)]
        files: Vec<PathBuf>,
        /// Skip points with NaN/inf coordinates instead of failing.
        #[arg(long)]
        drop_invalid: bool,
        /// Print one JSON object per file.
        #[arg(long)]
        json: bool,
    },
    /// Voxel-grid downsampling (one point per occupied voxel: the centroid, as the reference's
    /// grid_subsample), written as binary PLY; `--scale` multiplies the coordinates first.
    Downsample {
        input: PathBuf,
        output: PathBuf,
        /// Voxel edge in output units.
        #[arg(long)]
        voxel: f64,
        #[arg(long, default_value_t = 1.0)]
        scale: f64,
        /// Skip points with NaN/inf coordinates instead of failing.
        #[arg(long)]
        drop_invalid: bool,
    },
    /// Benchmarks: the network on the demo pair (default) or `prep` (pyramid only).
    #[command(args_conflicts_with_subcommands = true)]
    Bench {
        #[command(subcommand)]
        what: Option<BenchWhat>,
        /// Model configuration: 3dmatch, kitti, small or a TOML file (random weights, fixed seed).
        #[arg(long, default_value = "3dmatch")]
        config: String,
        /// Number of timed runs (after one warm-up).
        #[arg(long, default_value_t = 3)]
        runs: usize,
        /// Print a JSON object with `total_s`, `stages` and `peak_rss_mb`.
        #[arg(long)]
        json: bool,
        /// SGN mode: per-component times (AUG, HOTR, HSE, attention, decoder) against GEO mode.
        #[arg(long)]
        components: bool,
        /// flex (CPU, default), wgpu or cuda when compiled in.
        #[arg(long, default_value = "flex")]
        backend: String,
        /// Time these trained weights (with their own configuration) instead of random ones:
        /// trained values can cost what random ones do not (e.g. subnormal floats).
        #[arg(long, conflicts_with_all = ["config", "components"])]
        weights: Option<PathBuf>,
    },
    /// Register SRC onto TGT: prints the 4×4 transform mapping SRC into TGT's frame.
    Register(register_cmd::RegisterArgs),
    /// Many scans to one map: every pair (or neighbours and loop candidates) registered, a robust
    /// pose graph over the verified pairs, the merged cloud and every scan's pose.
    Reconstruct(reconstruct_cmd::ReconstructArgs),
    /// Training pairs from real scans of one place, each with a verified pseudo ground truth
    /// (classical path + ICP, a strict confidence bar, cycles of three scans).
    PseudoPairs(pseudo_cmd::PseudoArgs),
    /// Calibrate the per-level neighbour limits on pairs (SPEC §2.4) and print them.
    Calibrate {
        /// Pairs folders (src/tgt files as in shared/data/pairs: src.npy/ref.npy or src_xyz.ply/tgt_xyz.ply).
        #[arg(required = true)]
        pairs: Vec<PathBuf>,
        /// Model configuration whose pyramid is calibrated.
        #[arg(long, default_value = "3dmatch")]
        config: String,
    },
    /// Write a freshly initialised model (training from scratch, benchmarks) as a checkpoint.
    Init {
        #[arg(long, default_value = "3dmatch")]
        config: String,
        #[arg(long)]
        out: PathBuf,
        #[arg(long, default_value_t = 7351)]
        seed: u64,
    },
    /// Write pairs folders with exact ground truth: synthetic (procedural rooms / streets, virtual
    /// depth camera / LiDAR) or self-pairs of real scans (`--kind self --scans PATH...`: two
    /// independently sampled, overlapping crops of one scan) — e.g. a validation set.
    Synth {
        #[arg(long)]
        out: PathBuf,
        #[arg(long, default_value_t = 10)]
        num: usize,
        #[arg(long, value_parser = ["indoor", "outdoor", "self"], default_value = "indoor")]
        kind: String,
        /// Scans (cloud files or folders) for `--kind self`, brought to --config's scale.
        #[arg(long, num_args = 1..)]
        scans: Vec<PathBuf>,
        /// Configuration whose scale self-pairs are cut at.
        #[arg(long, default_value = "3dmatch")]
        config: String,
        #[arg(long, default_value_t = 1)]
        seed: u64,
        /// Overlap range of the pairs (fraction of source points near the target at GT): synthetic
        /// pairs 0.1–0.9 by default; self-pairs are kept only in the range when it is given (the
        /// larger of the two directions' overlaps within 2 v₀), e.g. with --separation.
        #[arg(long)]
        min_overlap: Option<f64>,
        #[arg(long)]
        max_overlap: Option<f64>,
        /// Each source is then rotated about its centroid by an angle drawn uniformly from
        /// [0, DEG] about a random axis (ground truth updated): pairs at any orientation.
        #[arg(long, default_value_t = 0.0)]
        rotation: f64,
        /// `--kind self`: distance between the two crops' centres, in crop radii, drawn from
        /// [LO, HI] (default 0.2 0.6; about 1 gives low-overlap pairs of 20–40 %).
        #[arg(long, num_args = 2, value_names = ["LO", "HI"])]
        separation: Option<Vec<f64>>,
        /// Instead of pairs: one sequence of N scans of one scene from a moving sensor (indoor or
        /// outdoor), written to OUT as scan_000.ply … and poses.log (exact: scan k into scan 0's
        /// frame), ready for `sgnet reconstruct OUT` and `sgnet eval --reconstruct OUT`; each scan
        /// overlaps the one before by at least --min-overlap.
        #[arg(long)]
        sequence: Option<usize>,
    },
    /// Evaluate on pairs folders: per-pair RRE/RTE/RMSE/success/time and the summary.
    Eval(eval_cmd::EvalArgs),
    /// Train a model (SPEC §13): benchmark roots, pairs folders, synthetic or self-pairs.
    Train(train_cmd::TrainArgs),
    /// Convert a checkpoint (.bpk, .pth.tar, .safetensors) to safetensors in the official layout.
    Export {
        #[arg(long)]
        weights: PathBuf,
        /// Configuration (default: the checkpoint's own, or the built-in one it fits).
        #[arg(long)]
        config: Option<String>,
        #[arg(long)]
        out: PathBuf,
    },
    /// Training curves of runs (their log.jsonl): loss and PIR, moving-averaged, as a PNG.
    Curve {
        /// log.jsonl files or run folders.
        #[arg(required = true)]
        logs: Vec<PathBuf>,
        #[arg(long, default_value = "curve.png")]
        out: PathBuf,
        /// Moving-average window (steps).
        #[arg(long, default_value_t = 50)]
        window: usize,
        /// x axis: `step`, or `minutes` of wall-clock time (from it_per_s).
        #[arg(long, value_parser = ["step", "minutes"], default_value = "step")]
        x: String,
    },
    /// Register the bundled demo pair and show the result (RRE/RTE, time, before/after PNGs and
    /// an interactive page).
    Demo(demo::DemoArgs),
    /// Clouds on one interactive HTML page (three.js, offline): a quick look before registering.
    View(html_cmd::ViewArgs),
}

#[derive(Subcommand)]
enum BenchWhat {
    /// One training iteration (forward with GT targets + losses, backward, Adam) on the demo pair.
    Train {
        #[arg(long, default_value = "3dmatch")]
        config: String,
        /// A second configuration stepped in turn with CONFIG (the order alternating): the step
        /// ratio per repetition and its median, from one process (e.g. --config sgnet-small
        /// --against small).
        #[arg(long)]
        against: Option<String>,
        #[arg(long, default_value_t = 2)]
        runs: usize,
        /// Print a JSON object with `pairs_per_s`, `total_s`, stage times and peak memory.
        #[arg(long)]
        json: bool,
        /// flex (CPU, default), wgpu or cuda when compiled in.
        #[arg(long, default_value = "flex")]
        backend: String,
        /// Data-parallel replicas: each timed step is one optimizer step over one pair per
        /// replica (flex: threads; wgpu/cuda: GPUs 0..N−1), as `sgnet train --replicas`.
        #[arg(long, default_value_t = 1)]
        replicas: usize,
    },
    /// Pyramid construction (voxel grids + radius neighbours, SPEC §2) on the demo pair.
    Prep {
        /// Pairs folder to use instead of the bundled demo pair (needs ref.npy/src.npy or
        /// src_xyz.ply/tgt_xyz.ply).
        #[arg(long)]
        pair: Option<PathBuf>,
        /// Number of timed runs (after one warm-up).
        #[arg(long, default_value_t = 7)]
        runs: usize,
        /// Print a JSON object with `total_s` and per-step times.
        #[arg(long)]
        json: bool,
    },
}

/// Everything that can make the CLI fail, with the exit code it maps to: the library's errors,
/// usage errors (2), and what this checkout lacks (3: `sgnet::Error::NotAvailable`).
#[derive(Debug, thiserror::Error)]
pub enum CliError {
    #[error(transparent)]
    Lib(#[from] sgnet::Error),
    #[error("{0}")]
    Usage(String),
}

/// The stage crates' errors reach the CLI through the library's one error type.
macro_rules! via_library {
    ($($t:ty),*) => {$(
        impl From<$t> for CliError {
            fn from(e: $t) -> Self {
                CliError::Lib(e.into())
            }
        }
    )*};
}
via_library!(
    sgnet_io::Error,
    sgnet_geom::PyramidError,
    sgnet::PipelineError,
    sgnet_model::config::ConfigError,
    sgnet_model::weights::WeightsError,
    sgnet_train::trainer::TrainError
);

impl CliError {
    fn exit_code(&self) -> u8 {
        match self {
            CliError::Usage(_) => 2,
            CliError::Lib(sgnet::Error::NotAvailable(_)) => 3,
            _ => 1,
        }
    }
}

fn run(cli: Cli) -> Result<(), CliError> {
    match cli.command {
        Command::Info { files, drop_invalid, json } => info::run(&files, drop_invalid, json),
        Command::Downsample { input, output, voxel, scale, drop_invalid } => {
            info::downsample(&input, &output, voxel, scale, drop_invalid)
        }
        Command::Bench { what: Some(BenchWhat::Prep { pair, runs, json }), .. } => {
            bench::prep(pair.as_deref(), runs, json)
        }
        Command::Bench { what: Some(BenchWhat::Train { config, against, runs, json, backend, replicas }), .. } => {
            bench_train::train(&config, against.as_deref(), runs, json, &backend, replicas)
        }
        Command::Bench { what: None, config, runs, json, components: false, backend, weights } => {
            bench::network(&config, weights.as_deref(), runs, json, &backend)
        }
        Command::Bench { what: None, config, runs, json, components: true, .. } => {
            let config = if config == "3dmatch" { "sgnet-3dmatch".to_string() } else { config };
            bench::components(&config, runs, json)
        }
        Command::Register(args) => register_cmd::run(args),
        Command::Reconstruct(args) => reconstruct_cmd::run(args),
        Command::PseudoPairs(args) => pseudo_cmd::run(args),
        Command::Calibrate { pairs, config } => bench::calibrate(&pairs, &config),
        Command::Init { config, out, seed } => {
            let cfg = sgnet_model::config::ModelConfig::load(&config)?;
            let device = burn::prelude::Device::flex();
            device.seed(seed);
            sgnet_model::geotr::GeoTransformer::new(&cfg, &device).save(&cfg, &out)?;
            println!("{}: {} (random initialisation, seed {seed})", out.display(), cfg.name);
            Ok(())
        }
        Command::Synth {
            out,
            num,
            kind,
            scans,
            config,
            seed,
            min_overlap,
            max_overlap,
            rotation,
            separation,
            sequence,
        } => {
            use sgnet_train::synth::{synth_pair, write_pair, SceneKind, SelfPairs};
            let self_range = (min_overlap.is_some() || max_overlap.is_some())
                .then(|| (min_overlap.unwrap_or(0.0), max_overlap.unwrap_or(1.0)));
            let (min_overlap, max_overlap) = (min_overlap.unwrap_or(0.1), max_overlap.unwrap_or(0.9));
            if let Some(n) = sequence {
                return write_sequence(&out, &kind, n, seed, min_overlap);
            }
            if !(0.0..=180.0).contains(&rotation) {
                return Err(CliError::Usage(format!("--rotation {rotation}: expected degrees in [0, 180]")));
            }
            let selfp = if kind == "self" {
                if scans.is_empty() {
                    return Err(CliError::Usage("--kind self needs --scans (cloud files or folders)".into()));
                }
                let cfg = sgnet_model::config::ModelConfig::load(&config)?;
                let mut sp = SelfPairs::from_paths(&scans, &cfg, seed)?;
                sp.max_angle = 0.0; // the rotation below, uniform in angle, replaces the crop's own
                if let Some(sep) = separation {
                    if !(sep[0] >= 0.0 && sep[1] >= sep[0] && sep[1] < 2.0) {
                        return Err(CliError::Usage(format!(
                            "--separation {} {}: expected 0 ≤ LO ≤ HI < 2 (crop radii; 2 and more cannot overlap)",
                            sep[0], sep[1]
                        )));
                    }
                    sp.separation = (sep[0], sep[1]);
                }
                Some(sp)
            } else {
                None
            };
            let k = if kind == "outdoor" { SceneKind::Outdoor } else { SceneKind::Indoor };
            let mut rng = sgnet_train::trainer::Rng(seed);
            let (mut written, mut drawn) = (0, 0);
            while written < num {
                drawn += 1;
                if selfp.is_some() && drawn > 100 * num.max(1) {
                    return Err(CliError::Usage(format!(
                        "only {written} of {num} self-pairs in the overlap range after {} draws: widen \
                         --min-overlap/--max-overlap or change --separation",
                        drawn - 1
                    )));
                }
                let mut s = match &selfp {
                    Some(sp) => {
                        let s = sp.pair(drawn - 1);
                        if let Some((lo, hi)) = self_range {
                            let r = 2.0 * sp.voxel;
                            let ov = sgnet_train::synth::overlap(&s.src_points, &s.ref_points, &s.transform, r).max(
                                sgnet_train::synth::overlap(&s.ref_points, &s.src_points, &s.transform.inverse(), r),
                            );
                            // views of like size: a sliver beside a whole crop is not a pair
                            let (a, b) = (s.src_points.len(), s.ref_points.len());
                            if a.min(b) < 500 || 3 * a.min(b) < a.max(b) || !(lo..=hi).contains(&ov) {
                                continue;
                            }
                        }
                        s
                    }
                    None => match synth_pair(k, &mut rng, min_overlap, max_overlap) {
                        Some(s) => s,
                        None => continue,
                    },
                };
                if rotation > 0.0 {
                    let mut r = sgnet_train::trainer::step_rng(seed ^ 0x0207, written);
                    let deg = rotation * r.uniform();
                    let a = sgnet::evaluate::random_rotation_about_centroid(&s.src_points, deg, &mut r);
                    (s.src_points, s.transform) = sgnet::evaluate::move_source(&s.src_points, &s.transform, &a);
                }
                let scene = s.name.clone();
                s.name = if selfp.is_some() {
                    format!("self_{seed}_{written:05}")
                } else {
                    format!("synth_{kind}_{seed}_{written:05}")
                };
                // eval reads the success rule from "Kind:"; self-pairs are in the model's units
                let rule = if kind == "outdoor" { "outdoor" } else { "indoor" };
                let note = format!(
                    "Kind: {rule}; {kind}, seed {seed}, pair {written} ({scene}); source rotated by up to {rotation}°"
                );
                write_pair(&s, &out.join(&s.name), &note)?;
                eprintln!("{}: {} / {} points", s.name, s.src_points.len(), s.ref_points.len());
                written += 1;
            }
            Ok(())
        }
        Command::Eval(args) => eval_cmd::run(args),
        Command::View(args) => html_cmd::run_view(args),
        Command::Train(args) => train_cmd::run(args),
        Command::Demo(args) => demo::run(args),
        Command::Curve { logs, out, window, x } => curve(&logs, &out, window.max(1), x == "minutes"),
        Command::Export { weights, config, out } => {
            let device = burn::prelude::Device::flex();
            let sgnet::LoadedModel { model, config: cfg, .. } =
                sgnet::load_model(Some(&weights), config.as_deref(), &device)?;
            model.save_safetensors(&cfg, &out)?;
            let mb = std::fs::metadata(&out).map(|m| m.len() as f64 / 1e6).unwrap_or(0.0);
            println!("{}: {} ({mb:.1} MB, official key names)", out.display(), cfg.name);
            Ok(())
        }
    }
}

/// `sgnet curve`: reads each log, moving-averages it, plots.
fn curve(logs: &[PathBuf], out: &std::path::Path, window: usize, minutes: bool) -> Result<(), CliError> {
    let mut curves = Vec::new();
    for l in logs {
        let file = if l.is_dir() { l.join("log.jsonl") } else { l.clone() };
        let text =
            std::fs::read_to_string(&file).map_err(|source| sgnet_io::Error::Read { path: file.clone(), source })?;
        // the last entry per step, in step order: a run stopped between checkpoints (before
        // resumes cleaned their logs) logged steps that its resumed run logged again
        let mut by_step = std::collections::BTreeMap::new();
        // steps only: the epochs' parameter-health lines share their step numbers
        let steps = text.lines().filter_map(|x| serde_json::from_str::<serde_json::Value>(x).ok());
        for (i, r) in steps.filter(|r| r.get("loss").is_some()).enumerate() {
            by_step.insert(r["iter"].as_u64().unwrap_or(i as u64), r);
        }
        let rows: Vec<serde_json::Value> = by_step.into_values().collect();
        if rows.is_empty() {
            return Err(CliError::Usage(format!("{}: no training steps in it", file.display())));
        }
        let f = |r: &serde_json::Value, k: &str| r[k].as_f64().unwrap_or(f64::NAN);
        let mut t = 0.0;
        let raw: Vec<[f64; 5]> = rows
            .iter()
            .map(|r| {
                t += 1.0 / f(r, "it_per_s").max(1e-9);
                let x = if minutes { t / 60.0 } else { f(r, "iter") };
                [x, f(r, "loss"), f(r, "c_loss"), f(r, "f_loss"), f(r, "pir")]
            })
            .collect();
        let points: Vec<[f64; 5]> = (0..raw.len())
            .map(|i| {
                let lo = i.saturating_sub(window - 1);
                let mut p = raw[i];
                for k in 1..5 {
                    p[k] = raw[lo..=i].iter().map(|r| r[k]).sum::<f64>() / (i + 1 - lo) as f64;
                }
                p
            })
            .collect();
        // a few hundred points per curve draw the same picture in a much smaller PNG
        let stride = (points.len() / 400).max(1);
        let points: Vec<[f64; 5]> = points.into_iter().step_by(stride).collect();
        let label = file
            .parent()
            .and_then(|d| d.file_name())
            .map(|n| n.to_string_lossy().into_owned())
            .unwrap_or_else(|| file.display().to_string());
        curves.push(pictures::Curve { label, points });
    }
    pictures::plot_curves(out, &curves, if minutes { "wall-clock minutes" } else { "step" })?;
    println!("{}: {} run(s)", out.display(), curves.len());
    Ok(())
}

fn main() -> ExitCode {
    alloc::keep_freed_pages();
    alloc::no_huge_pages();
    match run(Cli::parse()) {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            let mut said = e.to_string();
            eprintln!("error: {said}");
            let mut src = std::error::Error::source(&e);
            while let Some(s) = src {
                // a cause the message above already quotes is not said again
                let text = s.to_string();
                if !said.contains(&text) {
                    eprintln!("  caused by: {text}");
                    said = text;
                }
                src = s.source();
            }
            ExitCode::from(e.exit_code())
        }
    }
}

/// `sgnet synth --sequence N`: one generated sequence, its scans and exact poses in `out`.
fn write_sequence(out: &std::path::Path, kind: &str, n: usize, seed: u64, min_overlap: f64) -> Result<(), CliError> {
    use sgnet_train::synth::{synth_sequence, SceneKind};
    let k = match kind {
        "indoor" => SceneKind::Indoor,
        "outdoor" => SceneKind::Outdoor,
        _ => return Err(CliError::Usage(format!("--sequence with --kind {kind}: expected indoor or outdoor"))),
    };
    if n < 2 {
        return Err(CliError::Usage(format!("--sequence {n}: a sequence needs at least two scans")));
    }
    if !(0.0..1.0).contains(&min_overlap) {
        return Err(CliError::Usage(format!("--min-overlap {min_overlap}: expected a fraction in [0, 1)")));
    }
    let mut rng = sgnet_train::trainer::Rng(seed);
    let sgnet_train::synth::Sequence { scans, poses } =
        (0..5).find_map(|_| synth_sequence(k, &mut rng, n, min_overlap)).ok_or_else(|| {
            CliError::Usage(format!(
            "no sequence of {n} scans with overlap ≥ {min_overlap} between neighbours in 5 scenes: lower --min-overlap"
        ))
        })?;
    std::fs::create_dir_all(out).map_err(|e| CliError::Usage(format!("{}: {e}", out.display())))?;
    for (i, s) in scans.iter().enumerate() {
        sgnet_io::write_ply(out.join(format!("scan_{i:03}.ply")), s)?;
    }
    let entries: Vec<sgnet_io::metadata::LogEntry> = poses
        .iter()
        .enumerate()
        .map(|(i, p)| sgnet_io::metadata::LogEntry { ref_id: i, src_id: i, num_fragments: n, transform: p.to_rows() })
        .collect();
    sgnet_io::write_atomic(&out.join("poses.log"), sgnet_io::metadata::format_log(&entries).as_bytes())?;
    let points: usize = scans.iter().map(Vec::len).sum();
    println!("{}: {n} {kind} scans ({points} points), poses.log (exact)", out.display());
    Ok(())
}
