//! Fast Point Feature Histograms (Rusu, Blodow & Beetz, ICRA 2009), binned as Open3D 0.20 does:
//! for each point p and neighbour q (hybrid search, p itself skipped) the Darboux-frame angles
//! (θ, α, φ) of the pair, source chosen as the end whose normal is closer to the connecting line;
//! 11 bins each over [−π, π], [−1, 1], [−1, 1] → the 33-bin SPFH, each block summing to 100.
//! FPFH(p) = SPFH(p) + the neighbours' SPFH weighted by 1/d², each 11-bin block rescaled to 100.

use crate::normals::{has_normal, HybridSearch};
use crate::rigid::point_f64 as v3;
use nalgebra::Vector3;
use rayon::prelude::*;

/// Bins per angle.
pub const FPFH_BINS: usize = 11;
/// Length of a descriptor: three angles × 11 bins.
pub const FPFH_DIM: usize = 3 * FPFH_BINS;

pub type Fpfh = [f32; FPFH_DIM];

/// (θ, α, φ) of the pair (p1, n1) → (p2, n2); None when the points coincide or the frame is
/// degenerate (the connecting line along the source normal).
pub fn pair_features(p1: Vector3<f64>, n1: Vector3<f64>, p2: Vector3<f64>, n2: Vector3<f64>) -> Option<[f64; 3]> {
    let mut d = p2 - p1;
    let len = d.norm();
    if len == 0.0 {
        return None;
    }
    let (c1, c2) = (n1.dot(&d) / len, n2.dot(&d) / len);
    // the source is the end whose normal makes the smaller angle with the line
    // acos is decreasing: the larger |cos| is the smaller angle
    let (u, n_t, phi) = if c1.abs() < c2.abs() {
        d = -d;
        (n2, n1, -c2)
    } else {
        (n1, n2, c1)
    };
    let v = d.cross(&u);
    let vn = v.norm();
    if vn == 0.0 {
        return None;
    }
    let v = v / vn;
    let w = u.cross(&v);
    Some([w.dot(&n_t).atan2(u.dot(&n_t)), v.dot(&n_t), phi])
}

#[inline]
fn bin(x: f64, lo: f64, hi: f64) -> usize {
    let b = (FPFH_BINS as f64 * (x - lo) / (hi - lo)).floor();
    if b.is_nan() || b < 0.0 {
        0
    } else {
        (b as usize).min(FPFH_BINS - 1)
    }
}

