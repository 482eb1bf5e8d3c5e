//! `sgnet bench prep`: pyramid construction on a pair, median over runs (SPEC §2; the reference
//! C++/nanoflann collate takes 0.23 s on the 2-core machine, shared/ref/README.md).

use crate::CliError;
use sgnet_geom::{build_pyramid, PyramidConfig, StepTimes};
use std::path::Path;
use std::time::Instant;

/// shared/ref/README.md: preprocessing of the PyTorch/C++ reference per pair.
const REFERENCE_PREP_S: f64 = 0.23;

use sgnet::evaluate::{load_pair, Pair};

/// The pair the reference was timed on (shared/ref/README.md): a 3DMatch test pair.
const REFERENCE_PAIR: &str = "data/pairs/3dm_kitchen_6to0_geotr";
/// How `bench_pair` names that pair.
const REFERENCE_LABEL: &str = "3dm_kitchen_6to0";

/// The benchmark pair with its ground truth: the 3DMatch pair of the reference's timings when
/// ../shared (or $SGNET_SHARED) holds it, else a synthetic indoor pair of the same kind (fixed
/// seed), whose ratio to the reference is then only indicative. Also says which.
pub fn bench_pair() -> (Pair, sgnet_geom::Rigid, String) {
    if let Some(dir) = sgnet_io::shared_dir(env!("CARGO_MANIFEST_DIR")).map(|s| s.join(REFERENCE_PAIR)) {
        if let (Ok(pair), Ok(gt)) = (load_pair(&dir), sgnet_io::read_transform(dir.join("gt.txt"))) {
            return (pair, sgnet_geom::Rigid::from_rows(&gt), format!("{REFERENCE_LABEL} (the reference's pair)"));
        }
    }
    let mut rng = sgnet_train::trainer::Rng(7351);
    loop {
        if let Some(s) = sgnet_train::synth::synth_pair(sgnet_train::synth::SceneKind::Indoor, &mut rng, 0.4, 0.6) {
            let label =
                format!("synthetic indoor ({} + {} points; no shared data)", s.ref_points.len(), s.src_points.len());
            return ((s.ref_points, s.src_points), s.transform, label);
        }
    }
}

/// The median (0 for no values: a stage that was not timed).
pub(crate) fn median(mut v: Vec<f64>) -> f64 {
    v.sort_by(f64::total_cmp);
    v.get(v.len() / 2).copied().unwrap_or(0.0)
}

pub fn prep(pair: Option<&Path>, runs: usize, json: bool) -> Result<(), CliError> {
    // which pair was timed, said in the output: the reference's pair exists only beside ../shared
    let ((ref_, src), label, is_reference) = match pair {
        Some(d) => (load_pair(d)?, d.display().to_string(), false),
        None => {
            let (p, _, label) = bench_pair();
            let is_reference = label.starts_with(REFERENCE_LABEL);
            (p, label, is_reference)
        }
    };
    let cfg = PyramidConfig::threedmatch();
    let runs = runs.max(1);
    build_pyramid(&ref_, &src, &cfg)?; // warm-up (thread pool, page faults)
    let mut totals = Vec::new();
    let mut steps: Vec<StepTimes> = Vec::new();
    let mut counts = Vec::new();
    for _ in 0..runs {
        let t = Instant::now();
        let (p, s) = build_pyramid(&ref_, &src, &cfg)?;
        totals.push(t.elapsed().as_secs_f64());
        steps.push(s);
        counts = p.lengths.iter().map(|l| l[0] + l[1]).collect();
    }
    let med = |f: fn(&StepTimes) -> f64| median(steps.iter().map(f).collect());
    let total = median(totals.clone());
    let threads = rayon::current_num_threads();
    if json {
        let v = serde_json::json!({
            "total_s": total,
            "steps": {
                "subsample_s": med(|s| s.subsample_s),
                "neighbors_s": med(|s| s.neighbors_s),
                "subsampling_s": med(|s| s.subsampling_s),
                "upsampling_s": med(|s| s.upsampling_s),
            },
            "runs": runs,
            "threads": threads,
            "points_per_level": counts,
            "pair": label,
            "reference_pair": is_reference,
            "input_points": [ref_.len(), src.len()],
            "reference_s": REFERENCE_PREP_S,
            "ratio_to_reference": total / REFERENCE_PREP_S,
        });
        println!("{v}");
    } else {
        println!(
            "pyramid (3DMatch config, 4 levels, limits {:?}) on {label}, {} + {} points, {threads} threads, median of {runs}:",
            cfg.neighbor_limits,
            ref_.len(),
            src.len()
        );
        println!("  points per level   {counts:?}");
        println!("  voxel subsampling  {:8.4} s", med(|s| s.subsample_s));
        println!("  neighbors          {:8.4} s", med(|s| s.neighbors_s));
        println!("  subsampling        {:8.4} s", med(|s| s.subsampling_s));
        println!("  upsampling         {:8.4} s", med(|s| s.upsampling_s));
        println!(
            "  total              {total:8.4} s  ({:.2}× the reference's {REFERENCE_PREP_S} s)",
            total / REFERENCE_PREP_S
        );
    }
    Ok(())
}

