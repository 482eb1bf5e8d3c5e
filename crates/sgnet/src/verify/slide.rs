//! A rival along the overlap's weakest translation (issue 28 §3): in a corridor, or along a
//! shelf, the walls hold every translation but one, and a pose slid along that axis lays the
//! walls on each other as well as the truth does; only what faces along the axis (door frames,
//! boxes, the corridor's ends) tells where it belongs, and an ICP with a short reach does not feel
//! it. SC²'s seeds do not always propose the shift back. The shifts along the axis are scored on
//! the two clouds, and the best are polished and verified as rivals, with the ratio bounded by the
//! inliers that face along the axis: a shift is a rival only where what pins the axis fits as
//! well, not where it just lays more wall on wall (a crop's overlap grows as its source slides
//! onto the target). The kept pose stays kept.

use super::{Rival, Verification, Verifier, OVERLAP_TAU};
use nalgebra::{Matrix3, SymmetricEigen, Vector3};
use rayon::prelude::*;
use sgnet_geom::{CloudIndex, Rigid};
use sgnet_reg::evaluate_overlap_inliers;

/// The search runs only where the overlap's translational information (Σ n nᵀ over the target
/// normals at its inliers) has its smallest eigenvalue below this share of its largest: a
/// corridor or a table top slid ~0.001, 3DMatch kitchens 0.2–0.3 (where shifts found nothing
/// better but rivals at up to 0.88 of correct poses).
const WEAK: f64 = 0.1;
/// A point faces along the axis where its target normal's component along it is at least this.
const FACING: f32 = 0.5;
/// Shifts every this many τ, from `NEAREST` τ (closer is the kept pose's imprecision, as on a
/// plane) out to `REACH` τ on either side.
const STEP: f64 = 2.0;
const NEAREST: f64 = 10.0;
const REACH: f64 = 40.0;
/// The best shifts (by their bounded share of the kept pose's inliers) polished as rivals.
const SHIFTS_POLISHED: usize = 2;

impl Verifier {
    /// The unit translation the overlap at `transform` constrains least (target frame), where its
    /// smallest translational eigenvalue is under a tenth of its largest: a corridor's axis, a
    /// direction along a table top. None where the overlap holds every translation.
    pub fn weak_translation(&self, transform: &Rigid) -> Option<Vector3<f64>> {
        let (_, _, inliers) = evaluate_overlap_inliers(&self.src, &self.tgt, transform, OVERLAP_TAU * self.voxel);
        weakest_translation(&inliers, &CloudIndex::new(&self.tgt), self.target_normals())
    }

    /// The best rival among the shifts of `kept` (verified as `at`) along its overlap's weakest
    /// translation, where the overlap leaves one translation weak; its ratio is bounded by its
    /// inliers facing along the axis over the kept pose's.
    pub fn slide_rival(&self, kept: &Rigid, at: &Verification) -> Option<Rival> {
        let tau = OVERLAP_TAU * self.voxel;
        let tau2 = (tau * tau) as f32;
        let (_, _, inliers) = evaluate_overlap_inliers(&self.src, &self.tgt, kept, tau);
        let normals = self.target_normals();
        let index = CloudIndex::new(&self.tgt);
        let axis = weakest_translation(&inliers, &index, normals)?;
        let a = [axis.x as f32, axis.y as f32, axis.z as f32];
        // (inlier, facing along the axis) of one moved source point
        let hit = |q: &[f32; 3]| match index.nearest(q) {
            Some((j, d2)) if d2 < tau2 => {
                let n = normals[j as usize];
                (true, (n[0] * a[0] + n[1] * a[1] + n[2] * a[2]).abs() >= FACING)
            }
            _ => (false, false),
        };
        let count = |pts: &[[f32; 3]], p: &Rigid| {
            pts.par_iter()
                .map(|q| hit(&p.apply(q)))
                .fold(|| (0, 0), |c, h| (c.0 + h.0 as usize, c.1 + h.1 as usize))
                .reduce(|| (0, 0), |x, y| (x.0 + y.0, x.1 + y.1))
        };
        let sparse = self.sparse_source();
        let (kept_in, kept_facing) = count(&sparse, kept);
        let shifted = |s: f64| Rigid::new(Matrix3::identity(), axis * s).compose(kept);
        let steps = (REACH / STEP) as i32;
        let nearest = (NEAREST / STEP).ceil() as i32;
        let mut starts: Vec<(f64, Rigid)> = (-steps..=steps)
            .filter(|k| k.abs() >= nearest)
            .map(|k| {
                let p = shifted(k as f64 * STEP * tau);
                let (inl, facing) = count(&sparse, &p);
                let share = (inl as f64 / kept_in.max(1) as f64).min(facing as f64 / kept_facing.max(1) as f64);
                (share, p)
            })
            .filter(|(share, _)| *share >= super::rival::WORTH_POLISHING)
            .collect();
        starts.sort_by(|x, y| y.0.total_cmp(&x.0));
        starts.truncate(SHIFTS_POLISHED);
        let facing_of = |p: &Rigid| count(&self.src, p).1 as f64;
        let kept_facing = facing_of(kept).max(1.0);
        let rivals: Vec<Option<Rival>> = starts
            .into_par_iter()
            .map(|(_, start)| {
                let (p, v) = self.polish_from(&start, self.verify(&start), &sparse);
                self.as_rival(&p, &v, kept, at, NEAREST * tau, facing_of(&p) / kept_facing)
            })
            .collect();
        rivals.into_iter().flatten().reduce(|x, y| if y.ratio > x.ratio { y } else { x })
    }
}

