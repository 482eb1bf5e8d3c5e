use super::*;

fn lcg(state: &mut u64) -> f64 {
    *state = state.wrapping_mul(6364136223846793005).wrapping_add(1442695040888963407);
    ((*state >> 11) as f64) / ((1u64 << 53) as f64)
}

fn angle_deg(a: &Rigid, b: &Rigid) -> f64 {
    let r = a.rotation.transpose() * b.rotation;
    ((r.trace() - 1.0) / 2.0).clamp(-1.0, 1.0).acos().to_degrees()
}

/// `n` poses along a loop, and points of a 2 m room in each scan's frame for the information.
fn scene(n: usize, seed: u64) -> (Vec<Rigid>, Vec<[f32; 3]>) {
    let mut s = seed;
    let poses = (0..n)
        .map(|k| {
            let a = k as f64 / n as f64 * std::f64::consts::TAU;
            let axis = Vector3::new(lcg(&mut s) - 0.5, lcg(&mut s) - 0.5, 1.0).normalize();
            Rigid::from_axis_angle(axis, a, Vector3::new(2.0 * a.cos(), 2.0 * a.sin(), 0.1 * k as f64))
        })
        .collect();
    let pts = (0..400)
        .map(|_| [(lcg(&mut s) * 2.0 - 1.0) as f32, (lcg(&mut s) * 2.0 - 1.0) as f32, lcg(&mut s) as f32])
        .collect();
    (poses, pts)
}

/// The relative pose of t ← s, perturbed by about `noise` rad and `noise` m.
fn edge(poses: &[Rigid], t: usize, s: usize, noise: f64, state: &mut u64, pts: &[[f32; 3]]) -> Edge {
    let truth = poses[t].inverse().compose(&poses[s]);
    let mut r = || (lcg(state) - 0.5) * 2.0 * noise;
    let axis = Vector3::new(r(), r(), r());
    let d = Rigid::from_axis_angle(axis.normalize(), axis.norm(), Vector3::new(r(), r(), r()));
    Edge { target: t, source: s, transform: truth.compose(&d), information: information_matrix(pts), confidence: 0.8 }
}

fn worst(sol: &Solution, poses: &[Rigid]) -> (f64, f64) {
    let a = poses[0].inverse();
    sol.poses.iter().zip(poses).fold((0.0, 0.0), |(ra, ta), (p, g)| {
        let (p, g) = (p.expect("placed"), a.compose(g));
        (ra.max(angle_deg(&p, &g)), ta.max((p.translation - g.translation).norm()))
    })
}

#[test]
fn a_loop_with_small_noise_is_recovered() {
    let (poses, pts) = scene(8, 3);
    let mut s = 11;
    let edges: Vec<Edge> = (0..8).map(|k| edge(&poses, k, (k + 1) % 8, 0.005, &mut s, &pts)).collect();
    let sol = optimize(8, 0, &edges, &GraphConfig::new(0.05)).unwrap();
    let (r, t) = worst(&sol, &poses);
    assert!(r < 1.0 && t < 0.05, "{r}° {t} m");
    assert!(sol.edges.iter().all(|e| e.kept), "{:?}", sol.edges);
}

#[test]
fn a_confident_wrong_edge_is_rejected_and_changes_nothing() {
    let n = 6;
    let (poses, pts) = scene(n, 5);
    let mut s = 7;
    let mut edges: Vec<Edge> = Vec::new();
    for t in 0..n {
        for u in t + 1..n {
            edges.push(edge(&poses, t, u, 0.002, &mut s, &pts));
        }
    }
    let clean = optimize(n, 0, &edges, &GraphConfig::new(0.05)).unwrap();
    // a false pose for 1 ← 4, 90° off, more confident than any true edge (so the spanning tree takes it)
    let mut bad = edges.iter().find(|e| e.target == 1 && e.source == 4).unwrap().clone();
    bad.transform = bad.transform.compose(&Rigid::from_axis_angle(Vector3::z(), 1.5, Vector3::new(0.5, 0.0, 0.0)));
    bad.confidence = 0.99;
    edges.push(bad);
    let sol = optimize(n, 0, &edges, &GraphConfig::new(0.05)).unwrap();
    let last = sol.edges.last().unwrap();
    assert!(!last.kept && last.line_process < 0.25, "{last:?}");
    assert!(sol.edges[..edges.len() - 1].iter().all(|e| e.kept));
    for (a, b) in sol.poses.iter().zip(&clean.poses) {
        let (a, b) = (a.unwrap(), b.unwrap());
        assert!(angle_deg(&a, &b) < 0.1 && (a.translation - b.translation).norm() < 0.01);
    }
    let (r, t) = worst(&sol, &poses);
    assert!(r < 0.5 && t < 0.02, "{r}° {t} m");
}

#[test]
fn an_unlinked_scan_is_not_placed_and_bad_edges_are_errors() {
    let (poses, pts) = scene(4, 9);
    let mut s = 1;
    let edges = vec![edge(&poses, 0, 1, 0.0, &mut s, &pts), edge(&poses, 1, 2, 0.0, &mut s, &pts)];
    let sol = optimize(4, 0, &edges, &GraphConfig::new(0.05)).unwrap();
    assert!(sol.poses[..3].iter().all(Option::is_some));
    assert!(sol.poses[3].is_none());
    let mut e = edges[0].clone();
    e.source = 0;
    assert!(matches!(optimize(4, 0, &[e], &GraphConfig::new(0.05)), Err(GraphError::BadEdge { .. })));
    let mut e = edges[0].clone();
    e.transform.translation.x = f64::NAN;
    assert!(matches!(optimize(4, 0, &[e], &GraphConfig::new(0.05)), Err(GraphError::NotFinite(0))));
    assert!(matches!(optimize(4, 7, &edges, &GraphConfig::new(0.05)), Err(GraphError::Anchor { .. })));
    assert!(optimize(4, 0, &edges, &GraphConfig::new(0.0)).is_err());
}
