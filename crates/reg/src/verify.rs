//! Verification of a pose on the clouds themselves, independent of the method that found it
//! (Open3D's `EvaluateRegistration`, taken both ways): the share of each cloud's points within τ of
//! the other cloud after the pose, and the RMS distance of those points.

use rayon::prelude::*;
use sgnet_geom::{CloudIndex, Rigid};

/// How well a pose aligns two clouds at distance τ.
#[derive(Debug, Clone, Copy, PartialEq, Default, serde::Serialize, serde::Deserialize)]
pub struct Overlap {
    /// Share of source points with a target point within τ after the pose.
    pub fitness_source: f64,
    /// Share of target points with a (moved) source point within τ.
    pub fitness_target: f64,
    /// RMS nearest-neighbour distance of those points, both ways.
    pub inlier_rmse: f64,
    pub tau: f64,
}

/// (count within τ, Σd²) of `queries` against `index`.
fn within(queries: &[[f32; 3]], index: &CloudIndex, tau2: f32) -> (usize, f64) {
    // fixed chunks summed in order: reproducible to the bit
    let parts: Vec<(usize, f64)> = queries
        .par_chunks(1024)
        .map(|c| {
            c.iter()
                .filter_map(|q| index.nearest(q).filter(|&(_, d2)| d2 < tau2).map(|(_, d2)| d2 as f64))
                .fold((0, 0.0), |a, d| (a.0 + 1, a.1 + d))
        })
        .collect();
    parts.into_iter().fold((0, 0.0), |a, b| (a.0 + b.0, a.1 + b.1))
}

/// The overlap of `src` moved by `transform` with `tgt` at distance `tau` (in the clouds' units).
pub fn evaluate_overlap(src: &[[f32; 3]], tgt: &[[f32; 3]], transform: &Rigid, tau: f64) -> Overlap {
    evaluate_overlap_inliers(src, tgt, transform, tau).0
}

/// [`evaluate_overlap`] with the moved source and its inliers (the moved source points within τ
/// of the target), for what else the caller reads off the overlap.
pub fn evaluate_overlap_inliers(
    src: &[[f32; 3]],
    tgt: &[[f32; 3]],
    transform: &Rigid,
    tau: f64,
) -> (Overlap, Vec<[f32; 3]>, Vec<[f32; 3]>) {
    let moved = transform.apply_all(src);
    let tau2 = (tau * tau) as f32;
    let index = CloudIndex::new(tgt);
    // each moved point's squared distance to the target where within τ, summed as `within` sums
    let near: Vec<Option<f32>> =
        moved.par_iter().map(|q| index.nearest(q).map(|(_, d2)| d2).filter(|&d2| d2 < tau2)).collect();
    let (ks, ss) = near
        .chunks(1024)
        .map(|c| c.iter().flatten().fold((0, 0.0), |a, &d| (a.0 + 1, a.1 + d as f64)))
        .fold((0, 0.0), |a, b| (a.0 + b.0, a.1 + b.1));
    let (kt, st) = within(tgt, &CloudIndex::new(&moved), tau2);
    let inliers: Vec<[f32; 3]> = moved.iter().zip(&near).filter(|(_, d)| d.is_some()).map(|(p, _)| *p).collect();
    let k = ks + kt;
    let o = Overlap {
        fitness_source: ks as f64 / src.len().max(1) as f64,
        fitness_target: kt as f64 / tgt.len().max(1) as f64,
        inlier_rmse: if k > 0 { ((ss + st) / k as f64).sqrt() } else { tau },
        tau,
    };
    (o, moved, inliers)
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::Vector3;

    #[test]
    fn overlap_of_a_cloud_with_itself_and_a_shifted_half() {
        let pts: Vec<[f32; 3]> = (0..400).map(|i| [(i % 20) as f32 * 0.1, (i / 20) as f32 * 0.1, 0.0]).collect();
        let o = evaluate_overlap(&pts, &pts, &Rigid::identity(), 0.05);
        assert_eq!((o.fitness_source, o.fitness_target, o.inlier_rmse), (1.0, 1.0, 0.0));
        // half of the source lies off the target
        let half: Vec<[f32; 3]> = pts.iter().filter(|p| p[0] < 0.95).copied().collect();
        let shift = Rigid::new(nalgebra::Matrix3::identity(), Vector3::new(1.0, 0.0, 0.0));
        let o = evaluate_overlap(&half, &pts, &shift, 0.05);
        assert!((o.fitness_source - 1.0).abs() < 1e-9 && (o.fitness_target - 0.5).abs() < 1e-9, "{o:?}");
        let far = Rigid::new(nalgebra::Matrix3::identity(), Vector3::new(10.0, 0.0, 0.0));
        let o = evaluate_overlap(&pts, &pts, &far, 0.05);
        assert_eq!((o.fitness_source, o.fitness_target), (0.0, 0.0));
    }
}
