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
    /// SC²'s next-best distinct poses returned beside its best ([`GlobalResult::alternatives`]):
    /// rivals a verification can hold the kept pose against.
    pub alternatives: usize,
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
            alternatives: 0,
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
    /// Up to [`GlobalConfig::alternatives`] more of SC²'s poses, each proposed 5° or 2τ from
    /// every better one (before its least-squares refinement), best first.
    pub alternatives: Vec<Estimate>,
    /// The matched points (source, target), row i a correspondence; `estimate.inliers` index them.
    pub src_corr_points: Vec<[f32; 3]>,
    pub tgt_corr_points: Vec<[f32; 3]>,
    /// Points after the voxel grid: (source, target).
    pub points: (usize, usize),
    pub timings: GlobalTimings,
}

/// A cloud ready for matching: its points after the voxel grid that have a normal and a non-zero
/// FPFH, with those features. FPFH is rotation invariant, so a described scan moved into another
/// frame ([`Described::moved`]) stays described, and several such scans concatenated
/// ([`Described::extend`]) describe a map whose every part kept its own scan's normal signs.
#[derive(Debug, Clone, Default)]
pub struct Described {
    pub points: Vec<[f32; 3]>,
    pub features: Vec<sgnet_geom::Fpfh>,
    /// Points after the voxel grid (with or without a normal).
    pub gridded: usize,
}

impl Described {
    /// Voxel grid, normals and FPFH of `cloud` at `cfg` (`name` says which cloud in errors).
    pub fn new(cloud: &[[f32; 3]], cfg: &GlobalConfig, name: &'static str) -> Result<Self, GlobalError> {
        let mut t = GlobalTimings::default();
        describe(cloud, cfg, name, &mut t)
    }
    /// The same surface points and features in another frame.
    pub fn moved(&self, pose: &sgnet_geom::Rigid) -> Self {
        Described { points: pose.apply_all(&self.points), features: self.features.clone(), gridded: self.gridded }
    }
    pub fn extend(&mut self, other: &Described) {
        self.points.extend_from_slice(&other.points);
        self.features.extend_from_slice(&other.features);
        self.gridded += other.gridded;
    }
}

/// Voxel grid of `cloud`, then the points that have a normal, and their FPFH.
fn describe(
    cloud: &[[f32; 3]],
    cfg: &GlobalConfig,
    name: &'static str,
    t: &mut GlobalTimings,
) -> Result<Described, GlobalError> {
    let v = cfg.voxel;
    if !(v.is_finite() && v > 0.0) {
        return Err(GlobalError::Voxel(v));
    }
    let clock = Instant::now();
    let points = grid_subsample(cloud, v as f32, VoxelOrder::Sorted);
    t.downsample += clock.elapsed().as_secs_f64();
    let clock = Instant::now();
    let normals =
        estimate_normals(&points, &HybridSearch::new(cfg.normal_radius * v, cfg.normal_max_nn), cfg.orientation);
    t.normals += clock.elapsed().as_secs_f64();
    let clock = Instant::now();
    let feats = compute_fpfh(&points, &normals, &HybridSearch::new(cfg.feature_radius * v, cfg.feature_max_nn));
    t.features += clock.elapsed().as_secs_f64();
    let keep: Vec<usize> =
        (0..points.len()).filter(|&i| has_normal(&normals[i]) && feats[i].iter().any(|&x| x > 0.0)).collect();
    if keep.len() < MIN_SURFACE_POINTS {
        return Err(GlobalError::NoSurface { cloud: name, with_normal: keep.len(), points: points.len(), voxel: v });
    }
    Ok(Described {
        points: keep.iter().map(|&i| points[i]).collect(),
        features: keep.iter().map(|&i| feats[i]).collect(),
        gridded: points.len(),
    })
}