/// FPFH of every point. Points without a normal (the zero vector of
/// [`crate::normals::estimate_normals`]) take no part and get an all-zero descriptor, as do points
/// without a neighbour that has one.
pub fn compute_fpfh(points: &[[f32; 3]], normals: &[[f32; 3]], search: &HybridSearch) -> Vec<Fpfh> {
    assert_eq!(points.len(), normals.len(), "one normal per point");
    // each point's neighbours with normals, itself skipped: (d², j)
    let neighbors: Vec<Vec<(f32, u32)>> = search
        .all_neighbors(points)
        .into_par_iter()
        .enumerate()
        .map(|(i, mut nb)| {
            if !has_normal(&normals[i]) {
                return Vec::new();
            }
            // the nearest is the point itself (or a duplicate of it)
            if let Some(k) = nb.iter().position(|&(_, j)| j as usize == i) {
                nb.remove(k);
            } else if !nb.is_empty() {
                nb.remove(0);
            }
            nb.retain(|&(_, j)| has_normal(&normals[j as usize]));
            nb
        })
        .collect();
    let spfh: Vec<Fpfh> = (0..points.len())
        .into_par_iter()
        .map(|i| {
            let mut h = [0f32; FPFH_DIM];
            let nb = &neighbors[i];
            if nb.is_empty() {
                return h;
            }
            let incr = 100.0 / nb.len() as f64;
            let mut acc = [0f64; FPFH_DIM];
            let (p, n) = (v3(&points[i]), v3(&normals[i]));
            for &(_, j) in nb {
                let j = j as usize;
                // a degenerate pair counts as all-zero angles, as in Open3D
                let f = pair_features(p, n, v3(&points[j]), v3(&normals[j])).unwrap_or([0.0; 3]);
                acc[bin(f[0], -std::f64::consts::PI, std::f64::consts::PI)] += incr;
                acc[FPFH_BINS + bin(f[1], -1.0, 1.0)] += incr;
                acc[2 * FPFH_BINS + bin(f[2], -1.0, 1.0)] += incr;
            }
            for k in 0..FPFH_DIM {
                h[k] = acc[k] as f32;
            }
            h
        })
        .collect();
    (0..points.len())
        .into_par_iter()
        .map(|i| {
            let mut out = [0f32; FPFH_DIM];
            let nb = &neighbors[i];
            if nb.is_empty() {
                return out;
            }
            let mut acc = [0f64; FPFH_DIM];
            let mut sums = [0f64; 3];
            for &(d2, j) in nb {
                if d2 == 0.0 {
                    continue;
                }
                let w = 1.0 / d2 as f64;
                for (k, &s) in spfh[j as usize].iter().enumerate() {
                    let x = s as f64 * w;
                    acc[k] += x;
                    sums[k / FPFH_BINS] += x;
                }
            }
            for k in 0..FPFH_DIM {
                let s = sums[k / FPFH_BINS];
                let scaled = if s != 0.0 { acc[k] * 100.0 / s } else { acc[k] };
                out[k] = (scaled + spfh[i][k] as f64) as f32;
            }
            out
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::normals::{estimate_normals, Orientation};
    use crate::Rigid;

    /// Random points on a bumpy surface (no grid: a grid puts many pairs exactly on bin edges).
    fn sphere_patch() -> Vec<[f32; 3]> {
        let mut st = 11u64;
        let mut u = || {
            st = st.wrapping_mul(6364136223846793005).wrapping_add(1442695040888963407);
            (st >> 11) as f64 / (1u64 << 53) as f64
        };
        (0..1600)
            .map(|_| {
                let (a, b) = (1.2 * u(), 2.4 * u());
                let r = 1.0 + 0.05 * (5.0 * a).sin() * (3.0 * b).cos();
                [(r * a.sin() * b.cos()) as f32, (r * a.sin() * b.sin()) as f32, (r * a.cos()) as f32]
            })
            .collect()
    }

    #[test]
    fn blocks_sum_to_200_and_descriptors_are_rotation_invariant() {
        let pts = sphere_patch();
        let ns = HybridSearch::new(0.1, 30);
        let fs = HybridSearch::new(0.2, 100);
        let n = estimate_normals(&pts, &ns, Orientation::TowardsCentroid);
        let f = compute_fpfh(&pts, &n, &fs);
        for d in f.iter().filter(|d| d.iter().any(|&x| x > 0.0)) {
            for b in 0..3 {
                let s: f32 = d[b * FPFH_BINS..(b + 1) * FPFH_BINS].iter().sum();
                assert!((s - 200.0).abs() < 1e-2, "{s}");
            }
        }
        let t = Rigid::from_axis_angle(Vector3::new(0.3, -1.0, 0.5), 2.1, Vector3::new(4.0, -1.0, 7.0));
        let moved = t.apply_all(&pts);
        let g = compute_fpfh(&moved, &estimate_normals(&moved, &ns, Orientation::TowardsCentroid), &fs);
        let l1 = |a: &Fpfh, b: &Fpfh| a.iter().zip(b.iter()).map(|(x, y)| (x - y).abs()).sum::<f32>();
        let close = f.iter().zip(&g).filter(|(a, b)| l1(a, b) < 1e-3 * 600.0).count();
        // a bin edge may flip a pair under rounding; nearly all descriptors are the same
        assert!(close as f64 > 0.97 * f.len() as f64, "{close} of {}", f.len());
    }

    #[test]
    fn points_without_normals_get_zero_descriptors() {
        let mut pts = sphere_patch();
        pts.push([10.0, 10.0, 10.0]);
        let n = estimate_normals(&pts, &HybridSearch::new(0.1, 30), Orientation::None);
        assert!(!has_normal(&n[pts.len() - 1]));
        let f = compute_fpfh(&pts, &n, &HybridSearch::new(0.2, 100));
        assert!(f[pts.len() - 1].iter().all(|&x| x == 0.0));
        assert!(f.iter().flatten().all(|x| x.is_finite()));
    }
}
