//! Cloud statistics for reports and auto-scaling: bounds, the typical point spacing, and the
//! scale that brings a cloud to a trained number of superpoints.

use crate::neighbors::CloudIndex;

/// Median nearest-neighbour distance over an evenly spaced sample of up to `max_samples` points
/// (the cloud's point spacing; a 3DMatch fragment gives ≈ 2.5 cm). `None` for fewer than 2 points.
pub fn estimate_spacing(points: &[[f32; 3]], max_samples: usize) -> Option<f32> {
    if points.len() < 2 {
        return None;
    }
    let index = CloudIndex::new(points);
    let step = (points.len() / max_samples.max(1)).max(1);
    let mut d: Vec<f32> =
        points.iter().step_by(step).filter_map(|p| index.nearest_k(p, 2).get(1).map(|&(d2, _)| d2.sqrt())).collect();
    if d.is_empty() {
        return None;
    }
    d.sort_unstable_by(f32::total_cmp);
    Some(d[d.len() / 2])
}

/// Axis-aligned bounds (min, max).
pub fn bounds(points: &[[f32; 3]]) -> Option<([f32; 3], [f32; 3])> {
    let first = *points.first()?;
    Some(points.iter().fold((first, first), |(mut lo, mut hi), p| {
        for k in 0..3 {
            lo[k] = lo[k].min(p[k]);
            hi[k] = hi[k].max(p[k]);
        }
        (lo, hi)
    }))
}

/// Superpoint counts per cloud that the models were trained with (3DMatch fragments give 300–700
/// at 20 cm; KITTI sweeps a few hundred at 4.8 m).
pub const SUPERPOINT_RANGE: (usize, usize) = (100, 1500);
/// The count [`scale_for_superpoints`] aims at when a cloud is outside that range.
pub const SUPERPOINT_TARGET: usize = 400;

/// The superpoint count aimed at for clouds of at least `n_points` points: a sparse cloud cannot
/// have more superpoints than ~1/40 of its points (3DMatch: ~1/47).
fn superpoint_target(n_points: usize) -> usize {
    SUPERPOINT_TARGET.min((n_points / 40).max(8))
}

/// The superpoint counts a model trained at its scale sees, for clouds of at least `n_points`
/// points: [`SUPERPOINT_RANGE`], its lower end lowered for sparse clouds.
pub fn trained_superpoint_range(n_points: usize) -> (usize, usize) {
    (SUPERPOINT_RANGE.0.min(superpoint_target(n_points)), SUPERPOINT_RANGE.1)
}

fn superpoints_at(points: &[[f32; 3]], sp_voxel: f64, scale: f64) -> usize {
    crate::grid_subsample(points, (sp_voxel / scale) as f32, crate::VoxelOrder::Sorted).len()
}

/// The factor α by which both clouds are multiplied so that the larger one has a trained number of
/// superpoints at the voxel `sp_voxel`: 1 when its count is already in [`SUPERPOINT_RANGE`], else
/// the α (log-bisection) that brings it to [`SUPERPOINT_TARGET`]. One rule for inference and for
/// bringing training scans to the model's scale.
pub fn scale_for_superpoints(a: &[[f32; 3]], b: &[[f32; 3]], sp_voxel: f64) -> f64 {
    let count = |s: f64| superpoints_at(a, sp_voxel, s).max(superpoints_at(b, sp_voxel, s));
    let n_min = a.len().min(b.len());
    let target = superpoint_target(n_min);
    let (low, high) = trained_superpoint_range(n_min);
    let n1 = count(1.0);
    if (low..=high).contains(&n1) {
        return 1.0;
    }
    let (mut lo, mut hi) = if n1 < low { (0.0f64, 12.0f64) } else { (-12.0f64, 0.0f64) };
    for _ in 0..40 {
        let mid = 0.5 * (lo + hi);
        if count(mid.exp2()) < target {
            lo = mid;
        } else {
            hi = mid;
        }
    }
    hi.exp2()
}

/// A voxel at which the larger of two clouds keeps about `target` points (a surface's count goes
/// as 1/v²; three secant steps from the point spacing), never below the spacing: the classical
/// path's resolution in the clouds' own units, whatever those are. `None` for clouds of < 2 points.
pub fn voxel_for_points(a: &[[f32; 3]], b: &[[f32; 3]], target: usize) -> Option<f64> {
    let spacing = estimate_spacing(a, 2000).into_iter().chain(estimate_spacing(b, 2000)).fold(0f32, f32::max) as f64;
    if !(spacing > 0.0 && spacing.is_finite()) {
        return None;
    }
    let count = |v: f64| {
        let n = |p: &[[f32; 3]]| crate::grid_subsample(p, v as f32, crate::VoxelOrder::Sorted).len();
        n(a).max(n(b)).max(1)
    };
    let target = target.max(1);
    let mut v = spacing;
    for _ in 0..3 {
        let n = count(v);
        if n <= target {
            break;
        }
        // a surface: n ∝ v⁻²; slightly past the estimate so the loop ends below the target
        v *= (n as f64 / target as f64).sqrt().max(1.01);
    }
    Some(v)
}

#[cfg(test)]
mod tests {
    #[test]
    fn spacing_of_a_grid() {
        let pts: Vec<[f32; 3]> = (0..400).map(|i| [(i % 20) as f32 * 0.025, (i / 20) as f32 * 0.025, 0.0]).collect();
        let s = super::estimate_spacing(&pts, 1000).unwrap();
        assert!((s - 0.025).abs() < 1e-6, "{s}");
        // 400 grid points asked for 100: about twice the spacing
        let v = super::voxel_for_points(&pts, &pts, 100).unwrap();
        assert!((0.045..0.06).contains(&v), "{v}");
        assert_eq!(super::voxel_for_points(&pts, &pts, 1000).unwrap(), s as f64);
        assert!(super::voxel_for_points(&pts[..1], &pts[..1], 10).is_none());
    }
}
