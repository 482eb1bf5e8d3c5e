//! Point-to-plane ICP (Chen & Medioni; the linearised Gauss–Newton step of Low 2004) as a final
//! refinement: correspondences are nearest target points within `max_correspondence_distance`,
//! target normals come from the PCA of their k nearest neighbours (sgnet-geom).

use nalgebra::{Matrix3, Matrix6, Vector3, Vector6};
use rayon::prelude::*;
use sgnet_geom::{estimate_normals, HybridSearch, Orientation, RadiusIndex, Rigid};

#[derive(Debug, Clone, PartialEq)]
pub struct IcpConfig {
    /// Correspondences farther apart than this (in the clouds' unit) are ignored.
    pub max_correspondence_distance: f32,
    pub max_iterations: usize,
    /// Neighbours used for each target normal.
    pub normal_neighbors: usize,
    /// Stop when an update (ω radians, t) is smaller than this: √((`lever`·|ω|)² + |t + ω × `pivot`|²).
    pub tolerance: f64,
    /// The rotation's lever arm in that test: 1 (with `pivot` at the origin) compares the update's
    /// norm; the fine finish gives the moved source's RMS distance from its centroid (`pivot`), so
    /// that the test is the RMS distance its points move (input units) at any scale and origin.
    pub lever: f64,
    pub pivot: [f64; 3],
}

impl Default for IcpConfig {
    fn default() -> Self {
        IcpConfig {
            max_correspondence_distance: 0.05,
            max_iterations: 30,
            normal_neighbors: 20,
            tolerance: 1e-6,
            lever: 1.0,
            pivot: [0.0; 3],
        }
    }
}

#[derive(Debug, Clone, PartialEq)]
pub struct IcpResult {
    pub transform: Rigid,
    /// Fraction of source points with a correspondence at the end.
    pub fitness: f64,
    /// RMS point-to-plane residual of those correspondences.
    pub inlier_rmse: f64,
    pub iterations: usize,
    pub converged: bool,
}

#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum IcpError {
    #[error("ICP needs at least 6 points in each cloud (source {src}, target {tgt})")]
    TooFewPoints { src: usize, tgt: usize },
    #[error(
        "ICP found only {found} correspondences within {radius}; the initial pose is too far off \
         or max_correspondence_distance is too small for these clouds' units"
    )]
    TooFewCorrespondences { found: usize, radius: f32 },
}

/// Σ JᵀJ, Σ Jᵀr, Σ r², count: the normal equations of one ICP step.
type Normal = (Matrix6<f64>, Vector6<f64>, f64, usize);

/// Refines `init` (src → tgt) by point-to-plane ICP.
pub fn icp_point_to_plane(
    src: &[[f32; 3]],
    tgt: &[[f32; 3]],
    init: &Rigid,
    cfg: &IcpConfig,
) -> Result<IcpResult, IcpError> {
    if src.len() < 6 || tgt.len() < 6 {
        return Err(IcpError::TooFewPoints { src: src.len(), tgt: tgt.len() });
    }
    let normals = estimate_normals(tgt, &HybridSearch::new(f64::INFINITY, cfg.normal_neighbors), Orientation::None);
    icp_point_to_plane_with_normals(src, tgt, &normals, init, cfg)
}

