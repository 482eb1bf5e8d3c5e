//! What places each scan (issue 32): the kept edges at it, how many of them a loop of kept edges
//! checks, and how many bridges (kept edges no loop checks, [`ReconstructionEdge::bridge`]) lie
//! between it and the anchor. A scan beyond a bridge rests on that one registration: it is
//! *weakly placed*, and `--strict` ([`Reconstruction::unplace_bridge_only`]) leaves it out.

use super::{EdgeStatus, Reconstruction, ReconstructionEdge};

/// How a scan's pose is held.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize)]
#[serde(rename_all = "snake_case")]
pub enum Support {
    /// The map's frame.
    Anchor,
    /// Every path of kept edges from the anchor to it runs through loops: each edge on the way
    /// is checked by a cycle.
    Loops,
    /// It rests on at least one kept edge no loop checks (a bridge): weakly placed.
    BridgeOnly,
    /// No kept edge links it to the anchor.
    Unlinked,
}

/// The support of one scan's pose.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct ScanSupport {
    pub scan: usize,
    pub support: Support,
    /// It has a pose (false for unlinked scans and for those `--strict` left out).
    pub placed: bool,
    /// Kept edges at the scan.
    pub kept_edges: usize,
    /// Of those, the ones a cycle of kept edges checks (loops through the scan).
    pub loop_edges: usize,
    /// Bridges on the way from the anchor to the scan (0 for a scan held by loops).
    pub bridges: usize,
    /// The kept edges' summed confidence.
    pub confidence: f64,
}

impl Reconstruction {
    /// Each scan's support, from the kept edges and their bridge flags.
    pub fn support(&self) -> Vec<ScanSupport> {
        let n = self.poses.len();
        let kept: Vec<&ReconstructionEdge> = self.edges.iter().filter(|e| e.status == EdgeStatus::Kept).collect();
        // fewest bridges from the anchor (0–1 BFS: a bridge costs one, a checked edge nothing)
        let mut bridges = vec![usize::MAX; n];
        if self.anchor < n {
            bridges[self.anchor] = 0;
        }
        let mut queue = std::collections::VecDeque::from([self.anchor]);
        while let Some(a) = queue.pop_front() {
            for e in &kept {
                let b = match (e.target == a, e.source == a) {
                    (true, _) => e.source,
                    (_, true) => e.target,
                    _ => continue,
                };
                let d = bridges[a] + usize::from(e.bridge);
                if d < bridges[b] {
                    bridges[b] = d;
                    if e.bridge {
                        queue.push_back(b);
                    } else {
                        queue.push_front(b);
                    }
                }
            }
        }
        (0..n)
            .map(|k| {
                let at: Vec<&&ReconstructionEdge> = kept.iter().filter(|e| e.target == k || e.source == k).collect();
                let support = match bridges[k] {
                    _ if k == self.anchor => Support::Anchor,
                    usize::MAX => Support::Unlinked,
                    0 => Support::Loops,
                    _ => Support::BridgeOnly,
                };
                ScanSupport {
                    scan: k,
                    support,
                    placed: self.poses[k].is_some(),
                    kept_edges: at.len(),
                    loop_edges: at.iter().filter(|e| !e.bridge).count(),
                    bridges: if bridges[k] == usize::MAX { 0 } else { bridges[k] },
                    confidence: at.iter().map(|e| e.confidence).sum(),
                }
            })
            .collect()
    }

    /// The scans that rest on a bridge ([`Support::BridgeOnly`]).
    pub fn bridge_only(&self) -> Vec<usize> {
        self.support().into_iter().filter(|s| s.support == Support::BridgeOnly).map(|s| s.scan).collect()
    }

    /// `--strict`: the bridge-only scans lose their pose rather than keep a guess; returns them.
    pub fn unplace_bridge_only(&mut self) -> Vec<usize> {
        let weak = self.bridge_only();
        for &k in &weak {
            self.poses[k] = None;
        }
        weak
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::reconstruct::fixtures::{edge, record};
    use sgnet_geom::Rigid;

    /// A triangle 0–1–2, a bridge 2–3 to a triangle 3–4–5, a bridge 5–6, scan 7 unlinked: 3–5 have
    /// loops through them but rest on the bridge 2–3; 6 on two bridges; `--strict` unplaces 3–6.
    #[test]
    fn support_counts_loops_and_bridges_on_the_way() {
        let k = EdgeStatus::Kept;
        let mut edges: Vec<ReconstructionEdge> = [(0, 1), (1, 2), (0, 2), (2, 3), (3, 4), (4, 5), (3, 5), (5, 6)]
            .map(|(t, s)| edge(t, s, k.clone(), false))
            .into();
        edges.push(edge(6, 7, EdgeStatus::Rejected, false));
        let mut poses = vec![Some(Rigid::identity()); 7];
        poses.push(None);
        let mut rec = record(poses, edges, vec![7]);
        super::super::mark_bridges(8, &mut rec.edges);
        let s = rec.support();
        let kinds: Vec<Support> = s.iter().map(|s| s.support).collect();
        use Support::*;
        assert_eq!(kinds, [Anchor, Loops, Loops, BridgeOnly, BridgeOnly, BridgeOnly, BridgeOnly, Unlinked]);
        assert_eq!(s.iter().map(|s| s.bridges).collect::<Vec<_>>(), [0, 0, 0, 1, 1, 1, 2, 0]);
        assert_eq!((s[3].kept_edges, s[3].loop_edges), (3, 2));
        assert_eq!((s[6].kept_edges, s[6].loop_edges), (1, 0));
        assert_eq!(rec.unplace_bridge_only(), vec![3, 4, 5, 6]);
        assert!(rec.poses[..3].iter().all(Option::is_some) && rec.poses[3..].iter().all(Option::is_none));
        assert!(rec.support()[4].support == BridgeOnly && !rec.support()[4].placed);
    }
}