/// The unit translation the overlap (its inlier points, in the target's frame) constrains least,
/// where its smallest eigenvalue is under `WEAK` of its largest.
fn weakest_translation(inliers: &[[f32; 3]], index: &CloudIndex, normals: &[[f32; 3]]) -> Option<Vector3<f64>> {
    let m = inliers
        .iter()
        .filter_map(|p| index.nearest(p))
        .map(|(j, _)| normals[j as usize])
        .map(|n| Vector3::new(n[0] as f64, n[1] as f64, n[2] as f64))
        .filter(|n| n.norm_squared() > 0.25)
        .fold(Matrix3::zeros(), |m, n| m + n * n.transpose());
    let e = SymmetricEigen::new(m);
    let (lo, hi) = (e.eigenvalues.min(), e.eigenvalues.max());
    (hi > 0.0 && lo < WEAK * hi).then(|| e.eigenvectors.column(e.eigenvalues.imin()).normalize())
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A corridor 1.5 m wide with walls 1 m high at 3 cm and four boxes (0.3 m) against its walls
    /// at uneven spacing, cut to x ∈ [x0, x1].
    fn corridor(x0: f32, x1: f32) -> Vec<[f32; 3]> {
        let s = 0.03f32;
        let steps = |a: f32, b: f32| (0..=((b - a) / s) as usize).map(move |k| a + k as f32 * s);
        let mut p: Vec<[f32; 3]> = steps(0.0, 8.0).flat_map(|x| steps(0.0, 1.5).map(move |y| [x, y, 0.0])).collect();
        for z in steps(0.0, 1.0).skip(1) {
            p.extend(steps(0.0, 8.0).flat_map(|x| [[x, 0.0, z], [x, 1.5, z]]));
        }
        for (bx, by) in [(1.1f32, 0.0f32), (2.4, 1.2), (3.7, 0.0), (5.9, 1.2)] {
            for u in steps(0.0, 0.3) {
                for v in steps(0.0, 0.3) {
                    p.extend([
                        [bx + u, by + v, 0.3],
                        [bx, by + u, v],
                        [bx + 0.3, by + u, v],
                        [bx + u, by, v],
                        [bx + u, by + 0.3, v],
                    ]);
                }
            }
        }
        p.retain(|q| q[0] >= x0 && q[0] <= x1);
        p
    }

    #[test]
    fn a_pose_slid_along_a_corridor_has_the_truth_as_rival_and_the_truth_has_none() {
        // the source's overlap grows as it slides onto the target: more wall on wall, but the
        // boxes no longer fit
        let (src, tgt) = (corridor(0.0, 5.0), corridor(2.0, 8.0));
        let v = Verifier::new(&src, &tgt).expect("verifier");
        let (truth, at) = v.polish(&Rigid::identity());
        let r = v.slide_rival(&truth, &at);
        assert!(r.is_none_or(|r| r.ratio < 0.85), "the truth has a rival: {r:?}");
        for dx in [-0.9, 1.0] {
            let (slid, at) = v.polish(&Rigid::new(Matrix3::identity(), Vector3::new(dx, 0.0, 0.0)));
            let r = v.slide_rival(&slid, &at).expect("a rival");
            // the truth, or a shift that lays one box on another and more wall on wall: either
            // verifies higher and has its boxes fitting
            assert!(r.ratio > 1.0 && r.displacement > 0.6, "slid {dx}: {r:?}");
        }
        // a room closed at both ends holds every translation: no search
        let mut room: Vec<[f32; 3]> = corridor(0.0, 2.0);
        for z in 1..=33 {
            room.extend(
                (0..=50)
                    .flat_map(|k| [[0.0, k as f32 * 0.03, z as f32 * 0.03], [2.0, k as f32 * 0.03, z as f32 * 0.03]]),
            );
        }
        let v = Verifier::new(&room, &room).expect("verifier");
        let (p, at) = v.polish(&Rigid::identity());
        let (_, _, inliers) = evaluate_overlap_inliers(&v.src, &v.tgt, &p, OVERLAP_TAU * v.voxel);
        assert!(weakest_translation(&inliers, &CloudIndex::new(&v.tgt), v.target_normals()).is_none());
        assert!(v.slide_rival(&p, &at).is_none());
    }
}