/// [`icp_point_to_plane`] with the target's normals given (`normals[i]` of `tgt[i]`; signs
/// do not matter), for a target refined against many times; `cfg.normal_neighbors` is unused.
pub fn icp_point_to_plane_with_normals(
    src: &[[f32; 3]],
    tgt: &[[f32; 3]],
    normals: &[[f32; 3]],
    init: &Rigid,
    cfg: &IcpConfig,
) -> Result<IcpResult, IcpError> {
    if src.len() < 6 || tgt.len() < 6 || normals.len() != tgt.len() {
        return Err(IcpError::TooFewPoints { src: src.len(), tgt: tgt.len().min(normals.len()) });
    }
    // correspondences only within the distance: a radius search, fast for the far points
    let index = RadiusIndex::new(tgt, cfg.max_correspondence_distance);
    let r2 = cfg.max_correspondence_distance * cfg.max_correspondence_distance;
    let mut t = *init;
    let mut converged = false;
    let mut iterations = 0;
    // (JᵀJ, Jᵀr, Σr², count) over the correspondences of `t`
    let accumulate = |t: &Rigid| {
        // fixed chunks summed in order: the same input gives the same pose, bit for bit
        let zero = || (Matrix6::zeros(), Vector6::zeros(), 0.0, 0usize);
        let add = |a: Normal, b: Normal| (a.0 + b.0, a.1 + b.1, a.2 + b.2, a.3 + b.3);
        let parts: Vec<_> = src
            .par_chunks(1024)
            .map(|chunk| {
                chunk
                    .iter()
                    .filter_map(|p| {
                        let q = t.apply(p);
                        let (j, _) = index.nearest_within(&q, r2)?;
                        let s = Vector3::new(q[0] as f64, q[1] as f64, q[2] as f64);
                        let g = tgt[j as usize];
                        let n = normals[j as usize];
                        let n = Vector3::new(n[0] as f64, n[1] as f64, n[2] as f64);
                        let r = (s - Vector3::new(g[0] as f64, g[1] as f64, g[2] as f64)).dot(&n);
                        let c = s.cross(&n);
                        let jrow = Vector6::new(c[0], c[1], c[2], n[0], n[1], n[2]);
                        Some((jrow * jrow.transpose(), jrow * r, r * r, 1usize))
                    })
                    .fold(zero(), add)
            })
            .collect();
        parts.into_iter().fold(zero(), add)
    };
    for it in 0..cfg.max_iterations {
        iterations = it + 1;
        let (jtj, jtr, _, count) = accumulate(&t);
        if count < 6 {
            return Err(IcpError::TooFewCorrespondences { found: count, radius: cfg.max_correspondence_distance });
        }
        let Some(x) = jtj.cholesky().map(|c| c.solve(&(-jtr))) else {
            break;
        };
        let w = Vector3::new(x[0], x[1], x[2]);
        let step = if w.norm() > 0.0 {
            Rigid::from_axis_angle(w, w.norm(), Vector3::new(x[3], x[4], x[5]))
        } else {
            Rigid::new(Matrix3::identity(), Vector3::new(x[3], x[4], x[5]))
        };
        t = step.compose(&t);
        let at_pivot = Vector3::new(x[3], x[4], x[5]) + w.cross(&Vector3::from(cfg.pivot));
        if (cfg.lever * w.norm()).hypot(at_pivot.norm()) < cfg.tolerance {
            converged = true;
            break;
        }
    }
    let (_, _, sse, count) = accumulate(&t);
    Ok(IcpResult {
        transform: t,
        fitness: count as f64 / src.len() as f64,
        inlier_rmse: if count > 0 { (sse / count as f64).sqrt() } else { f64::INFINITY },
        iterations,
        converged,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Three walls and a floor with some clutter: well constrained in all six directions.
    fn room() -> Vec<[f32; 3]> {
        let mut p = Vec::new();
        let h = 0.04f32;
        for i in 0..50 {
            for j in 0..50 {
                let (a, b) = (i as f32 * h, j as f32 * h);
                p.push([a, b, 0.0]);
                p.push([a, 0.0, b * 0.8]);
                p.push([0.0, a, b * 0.6]);
                if i < 10 && j < 10 {
                    p.push([1.0 + a, 1.0, b * 0.5]); // a box face
                }
            }
        }
        p
    }

    #[test]
    fn recovers_a_small_perturbation() {
        let tgt = room();
        let gt =
            Rigid::from_axis_angle(Vector3::new(0.2, -0.5, 1.0), 3f64.to_radians(), Vector3::new(0.03, -0.02, 0.01));
        let src = gt.inverse().apply_all(&tgt); // gt maps src onto tgt
        let cfg = IcpConfig { max_correspondence_distance: 0.15, ..Default::default() };
        let r = icp_point_to_plane(&src, &tgt, &Rigid::identity(), &cfg).unwrap();
        assert!((r.transform.rotation - gt.rotation).abs().max() < 1e-4, "{:?}", r.transform);
        assert!((r.transform.translation - gt.translation).abs().max() < 1e-4);
        assert!(r.fitness > 0.95 && r.inlier_rmse < 1e-4);
    }

    #[test]
    fn far_off_start_is_a_clear_error() {
        let tgt = room();
        let src: Vec<[f32; 3]> = tgt.iter().map(|p| [p[0] + 50.0, p[1], p[2]]).collect();
        let e = icp_point_to_plane(&src, &tgt, &Rigid::identity(), &IcpConfig::default()).unwrap_err();
        assert!(matches!(e, IcpError::TooFewCorrespondences { .. }));
        assert!(icp_point_to_plane(&src[..3], &tgt, &Rigid::identity(), &IcpConfig::default()).is_err());
    }
}
