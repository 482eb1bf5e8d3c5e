//! Global registration without learned parameters: voxel grid → PCA normals → FPFH (Rusu et al.,
//! ICRA 2009) → mutual nearest neighbours in feature space → SC²-PCR (Chen et al., CVPR 2022).
//! Every radius is a multiple of the voxel, so the path works in any unit and at any pose (FPFH
//! is rotation invariant).

use crate::matching::{match_features, MatchConfig};
use crate::sc2::{Sc2Config, Sc2Pcr};
use crate::{Estimate, EstimateError, Estimator};
use sgnet_geom::fpfh::compute_fpfh;
use sgnet_geom::{estimate_normals, grid_subsample, has_normal, HybridSearch, Orientation, VoxelOrder};
use std::time::Instant;

#[derive(Debug, Clone, PartialEq)]
pub struct GlobalConfig {
    /// Grid voxel in the clouds' units; every radius below is a multiple of it.
    pub voxel: f64,
    /// Normals: radius (× voxel) and most neighbours.
    pub normal_radius: f64,
    pub normal_max_nn: usize,
    /// FPFH: radius (× voxel) and most neighbours.
    pub feature_radius: f64,
    pub feature_max_nn: usize,
    pub orientation: Orientation,
    /// SC²'s compatibility and inlier threshold τ (× voxel).
    pub inlier_threshold: f64,
    pub matches: MatchConfig,
    /// SC²'s other settings (its threshold is set from `inlier_threshold`).
    pub sc2: Sc2Config,
}

impl GlobalConfig {
    /// The settings of SC²-PCR's FPFH experiments at this voxel: normals over 2 voxels (30),
    /// FPFH over 5 (100), τ = 2 voxels.
    pub fn at_voxel(voxel: f64) -> Self {
        GlobalConfig {
            voxel,
            normal_radius: 2.0,
            normal_max_nn: 30,
            feature_radius: 5.0,
            feature_max_nn: 100,
            orientation: Orientation::TowardsCentroid,
            inlier_threshold: 2.0,
            matches: MatchConfig::default(),
            sc2: Sc2Config::default(),
        }
    }
}

/// Fewest points with a normal each cloud needs after the voxel grid.
pub const MIN_SURFACE_POINTS: usize = 10;

#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum GlobalError {
    #[error("voxel {0}: expected a positive size in the clouds' units")]
    Voxel(f64),
    #[error(
        "the {cloud} cloud has {with_normal} of {points} points with a surface normal at voxel {voxel:.4} \
         (at least {MIN_SURFACE_POINTS} needed): it is too sparse, or a line, for FPFH; use a larger voxel \
         or a denser scan"
    )]
    NoSurface { cloud: &'static str, with_normal: usize, points: usize, voxel: f64 },
    #[error(transparent)]
    Estimate(#[from] EstimateError),
}

/// Seconds per step.
#[derive(Debug, Clone, Default, PartialEq, serde::Serialize)]
pub struct GlobalTimings {
    pub downsample: f64,
    pub normals: f64,
    pub features: f64,
    pub matching: f64,
    pub estimate: f64,
}

#[derive(Debug, Clone)]
pub struct GlobalResult {
    pub estimate: Estimate,
    /// The matched points (source, target), row i a correspondence; `estimate.inliers` index them.
    pub src_corr_points: Vec<[f32; 3]>,
    pub tgt_corr_points: Vec<[f32; 3]>,
    /// Points after the voxel grid: (source, target).
    pub points: (usize, usize),
    pub timings: GlobalTimings,
}

/// The points that have a normal, their normals and their FPFH.
fn describe(
    points: &[[f32; 3]],
    cfg: &GlobalConfig,
    cloud: &'static str,
    t: &mut GlobalTimings,
) -> Result<(Vec<[f32; 3]>, Vec<sgnet_geom::Fpfh>), GlobalError> {
    let v = cfg.voxel;
    let clock = Instant::now();
    let normals =
        estimate_normals(points, &HybridSearch::new(cfg.normal_radius * v, cfg.normal_max_nn), cfg.orientation);
    t.normals += clock.elapsed().as_secs_f64();
    let clock = Instant::now();
    let feats = compute_fpfh(points, &normals, &HybridSearch::new(cfg.feature_radius * v, cfg.feature_max_nn));
    t.features += clock.elapsed().as_secs_f64();
    let keep: Vec<usize> =
        (0..points.len()).filter(|&i| has_normal(&normals[i]) && feats[i].iter().any(|&x| x > 0.0)).collect();
    if keep.len() < MIN_SURFACE_POINTS {
        return Err(GlobalError::NoSurface { cloud, with_normal: keep.len(), points: points.len(), voxel: v });
    }
    Ok((keep.iter().map(|&i| points[i]).collect(), keep.iter().map(|&i| feats[i]).collect()))
}

/// Registers `src` onto `tgt` by FPFH correspondences and SC²-PCR.
pub fn register_fpfh_sc2(src: &[[f32; 3]], tgt: &[[f32; 3]], cfg: &GlobalConfig) -> Result<GlobalResult, GlobalError> {
    let v = cfg.voxel;
    if !(v.is_finite() && v > 0.0) {
        return Err(GlobalError::Voxel(v));
    }
    let mut timings = GlobalTimings::default();
    let clock = Instant::now();
    let (s, t) = (grid_subsample(src, v as f32, VoxelOrder::Sorted), grid_subsample(tgt, v as f32, VoxelOrder::Sorted));
    timings.downsample = clock.elapsed().as_secs_f64();
    let (sp, sf) = describe(&s, cfg, "source", &mut timings)?;
    let (tp, tf) = describe(&t, cfg, "target", &mut timings)?;
    let clock = Instant::now();
    let matches = match_features(&sf, &tf, &cfg.matches);
    timings.matching = clock.elapsed().as_secs_f64();
    let clock = Instant::now();
    let src_corr: Vec<[f32; 3]> = matches.iter().map(|m| sp[m.0 as usize]).collect();
    let tgt_corr: Vec<[f32; 3]> = matches.iter().map(|m| tp[m.1 as usize]).collect();
    let weights: Vec<f32> = matches.iter().map(|m| 1.0 / (1e-3 + m.2)).collect();
    let sc2 = Sc2Pcr::new(Sc2Config { inlier_threshold: cfg.inlier_threshold * v, ..cfg.sc2.clone() });
    let estimate = sc2.estimate(&src_corr, &tgt_corr, Some(&weights))?;
    timings.estimate = clock.elapsed().as_secs_f64();
    Ok(GlobalResult {
        estimate,
        src_corr_points: src_corr,
        tgt_corr_points: tgt_corr,
        points: (s.len(), t.len()),
        timings,
    })
}
