//! The fine finish of a verified pose (issue 28 §2): multi-scale point-to-plane ICP ([`crate::icp`],
//! Low 2004's linearised step) from the coarse verification voxel down to the clouds' own
//! resolution, the way Open3D's multi-scale ICP ends finer than it starts. Coarse level k matches
//! within d_k = v / 2ᵏ (v: the coarse voxel) on both clouds gridded at max(d_k / 2, s) (s: the fine
//! voxel), the target's normals estimated there, while d_k > 4.5 s. The fine levels then match
//! within 3 s, 1 s and 0.6 s on the full-resolution clouds (gridded at s only past a point cap),
//! the target's normals over 4 s (30 neighbours). A level stops when a step moves the source's
//! points by under 10⁻³ of its distance. The last distance is under the spacing on purpose: at 1.5 s a
//! sparse scan's point also pairs with target points across curved or unshared surface, which
//! biases the pose (exact-truth object pairs of scripts/make_object_set.py, ~500-point scans:
//! median 1.38° at 1.5 s, 0.38° here). A guard keeps it a refinement: a result that turned the start by
//! `max_deg` or more, or moved the source's points by `max_shift` or more (RMS, so that the guard
//! does not depend on where the frame's origin lies), is dropped, never a replacement pose.

use crate::icp::{icp_point_to_plane_with_normals, IcpConfig};
use nalgebra::Vector3;
use sgnet_geom::{estimate_normals, grid_subsample, point_f64, HybridSearch, Orientation, Rigid, VoxelOrder};
use std::borrow::Cow;

/// A cloud at one resolution with its normals (signs free: point-to-plane does not use them).
#[derive(Debug, Clone)]
pub struct FineCloud {
    pub voxel: f64,
    pub points: Vec<[f32; 3]>,
    pub normals: Vec<[f32; 3]>,
}

impl FineCloud {
    /// `cloud` on a grid of `voxel`, PCA normals over 2 voxels (30 neighbours).
    pub fn new(cloud: &[[f32; 3]], voxel: f64) -> Self {
        let points = grid_subsample(cloud, voxel as f32, VoxelOrder::Sorted);
        let normals = estimate_normals(&points, &HybridSearch::new(2.0 * voxel, 30), Orientation::None);
        FineCloud { voxel, points, normals }
    }
}

#[derive(Debug, Clone, PartialEq)]
pub struct FinishConfig {
    /// The coarsest level's correspondence distance: the verification voxel.
    pub coarse_voxel: f64,
    /// The finest grid: the clouds' own spacing, or the voxel that caps their points.
    pub fine_voxel: f64,
    /// The fine levels' correspondence distances, in fine voxels, on the full-resolution clouds.
    pub fine_distances: Vec<f64>,
    /// The fine levels' target normals: PCA over this many fine voxels (30 neighbours at most).
    pub normal_voxels: f64,
    /// A cloud with more points than this is gridded at the fine voxel for the fine levels.
    pub fine_points: usize,
    pub max_iterations: usize,
    /// The guard: the finish may turn the start by less than this (degrees) …
    pub max_deg: f64,
    /// … and move the source's points by less than this, RMS (the clouds' units).
    pub max_shift: f64,
}

impl FinishConfig {
    /// Levels from `coarse_voxel` to `fine_voxel`; the guard at 5° and 2 coarse voxels (the
    /// coarsest level matches within one; a sparse scan's verified pose can be 3° off, which the
    /// shift bound allows for a small object).
    pub fn new(coarse_voxel: f64, fine_voxel: f64) -> Self {
        FinishConfig {
            coarse_voxel,
            fine_voxel: fine_voxel.min(coarse_voxel),
            fine_distances: vec![3.0, 1.0, 0.6],
            normal_voxels: 4.0,
            fine_points: usize::MAX,
            max_iterations: 30,
            max_deg: 5.0,
            max_shift: 2.0 * coarse_voxel,
        }
    }

    /// The coarse levels' (grid voxel, correspondence distance), coarse first, down to where the
    /// first fine level takes over.
    pub fn levels(&self) -> Vec<(f64, f64)> {
        let first = self.fine_distances.first().copied().unwrap_or(1.0) * self.fine_voxel;
        let mut out = Vec::new();
        let mut d = self.coarse_voxel;
        // a level only where it is clearly coarser than the first fine one
        while d > 1.5 * first {
            out.push(((0.5 * d).max(self.fine_voxel), d));
            d *= 0.5;
        }
        out
    }
}

/// `cloud` for the fine levels: as it is, or on the fine grid past `cfg.fine_points`.
fn full_resolution<'a>(cloud: &'a [[f32; 3]], cfg: &FinishConfig) -> Cow<'a, [[f32; 3]]> {
    if cloud.len() > cfg.fine_points {
        Cow::Owned(grid_subsample(cloud, cfg.fine_voxel as f32, VoxelOrder::Sorted))
    } else {
        Cow::Borrowed(cloud)
    }
}

