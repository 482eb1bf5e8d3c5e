//! One pose-graph edge and its error (Choi, Zhou & Koltun, CVPR 2015, §4; conventions in the
//! crate doc): e = [ω, t] of E = (X_t·T)⁻¹·X_s, and the disjoint sets of scans edges link.

use nalgebra::{Matrix6, Rotation3, Vector3, Vector6};
use sgnet_geom::Rigid;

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

/// e = [ω, t] of E = (X_t·T)⁻¹·X_s (see the module doc).
pub(crate) fn edge_error(e: &Edge, xt: &Rigid, xs: &Rigid) -> Vector6<f64> {
    let d = xt.compose(&e.transform).inverse().compose(xs);
    let w = Rotation3::from_matrix(&d.rotation).scaled_axis();
    Vector6::new(w.x, w.y, w.z, d.translation.x, d.translation.y, d.translation.z)
}

/// X · exp(δ) for δ = [ω, v]: the right perturbation of a pose.
pub(crate) fn perturb(x: &Rigid, d: &[f64]) -> Rigid {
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

/// eᵀΛe of edge `e` at `poses`; infinite where one of its scans is not placed.
pub(crate) fn squared_error(e: &Edge, poses: &[Option<Rigid>]) -> f64 {
    match (poses[e.target], poses[e.source]) {
        (Some(t), Some(s)) => {
            let err = edge_error(e, &t, &s);
            (err.transpose() * e.information * err)[(0, 0)].max(0.0)
        }
        _ => f64::INFINITY,
    }
}
