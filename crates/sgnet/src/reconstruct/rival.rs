//! Rival poses of a scan (issue 20's repeating rooms, issue 32's weak end): the poses its
//! rejected edges imply for it, by basin, with the summed confidence behind each. A rejected edge
//! speaks for moving its weak end only: the scan whose kept support is weaker (a scan on one
//! bridge before a scan that many loops hold), so a scan resting on one unchecked edge is the one
//! checked, not the well-held scan at the edge's other end.

use super::{EdgeStatus, Reconstruction, ReconstructionEdge, ScanSupport, Support};
use sgnet_geom::Rigid;

/// Poses closer than this (degrees, and voxels of the stage) are one basin.
pub(super) const SAME_DEG: f64 = 5.0;
pub(super) const SAME_VOXELS: f64 = 5.0;
/// Most rival poses of one scan checked on the map.
pub(super) const MAX_RIVALS: usize = 2;
/// A rival basin's rejected edges must add up to this share of the scan's kept edges'
/// confidence (on generated rooms: 0.36–1.0 where a scan was off, mostly < 0.3 elsewhere).
const RIVAL_SHARE: f64 = 0.3;

pub(super) fn same_basin(a: &Rigid, b: &Rigid, voxel: f64) -> bool {
    sgnet_eval::metrics::rre_deg(a, b) < SAME_DEG && (a.translation - b.translation).norm() < SAME_VOXELS * voxel
}

/// The other scan of edge `e` and the pose `e` implies for its scan `k` (X_t·T where `k` is the
/// source, X_s·T⁻¹ where it is the target), if `k` is one of its scans and the other is placed.
pub(super) fn implied_pose(rec: &Reconstruction, e: &ReconstructionEdge, k: usize) -> Option<(usize, Rigid)> {
    if e.source == k {
        rec.poses[e.target].map(|x| (e.target, x.compose(&e.transform)))
    } else if e.target == k {
        rec.poses[e.source].map(|x| (e.source, x.compose(&e.transform.inverse())))
    } else {
        None
    }
}

/// Whether a rival pose from edge `e` may move its scan `k`: `k` is one of its scans, not the
/// anchor, and its kept support is not stronger than the other end's: unlinked before
/// bridge-only (more bridges on its way before fewer) before loops. Between two scans that loops
/// hold either may move (where a repeating room's wrong edges hold one of them by loops of their
/// own, the summed confidences do not tell which one is wrong; the map does).
fn moves_end(support: &[ScanSupport], e: &ReconstructionEdge, k: usize) -> bool {
    let strength = |k: usize| {
        let s = &support[k];
        let rank = match s.support {
            Support::Unlinked => 0,
            Support::BridgeOnly => 1,
            Support::Loops => 2,
            Support::Anchor => 3,
        };
        (rank, std::cmp::Reverse(s.bridges))
    };
    let other = if e.source == k { e.target } else { e.source };
    (e.source == k || e.target == k) && support[k].support != Support::Anchor && strength(k) <= strength(other)
}

