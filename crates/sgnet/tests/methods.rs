//! The methods behind `--method` (issue 18): FPFH + SC² at any rotation, the shared confidence,
//! the hybrid default, and the bad inputs of the classical path (planar, linear, sparse, tiny
//! clouds, a cloud against itself, non-overlapping clouds).

use nalgebra::Vector3;
use sgnet::{Error, Method, Registrar, Rigid, Status};

fn rre(a: &Rigid, b: &Rigid) -> f64 {
    (((a.rotation.transpose() * b.rotation).trace() - 1.0) / 2.0).clamp(-1.0, 1.0).acos().to_degrees()
}

fn fpfh() -> Registrar {
    Registrar::builder().method(Method::Fpfh).build().expect("the bundled weights load")
}

/// A deterministic generator.
struct Lcg(u64);
impl Lcg {
    fn next(&mut self) -> f32 {
        self.0 = self.0.wrapping_mul(6364136223846793005).wrapping_add(1442695040888963407);
        ((self.0 >> 40) as f32) / (1u64 << 24) as f32
    }
}

/// Random points on a room corner with a box and a cylinder: every pose direction constrained.
fn scene(n: usize, seed: u64) -> Vec<[f32; 3]> {
    let mut r = Lcg(seed);
    (0..n)
        .map(|i| {
            let (a, b) = (r.next(), r.next());
            match i % 5 {
                0 => [3.0 * a, 2.5 * b, 0.0],
                1 => [3.0 * a, 0.0, 2.0 * b],
                2 => [0.0, 2.5 * a, 2.0 * b],
                3 => {
                    let t = std::f32::consts::TAU * a;
                    [1.8 + 0.3 * t.cos(), 1.4 + 0.3 * t.sin(), 1.2 * b]
                }
                _ => [0.8 + 0.5 * a, 0.6 + 0.4 * b, 0.7],
            }
        })
        .collect()
}

#[test]
fn a_cloud_against_itself_is_the_identity_at_full_confidence() {
    let reg = fpfh();
    let pts = scene(6000, 1);
    let r = reg.register(&pts, &pts).unwrap();
    assert!(r.status.is_ok(), "{:?}", r.status);
    assert!(rre(&r.transform, &Rigid::identity()) < 0.5, "{:?}", r.transform);
    assert!(r.transform.translation.norm() < 0.02);
    assert!(r.confidence > 0.99, "{}", r.confidence);
    assert_eq!(r.method, Method::Fpfh);
}

#[test]
fn fpfh_finds_a_half_turn_and_the_confidence_rejects_a_wrong_pose() {
    let reg = fpfh();
    // dense scans (several points per verification voxel, as real scans are), two samplings
    let tgt = scene(30000, 2);
    let gt = Rigid::from_axis_angle(Vector3::new(0.3, -1.0, 0.4), 3.0, Vector3::new(0.5, -2.0, 1.0));
    // another sampling of the same surfaces, moved by the inverse
    let src = gt.inverse().apply_all(&scene(30000, 3));
    let r = reg.register(&src, &tgt).unwrap();
    assert!(r.status.is_ok(), "{:?}", r.status);
    assert!(rre(&r.transform, &gt) < 2.0, "{:?}", r.transform);
    let off = |p: &[f32; 3]| {
        let (a, b) = (r.transform.apply(p), gt.apply(p));
        ((a[0] - b[0]).powi(2) + (a[1] - b[1]).powi(2) + (a[2] - b[2]).powi(2)).sqrt()
    };
    let mean_off = src.iter().map(off).sum::<f32>() / src.len() as f32;
    assert!(mean_off < 0.05, "the source lands {mean_off} from where the truth puts it");
    // the correspondences are every mutual FPFH match, SC²'s inliers scored 1; most inliers are
    // right under the truth
    let n = r.src_corr_points.len();
    assert!(n == r.tgt_corr_points.len() && n == r.corr_scores.len());
    let inliers: Vec<usize> = (0..n).filter(|&i| r.corr_scores[i] == 1.0).collect();
    assert!(inliers.len() >= 3 && inliers.len() < n, "{} inliers of {n} matches", inliers.len());
    assert!(r.corr_scores.iter().all(|&c| c == 0.0 || c == 1.0));
    assert!((inliers.len() as f64 / n as f64 - r.inlier_ratio).abs() < 1e-9);
    let d = |i: &usize| {
        let (g, t) = (gt.apply(&r.src_corr_points[*i]), r.tgt_corr_points[*i]);
        ((g[0] - t[0]).powi(2) + (g[1] - t[1]).powi(2) + (g[2] - t[2]).powi(2)).sqrt()
    };
    let right = inliers.iter().filter(|i| d(i) < 0.2).count();
    assert!(2 * right > inliers.len(), "{right} of {} inliers right under the truth", inliers.len());
    let verifier = sgnet::verify::Verifier::new(&src, &tgt).unwrap();
    let wrong = gt.compose(&Rigid::from_axis_angle(Vector3::z(), 0.6, Vector3::new(0.3, 0.0, 0.0)));
    let v = verifier.verify(&wrong);
    assert!(v.confidence < r.confidence - 0.3, "wrong {} vs right {}", v.confidence, r.confidence);
}

