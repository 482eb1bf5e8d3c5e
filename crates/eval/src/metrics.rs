//! SPEC §9. All transforms map src into ref (T_gt from `gt.log`/`gt.txt`, T_est from the method).

use nalgebra::{Matrix3, Matrix6, Vector6};
use sgnet_geom::{CloudIndex, Rigid};

/// 3DMatch: RMSE² threshold 0.2² (SPEC §9.1).
pub const THREEDMATCH_RMSE_THRESHOLD: f64 = 0.2;
/// 3DMatch inlier radius for IR (m).
pub const THREEDMATCH_INLIER_RADIUS: f32 = 0.1;
/// 3DMatch FMR threshold on IR.
pub const THREEDMATCH_FMR_THRESHOLD: f64 = 0.05;
/// KITTI success: RRE < 5°, RTE < 2 m (SPEC §9.2).
pub const KITTI_RRE_DEG: f64 = 5.0;
pub const KITTI_RTE_M: f64 = 2.0;

/// Relative rotation error in degrees: arccos((tr(R_estᵀ R_gt) − 1)/2).
pub fn rre_deg(est: &Rigid, gt: &Rigid) -> f64 {
    rotation_angle_deg(&(est.rotation.transpose() * gt.rotation))
}

fn rotation_angle_deg(r: &Matrix3<f64>) -> f64 {
    ((r.trace() - 1.0) / 2.0).clamp(-1.0, 1.0).acos().to_degrees()
}

/// Relative translation error ‖t_gt − t_est‖ in metres (the input's unit).
pub fn rte_m(est: &Rigid, gt: &Rigid) -> f64 {
    (gt.translation - est.translation).norm()
}

/// Squared RMSE under the 6×6 information matrix Σ of `gt.info` (SPEC §9.1):
/// ΔT = T_gt⁻¹·T_est, q = (w, x, y, z) of ΔR with w ≥ 0, e = (Δt, q_x, q_y, q_z), eᵀΣe / Σ₀₀.
pub fn information_rmse2(est: &Rigid, gt: &Rigid, information: &[[f64; 6]; 6]) -> f64 {
    let d = gt.inverse().compose(est);
    let q = d.quaternion();
    let q = q.quaternion();
    let sign = if q.w < 0.0 { -1.0 } else { 1.0 };
    let e = Vector6::new(d.translation[0], d.translation[1], d.translation[2], sign * q.i, sign * q.j, sign * q.k);
    let s = Matrix6::from_fn(|i, j| information[i][j]);
    (e.transpose() * s * e)[(0, 0)] / information[0][0]
}

/// 3DMatch registration success: RMSE² < 0.2².
pub fn threedmatch_success(est: &Rigid, gt: &Rigid, information: &[[f64; 6]; 6]) -> bool {
    information_rmse2(est, gt, information) < THREEDMATCH_RMSE_THRESHOLD * THREEDMATCH_RMSE_THRESHOLD
}

/// KITTI registration success: RRE < 5° and RTE < 2 m.
pub fn kitti_success(est: &Rigid, gt: &Rigid) -> bool {
    rre_deg(est, gt) < KITTI_RRE_DEG && rte_m(est, gt) < KITTI_RTE_M
}

/// RMSE (m) of the src points moved by T_est against the same points moved by T_gt: the
/// pose-error measure for pairs without an information matrix.
pub fn point_rmse(src: &[[f32; 3]], est: &Rigid, gt: &Rigid) -> f64 {
    if src.is_empty() {
        return 0.0;
    }
    let s: f64 = src
        .iter()
        .map(|p| {
            let a = est.apply(p);
            let b = gt.apply(p);
            (0..3).map(|k| ((a[k] - b[k]) as f64).powi(2)).sum::<f64>()
        })
        .sum();
    (s / src.len() as f64).sqrt()
}

/// Inlier ratio of correspondences under T_gt: the fraction with ‖ref − T_gt(src)‖ < radius.
/// `None` when there are no correspondences.
pub fn inlier_ratio(ref_corr: &[[f32; 3]], src_corr: &[[f32; 3]], gt: &Rigid, radius: f32) -> Option<f64> {
    assert_eq!(ref_corr.len(), src_corr.len());
    if ref_corr.is_empty() {
        return None;
    }
    let r2 = (radius as f64).powi(2);
    let inliers = ref_corr
        .iter()
        .zip(src_corr)
        .filter(|(r, s)| {
            let t = gt.apply(s);
            (0..3).map(|k| (r[k] as f64 - t[k] as f64).powi(2)).sum::<f64>() < r2
        })
        .count();
    Some(inliers as f64 / ref_corr.len() as f64)
}