/// What one level did.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct FinishLevel {
    pub voxel: f64,
    pub distance: f64,
    pub points: (usize, usize),
    pub iterations: usize,
    pub fitness: f64,
    pub inlier_rmse: f64,
}

#[derive(Debug, Clone, PartialEq)]
pub struct Finish {
    /// The refined pose, or the start where the guard or ICP refused.
    pub transform: Rigid,
    pub levels: Vec<FinishLevel>,
    /// Why the start was kept (ICP found no correspondences, or moved too far).
    pub kept_start: Option<String>,
}

/// Rotation angle (degrees) and translation distance between two poses.
pub fn pose_change(a: &Rigid, b: &Rigid) -> (f64, f64) {
    let c = ((a.rotation.transpose() * b.rotation).trace() - 1.0) / 2.0;
    (c.clamp(-1.0, 1.0).acos().to_degrees(), (a.translation - b.translation).norm())
}

/// The RMS distance between `points` moved by `a` and by `b`.
pub fn rms_displacement(points: &[[f32; 3]], a: &Rigid, b: &Rigid) -> f64 {
    let d2: f64 = points
        .iter()
        .map(|p| {
            let (x, y) = (a.apply(p), b.apply(p));
            (0..3).map(|k| ((x[k] - y[k]) as f64).powi(2)).sum::<f64>()
        })
        .sum();
    (d2 / points.len().max(1) as f64).sqrt()
}

