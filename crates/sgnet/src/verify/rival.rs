//! A rival to the kept pose (issue 28 §3): the best-verified of the other poses a method proposed
//! (SC²'s next seeds, the other method's pose, the wider search's hypotheses) that moves the
//! source by more than [`APART`] τ from the kept pose. Where it verifies about as well, the scene
//! maps onto itself — a symmetric room turned half round, a corridor or shelf slid by one
//! repetition — and the clouds cannot tell the two poses apart; the reported confidence says so
//! ([`super::Verification::reported`]). Where most of the overlap is one plane, the moves of the
//! kept pose on that plane are searched as well ([`Verifier::plane_rival`]): a table top turned
//! about its normal; and where the overlap leaves one translation weak, the shifts along it
//! (`slide`): a corridor slid along its axis. The ranking is untouched: the kept pose stays kept.

use super::{Verification, Verifier, OVERLAP_TAU};
use nalgebra::{Matrix3, SymmetricEigen, Vector3};
use rayon::prelude::*;
use sgnet_geom::{point_f64, CloudIndex, Rigid};
use sgnet_reg::evaluate_overlap_inliers;

/// RMS displacement of the verification source (in τ) over which a pose counts as another pose:
/// the polish of one basin ends within ~1 τ of its optimum.
const APART: f64 = 3.0;
/// A proposed pose is polished (and so can be a rival) only when its raw verification reaches
/// this share of the kept pose's: a pose a few degrees off its optimum scores about half of it.
pub(super) const WORTH_POLISHING: f64 = 0.5;
/// A rival's polish runs its ICP on every this many source points (then verifies on them all):
/// a rival only has to be scored near its optimum, not refined to it.
pub(super) const STRIDE: usize = 4;

/// The turns about the overlap's dominant plane are tried every this many degrees, so that a
/// move's polish starts near each optimum.
const TURN_STEP_DEG: f64 = 5.0;
/// Turns are tried only where this share of the overlap lies within τ of one plane.
const PLANE_SHARE: f64 = 0.5;
/// The source points off the plane and the target's that vote for a turn's in-plane shift (thinned
/// evenly beyond).
const VOTE_SOURCE: usize = 256;
const VOTE_TARGET: usize = 512;
/// RMS displacement of the source (in τ) beyond which a move on the plane counts as another pose:
/// along a floor or a corridor's walls a pose slides a few τ at no cost, which is imprecision,
/// not another answer.
const PLANE_APART: f64 = 10.0;
/// Three-point planes tried for the overlap's dominant plane.
const PLANE_TRIALS: usize = 128;
/// The best in-plane moves that are polished as rivals.
const TURNS_POLISHED: usize = 2;
/// Fewer source points than this off the plane under the kept pose: nothing stands on it, and the
/// flat-overlap discount already reports a plane alone.
const MIN_STANDING: usize = 20;

/// The best rival of a kept pose.
#[derive(Debug, Clone, Copy, PartialEq, Default, serde::Serialize, serde::Deserialize)]
pub struct Rival {
    /// Its confidence (the ranking score, as [`Verification::confidence`]).
    pub confidence: f64,
    /// Its confidence over the kept pose's; for a move on the overlap's plane
    /// ([`Verifier::plane_rival`]) bounded by its off-plane inliers over the kept pose's, for a
    /// shift along the overlap's weakest translation ([`Verifier::slide_rival`]) by its inliers
    /// facing along it. The reported confidence falls from 0.85 and is 0 from 0.95.
    pub ratio: f64,
    /// Its rotation from the kept pose (degrees) and the RMS distance it moves the source points
    /// from where the kept pose puts them (the clouds' units).
    pub rotation_deg: f64,
    pub displacement: f64,
}

