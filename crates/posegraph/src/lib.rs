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
//! is outvoted by the cycles through its scans rather than locking the start in.
//!
//! Conventions: `X_k` maps scan k into the map; an edge (target t, source s, T) measures
//! `X_s = X_t · T`; its error is E = (X_t·T)⁻¹·X_s = (R, t) as e = [ω, t] with R = exp([ω]×), which
//! moves a source point p by ≈ ω × p + t: so `Λ = Σ Jᵀ J`, J = [−[p]×, I] over its correspondence
//! points p in the source frame, makes eᵀΛe the squared displacement summed over them.

use nalgebra::{DMatrix, DVector, Matrix3, Matrix6, Rotation3, Vector3, Vector6};
use sgnet_geom::Rigid;
use std::time::Instant;

/// One pairwise registration.
#[derive(Debug, Clone, PartialEq)]
pub struct Edge {
    pub target: usize,
    pub source: usize,
    /// Maps the source scan into the target scan's frame.
    pub transform: Rigid,
    /// Λ over [ω, v] on the source side (see the module doc); its translation block is the
    /// number of correspondences times the identity for point-to-point terms.
    pub information: Matrix6<f64>,
    /// The registration's confidence: the spanning tree that starts the poses prefers high ones.
    pub confidence: f64,
}

impl Edge {
    /// The number of correspondences Λ stands for (its mean translation diagonal).
    pub fn correspondences(&self) -> f64 {
        (self.information[(3, 3)] + self.information[(4, 4)] + self.information[(5, 5)]) / 3.0
    }
}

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
}

impl GraphConfig {
    pub fn new(max_correspondence_distance: f64) -> Self {
        GraphConfig {
            max_correspondence_distance,
            prune_threshold: 0.25,
            schedule: vec![1024.0, 256.0, 64.0, 16.0, 4.0, 1.0],
            max_iterations: 50,
        }
    }
}

