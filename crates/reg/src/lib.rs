//! Registration back end without learned parameters.
//!
//! - [`lgr`] — local-to-global registration from patch-pair assignments (SPEC §7).
//! - [`global`] — FPFH + SC²-PCR: a pose from two clouds at any rotation, no learned weights.
//! - [`matching`] — mutual nearest neighbours in descriptor space (FPFH correspondences).
//! - [`sc2`] — SC²-PCR, a robust estimator for any correspondence set (Chen et al., CVPR 2022).
//! - [`ransac`] — RANSAC with Open3D's edge-length and distance prunes, the second hypothesis generator.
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
