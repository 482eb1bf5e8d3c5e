//! The classical path of `--method fpfh` (issue 18 §2–3): FPFH + SC²-PCR (`sgnet_reg::global`) on
//! the caller's clouds at the verification voxel, as a [`RegistrationResult`] whose
//! correspondences are all the mutual FPFH matches, SC²'s inliers scored 1 and the rest 0.

use crate::registrar::{Method, Normals, RegistrationResult, Status};
use crate::verify::Verification;
use crate::{Result, Timings};
use sgnet_reg::{register_fpfh_sc2, GlobalConfig};

/// Registers `src` onto `tgt` (the caller's units) at `voxel`.
pub(crate) fn register_fpfh(
    src: &[[f32; 3]],
    tgt: &[[f32; 3]],
    voxel: f64,
    normals: Normals,
) -> Result<RegistrationResult> {
    let t = std::time::Instant::now();
    let cfg = GlobalConfig { orientation: normals.orientation(), ..GlobalConfig::at_voxel(voxel) };
    let r = register_fpfh_sc2(src, tgt, &cfg)?;
    let inliers = r.estimate.inliers.len();
    let n = r.estimate.num_correspondences;
    // every mutual FPFH match, as the network reports all its dense correspondences (so IR and
    // FMR keep their usual meaning); the score marks SC²'s inliers
    let mut corr_scores = vec![0.0f32; r.src_corr_points.len()];
    for &i in &r.estimate.inliers {
        corr_scores[i as usize] = 1.0;
    }
    let (src_corr, tgt_corr) = (r.src_corr_points, r.tgt_corr_points);
    let elapsed = t.elapsed().as_secs_f64();
    Ok(RegistrationResult {
        transform: r.estimate.transform,
        confidence: 0.0,
        verification: Verification::default(),
        method: Method::Fpfh,
        candidates: Vec::new(),
        skipped: Vec::new(),
        inlier_ratio: inliers as f64 / n.max(1) as f64,
        status: Status::Ok,
        corr_scores,
        src_corr_points: src_corr,
        tgt_corr_points: tgt_corr,
        num_superpoint_correspondences: 0,
        scale: 1.0,
        input_points: r.points,
        superpoints: (0, 0),
        refinement: None,
        refinement_skipped: None,
        timings: Timings { preprocess: r.timings.downsample, fpfh: elapsed, total: elapsed, ..Default::default() },
    })
}