/// What the optimum says of one edge.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize)]
pub struct EdgeOutcome {
    /// Kept in the final solve.
    pub kept: bool,
    /// The line process l at the optimum before pruning, in [0, 1].
    pub line_process: f64,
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

/// e = [ω, t] of E = (X_t·T)⁻¹·X_s (see the module doc).
fn edge_error(e: &Edge, xt: &Rigid, xs: &Rigid) -> Vector6<f64> {
    let d = xt.compose(&e.transform).inverse().compose(xs);
    let w = Rotation3::from_matrix(&d.rotation).scaled_axis();
    Vector6::new(w.x, w.y, w.z, d.translation.x, d.translation.y, d.translation.z)
}

/// X · exp(δ) for δ = [ω, v]: the right perturbation of a pose.
fn perturb(x: &Rigid, d: &[f64]) -> Rigid {
    let r = Rotation3::from_scaled_axis(Vector3::new(d[0], d[1], d[2]));
    x.compose(&Rigid::new(*r.matrix(), Vector3::new(d[3], d[4], d[5])))
}

/// Disjoint-set forest over scans (which scans a set of edges links).
pub struct Components(Vec<usize>);

impl Components {
    pub fn new(n: usize) -> Self {
        Components((0..n).collect())
    }
    pub fn find(&mut self, mut i: usize) -> usize {
        while self.0[i] != i {
            self.0[i] = self.0[self.0[i]];
            i = self.0[i];
        }
        i
    }
    /// Joins the sets of a and b; false when they were one already.
    pub fn union(&mut self, a: usize, b: usize) -> bool {
        let (ra, rb) = (self.find(a), self.find(b));
        self.0[ra] = rb;
        ra != rb
    }
}

/// Poses from the maximum spanning tree of `edges` (by confidence) grown from `anchor`; `None`
/// for scans the tree does not reach.
fn spanning_tree_poses(n: usize, anchor: usize, edges: &[&Edge]) -> Vec<Option<Rigid>> {
    let mut order: Vec<usize> = (0..edges.len()).collect();
    order.sort_by(|&a, &b| edges[b].confidence.total_cmp(&edges[a].confidence).then(a.cmp(&b)));
    let mut sets = Components::new(n);
    let tree: Vec<&Edge> =
        order.into_iter().filter(|&i| sets.union(edges[i].target, edges[i].source)).map(|i| edges[i]).collect();
    let mut poses: Vec<Option<Rigid>> = vec![None; n];
    poses[anchor] = Some(Rigid::identity());
    // grow until no tree edge adds a scan (the tree has at most n − 1 edges)
    let mut grew = true;
    while grew {
        grew = false;
        for e in &tree {
            match (poses[e.target], poses[e.source]) {
                (Some(t), None) => poses[e.source] = Some(t.compose(&e.transform)),
                (None, Some(s)) => poses[e.target] = Some(s.compose(&e.transform.inverse())),
                _ => continue,
            }
            grew = true;
        }
    }
    poses
}

/// Robust cost Σ ½·c²r²/(c² + r²) of the edges at `poses` (c² = μ·scale).
fn cost(poses: &[Option<Rigid>], edges: &[&Edge], mu: &[f64], scale: f64) -> f64 {
    let mut total = 0.0;
    for (e, &m) in edges.iter().zip(mu) {
        let (Some(t), Some(s)) = (poses[e.target], poses[e.source]) else { continue };
        let err = edge_error(e, &t, &s);
        let r2 = (err.transpose() * e.information * err)[(0, 0)].max(0.0);
        let c2 = m * scale;
        total += 0.5 * c2 * r2 / (c2 + r2);
    }
    total
}

/// Iteratively reweighted Levenberg–Marquardt over the placed scans with the given edges,
/// c² = μ·`scale`, the anchor fixed. Jacobians by central differences of the 6-vector error.
fn solve(anchor: usize, poses: &mut [Option<Rigid>], edges: &[&Edge], mu: &[f64], scale: f64, cfg: &GraphConfig) {
    // unknowns: 6 per placed scan but the anchor
    let mut slot = vec![usize::MAX; poses.len()];
    let mut m = 0;
    for (k, p) in poses.iter().enumerate() {
        if p.is_some() && k != anchor {
            slot[k] = m;
            m += 6;
        }
    }
    if m == 0 {
        return;
    }
    let mut lambda = 1e-4;
    let mut current = cost(poses, edges, mu, scale);
    for _ in 0..cfg.max_iterations {
        let mut h = DMatrix::<f64>::zeros(m, m);
        let mut g = DVector::<f64>::zeros(m);
        for (e, &mm) in edges.iter().zip(mu) {
            let (Some(xt), Some(xs)) = (poses[e.target], poses[e.source]) else { continue };
            let err = edge_error(e, &xt, &xs);
            let r2 = (err.transpose() * e.information * err)[(0, 0)].max(0.0);
            let c2 = mm * scale;
            let w = (c2 / (c2 + r2)).powi(2);
            // d e / d δ of the two ends
            let mut jac = [nalgebra::Matrix6::<f64>::zeros(), nalgebra::Matrix6::<f64>::zeros()];
            for (side, k) in [(0usize, e.target), (1, e.source)] {
                if slot[k] == usize::MAX {
                    continue;
                }
                for c in 0..6 {
                    let h_ = 1e-6;
                    let mut d = [0.0; 6];
                    d[c] = h_;
                    let plus = |d: &[f64; 6]| {
                        if side == 0 {
                            edge_error(e, &perturb(&xt, d), &xs)
                        } else {
                            edge_error(e, &xt, &perturb(&xs, d))
                        }
                    };
                    let ep = plus(&d);
                    d[c] = -h_;
                    let em = plus(&d);
                    jac[side].set_column(c, &((ep - em) / (2.0 * h_)));
                }
            }
            for (a, ka) in [(0usize, e.target), (1, e.source)] {
                if slot[ka] == usize::MAX {
                    continue;
                }
                let ja = jac[a];
                let ga = w * ja.transpose() * e.information * err;
                for i in 0..6 {
                    g[slot[ka] + i] += ga[i];
                }
                for (b, kb) in [(0usize, e.target), (1, e.source)] {
                    if slot[kb] == usize::MAX {
                        continue;
                    }
                    let hab = w * ja.transpose() * e.information * jac[b];
                    let mut blk = h.view_mut((slot[ka], slot[kb]), (6, 6));
                    blk += hab;
                }
            }
        }
        // damped steps until one lowers the cost
        let mut improved = false;
        for _ in 0..10 {
            let mut a = h.clone();
            for i in 0..m {
                a[(i, i)] += lambda * (h[(i, i)].abs() + 1e-9);
            }
            let Some(chol) = a.cholesky() else {
                lambda *= 10.0;
                continue;
            };
            let step = chol.solve(&(-&g));
            let trial: Vec<Option<Rigid>> = poses
                .iter()
                .enumerate()
                .map(|(k, p)| {
                    p.map(
                        |p| if slot[k] == usize::MAX { p } else { perturb(&p, &step.as_slice()[slot[k]..slot[k] + 6]) },
                    )
                })
                .collect();
            let next = cost(&trial, edges, mu, scale);
            if next <= current {
                let done = current - next <= 1e-12 * current.max(1e-30);
                poses.copy_from_slice(&trial);
                current = next;
                lambda = (lambda / 10.0).max(1e-12);
                improved = !done;
                break;
            }
            lambda *= 10.0;
        }
        if !improved {
            break;
        }
    }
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
        solve(anchor, &mut poses, &all, &mu, s, cfg);
    }
    let last = cfg.schedule.last().copied().unwrap_or(1.0);
    let r2 = |e: &Edge, poses: &[Option<Rigid>]| match (poses[e.target], poses[e.source]) {
        (Some(t), Some(s)) => {
            let err = edge_error(e, &t, &s);
            (err.transpose() * e.information * err)[(0, 0)].max(0.0)
        }
        _ => f64::INFINITY,
    };
    let line: Vec<f64> = edges
        .iter()
        .zip(&mu)
        .map(|(e, &m)| {
            let c2 = m * last;
            let r = r2(e, &poses);
            if r.is_finite() {
                (c2 / (c2 + r)).powi(2)
            } else {
                0.0
            }
        })
        .collect();
    let kept: Vec<bool> = line.iter().map(|&l| l >= cfg.prune_threshold).collect();
    // the final solve on the kept edges, from the robust optimum; scans they no longer reach drop out
    let kept_edges: Vec<&Edge> = edges.iter().zip(&kept).filter(|(_, &k)| k).map(|(e, _)| e).collect();
    let kept_mu: Vec<f64> = mu.iter().zip(&kept).filter(|(_, &k)| k).map(|(m, _)| *m).collect();
    let mut sets = Components::new(n);
    for e in &kept_edges {
        sets.union(e.target, e.source);
    }
    let root = sets.find(anchor);
    for (k, p) in poses.iter_mut().enumerate() {
        if sets.find(k) != root {
            *p = None;
        }
    }
    solve(anchor, &mut poses, &kept_edges, &kept_mu, last, cfg);
    let outcomes = edges
        .iter()
        .zip(&line)
        .zip(&kept)
        .map(|((e, &l), &k)| {
            let r = r2(e, &poses);
            EdgeOutcome {
                kept: k,
                line_process: l,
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
        let p = Vector3::new(p[0] as f64, p[1] as f64, p[2] as f64);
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
