//! A rival to the kept pose (issue 28 §3): the best-verified of the other poses a method proposed
//! (SC²'s next seeds, the other method's pose, the wider search's hypotheses) that moves the
//! source by more than [`APART`] τ from the kept pose. Where it verifies about as well, the scene
//! maps onto itself — a symmetric room turned half round, a corridor or shelf slid by one
//! repetition — and the clouds cannot tell the two poses apart; the reported confidence says so
//! ([`super::Verification::reported`]). The ranking is untouched: the kept pose stays kept.

use super::{Verification, Verifier, OVERLAP_TAU};
use rayon::prelude::*;
use sgnet_geom::Rigid;

/// RMS displacement of the verification source (in τ) over which a pose counts as another pose:
/// the polish of one basin ends within ~1 τ of its optimum.
const APART: f64 = 3.0;
/// A proposed pose is polished (and so can be a rival) only when its raw verification reaches
/// this share of the kept pose's: a pose a few degrees off its optimum scores about half of it.
const WORTH_POLISHING: f64 = 0.5;
/// A rival's polish runs its ICP on every this many source points (then verifies on them all):
/// a rival only has to be scored near its optimum, not refined to it.
const STRIDE: usize = 4;

/// The best rival of a kept pose.
#[derive(Debug, Clone, Copy, PartialEq, Default, serde::Serialize, serde::Deserialize)]
pub struct Rival {
    /// Its confidence (the ranking score, as [`Verification::confidence`]).
    pub confidence: f64,
    /// Its confidence over the kept pose's.
    pub ratio: f64,
    /// Its rotation from the kept pose (degrees) and the RMS distance it moves the source points
    /// from where the kept pose puts them (the clouds' units).
    pub rotation_deg: f64,
    pub displacement: f64,
}

impl Verifier {
    /// The best-verified of `poses` (each with its verification when already polished and
    /// scored) apart from `kept`, whose verification is `at`; None when no pose is apart or none
    /// verifies above 0.
    pub fn rival(&self, kept: &Rigid, at: &Verification, poses: &[(Rigid, Option<Verification>)]) -> Option<Rival> {
        let tau = OVERLAP_TAU * self.voxel;
        let apart = |p: &Rigid| {
            let d = sgnet_reg::rms_displacement(&self.src, p, kept);
            (d > APART * tau).then_some(d)
        };
        let sparse: Vec<[f32; 3]> = self.src.iter().step_by(STRIDE).copied().collect();
        // polished side by side; the best taken in the given order (the first on a tie)
        let rivals: Vec<Option<Rival>> = poses
            .par_iter()
            .map(|(p, v)| {
                apart(p)?;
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
                let d = apart(&p)?;
                (v.confidence > 0.0).then(|| Rival {
                    confidence: v.confidence,
                    ratio: v.confidence / at.confidence.max(1e-9),
                    rotation_deg: sgnet_reg::pose_change(&p, kept).0,
                    displacement: d,
                })
            })
            .collect();
        rivals.into_iter().flatten().reduce(|a, b| if b.confidence > a.confidence { b } else { a })
    }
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