#[test]
fn degenerate_and_tiny_clouds_fail_with_a_reason_or_a_typed_error() {
    let reg = fpfh();
    let mut g = Lcg(5);
    // a plane: any in-plane shift fits, so no pose is determined
    let plane: Vec<[f32; 3]> = (0..4000).map(|_| [2.0 * g.next(), 2.0 * g.next(), 0.0]).collect();
    let r = reg.register(&plane, &plane).unwrap();
    assert!(matches!(&r.status, Status::Failed(why) if why.contains("does not determine")), "{:?}", r.status);
    assert!(r.transform.rotation.iter().all(|v| v.is_finite()));
    // a line has no surface normals at all
    let line: Vec<[f32; 3]> = (0..500).map(|i| [i as f32 * 0.01, 0.5 * i as f32 * 0.01, 0.0]).collect();
    match reg.register(&line, &line) {
        Err(Error::Classical(e)) => assert!(e.to_string().contains("normal"), "{e}"),
        other => panic!("a line: {other:?}"),
    }
    // a few points scattered through a volume: no surface to describe or to align
    let sparse: Vec<[f32; 3]> = (0..40).map(|_| [100.0 * g.next(), 100.0 * g.next(), 100.0 * g.next()]).collect();
    match reg.register(&sparse, &sparse) {
        Err(Error::Classical(_)) => {}
        Ok(r) => assert!(matches!(&r.status, Status::Failed(why) if why.contains("surface")), "{:?}", r.status),
        Err(e) => panic!("scattered points: {e}"),
    }
    // a few dozen points of a real surface: an error or a verdict, never a panic or a NaN pose
    let few = scene(48, 9);
    for method in [Method::Fpfh, Method::Auto] {
        let mut r2 = reg.clone();
        r2.set_options(sgnet::Options { method, ..*reg.options() }).unwrap();
        match r2.register(&few, &few) {
            Ok(r) => assert!(r.transform.translation.iter().all(|v| v.is_finite())),
            Err(e) => assert!(matches!(e, Error::Classical(_) | Error::Pipeline(_) | Error::Pyramid(_)), "{e}"),
        }
    }
}

#[test]
fn clouds_that_do_not_overlap_come_back_failed() {
    let reg = fpfh();
    let mut g = Lcg(8);
    let cube = |o: f32, g: &mut Lcg| -> Vec<[f32; 3]> {
        (0..4000).map(|_| [o + 2.0 * g.next(), 2.0 * g.next(), 2.0 * g.next()]).collect()
    };
    let (a, b) = (cube(0.0, &mut g), cube(10.0, &mut g));
    let r = reg.register(&a, &b).unwrap();
    assert!(!r.status.is_ok(), "two random cubes: {:?} at {}", r.status, r.confidence);
    // a room corner against a different structure
    let other: Vec<[f32; 3]> = (0..6000)
        .map(|_| {
            let (u, v) = (g.next() * std::f32::consts::TAU, g.next() * std::f32::consts::PI);
            [3.0 * u.cos() * v.sin(), 3.0 * u.sin() * v.sin() * 0.4, 3.0 * v.cos()]
        })
        .collect();
    let r = reg.register(&scene(6000, 4), &other).unwrap();
    assert!(!r.status.is_ok(), "a room corner against an ellipsoid: confidence {}", r.confidence);
}

