//! `sgnet register SRC TGT`: arguments in, the transform out (text or JSON, optionally written);
//! the registration is `sgnet::Registrar`.

use crate::CliError;
use sgnet::{Refine, Registrar, Scale};
use sgnet_io::{read_point_cloud_with, write_ply, write_transform, ReadOptions, TransformFormat};
use std::path::PathBuf;

#[derive(clap::Args)]
pub struct RegisterArgs {
    /// Source cloud (the one that moves).
    pub src: PathBuf,
    /// Target cloud (the reference frame).
    pub tgt: PathBuf,
    /// Write the 4×4 transform here (text; `.json` for JSON).
    #[arg(long)]
    pub out: Option<PathBuf>,
    /// Write the source moved into the target frame as binary PLY.
    #[arg(long)]
    pub aligned: Option<PathBuf>,
    /// Print one JSON object instead of text.
    #[arg(long)]
    pub json: bool,
    /// Skip points with NaN/inf coordinates instead of failing.
    #[arg(long)]
    pub drop_invalid: bool,
    /// Scale applied to both clouds before registration: `auto` (bring them to the model's trained
    /// superpoint density; 1 for data like the training data) or a factor.
    #[arg(long, default_value = "auto")]
    pub scale: String,
    /// Input resolution in the clouds' own units (overrides --scale): the clouds are scaled so
    /// that this voxel becomes the model's input voxel.
    #[arg(long)]
    pub voxel: Option<f64>,
    /// Refine the kept pose: `fine` (multi-scale point-to-plane ICP down to the full-resolution
    /// clouds, kept only as a refinement), `none`, or `icp` (one ICP at the method's resolution).
    #[arg(long, value_parser = ["fine", "none", "icp"], default_value = "fine")]
    pub refine: String,
    /// Write an interactive page of the registration (before / after, correspondences, scores).
    #[arg(long)]
    pub html: Option<PathBuf>,
    /// Points the page keeps over both clouds (voxel-decimated beyond).
    #[arg(long, default_value_t = sgnet::page::DEFAULT_POINTS)]
    pub html_points: usize,
    #[command(flatten)]
    pub m: MethodArgs,
}

/// How pairs are registered: shared by `register` and `reconstruct`.
#[derive(clap::Args)]
pub struct MethodArgs {
    /// Checkpoint: official GeoTransformer .pth.tar, safetensors with official keys, or .bpk
    /// (default: the bundled weights, or $SGNET_WEIGHTS).
    #[arg(long)]
    pub weights: Option<PathBuf>,
    /// Model configuration: 3dmatch, kitti, small, sgnet-* or a TOML file (default: the one the
    /// checkpoint carries, or the built-in one its parameters fit).
    #[arg(long)]
    pub config: Option<String>,
    /// auto (default): FPFH + SC², and the network too unless that pose verifies; the better
    /// verified pose is kept. sgnet: the paper's pipeline. fpfh: FPFH + SC²-PCR only.
    #[arg(long, value_parser = ["auto", "sgnet", "fpfh"], default_value = "auto")]
    pub method: String,
    /// The estimator on the network's correspondences: lgr (the paper's) or sc2 (SC²-PCR).
    #[arg(long, value_parser = ["lgr", "sc2"], default_value = "lgr")]
    pub estimator: String,
    /// Sign of the classical path's normals: centroid (the same at any pose), origin (each
    /// cloud's sensor at its origin: raw scans, 3DMatch fragments), none.
    #[arg(long, value_parser = ["centroid", "origin", "none"], default_value = "centroid")]
    pub normals: String,
    /// The classical path's wider search where its first pose verifies below 0.25: wide (sc2_knn +
    /// ransac_mutual + ransac_knn), none, or generators joined by '+' (those, sc2_mutual, and MAC's
    /// maximal cliques: mac_mutual, mac_knn; `wide+mac_knn` adds one to the default).
    #[arg(long, default_value = "wide")]
    pub search: String,
    /// Below this confidence (the shared verification: overlap of the two clouds after the pose)
    /// the registration is reported as failed.
    #[arg(long, default_value_t = sgnet::MIN_CONFIDENCE)]
    pub min_confidence: f64,
    /// Compute backend: flex (CPU), or wgpu / cuda / tch when compiled in.
    #[arg(long, default_value = "flex")]
    pub backend: String,
}

impl MethodArgs {
    /// A registrar builder with these settings.
    pub fn builder(&self) -> Result<sgnet::RegistrarBuilder, CliError> {
        let usage = |e: sgnet::Error| CliError::Usage(format!("--{e}"));
        let mut b = Registrar::builder()
            .backend(&self.backend)
            .method(self.method.parse().map_err(usage)?)
            .estimator(self.estimator.parse().map_err(usage)?)
            .normals(self.normals.parse().map_err(usage)?)
            .search(self.search.parse().map_err(usage)?)
            .min_confidence(self.min_confidence);
        if let Some(w) = &self.weights {
            b = b.weights(w);
        }
        if let Some(c) = &self.config {
            b = b.config(c);
        }
        Ok(b)
    }
}

