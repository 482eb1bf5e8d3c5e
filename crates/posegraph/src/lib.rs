//! Pose graph optimisation for multi-scan reconstruction (issue 20), after Choi, Zhou & Koltun,
//! "Robust Reconstruction of Indoor Scenes" (CVPR 2015, §4): every scan is an SE(3) pose, every
//! pairwise registration an edge with the 6×6 information matrix of its correspondences, and
//! edges that disagree with the rest switch themselves off. Their line process l ∈ [0, 1] on an
//! edge with squared error r² = eᵀΛe has the closed form l = (μ / (μ + r²))², which is the
//! weight of a Geman–McClure kernel with c² = μ; so the edges are Geman–McClure terms solved
//! by iteratively reweighted Levenberg–Marquardt, μ is set per edge from the maximum
//! correspondence distance (below), and edges with l < 0.25 at the optimum are pruned before a
//! final solve (Open3D's `edge_prune_threshold`). The normal equations are dense (6 per scan):
//! reconstructions here have tens to a few hundred scans.
//!
//! Unlike Choi et al. no edge is trusted blindly (their odometry edges are): the poses start from
//! the maximum spanning tree of the edges' confidences, and the kernel is graduated from nearly
//! quadratic down to μ (graduated non-convexity), so one confident but wrong edge in that tree
//! is outvoted by the cycles through its scans rather than locking the start in. At the optimum
//! a support vote (module `vote`) lets the verified edges across each scan's cut outvote, by summed
//! confidence, a placement that the information weights alone chose.
//!
//! Conventions: `X_k` maps scan k into the map; an edge (target t, source s, T) measures
//! `X_s = X_t · T`; its error is E = (X_t·T)⁻¹·X_s = (R, t) as e = [ω, t] with R = exp([ω]×), which
//! moves a source point p by ≈ ω × p + t: so `Λ = Σ Jᵀ J`, J = [−[p]×, I] over its correspondence
//! points p in the source frame, makes eᵀΛe the squared displacement summed over them.

use edge::squared_error;
use nalgebra::{Matrix3, Matrix6};
use sgnet_geom::Rigid;
use solver::{solve, spanning_tree_poses};
use std::time::Instant;

mod edge;
mod solver;
mod vote;

pub use edge::{Components, Edge};

#[derive(Debug, Clone, PartialEq)]
pub struct GraphConfig {
    /// μ of an edge is its correspondences × this distance²: an edge whose error moves its
    /// correspondences by more than this (RMS) gets a line process below ¼ (Open3D:
    /// `max_correspondence_distance`).
    pub max_correspondence_distance: f64,
    /// Edges whose line process ends below this are pruned (Open3D: 0.25).
    pub prune_threshold: f64,
    /// Graduated non-convexity: c² = μ × each factor in turn (ending at 1).
    pub schedule: Vec<f64>,
    /// Levenberg–Marquardt iterations per stage.
    pub max_iterations: usize,
    /// The support vote at the optimum (see the crate doc); off only to show what it changes.
    pub vote: bool,
}

impl GraphConfig {
    pub fn new(max_correspondence_distance: f64) -> Self {
        GraphConfig {
            max_correspondence_distance,
            prune_threshold: 0.25,
            schedule: vec![1024.0, 256.0, 64.0, 16.0, 4.0, 1.0],
            max_iterations: 50,
            vote: true,
        }
    }
}

/// What the optimum says of one edge.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize)]
pub struct EdgeOutcome {
    /// Kept in the final solve.
    pub kept: bool,
    /// The line process l at the optimum before pruning, in [0, 1] (for an edge the support
    /// vote turned: at the poses after it).
    pub line_process: f64,
    /// Switched off by the support vote: the verified edges across its scan's cut that agree on
    /// another placement have more summed confidence.
    pub outvoted: bool,
    /// How far the edge's error moves its correspondences (RMS, the clouds' units) at the
    /// final poses: √(eᵀΛe / correspondences).
    pub rms_displacement: f64,
}

#[derive(Debug, Clone, PartialEq)]
pub struct Solution {
    /// Each scan's pose in the map (the anchor's frame); `None` for scans no kept edge links to it.
    pub poses: Vec<Option<Rigid>>,
    pub edges: Vec<EdgeOutcome>,
    /// Seconds in the optimiser.
    pub time_s: f64,
}

#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum GraphError {
    #[error("edge {index} joins scans {target} and {from} of {scans}: expected two different scans")]
    BadEdge { index: usize, target: usize, from: usize, scans: usize },
    #[error("edge {0}: its transform or information matrix is not finite")]
    NotFinite(usize),
    #[error("anchor {anchor} of {scans} scans: expected an existing scan")]
    Anchor { anchor: usize, scans: usize },
    #[error("max correspondence distance {0}: expected a positive number")]
    Distance(f64),
}

