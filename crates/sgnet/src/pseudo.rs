//! Real multi-view training pairs with verified pseudo ground truth (issue 19 §2): scans of one
//! place are registered pairwise by the classical path and ICP, and a pose is kept only when it
//! is verified three ways: the shared confidence above a strict bar, ICP converged, and, where
//! a place has three or more scans, at least one cycle T_ab·T_bc·T_ca through the pair within 1°
//! and two voxels of the identity.

use crate::registrar::{Registrar, Status};
use crate::Result;
use sgnet_geom::Rigid;

/// The default confidence bar: well above `register`'s 0.2 (no correct pose of the shared
/// pairs' 3DMatch ones scores above 0.76, the held-in self-pairs 0.8–0.99).
pub const PSEUDO_MIN_CONFIDENCE: f64 = 0.5;
/// Cycle tolerance: rotation (degrees) and translation (voxels).
pub const CYCLE_DEG: f64 = 1.0;
pub const CYCLE_VOXELS: f64 = 2.0;

/// The place a scan shows, from its name: digit runs replaced by `#` (`capture0001` and
/// `capture0003` are one place, `room_scan1` and `room_scan2` another).
pub fn place_of(name: &str) -> String {
    let mut out = String::new();
    for c in name.chars() {
        if c.is_ascii_digit() {
            if !out.ends_with('#') {
                out.push('#');
            }
        } else {
            out.push(c);
        }
    }
    out
}

#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct PseudoPair {
    pub target: usize,
    pub source: usize,
    /// Source → target.
    #[serde(serialize_with = "crate::registrar::rows")]
    pub transform: Rigid,
    pub confidence: f64,
    /// The verification voxel (the cycle's translation unit).
    pub voxel: f64,
    /// The smallest cycle error through this pair, (degrees, voxels), when a cycle exists.
    pub cycle: Option<(f64, f64)>,
    /// `None` when kept; else why not.
    pub rejected: Option<String>,
}

/// Registers every pair of scans of each place (`names` give the places) and verifies each pose.
/// `progress(done, total)` after each pair.
pub fn pseudo_pairs(
    registrar: &Registrar,
    clouds: &[Vec<[f32; 3]>],
    names: &[String],
    min_confidence: f64,
    mut progress: impl FnMut(usize, usize),
) -> Result<Vec<PseudoPair>> {
    let places: Vec<String> = names.iter().map(|n| place_of(n)).collect();
    let pairs: Vec<(usize, usize)> = (0..clouds.len())
        .flat_map(|t| (t + 1..clouds.len()).map(move |s| (t, s)))
        .filter(|&(t, s)| places[t] == places[s])
        .collect();
    let mut out = Vec::with_capacity(pairs.len());
    for (done, &(t, s)) in pairs.iter().enumerate() {
        let r = registrar.register(&clouds[s], &clouds[t]);
        let (transform, confidence, voxel, rejected) = match r {
            Ok(r) => {
                let why = match (&r.status, &r.refinement) {
                    (Status::Failed(why), _) => Some(why.clone()),
                    _ if r.confidence < min_confidence => {
                        Some(format!("confidence {:.3} below the bar {min_confidence:.2}", r.confidence))
                    }
                    (_, Some(f)) if !f.converged => Some(format!("ICP did not converge ({} iterations)", f.iterations)),
                    (_, None) => Some(format!("no ICP refinement: {}", r.refinement_skipped.unwrap_or_default())),
                    _ => None,
                };
                (r.transform, r.confidence, r.verification.overlap.tau / crate::verify::OVERLAP_TAU, why)
            }
            Err(e) => (Rigid::identity(), 0.0, 0.0, Some(e.to_string())),
        };
        out.push(PseudoPair { target: t, source: s, transform, confidence, voxel, cycle: None, rejected });
        progress(done + 1, pairs.len());
    }
    check_cycles(&mut out, &places);
    Ok(out)
}