impl Verifier {
    /// The rival the kept pose is reported against, the one with the highest ratio of: the best of
    /// `poses` ([`Self::rival`]); where the pose would still be reported at `bar` or above, the
    /// best move on the overlap's plane ([`Self::plane_rival`]); and where it would still be
    /// reported at `bar` after that, the best shift along the overlap's weakest translation
    /// ([`Self::slide_rival`]).
    pub fn rival_of(
        &self,
        kept: &Rigid,
        at: &Verification,
        poses: &[(Rigid, Option<Verification>)],
        bar: f64,
    ) -> Option<Rival> {
        let rival = self.rival(kept, at, poses);
        if (Verification { rival, ..*at }).reported() < bar {
            return rival;
        }
        let better = |a: Option<Rival>, b: Option<Rival>| match (a, b) {
            (Some(a), Some(b)) => Some(if b.ratio > a.ratio { b } else { a }),
            (a, b) => a.or(b),
        };
        let rival = better(rival, self.plane_rival(kept, at));
        if (Verification { rival, ..*at }).reported() < bar {
            return rival;
        }
        better(rival, self.slide_rival(kept, at))
    }

    /// The source every [`STRIDE`]th point: a rival's polish runs its ICP on it.
    pub(super) fn sparse_source(&self) -> Vec<[f32; 3]> {
        self.src.iter().step_by(STRIDE).copied().collect()
    }

    /// `p`, verified as `v`, as a rival of `kept`, verified as `at`: when it moves the source by
    /// more than `apart` (RMS) and verifies above 0, with its confidence's ratio to the kept
    /// pose's, at most `bound`.
    pub(super) fn as_rival(
        &self,
        p: &Rigid,
        v: &Verification,
        kept: &Rigid,
        at: &Verification,
        apart: f64,
        bound: f64,
    ) -> Option<Rival> {
        let d = sgnet_reg::rms_displacement(&self.src, p, kept);
        (d > apart && v.confidence > 0.0).then(|| Rival {
            confidence: v.confidence,
            ratio: (v.confidence / at.confidence.max(1e-9)).min(bound),
            rotation_deg: sgnet_reg::pose_change(p, kept).0,
            displacement: d,
        })
    }

    /// The best-verified of `poses` (each with its verification when already polished and
    /// scored) apart from `kept`, whose verification is `at`; None when no pose is apart or none
    /// verifies above 0.
    pub fn rival(&self, kept: &Rigid, at: &Verification, poses: &[(Rigid, Option<Verification>)]) -> Option<Rival> {
        let apart = APART * OVERLAP_TAU * self.voxel;
        let sparse = self.sparse_source();
        // polished side by side; the best taken in the given order (the first on a tie)
        let rivals: Vec<Option<Rival>> = poses
            .par_iter()
            .map(|(p, v)| {
                if sgnet_reg::rms_displacement(&self.src, p, kept) <= apart {
                    return None;
                }
                let (p, v) = match v {
                    Some(v) => (*p, *v),
                    None => {
                        let raw = self.verify(p);
                        if raw.confidence < WORTH_POLISHING * at.confidence {
                            return None;
                        }
                        self.polish_from(p, raw, &sparse)
                    }
                };
                // the polish may have brought it back into the kept pose's basin
                self.as_rival(&p, &v, kept, at, apart, f64::INFINITY)
            })
            .collect();
        rivals.into_iter().flatten().reduce(|a, b| if b.confidence > a.confidence { b } else { a })
    }

