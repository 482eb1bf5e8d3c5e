//! The registration pipeline (SPEC §6.6): input resolution → pyramid → network → LGR. No ground
//! truth anywhere on this path.

use burn::prelude::*;
use sgnet_geom::{build_pyramid, grid_subsample, PyramidError, Rigid};
use sgnet_model::config::ModelConfig;
use sgnet_model::geotr::GeoTransformer;
use sgnet_model::nn::to_vec;
use sgnet_reg::{local_to_global_registration, LgrConfig, PatchPairs};
use std::time::Instant;

#[derive(Debug, thiserror::Error)]
pub enum PipelineError {
    #[error(transparent)]
    Pyramid(#[from] PyramidError),
    #[error(
        "the {cloud} cloud has {nodes} superpoints after preprocessing; at least {needed} are needed \
         (is the cloud in the model's units? try a smaller voxel or a config with fewer stages)"
    )]
    TooFewSuperpoints { cloud: &'static str, nodes: usize, needed: usize },
    #[error(
        "the {cloud} cloud has {nodes} superpoints (more than {max}: the N²·d geometric embedding would not \
         fit in memory); use --scale auto or a smaller --scale, or crop the cloud"
    )]
    TooManySuperpoints { cloud: &'static str, nodes: usize, max: usize },
}

/// Above this many superpoints per cloud the pairwise embedding (N²·d floats) gets too large.
pub const MAX_SUPERPOINTS: usize = 4000;

/// Seconds per stage (SPEC §6.6 order): preprocessing, the network's stages, LGR.
#[derive(Debug, Clone, Default, serde::Serialize, serde::Deserialize)]
pub struct Timings {
    pub preprocess: f64,
    #[serde(flatten)]
    pub network: sgnet_model::geotr::StageTimes,
    pub lgr: f64,
    /// The classical path (FPFH + SC²), when it ran.
    pub fpfh: f64,
    /// The shared verification of every candidate pose.
    pub verify: f64,
    /// The refinement of the kept pose (`--refine`), its verification included.
    pub refine: f64,
    pub total: f64,
}

/// The result of one registration.
#[derive(Debug, Clone)]
pub struct Registration {
    /// Maps src into the ref frame.
    pub transform: Rigid,
    pub ref_corr_points: Vec<[f32; 3]>,
    pub src_corr_points: Vec<[f32; 3]>,
    pub corr_scores: Vec<f32>,
    pub num_superpoint_correspondences: usize,
    /// The superpoint correspondences behind the patch pairs: (ref, src) superpoint indices.
    pub superpoint_pairs: Vec<[u32; 2]>,
    /// Superpoints per cloud: [ref, src].
    pub superpoints: [usize; 2],
    /// Fraction of the dense correspondences that the final transform explains (0..1).
    pub confidence: f64,
    pub timings: Timings,
}

pub use sgnet_geom::stats::{SUPERPOINT_RANGE, SUPERPOINT_TARGET};

/// The factor α by which both clouds are multiplied so that they reach the model at its trained
/// scale ([`sgnet_geom::stats::scale_for_superpoints`] at the config's superpoint voxel): objects
/// in millimetres grow, long-range LiDAR shrinks. The transform found in scaled coordinates maps
/// back exactly: R unchanged, t / α.
pub fn choose_scale(ref_: &[[f32; 3]], src: &[[f32; 3]], cfg: &ModelConfig) -> f64 {
    sgnet_geom::stats::scale_for_superpoints(ref_, src, cfg.superpoint_voxel())
}

/// Multiplies coordinates by `scale`.
pub fn scale_points(points: &[[f32; 3]], scale: f64) -> Vec<[f32; 3]> {
    if scale == 1.0 {
        return points.to_vec();
    }
    points
        .iter()
        .map(|p| [(p[0] as f64 * scale) as f32, (p[1] as f64 * scale) as f32, (p[2] as f64 * scale) as f32])
        .collect()
}

/// Share of points a v₀ grid may merge before a cloud counts as denser than the model's input.
pub const ALREADY_VOXELIZED_RATIO: f64 = 0.9;

/// Brings a cloud to the model's input resolution v₀. A cloud already at v₀ — a 3DMatch fragment,
/// voxelized by its producer with another grid origin, keeps ~97% of its points under our grid —
/// passes unchanged, as the reference never re-subsamples level 0; a denser cloud is
/// grid-subsampled at v₀.
pub fn prepare_cloud(points: &[[f32; 3]], voxel_size: f64) -> Vec<[f32; 3]> {
    let sub = grid_subsample(points, voxel_size as f32, sgnet_geom::VoxelOrder::Reference);
    if sub.len() as f64 >= ALREADY_VOXELIZED_RATIO * points.len() as f64 {
        points.to_vec()
    } else {
        sub
    }
}