#[test]
fn auto_keeps_the_better_verified_pose_and_reports_both() {
    let reg = Registrar::new().unwrap();
    assert_eq!(reg.options().method, Method::Auto);
    let tgt = scene(30000, 12);
    let gt = Rigid::from_axis_angle(Vector3::new(1.0, 0.2, -0.3), 2.2, Vector3::new(1.0, 0.5, 0.0));
    let src = gt.inverse().apply_all(&scene(30000, 13));
    let r = reg.register(&src, &tgt).unwrap();
    assert!(rre(&r.transform, &gt) < 2.0 && r.status.is_ok(), "{:?} {:?}", r.transform, r.status);
    // at 126° the network is outside its trained range: the classical pose verifies better
    assert!(!r.candidates.is_empty() && r.candidates.len() <= 2);
    let best = r.candidates.iter().map(|c| c.verification.confidence).fold(0.0, f64::max);
    assert!((r.candidates.iter().find(|c| c.method == r.method).unwrap().verification.confidence - best).abs() < 1e-12);
    assert!(r.candidates.iter().any(|c| c.method == Method::Fpfh));
    // the network asked whatever the classical pose: its superpoints are reported also where the
    // classical pose is kept (the CLI's trained-range warning reads them)
    // (a part of the source, so that the classical pose verifies below 1)
    let part: Vec<[f32; 3]> = src.iter().step_by(3).copied().collect();
    let mut always = reg.clone();
    always.set_options(sgnet::Options { accept_confidence: 1.0, ..*reg.options() }).unwrap();
    let r = always.register(&part, &tgt).unwrap();
    assert_eq!(r.candidates.len(), 2, "{:?} {:?}", r.skipped, r.candidates);
    assert_eq!(r.method, Method::Fpfh);
    assert!(r.superpoints.0 > 0 && r.superpoints.1 > 0, "{:?}", r.superpoints);
}

#[test]
fn shared_pairs_register_with_fpfh_at_any_rotation() {
    let Some(s) = sgnet_io::shared_dir(env!("CARGO_MANIFEST_DIR")) else { return };
    let reg = fpfh();
    for name in ["3dm_kitchen_6to5", "bunny_045to000", "smallgicp_source_to_target"] {
        let dir = s.join("data/pairs").join(name);
        let (tgt, src) = sgnet::evaluate::load_pair(&dir).unwrap();
        let gt = Rigid::from_rows(&sgnet_io::read_transform(dir.join("gt.txt")).unwrap()).orthonormalized();
        for (k, deg) in [0.0, 90.0, 180.0].into_iter().enumerate() {
            let mut rng = sgnet_train::trainer::Rng(17 + k as u64);
            let a = sgnet::evaluate::random_rotation_about_centroid(&src, deg, &mut rng);
            let (moved, gt2) = sgnet::evaluate::move_source(&src, &gt, &a);
            let r = reg.register(&moved, &tgt).unwrap();
            assert!(rre(&r.transform, &gt2) < 5.0, "{name} at {deg}°: {:.2}°", rre(&r.transform, &gt2));
            assert!(r.status.is_ok(), "{name} at {deg}°: {:?}", r.status);
        }
    }
}

/// Two overlapping crops of a real scan (every other point each, so no point is shared), the
/// source moved: the exact pose is known.
fn crop_pair(scan: &[[f32; 3]]) -> (Vec<[f32; 3]>, Vec<[f32; 3]>, Rigid) {
    crop_pair_on(scan, 0, 1.9)
}

/// [`crop_pair`] split along coordinate `axis` (the target below the 65th percentile, the source
/// above the 35th), the source turned by `angle` radians.
fn crop_pair_on(scan: &[[f32; 3]], axis: usize, angle: f64) -> (Vec<[f32; 3]>, Vec<[f32; 3]>, Rigid) {
    let mut xs: Vec<f32> = scan.iter().map(|p| p[axis]).collect();
    xs.sort_by(f32::total_cmp);
    let (lo, hi) = (xs[xs.len() * 35 / 100], xs[xs.len() * 65 / 100]);
    let tgt: Vec<[f32; 3]> = scan.iter().step_by(2).filter(|p| p[axis] <= hi).copied().collect();
    let src_world: Vec<[f32; 3]> = scan.iter().skip(1).step_by(2).filter(|p| p[axis] >= lo).copied().collect();
    let motion = Rigid::from_axis_angle(Vector3::new(0.2, 0.3, 1.0), angle, Vector3::new(0.7, -0.4, 0.2));
    (motion.apply_all(&src_world), tgt, motion.inverse())
}

