//! A reconstruction against ground-truth poses (issue 20 §3): both trajectories anchored at
//! the first scan; per-scan rotation and translation error, the absolute trajectory error
//! (RMSE of the placed scans' positions), and each edge's verdict against the truth.

use crate::reconstruct::{EdgeStatus, Reconstruction};
use sgnet_eval::{rre_deg, rte_m};
use sgnet_geom::Rigid;

/// A registered edge agrees with the truth within these.
pub const EDGE_RRE_DEG: f64 = 5.0;
/// … and this many of the graph's correspondence distances (about 0.2 m on 3DMatch fragments).
pub const EDGE_RTE_DISTANCES: f64 = 2.5;

#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct ScanError {
    pub index: usize,
    /// `None` for an unplaced scan.
    pub rre_deg: Option<f64>,
    pub rte: Option<f64>,
}

#[derive(Debug, Clone, Default, PartialEq, serde::Serialize)]
pub struct EdgeTally {
    pub kept_true: usize,
    pub kept_false: usize,
    pub rejected_true: usize,
    pub rejected_false: usize,
    pub failed: usize,
}

#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct ReconstructionReport {
    pub scans: Vec<ScanError>,
    /// RMSE of the placed scans' positions (the clouds' units).
    pub ate_rmse: f64,
    pub max_rre_deg: f64,
    pub max_rte: f64,
    pub placed: usize,
    pub edges: EdgeTally,
    /// Whether each edge's own registration agreed with the truth (in `rec.edges` order).
    pub edge_true: Vec<bool>,
}

/// Scores `rec` against `truth` (each scan's pose in any common frame).
pub fn score_reconstruction(rec: &Reconstruction, truth: &[Rigid]) -> ReconstructionReport {
    let a = rec.anchor;
    let g0 = truth[a].inverse();
    let gt: Vec<Rigid> = truth.iter().map(|g| g0.compose(g)).collect();
    let scans: Vec<ScanError> = rec
        .poses
        .iter()
        .enumerate()
        .map(|(k, p)| ScanError {
            index: k,
            rre_deg: p.map(|p| rre_deg(&p, &gt[k])),
            rte: p.map(|p| rte_m(&p, &gt[k])),
        })
        .collect();
    let placed: Vec<&ScanError> = scans.iter().filter(|s| s.rte.is_some()).collect();
    let ate = (placed.iter().map(|s| s.rte.unwrap_or(0.0).powi(2)).sum::<f64>() / placed.len().max(1) as f64).sqrt();
    let tol_t = EDGE_RTE_DISTANCES * rec.max_correspondence_distance;
    let mut tally = EdgeTally::default();
    let mut edge_true = Vec::new();
    for e in &rec.edges {
        let want = gt[e.target].inverse().compose(&gt[e.source]);
        let ok = rre_deg(&e.transform, &want) < EDGE_RRE_DEG && rte_m(&e.transform, &want) < tol_t;
        edge_true.push(ok);
        match (&e.status, ok) {
            (EdgeStatus::Kept, true) => tally.kept_true += 1,
            (EdgeStatus::Kept, false) => tally.kept_false += 1,
            (EdgeStatus::Rejected | EdgeStatus::Outvoted(_), true) => tally.rejected_true += 1,
            (EdgeStatus::Rejected | EdgeStatus::Outvoted(_), false) => tally.rejected_false += 1,
            (EdgeStatus::Failed(_), _) => tally.failed += 1,
        }
    }
    ReconstructionReport {
        max_rre_deg: placed.iter().filter_map(|s| s.rre_deg).fold(0.0, f64::max),
        max_rte: placed.iter().filter_map(|s| s.rte).fold(0.0, f64::max),
        placed: placed.len(),
        scans,
        ate_rmse: ate,
        edges: tally,
        edge_true,
    }
}