/// Registers `src` onto `tgt` by FPFH correspondences and SC²-PCR.
pub fn register_fpfh_sc2(src: &[[f32; 3]], tgt: &[[f32; 3]], cfg: &GlobalConfig) -> Result<GlobalResult, GlobalError> {
    let mut timings = GlobalTimings::default();
    let s = describe(src, cfg, "source", &mut timings)?;
    let t = describe(tgt, cfg, "target", &mut timings)?;
    let mut r = register_described(&s, &t, cfg)?;
    r.timings = GlobalTimings { matching: r.timings.matching, estimate: r.timings.estimate, ..timings };
    Ok(r)
}

/// The matching and SC²-PCR of [`register_fpfh_sc2`] on clouds already described at `cfg`.
pub fn register_described(src: &Described, tgt: &Described, cfg: &GlobalConfig) -> Result<GlobalResult, GlobalError> {
    let v = cfg.voxel;
    let mut timings = GlobalTimings::default();
    let clock = Instant::now();
    let matches = match_features(&src.features, &tgt.features, &cfg.matches);
    timings.matching = clock.elapsed().as_secs_f64();
    let clock = Instant::now();
    let src_corr: Vec<[f32; 3]> = matches.iter().map(|m| src.points[m.0 as usize]).collect();
    let tgt_corr: Vec<[f32; 3]> = matches.iter().map(|m| tgt.points[m.1 as usize]).collect();
    let weights: Vec<f32> = matches.iter().map(|m| 1.0 / (1e-3 + m.2)).collect();
    let sc2 = Sc2Pcr::new(Sc2Config { inlier_threshold: cfg.inlier_threshold * v, ..cfg.sc2.clone() });
    let mut alternatives = sc2.hypotheses(&src_corr, &tgt_corr, Some(&weights), 1 + cfg.alternatives)?;
    let estimate = alternatives.remove(0);
    timings.estimate = clock.elapsed().as_secs_f64();
    Ok(GlobalResult {
        estimate,
        alternatives,
        src_corr_points: src_corr,
        tgt_corr_points: tgt_corr,
        points: (src.gridded, tgt.gridded),
        timings,
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use sgnet_geom::Rigid;

    /// A curved cap on a 2 cm grid over [−0.5, 0.5]² that a half turn about its centre maps onto
    /// itself (so that FPFH matches support more than one pose), and the same moved by a known
    /// pose.
    #[test]
    fn alternatives_are_sc2s_next_poses_and_leave_its_best_alone() {
        let tgt: Vec<[f32; 3]> = (0..51)
            .flat_map(|i| (0..51).map(move |j| (i as f64 * 0.02 - 0.5, j as f64 * 0.02 - 0.5)))
            .map(|(x, y)| [x as f32, y as f32, (0.08 * (9.0 * x).cos() * (7.0 * y).cos() + 0.2 * x * y) as f32])
            .collect();
        let gt =
            Rigid::from_axis_angle(nalgebra::Vector3::new(0.3, -1.0, 0.2), 0.6, nalgebra::Vector3::new(0.2, 0.1, 0.0));
        let src = gt.inverse().apply_all(&tgt);
        let one = register_fpfh_sc2(&src, &tgt, &GlobalConfig::at_voxel(0.03)).expect("registers");
        assert!(one.alternatives.is_empty());
        let cfg = GlobalConfig { alternatives: 3, ..GlobalConfig::at_voxel(0.03) };
        let more = register_fpfh_sc2(&src, &tgt, &cfg).expect("registers");
        assert_eq!(more.estimate, one.estimate);
        assert!(more.alternatives.len() <= 3);
        let tau = cfg.inlier_threshold * cfg.voxel;
        let all: Vec<&Estimate> = std::iter::once(&more.estimate).chain(&more.alternatives).collect();
        assert!(crate::pose_change(&more.estimate.transform, &gt).0 < 3.0);
        assert!(!more.alternatives.is_empty());
        for (a, x) in all.iter().enumerate() {
            for y in &all[..a] {
                let (deg, dist) = crate::pose_change(&x.transform, &y.transform);
                assert!(deg >= 5.0 || dist >= 2.0 * tau, "alternative {a}: {deg}° {dist}");
            }
        }
    }
}
