use super::*;
use nalgebra::Vector3;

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

/// Scans 0–4 linked by every pair (true poses); scan 5 joined by `right` edges (to scans, at
/// confidences) that agree with its true pose and `wrong` ones that agree on a pose 92° off, the
/// wrong ones carrying `weight`× the information (many correspondences, as two floors laid on each
/// other have). `flip`: scan 5 as each edge's target instead of its source.
fn planted(right: &[(usize, f64)], wrong: &[(usize, f64)], weight: f64, flip: bool) -> (Vec<Rigid>, Vec<Edge>) {
    let n = 6;
    let (poses, pts) = scene(n, 21);
    let mut s = 5;
    let mut edges: Vec<Edge> = Vec::new();
    for t in 0..5 {
        for u in t + 1..5 {
            edges.push(Edge { confidence: 0.5, ..edge(&poses, t, u, 0.002, &mut s, &pts) });
        }
    }
    let off = Rigid::from_axis_angle(Vector3::z(), 92f64.to_radians(), Vector3::new(0.5, 0.0, 0.0));
    for (&(j, c), bad) in right.iter().map(|r| (r, false)).chain(wrong.iter().map(|w| (w, true))) {
        let mut e = edge(&poses, j, 5, 0.002, &mut s, &pts);
        e.confidence = c;
        if bad {
            e.transform = e.transform.compose(&off);
            e.information *= weight;
        }
        if flip {
            // the same measurement seen from scan 5: Λ moves to the other end (same points, same
            // spread about that frame in this test's symmetric room)
            e = Edge { target: 5, source: j, transform: e.transform.inverse(), ..e };
        }
        edges.push(e);
    }
    (poses, edges)
}

/// Issue 32: a right pair of agreeing edges (0.464 + 0.244) against one wrong edge of lower
/// confidence (0.291) but 20× the correspondences. The information-weighted solve alone keeps
/// the wrong one (scan 5 resting on it, no loop checking it) and prunes the right pair; the
/// support vote puts scan 5 back, keeps the pair and switches the wrong one off. Both edge
/// directions.
#[test]
fn agreeing_edges_outvote_a_wrong_bridge_of_lower_confidence() {
    for flip in [false, true] {
        let (poses, edges) = planted(&[(0, 0.464), (1, 0.244)], &[(2, 0.291)], 20.0, flip);
        let cfg = GraphConfig { vote: false, ..GraphConfig::new(0.05) };
        let plain = optimize(6, 0, &edges, &cfg).unwrap();
        let g = poses[0].inverse().compose(&poses[5]);
        let wrong_kept = plain.edges.last().unwrap().kept;
        eprintln!(
            "flip {flip}: without the vote scan 5 is {:.1}° off, wrong edge kept: {wrong_kept}",
            angle_deg(&plain.poses[5].unwrap(), &g)
        );
        assert!(wrong_kept && angle_deg(&plain.poses[5].unwrap(), &g) > 45.0, "the cause: {:?}", plain.edges);
        let sol = optimize(6, 0, &edges, &GraphConfig::new(0.05)).unwrap();
        let (r, t) = worst(&sol, &poses);
        assert!(r < 1.0 && t < 0.05, "flip {flip}: {r}° {t} m");
        let k = edges.len();
        assert!(sol.edges[k - 3].kept && sol.edges[k - 2].kept, "{:?}", sol.edges);
        assert!(!sol.edges[k - 1].kept && sol.edges[k - 1].outvoted, "{:?}", sol.edges[k - 1]);
    }
}

/// The mirror case: one right edge (0.6) against a wrong pair that agrees with each other
/// (0.25 + 0.2, 5× the correspondences each): the more confident side wins, whichever of them
/// the information weights chose; both edge directions.
#[test]
fn a_more_confident_edge_outvotes_a_wrong_agreeing_pair() {
    for flip in [false, true] {
        let (poses, edges) = planted(&[(0, 0.6)], &[(1, 0.25), (2, 0.2)], 5.0, flip);
        let sol = optimize(6, 0, &edges, &GraphConfig::new(0.05)).unwrap();
        let (r, t) = worst(&sol, &poses);
        assert!(r < 1.0 && t < 0.05, "flip {flip}: {r}° {t} m");
        let k = edges.len();
        assert!(sol.edges[k - 3].kept && !sol.edges[k - 2].kept && !sol.edges[k - 1].kept, "{:?}", sol.edges);
        // and a right pair with more summed confidence than one wrong edge is never moved
        let (poses, edges) = planted(&[(0, 0.3), (1, 0.3)], &[(2, 0.5)], 1.0, flip);
        let sol = optimize(6, 0, &edges, &GraphConfig::new(0.05)).unwrap();
        let (r, t) = worst(&sol, &poses);
        assert!(r < 1.0 && t < 0.05, "flip {flip}: {r}° {t} m");
    }
}
