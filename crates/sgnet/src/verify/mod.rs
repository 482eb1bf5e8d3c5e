//! One confidence for every method (issue 18 §4): computed on the two clouds, never on a
//! method's own matches, so the network's pose and the classical pose can be compared. Both clouds
//! are brought to one resolution v (the classical path's voxel, [`sgnet_geom::stats::voxel_for_points`]);
//! a pose is scored by its overlap fitness at τ = 1.5·v both ways (Open3D's `EvaluateRegistration`
//! taken from each side, their geometric mean) and
//! by the inlier RMSE relative to τ (points of truly overlapping surfaces sit much closer than τ;
//! surfaces that only cross each other spread over the whole ball).
//!
//! Evidence beyond the overlap (issue 28 §3) discounts it. Where the target is one
//! view from its origin ([`sgnet_geom::visibility`]), source surfaces put in the space the
//! target's sensor saw through contradict the pose: that discount is part of the score every
//! hypothesis is ranked by. An overlap that is one plane (under a voxel thick) cannot fix the pose
//! along the plane — at low overlap a pose that slides a floor onto a floor scores as high as the
//! truth — so it discounts the confidence reported for the kept pose ([`Verification::reported`]),
//! not the ranking (a flat overlap does not make another pose likelier). So does a loose fit on a
//! thin overlap, by a calibrated plausibility ([`Verification::plausibility`]): a wrong pose of a
//! low-overlap table top or street aligns the plane and grazes what stands on it. And so does a
//! rival ([`Verifier::rival`]): another pose the method proposed, far from the kept one, that
//! verifies about as well — a scene that maps onto itself (a symmetric room, a corridor, a
//! repeated shelf) cannot say which of the two is right.

use nalgebra::{Matrix6, Vector3, Vector6};
use sgnet_geom::normals::median_surface_variation;
use sgnet_geom::visibility::RangeImage;
use sgnet_geom::{
    estimate_normals, grid_subsample, has_normal, point_f64, HybridSearch, Orientation, Rigid, VoxelOrder,
};
use sgnet_reg::{evaluate_overlap_inliers, Overlap};

mod rival;
mod slide;
pub use rival::Rival;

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

/// Thickness of the overlap (RMS, in voxels, across its flattest direction) under which it counts
/// as one plane, and over which it counts in full; a linear discount between.
const FLAT: (f64, f64) = (0.7, 1.0);
/// Share of the moved source in the target's seen-through space under which a pose counts in
/// full, and over which it is contradicted. On the development pairs (scripts/make_dev_set.py and
/// low-overlap self-pairs, any rotation) correct poses reach 0.09 (fused fragments: their origin
/// is one of the fused views, not every surface was seen from it) and wrong ones 0.29–0.44.
const FREE_SPACE: (f64, f64) = (0.15, 0.30);
/// Above this share in the seen-through space a pose that verifies well is still in doubt, and
/// `auto` asks the network too: correct poses of the development pairs reach 0.09, and a wrong
/// classical pose that out-verified the wider search sat at 0.146 (the network's, the truth, at
/// 0.01). Not a trigger of the wider search: judged by the overlap, that search's best above
/// 0.25 is an over-covering flip more often than the truth.
const FREE_SPACE_DOUBT: f64 = 0.10;
/// A point is in free space when it lies nearer than the target's return by this many τ.
const FREE_SPACE_MARGIN: f64 = 3.0;
/// The target counts as one view from its origin when at most this share of its points hides
/// behind a nearer return (fused fragments 0.02–0.08, LiDAR sweeps ~0.15 at the ground's grazing
/// angles; a room in world coordinates 0.47).
const SINGLE_VIEW: f64 = 0.2;