pub fn lgr_config(cfg: &ModelConfig) -> LgrConfig {
    let f = &cfg.fine_matching;
    LgrConfig {
        topk: f.topk,
        acceptance_radius: f.acceptance_radius,
        mutual: f.mutual,
        confidence_threshold: f.confidence_threshold,
        correspondence_threshold: f.correspondence_threshold,
        correspondence_limit: f.correspondence_limit,
        num_refinement_steps: f.num_refinement_steps,
    }
}

/// Registers `src` onto `ref_` (both already at the model's input resolution, see [`prepare_cloud`]).
pub fn register(
    model: &GeoTransformer,
    cfg: &ModelConfig,
    ref_: &[[f32; 3]],
    src: &[[f32; 3]],
    device: &Device,
) -> Result<Registration, PipelineError> {
    let t_all = Instant::now();
    let t = Instant::now();
    let (pyramid, _) = build_pyramid(ref_, src, &cfg.pyramid())?;
    let s = cfg.backbone.num_stages;
    for (c, name) in [(0, "ref"), (1, "src")] {
        let nodes = pyramid.lengths[s - 1][c];
        if nodes < 1 {
            return Err(PipelineError::TooFewSuperpoints { cloud: name, nodes, needed: 1 });
        }
        if nodes > MAX_SUPERPOINTS {
            return Err(PipelineError::TooManySuperpoints { cloud: name, nodes, max: MAX_SUPERPOINTS });
        }
    }
    let [nr_f, ns_f] = pyramid.lengths[1];
    let k = cfg.matching.num_points_in_patch;
    if nr_f < k || ns_f < k {
        return Err(PipelineError::TooFewSuperpoints {
            cloud: if nr_f < k { "ref" } else { "src" },
            nodes: nr_f.min(ns_f),
            needed: k,
        });
    }
    let preprocess = t.elapsed().as_secs_f64();
    let out = model.forward(cfg, &pyramid, device);
    let t = Instant::now();
    let k1 = out.k + 1;
    let b = out.node_corr.ref_indices.len();
    let ms = to_vec(out.matching_scores.clone());
    let mut scores = Vec::with_capacity(b * out.k * out.k);
    for p in 0..b {
        for i in 0..out.k {
            scores.extend_from_slice(&ms[(p * k1 + i) * k1..(p * k1 + i) * k1 + out.k]);
        }
    }
    let pairs = PatchPairs {
        b,
        k_ref: out.k,
        k_src: out.k,
        ref_points: &out.ref_knn_points,
        src_points: &out.src_knn_points,
        ref_masks: &out.ref_knn_masks,
        src_masks: &out.src_knn_masks,
        log_scores: &scores,
    };
    let lgr = local_to_global_registration(&pairs, &lgr_config(cfg));
    let lgr_s = t.elapsed().as_secs_f64();
    let n = lgr.ref_corr_points.len();
    Ok(Registration {
        transform: lgr.transform,
        confidence: if n > 0 { lgr.num_inliers as f64 / n as f64 } else { 0.0 },
        ref_corr_points: lgr.ref_corr_points,
        src_corr_points: lgr.src_corr_points,
        corr_scores: lgr.corr_scores,
        num_superpoint_correspondences: b,
        superpoint_pairs: out
            .node_corr
            .ref_indices
            .iter()
            .zip(&out.node_corr.src_indices)
            .map(|(r, s)| [*r, *s])
            .collect(),
        superpoints: pyramid.lengths[s - 1],
        timings: Timings {
            preprocess,
            network: out.times.clone(),
            lgr: lgr_s,
            total: t_all.elapsed().as_secs_f64(),
            ..Default::default()
        },
    })
}

/// Refinement by point-to-plane ICP from the network's pose on the caller's clouds, with
/// correspondences within 2 input voxels (in the caller's units: `v0 / scale`). The transform is
/// replaced on success; an ICP failure leaves it and is returned as the error.
pub fn refine_icp(
    transform: &mut Rigid,
    src: &[[f32; 3]],
    tgt: &[[f32; 3]],
    v0: f64,
    scale: f64,
) -> Result<sgnet_reg::IcpResult, sgnet_reg::IcpError> {
    let icfg = sgnet_reg::IcpConfig { max_correspondence_distance: (2.0 * v0 / scale) as f32, ..Default::default() };
    let res = sgnet_reg::icp_point_to_plane(src, tgt, transform, &icfg)?;
    *transform = res.transform;
    Ok(res)
}