    /// A rival among the in-plane moves of the kept pose on the plane most of its overlap lies on
    /// (a table top, a floor). On such a plane every turn and shift fits by the plane alone, which
    /// says nothing about which is right, and SC²'s seeds rarely propose the move where what
    /// stands on the plane fits as well. For every turn about the plane's normal (each 5°; a turn
    /// keeps each point's height over the plane), the source and target points more than 2τ off
    /// the plane vote, pair by pair at one height, for the in-plane shift that lays one on the
    /// other (cells of 2τ). The two moves that bring the most standing source points within τ of
    /// the target (at least half the kept pose's count) and move the source more than 10τ are
    /// polished and verified. A move's ratio is its confidence over the kept pose's, bounded by
    /// its off-plane inliers over the kept pose's: it is a rival only where what stands on the
    /// plane fits as well. None where the overlap is not mostly one plane.
    pub fn plane_rival(&self, kept: &Rigid, at: &Verification) -> Option<Rival> {
        let tau = OVERLAP_TAU * self.voxel;
        let (_, moved, inliers) = evaluate_overlap_inliers(&self.src, &self.tgt, kept, tau);
        let (centre, normal, share) = dominant_plane(&inliers, tau)?;
        if share < PLANE_SHARE {
            return None;
        }
        let index = CloudIndex::new(&self.tgt);
        let tau2 = (tau * tau) as f32;
        let near = |q: &[f32; 3]| index.nearest(q).is_some_and(|(_, d2)| d2 < tau2);
        let off = |q: &[f32; 3]| (point_f64(q) - centre).dot(&normal).abs() > 2.0 * tau;
        // the source points off the plane under the kept pose, in the target's frame: a turn
        // about the normal keeps them off it
        let standing: Vec<[f32; 3]> = moved.into_iter().filter(off).collect();
        let standing_hits = |p: &Rigid| standing.iter().filter(|q| near(&p.apply(q))).count();
        if standing.len() < MIN_STANDING {
            return None;
        }
        let kept_standing = standing_hits(&Rigid::identity());
        // per turn, the in-plane shift most pairs of source and target points at one height agree
        // on (a vote in cells of 2τ): the turn about another axis than the centroid's
        let (u, w) = plane_basis(&normal);
        let height = |q: &Vector3<f64>| (q - centre).dot(&normal);
        let thin = |v: Vec<Vector3<f64>>, m: usize| -> Vec<Vector3<f64>> {
            let step = v.len().div_ceil(m).max(1);
            v.into_iter().step_by(step).collect()
        };
        let s_pts = thin(standing.iter().map(point_f64).collect(), VOTE_SOURCE);
        let t_pts = thin(self.tgt.iter().map(point_f64).filter(|q| height(q).abs() > 2.0 * tau).collect(), VOTE_TARGET);
        let cell = 2.0 * tau;
        let steps = (360.0 / TURN_STEP_DEG).round() as usize;
        let about = |k: usize, shift: Vector3<f64>| {
            let r = Rigid::from_axis_angle(normal, (k as f64 * TURN_STEP_DEG).to_radians(), Vector3::zeros());
            Rigid { translation: centre - r.rotation * centre + shift, ..r }
        };
        let mut candidates: Vec<(usize, Rigid)> = (0..steps)
            .into_par_iter()
            .filter_map(|k| {
                let turn = about(k, Vector3::zeros());
                let mut votes: std::collections::HashMap<(i64, i64), u32> = Default::default();
                for s in &s_pts {
                    let rs = turn.rotation * s + turn.translation;
                    let hs = height(&rs);
                    for t in t_pts.iter().filter(|t| (height(t) - hs).abs() < tau) {
                        let d = t - rs;
                        *votes
                            .entry(((d.dot(&u) / cell).floor() as i64, (d.dot(&w) / cell).floor() as i64))
                            .or_default() += 1;
                    }
                }
                // the most votes, the lowest cell on a tie (the map's order is random)
                let (cell_at, _) = votes.into_iter().max_by(|a, b| a.1.cmp(&b.1).then(b.0.cmp(&a.0)))?;
                let shift = ((cell_at.0 as f64 + 0.5) * u + (cell_at.1 as f64 + 0.5) * w) * cell;
                let pose = about(k, shift);
                let p = pose.compose(kept);
                (sgnet_reg::rms_displacement(&self.src, &p, kept) > PLANE_APART * tau)
                    .then_some((standing_hits(&pose), p))
            })
            .filter(|(hits, _)| *hits as f64 >= WORTH_POLISHING * kept_standing as f64)
            .collect();
        candidates.sort_by_key(|c| std::cmp::Reverse(c.0));
        candidates.truncate(TURNS_POLISHED);
        let sparse = self.sparse_source();
        let off_plane_hits = |p: &Rigid| self.src.par_iter().map(|q| p.apply(q)).filter(|q| off(q) && near(q)).count();
        let kept_hits = off_plane_hits(kept).max(1) as f64;
        let rivals: Vec<Option<Rival>> = candidates
            .into_par_iter()
            .map(|(_, start)| {
                let (p, v) = self.polish_from(&start, self.verify(&start), &sparse);
                self.as_rival(&p, &v, kept, at, PLANE_APART * tau, off_plane_hits(&p) as f64 / kept_hits)
            })
            .collect();
        rivals.into_iter().flatten().reduce(|a, b| if b.ratio > a.ratio { b } else { a })
    }
}

/// Two unit vectors spanning the plane of normal `n`.
fn plane_basis(n: &Vector3<f64>) -> (Vector3<f64>, Vector3<f64>) {
    let other = if n.x.abs() < 0.9 { Vector3::x() } else { Vector3::y() };
    let u = n.cross(&other).normalize();
    (u, n.cross(&u))
}