/// The poses `k`'s rejected edges imply for it (X_t·T or X_s·T⁻¹), from the edges whose weak end
/// ([`moves_end`]) it is, one per basin other than its graph pose, whose rejected edges'
/// confidences add up to at least [`RIVAL_SHARE`] of its kept edges' (the rest are stray wrong
/// registrations the graph outvoted), best supported first, at most `most`.
pub(super) fn rival_poses(rec: &Reconstruction, k: usize, voxel: f64, most: usize) -> Vec<Rigid> {
    let Some(xk) = rec.poses[k] else { return Vec::new() };
    let support = rec.support();
    let kept: f64 = rec
        .edges
        .iter()
        .filter(|e| e.status == EdgeStatus::Kept && implied_pose(rec, e, k).is_some())
        .map(|e| e.confidence)
        .sum();
    // (support, pose of the most confident edge) per basin
    let mut basins: Vec<(f64, f64, Rigid)> = Vec::new();
    for e in rec.edges.iter().filter(|e| e.status == EdgeStatus::Rejected && moves_end(&support, e, k)) {
        let Some((_, x)) = implied_pose(rec, e, k) else { continue };
        if same_basin(&x, &xk, voxel) {
            continue;
        }
        match basins.iter_mut().find(|b| same_basin(&b.2, &x, voxel)) {
            Some(b) => {
                b.0 += e.confidence;
                if e.confidence > b.1 {
                    (b.1, b.2) = (e.confidence, x);
                }
            }
            None => basins.push((e.confidence, e.confidence, x)),
        }
    }
    basins.retain(|b| b.0 >= RIVAL_SHARE * kept);
    basins.sort_by(|a, b| b.0.total_cmp(&a.0));
    basins.into_iter().take(most).map(|b| b.2).collect()
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::reconstruct::fixtures::{edge, record};

    /// Scan 3 is placed at the identity by kept edges (confidence 0.5 each, 1.0 in all); rejected
    /// edges imply a quarter turn for it (0.2 + 0.2 from scans 0 and 1, one basin) and a half
    /// turn (0.2 from scan 2): only the quarter turn has the support to be a rival.
    #[test]
    fn rival_poses_need_support() {
        use nalgebra::Vector3;
        let quarter = Rigid::from_axis_angle(Vector3::z(), std::f64::consts::FRAC_PI_2, Vector3::zeros());
        let half = Rigid::from_axis_angle(Vector3::z(), std::f64::consts::PI, Vector3::zeros());
        let rejected = |t: usize, s: usize, x: Rigid, c: f64| ReconstructionEdge {
            transform: x,
            confidence: c,
            ..edge(t, s, EdgeStatus::Rejected, false)
        };
        let edges = vec![
            edge(0, 1, EdgeStatus::Kept, false),
            edge(1, 2, EdgeStatus::Kept, false),
            edge(0, 3, EdgeStatus::Kept, false),
            edge(2, 3, EdgeStatus::Kept, false),
            rejected(0, 3, quarter, 0.2),
            // scan 3 as the target: the edge maps 1 into 3, so it implies X₁·T⁻¹ for 3
            rejected(3, 1, quarter.inverse(), 0.2),
            rejected(2, 3, half, 0.2),
        ];
        let rec = record(vec![Some(Rigid::identity()); 4], edges, Vec::new());
        let rivals = rival_poses(&rec, 3, 0.05, MAX_RIVALS);
        assert_eq!(rivals.len(), 1, "{rivals:?}");
        assert!(sgnet_eval::metrics::rre_deg(&rivals[0], &quarter) < 1e-6);
        assert!(rival_poses(&rec, 1, 0.05, MAX_RIVALS).is_empty(), "scan 1's one rejected edge: 0.2 of 1.0");
    }

    /// Issue 32: scans 0–3 hold each other by loops, scan 4 hangs on one kept bridge (3–4), and
    /// a rejected edge between 4 and the well-held scan 1 implies a quarter turn: the rival is
    /// scan 4's (the weak end), never scan 1's, whichever end of the edge 4 is.
    #[test]
    fn a_rejected_edge_moves_its_weak_end_in_both_orders() {
        use nalgebra::Vector3;
        let quarter = Rigid::from_axis_angle(Vector3::z(), std::f64::consts::FRAC_PI_2, Vector3::zeros());
        for scan4_is_source in [true, false] {
            let k = EdgeStatus::Kept;
            let mut edges: Vec<ReconstructionEdge> =
                [(0, 1), (1, 2), (2, 3), (0, 3), (0, 2), (3, 4)].map(|(t, s)| edge(t, s, k.clone(), false)).into();
            edges[5].bridge = true;
            let (t, s, x) = if scan4_is_source { (1, 4, quarter) } else { (4, 1, quarter.inverse()) };
            edges.push(ReconstructionEdge {
                transform: x,
                confidence: 0.46,
                ..edge(t, s, EdgeStatus::Rejected, false)
            });
            let rec = record(vec![Some(Rigid::identity()); 5], edges, Vec::new());
            let support = rec.support();
            assert_eq!(support[4].support, Support::BridgeOnly);
            let rejected = rec.edges.last().unwrap();
            assert!(moves_end(&support, rejected, 4) && !moves_end(&support, rejected, 1), "{scan4_is_source}");
            let rivals = rival_poses(&rec, 4, 0.05, MAX_RIVALS);
            assert_eq!(rivals.len(), 1, "{scan4_is_source}: {rivals:?}");
            assert!(sgnet_eval::metrics::rre_deg(&rivals[0], &quarter) < 1e-6);
            assert!(rival_poses(&rec, 1, 0.05, MAX_RIVALS).is_empty(), "{scan4_is_source}: scan 1 is held by loops");
        }
    }
}
