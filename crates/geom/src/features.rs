//! Rotation-invariant per-point inputs for the backbone (issue 12 b; SPEC §3 keeps GeoTransformer's
//! constant ones as the default): eigenvalue "dimensionality" features of each point's local
//! covariance over its level-0 radius neighbours (Weinmann et al., 2015), plus neighbour density
//! and the neighbourhood's spread. All are functions of distances only, so they do not change
//! when a cloud is rotated or moved. Or the cloud's FPFH (issue 19 §1), the descriptor of the
//! classical path, scaled to unit blocks.

use crate::NeighborMatrix;
use nalgebra::{Matrix3, SymmetricEigen, Vector3};
use rayon::prelude::*;

/// Channels of [`local_shape_features`]: 1, linearity, planarity, scattering, surface variation,
/// density, spread.
pub const SHAPE_FEATURES: usize = 7;

/// Per point of `points`: [1, (λ₁−λ₂)/λ₁, (λ₂−λ₃)/λ₁, λ₃/λ₁, λ₃/Σλ, neighbours / limit,
/// √Σλ / radius] with λ₁ ≥ λ₂ ≥ λ₃ the eigenvalues of the neighbours' covariance; a point with
/// fewer than three neighbours gets zeros in the eigenvalue channels. `limit` is the level's
/// neighbour limit (the matrix may be narrower).
pub fn local_shape_features(
    points: &[[f32; 3]],
    neighbors: &NeighborMatrix,
    radius: f64,
    limit: usize,
) -> Vec<[f32; SHAPE_FEATURES]> {
    let limit = limit.max(1) as f64;
    (0..neighbors.rows)
        .into_par_iter()
        .map(|i| {
            let idx: Vec<usize> =
                neighbors.row(i).iter().filter(|&&j| j != neighbors.shadow).map(|&j| j as usize).collect();
            let density = idx.len() as f64 / limit;
            let mut f = [1.0, 0.0, 0.0, 0.0, 0.0, density as f32, 0.0];
            if idx.len() < 3 {
                return f;
            }
            let v = |j: usize| Vector3::new(points[j][0] as f64, points[j][1] as f64, points[j][2] as f64);
            let mean = idx.iter().fold(Vector3::zeros(), |a, &j| a + v(j)) / idx.len() as f64;
            let cov = idx.iter().fold(Matrix3::zeros(), |a, &j| {
                let d = v(j) - mean;
                a + d * d.transpose()
            }) / idx.len() as f64;
            let mut ev: Vec<f64> = SymmetricEigen::new(cov).eigenvalues.iter().map(|x| x.max(0.0)).collect();
            ev.sort_by(|a, b| b.total_cmp(a));
            let (l1, l2, l3) = (ev[0], ev[1], ev[2]);
            let sum = l1 + l2 + l3;
            if l1 > 0.0 {
                f[1] = ((l1 - l2) / l1) as f32;
                f[2] = ((l2 - l3) / l1) as f32;
                f[3] = (l3 / l1) as f32;
                f[4] = (l3 / sum) as f32;
                f[6] = (sum.sqrt() / radius) as f32;
            }
            f
        })
        .collect()
}

/// Normal neighbourhood of [`fpfh_inputs`], in voxels of the input resolution (≤ 30 points).
pub const FPFH_INPUT_NORMAL_RADIUS: f64 = 2.0;
/// Histogram neighbourhood of [`fpfh_inputs`], in voxels (≤ 100 points).
pub const FPFH_INPUT_FEATURE_RADIUS: f64 = 5.0;