/// The plausibility of a kept pose (issue 28 §3): a logistic model P(correct) = σ(w₀ + w₁ ln c +
/// w₂ ρ + w₃ min(t, 6)) in the flat-discounted confidence c, the inlier RMSE over τ (ρ) and the
/// overlap's thickness t in voxels. A tight fit on a thick overlap is trusted; a loose fit on a
/// thin one (the table tops and ground planes of low-overlap pairs, where a wrong pose aligns the
/// plane and only grazes what stands on it) is not. Fitted by `scripts/fit_plausibility.py` on
/// 285 registrations (the development and shared pairs and the held-in `self`/`selflow` sets at
/// 0°/90°/180°); see the README for what it changes on sets it did not see.
const PLAUSIBILITY: [f64; 4] = [8.661, 0.487, -21.268, 1.048];
/// Thickness (voxels) above which the overlap counts as thick for `PLAUSIBILITY`.
const PLAUSIBLE_THICKNESS: f64 = 6.0;
/// The plausibility under which the reported confidence is 0, and over which it counts in full.
/// Lenient: a correct pose of a noisy scan (a crop pair of the ETH ASL apartment laser scan:
/// 0.47 τ over 2.8 voxels) scores 0.70, and (0.4, 0.8) would fail it; over the five sets of the
/// README's table this ramp leaves 17 wrong `ok` of 23 where (0.4, 0.8) leaves 15.
const PLAUSIBLE: (f64, f64) = (0.3, 0.65);

/// The rival's ratio (its confidence over the kept pose's) under which the reported confidence
/// counts in full, and over which it is 0; a linear discount between. Chosen on the eval JSONs
/// of the README's sets (1,011 registrations at 0°/90°/180°): wrong `ok` 28 → 5, correct `ok`
/// 722 → 692, and 29 of those 30 correct poses have a rival that verifies higher than they do
/// (SC²'s best by inliers was right, the clouds' evidence points elsewhere). A ramp 0.05 later
/// leaves 7 wrong `ok`, 0.1 later 13; counting rivals only beyond 4–8 τ instead of
/// [`Verifier::rival`]'s 3 keeps 3–9 more correct poses and 1–4 more wrong ones.
const AMBIGUOUS: (f64, f64) = (0.85, 0.95);

/// How well a pose aligns the two clouds.
#[derive(Debug, Clone, Copy, PartialEq, Default, serde::Serialize, serde::Deserialize)]
pub struct Verification {
    /// The calibrated score in [0, 1] that ranks poses (see [`confidence_of`] and the free-space
    /// discount of the module documentation).
    pub confidence: f64,
    /// The overlap of the two clouds ([`overlap_fitness`]).
    pub fitness: f64,
    #[serde(flatten)]
    pub overlap: Overlap,
    /// RMS thickness of the overlap across its flattest direction, in voxels (0: no overlap).
    #[serde(default)]
    pub overlap_thickness: f64,
    /// Share of the moved source points, among those the target's sensor looked along, that lie in
    /// the space it saw through; None when the target is not one view from its origin.
    #[serde(default)]
    pub free_space_violation: Option<f64>,
    /// The best-verified other pose the method proposed, far from this one (set for a kept pose
    /// by [`Verifier::rival`]).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub rival: Option<Rival>,
}

impl Verification {
    /// The confidence reported for a kept pose: [`Self::confidence`] with the flat-overlap
    /// discount, the plausibility discount ([`Self::plausibility`]) and the rival's ([`Verifier::rival`]).
    pub fn reported(&self) -> f64 {
        self.flat_discounted() * ramp(self.plausibility(), PLAUSIBLE) * (1.0 - ramp(self.rival_ratio(), AMBIGUOUS))
    }

    /// The rival's confidence over this pose's (0 without a rival).
    fn rival_ratio(&self) -> f64 {
        self.rival.map_or(0.0, |r| r.ratio)
    }

    fn flat_discounted(&self) -> f64 {
        self.confidence * ramp(self.overlap_thickness, FLAT)
    }

    /// The inlier RMSE over τ (1 without an overlap).
    fn looseness(&self) -> f64 {
        if self.overlap.tau > 0.0 {
            self.overlap.inlier_rmse / self.overlap.tau
        } else {
            1.0
        }
    }