pub fn run(a: RegisterArgs) -> Result<(), CliError> {
    if let Some(v) = a.voxel.filter(|v| !(v.is_finite() && *v > 0.0)) {
        return Err(CliError::Usage(format!("--voxel {v}: expected a positive size in the clouds' units")));
    }
    let scale = match a.voxel {
        Some(v) => Scale::Voxel(v),
        None => a.scale.parse().map_err(|e: sgnet::Error| CliError::Usage(format!("--{e}")))?,
    };
    let opts = ReadOptions { drop_non_finite: a.drop_invalid, ..Default::default() };
    let src = read_point_cloud_with(&a.src, opts)?.points;
    let tgt = read_point_cloud_with(&a.tgt, opts)?.points;
    let refine: Refine = a.refine.parse().map_err(|e: sgnet::Error| CliError::Usage(format!("--{e}")))?;
    let b = a.m.builder()?.scale(scale).refine(refine);
    let reg = b.build()?;
    let cfg = reg.config();
    let (lo, hi) = sgnet::pipeline::SUPERPOINT_RANGE;
    let (low, high) = sgnet_geom::stats::trained_superpoint_range(src.len().min(tgt.len()));
    let r = reg.register(&src, &tgt)?;
    let (s_nodes, t_nodes) = r.superpoints;
    let network_ran = r.candidates.iter().any(|c| c.method == sgnet::Method::Sgnet);
    if network_ran && [s_nodes, t_nodes].iter().any(|&n| n < low || n > high) {
        eprintln!(
            "warning: {t_nodes} / {s_nodes} superpoints (target / source) lie outside the range the model was \
             trained with ({lo}–{hi}); pass --scale to change the input scale"
        );
    }
    for (m, why) in &r.skipped {
        eprintln!("note: {m} did not run: {why}");
    }
    if let Some(why) = &r.refinement_skipped {
        eprintln!("note: --refine {} kept the pose before it: {why}", a.refine);
    }
    let m = r.matrix();
    if let Some(out) = &a.out {
        let fmt =
            if out.extension().is_some_and(|e| e == "json") { TransformFormat::Json } else { TransformFormat::Text };
        write_transform(out, &m, fmt)?;
    }
    if let Some(p) = &a.aligned {
        write_ply(p, &r.transform.apply_all(&src))?;
    }
    if let Some(p) = &a.html {
        let (t, title) = (std::time::Instant::now(), format!("{} → {}", a.src.display(), a.tgt.display()));
        let stats = crate::html_cmd::write_registration(p, &title, &reg, (&src, &tgt), &r, None, a.html_points)?;
        crate::html_cmd::report("page", p, &stats, t.elapsed().as_secs_f64());
    }
    let v0 = cfg.backbone.init_voxel_size;
    if a.json {
        let v = serde_json::json!({
            "transform": m,
            "num_correspondences": r.src_corr_points.len(),
            "num_superpoint_correspondences": r.num_superpoint_correspondences,
            "confidence": r.confidence,
            "method": r.method,
            "verification": r.verification,
            "candidates": r.candidates,
            "skipped": r.skipped.iter().map(|(m, why)| serde_json::json!({ "method": m, "reason": why })).collect::<Vec<_>>(),
            "inlier_ratio": r.inlier_ratio,
            "time_s": r.timings.total,
            "status": r.status.as_str(),
            "failure_reason": r.status.reason(),
            "refinement": r.refinement,
            "search": r.search,
            "scale": r.scale,
            "input_voxel": v0 / r.scale,
            "config": cfg.name,
            "timings": r.timings,
            "input_points": { "src": r.input_points.0, "tgt": r.input_points.1 },
        });
        println!("{v}");
    } else {
        println!("transform (src → tgt):");
        for row in &m {
            println!("  {:>12.8} {:>12.8} {:>12.8} {:>12.8}", row[0], row[1], row[2], row[3]);
        }
        println!("method           {} (kept)", r.method);
        for c in &r.candidates {
            println!(
                "  {:<6} confidence {:.3} (overlap {:.1}%, inlier RMSE {:.4}) in {:.2} s",
                c.method.as_str(),
                c.verification.confidence,
                100.0 * c.verification.fitness,
                c.verification.overlap.inlier_rmse,
                c.time_s
            );
        }
        if r.method == sgnet::Method::Sgnet {
            println!(
                "correspondences  {} (from {} superpoint pairs)",
                r.src_corr_points.len(),
                r.num_superpoint_correspondences
            );
        } else {
            let inliers = r.corr_scores.iter().filter(|&&c| c > 0.0).count();
            println!("correspondences  {} FPFH matches, {inliers} SC² inliers", r.src_corr_points.len());
        }
        println!("confidence       {:.3}", r.confidence);
        if let Some(rv) = r.verification.rival {
            println!(
                "rival pose       confidence {:.3} (rival ratio {:.2}), turned {:.1}° and moved {:.4} from it",
                rv.confidence, rv.ratio, rv.rotation_deg, rv.displacement
            );
        }
        if let Some(why) = r.status.reason() {
            println!("registration failed: {why}");
        }
        if network_ran && r.scale != 1.0 {
            println!(
                "scale            {:.4} (clouds multiplied before registration, i.e. input voxel {:.4} in your units; --scale/--voxel override)",
                r.scale,
                v0 / r.scale
            );
        }
        println!("time             {:.2} s", r.timings.total);
    }
    Ok(())
}
