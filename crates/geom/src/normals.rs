//! Surface normals by PCA of a hybrid neighbourhood (Hoppe et al., SIGGRAPH 1992; the search of
//! Open3D's `KDTreeSearchParamHybrid`: the `max_nn` nearest points within `radius`, the point
//! itself included), with an explicit rule for the sign (Rusu et al., ICRA 2009 orient towards
//! the sensor's viewpoint). The sign matters: FPFH's Darboux frame changes with it.

use crate::rigid::{centroid, point_f64};
use crate::CloudIndex;
use nalgebra::{Matrix3, SymmetricEigen, Vector3};
use rayon::prelude::*;

/// A neighbourhood: the `max_nn` nearest points within `radius` (strictly closer).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct HybridSearch {
    pub radius: f64,
    pub max_nn: usize,
}

impl HybridSearch {
    pub fn new(radius: f64, max_nn: usize) -> Self {
        HybridSearch { radius, max_nn }
    }
    /// The neighbours of `q` sorted by (distance, index) as (d², index).
    pub fn neighbors(&self, index: &CloudIndex, q: &[f32; 3]) -> Vec<(f32, u32)> {
        let r2 = (self.radius * self.radius) as f32;
        if !r2.is_finite() {
            return index.nearest_k(q, self.max_nn);
        }
        // a radius query and truncation: cheaper than a k-NN query on voxelized clouds
        let mut nb = Vec::new();
        index.within_sorted(q, r2, &mut nb);
        nb.truncate(self.max_nn);
        nb
    }
}

impl HybridSearch {
    /// The neighbours of every point of `points` within the same cloud, each list sorted by
    /// (distance, index) as (d², index): one cell-grid radius search for all (a finite radius),
    /// else k-NN queries.
    pub fn all_neighbors(&self, points: &[[f32; 3]]) -> Vec<Vec<(f32, u32)>> {
        let n = points.len();
        if !(self.radius.is_finite() && self.radius > 0.0) || n == 0 {
            let index = CloudIndex::new(points);
            return points.par_iter().map(|q| self.neighbors(&index, q)).collect();
        }
        let m = crate::radius_search(points, &[n], points, &[n], self.radius as f32, self.max_nn.max(1));
        (0..n)
            .into_par_iter()
            .map(|i| {
                m.row(i)
                    .iter()
                    .filter(|&&j| j != m.shadow)
                    .map(|&j| (crate::squared_distance(&points[i], &points[j as usize]), j))
                    .collect()
            })
            .collect()
    }
}

/// How the sign of each normal is chosen.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub enum Orientation {
    /// Whatever the eigen-solver gives: deterministic, but not tied to the surface's sides.
    None,
    /// Towards a viewpoint: raw scans and 3DMatch fragments have their sensor at the origin.
    TowardsPoint([f64; 3]),
    /// Towards the cloud's centroid: moves with the cloud, so it does not change when the cloud
    /// is rotated or moved (an inside-out scan, a room, sees its surfaces from the middle).
    #[default]
    TowardsCentroid,
}

/// Fewest neighbours (the point included) for a normal.
pub const MIN_NORMAL_NEIGHBORS: usize = 3;

/// Unit normals of `points`; a point with fewer than [`MIN_NORMAL_NEIGHBORS`] neighbours, or whose
/// neighbours all lie on a line or at one spot, gets the zero vector (no normal).
pub fn estimate_normals(points: &[[f32; 3]], search: &HybridSearch, orientation: Orientation) -> Vec<[f32; 3]> {
    let all = search.all_neighbors(points);
    let view = match orientation {
        Orientation::None => None,
        Orientation::TowardsPoint(v) => Some(Vector3::from(v)),
        Orientation::TowardsCentroid => Some(centroid(points)),
    };
    let v = point_f64;
    points
        .par_iter()
        .zip(&all)
        .map(|(p, nb)| {
            if nb.len() < MIN_NORMAL_NEIGHBORS {
                return [0.0; 3];
            }
            let e = SymmetricEigen::new(scatter(points, nb));
            let mut order = [0usize, 1, 2];
            order.sort_by(|&a, &b| e.eigenvalues[a].total_cmp(&e.eigenvalues[b]));
            // a line or a single spot has no plane: the two smallest eigenvalues are both ~0
            let (l0, l1, l2) = (e.eigenvalues[order[0]], e.eigenvalues[order[1]], e.eigenvalues[order[2]]);
            if l2.is_nan() || l2 <= 0.0 || l1 <= 1e-9 * l2 || !l0.is_finite() {
                return [0.0; 3];
            }
            let mut n: Vector3<f64> = e.eigenvectors.column(order[0]).into_owned();
            let norm = n.norm();
            if norm.is_nan() || norm <= 0.0 {
                return [0.0; 3];
            }
            n /= norm;
            if let Some(vp) = view {
                if n.dot(&(vp - v(p))) < 0.0 {
                    n = -n;
                }
            }
            [n[0] as f32, n[1] as f32, n[2] as f32]
        })
        .collect()
}