/// Peak resident set size of this process in MB (Linux `VmHWM`), if known.
pub fn peak_rss_mb() -> Option<f64> {
    let s = std::fs::read_to_string("/proc/self/status").ok()?;
    let line = s.lines().find(|l| l.starts_with("VmHWM:"))?;
    let kb: f64 = line.split_whitespace().nth(1)?.parse().ok()?;
    Some(kb / 1024.0)
}

/// shared/ref/README.md: the PyTorch reference, full-size 3DMatch config, 2 threads.
const REFERENCE_INFER_S: f64 = 7.43;

/// `sgnet bench [--config C | --weights W]`: the full network with random weights (fixed seed),
/// or trained ones, on the benchmark pair (`bench_pair`).
pub fn network(config: &str, weights: Option<&Path>, runs: usize, json: bool, backend: &str) -> Result<(), CliError> {
    let device = sgnet::device::device(backend)?;
    device.seed(7351);
    let (model, cfg) = match weights {
        Some(w) => {
            let l = sgnet::weights::load_model(Some(w), None, &device)?;
            (l.model, l.config)
        }
        None => {
            let cfg = sgnet_model::config::ModelConfig::load(config)?;
            (sgnet_model::geotr::GeoTransformer::new(&cfg, &device), cfg)
        }
    };
    let (ref_, src) = bench_pair().0;
    let v0 = cfg.backbone.init_voxel_size;
    let (ref_, src) = (sgnet::pipeline::prepare_cloud(&ref_, v0), sgnet::pipeline::prepare_cloud(&src, v0));
    sgnet::pipeline::register(&model, &cfg, &ref_, &src, &device)?; // warm-up
    let mut all = Vec::new();
    for _ in 0..runs.max(1) {
        all.push(sgnet::pipeline::register(&model, &cfg, &ref_, &src, &device)?.timings);
    }
    let med = |f: fn(&sgnet::Timings) -> f64| median(all.iter().map(f).collect());
    let stages = [
        ("preprocess", med(|t| t.preprocess)),
        ("backbone", med(|t| t.network.backbone + t.network.decoder)),
        ("geometric_embedding", med(|t| t.network.geometric_embedding)),
        ("attention", med(|t| t.network.attention)),
        ("matching", med(|t| t.network.matching)),
        ("sinkhorn", med(|t| t.network.sinkhorn)),
        ("lgr", med(|t| t.lgr)),
        // SGN's modules (0 in GEO mode); AUG overlaps the backbone, so it is not part of the sum
        ("aug", med(|t| t.network.aug)),
        ("hse", med(|t| t.network.hse)),
        ("hotr", med(|t| t.network.hotr)),
    ];
    let total = med(|t| t.total);
    let rss = peak_rss_mb();
    let gpu = device_memory_mb(&device);
    if json {
        let st: serde_json::Map<String, serde_json::Value> =
            stages.iter().map(|(k, v)| (k.to_string(), serde_json::json!(v))).collect();
        let v = serde_json::json!({
            "config": cfg.name,
            "weights": weights.map(|w| w.display().to_string()),
            "backend": backend,
            "device_memory_mb": gpu,
            "total_s": total,
            "stages": st,
            "peak_rss_mb": rss,
            "runs": runs.max(1),
            "threads": rayon::current_num_threads(),
            "reference_s": REFERENCE_INFER_S,
            "ratio_to_reference": total / REFERENCE_INFER_S,
        });
        println!("{v}");
    } else {
        println!(
            "network benchmark: config {}, backend {backend}, {}, benchmark pair ({} + {} points), median of {}:",
            cfg.name,
            weights.map_or("random weights".to_string(), |w| format!("weights {}", w.display())),
            ref_.len(),
            src.len(),
            runs.max(1)
        );
        for (k, v) in stages {
            println!("  {k:<20} {v:8.3} s");
        }
        println!(
            "  {:<20} {total:8.3} s  ({:.2}× the PyTorch reference's {REFERENCE_INFER_S} s)",
            "total",
            total / REFERENCE_INFER_S
        );
        if let Some(r) = rss {
            println!("  peak RSS             {r:8.0} MB");
        }
        if let Some(g) = gpu {
            println!("  device memory        {g:8.0} MB reserved");
        }
    }
    Ok(())
}