/// A crop pair of a real table-top scan (PCL's `mosd_learn10`) that maps onto itself: the
/// classical pose is turned ~165° from the truth, and another pose SC² proposed verifies as well
/// (issue 28 §3). Before the rival discount that pose was reported ok at 0.39; it must come back
/// failed, naming the rival, unless the pose is right.
#[test]
fn a_table_top_that_maps_onto_itself_is_not_reported_ok() {
    let Some(s) = sgnet_io::shared_dir(env!("CARGO_MANIFEST_DIR")) else { return };
    let scan = sgnet::read_cloud(s.join("data/train-scans/pcl_mosd_learn10.ply")).unwrap();
    let (src, tgt, gt) = crop_pair_on(&scan, 1, 3.0);
    let r = Registrar::new().unwrap().register(&src, &tgt).unwrap();
    let e = rre(&r.transform, &gt);
    let rival = r.verification.rival;
    eprintln!("RRE {e:.2}°, {} at {:.3}, rival {rival:?}", r.status.as_str(), r.confidence);
    if e > 5.0 {
        assert!(!r.status.is_ok(), "a pose {e:.1}° off reported ok at {:.3}", r.confidence);
        assert!(rival.is_some_and(|v| v.ratio > 0.95), "{rival:?}");
        assert!(r.status.reason().is_some_and(|w| w.contains("maps onto itself")), "{:?}", r.status);
        // without the rival the pose would pass: the discount, not another guard, fails it
        assert!(sgnet::Verification { rival: None, ..r.verification }.reported() > sgnet::MIN_CONFIDENCE);
    }
}

/// The moves of a pose on a real table top (PCL's `mosd_test20`, issue 28 §3): at the truth of a
/// crop pair, a turn and shift on the table verifies higher than the truth by laying more of the
/// table on the table; what stands on it fits worse there, and that bound keeps the truth
/// reported ok (without it the move would be a full rival and the truth would be failed).
#[test]
fn on_a_real_table_top_a_move_that_only_lays_more_table_does_not_fail_the_truth() {
    let Some(s) = sgnet_io::shared_dir(env!("CARGO_MANIFEST_DIR")) else { return };
    let scan = sgnet::read_cloud(s.join("data/train-scans/pcl_mosd_test20.ply")).unwrap();
    let (src, tgt, gt) = crop_pair_on(&scan, 0, 1.5);
    let v = sgnet::verify::Verifier::new(&src, &tgt).unwrap();
    let truth = v.verify(&gt);
    let r = v.plane_rival(&gt, &truth).expect("the overlap is mostly the table: the moves are searched");
    eprintln!("truth {:.3}, best move {r:?}", truth.confidence);
    assert!(r.confidence > truth.confidence && r.displacement > 0.1, "{r:?}");
    assert!(r.ratio < 0.95, "{r:?}");
    let reported = sgnet::Verification { rival: Some(r), ..truth }.reported();
    assert!(reported >= sgnet::MIN_CONFIDENCE, "{reported}");
}

/// A crop pair of a real table-top scan (PCL's `mosd_test0`, whose self-pairs gave a wrong `ok`
/// slid along the table) at the truth and slid along the overlap's weakest translation (issue 28
/// §3): the truth has no rival among the shifts, and the pose slid by 12τ has the shift back as
/// one, verifying about as the truth does, with what stands on the table fitting.
#[test]
fn on_a_real_table_top_a_pose_slid_along_its_weak_translation_has_the_shift_back_as_rival() {
    let Some(s) = sgnet_io::shared_dir(env!("CARGO_MANIFEST_DIR")) else { return };
    let scan = sgnet::read_cloud(s.join("data/train-scans/pcl_mosd_test0.ply")).unwrap();
    let (src, tgt, gt) = crop_pair_on(&scan, 0, 1.5);
    let v = sgnet::verify::Verifier::new(&src, &tgt).unwrap();
    let (truth, at) = v.polish(&gt);
    let axis = v.weak_translation(&truth).expect("the overlap leaves a translation weak");
    let r = v.slide_rival(&truth, &at);
    eprintln!("truth {:.3}, axis {axis:?}, best shift {r:?}", at.confidence);
    assert!(r.is_none_or(|r| r.ratio < 0.85), "{r:?}");
    // 12τ along the axis (0.19 m): the verification falls to half, and the shift back is found.
    // (Further on, 20–30τ, this crop verifies higher than the truth — more table on table — and
    // no evidence on the clouds prefers the truth.)
    let tau = 1.5 * v.voxel;
    let (slid, at_slid) = v.polish(&Rigid::new(nalgebra::Matrix3::identity(), axis * 12.0 * tau).compose(&truth));
    let r = v.slide_rival(&slid, &at_slid).expect("a rival");
    eprintln!("slid 12τ: {:.3}, best shift {r:?}", at_slid.confidence);
    assert!(r.ratio > 1.0 && r.confidence > 0.95 * at.confidence && r.displacement > 10.0 * tau, "{r:?}");
}