    /// P(the pose is right) in (0, 1): σ(w₀ + w₁ ln c + w₂ ρ + w₃ min(t, 6)) in the flat-discounted
    /// confidence c, the inlier RMSE over τ (ρ) and the overlap's thickness t in voxels, with
    /// weights fitted by `scripts/fit_plausibility.py`. A tight fit or a thick overlap is
    /// plausible, a loose fit on a thin overlap is not.
    pub fn plausibility(&self) -> f64 {
        let [w0, w1, w2, w3] = PLAUSIBILITY;
        let c = self.flat_discounted().max(1e-3);
        let z = w0 + w1 * c.ln() + w2 * self.looseness() + w3 * self.overlap_thickness.min(PLAUSIBLE_THICKNESS);
        1.0 / (1.0 + (-z).exp())
    }

    /// Whether the pose can be taken without a second opinion at `bar`: it ranks at `bar` or
    /// above and no free-space evidence is against it. A pose in doubt is compared with what the
    /// other method finds (the shared verification chooses), not failed for it.
    pub fn settled(&self, bar: f64) -> bool {
        self.confidence >= bar && self.free_space_violation.is_none_or(|f| f <= FREE_SPACE_DOUBT)
    }

    /// Why the discounts lowered the confidence, if they did (for a failed status).
    pub fn discount_reason(&self) -> Option<String> {
        let mut why = Vec::new();
        if self.overlap_thickness < FLAT.1 {
            why.push(format!(
                "the overlap is one plane ({:.2} voxels thick): the clouds cannot fix the pose along it",
                self.overlap_thickness
            ));
        }
        let p = self.plausibility();
        if p < PLAUSIBLE.1 && self.flat_discounted() > 0.0 {
            why.push(format!(
                "the fit is loose for so thin an overlap (inlier RMSE {:.2} τ over {:.1} voxels: plausibility {p:.2})",
                self.looseness(),
                self.overlap_thickness
            ));
        }
        if let Some(r) = self.rival.filter(|r| r.ratio > AMBIGUOUS.0) {
            why.push(format!(
                "another pose fits about as well ({:.2} against {:.2}, turned {:.1}° and moved {:.3} from this one): \
                 the scene maps onto itself (symmetric or repeated), so the clouds cannot tell which is right",
                r.confidence, self.confidence, r.rotation_deg, r.displacement
            ));
        }
        if let Some(f) = self.free_space_violation.filter(|&f| f > FREE_SPACE.0) {
            why.push(format!(
                "{:.0}% of the source lands in space the target's sensor saw empty (a view from its origin)",
                100.0 * f
            ));
        }
        (!why.is_empty()).then(|| why.join("; "))
    }
}

/// 0 at or below `lo`, 1 at or above `hi`, linear between.
fn ramp(x: f64, (lo, hi): (f64, f64)) -> f64 {
    ((x - lo) / (hi - lo)).clamp(0.0, 1.0)
}

/// RMS spread of `points` along their flattest direction (the square root of the covariance's
/// smallest eigenvalue); 0 for fewer than 4 points.
fn thickness(points: &[[f32; 3]]) -> f64 {
    if points.len() < 4 {
        return 0.0;
    }
    let v = point_f64;
    let c = sgnet_geom::centroid(points);
    let cov = points.iter().map(|p| (v(p) - c) * (v(p) - c).transpose()).sum::<nalgebra::Matrix3<f64>>()
        / points.len() as f64;
    cov.symmetric_eigen().eigenvalues.min().max(0.0).sqrt()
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
    /// The target seen from its origin, when it is one view from there.
    view: Option<RangeImage>,
    /// The target's normals for [`Verifier::polish`], estimated at its first call (every pose of
    /// a registration is polished against the same target).
    tgt_normals: std::sync::OnceLock<Vec<[f32; 3]>>,
}