/// Refines `init` (src → tgt) level by level; `src`, `tgt` at any resolution finer than the last
/// level (the caller's clouds). A level that fails ends the finish with the levels before it.
pub fn fine_finish(src: &[[f32; 3]], tgt: &[[f32; 3]], init: &Rigid, cfg: &FinishConfig) -> Finish {
    let mut t = *init;
    let mut levels = Vec::new();
    let mut failure = None;
    // the moved source's centroid and RMS distance from it: the stopping test's pivot and lever
    let n = src.len().max(1) as f64;
    let moved = || src.iter().map(|p| point_f64(&init.apply(p)));
    let pivot = moved().sum::<Vector3<f64>>() / n;
    let lever = (moved().map(|q| (q - pivot).norm_squared()).sum::<f64>() / n).sqrt().max(f64::MIN_POSITIVE);
    let mut run = |s: &[[f32; 3]], g: &FineCloud, voxel: f64, distance: f64, t: &mut Rigid| {
        let icp = IcpConfig {
            max_correspondence_distance: distance as f32,
            max_iterations: cfg.max_iterations,
            tolerance: 1e-3 * distance,
            lever,
            pivot: pivot.into(),
            ..Default::default()
        };
        match icp_point_to_plane_with_normals(s, &g.points, &g.normals, t, &icp) {
            Ok(r) if r.transform.rotation.iter().chain(r.transform.translation.iter()).all(|v| v.is_finite()) => {
                levels.push(FinishLevel {
                    voxel,
                    distance,
                    points: (s.len(), g.points.len()),
                    iterations: r.iterations,
                    fitness: r.fitness,
                    inlier_rmse: r.inlier_rmse,
                });
                *t = r.transform;
                None
            }
            Ok(_) => Some(format!("ICP at {distance:.4} gave a non-finite pose")),
            Err(e) => Some(e.to_string()),
        }
    };
    // the source of the last level that ran: the guard's displacement is measured on it
    let mut last: Cow<[[f32; 3]]> = Cow::Borrowed(&[]);
    for (voxel, distance) in cfg.levels() {
        let s = grid_subsample(src, voxel as f32, VoxelOrder::Sorted);
        failure = run(&s, &FineCloud::new(tgt, voxel), voxel, distance, &mut t);
        if failure.is_some() {
            break;
        }
        last = Cow::Owned(s);
    }
    if failure.is_none() && !cfg.fine_distances.is_empty() {
        let (s, g) = (full_resolution(src, cfg), full_resolution(tgt, cfg));
        let search = HybridSearch::new(cfg.normal_voxels * cfg.fine_voxel, 30);
        let g = FineCloud {
            voxel: cfg.fine_voxel,
            normals: estimate_normals(&g, &search, Orientation::None),
            points: g.into_owned(),
        };
        let mut ran = false;
        for &d in &cfg.fine_distances {
            failure = run(&s, &g, cfg.fine_voxel, d * cfg.fine_voxel, &mut t);
            if failure.is_some() {
                break;
            }
            ran = true;
        }
        if ran {
            last = s;
        }
    }
    if levels.is_empty() {
        return Finish { transform: *init, levels, kept_start: failure };
    }
    let (deg, _) = pose_change(&t, init);
    let shift = rms_displacement(&last, &t, init);
    if deg >= cfg.max_deg || shift >= cfg.max_shift {
        let why = format!(
            "the fine ICP turned the pose by {deg:.2}° and moved the points by {shift:.4} RMS (a refinement \
             stays within {:.1}° and {:.4})",
            cfg.max_deg, cfg.max_shift
        );
        return Finish { transform: *init, levels, kept_start: Some(why) };
    }
    Finish { transform: t, levels, kept_start: None }
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::Vector3;

    /// A corner of three walls and a box, sampled densely: every direction constrained.
    fn corner(h: f32) -> Vec<[f32; 3]> {
        let n = (2.0 / h) as usize;
        let mut p = Vec::new();
        for i in 0..n {
            for j in 0..n {
                let (a, b) = (i as f32 * h, j as f32 * h);
                p.push([a, b, 0.0]);
                p.push([a, 0.0, b * 0.8]);
                p.push([0.0, a, b * 0.6]);
                if a < 0.4 && b < 0.4 {
                    p.push([1.0 + a, 1.0, b]);
                    p.push([1.0 + a, 1.0 + b, 0.4]);
                }
            }
        }
        p
    }

    #[test]
    fn levels_go_from_coarse_to_fine() {
        let l = FinishConfig::new(0.08, 0.01).levels();
        assert_eq!(l, vec![(0.04, 0.08)]);
        let l = FinishConfig::new(0.5, 0.01).levels();
        assert_eq!(l.first().map(|x| x.1), Some(0.5));
        assert!(l.last().is_some_and(|x| x.1 > 0.045 && x.1 < 0.1), "{l:?}");
        assert!(l.windows(2).all(|w| w[1].1 < w[0].1 && w[1].0 <= w[0].0), "{l:?}");
        // the fine voxel never exceeds the coarse one: the fine levels only
        assert_eq!(FinishConfig::new(0.01, 0.05).levels(), vec![]);
    }

    #[test]
    fn refines_a_pose_a_degree_off_and_refuses_to_replace_one() {
        let tgt = corner(0.01);
        let gt = Rigid::from_axis_angle(Vector3::new(0.3, 1.0, -0.2), 0.4, Vector3::new(0.2, -0.1, 0.05));
        let src = gt.inverse().apply_all(&tgt);
        let off = Rigid::from_axis_angle(Vector3::new(1.0, 0.0, 1.0), 1f64.to_radians(), Vector3::new(0.01, 0.0, 0.0));
        let start = off.compose(&gt);
        let cfg = FinishConfig::new(0.05, 0.01);
        let f = fine_finish(&src, &tgt, &start, &cfg);
        assert!(f.kept_start.is_none(), "{:?}", f.kept_start);
        let (deg, shift) = pose_change(&f.transform, &gt);
        assert!(deg < 0.01 && shift < 1e-3, "{deg}° {shift}");
        assert_eq!(f.levels.len(), cfg.levels().len() + cfg.fine_distances.len());
        assert_eq!(f.levels.last().map(|l| l.distance), Some(0.006));
        // a guard smaller than the correction: the start comes back
        let f = fine_finish(&src, &tgt, &start, &FinishConfig { max_deg: 0.5, ..cfg });
        assert_eq!(f.transform, start);
        assert!(f.kept_start.is_some_and(|w| w.contains("turned the pose")));
    }

    /// A bumpy cap (curved everywhere, like an object scan), sampled at random points of
    /// [x0, x0 + 1] × [0, 1]: sparse, so that no point of one sample is a point of the other.
    fn bumpy(x0: f64, n: usize, seed: u64) -> Vec<[f32; 3]> {
        let mut st = seed;
        (0..n)
            .map(|_| {
                let (x, y) = (x0 + crate::testing::lcg(&mut st), crate::testing::lcg(&mut st));
                let z = 0.04 * (14.0 * x).sin() * (11.0 * y).cos() + 0.1 * (x * y * 4.0).cos();
                [x as f32, y as f32, z as f32]
            })
            .collect()
    }

    #[test]
    fn a_sparse_curved_scan_ends_near_its_exact_pose() {
        // two independent samples of 600 points sharing 70 % of their extent (spacing ~0.02)
        let tgt = bumpy(0.0, 600, 7);
        let gt = Rigid::from_axis_angle(Vector3::new(0.2, -1.0, 0.4), 0.7, Vector3::new(0.3, 0.1, -0.2));
        let src = gt.inverse().apply_all(&bumpy(0.3, 600, 11));
        let off = Rigid::from_axis_angle(Vector3::new(1.0, 0.5, 0.0), 2f64.to_radians(), Vector3::new(0.01, 0.0, 0.0));
        let start = off.compose(&gt);
        let s = sgnet_geom::stats::voxel_for_points(&src, &tgt, usize::MAX).unwrap();
        let cfg = FinishConfig::new(s, s);
        let f = fine_finish(&src, &tgt, &start, &cfg);
        assert!(f.kept_start.is_none(), "{:?}", f.kept_start);
        let (deg, shift) = pose_change(&f.transform, &gt);
        // a last level at 1.5 spacings, as before, stops at 0.07° here (this finish: 0.026°)
        let wide = fine_finish(&src, &tgt, &start, &FinishConfig { fine_distances: vec![1.5], ..cfg });
        let (wide_deg, _) = pose_change(&wide.transform, &gt);
        assert!(deg < 0.6 * wide_deg && deg < 0.15 && shift < 0.2 * s, "{deg}° {shift} (1.5 s: {wide_deg}°)");
    }
}
