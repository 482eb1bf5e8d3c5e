//! The refinement of the kept pose (`--refine`, issue 28 §2): the fine finish by default —
//! [`sgnet_reg::fine_finish`], multi-scale point-to-plane ICP from the verification voxel down to
//! the caller's full-resolution clouds (capped at [`FINE_POINTS`]) — or the older single ICP at
//! the method's resolution. Either is undone when the shared verification drops; the confidence
//! is computed after it.

use crate::options::Refine;
use crate::pipeline::refine_icp;
use crate::result::{Refinement, RegistrationResult};
use crate::verify::Verifier;
use sgnet_geom::stats::voxel_for_points;
use sgnet_reg::{fine_finish, FinishConfig};

/// The most points the finest level keeps per cloud: denser clouds are gridded to this many
/// (a 3DMatch fragment at 2.5 cm passes whole; a 250 k-point fused fragment is thinned).
pub const FINE_POINTS: usize = 50_000;
/// The fine finish may lower the verified confidence by this much and still be kept: at a
/// finer optimum a few points at the coarse τ's edge can fall out, while a finish that slid off
/// the overlap loses far more.
const FINE_TOLERANCE: f64 = 0.02;

/// Refines `out.transform` (verified as `out.verification` on `verifier`) on the caller's clouds
/// `src`, `tgt`; `icp_voxel` is the single ICP's resolution (`Refine::Icp`). `polish` runs the
/// verification's own ICP first (for methods whose pose was not polished when it was scored).
pub(crate) fn refine_kept(
    out: &mut RegistrationResult,
    src: &[[f32; 3]],
    tgt: &[[f32; 3]],
    verifier: &Verifier,
    refine: Refine,
    icp_voxel: (f64, f64),
    polish: bool,
) {
    // the pose the refinement started from (after the polish, where one ran)
    let mut base = out.transform;
    let (after, tolerance) = match refine {
        Refine::None => return,
        Refine::Icp => match refine_icp(&mut out.transform, src, tgt, icp_voxel.0, icp_voxel.1) {
            Ok(res) => {
                out.refinement = Some(Refinement {
                    fitness: res.fitness,
                    inlier_rmse: res.inlier_rmse,
                    iterations: res.iterations,
                    converged: res.converged,
                });
                (verifier.verify(&out.transform), 1e-9)
            }
            Err(e) => {
                out.refinement_skipped = Some(e.to_string());
                return;
            }
        },
        Refine::Fine => {
            if polish {
                (base, out.verification) = verifier.polish(&base);
            }
            let fine = voxel_for_points(src, tgt, FINE_POINTS).unwrap_or(verifier.voxel);
            let cfg = FinishConfig { fine_points: FINE_POINTS, ..FinishConfig::new(verifier.voxel, fine) };
            let f = fine_finish(src, tgt, &base, &cfg);
            if let Some(last) = f.levels.last() {
                out.refinement = Some(Refinement {
                    fitness: last.fitness,
                    inlier_rmse: last.inlier_rmse,
                    iterations: f.levels.iter().map(|l| l.iterations).sum(),
                    converged: f.kept_start.is_none(),
                });
            }
            out.transform = base;
            if let Some(why) = f.kept_start {
                out.refinement_skipped = Some(why);
                return;
            }
            out.transform = f.transform;
            (verifier.verify(&f.transform), FINE_TOLERANCE)
        }
    };
    // a refinement that slid off the overlap is undone
    if after.confidence + tolerance >= out.verification.confidence {
        out.verification = after;
    } else {
        out.refinement_skipped = Some(format!(
            "the refinement lowered the verified confidence ({:.3} → {:.3}); kept the pose before it",
            out.verification.confidence, after.confidence
        ));
        out.transform = base;
    }
}
