//! Iteratively reweighted Levenberg–Marquardt for the Geman–McClure pose graph (the crate doc:
//! line processes l = (μ / (μ + r²))² as IRLS weights), and the maximum spanning tree that starts it.

use crate::edge::{edge_error, perturb, Components, Edge};
use nalgebra::{DMatrix, DVector};
use sgnet_geom::Rigid;

/// Poses from the maximum spanning tree of `edges` (by confidence) grown from `anchor`; `None`
/// for scans the tree does not reach.
pub(crate) fn spanning_tree_poses(n: usize, anchor: usize, edges: &[&Edge]) -> Vec<Option<Rigid>> {
    let mut order: Vec<usize> = (0..edges.len()).collect();
    order.sort_by(|&a, &b| edges[b].confidence.total_cmp(&edges[a].confidence).then(a.cmp(&b)));
    let mut sets = Components::new(n);
    let tree: Vec<&Edge> =
        order.into_iter().filter(|&i| sets.union(edges[i].target, edges[i].source)).map(|i| edges[i]).collect();
    let mut poses: Vec<Option<Rigid>> = vec![None; n];
    poses[anchor] = Some(Rigid::identity());
    // grow until no tree edge adds a scan (the tree has at most n − 1 edges)
    let mut grew = true;
    while grew {
        grew = false;
        for e in &tree {
            match (poses[e.target], poses[e.source]) {
                (Some(t), None) => poses[e.source] = Some(t.compose(&e.transform)),
                (None, Some(s)) => poses[e.target] = Some(s.compose(&e.transform.inverse())),
                _ => continue,
            }
            grew = true;
        }
    }
    poses
}

/// Robust cost Σ ½·c²r²/(c² + r²) of the edges at `poses` (c² = μ·scale).
fn cost(poses: &[Option<Rigid>], edges: &[&Edge], mu: &[f64], scale: f64) -> f64 {
    let mut total = 0.0;
    for (e, &m) in edges.iter().zip(mu) {
        let (Some(t), Some(s)) = (poses[e.target], poses[e.source]) else { continue };
        let err = edge_error(e, &t, &s);
        let r2 = (err.transpose() * e.information * err)[(0, 0)].max(0.0);
        let c2 = m * scale;
        total += 0.5 * c2 * r2 / (c2 + r2);
    }
    total
}

/// Iteratively reweighted Levenberg–Marquardt over the placed scans with the given edges,
/// c² = μ·`scale`, the anchor fixed. Jacobians by central differences of the 6-vector error.
pub(crate) fn solve(
    anchor: usize,
    poses: &mut [Option<Rigid>],
    edges: &[&Edge],
    mu: &[f64],
    scale: f64,
    max_iterations: usize,
) {
    // unknowns: 6 per placed scan but the anchor
    let mut slot = vec![usize::MAX; poses.len()];
    let mut m = 0;
    for (k, p) in poses.iter().enumerate() {
        if p.is_some() && k != anchor {
            slot[k] = m;
            m += 6;
        }
    }
    if m == 0 {
        return;
    }
    let mut lambda = 1e-4;
    let mut current = cost(poses, edges, mu, scale);
    for _ in 0..max_iterations {
        let mut h = DMatrix::<f64>::zeros(m, m);
        let mut g = DVector::<f64>::zeros(m);
        for (e, &mm) in edges.iter().zip(mu) {
            let (Some(xt), Some(xs)) = (poses[e.target], poses[e.source]) else { continue };
            let err = edge_error(e, &xt, &xs);
            let r2 = (err.transpose() * e.information * err)[(0, 0)].max(0.0);
            let c2 = mm * scale;
            let w = (c2 / (c2 + r2)).powi(2);
            // d e / d δ of the two ends
            let mut jac = [nalgebra::Matrix6::<f64>::zeros(), nalgebra::Matrix6::<f64>::zeros()];
            for (side, k) in [(0usize, e.target), (1, e.source)] {
                if slot[k] == usize::MAX {
                    continue;
                }
                for c in 0..6 {
                    let h_ = 1e-6;
                    let mut d = [0.0; 6];
                    d[c] = h_;
                    let plus = |d: &[f64; 6]| {
                        if side == 0 {
                            edge_error(e, &perturb(&xt, d), &xs)
                        } else {
                            edge_error(e, &xt, &perturb(&xs, d))
                        }
                    };
                    let ep = plus(&d);
                    d[c] = -h_;
                    let em = plus(&d);
                    jac[side].set_column(c, &((ep - em) / (2.0 * h_)));
                }
            }
            for (a, ka) in [(0usize, e.target), (1, e.source)] {
                if slot[ka] == usize::MAX {
                    continue;
                }
                let ja = jac[a];
                let ga = w * ja.transpose() * e.information * err;
                for i in 0..6 {
                    g[slot[ka] + i] += ga[i];
                }
                for (b, kb) in [(0usize, e.target), (1, e.source)] {
                    if slot[kb] == usize::MAX {
                        continue;
                    }
                    let hab = w * ja.transpose() * e.information * jac[b];
                    let mut blk = h.view_mut((slot[ka], slot[kb]), (6, 6));
                    blk += hab;
                }
            }
        }
        // damped steps until one lowers the cost
        let mut improved = false;
        for _ in 0..10 {
            let mut a = h.clone();
            for i in 0..m {
                a[(i, i)] += lambda * (h[(i, i)].abs() + 1e-9);
            }
            let Some(chol) = a.cholesky() else {
                lambda *= 10.0;
                continue;
            };
            let step = chol.solve(&(-&g));
            let trial: Vec<Option<Rigid>> = poses
                .iter()
                .enumerate()
                .map(|(k, p)| {
                    p.map(
                        |p| if slot[k] == usize::MAX { p } else { perturb(&p, &step.as_slice()[slot[k]..slot[k] + 6]) },
                    )
                })
                .collect();
            let next = cost(&trial, edges, mu, scale);
            if next <= current {
                let done = current - next <= 1e-12 * current.max(1e-30);
                poses.copy_from_slice(&trial);
                current = next;
                lambda = (lambda / 10.0).max(1e-12);
                improved = !done;
                break;
            }
            lambda *= 10.0;
        }
        if !improved {
            break;
        }
    }
}
