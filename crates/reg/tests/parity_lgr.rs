//! LGR parity with shared/ref/ops/lgr (SPEC §7): the correspondence matrix exactly, the dense
//! correspondences in the same row-major order, the transform within 1e-5.

use sgnet_io::npy::read_npy;
use sgnet_reg::{local_to_global_registration, LgrConfig, PatchPairs};

#[test]
fn lgr_matches_reference() {
    let Some(s) = sgnet_io::shared_dir(env!("CARGO_MANIFEST_DIR")) else { return };
    let d = s.join("ref/ops/lgr");
    let pts =
        |f: &str| read_npy(&d.join(f)).unwrap().to_f32_vec().chunks(3).map(|c| [c[0], c[1], c[2]]).collect::<Vec<_>>();
    let rp = pts("ref_knn_points.npy");
    let sp = pts("src_knn_points.npy");
    let rm = read_npy(&d.join("ref_knn_masks.npy")).unwrap().to_bool_vec();
    let sm = read_npy(&d.join("src_knn_masks.npy")).unwrap().to_bool_vec();
    let sc = read_npy(&d.join("score_mat.npy")).unwrap();
    let (b, kr, ks) = (sc.shape[0], sc.shape[1], sc.shape[2]);
    let scores = sc.to_f32_vec();
    let pairs = PatchPairs {
        b,
        k_ref: kr,
        k_src: ks,
        ref_points: &rp,
        src_points: &sp,
        ref_masks: &rm,
        src_masks: &sm,
        log_scores: &scores,
    };
    let cfg = LgrConfig::default();
    let probs: Vec<f32> = scores.iter().map(|x| x.exp()).collect();
    let cm = sgnet_reg::lgr::correspondence_matrix(&pairs, &probs, &cfg);
    assert_eq!(cm, read_npy(&d.join("intermediate_corr_mat.npy")).unwrap().to_bool_vec(), "correspondence matrix");
    let out = local_to_global_registration(&pairs, &cfg);
    assert_eq!(out.ref_corr_points, pts("output_ref_corr_points.npy"));
    assert_eq!(out.src_corr_points, pts("output_src_corr_points.npy"));
    let want_w = read_npy(&d.join("output_corr_scores.npy")).unwrap().to_f32_vec();
    assert!(out.corr_scores.iter().zip(&want_w).all(|(a, b)| (a - b).abs() <= 1e-6 * (1.0 + b.abs())));
    let want_t = read_npy(&d.join("output_estimated_transform.npy")).unwrap().to_f64_vec();
    let t = out.transform.to_rows();
    for i in 0..16 {
        assert!((t[i / 4][i % 4] - want_t[i]).abs() <= 1e-5, "[{i}] {} vs {}", t[i / 4][i % 4], want_t[i]);
    }
}
