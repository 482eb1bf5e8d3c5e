//! The support vote at the graph's optimum (issue 32). The robust solve weighs each edge by its
//! information, i.e. by its number of correspondences, and by nothing else: neither the
//! registrations' confidences nor how many of them agree enter it. One wrong edge with many
//! correspondences (two floors laid on each other) can pull a scan into its basin while the
//! kernel is still wide, the right edges then read as outliers and are pruned, and the scan
//! rests on that one edge, which no loop checks. So at the optimum each scan is put to a vote:
//! the scan and the scans that hang on it (those that no kept edge avoiding it links to the
//! anchor) move as one body; every verified edge across that cut implies a placement of the
//! body; the edges across the cut that a placement leaves within [`AGREE`] correspondence
//! distances (RMS) vote for it with their confidences. Where another placement has more summed
//! confidence than the current one (by [`MARGIN`]), the body moves there, the edges that agree
//! with it are kept, the others across the cut are switched off, and the kept graph is solved
//! again. Each scan's body moves at most once.

use crate::edge::Components;
use crate::edge::{squared_error, Edge};
use crate::solver::solve;
use sgnet_geom::Rigid;

/// An edge agrees with a placement that moves its correspondences by at most this many
/// correspondence distances (RMS): registrations of fused fragments sit 1–3° and a few voxels
/// from each other, a wrong basin is a metre or tens of degrees away.
pub(crate) const AGREE: f64 = 4.0;
/// A placement must have this factor more summed confidence than the current one to win.
pub(crate) const MARGIN: f64 = 1.1;

/// The final solve over the kept edges.
pub(crate) struct KeptSolve<'a> {
    pub anchor: usize,
    pub edges: &'a [Edge],
    pub mu: &'a [f64],
    pub scale: f64,
    pub max_iterations: usize,
    /// The graph's correspondence distance.
    pub distance: f64,
}

impl KeptSolve<'_> {
    pub(crate) fn run(&self, poses: &mut [Option<Rigid>], kept: &[bool]) {
        let edges: Vec<&Edge> = self.edges.iter().zip(kept).filter(|(_, &k)| k).map(|(e, _)| e).collect();
        let mu: Vec<f64> = self.mu.iter().zip(kept).filter(|(_, &k)| k).map(|(m, _)| *m).collect();
        solve(self.anchor, poses, &edges, &mu, self.scale, self.max_iterations);
    }

    fn agrees(&self, e: &Edge, poses: &[Option<Rigid>]) -> bool {
        let r2 = squared_error(e, poses);
        (r2 / e.correspondences().max(1.0)).sqrt() <= AGREE * self.distance
    }
}

/// Scan `k`'s body: `k` and the placed scans that no kept edge avoiding `k` links to the anchor.
fn body(anchor: usize, k: usize, edges: &[Edge], kept: &[bool], poses: &[Option<Rigid>]) -> Vec<bool> {
    let mut sets = Components::new(poses.len());
    for (e, _) in edges.iter().zip(kept).filter(|(e, &on)| on && e.target != k && e.source != k) {
        sets.union(e.target, e.source);
    }
    let root = sets.find(anchor);
    (0..poses.len()).map(|j| j == k || (poses[j].is_some() && sets.find(j) != root)).collect()
}

/// The poses with `body` moved so that edge `e` (across the cut) holds exactly.
fn placed_by(e: &Edge, poses: &[Option<Rigid>], body: &[bool]) -> Option<Vec<Option<Rigid>>> {
    let (xt, xs) = (poses[e.target]?, poses[e.source]?);
    // Δ with Δ·X_b the pose the edge implies for its body end b
    let delta = if body[e.source] {
        xt.compose(&e.transform).compose(&xs.inverse())
    } else {
        xs.compose(&e.transform.inverse()).compose(&xt.inverse())
    };
    Some(poses.iter().zip(body).map(|(p, &b)| if b { p.map(|p| delta.compose(&p)) } else { *p }).collect())
}

/// Runs the vote (module doc) on the optimum `poses` with the `kept` edges; returns, per edge,
/// whether the vote switched it off.
pub(crate) fn vote(g: &KeptSolve, poses: &mut Vec<Option<Rigid>>, kept: &mut [bool]) -> Vec<bool> {
    let (n, edges) = (poses.len(), g.edges);
    let mut off = vec![false; edges.len()];
    let mut moved = vec![false; n];
    'rounds: loop {
        let scans: Vec<usize> = (0..n).filter(|&k| k != g.anchor && !moved[k] && poses[k].is_some()).collect();
        for k in scans {
            let body = body(g.anchor, k, edges, kept, poses);
            let cut: Vec<usize> = (0..edges.len())
                .filter(|&i| body[edges[i].target] != body[edges[i].source])
                .filter(|&i| poses[edges[i].target].is_some() && poses[edges[i].source].is_some())
                .collect();
            let support = |p: &[Option<Rigid>]| -> f64 {
                cut.iter().filter(|&&i| g.agrees(&edges[i], p)).map(|&i| edges[i].confidence).sum()
            };
            let current = support(&poses[..]);
            let mut best: Option<(f64, Vec<Option<Rigid>>)> = None;
            for &i in cut.iter().filter(|&&i| !g.agrees(&edges[i], poses)) {
                let Some(p) = placed_by(&edges[i], poses, &body) else { continue };
                let s = support(&p);
                if s > MARGIN * current && best.as_ref().is_none_or(|b| s > b.0) {
                    best = Some((s, p));
                }
            }
            let Some((_, p)) = best else { continue };
            for &i in &cut {
                let agrees = g.agrees(&edges[i], &p);
                off[i] = (kept[i] || off[i]) && !agrees;
                kept[i] = agrees;
            }
            *poses = p;
            g.run(poses, kept);
            moved[k] = true;
            continue 'rounds;
        }
        return off;
    }
}
