//! One confidence for every method (issue 18 §4): computed on the two clouds, never on a
//! method's own matches, so the network's pose and the classical pose can be compared. Both clouds
//! are brought to one resolution v (the classical path's voxel, [`sgnet_geom::stats::voxel_for_points`]);
//! a pose is scored by its overlap fitness at τ = 1.5·v both ways (Open3D's `EvaluateRegistration`
//! taken from each side, their geometric mean) and
//! by the inlier RMSE relative to τ (points of truly overlapping surfaces sit much closer than τ;
//! surfaces that only cross each other spread over the whole ball).

use nalgebra::{Matrix6, Vector3, Vector6};
use sgnet_geom::normals::median_surface_variation;
use sgnet_geom::{estimate_normals, grid_subsample, has_normal, HybridSearch, Orientation, Rigid, VoxelOrder};
use sgnet_reg::{evaluate_overlap, Overlap};

/// Above this [`Verifier::surface_variation`] a cloud is no scanned surface.
pub const MAX_SURFACE_VARIATION: f64 = 0.18;
/// Below this [`Verifier::constraint`] the geometry does not determine a pose.
pub const MIN_CONSTRAINT: f64 = 1e-3;

/// Points each cloud keeps at the verification (and classical) voxel.
pub const VERIFY_POINTS: usize = 5000;
/// τ of the overlap, in voxels.
pub const OVERLAP_TAU: f64 = 1.5;
/// Inlier RMSE / τ of points spread evenly over a τ-disc (surfaces crossing at random): √½.
const RMSE_RANDOM: f64 = std::f64::consts::FRAC_1_SQRT_2;
/// Inlier RMSE / τ of a correct alignment of real scans (0.29–0.6 on held-in self-pairs).
const RMSE_ALIGNED: f64 = 0.4;

/// How well a pose aligns the two clouds.
#[derive(Debug, Clone, Copy, PartialEq, Default, serde::Serialize, serde::Deserialize)]
pub struct Verification {
    /// The calibrated score in [0, 1] (see [`confidence_of`]).
    pub confidence: f64,
    /// The overlap of the two clouds ([`overlap_fitness`]).
    pub fitness: f64,
    #[serde(flatten)]
    pub overlap: Overlap,
}

/// The score of an overlap: the fitness, discounted as the inlier RMSE moves from that of an
/// alignment towards that of surfaces crossing at random.
pub fn confidence_of(o: &Overlap) -> f64 {
    let fitness = overlap_fitness(o);
    let rho = o.inlier_rmse / o.tau;
    let closeness = ((RMSE_RANDOM - rho) / (RMSE_RANDOM - RMSE_ALIGNED)).clamp(0.0, 1.0);
    (fitness * closeness).clamp(0.0, 1.0)
}

/// The geometric mean of the two overlap shares: a small scan inside a large map still scores
/// √(1 · its share of the map), while a tiny cloud laid anywhere on a large surface (fully
/// "covered" itself) does not score high.
pub fn overlap_fitness(o: &Overlap) -> f64 {
    (o.fitness_source * o.fitness_target).sqrt()
}

/// Both clouds at the verification voxel, ready to score any pose.
#[derive(Debug, Clone)]
pub struct Verifier {
    pub voxel: f64,
    src: Vec<[f32; 3]>,
    tgt: Vec<[f32; 3]>,
}