/// Optimises the poses of `n` scans linked by `edges`, `anchor` at the identity (see the module
/// doc). Scans no edge links to the anchor come back `None`.
pub fn optimize(n: usize, anchor: usize, edges: &[Edge], cfg: &GraphConfig) -> Result<Solution, GraphError> {
    let clock = Instant::now();
    if anchor >= n {
        return Err(GraphError::Anchor { anchor, scans: n });
    }
    let d = cfg.max_correspondence_distance;
    if !(d.is_finite() && d > 0.0) {
        return Err(GraphError::Distance(d));
    }
    for (index, e) in edges.iter().enumerate() {
        if e.target >= n || e.source >= n || e.target == e.source {
            return Err(GraphError::BadEdge { index, target: e.target, from: e.source, scans: n });
        }
        let finite = e.transform.rotation.iter().chain(e.transform.translation.iter()).all(|v| v.is_finite())
            && e.information.iter().all(|v| v.is_finite());
        if !finite {
            return Err(GraphError::NotFinite(index));
        }
    }
    let mu: Vec<f64> = edges.iter().map(|e| e.correspondences().max(1.0) * d * d).collect();
    let all: Vec<&Edge> = edges.iter().collect();
    let mut poses = spanning_tree_poses(n, anchor, &all);
    for &s in &cfg.schedule {
        solve(anchor, &mut poses, &all, &mu, s, cfg.max_iterations);
    }
    let last = cfg.schedule.last().copied().unwrap_or(1.0);
    let line_at = |e: &Edge, m: f64, poses: &[Option<Rigid>]| {
        let (c2, r) = (m * last, squared_error(e, poses));
        if r.is_finite() {
            (c2 / (c2 + r)).powi(2)
        } else {
            0.0
        }
    };
    let mut line: Vec<f64> = edges.iter().zip(&mu).map(|(e, &m)| line_at(e, m, &poses)).collect();
    let mut kept: Vec<bool> = line.iter().map(|&l| l >= cfg.prune_threshold).collect();
    // the final solve on the kept edges, from the robust optimum; scans they no longer reach drop out
    let mut sets = Components::new(n);
    for (e, _) in edges.iter().zip(&kept).filter(|(_, &k)| k) {
        sets.union(e.target, e.source);
    }
    let root = sets.find(anchor);
    for (k, p) in poses.iter_mut().enumerate() {
        if sets.find(k) != root {
            *p = None;
        }
    }
    let kept_solve =
        vote::KeptSolve { anchor, edges, mu: &mu, scale: last, max_iterations: cfg.max_iterations, distance: d };
    kept_solve.run(&mut poses, &kept);
    let before = kept.clone();
    let outvoted = if cfg.vote { vote::vote(&kept_solve, &mut poses, &mut kept) } else { vec![false; edges.len()] };
    // an edge the vote turned: its line process at the poses it was judged at
    for (i, (e, &m)) in edges.iter().zip(&mu).enumerate() {
        if kept[i] != before[i] {
            line[i] = line_at(e, m, &poses);
        }
    }
    let outcomes = edges
        .iter()
        .zip(&line)
        .zip(kept.iter().zip(&outvoted))
        .map(|((e, &l), (&k, &o))| {
            let r = squared_error(e, &poses);
            EdgeOutcome {
                kept: k,
                line_process: l,
                outvoted: o,
                rms_displacement: if r.is_finite() { (r / e.correspondences().max(1.0)).sqrt() } else { f64::INFINITY },
            }
        })
        .collect();
    Ok(Solution { poses, edges: outcomes, time_s: clock.elapsed().as_secs_f64() })
}

/// Λ = Σ Jᵀ J, J = [−[p]×, I], over correspondence points `p` in the source frame (see the
/// module doc): the information matrix of a registration at its pose.
pub fn information_matrix(source_points: &[[f32; 3]]) -> Matrix6<f64> {
    let mut m = Matrix6::zeros();
    for p in source_points {
        let p = sgnet_geom::point_f64(p);
        // rows of J: displacement = ω × p + v = −[p]× ω + v
        let cross = Matrix3::new(0.0, -p.z, p.y, p.z, 0.0, -p.x, -p.y, p.x, 0.0);
        let mut j = nalgebra::Matrix3x6::zeros();
        j.fixed_view_mut::<3, 3>(0, 0).copy_from(&(-cross));
        j.fixed_view_mut::<3, 3>(0, 3).copy_from(&Matrix3::identity());
        m += j.transpose() * j;
    }
    m
}

#[cfg(test)]
mod tests;
