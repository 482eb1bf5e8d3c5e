//! Reconstruction as stages (issue 29): plan → edge (a pure function of two clouds, its result
//! through JSON as between processes) → solve gives the poses and edges of the in-process
//! `sgnet::reconstruct` (edges on rayon), whose edges are those of the serial registration.

use nalgebra::Vector3;
use sgnet::reconstruct::{stages, FineScans};
use sgnet::{Method, ReconstructOptions, Registrar, Rigid};

/// Four overlapping crops of a real fragment, each in a frame of its own (a seeded walk).
fn crops(cloud: &[[f32; 3]]) -> Vec<Vec<[f32; 3]>> {
    let (lo, hi) = sgnet_geom::stats::bounds(cloud).unwrap();
    let mut seed = 29u64;
    let mut next = move || {
        seed = seed.wrapping_mul(6364136223846793005).wrapping_add(1442695040888963407);
        ((seed >> 11) as f64) / ((1u64 << 53) as f64)
    };
    (0..4)
        .map(|k| {
            let t = (k as f32 + 0.5) / 4.0;
            let c = [lo[0] + (hi[0] - lo[0]) * t, (lo[1] + hi[1]) / 2.0];
            let crop: Vec<[f32; 3]> = cloud
                .iter()
                .step_by(2)
                .filter(|p| (p[0] - c[0]).powi(2) + (p[1] - c[1]).powi(2) < 1.6 * 1.6)
                .copied()
                .collect();
            let axis = Vector3::new(next() - 0.5, next() - 0.5, next() - 0.5).normalize();
            let pose = Rigid::from_axis_angle(axis, 3.0 * next(), Vector3::new(next(), next(), 0.0));
            pose.apply_all(&crop)
        })
        .collect()
}

#[test]
fn staged_edges_through_json_give_the_in_process_reconstruction() {
    let Some(s) = sgnet_io::shared_dir(env!("CARGO_MANIFEST_DIR")) else { return };
    let frag = sgnet::read_cloud(s.join("data/pairs/3dm_kitchen_6to5/tgt_xyz.ply")).unwrap();
    let clouds = crops(&frag);
    let reg = Registrar::builder().method(Method::Fpfh).build().unwrap();
    let opts = ReconstructOptions::default();
    let mut seen = Vec::new();
    let rec = sgnet::reconstruct(&reg, &clouds, &opts, |done, total| seen.push((done, total))).unwrap();
    assert!(rec.edges.iter().any(|e| e.information.is_some()), "{:?}", rec.edges);
    assert_eq!(seen, (1..=6).map(|d| (d, 6)).collect::<Vec<_>>(), "progress counts up, once per edge");

    // the serial edges (one after another, as before the stages) are the rayon ones
    let pairs = stages::plan(&clouds, &opts).unwrap();
    assert_eq!(pairs.len(), 6);
    let serial =
        sgnet::reconstruct::register_pairs(&reg, &clouds, &FineScans::new(&clouds), &pairs, |_, _| {}).unwrap();
    for (a, b) in serial.iter().zip(&rec.edges) {
        assert_eq!((a.target, a.source, a.transform), (b.target, b.source, b.transform));
        assert_eq!(a.information.map(|i| i.0), b.information.map(|i| i.0));
    }

    // each edge from its two clouds alone, written and read back as JSON, then solved
    let edges: Vec<stages::PairEdge> = pairs
        .iter()
        .rev()
        .map(|&(t, s)| {
            let e = stages::edge(&reg, &clouds[t], &clouds[s], (t, s)).unwrap();
            let text = serde_json::to_string(&e).unwrap();
            let back: stages::PairEdge = serde_json::from_str(&text).unwrap();
            assert_eq!(back, e, "a JSON round trip is exact");
            back
        })
        .collect();
    let staged = stages::solve(reg.options(), &clouds, &opts, edges).unwrap();
    assert_eq!(staged.unlinked, rec.unlinked);
    for (k, (a, b)) in staged.poses.iter().zip(&rec.poses).enumerate() {
        let (a, b) = (a.unwrap().to_rows(), b.unwrap().to_rows());
        let d = (0..3)
            .flat_map(|i| (0..4).map(move |j| (i, j)))
            .map(|(i, j)| (a[i][j] - b[i][j]).abs())
            .fold(0.0, f64::max);
        // the edges arrive in reverse order: the solver's sums round differently (~1e-9)
        assert!(d < 1e-7, "scan {k}: staged pose {d} from the in-process one");
    }
    let key = |r: &sgnet::Reconstruction| {
        let mut v: Vec<_> = r.edges.iter().map(|e| (e.target, e.source, format!("{:?}", e.status), e.origin)).collect();
        v.sort_by_key(|e| (e.0, e.1, e.3 as u8));
        v
    };
    assert_eq!(key(&staged), key(&rec));

    // the edges ignore the registrar's own refinement (each gets the reconstruction's fine ICP):
    // `sgnet reconstruct` (refine none), `eval --reconstruct` and Python (fine) register alike
    let unrefined = Registrar::builder().method(Method::Fpfh).refine(sgnet::Refine::None).build().unwrap();
    for &(t, s) in &pairs[..2] {
        let (a, b) = (
            stages::edge(&reg, &clouds[t], &clouds[s], (t, s)).unwrap(),
            stages::edge(&unrefined, &clouds[t], &clouds[s], (t, s)).unwrap(),
        );
        let same = |e: &stages::PairEdge| (e.transform, e.confidence, e.information, e.failure.clone());
        assert_eq!(same(&a), same(&b), "edge ({t}, {s})");
    }
}

#[test]
fn bad_stage_inputs_are_errors() {
    let reg = Registrar::builder().method(Method::Fpfh).build().unwrap();
    let few = vec![[0.0f32, 0.0, 0.0]; 10];
    let opts = ReconstructOptions::default();
    assert!(stages::plan(std::slice::from_ref(&few), &opts).is_err());
    assert!(stages::plan(&[few.clone(), few.clone()], &ReconstructOptions { anchor: 2, ..opts.clone() }).is_err());
    // a pair of too-small clouds is a failed edge, not an abort; a scan with itself is an error
    let e = stages::edge(&reg, &few, &few, (0, 1)).unwrap();
    assert!(e.failure.is_some() && e.information.is_none());
    assert!(stages::edge(&reg, &few, &few, (1, 1)).is_err());
    // an edge naming a scan that does not exist
    let mut wrong = e.clone();
    wrong.source = 5;
    assert!(stages::solve(reg.options(), &[few.clone(), few.clone()], &opts, vec![wrong]).is_err());
}