/// The scatter matrix Σ (p − p̄)(p − p̄)ᵀ of the neighbours `nb` (d², index) of a point.
pub fn scatter(points: &[[f32; 3]], nb: &[(f32, u32)]) -> Matrix3<f64> {
    let v = |j: u32| point_f64(&points[j as usize]);
    let mean = nb.iter().map(|&(_, j)| v(j)).sum::<Vector3<f64>>() / nb.len().max(1) as f64;
    nb.iter().fold(Matrix3::zeros(), |c, &(_, j)| {
        let d = v(j) - mean;
        c + d * d.transpose()
    })
}

/// The median surface variation λ₃/(λ₁+λ₂+λ₃) over each point's `k` nearest neighbours: ~0 on
/// scanned surfaces, ~0.21 for k = 30 points scattered uniformly through a volume (⅓ in the
/// limit of many). ⅓ for a cloud where no point has 3 neighbours.
pub fn median_surface_variation(points: &[[f32; 3]], k: usize) -> f64 {
    let mut var: Vec<f64> = HybridSearch::new(f64::INFINITY, k)
        .all_neighbors(points)
        .par_iter()
        .filter(|nb| nb.len() >= MIN_NORMAL_NEIGHBORS)
        .map(|nb| {
            let e = scatter(points, nb).symmetric_eigen().eigenvalues;
            let sum = e.sum();
            if sum > 0.0 {
                e.min().max(0.0) / sum
            } else {
                0.0
            }
        })
        .collect();
    if var.is_empty() {
        return 1.0 / 3.0;
    }
    var.sort_by(f64::total_cmp);
    var[var.len() / 2]
}

/// Whether a normal from [`estimate_normals`] exists.
#[inline]
pub fn has_normal(n: &[f32; 3]) -> bool {
    n[0] != 0.0 || n[1] != 0.0 || n[2] != 0.0
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::Rigid;

    fn grid_plane() -> Vec<[f32; 3]> {
        (0..400).map(|i| [(i % 20) as f32 * 0.05, (i / 20) as f32 * 0.05, 0.0]).collect()
    }

    #[test]
    fn plane_normals_face_the_viewpoint_and_follow_a_rotation() {
        let plane = grid_plane();
        let s = HybridSearch::new(0.12, 30);
        let n = estimate_normals(&plane, &s, Orientation::TowardsPoint([0.5, 0.5, -3.0]));
        assert!(n.iter().all(|n| (n[2] + 1.0).abs() < 1e-6), "{:?}", n[0]);
        // a curved cloud rotated: centroid orientation turns with it
        let bowl: Vec<[f32; 3]> =
            plane.iter().map(|p| [p[0], p[1], (p[0] - 0.5).powi(2) + (p[1] - 0.5).powi(2)]).collect();
        let t = Rigid::from_axis_angle(Vector3::new(0.3, -1.0, 0.5), 2.1, Vector3::new(4.0, -1.0, 7.0));
        let a = estimate_normals(&bowl, &s, Orientation::TowardsCentroid);
        let b = estimate_normals(&t.apply_all(&bowl), &s, Orientation::TowardsCentroid);
        for (x, y) in a.iter().zip(&b) {
            let rx = t.rotation * Vector3::new(x[0] as f64, x[1] as f64, x[2] as f64);
            assert!((rx - Vector3::new(y[0] as f64, y[1] as f64, y[2] as f64)).norm() < 1e-4, "{rx:?} {y:?}");
        }
    }

    #[test]
    fn lines_and_isolated_points_have_no_normal() {
        let line: Vec<[f32; 3]> = (0..50).map(|i| [i as f32 * 0.01, 2.0 * i as f32 * 0.01, 0.0]).collect();
        let n = estimate_normals(&line, &HybridSearch::new(0.1, 30), Orientation::None);
        assert!(n.iter().all(|n| !has_normal(n)));
        let sparse: Vec<[f32; 3]> = (0..10).map(|i| [i as f32, 0.0, (i * i) as f32]).collect();
        let n = estimate_normals(&sparse, &HybridSearch::new(0.5, 30), Orientation::None);
        assert!(n.iter().all(|n| !has_normal(n)));
        assert!(estimate_normals(&[], &HybridSearch::new(0.5, 30), Orientation::None).is_empty());
    }
}