/// What the device's allocator holds, in MB (GPU backends; `None` on flex). Pools keep their
/// pages, so after a run this is close to the run's peak.
pub fn device_memory_mb(device: &burn::prelude::Device) -> Option<f64> {
    device.memory_pool_usage().map(|u| u.bytes_reserved as f64 / 1e6)
}

/// `sgnet calibrate`: neighbour limits of the model's pyramid on the given pairs, each brought to
/// the input resolution first (GeoTransformer calibrates on its augmented training set).
pub fn calibrate(pairs: &[std::path::PathBuf], config: &str) -> Result<(), CliError> {
    let cfg = sgnet_model::config::ModelConfig::load(config)?;
    let v0 = cfg.backbone.init_voxel_size;
    let mut data = Vec::new();
    for p in pairs {
        let (r, s) = load_pair(p)?;
        data.push((sgnet::pipeline::prepare_cloud(&r, v0), sgnet::pipeline::prepare_cloud(&s, v0)));
    }
    let mut pc = cfg.pyramid();
    pc.neighbor_limits = vec![0; pc.num_stages];
    let limits = sgnet_geom::calibrate_neighbor_limits(data, &pc, 0.8, 2000)?;
    println!("neighbor_limits = {limits:?}");
    Ok(())
}

/// `sgnet bench --components`: per-component times like the paper's runtime table (AUG, HOTR,
/// HSE, attention, decoder), SGN mode against GEO mode on the benchmark pair (`bench_pair`), random weights.
pub fn components(config: &str, runs: usize, json: bool) -> Result<(), CliError> {
    use burn::prelude::*;
    let cfg = sgnet_model::config::ModelConfig::load(config)?;
    let mut geo = cfg.clone();
    geo.sgn.use_aug = false;
    geo.sgn.use_hse = false;
    geo.sgn.use_hotr = false;
    geo.geotransformer.input_dim = geo.backbone.coarse_dim();
    let device = Device::flex();
    let (ref_, src) = bench_pair().0;
    let v0 = cfg.backbone.init_voxel_size;
    let (ref_, src) = (sgnet::pipeline::prepare_cloud(&ref_, v0), sgnet::pipeline::prepare_cloud(&src, v0));
    let time = |c: &sgnet_model::config::ModelConfig| -> Result<sgnet::Timings, CliError> {
        device.seed(7351);
        let model = sgnet_model::geotr::GeoTransformer::new(c, &device);
        sgnet::pipeline::register(&model, c, &ref_, &src, &device)?;
        let mut all = Vec::new();
        for _ in 0..runs.max(1) {
            all.push(sgnet::pipeline::register(&model, c, &ref_, &src, &device)?);
        }
        all.sort_by(|a, b| a.timings.total.total_cmp(&b.timings.total));
        Ok(all.swap_remove(all.len() / 2).timings)
    };
    let g = time(&geo)?;
    let s = time(&cfg)?;
    let extra = s.network.aug + s.network.hse + s.network.hotr;
    let rows = [
        ("AUG", s.network.aug),
        ("HOTR", s.network.hotr),
        ("HSE", s.network.hse),
        ("attention", s.network.attention + s.network.geometric_embedding),
        ("decoder", s.network.decoder),
        ("backbone", s.network.backbone),
        ("sinkhorn+LGR", s.network.sinkhorn + s.lgr),
    ];
    let rss = peak_rss_mb();
    if json {
        let comp: serde_json::Map<String, serde_json::Value> =
            rows.iter().map(|(k, v)| (k.to_string(), serde_json::json!(v))).collect();
        println!(
            "{}",
            serde_json::json!({
                "config": cfg.name, "components": comp, "sgn_total_s": s.total, "geo_total_s": g.total,
                "added_s": extra, "added_ratio": extra / g.total, "total_ratio": s.total / g.total, "peak_rss_mb": rss,
            })
        );
    } else {
        println!(
            "components of {} on the benchmark pair (`bench_pair`) (random weights, median of {}):",
            cfg.name,
            runs.max(1)
        );
        for (k, v) in rows {
            println!("  {k:<14} {:8.1} ms", v * 1e3);
        }
        println!(
            "  total SGN {:.3} s, GEO {:.3} s ({:.2}×): AUG+HOTR+HSE take {:.0}% of GEO's time (AUG runs beside \
             the backbone)",
            s.total,
            g.total,
            s.total / g.total,
            100.0 * extra / g.total
        );
        if let Some(r) = rss {
            println!("  peak RSS {r:.0} MB");
        }
    }
    Ok(())
}