/// Feature-match recall indicator of one pair: IR ≥ threshold (0.05).
pub fn feature_match_success(inlier_ratio: Option<f64>, threshold: f64) -> bool {
    inlier_ratio.is_some_and(|ir| ir >= threshold)
}

/// Fraction of `src` points (moved by `t`) whose nearest `ref_` point is closer than `radius`.
pub fn overlap_ratio(src: &[[f32; 3]], ref_: &[[f32; 3]], t: &Rigid, radius: f32) -> f64 {
    if src.is_empty() || ref_.is_empty() {
        return 0.0;
    }
    let index = CloudIndex::new(ref_);
    let r2 = radius * radius;
    let hits = src.iter().filter(|p| index.nearest(&t.apply(p)).is_some_and(|(_, d2)| d2 < r2)).count();
    hits as f64 / src.len() as f64
}

/// Per-pair outcome for aggregation.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct PairOutcome {
    pub scene: String,
    pub success: bool,
    pub rre_deg: f64,
    pub rte_m: f64,
}

/// Registration recall and the mean RRE/RTE over successful pairs.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize)]
pub struct RecallSummary {
    pub pairs: usize,
    pub registration_recall: f64,
    /// NaN when no pair succeeded.
    pub rre_deg: f64,
    pub rte_m: f64,
}

fn summarize(items: &[&PairOutcome]) -> RecallSummary {
    let ok: Vec<&&PairOutcome> = items.iter().filter(|p| p.success).collect();
    let mean = |f: &dyn Fn(&PairOutcome) -> f64| {
        if ok.is_empty() {
            f64::NAN
        } else {
            ok.iter().map(|p| f(p)).sum::<f64>() / ok.len() as f64
        }
    };
    RecallSummary {
        pairs: items.len(),
        registration_recall: if items.is_empty() { f64::NAN } else { ok.len() as f64 / items.len() as f64 },
        rre_deg: mean(&|p| p.rre_deg),
        rte_m: mean(&|p| p.rte_m),
    }
}

/// Pair-averaged summary (KITTI's convention).
pub fn pair_averaged(outcomes: &[PairOutcome]) -> RecallSummary {
    summarize(&outcomes.iter().collect::<Vec<_>>())
}

