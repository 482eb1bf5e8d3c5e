//! Held-in planted cases of issue 32 on real fragments: the five 7-scenes-redkitchen fragments
//! of the shared pairs (0, 5, 6, 21, 34) at the benchmark's poses (gt.log of 3DMatch and
//! 3DLoMatch), fragment 34 (3DLoMatch-level overlap with each other one) joined by planted edges:
//! a right pair of agreeing edges against one wrong edge of lower confidence but many more
//! correspondences, and the mirror case (one right edge against a wrong agreeing pair of lower
//! summed confidence). Each goes through the solve and the scan-to-map stage and asserts the
//! final poses.

use super::{scan_to_map, solve, EdgeStatus, FineScans, Reconstruction, ReconstructionEdge, Support};
use crate::registrar::{Normals, MIN_CONFIDENCE};
use nalgebra::Vector3;
use sgnet_geom::Rigid;

/// Scans and their poses in the first one's frame.
type Posed = (Vec<Vec<[f32; 3]>>, Vec<Rigid>);

/// The fragments (0, 5, 6, 21, 34) and their poses in fragment 0's frame.
fn kitchen() -> Option<Posed> {
    let s = sgnet_io::shared_dir(env!("CARGO_MANIFEST_DIR"))?;
    let p = s.join("data/pairs");
    let files = [
        "3dm_kitchen_6to0_geotr/tgt_xyz.ply",
        "3dm_kitchen_6to5/tgt_xyz.ply",
        "3dm_kitchen_6to5/src_xyz.ply",
        "3dlm_kitchen_34to21_predator/tgt_xyz.ply",
        "3dlm_kitchen_34to21_predator/src_xyz.ply",
    ];
    let clouds = files.iter().map(|f| crate::read_cloud(p.join(f)).expect("shared fragment")).collect();
    let mut rel = std::collections::HashMap::new();
    for b in ["3DMatch", "3DLoMatch"] {
        let log = s.join("data/3DMatch/metadata/benchmarks").join(b).join("7-scenes-redkitchen/gt.log");
        for e in sgnet_io::metadata::read_gt_log(log).expect("gt.log") {
            rel.insert((e.ref_id, e.src_id), Rigid::from_rows(&e.transform));
        }
    }
    let x5 = rel[&(0, 5)];
    Some((clouds, vec![Rigid::identity(), x5, rel[&(0, 6)], x5.compose(&rel[&(5, 21)]), rel[&(0, 34)]]))
}

/// A verified edge t ← s at `pose` (polished and with its information, as registered edges get
/// them), its information `weight`× (a wrong pose that lays two floors on each other has many
/// correspondences).
fn planted(fine: &FineScans, t: usize, s: usize, pose: &Rigid, confidence: f64, weight: f64) -> ReconstructionEdge {
    let (transform, (info, dist)) = fine.finish(s, t, pose);
    ReconstructionEdge {
        transform,
        confidence,
        information: Some((info * weight, dist)),
        ..super::fixtures::edge(t, s, EdgeStatus::Kept, false)
    }
}

/// Every placed scan within 5° and 0.2 m of the benchmark's pose; returns scan 4's support.
fn assert_poses(rec: &Reconstruction, truth: &[Rigid], case: &str) -> Support {
    for (k, (p, g)) in rec.poses.iter().zip(truth).enumerate() {
        let p = p.unwrap_or_else(|| panic!("{case}: scan {k} unplaced"));
        let (r, t) = (sgnet_eval::metrics::rre_deg(&p, g), (p.translation - g.translation).norm());
        assert!(r < 5.0 && t < 0.2, "{case}: scan {k} {r:.1}° {t:.3} m off; edges {:?}", rec.edges);
    }
    rec.support()[4].support
}

/// Both planted cases, through the pose graph and the scan-to-map stage (~10 s).
#[test]
fn kitchen_fragment_34_between_agreeing_and_wrong_edges() {
    let Some((clouds, truth)) = kitchen() else { return };
    let fine = FineScans::new(&clouds);
    let rel = |t: usize, s: usize| truth[t].inverse().compose(&truth[s]);
    // fragment 34 turned 92° about the vertical through its centroid: a pose as wrong as issue 32's
    let c = sgnet_geom::centroid(&clouds[4]);
    let turn = Rigid::from_axis_angle(Vector3::z(), 92f64.to_radians(), Vector3::zeros());
    let turn = Rigid::new(turn.rotation, c - turn.rotation * c);
    let wrong = |t: usize| rel(t, 4).compose(&turn);
    let core: Vec<ReconstructionEdge> = [(0, 1), (0, 2), (1, 2), (1, 3), (2, 3)]
        .iter()
        .map(|&(t, s)| planted(&fine, t, s, &rel(t, s), 0.5, 1.0))
        .collect();
    let most = core.iter().map(|e| e.information.unwrap().0[(3, 3)]).fold(0.0, f64::max);
    let heavy = |e: ReconstructionEdge| {
        let w = 3.0 * most / e.information.unwrap().0[(3, 3)].max(1.0);
        ReconstructionEdge { information: e.information.map(|(i, d)| (i * w, d)), ..e }
    };
    let run = |edges: Vec<ReconstructionEdge>| {
        let rec = solve(5, 0, edges).unwrap();
        let after = scan_to_map::refine(&fine, rec.clone(), MIN_CONFIDENCE, Normals::Centroid).unwrap().0;
        (rec, after)
    };

    // issue 32's case: right edges to 0 (0.464) and 5 (0.244) against a wrong one to 21 (0.291)
    let mut edges = core.clone();
    edges.push(planted(&fine, 0, 4, &rel(0, 4), 0.464, 1.0));
    edges.push(planted(&fine, 1, 4, &rel(1, 4), 0.244, 1.0));
    edges.push(heavy(planted(&fine, 3, 4, &wrong(3), 0.291, 1.0)));
    let (graph, after) = run(edges);
    let n = graph.edges.len();
    assert_eq!(assert_poses(&graph, &truth, "pair vs bridge, graph"), Support::Loops);
    assert!(graph.edges[n - 3].status == EdgeStatus::Kept && graph.edges[n - 2].status == EdgeStatus::Kept);
    assert_eq!(graph.edges[n - 1].status, EdgeStatus::Rejected);
    assert_poses(&after, &truth, "pair vs bridge, after scan-to-map");

    // the mirror: one right edge to 0 (0.6) against a wrong pair to 5 and 21 (0.25 + 0.2)
    let mut edges = core.clone();
    edges.push(planted(&fine, 0, 4, &rel(0, 4), 0.6, 1.0));
    edges.push(heavy(planted(&fine, 1, 4, &wrong(1), 0.25, 1.0)));
    edges.push(heavy(planted(&fine, 3, 4, &wrong(3), 0.2, 1.0)));
    let (graph, mut after) = run(edges);
    let n = graph.edges.len();
    assert_eq!(assert_poses(&graph, &truth, "bridge vs pair, graph"), Support::BridgeOnly);
    assert!(graph.edges[n - 3].bridge && graph.edges[n - 3].status == EdgeStatus::Kept);
    let support = assert_poses(&after, &truth, "bridge vs pair, after scan-to-map");
    // on one unchecked edge it is named weakly placed, and `--strict` leaves it out
    if support == Support::BridgeOnly {
        assert_eq!(after.unplace_bridge_only(), vec![4]);
        assert!(after.poses[4].is_none());
    }
}
