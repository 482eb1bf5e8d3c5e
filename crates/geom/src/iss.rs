//! Intrinsic Shape Signatures saliency (SPEC §12.3; the paper's λ₁₀ = λ₂₁ = 0.6, Open3D's
//! `compute_iss_keypoints` rule): per point the mean-centred scatter matrix of the support points
//! strictly within `salient_radius`, eigenvalues e₀ ≥ e₁ ≥ e₂; candidate iff e₁/e₀ < λ₁₀ and
//! e₂/e₁ < λ₂₁; keypoint iff candidate, ≥ `min_neighbors` supports within `non_max_radius` and its
//! e₂ is the largest there (non-candidates count as 0). Salient score γ = (1 − e₁/e₀)(1 − e₂/e₁).
//! [`augment`] is SGNet's salient superpoint augmentation on top (SPEC §12.3, PROPOSED "snap").

use crate::neighbors::{CloudIndex, RadiusIndex};
use nalgebra::{Matrix3, SymmetricEigen, Vector3};
use rayon::prelude::*;

#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct IssConfig {
    pub salient_radius: f32,
    pub non_max_radius: f32,
    /// λ₁₀: bound on e₁/e₀.
    pub gamma_10: f32,
    /// λ₂₁: bound on e₂/e₁.
    pub gamma_21: f32,
    pub min_neighbors: usize,
}

impl Default for IssConfig {
    fn default() -> Self {
        IssConfig::indoor()
    }
}

impl IssConfig {
    /// SPEC §12.9 for indoor scans (r_salient 0.15 m, r_nms = ⅔ r_salient).
    pub fn indoor() -> Self {
        IssConfig { salient_radius: 0.15, non_max_radius: 0.10, gamma_10: 0.6, gamma_21: 0.6, min_neighbors: 5 }
    }
    /// SPEC §12.9 for KITTI (r_salient 3.0 m).
    pub fn outdoor() -> Self {
        IssConfig { salient_radius: 3.0, non_max_radius: 2.0, gamma_10: 0.6, gamma_21: 0.6, min_neighbors: 5 }
    }
}

/// Eigen-analysis of one neighbourhood.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct IssPoint {
    /// e₀ ≥ e₁ ≥ e₂ (zeros when there were too few neighbours).
    pub eigenvalues: [f64; 3],
    pub candidate: bool,
    /// γ ∈ [0, 1]; 0 when undefined.
    pub gamma: f32,
}

/// Result over a whole cloud.
#[derive(Debug, Clone, PartialEq)]
pub struct IssResult {
    pub per_point: Vec<IssPoint>,
    /// Indices of the keypoints, ascending.
    pub keypoints: Vec<usize>,
}

/// ISS analysis of `query` against the supports in `index`.
/// `index` is built for at least `cfg.salient_radius`.
pub fn iss_at(index: &RadiusIndex, query: &[f32; 3], cfg: &IssConfig, buf: &mut Vec<(f32, u32)>) -> IssPoint {
    let r2 = cfg.salient_radius * cfg.salient_radius;
    // the covariance and the NMS test do not depend on the supports' order: no sort
    index.within_unsorted(query, r2, buf);
    if buf.len() < cfg.min_neighbors.max(1) {
        return IssPoint::default();
    }
    let pts = index.points();
    let v = |j: u32| {
        let p = pts[j as usize];
        Vector3::new(p[0] as f64, p[1] as f64, p[2] as f64)
    };
    let n = buf.len() as f64;
    let mean = buf.iter().map(|&(_, j)| v(j)).sum::<Vector3<f64>>() / n;
    let mut c = Matrix3::zeros();
    for &(_, j) in buf.iter() {
        let d = v(j) - mean;
        c += d * d.transpose();
    }
    c /= n;
    let mut e: Vec<f64> = SymmetricEigen::new(c).eigenvalues.iter().map(|x| x.max(0.0)).collect();
    e.sort_by(|a, b| b.total_cmp(a));
    let (e0, e1, e2) = (e[0], e[1], e[2]);
    let r10 = if e0 > 0.0 { Some(e1 / e0) } else { None };
    let r21 = if e1 > 0.0 { Some(e2 / e1) } else { None };
    let candidate = matches!((r10, r21), (Some(a), Some(b)) if a < cfg.gamma_10 as f64 && b < cfg.gamma_21 as f64);
    let gamma = match (r10, r21) {
        (Some(a), Some(b)) => ((1.0 - a) * (1.0 - b)) as f32,
        _ => 0.0,
    };
    IssPoint { eigenvalues: [e0, e1, e2], candidate, gamma }
}

/// ISS over every point of `points` (each point is a query against all of them).
pub fn iss_keypoints(points: &[[f32; 3]], cfg: &IssConfig) -> IssResult {
    iss_keypoints_in(&RadiusIndex::new(points, cfg.salient_radius), cfg)
}

/// [`iss_keypoints`] over the points of `index` (built for at least `cfg.salient_radius`), for
/// callers that query the same index again.
pub fn iss_keypoints_in(index: &RadiusIndex, cfg: &IssConfig) -> IssResult {
    let points = index.points();
    let per_point: Vec<IssPoint> = points.par_iter().map_init(Vec::new, |buf, q| iss_at(index, q, cfg, buf)).collect();
    let nms_index = RadiusIndex::new(points, cfg.non_max_radius);
    let saliency = |i: usize| {
        if per_point[i].candidate {
            per_point[i].eigenvalues[2]
        } else {
            0.0
        }
    };
    let nms2 = cfg.non_max_radius * cfg.non_max_radius;
    let keypoints: Vec<usize> = (0..points.len())
        .into_par_iter()
        .map_init(Vec::new, |buf, i| {
            // Open3D only suppresses among points with positive saliency; e₂ at rounding level
            // (a flat patch) is zero saliency, not a keypoint.
            let e = per_point[i].eigenvalues;
            if !per_point[i].candidate || e[2] <= e[0] * 1e-9 {
                return None;
            }
            nms_index.within_unsorted(&points[i], nms2, buf);
            if buf.len() < cfg.min_neighbors {
                return None;
            }
            let mine = saliency(i);
            buf.iter().all(|&(_, j)| saliency(j as usize) <= mine).then_some(i)
        })
        .flatten()
        .collect();
    IssResult { per_point, keypoints }
}

