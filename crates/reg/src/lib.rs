//! Registration back end without learned parameters.
//!
//! - [`lgr`] — local-to-global registration from patch-pair assignments (SPEC §7).
//! - [`global`] — FPFH + SC²-PCR: a pose from two clouds at any rotation, no learned weights.
//! - [`matching`] — mutual nearest neighbours in descriptor space (FPFH correspondences).
//! - [`sc2`] — SC²-PCR, a robust estimator for any correspondence set (Chen et al., CVPR 2022).
//! - [`ransac`] — RANSAC with Open3D's edge-length and distance prunes, the second hypothesis generator.
//! - [`mac`] — maximal cliques of the compatibility graph (MAC, Zhang et al., CVPR 2023), the third.
//! - [`search`] — the wider search at low overlap: k-nearest matches, both generators, many poses.
//! - [`icp`] — point-to-plane ICP, the optional refinement after either (`--refine icp`).
//! - [`finish`] — multi-scale point-to-plane ICP down to full resolution, guarded (`--refine fine`).
//! - [`verify`] — how well a pose aligns the two clouds, whatever method found it.
//!
//! Correspondence-based estimators share one interface, [`Estimator`]: paired points (and
//! optional weights) in, an [`Estimate`] out.

pub mod finish;
pub mod global;
pub mod icp;
pub mod lgr;
pub mod mac;
pub mod matching;
pub mod ransac;
pub mod sc2;
pub mod search;
pub mod verify;

pub use finish::{fine_finish, pose_change, rms_displacement, FineCloud, Finish, FinishConfig, FinishLevel};
pub use global::{
    register_described, register_fpfh_sc2, Described, GlobalConfig, GlobalError, GlobalResult, GlobalTimings,
};
pub use icp::{icp_point_to_plane, icp_point_to_plane_with_normals, IcpConfig, IcpError, IcpResult};
pub use lgr::{local_to_global_registration, LgrConfig, LgrOutput, PatchPairs};
pub use mac::{Mac, MacConfig};
pub use matching::{match_features, match_features_knn, FeatureMatch, MatchConfig};
pub use ransac::{Ransac, RansacConfig};
pub use sc2::{Sc2Config, Sc2Pcr};
pub use search::{search_hypotheses, Generator, Hypothesis, SearchConfig};
pub use verify::{evaluate_overlap, evaluate_overlap_inliers, Overlap};

use sgnet_geom::Rigid;

/// A pose estimated from a correspondence set.
#[derive(Debug, Clone, PartialEq)]
pub struct Estimate {
    /// Maps source points onto their target points.
    pub transform: Rigid,
    /// Indices of the correspondences the pose explains.
    pub inliers: Vec<u32>,
    pub num_correspondences: usize,
}

impl Estimate {
    /// Share of the correspondences the pose explains.
    pub fn inlier_ratio(&self) -> f64 {
        self.inliers.len() as f64 / self.num_correspondences.max(1) as f64
    }
}

#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum EstimateError {
    #[error("{found} correspondences; at least {needed} are needed for a pose")]
    TooFewCorrespondences { found: usize, needed: usize },
    #[error("{src} source points but {tgt} target points (or weights): correspondences come in pairs")]
    Mismatch { src: usize, tgt: usize },
    #[error("{0}")]
    Config(String),
}

/// A pose from paired points `src[i] ↔ tgt[i]`, optionally weighted (higher = more trusted).
pub trait Estimator {
    fn estimate(&self, src: &[[f32; 3]], tgt: &[[f32; 3]], weights: Option<&[f32]>) -> Result<Estimate, EstimateError>;

    /// Up to `max` distinct poses, the estimator's best first, for a verification on the clouds
    /// to choose from (the estimator's own ranking is by its correspondences only).
    fn hypotheses(
        &self,
        src: &[[f32; 3]],
        tgt: &[[f32; 3]],
        weights: Option<&[f32]>,
        max: usize,
    ) -> Result<Vec<Estimate>, EstimateError> {
        let _ = max;
        Ok(vec![self.estimate(src, tgt, weights)?])
    }
}

/// The checks every correspondence estimator makes: paired inputs (and weights), a positive
/// inlier threshold `tau`, at least 3 correspondences.
pub(crate) fn check_input(
    src: &[[f32; 3]],
    tgt: &[[f32; 3]],
    weights: Option<&[f32]>,
    tau: f64,
) -> Result<(), EstimateError> {
    if src.len() != tgt.len() || weights.is_some_and(|w| w.len() != src.len()) {
        return Err(EstimateError::Mismatch { src: src.len(), tgt: tgt.len() });
    }
    if !(tau.is_finite() && tau > 0.0) {
        return Err(EstimateError::Config(format!("inlier threshold {tau}: expected a positive number")));
    }
    if src.len() < 3 {
        return Err(EstimateError::TooFewCorrespondences { found: src.len(), needed: 3 });
    }
    Ok(())
}

/// An estimator's `estimate`: the first of its hypotheses.
pub(crate) fn first_hypothesis(
    h: Result<Vec<Estimate>, EstimateError>,
    found: usize,
) -> Result<Estimate, EstimateError> {
    h?.into_iter().next().ok_or(EstimateError::TooFewCorrespondences { found, needed: 3 })
}

/// The correspondences an estimator keeps of `n` when there are more than `max` (its cost grows
/// faster than their number): the best-weighted, or evenly spaced without weights; ascending.
pub(crate) fn keep_correspondences(n: usize, weights: Option<&[f32]>, max: usize) -> Vec<u32> {
    let mut keep: Vec<u32> = (0..n as u32).collect();
    if n <= max {
        return keep;
    }
    match weights {
        Some(w) => {
            keep.sort_by(|&a, &b| w[b as usize].total_cmp(&w[a as usize]).then(a.cmp(&b)));
            keep.truncate(max);
            keep.sort_unstable();
        }
        None => {
            let step = n as f64 / max as f64;
            keep = (0..max).map(|i| (i as f64 * step) as u32).collect();
        }
    }
    keep
}

/// Test data shared by the estimators' tests.
#[cfg(test)]
pub(crate) mod testing {
    use sgnet_geom::Rigid;

    /// A deterministic generator in [0, 1).
    pub fn lcg(state: &mut u64) -> f64 {
        *state = state.wrapping_mul(6364136223846793005).wrapping_add(1442695040888963407);
        (*state >> 11) as f64 / (1u64 << 53) as f64
    }

    /// 1,000 correspondences in a 3 × 3 × 2 box: every `every`-th maps by `gt` (x jittered by
    /// ± `noise` / 2), the rest are random.
    pub fn outlier_set(gt: &Rigid, every: usize, noise: f64, seed: u64) -> (Vec<[f32; 3]>, Vec<[f32; 3]>) {
        let mut st = seed;
        let (mut s, mut t) = (Vec::new(), Vec::new());
        let point = |st: &mut u64| [(3.0 * lcg(st)) as f32, (3.0 * lcg(st)) as f32, (2.0 * lcg(st)) as f32];
        for i in 0..1000 {
            let p = point(&mut st);
            s.push(p);
            if i % every == 0 {
                let q = gt.apply(&p);
                t.push([q[0] + (noise * (lcg(&mut st) - 0.5)) as f32, q[1], q[2]]);
            } else {
                t.push(point(&mut st));
            }
        }
        (s, t)
    }
}