/// The plane through most of `points`: (a point on it, its unit normal, the share of the points
/// within τ of it). The best of [`PLANE_TRIALS`] planes through three of the points (RANSAC with
/// a fixed seed: the same plane on every run), re-fitted by PCA to the points within τ of it.
/// None for fewer than 10 points.
fn dominant_plane(points: &[[f32; 3]], tau: f64) -> Option<(Vector3<f64>, Vector3<f64>, f64)> {
    let n = points.len();
    if n < 10 {
        return None;
    }
    let pts: Vec<Vector3<f64>> = points.iter().map(point_f64).collect();
    let count = |c: &Vector3<f64>, nv: &Vector3<f64>| pts.iter().filter(|p| (*p - c).dot(nv).abs() < tau).count();
    let mut state = 0x9e37_79b9_7f4a_7c15u64;
    let mut pick = || {
        state = state.wrapping_mul(6_364_136_223_846_793_005).wrapping_add(1_442_695_040_888_963_407);
        ((state >> 33) % n as u64) as usize
    };
    let trials: Vec<(Vector3<f64>, Vector3<f64>)> = (0..PLANE_TRIALS)
        .filter_map(|_| {
            let (a, b, c) = (pts[pick()], pts[pick()], pts[pick()]);
            let nv = (b - a).cross(&(c - a));
            (nv.norm() > 1e-12).then(|| (a, nv.normalize()))
        })
        .collect();
    let (c, nv) = trials.into_par_iter().max_by_key(|(c, nv)| count(c, nv))?;
    // PCA of the points on it
    let on: Vec<Vector3<f64>> = pts.iter().filter(|p| (*p - c).dot(&nv).abs() < tau).copied().collect();
    let (c, nv) = if on.len() >= 3 {
        let m = on.iter().sum::<Vector3<f64>>() / on.len() as f64;
        let cov = on.iter().fold(Matrix3::zeros(), |a, p| a + (p - m) * (p - m).transpose());
        let e = SymmetricEigen::new(cov);
        (m, e.eigenvectors.column(e.eigenvalues.imin()).normalize())
    } else {
        (c, nv)
    };
    let share = count(&c, &nv) as f64 / n as f64;
    nv.iter().all(|v| v.is_finite()).then_some((c, nv, share))
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::Vector3;

    /// A 4 × 2 m floor and its walls (1 m high) at 3 cm; `walls` of them: 4 all round, 3 leaves
    /// the side y = 2 open.
    fn room(walls: usize) -> Vec<[f32; 3]> {
        let s = 0.03f32;
        let steps = |len: f32| (0..=(len / s) as usize).map(move |k| k as f32 * s);
        let mut p: Vec<[f32; 3]> = steps(4.0).flat_map(|x| steps(2.0).map(move |y| [x, y, 0.0])).collect();
        for z in steps(1.0).skip(1) {
            p.extend(steps(4.0).map(|x| [x, 0.0, z]));
            p.extend(steps(2.0).map(|y| [0.0, y, z]));
            p.extend(steps(2.0).map(|y| [4.0, y, z]));
            if walls == 4 {
                p.extend(steps(4.0).map(|x| [x, 2.0, z]));
            }
        }
        p
    }

    /// A half turn about the room's vertical axis through (2, 1).
    fn half_turn() -> Rigid {
        let r = Rigid::from_axis_angle(Vector3::z(), std::f64::consts::PI, Vector3::zeros());
        Rigid { translation: Vector3::new(2.0, 1.0, 0.0) - r.rotation * Vector3::new(2.0, 1.0, 0.0), ..r }
    }

    #[test]
    fn a_room_that_maps_onto_itself_has_a_rival_and_one_that_does_not_has_none_as_good() {
        let kept = Rigid::identity();
        for (walls, symmetric) in [(4, true), (3, false)] {
            let c = room(walls);
            let v = Verifier::new(&c, &c).expect("verifier");
            let at = v.verify(&kept);
            let rival = v.rival(&kept, &at, &[(half_turn(), None)]);
            let reported = Verification { rival, ..at };
            if symmetric {
                let r = rival.expect("the half turn fits");
                assert!(r.ratio > 0.95 && (r.rotation_deg - 180.0).abs() < 1e-6 && r.displacement > 1.0, "{r:?}");
                assert!(reported.reported() < 1e-9, "{reported:?}");
                assert!(reported.discount_reason().is_some_and(|w| w.contains("maps onto itself")));
            } else {
                // the open side turned onto the closed one: under half the kept pose's score
                assert!(rival.is_none_or(|r| r.ratio < 0.85), "{rival:?}");
                assert!((reported.reported() - at.reported()).abs() < 1e-12, "{reported:?}");
                assert!(reported.discount_reason().is_none(), "{reported:?}");
            }
        }
    }

    /// A 1 × 1 m table top at 1 cm with upright cylinders (centre x, centre y, radius) on it.
    fn table(cylinders: &[(f32, f32, f32)]) -> Vec<[f32; 3]> {
        let s = 0.01f32;
        let mut p: Vec<[f32; 3]> =
            (0..=100).flat_map(|i| (0..=100).map(move |j| [i as f32 * s, j as f32 * s, 0.0])).collect();
        for &(cx, cy, r) in cylinders {
            let around = (std::f32::consts::TAU * r / s).ceil() as usize;
            for k in 0..around {
                let a = k as f32 * std::f32::consts::TAU / around as f32;
                p.extend((1..=15).map(|h| [cx + r * a.cos(), cy + r * a.sin(), h as f32 * s]));
            }
        }
        p
    }

    /// A quarter turn about the table's normal through (x, y).
    fn quarter_turn(x: f64, y: f64) -> Rigid {
        let r = Rigid::from_axis_angle(Vector3::z(), std::f64::consts::FRAC_PI_2, Vector3::zeros());
        Rigid { translation: Vector3::new(x, y, 0.0) - r.rotation * Vector3::new(x, y, 0.0), ..r }
    }

    #[test]
    fn a_table_turned_on_itself_is_a_rival_only_where_what_stands_on_it_fits_as_well() {
        let scattered = table(&[(0.2, 0.3, 0.05), (0.75, 0.6, 0.08), (0.4, 0.8, 0.04)]);
        let v = Verifier::new(&scattered, &scattered).expect("verifier");
        // the truth: every turn lays the table on itself, but not the cylinders
        let kept = Rigid::identity();
        let r = v.plane_rival(&kept, &v.verify(&kept));
        assert!(r.is_none_or(|r| r.ratio < 0.85), "{r:?}");
        // a quarter turn off, about the centre or about a point off it (a turn and a shift from
        // the overlap's centroid): the truth comes back as the rival, and fits better
        for (x, y) in [(0.5, 0.5), (0.35, 0.4)] {
            let wrong = quarter_turn(x, y);
            let r = v.plane_rival(&wrong, &v.verify(&wrong)).expect("the truth is found");
            assert!(r.ratio > 1.0 && (r.rotation_deg - 90.0).abs() < 2.0, "about ({x}, {y}): {r:?}");
        }
        // one cylinder at the centre: it fits in every turn, and the table's corners a little less
        let centred = table(&[(0.5, 0.5, 0.06)]);
        let v = Verifier::new(&centred, &centred).expect("verifier");
        let at = v.verify(&kept);
        let r = v.plane_rival(&kept, &at).expect("a turn fits");
        assert!(r.ratio > 0.9, "{r:?}");
        assert!(Verification { rival: Some(r), ..at }.reported() < 0.5 * at.reported(), "{r:?}");
        // a room's floor is under half of its overlap: no turn is tried
        let c = room(4);
        let v = Verifier::new(&c, &c).expect("verifier");
        assert_eq!(v.plane_rival(&kept, &v.verify(&kept)), None);
    }

    #[test]
    fn a_pose_in_the_kept_poses_basin_is_no_rival() {
        let c = room(3);
        let v = Verifier::new(&c, &c).expect("verifier");
        let kept = Rigid::identity();
        let near = Rigid::from_axis_angle(Vector3::z(), 0.0, Vector3::new(v.voxel, 0.0, 0.0));
        assert_eq!(v.rival(&kept, &v.verify(&kept), &[(near, None)]), None);
        assert_eq!(v.rival(&kept, &v.verify(&kept), &[]), None);
    }
}