/// The fine finish (issue 28 §2) takes a crop pair of a real scan from the verification's
/// resolution to its exact pose; `--refine none` leaves the classical pose as it was.
#[test]
fn the_fine_finish_refines_a_real_crop_pair_to_its_exact_pose() {
    let Some(s) = sgnet_io::shared_dir(env!("CARGO_MANIFEST_DIR")) else { return };
    let scan = sgnet::read_cloud(s.join("data/train-scans/ethasl_apartment_cloud_0.ply")).unwrap();
    let (src, tgt, gt) = crop_pair(&scan);
    let reg = |refine| {
        let r = Registrar::builder().method(Method::Fpfh).refine(refine).build().unwrap();
        r.register(&src, &tgt).unwrap()
    };
    let (plain, fine) = (reg(sgnet::Refine::None), reg(sgnet::Refine::Fine));
    let (e0, e1) = (rre(&plain.transform, &gt), rre(&fine.transform, &gt));
    eprintln!("RRE without the finish {e0:.3}°, with it {e1:.3}° (confidence {:.3})", fine.confidence);
    assert!(plain.refinement.is_none() && fine.refinement.is_some(), "{:?}", fine.refinement_skipped);
    assert!(fine.status.is_ok() && e1 < 0.1 && e1 < e0, "{e0:.3}° → {e1:.3}°");
    assert!((fine.transform.translation - gt.translation).norm() < 0.01);
}

/// Where the standard classical pose verifies low (the shared 3DLoMatch pair, 25 % overlap), the
/// wider search runs, reports, and never keeps a pose that verifies lower than the standard one.
#[test]
fn the_wider_search_runs_at_low_overlap_and_reports() {
    let Some(s) = sgnet_io::shared_dir(env!("CARGO_MANIFEST_DIR")) else { return };
    let dir = s.join("data/pairs/3dlm_kitchen_34to21_predator");
    let (tgt, src) = sgnet::evaluate::load_pair(&dir).unwrap();
    let wide = fpfh().register(&src, &tgt).unwrap();
    let report = wide.search.as_ref().expect("the standard pose verifies below 0.25: the search ran");
    assert!(report.hypotheses > 0 && report.polished > 0, "{report:?}");
    let none = Registrar::builder().method(Method::Fpfh).search(sgnet::Search::NONE).build().unwrap();
    let standard = none.register(&src, &tgt).unwrap();
    assert!(standard.search.is_none());
    assert!(wide.candidates[0].verification.confidence >= standard.candidates[0].verification.confidence - 1e-9);
    // MAC alone as the search: its poses are the only ones judged
    let mac = Registrar::builder().method(Method::Fpfh).search("mac_mutual+mac_knn".parse().unwrap()).build().unwrap();
    let r = mac.register(&src, &tgt).unwrap();
    let report = r.search.as_ref().expect("the search ran");
    assert!(report.hypotheses > 0, "{report:?}");
    assert!(report.best_generator.is_some_and(|g| g.as_str().starts_with("mac_")), "{report:?}");
    assert!("sc2_knn+ransac_mutual".parse::<sgnet::Search>().is_ok());
    let plus: sgnet::Search = "wide+mac_knn".parse().unwrap();
    assert!(plus.mac_knn && !plus.mac_mutual && plus.generators().len() == sgnet::Search::WIDE.generators().len() + 1);
    assert!(matches!("ransac".parse::<sgnet::Search>(), Err(Error::InvalidInput(m)) if m.contains("ransac_knn")));
}