impl Verifier {
    /// `None` when a cloud has fewer than 2 points (no resolution can be read off it).
    pub fn new(src: &[[f32; 3]], tgt: &[[f32; 3]]) -> Option<Self> {
        let voxel = sgnet_geom::stats::voxel_for_points(src, tgt, VERIFY_POINTS)?;
        Some(Self::at_voxel(src, tgt, voxel))
    }
    pub fn at_voxel(src: &[[f32; 3]], tgt: &[[f32; 3]], voxel: f64) -> Self {
        let g = |p: &[[f32; 3]]| grid_subsample(p, voxel as f32, VoxelOrder::Sorted);
        let tgt = g(tgt);
        let margin = (FREE_SPACE_MARGIN * OVERLAP_TAU * voxel) as f32;
        let view = RangeImage::new(&tgt, margin).filter(|v| v.self_occlusion <= SINGLE_VIEW);
        Verifier { voxel, src: g(src), tgt, view, tgt_normals: Default::default() }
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
        self.polish_from(transform, self.verify(transform), &self.src)
    }

    /// [`Self::polish`] of `transform`, verified as `before`, with the ICP on `src` (the
    /// verification source or a subset of it); the result is verified on the whole.
    fn polish_from(&self, transform: &Rigid, before: Verification, src: &[[f32; 3]]) -> (Rigid, Verification) {
        let cfg = sgnet_reg::IcpConfig {
            max_correspondence_distance: (2.0 * self.voxel) as f32,
            max_iterations: 20,
            ..Default::default()
        };
        let normals = self.target_normals();
        match sgnet_reg::icp_point_to_plane_with_normals(src, &self.tgt, normals, transform, &cfg) {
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

    /// The target's normals over the ICP's neighbourhood, estimated once (those
    /// `icp_point_to_plane` would estimate on each call).
    fn target_normals(&self) -> &[[f32; 3]] {
        let k = sgnet_reg::IcpConfig::default().normal_neighbors;
        self.tgt_normals
            .get_or_init(|| estimate_normals(&self.tgt, &HybridSearch::new(f64::INFINITY, k), Orientation::None))
    }

    /// The larger [`median_surface_variation`] (30 neighbours) of the two clouds: on held-in real
    /// scans at the verification voxel 0.003–0.13.
    pub fn surface_variation(&self) -> f64 {
        median_surface_variation(&self.src, 30).max(median_surface_variation(&self.tgt, 30))
    }

    /// Scores `transform` (source → target, the caller's units).
    pub fn verify(&self, transform: &Rigid) -> Verification {
        let tau = OVERLAP_TAU * self.voxel;
        let (overlap, moved, inliers) = evaluate_overlap_inliers(&self.src, &self.tgt, transform, tau);
        let overlap_thickness = thickness(&inliers) / self.voxel;
        // too few rays along the target's view to say anything: no evidence either way
        let free_space_violation = self.view.as_ref().and_then(|v| {
            let (seen, inside) = v.free_space_hits(&moved, (FREE_SPACE_MARGIN * tau) as f32);
            (seen >= 50).then(|| inside as f64 / seen as f64)
        });
        Verification {
            confidence: confidence_of(&overlap) * (1.0 - free_space_violation.map_or(0.0, |f| ramp(f, FREE_SPACE))),
            fitness: overlap_fitness(&overlap),
            overlap,
            overlap_thickness,
            free_space_violation,
            rival: None,
        }
    }

    /// Whether the target counts as one view from its origin (the free-space evidence applies).
    pub fn target_is_single_view(&self) -> bool {
        self.view.is_some()
    }
}

/// [`Verifier::constraint`] of one cloud at `voxel`.
fn constraint_of(cloud: &[[f32; 3]], voxel: f64) -> f64 {
    let n = estimate_normals(cloud, &HybridSearch::new(2.0 * voxel, 30), Orientation::None);
    let v = point_f64;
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

#[cfg(test)]
mod tests {
    use super::*;

    /// The inside of a room corner seen from the origin (floor, two walls), 4 cm spacing.
    fn corner(with_walls: bool) -> Vec<[f32; 3]> {
        let mut p = Vec::new();
        for i in 0..50 {
            for j in 0..50 {
                let (a, b) = (i as f32 * 0.04 - 1.0, j as f32 * 0.04);
                p.push([a, b + 0.5, -1.0]);
                if with_walls {
                    p.push([a, 2.5, b - 1.0]);
                    p.push([1.0, b + 0.5, a * 0.5 - 0.5]);
                }
            }
        }
        p
    }

    #[test]
    fn free_space_contradicts_a_pose_the_view_saw_through() {
        let tgt = corner(true);
        let v = Verifier::at_voxel(&tgt, &tgt, 0.05);
        assert!(v.target_is_single_view());
        let at = v.verify(&Rigid::identity());
        assert!(at.free_space_violation.is_some_and(|f| f < 0.01), "{at:?}");
        assert!(at.overlap_thickness > 2.0 && at.reported() == at.confidence && at.confidence > 0.9, "{at:?}");
        // the same room 0.6 m nearer the sensor: its walls float in the space the view saw empty
        let near = Rigid::new(nalgebra::Matrix3::identity(), Vector3::new(-0.6, -0.6, 0.0));
        let off = v.verify(&near);
        assert!(off.free_space_violation.is_some_and(|f| f > FREE_SPACE.1), "{off:?}");
        assert_eq!(off.confidence, 0.0);
        assert!(off.discount_reason().is_some_and(|w| w.contains("saw empty")));
        // no view from the origin (the target seen from far away): no free-space evidence
        let far: Vec<[f32; 3]> = tgt.iter().map(|p| [p[0] + 40.0, p[1], p[2]]).collect();
        assert!(!Verifier::at_voxel(&far, &far, 0.05).target_is_single_view());
    }

    #[test]
    fn a_flat_overlap_is_reported_unconfirmed_but_ranks_as_before() {
        let floor = corner(false);
        let v = Verifier::at_voxel(&floor, &floor, 0.05);
        let at = v.verify(&Rigid::identity());
        assert!(at.confidence > 0.9 && at.overlap_thickness < FLAT.0, "{at:?}");
        assert_eq!(at.reported(), 0.0);
        assert!(at.discount_reason().is_some_and(|w| w.contains("one plane")));
    }

    #[test]
    fn a_pose_with_evidence_against_it_is_not_settled() {
        let tgt = corner(true);
        let v = Verifier::at_voxel(&tgt, &tgt, 0.05);
        let at = v.verify(&Rigid::identity());
        assert!(at.settled(0.25) && !at.settled(at.confidence + 0.01), "{at:?}");
        // the same ranking score with a tenth of the source seen through: a second look
        let doubted = Verification { free_space_violation: Some(0.12), ..at };
        assert!(doubted.confidence == at.confidence && !doubted.settled(0.25));
        // without a view from the origin there is no evidence either way
        assert!(Verification { free_space_violation: None, ..at }.settled(0.25));
    }

    #[test]
    fn a_loose_fit_on_a_thin_overlap_is_not_reported_ok_and_a_tight_thick_one_is() {
        let overlap = |rho: f64| Overlap { fitness_source: 0.4, fitness_target: 0.4, inlier_rmse: rho * 0.1, tau: 0.1 };
        // the dev set's wrong LiDAR pose: 0.52 τ over 1.07 voxels
        let loose = Verification {
            confidence: 0.35,
            fitness: 0.4,
            overlap: overlap(0.52),
            overlap_thickness: 1.07,
            free_space_violation: None,
            rival: None,
        };
        assert!(loose.plausibility() < PLAUSIBLE.0 && loose.reported() == 0.0, "{}", loose.plausibility());
        assert!(loose.discount_reason().is_some_and(|w| w.contains("loose")));
        // a correct fused-fragment pose: as loose, but over 4.4 voxels
        let thick = Verification { overlap_thickness: 4.4, ..loose };
        assert!(thick.plausibility() > PLAUSIBLE.1 && thick.reported() == thick.confidence);
        // a correct thin self-pair, tight (0.4 τ) over 1.6 voxels, and a correct pose of a noisy
        // laser scan's crop pair (0.47 τ over 2.8 voxels, 0.22): both reported in full
        let tight = Verification { confidence: 0.37, overlap: overlap(0.40), overlap_thickness: 1.6, ..loose };
        let noisy = Verification { confidence: 0.219, overlap: overlap(0.471), overlap_thickness: 2.8, ..loose };
        for v in [tight, noisy] {
            assert_eq!(v.reported(), v.confidence, "plausibility {}", v.plausibility());
        }
    }
}
