//! `sgnet register SRC TGT`: read any format, bring both clouds to the model's input resolution,
//! register, print (and optionally write) the transform.

use crate::CliError;
use sgnet_io::{read_point_cloud_with, write_ply, write_transform, ReadOptions, TransformFormat};
use sgnet_model::config::ModelConfig;
use sgnet_model::geotr::GeoTransformer;
use std::path::PathBuf;

#[derive(clap::Args)]
pub struct RegisterArgs {
    /// Source cloud (the one that moves).
    pub src: PathBuf,
    /// Target cloud (the reference frame).
    pub tgt: PathBuf,
    /// Checkpoint: official GeoTransformer .pth.tar, safetensors with official keys, or .bpk
    /// (default: the bundled weights, or $SGNET_WEIGHTS).
    #[arg(long)]
    pub weights: Option<PathBuf>,
    /// Model configuration: 3dmatch, kitti, small, sgnet-* or a TOML file (default: 3dmatch with
    /// --weights, the bundled model's configuration without).
    #[arg(long)]
    pub config: Option<String>,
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
    /// Refine the result: `icp` runs point-to-plane ICP from the network's pose.
    #[arg(long, value_parser = ["none", "icp"], default_value = "none")]
    pub refine: String,
    /// Below this confidence (share of correspondences the pose explains) the registration is
    /// reported as failed.
    #[arg(long, default_value_t = 0.1)]
    pub min_confidence: f64,
    /// Compute backend: flex (CPU), or wgpu / cuda / tch when compiled in.
    #[arg(long, default_value = "flex")]
    pub backend: String,
}

pub fn run(a: RegisterArgs) -> Result<(), CliError> {
    let (weights, default_cfg) = match a.weights {
        Some(w) => (w, "3dmatch".to_string()),
        None => sgnet::bundled_weights().ok_or_else(|| {
            CliError::Usage(
                "--weights is required (no bundled weights in this checkout): pass a GeoTransformer checkpoint (.pth.tar, .safetensors or .bpk)".into(),
            )
        })?,
    };
    let cfg = ModelConfig::load(a.config.as_deref().unwrap_or(&default_cfg))?;
    let opts = ReadOptions { drop_non_finite: a.drop_invalid, ..Default::default() };
    let src = read_point_cloud_with(&a.src, opts)?;
    let tgt = read_point_cloud_with(&a.tgt, opts)?;
    let device = sgnet::device::device(&a.backend).map_err(CliError::Usage)?;
    let model = GeoTransformer::load(&cfg, &weights, &device)?;
    let v0 = cfg.backbone.init_voxel_size;
    if let Some(v) = a.voxel.filter(|v| !(v.is_finite() && *v > 0.0)) {
        return Err(CliError::Usage(format!("--voxel {v}: expected a positive size in the clouds' units")));
    }
    let scale = match (a.voxel, a.scale.as_str()) {
        (Some(v), _) => v0 / v,
        (None, "auto") => sgnet::pipeline::choose_scale(&tgt.points, &src.points, &cfg),
        (None, s) => s
            .parse::<f64>()
            .ok()
            .filter(|x| x.is_finite() && *x > 0.0)
            .ok_or_else(|| CliError::Usage(format!("--scale {s:?}: expected `auto` or a positive number")))?,
    };
    let src_in = sgnet::prepare_cloud(&sgnet::pipeline::scale_points(&src.points, scale), v0);
    let tgt_in = sgnet::prepare_cloud(&sgnet::pipeline::scale_points(&tgt.points, scale), v0);
    let (lo, hi) = sgnet::pipeline::SUPERPOINT_RANGE;
    let sp = cfg.backbone.init_voxel_size * (1u64 << (cfg.backbone.num_stages - 1)) as f64;
    let nodes =
        [&tgt_in, &src_in].map(|c| sgnet_geom::grid_subsample(c, sp as f32, sgnet_geom::VoxelOrder::Sorted).len());
    if nodes.iter().any(|&n| n < lo.min(c_min(&tgt_in, &src_in)) || n > hi) {
        eprintln!(
            "warning: {} / {} superpoints (target / source) lie outside the range the model was trained with ({lo}–{hi}); \
             pass --scale to change the input scale",
            nodes[0], nodes[1]
        );
    }
    let mut r = sgnet::register(&model, &cfg, &tgt_in, &src_in, &device)?;
    r.transform.translation /= scale;
    let mut refined = None;
    if a.refine == "icp" {
        match sgnet::pipeline::refine_icp(&mut r, &src.points, &tgt.points, v0, scale) {
            Ok(res) => {
                refined = Some(
                    serde_json::json!({ "fitness": res.fitness, "inlier_rmse": res.inlier_rmse, "iterations": res.iterations, "converged": res.converged }),
                );
            }
            Err(e) => eprintln!("warning: ICP refinement skipped: {e}"),
        }
    }
    let failed = if r.ref_corr_points.len() < 3 {
        Some("fewer than 3 dense correspondences".to_string())
    } else if r.confidence < a.min_confidence {
        Some(format!(
            "confidence {:.3} below {:.3}: the pose explains too few correspondences",
            r.confidence, a.min_confidence
        ))
    } else {
        None
    };
    let m = r.transform.to_rows();
    if let Some(out) = &a.out {
        let fmt =
            if out.extension().is_some_and(|e| e == "json") { TransformFormat::Json } else { TransformFormat::Text };
        write_transform(out, &m, fmt)?;
    }
    if let Some(p) = &a.aligned {
        write_ply(p, &r.transform.apply_all(&src.points))?;
    }
    if a.json {
        let v = serde_json::json!({
            "transform": m,
            "num_correspondences": r.ref_corr_points.len(),
            "num_superpoint_correspondences": r.num_superpoint_correspondences,
            "confidence": r.confidence,
            "time_s": r.timings.total,
            "status": if failed.is_some() { "failed" } else { "ok" },
            "failure_reason": failed,
            "refinement": refined,
            "scale": scale,
            "input_voxel": v0 / scale,
            "timings": r.timings,
            "input_points": { "src": src_in.len(), "tgt": tgt_in.len() },
        });
        println!("{v}");
    } else {
        println!("transform (src → tgt):");
        for row in &m {
            println!("  {:>12.8} {:>12.8} {:>12.8} {:>12.8}", row[0], row[1], row[2], row[3]);
        }
        println!(
            "correspondences  {} (from {} superpoint pairs)",
            r.ref_corr_points.len(),
            r.num_superpoint_correspondences
        );
        println!("confidence       {:.3}", r.confidence);
        if let Some(why) = &failed {
            println!("registration failed: {why}");
        }
        if scale != 1.0 {
            println!(
                "scale            {scale:.4} (clouds multiplied before registration, i.e. input voxel {:.4} in your units; --scale/--voxel override)",
                v0 / scale
            );
        }
        println!("time             {:.2} s", r.timings.total);
    }
    Ok(())
}

/// The lower superpoint bound for sparse clouds (see `choose_scale`).
fn c_min(a: &[[f32; 3]], b: &[[f32; 3]]) -> usize {
    (a.len().min(b.len()) / 40).max(8)
}