impl Verifier {
    /// `None` when a cloud has fewer than 2 points (no resolution can be read off it).
    pub fn new(src: &[[f32; 3]], tgt: &[[f32; 3]]) -> Option<Self> {
        let voxel = sgnet_geom::stats::voxel_for_points(src, tgt, VERIFY_POINTS)?;
        Some(Self::at_voxel(src, tgt, voxel))
    }
    pub fn at_voxel(src: &[[f32; 3]], tgt: &[[f32; 3]], voxel: f64) -> Self {
        let g = |p: &[[f32; 3]]| grid_subsample(p, voxel as f32, VoxelOrder::Sorted);
        Verifier { voxel, src: g(src), tgt: g(tgt) }
    }
    /// How well both clouds' surfaces pin a pose down, in [0, 1]: the smallest over the largest
    /// eigenvalue of the point-to-plane information matrix Σ JᵀJ, J = [(p − c)×n / r, n] (Choi et
    /// al. 2015's 6×6, rotations scaled by the cloud's radius r). A plane leaves two
    /// translations free, a line or a sphere rotations: then it is ~0 and no method can find the
    /// pose. 0 when the cloud has no surface normals.
    pub fn constraint(&self) -> f64 {
        constraint_of(&self.src, self.voxel).min(constraint_of(&self.tgt, self.voxel))
    }

    /// A local refinement of `transform` before it is scored: point-to-plane ICP on the
    /// verification clouds (correspondences within 2 voxels), kept only when the verification
    /// improves. A pose a few degrees off its basin's optimum then scores as what it is near.
    pub fn polish(&self, transform: &Rigid) -> (Rigid, Verification) {
        let before = self.verify(transform);
        let cfg = sgnet_reg::IcpConfig {
            max_correspondence_distance: (2.0 * self.voxel) as f32,
            max_iterations: 20,
            ..Default::default()
        };
        match sgnet_reg::icp_point_to_plane(&self.src, &self.tgt, transform, &cfg) {
            Ok(r) if r.transform.rotation.iter().chain(r.transform.translation.iter()).all(|v| v.is_finite()) => {
                let after = self.verify(&r.transform);
                if after.confidence > before.confidence {
                    return (r.transform, after);
                }
                (*transform, before)
            }
            _ => (*transform, before),
        }
    }

    /// The larger [`median_surface_variation`] (30 neighbours) of the two clouds: on held-in real
    /// scans at the verification voxel 0.003–0.13.
    pub fn surface_variation(&self) -> f64 {
        median_surface_variation(&self.src, 30).max(median_surface_variation(&self.tgt, 30))
    }

    /// Scores `transform` (source → target, the caller's units).
    pub fn verify(&self, transform: &Rigid) -> Verification {
        let overlap = evaluate_overlap(&self.src, &self.tgt, transform, OVERLAP_TAU * self.voxel);
        Verification { confidence: confidence_of(&overlap), fitness: overlap_fitness(&overlap), overlap }
    }
}

/// [`Verifier::constraint`] of one cloud at `voxel`.
fn constraint_of(cloud: &[[f32; 3]], voxel: f64) -> f64 {
    let n = estimate_normals(cloud, &HybridSearch::new(2.0 * voxel, 30), Orientation::None);
    let v = |p: &[f32; 3]| Vector3::new(p[0] as f64, p[1] as f64, p[2] as f64);
    let pts: Vec<usize> = (0..cloud.len()).filter(|&i| has_normal(&n[i])).collect();
    if pts.len() < 6 {
        return 0.0;
    }
    let c = pts.iter().map(|&i| v(&cloud[i])).sum::<Vector3<f64>>() / pts.len() as f64;
    let r = (pts.iter().map(|&i| (v(&cloud[i]) - c).norm_squared()).sum::<f64>() / pts.len() as f64).sqrt();
    if r.is_nan() || r <= 0.0 {
        return 0.0;
    }
    let mut m = Matrix6::zeros();
    for &i in &pts {
        let nn = v(&n[i]);
        let a = (v(&cloud[i]) - c).cross(&nn) / r;
        let j = Vector6::new(a[0], a[1], a[2], nn[0], nn[1], nn[2]);
        m += j * j.transpose();
    }
    let e = m.symmetric_eigen().eigenvalues;
    let (lo, hi) = (e.min(), e.max());
    if hi > 0.0 {
        (lo / hi).max(0.0)
    } else {
        0.0
    }
}
