//! `sgnet::reconstruct` (issue 20) on a generated sequence with exact poses: overlapping crops
//! of a real 3DMatch fragment, each independently subsampled and moved by a random pose.

use nalgebra::Vector3;
use sgnet::reconstruct::{EdgeOrigin, EdgeStatus, MapSource};
use sgnet::{Method, ReconstructOptions, Registrar, Rigid};

struct Lcg(u64);
impl Lcg {
    fn next(&mut self) -> f64 {
        self.0 = self.0.wrapping_mul(6364136223846793005).wrapping_add(1442695040888963407);
        ((self.0 >> 11) as f64) / ((1u64 << 53) as f64)
    }
}

fn rre(a: &Rigid, b: &Rigid) -> f64 {
    (((a.rotation.transpose() * b.rotation).trace() - 1.0) / 2.0).clamp(-1.0, 1.0).acos().to_degrees()
}

/// `n` crops of radius `r` whose centres walk across the fragment, each in its own frame; the
/// true pose of crop k maps it back into the fragment's frame.
fn sequence(cloud: &[[f32; 3]], n: usize, r: f32, seed: u64) -> (Vec<Vec<[f32; 3]>>, Vec<Rigid>) {
    let mut g = Lcg(seed);
    let (lo, hi) = sgnet_geom::stats::bounds(cloud).unwrap();
    let mut clouds = Vec::new();
    let mut poses = Vec::new();
    for k in 0..n {
        let t = (k as f32 + 0.5) / n as f32;
        let c = [lo[0] + (hi[0] - lo[0]) * t, (lo[1] + hi[1]) / 2.0, (lo[2] + hi[2]) / 2.0];
        let crop: Vec<[f32; 3]> = cloud
            .iter()
            .filter(|p| (p[0] - c[0]).powi(2) + (p[1] - c[1]).powi(2) < r * r)
            .filter(|_| g.next() < 0.7)
            .copied()
            .collect();
        let axis = Vector3::new(g.next() - 0.5, g.next() - 0.5, g.next() - 0.5).normalize();
        let pose = Rigid::from_axis_angle(axis, std::f64::consts::PI * g.next(), Vector3::new(g.next(), g.next(), 0.0));
        clouds.push(pose.inverse().apply_all(&crop));
        poses.push(pose);
    }
    (clouds, poses)
}

#[test]
fn a_generated_sequence_is_reconstructed_and_a_stranger_is_named() {
    let Some(s) = sgnet_io::shared_dir(env!("CARGO_MANIFEST_DIR")) else { return };
    let frag = sgnet::read_cloud(s.join("data/pairs/3dm_kitchen_6to5/tgt_xyz.ply")).unwrap();
    let (mut clouds, poses) = sequence(&frag, 6, 1.6, 20);
    // a seventh scan from elsewhere (the bunny): it overlaps nothing
    clouds.push(sgnet::read_cloud(s.join("data/pairs/bunny_045to000/src_xyz.ply")).unwrap());
    let reg = Registrar::builder().method(Method::Fpfh).build().unwrap();
    let rec = sgnet::reconstruct(&reg, &clouds, &ReconstructOptions::default(), |_, _| {}).unwrap();
    assert_eq!(rec.edges.iter().filter(|e| e.origin != EdgeOrigin::ScanToMap).count(), 21, "every pair of 7 scans");
    // the bunny, unlinked, was tried against the map of the others and stays unplaced
    assert!(rec.map_attempts.iter().any(|m| m.scan == 6 && !m.moved), "{:?}", rec.map_attempts);
    assert_eq!(rec.unlinked, vec![6], "the bunny is named, not placed: {:?}", rec.edges);
    let a = poses[0].inverse();
    let voxel = rec.max_correspondence_distance / 1.5;
    let mut sq = 0.0;
    for k in 0..6 {
        let (p, g) = (rec.poses[k].unwrap(), a.compose(&poses[k]));
        let (dr, dt) = (rre(&p, &g), (p.translation - g.translation).norm());
        eprintln!("scan {k}: {dr:.3}° {dt:.4}");
        assert!(dr < 2.0, "scan {k}: {dr}°");
        sq += dt * dt;
    }
    let ate = (sq / 6.0).sqrt();
    eprintln!(
        "ATE {ate:.4} = {:.2} voxels; pose graph {:.3} s of {:.2} s",
        ate / voxel,
        rec.timings.optimisation,
        rec.timings.total
    );
    assert!(ate <= 2.0 * voxel, "ATE {ate} over 2 voxels ({voxel})");
    assert!(rec.edges.iter().filter(|e| e.source == 6).all(|e| matches!(e.status, EdgeStatus::Failed(_))));
    let (map, labels) = rec.merge(&clouds, voxel);
    assert_eq!(map.len(), labels.len());
    assert!(labels.iter().all(|&l| l < 6) && !map.is_empty());

    // a planted false edge: a kept registration turned 90° and 0.5 m off, more confident than
    // any real one (so the spanning tree that starts the poses takes it)
    let mut edges = rec.edges.clone();
    let mut bad = edges.iter().rfind(|e| e.status == EdgeStatus::Kept).unwrap().clone();
    bad.transform = bad.transform.compose(&Rigid::from_axis_angle(Vector3::z(), 1.57, Vector3::new(0.5, 0.0, 0.0)));
    bad.confidence = 0.99;
    edges.push(bad);
    let planted = sgnet::reconstruct::solve(7, 0, edges).unwrap();
    let last = planted.edges.last().unwrap();
    assert_eq!(last.status, EdgeStatus::Rejected, "{last:?}");
    for k in 0..6 {
        let (a, b) = (planted.poses[k].unwrap(), rec.poses[k].unwrap());
        let (dr, dt) = (rre(&a, &b), (a.translation - b.translation).norm());
        assert!(dr < 0.1 && dt < 0.1 * voxel, "scan {k} moved {dr}° {dt} with the planted edge");
    }

    // a planted majority: four mutually consistent false edges put scan 5 a quarter turn off,
    // outnumbering its true edges, so the graph follows them; the map of the others, checking
    // the poses its rejected edges imply, puts it back and outvotes the four
    let k = 5;
    let wrong = rec.poses[k].unwrap().compose(&Rigid::from_axis_angle(Vector3::z(), 1.57, Vector3::new(0.3, 0.0, 0.0)));
    let strongest =
        rec.edges.iter().filter(|e| e.status == EdgeStatus::Kept).max_by(|a, b| a.confidence.total_cmp(&b.confidence));
    let mut edges = rec.edges.clone();
    for j in 0..4 {
        let mut e = strongest.unwrap().clone();
        (e.target, e.source, e.confidence) = (j, k, 0.95);
        e.transform = rec.poses[j].unwrap().inverse().compose(&wrong);
        edges.push(e);
    }
    let fooled = sgnet::reconstruct::solve(7, 0, edges).unwrap();
    let off = rre(&fooled.poses[k].unwrap(), &rec.poses[k].unwrap());
    assert!(off > 45.0, "the graph should follow the planted majority (scan {k} {off}° off)");
    let o = reg.options();
    let (fixed, attempts) = sgnet::reconstruct::scan_to_map::refine(
        &sgnet::reconstruct::FineScans::new(&clouds),
        fooled,
        o.min_confidence,
        o.normals,
    )
    .unwrap();
    assert!(attempts.iter().any(|m| m.scan == k && m.moved && m.source == MapSource::RejectedEdge), "{attempts:?}");
    for j in 0..6 {
        let (a, b) = (fixed.poses[j].unwrap(), rec.poses[j].unwrap());
        let (dr, dt) = (rre(&a, &b), (a.translation - b.translation).norm());
        assert!(dr < 1.0 && dt < voxel, "scan {j} is {dr}° {dt} from its pose without the planted edges");
    }
    let planted = &fixed.edges[rec.edges.len()..rec.edges.len() + 4];
    assert!(planted.iter().all(|e| matches!(e.status, EdgeStatus::Outvoted(_))), "{planted:?}");
}