/// Sets each surviving pair's best cycle and rejects it when its place has three or more scans
/// and no cycle of surviving pairs through it closes within tolerance.
pub fn check_cycles(pairs: &mut [PseudoPair], places: &[String]) {
    let pose = |pairs: &[PseudoPair], a: usize, b: usize| -> Option<Rigid> {
        // a ← b
        pairs.iter().find(|p| p.rejected.is_none() && p.target == a.min(b) && p.source == a.max(b)).map(|p| {
            if p.target == a {
                p.transform
            } else {
                p.transform.inverse()
            }
        })
    };
    let mut verdicts = Vec::with_capacity(pairs.len());
    for p in pairs.iter() {
        let (a, b) = (p.target, p.source);
        let scans_here = places.iter().filter(|x| **x == places[a]).count();
        if p.rejected.is_some() || scans_here < 3 {
            verdicts.push((None, p.rejected.clone()));
            continue;
        }
        let mut best: Option<(f64, f64)> = None;
        for c in (0..places.len()).filter(|&c| c != a && c != b && places[c] == places[a]) {
            let (Some(ab), Some(bc), Some(ca)) = (pose(pairs, a, b), pose(pairs, b, c), pose(pairs, c, a)) else {
                continue;
            };
            let e = ab.compose(&bc).compose(&ca);
            let err = (sgnet_eval::rre_deg(&e, &Rigid::identity()), e.translation.norm() / p.voxel.max(1e-12));
            if best
                .is_none_or(|b| err.0.max(err.1 / CYCLE_VOXELS * CYCLE_DEG) < b.0.max(b.1 / CYCLE_VOXELS * CYCLE_DEG))
            {
                best = Some(err);
            }
        }
        let why = match best {
            None => Some("no closed cycle: the other pairs of its place did not verify".to_string()),
            Some((r, t)) if r > CYCLE_DEG || t > CYCLE_VOXELS => {
                Some(format!("cycle error {r:.2}° / {t:.2} voxels (at most {CYCLE_DEG}° / {CYCLE_VOXELS})"))
            }
            _ => None,
        };
        verdicts.push((best, why));
    }
    for (p, (cycle, why)) in pairs.iter_mut().zip(verdicts) {
        p.cycle = cycle;
        p.rejected = why;
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::Vector3;

    #[test]
    fn places_ignore_the_numbers() {
        assert_eq!(place_of("pcl_pairwise_capture0001"), place_of("pcl_pairwise_capture0005"));
        assert_eq!(place_of("opencalib_l2l_0001_top"), "opencalib_l#l_#_top");
        assert_ne!(place_of("pcl_room_scan1"), place_of("pcl_pairwise_capture0001"));
    }

    fn pair(t: usize, s: usize, tr: Rigid) -> PseudoPair {
        PseudoPair { target: t, source: s, transform: tr, confidence: 0.9, voxel: 0.05, cycle: None, rejected: None }
    }

    #[test]
    fn a_cycle_that_does_not_close_rejects_its_pairs() {
        let x = [
            Rigid::identity(),
            Rigid::from_axis_angle(Vector3::z(), 0.3, Vector3::new(1.0, 0.0, 0.0)),
            Rigid::from_axis_angle(Vector3::x(), -0.2, Vector3::new(0.0, 1.0, 0.5)),
        ];
        let rel = |a: usize, b: usize| x[a].inverse().compose(&x[b]);
        let places = vec!["p#".to_string(); 3];
        let mut good = vec![pair(0, 1, rel(0, 1)), pair(0, 2, rel(0, 2)), pair(1, 2, rel(1, 2))];
        check_cycles(&mut good, &places);
        assert!(good.iter().all(|p| p.rejected.is_none() && p.cycle.unwrap().0 < 1e-6), "{good:?}");
        // one pose 3° off: the only cycle fails, so all three are rejected
        let off = Rigid::from_axis_angle(Vector3::y(), 3f64.to_radians(), Vector3::zeros());
        let mut bad = vec![pair(0, 1, rel(0, 1)), pair(0, 2, rel(0, 2).compose(&off)), pair(1, 2, rel(1, 2))];
        check_cycles(&mut bad, &places);
        assert!(bad.iter().all(|p| p.rejected.as_deref().is_some_and(|w| w.contains("cycle error"))), "{bad:?}");
        // two scans of a place: no cycle is needed
        let mut two = vec![pair(0, 1, rel(0, 1))];
        check_cycles(&mut two, &["q#".to_string(), "q#".to_string()]);
        assert!(two[0].rejected.is_none() && two[0].cycle.is_none());
    }
}
