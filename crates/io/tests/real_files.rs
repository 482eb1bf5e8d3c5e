//! Every file in shared/data reads, with the point counts of shared/data/README.md, and the
//! benchmark metadata parses into typed structs (SPEC §1.1, §1.2).

use sgnet_io::metadata::*;
use sgnet_io::{read_point_cloud, read_transform, shared_dir};

fn shared() -> Option<std::path::PathBuf> {
    shared_dir(env!("CARGO_MANIFEST_DIR"))
}

#[test]
fn every_pair_file_reads_with_the_documented_counts() {
    let Some(s) = shared() else { return };
    let p = s.join("data/pairs");
    let cases: &[(&str, usize)] = &[
        ("3dm_kitchen_6to0_geotr/src.npy", 15953),
        ("3dm_kitchen_6to0_geotr/ref.npy", 18977),
        ("3dm_kitchen_6to5/cloud_bin_6__geotr_demo_src.npy", 15953),
        ("3dm_kitchen_6to5/cloud_bin_5.pth", 19084),
        ("3dlm_kitchen_34to21_predator/cloud_bin_34.pth", 14602),
        ("3dlm_kitchen_34to21_predator/cloud_bin_21.pth", 25337),
        ("smallgicp_source_to_target/source.ply", 69792),
        ("smallgicp_source_to_target/target.ply", 69088),
        ("bunny_045to000/bun045.ply", 40097),
        ("bunny_045to000/bun000.ply", 40256),
        ("pcl_bun0to4/bun0.pcd", 397),
        ("pcl_bun0to4/bun4.pcd", 361),
    ];
    for (f, n) in cases {
        let c = read_point_cloud(p.join(f)).unwrap_or_else(|e| panic!("{f}: {e}"));
        assert_eq!(c.len(), *n, "{f}");
    }
    // The derived binary PLY copies hold the same points as the originals (f32 rounding only).
    for (dir, src, tgt) in [
        ("3dm_kitchen_6to0_geotr", "src.npy", "ref.npy"),
        ("3dm_kitchen_6to5", "cloud_bin_6__geotr_demo_src.npy", "cloud_bin_5.pth"),
        ("3dlm_kitchen_34to21_predator", "cloud_bin_34.pth", "cloud_bin_21.pth"),
        ("smallgicp_source_to_target", "source.ply", "target.ply"),
        ("bunny_045to000", "bun045.ply", "bun000.ply"),
        ("pcl_bun0to4", "bun0.pcd", "bun4.pcd"),
    ] {
        for (orig, copy) in [(src, "src_xyz.ply"), (tgt, "tgt_xyz.ply")] {
            let a = read_point_cloud(p.join(dir).join(orig)).unwrap();
            let b = read_point_cloud(p.join(dir).join(copy)).unwrap();
            assert_eq!(a.points, b.points, "{dir}/{orig} vs {copy}");
        }
        read_transform(p.join(dir).join("gt.txt")).unwrap();
    }
    // gt.npy of the GeoTransformer demo equals its gt.txt
    let a = read_transform(p.join("3dm_kitchen_6to0_geotr/gt.npy")).unwrap();
    let b = read_transform(p.join("3dm_kitchen_6to0_geotr/gt.txt")).unwrap();
    for i in 0..4 {
        for j in 0..4 {
            assert!((a[i][j] - b[i][j]).abs() < 1e-12);
        }
    }
}