#[test]
fn fewer_than_two_scans_is_an_error() {
    let reg = Registrar::builder().method(Method::Fpfh).build().unwrap();
    let one = vec![vec![[0.0f32, 0.0, 0.0]; 10]];
    assert!(sgnet::reconstruct(&reg, &one, &ReconstructOptions::default(), |_, _| {}).is_err());
}

/// Issue 20's 20-scan target, run by hand (`cargo test --release --test reconstruct -- --ignored`,
/// ~1.5 min): 20 crops of a real fragment at random poses, every pair registered (190); all
/// placed within 2 voxels ATE. Prints the pose graph's share of the time (target ≤ 5 %).
#[test]
#[ignore]
fn twenty_scan_sequence() {
    let Some(s) = sgnet_io::shared_dir(env!("CARGO_MANIFEST_DIR")) else { return };
    let frag = sgnet::read_cloud(s.join("data/pairs/3dm_kitchen_6to5/tgt_xyz.ply")).unwrap();
    let (clouds, poses) = sequence(&frag, 20, 1.6, 21);
    let reg = Registrar::builder().method(Method::Fpfh).build().unwrap();
    let rec = sgnet::reconstruct(&reg, &clouds, &ReconstructOptions::default(), |_, _| {}).unwrap();
    assert!(rec.unlinked.is_empty(), "{:?}", rec.unlinked);
    let a = poses[0].inverse();
    let voxel = rec.max_correspondence_distance / 1.5;
    let (mut sq, mut worst) = (0.0, 0.0f64);
    for k in 0..20 {
        let (p, g) = (rec.poses[k].unwrap(), a.compose(&poses[k]));
        sq += (p.translation - g.translation).norm_squared();
        worst = worst.max(rre(&p, &g));
    }
    let ate = (sq / 20.0).sqrt();
    let t = &rec.timings;
    let count = |f: fn(&EdgeStatus) -> bool| rec.edges.iter().filter(|e| f(&e.status)).count();
    eprintln!(
        "ATE {ate:.4} = {:.2} voxels, worst RRE {worst:.2}°; edges kept {} rejected {} failed {}; \
         pose graph {:.3} s = {:.2} % of {:.1} s (registration {:.1} s, scan-to-map {:.2} s)",
        ate / voxel,
        count(|s| *s == EdgeStatus::Kept),
        count(|s| matches!(s, EdgeStatus::Rejected | EdgeStatus::Outvoted(_))),
        count(|s| matches!(s, EdgeStatus::Failed(_))),
        t.optimisation,
        100.0 * t.optimisation / t.total,
        t.total,
        t.registration,
        t.scan_to_map
    );
    assert!(ate <= 2.0 * voxel, "ATE {ate} over 2 voxels ({voxel})");
}