/// Scene-averaged summary (3DMatch's convention, SPEC §9.1): each metric averaged per scene, then
/// over scenes (scenes without a successful pair are left out of the RRE/RTE means).
pub fn scene_averaged(outcomes: &[PairOutcome]) -> RecallSummary {
    let mut scenes: Vec<&str> = outcomes.iter().map(|p| p.scene.as_str()).collect();
    scenes.sort_unstable();
    scenes.dedup();
    let per: Vec<RecallSummary> =
        scenes.iter().map(|s| summarize(&outcomes.iter().filter(|p| p.scene == *s).collect::<Vec<_>>())).collect();
    let avg = |f: &dyn Fn(&RecallSummary) -> f64| {
        let v: Vec<f64> = per.iter().map(f).filter(|x| !x.is_nan()).collect();
        if v.is_empty() {
            f64::NAN
        } else {
            v.iter().sum::<f64>() / v.len() as f64
        }
    };
    RecallSummary {
        pairs: outcomes.len(),
        registration_recall: avg(&|s| s.registration_recall),
        rre_deg: avg(&|s| s.rre_deg),
        rte_m: avg(&|s| s.rte_m),
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::Vector3;

    fn rz(deg: f64, t: [f64; 3]) -> Rigid {
        Rigid::from_axis_angle(Vector3::z(), deg.to_radians(), Vector3::new(t[0], t[1], t[2]))
    }

    #[test]
    fn rre_and_rte_by_hand() {
        let gt = rz(30.0, [1.0, 2.0, 3.0]);
        let est = rz(33.0, [1.0, 2.0, 3.4]);
        assert!((rre_deg(&est, &gt) - 3.0).abs() < 1e-9);
        assert!((rte_m(&est, &gt) - 0.4).abs() < 1e-12);
        assert!(rre_deg(&gt, &gt).abs() < 1e-6);
        // 180° is reachable (clamp keeps acos finite)
        assert!((rre_deg(&rz(180.0, [0.0; 3]), &Rigid::identity()) - 180.0).abs() < 1e-6);
    }

    #[test]
    fn information_rmse_by_hand() {
        // Σ = diag(1,1,1,0,0,0): RMSE² = |Δt|² for a pure translation error.
        let mut info = [[0.0; 6]; 6];
        for i in 0..3 {
            info[i][i] = 1.0;
        }
        let gt = rz(10.0, [0.5, 0.0, 0.0]);
        let est = gt.compose(&Rigid::new(nalgebra::Matrix3::identity(), Vector3::new(0.1, 0.2, 0.0)));
        assert!((information_rmse2(&est, &gt, &info) - 0.05).abs() < 1e-12);
        // rotation part: Σ = diag(0,0,0,1,1,1)·k with k = Σ₀₀ set via [0][0] = 1: an error of angle θ
        // about z gives q = (cos θ/2, 0, 0, sin θ/2), RMSE² = sin²(θ/2).
        let mut info = [[0.0; 6]; 6];
        info[0][0] = 1.0;
        for i in 3..6 {
            info[i][i] = 1.0;
        }
        let est = gt.compose(&rz(20.0, [0.0; 3]));
        let want = (10f64.to_radians()).sin().powi(2);
        assert!((information_rmse2(&est, &gt, &info) - want).abs() < 1e-12);
        // the quaternion sign convention (w ≥ 0) makes +θ and −θ... and 360°−θ equal
        let est2 = gt.compose(&rz(-340.0, [0.0; 3]));
        assert!((information_rmse2(&est2, &gt, &info) - want).abs() < 1e-9);
    }

    #[test]
    fn success_rules() {
        let gt = rz(0.0, [0.0; 3]);
        assert!(kitti_success(&rz(4.9, [1.9, 0.0, 0.0]), &gt));
        assert!(!kitti_success(&rz(5.1, [0.0; 3]), &gt));
        assert!(!kitti_success(&rz(0.0, [0.0, 2.1, 0.0]), &gt));
        let mut info = [[0.0; 6]; 6];
        for i in 0..6 {
            info[i][i] = 1.0;
        }
        assert!(threedmatch_success(&rz(0.0, [0.19, 0.0, 0.0]), &gt, &info));
        assert!(!threedmatch_success(&rz(0.0, [0.21, 0.0, 0.0]), &gt, &info));
    }

    #[test]
    fn inlier_ratio_fmr_and_overlap() {
        let gt = rz(90.0, [1.0, 0.0, 0.0]);
        let src = vec![[1.0f32, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0], [2.0, 0.0, 0.0]];
        let mut ref_ = gt.apply_all(&src);
        ref_[3][0] += 0.5; // one outlier
        let ir = inlier_ratio(&ref_, &src, &gt, 0.1);
        assert_eq!(ir, Some(0.75));
        assert!(feature_match_success(ir, 0.05));
        assert!(!feature_match_success(Some(0.04), 0.05));
        assert!(!feature_match_success(None, 0.05));
        assert!((overlap_ratio(&src, &ref_, &gt, 0.1) - 0.75).abs() < 1e-12);
        assert!(overlap_ratio(&src, &ref_, &Rigid::identity(), 0.1) < 0.5);
        assert!(point_rmse(&src, &gt, &gt) == 0.0);
    }

    #[test]
    fn scene_vs_pair_averages() {
        let o = |scene: &str, success: bool, rre: f64| PairOutcome {
            scene: scene.into(),
            success,
            rre_deg: rre,
            rte_m: 0.0,
        };
        let v = vec![o("a", true, 1.0), o("a", true, 3.0), o("a", false, 50.0), o("b", false, 9.0)];
        let p = pair_averaged(&v);
        assert_eq!(p.registration_recall, 0.5);
        assert_eq!(p.rre_deg, 2.0);
        let s = scene_averaged(&v);
        assert!((s.registration_recall - (2.0 / 3.0 + 0.0) / 2.0).abs() < 1e-12);
        assert_eq!(s.rre_deg, 2.0); // scene b has no success: left out of the mean
    }
}