#[test]
fn gt_log_and_info_parse_for_all_scenes() {
    let Some(s) = shared() else { return };
    let root = s.join("data/3DMatch/metadata/benchmarks");
    let frags = [
        ("7-scenes-redkitchen", 60),
        ("sun3d-home_at-home_at_scan1_2013_jan_1", 60),
        ("sun3d-home_md-home_md_scan9_2012_sep_30", 60),
        ("sun3d-hotel_uc-scan3", 55),
        ("sun3d-hotel_umd-maryland_hotel1", 57),
        ("sun3d-hotel_umd-maryland_hotel3", 37),
        ("sun3d-mit_76_studyroom-76-1studyroom2", 66),
        ("sun3d-mit_lab_hj-lab_hj_tea_nov_2_2012_scan1_erika", 38),
    ];
    for bench in ["3DMatch", "3DLoMatch"] {
        let mut total = 0;
        for (scene, n) in frags {
            let d = root.join(bench).join(scene);
            let log = read_gt_log(d.join("gt.log")).unwrap();
            let info = read_gt_info(d.join("gt.info")).unwrap();
            let ov = read_gt_overlap(d.join("gt_overlap.log")).unwrap();
            assert!(!log.is_empty(), "{bench}/{scene}");
            assert_eq!(log.len(), info.len(), "{bench}/{scene}: one information matrix per pose");
            for (l, i) in log.iter().zip(&info) {
                assert_eq!((l.ref_id, l.src_id), (i.ref_id, i.src_id));
                assert_eq!(l.num_fragments, n, "{bench}/{scene}");
                assert!(l.ref_id < l.src_id && l.src_id < n);
                assert_eq!(l.transform[3], [0.0, 0.0, 0.0, 1.0]);
                // information matrices are symmetric
                for a in 0..6 {
                    for b in 0..6 {
                        assert!(
                            (i.information[a][b] - i.information[b][a]).abs()
                                <= 1e-6 * i.information[a][b].abs().max(1.0)
                        );
                    }
                }
            }
            assert!(ov.iter().all(|o| (0.0..=1.0).contains(&o.overlap)));
            total += log.len();
        }
        // SPEC §1.1: registration pairs are the non-consecutive ones of the benchmark lists
        assert!(total >= if bench == "3DMatch" { 1279 } else { 1726 }, "{bench}: {total}");
    }
}

#[test]
fn metadata_pickles_parse() {
    let Some(s) = shared() else { return };
    let m = s.join("data/3DMatch/metadata");
    let tdm = read_3dmatch_pkl(m.join("3DMatch.pkl")).unwrap();
    let tdlm = read_3dmatch_pkl(m.join("3DLoMatch.pkl")).unwrap();
    let val = read_3dmatch_pkl(m.join("val.pkl")).unwrap();
    assert_eq!((tdm.len(), tdlm.len(), val.len()), (1623, 1781, 1331));
    let first = &tdm[0];
    assert_eq!(first.scene_name, "7-scenes-redkitchen");
    assert_eq!((first.frag_id0, first.frag_id1), (0, 1));
    assert_eq!(first.pcd0, "test/7-scenes-redkitchen/cloud_bin_0.pth");
    // SPEC §1.1: first pair R00 0.99683 in the pkl (gt.log has 0.99693)
    assert!((first.rotation[0][0] - 0.99683).abs() < 5e-5, "{}", first.rotation[0][0]);
    let (lo, hi) = tdm.iter().fold((1.0f64, 0.0f64), |(lo, hi), p| (lo.min(p.overlap), hi.max(p.overlap)));
    assert!((lo - 0.137).abs() < 1e-3 && (hi - 0.961).abs() < 1e-3, "{lo} {hi}");
    let (lo, hi) = tdlm.iter().fold((1.0f64, 0.0f64), |(lo, hi), p| (lo.min(p.overlap), hi.max(p.overlap)));
    assert!((lo - 0.099).abs() < 1e-3 && (hi - 0.305).abs() < 1e-3, "{lo} {hi}");

    let k = s.join("data/Kitti/metadata");
    let train = read_kitti_pkl(k.join("train.pkl")).unwrap();
    let kval = read_kitti_pkl(k.join("val.pkl")).unwrap();
    let test = read_kitti_pkl(k.join("test.pkl")).unwrap();
    assert_eq!((train.len(), kval.len(), test.len()), (1358, 180, 555));
    let e = &train[0];
    assert_eq!((e.seq_id, e.frame0, e.frame1), (0, 11, 0));
    assert!((e.transform[0][3] + 9.13).abs() < 0.01, "{:?}", e.transform);
    let norms: Vec<f64> = test.iter().map(|p| (0..3).map(|i| p.transform[i][3].powi(2)).sum::<f64>().sqrt()).collect();
    assert!(norms.iter().all(|n| (8.4..10.3).contains(n)), "SPEC §1.2: test |t| 8.5–10.2 m");
    assert!(test.iter().all(|p| (8..=10).contains(&p.seq_id)));
}