/// Superpoints after augmentation: coordinates N' and salient scores γ.
#[derive(Debug, Clone, PartialEq)]
pub struct Augmented {
    pub nodes: Vec<[f32; 3]>,
    pub gamma: Vec<f32>,
    /// Nodes moved onto a keypoint.
    pub snapped: usize,
    pub keypoints: usize,
}

/// ISS on the dense cloud; every keypoint goes to its nearest node; a node owning keypoints moves
/// to the one with the largest γ (ties: lowest index) and takes its γ; other nodes keep their
/// coordinate and get the ISS γ at it.
pub fn augment(dense: &[[f32; 3]], nodes: &[[f32; 3]], cfg: &IssConfig) -> Augmented {
    // one index for the dense cloud's ISS and the nodes' γ below
    let dense_index = RadiusIndex::new(dense, cfg.salient_radius);
    let iss = iss_keypoints_in(&dense_index, cfg);
    let node_index = CloudIndex::new(nodes);
    let mut best: Vec<Option<(f32, usize)>> = vec![None; nodes.len()];
    for &kp in &iss.keypoints {
        let Some((n, _)) = node_index.nearest(&dense[kp]) else { continue };
        let g = iss.per_point[kp].gamma;
        let slot = &mut best[n as usize];
        if slot.is_none_or(|(bg, bi)| g > bg || (g == bg && kp < bi)) {
            *slot = Some((g, kp));
        }
    }
    let out: Vec<([f32; 3], f32)> = nodes
        .par_iter()
        .zip(best.par_iter())
        .map_init(Vec::new, |buf, (p, b)| match b {
            Some((g, kp)) => (dense[*kp], *g),
            None => (*p, iss_at(&dense_index, p, cfg, buf).gamma),
        })
        .collect();
    Augmented {
        snapped: best.iter().filter(|b| b.is_some()).count(),
        keypoints: iss.keypoints.len(),
        nodes: out.iter().map(|o| o.0).collect(),
        gamma: out.iter().map(|o| o.1).collect(),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn plane(n: usize, h: f32) -> Vec<[f32; 3]> {
        (0..n * n).map(|i| [(i % n) as f32 * h, (i / n) as f32 * h, 0.0]).collect()
    }

    #[test]
    fn a_plane_is_not_salient() {
        let pts = plane(30, 0.02);
        let r = iss_keypoints(&pts, &IssConfig::indoor());
        // e₂ = 0 everywhere: no keypoint, not even at the plane's border
        assert!(r.keypoints.is_empty());
        // away from the border the neighbourhood is isotropic in the plane: e₁/e₀ ≈ 1, γ ≈ 0
        for (p, s) in pts.iter().zip(&r.per_point) {
            if p[0] > 0.16 && p[0] < 0.42 && p[1] > 0.16 && p[1] < 0.42 {
                assert!(!s.candidate && s.gamma < 0.1, "{p:?}: {s:?}");
            }
        }
    }

    #[test]
    fn box_edges_are_salient_and_thresholds_hold() {
        // three orthogonal faces meeting at the origin
        let h = 0.02;
        let mut pts = Vec::new();
        for i in 0..25 {
            for j in 0..25 {
                let (a, b) = (i as f32 * h, j as f32 * h);
                pts.push([a, b, 0.0]);
                if i > 0 {
                    pts.push([a, 0.0, b]);
                }
                if i > 0 && j > 0 {
                    pts.push([0.0, a, b]);
                }
            }
        }
        let cfg = IssConfig::indoor();
        let r = iss_keypoints(&pts, &cfg);
        assert!(!r.keypoints.is_empty());
        for &k in &r.keypoints {
            let p = pts[k];
            let e = r.per_point[k].eigenvalues;
            assert!(e[1] / e[0] < cfg.gamma_10 as f64 && e[2] / e[1] < cfg.gamma_21 as f64);
            let near_zero = p.iter().filter(|&&c| c < 0.06).count();
            assert!(near_zero >= 2, "keypoint {p:?} should lie on an edge or at the corner");
        }
        // γ is high on an edge and near zero in the middle of a face. (At the trihedral corner
        // itself the scatter is symmetric, e₁ = e₂, so ISS does not fire there: by design.)
        let index = RadiusIndex::new(&pts, cfg.salient_radius);
        let edge = iss_at(&index, &[0.0, 0.25, 0.0], &cfg, &mut Vec::new());
        let face = iss_at(&index, &[0.3, 0.3, 0.0], &cfg, &mut Vec::new());
        assert!(edge.candidate && edge.gamma > 0.3, "edge {edge:?}");
        assert!(!face.candidate && face.gamma < 0.05, "face {face:?}");
    }

    #[test]
    fn too_few_neighbours_is_undefined() {
        let pts = vec![[0.0f32; 3], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0]];
        let r = iss_keypoints(&pts, &IssConfig::indoor());
        assert!(r.keypoints.is_empty() && r.per_point.iter().all(|p| p.gamma == 0.0));
    }
}