/// The FPFH of every point of one cloud as network inputs: normals over 2 voxels oriented towards
/// the cloud's centroid (so rotating or moving the cloud changes nothing), histograms over 5
/// voxels, the classical path's settings; each 11-bin block divided by its sum (200 for a point
/// whose neighbours have histograms, 100 if only its own), so every channel lies in [0, 1] and
/// a described point's channels sum to 3. A point without a normal or neighbours gets zeros.
pub fn fpfh_inputs(points: &[[f32; 3]], voxel: f64) -> Vec<crate::Fpfh> {
    use crate::normals::{estimate_normals, HybridSearch, Orientation};
    let normals = estimate_normals(
        points,
        &HybridSearch::new(FPFH_INPUT_NORMAL_RADIUS * voxel, 30),
        Orientation::TowardsCentroid,
    );
    let mut f = crate::compute_fpfh(points, &normals, &HybridSearch::new(FPFH_INPUT_FEATURE_RADIUS * voxel, 100));
    f.par_iter_mut().for_each(|h| {
        for block in h.chunks_mut(crate::fpfh::FPFH_BINS) {
            let sum: f32 = block.iter().sum();
            if sum > 0.0 {
                block.iter_mut().for_each(|x| *x /= sum);
            }
        }
    });
    f
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::{radius_search, Rigid};

    fn features_of(points: &[[f32; 3]]) -> Vec<[f32; SHAPE_FEATURES]> {
        // a limit above every count: truncation would pick among equidistant grid points by rounding
        let n = points.len();
        let nb = radius_search(points, &[n], points, &[n], 0.12, 40);
        local_shape_features(points, &nb, 0.12, 40)
    }

    #[test]
    fn planes_lines_and_rotations() {
        // a plane patch: planarity dominates; rotated and moved: the same features
        let plane: Vec<[f32; 3]> = (0..400).map(|i| [(i % 20) as f32 * 0.05, (i / 20) as f32 * 0.05, 0.0]).collect();
        let f = features_of(&plane);
        let mid = &f[210];
        assert!(mid[2] > 0.5 && mid[3] < 1e-4 && mid[4] < 1e-4, "{mid:?}");
        let t = Rigid::from_axis_angle(Vector3::new(0.3, -1.0, 0.5), 2.1, Vector3::new(4.0, -1.0, 7.0));
        let g = features_of(&t.apply_all(&plane));
        for (a, b) in f.iter().zip(&g) {
            assert!(a.iter().zip(b).all(|(x, y)| (x - y).abs() < 2e-3), "{a:?} {b:?}");
        }
        // a line: linearity ≈ 1
        let line: Vec<[f32; 3]> = (0..50).map(|i| [i as f32 * 0.05, 0.0, 0.0]).collect();
        let l = features_of(&line)[25];
        assert!(l[1] > 0.99 && l[0] == 1.0, "{l:?}");
        // isolated point: only the constant and the density
        let lone = features_of(&[[0.0, 0.0, 0.0]])[0];
        assert_eq!(&lone[1..5], &[0.0; 4]);
    }

    #[test]
    fn fpfh_inputs_are_unit_blocks_and_rotation_invariant() {
        // a wavy sheet, curved enough for varied histograms; jittered, since a grid puts many
        // neighbours exactly on the radius and many pairs on bin edges
        let jitter = |i: u32, k: u32| ((i.wrapping_mul(2654435761) ^ k.wrapping_mul(40503)) % 1000) as f32 * 1.6e-5;
        let sheet: Vec<[f32; 3]> = (0..900u32)
            .map(|i| {
                let (x, y) = ((i % 30) as f32 * 0.04 + jitter(i, 1), (i / 30) as f32 * 0.04 + jitter(i, 2));
                [x, y, 0.1 * (3.0 * x).sin() * (2.0 * y).cos()]
            })
            .collect();
        let f = fpfh_inputs(&sheet, 0.04);
        let mid = &f[15 * 30 + 15];
        for block in mid.chunks(crate::fpfh::FPFH_BINS) {
            assert!((block.iter().sum::<f32>() - 1.0).abs() < 1e-4, "{block:?}");
        }
        assert!(f.iter().flatten().all(|x| (0.0..=1.0 + 1e-6).contains(x)));
        let t = Rigid::from_axis_angle(Vector3::new(0.3, -1.0, 0.5), 2.1, Vector3::new(4.0, -1.0, 7.0));
        let g = fpfh_inputs(&t.apply_all(&sheet), 0.04);
        // float rounding may move a pair across a bin edge: a few points, never many
        let moved = f.iter().zip(&g).filter(|(a, b)| a.iter().zip(b.iter()).any(|(x, y)| (x - y).abs() > 1e-3)).count();
        assert!(moved * 20 < f.len(), "rotation changed the inputs of {moved} of {} points", f.len());
        // an isolated point: no normal, all zeros
        assert!(fpfh_inputs(&[[0.0, 0.0, 0.0]], 0.04)[0].iter().all(|&x| x == 0.0));
    }
}
