//! What a registration returns (SPEC §6.6): the pose, its shared verification, every candidate
//! method's pose, the refinement and a status with its reason.

use crate::options::Method;
use crate::verify::Verification;
use crate::Timings;
use sgnet_geom::Rigid;

/// What the wider search did.
#[derive(Debug, Clone, Default, serde::Serialize, serde::Deserialize)]
pub struct SearchReport {
    /// Hypotheses proposed, and how many of them were polished and verified.
    pub hypotheses: usize,
    pub polished: usize,
    /// The generator of the best verified hypothesis, and whether it beat the standard pose.
    pub best_generator: Option<sgnet_reg::Generator>,
    pub best_confidence: f64,
    pub replaced: bool,
    pub time_s: f64,
}

/// Whether a registration can be trusted.
#[derive(Debug, Clone, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(tag = "status", content = "reason", rename_all = "lowercase")]
pub enum Status {
    Ok,
    /// The pose is returned but should not be used; the reason says why.
    Failed(String),
}

impl Status {
    pub fn is_ok(&self) -> bool {
        matches!(self, Status::Ok)
    }
    pub fn as_str(&self) -> &'static str {
        match self {
            Status::Ok => "ok",
            Status::Failed(_) => "failed",
        }
    }
    pub fn reason(&self) -> Option<&str> {
        match self {
            Status::Ok => None,
            Status::Failed(r) => Some(r),
        }
    }
}

/// What ICP refinement did.
#[derive(Debug, Clone, serde::Serialize, serde::Deserialize)]
pub struct Refinement {
    pub fitness: f64,
    pub inlier_rmse: f64,
    pub iterations: usize,
    pub converged: bool,
}

/// One method's pose and how it verified.
#[derive(Debug, Clone, serde::Serialize, serde::Deserialize)]
pub struct Candidate {
    pub method: Method,
    #[serde(with = "crate::serial::rigid_rows")]
    pub transform: Rigid,
    pub verification: Verification,
    pub time_s: f64,
}

pub(crate) fn rows<S: serde::Serializer>(t: &Rigid, s: S) -> std::result::Result<S::Ok, S::Error> {
    serde::Serialize::serialize(&t.to_rows(), s)
}

/// The result of [`Registrar::register`](crate::Registrar::register). Points are in the caller's units. It serialises
/// whole (serde), so a result can travel between processes.
#[derive(Debug, Clone, serde::Serialize, serde::Deserialize)]
pub struct RegistrationResult {
    /// Maps the source into the target's frame.
    #[serde(with = "crate::serial::rigid_rows")]
    pub transform: Rigid,
    /// The shared verification of the final pose on the two clouds (0..1), the same for every
    /// method (see [`crate::verify`]).
    pub confidence: f64,
    pub verification: Verification,
    /// The method whose pose was kept.
    pub method: Method,
    /// Every method that ran, in order, with its pose and score (before ICP).
    pub candidates: Vec<Candidate>,
    /// Why a method of `auto` did not give a pose (e.g. the network refused the clouds' scale).
    pub skipped: Vec<(Method, String)>,
    /// Share of the winner's own correspondences its pose explains (method-specific).
    pub inlier_ratio: f64,
    pub status: Status,
    /// Dense correspondences: source points and the target points they match.
    pub src_corr_points: Vec<[f32; 3]>,
    pub tgt_corr_points: Vec<[f32; 3]>,
    /// The network's confidence per correspondence; for the classical path 1 for SC²'s inliers, 0
    /// for the other mutual FPFH matches.
    pub corr_scores: Vec<f32>,
    pub num_superpoint_correspondences: usize,
    /// The factor both clouds were multiplied by before the network.
    pub scale: f64,
    /// Points per cloud after input-resolution subsampling: (source, target).
    pub input_points: (usize, usize),
    /// The network's superpoints per cloud, where it ran (whichever pose was kept): (source,
    /// target); (0, 0) where it did not run.
    pub superpoints: (usize, usize),
    pub refinement: Option<Refinement>,
    /// The refinement was asked for but did not run or was undone (why).
    pub refinement_skipped: Option<String>,
    /// The classical path's wider search, where it ran.
    pub search: Option<SearchReport>,
    pub timings: Timings,
}

impl RegistrationResult {
    /// The transform as a row-major 4×4 matrix.
    pub fn matrix(&self) -> [[f64; 4]; 4] {
        self.transform.to_rows()
    }
}
