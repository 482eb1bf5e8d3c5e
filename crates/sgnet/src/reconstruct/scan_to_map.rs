//! Scan-to-map re-registration of weakly placed scans (issue 20). A scan that meets each other
//! scan only at low overlap (3DLoMatch levels) may have no correct pairwise registration at all,
//! and its one verified edge, a bridge that no cycle checks, can be wrong. Against the union of
//! the scans already placed it overlaps far more surface than against any one of them, so it is
//! registered once more against that map (as Choi, Zhou & Koltun's fragments are aligned to the
//! growing model), with per-scan FPFH (each scan's own normal signs; FPFH is rotation invariant,
//! so described scans are moved into the map unchanged) and SC²-PCR, then polished by ICP on the
//! map. The map's verification of the new pose and of the current one decides. A new pose that
//! wins becomes edges to the map's scans, verified pair by pair like any edge; the current
//! edges it contradicts are outvoted; and the pose graph is solved again.
//!
//! A scan that many edges place can be wrong as well, where the scene repeats (a box room
//! matches itself turned by 90°, and the wrong edges agree with each other): the poses its
//! rejected edges imply are rivals to its graph pose, decided on the map in the same way.
//!
//! Before that, every pair whose own registration did not verify is verified once more at the
//! pose the graph implies for it (X_t⁻¹·X_s, polished by ICP): where the first registration
//! missed a loop closure that the others' poses now imply, the pair becomes a kept edge, and the
//! scans it joins are checked by one more cycle.

use super::rival::{implied_pose, rival_poses, same_basin, MAX_RIVALS};
use super::{solve, EdgeOrigin, EdgeStatus, FineScans, Reconstruction, ReconstructionEdge, ReconstructionTimings};
use crate::registrar::{Method, Normals};
use crate::verify::{Verification, Verifier, VERIFY_POINTS};
use crate::Result;
use sgnet_geom::stats::voxel_for_points;
use sgnet_geom::{grid_subsample, Rigid, VoxelOrder};
use sgnet_posegraph::Components;
use sgnet_reg::{register_described, Described, GlobalConfig};
use std::time::Instant;

/// The stage describes each scan with twice the classical path's points: it runs on few scans,
/// and a map holds many look-alike surfaces.
const POINTS_PER_SCAN: usize = 2 * VERIFY_POINTS;
/// The map's verification must prefer the new pose by this much confidence.
const MARGIN: f64 = 0.02;
/// A map pose becomes an edge to each map scan it overlaps at this fraction of the confidence bar,
/// to the most confident [`MAX_MAP_EDGES`] of them (counting the verified edges that agree): a
/// few edges pin a scan in the graph, and each one costs a fine ICP.
const EDGE_FLOOR: f64 = 0.5;
const MAX_MAP_EDGES: usize = 6;
/// Most described map points a scan is matched against (every s-th beyond): the exhaustive
/// feature matching grows with the map, ~1 s per 40 k points on 2 cores.
const MAX_MAP_POINTS: usize = 60_000;

/// What the stage did for one scan.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct MapAttempt {
    pub scan: usize,
    /// Where the new pose came from.
    pub source: MapSource,
    /// The scan's pose before the stage (polished on the map), if it had one.
    #[serde(skip)]
    pub current: Option<Rigid>,
    /// The map's verification of the scan's pose before the stage (polished), if it had one.
    pub current_confidence: Option<f64>,
    /// The map's verification of the scan-to-map registration (polished).
    pub found_confidence: Option<f64>,
    /// The scan's pose changed: new edges to the map, the contradicted ones outvoted.
    pub moved: bool,
    pub note: String,
}

/// Failed pairs with both scans placed, re-verified at the graph's implied pose (see the module
/// doc): those at the bar become edges, and the graph is solved again if any did.
pub(super) fn retry_at_graph_poses(
    fine: &FineScans,
    mut rec: Reconstruction,
    min_confidence: f64,
) -> Result<Reconstruction> {
    let clouds = fine.clouds();
    let mut changed = false;
    for e in rec.edges.iter_mut() {
        // a failed registration that ran (an error or degenerate geometry leaves confidence 0)
        if !matches!(e.status, EdgeStatus::Failed(_)) || e.confidence <= 0.0 {
            continue;
        }
        let (Some(xt), Some(xs)) = (rec.poses[e.target], rec.poses[e.source]) else { continue };
        let Some(verifier) = Verifier::new(&clouds[e.source], &clouds[e.target]) else { continue };
        let (pose, v) = verifier.polish(&xt.inverse().compose(&xs));
        if v.confidence >= min_confidence {
            let (pose, info) = fine.finish(e.source, e.target, &pose);
            e.transform = pose;
            e.confidence = v.confidence;
            e.status = EdgeStatus::Kept;
            e.origin = EdgeOrigin::GraphPose;
            e.information = Some(info);
            changed = true;
        }
    }
    if changed {
        rec = solve_again(rec)?;
    }
    Ok(rec)
}

/// The pose graph over `rec`'s edges once more, its time added to the optimisation's.
fn solve_again(rec: Reconstruction) -> Result<Reconstruction> {
    let timings = rec.timings;
    let mut out = solve(rec.poses.len(), rec.anchor, rec.edges)?;
    out.timings = ReconstructionTimings { optimisation: timings.optimisation + out.timings.optimisation, ..timings };
    Ok(out)
}

/// The scans whose placement no cycle checks (the far end of a bridge from the anchor) and the
/// unlinked ones, nearest to the anchor first.
fn weak_scans(rec: &Reconstruction) -> Vec<usize> {
    let n = rec.poses.len();
    let kept: Vec<&ReconstructionEdge> = rec.edges.iter().filter(|e| e.status == EdgeStatus::Kept).collect();
    let mut hops = vec![usize::MAX; n];
    hops[rec.anchor] = 0;
    let mut queue = std::collections::VecDeque::from([rec.anchor]);
    while let Some(a) = queue.pop_front() {
        for e in &kept {
            let b = if e.target == a {
                e.source
            } else if e.source == a {
                e.target
            } else {
                continue;
            };
            if hops[b] == usize::MAX {
                hops[b] = hops[a] + 1;
                queue.push_back(b);
            }
        }
    }
    let mut weak: Vec<usize> = kept
        .iter()
        .filter(|e| e.bridge)
        .map(|e| if hops[e.target] > hops[e.source] { e.target } else { e.source })
        .chain(rec.unlinked.iter().copied())
        .collect();
    weak.sort_by_key(|&k| (hops[k], k));
    weak.dedup();
    weak
}

/// The placed scans still linked to the anchor by kept edges that do not touch `k`.
fn anchored_without(rec: &Reconstruction, k: usize) -> Vec<usize> {
    let n = rec.poses.len();
    let mut sets = Components::new(n);
    for e in rec.edges.iter().filter(|e| e.status == EdgeStatus::Kept && e.target != k && e.source != k) {
        sets.union(e.target, e.source);
    }
    let root = sets.find(rec.anchor);
    (0..n).filter(|&j| j != k && rec.poses[j].is_some() && sets.find(j) == root).collect()
}

/// Where a scan-to-map attempt's new pose came from.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize)]
#[serde(rename_all = "snake_case")]
pub enum MapSource {
    /// FPFH + SC² of the scan against the map (weakly placed and unlinked scans).
    Registration,
    /// The pose a rejected edge implies for the scan (a rival to its graph pose).
    RejectedEdge,
}

/// Runs the stage on `rec` (the edges registered with `min_confidence` as the bar, normals signed
/// as `normals`): the reconstruction after it, and what it tried. [`crate::reconstruct()`] runs it
/// after the first solve unless [`ReconstructOptions::scan_to_map`](super::ReconstructOptions) is off.
pub fn refine(
    fine: &FineScans,
    mut rec: Reconstruction,
    min_confidence: f64,
    normals: Normals,
) -> Result<(Reconstruction, Vec<MapAttempt>)> {
    let clouds = fine.clouds();
    let clock = Instant::now();
    let weak = weak_scans(&rec);
    let mut attempts = Vec::new();
    let mut voxels: Vec<f64> = clouds.iter().filter_map(|c| voxel_for_points(c, c, POINTS_PER_SCAN)).collect();
    voxels.sort_by(f64::total_cmp);
    let Some(&voxel) = voxels.get(voxels.len() / 2) else { return Ok((rec, attempts)) };
    let cfg = GlobalConfig { orientation: normals.orientation(), ..GlobalConfig::at_voxel(voxel) };
    let mut described: Vec<Option<Option<Described>>> = vec![None; clouds.len()];
    let mut describe = |j: usize| -> Option<Described> {
        described[j].get_or_insert_with(|| Described::new(&clouds[j], &cfg, "scan").ok()).clone()
    };
    let gridded: Vec<Vec<[f32; 3]>> =
        clouds.iter().map(|c| grid_subsample(c, voxel as f32, VoxelOrder::Sorted)).collect();
    let stage = Stage { clouds, fine, gridded: &gridded, voxel, min_confidence };
    for &k in &weak {
        let others = anchored_without(&rec, k);
        if others.is_empty() {
            continue;
        }
        let (verifier, mut attempt) = stage.on_map(&rec, k, &others, MapSource::Registration);
        let mut target = Described::default();
        for &j in &others {
            if let Some(d) = describe(j) {
                target.extend(&d.moved(&rec.poses[j].expect("placed")));
            }
        }
        if target.points.len() > MAX_MAP_POINTS {
            let step = target.points.len().div_ceil(MAX_MAP_POINTS);
            target.points = target.points.into_iter().step_by(step).collect();
            target.features = target.features.into_iter().step_by(step).collect();
        }
        let found = describe(k)
            .and_then(|s| register_described(&s, &target, &cfg).ok())
            .map(|r| verifier.polish(&r.estimate.transform));
        let Some(found) = found else {
            attempt.note = "no scan-to-map registration (too few surface points)".into();
            attempts.push(attempt);
            continue;
        };
        rec = stage.decide(rec, &others, found, &mut attempt)?;
        attempts.push(attempt);
    }
    // a scan the graph placed where most of its edges agree can still be wrong where the rooms
    // repeat (a box room matches itself turned by 90°): the poses its rejected edges imply are
    // rivals, and the map decides between them as between a registration and the graph pose.
    // A rejected edge's rival moves its weak end (a scan on one bridge before one many loops
    // hold), weakly placed scans included
    let anchor = rec.anchor;
    for k in (0..clouds.len()).filter(|&k| k != anchor) {
        let rivals = rival_poses(&rec, k, voxel, MAX_RIVALS);
        if rivals.is_empty() {
            continue;
        }
        let others = anchored_without(&rec, k);
        if others.is_empty() {
            continue;
        }
        let (verifier, mut attempt) = stage.on_map(&rec, k, &others, MapSource::RejectedEdge);
        let found = rivals
            .iter()
            .map(|r| verifier.polish(r))
            .max_by(|a, b| a.1.confidence.total_cmp(&b.1.confidence))
            .expect("one rival");
        rec = stage.decide(rec, &others, found, &mut attempt)?;
        attempts.push(attempt);
    }
    rec.timings.scan_to_map = clock.elapsed().as_secs_f64();
    Ok((rec, attempts))
}

/// What every attempt of the stage shares: the clouds, gridded at the stage's voxel, and the bar.
struct Stage<'a> {
    clouds: &'a [Vec<[f32; 3]>],
    fine: &'a FineScans<'a>,
    gridded: &'a [Vec<[f32; 3]>],
    voxel: f64,
    min_confidence: f64,
}

impl Stage<'_> {
    /// The verifier of scan `k` against the map of `others` at their poses, and the attempt with
    /// the map's verification of `k`'s current pose (polished).
    fn on_map(&self, rec: &Reconstruction, k: usize, others: &[usize], source: MapSource) -> (Verifier, MapAttempt) {
        let map: Vec<[f32; 3]> =
            others.iter().flat_map(|&j| rec.poses[j].expect("placed").apply_all(&self.gridded[j])).collect();
        let verifier = Verifier::at_voxel(&self.clouds[k], &map, self.voxel);
        let current = rec.poses[k].map(|x| verifier.polish(&x));
        let attempt = MapAttempt {
            scan: k,
            source,
            current: current.map(|c| c.0),
            current_confidence: current.map(|c| c.1.confidence),
            found_confidence: None,
            moved: false,
            note: String::new(),
        };
        (verifier, attempt)
    }

    /// Moves scan `attempt.scan` to `found` (a pose on the map of `others` and the map's
    /// verification of it) where the map prefers it to the current pose by [`MARGIN`], it lies
    /// in another basin and one scan of the map verifies it at the bar: the kept edges that
    /// disagree are outvoted, the pose becomes edges to the map's scans (a verified edge that
    /// agrees already is used instead), and the graph is solved again.
    fn decide(
        &self,
        mut rec: Reconstruction,
        others: &[usize],
        (pose, found_v): (Rigid, Verification),
        attempt: &mut MapAttempt,
    ) -> Result<Reconstruction> {
        let (k, voxel, min_confidence) = (attempt.scan, self.voxel, self.min_confidence);
        attempt.found_confidence = Some(found_v.confidence);
        if let (Some(cur), Some(cur_c)) = (attempt.current, attempt.current_confidence) {
            if same_basin(&pose, &cur, voxel) {
                attempt.note = "the map confirms its pose".into();
                return Ok(rec);
            }
            if found_v.confidence <= cur_c + MARGIN {
                attempt.note = "the map prefers its pose".into();
                return Ok(rec);
            }
        }
        let pairwise: Vec<(usize, Rigid, Verification)> = others
            .iter()
            .filter_map(|&j| {
                let t = rec.poses[j].expect("placed").inverse().compose(&pose);
                Verifier::new(&self.clouds[k], &self.clouds[j]).map(|v| (j, t, v.verify(&t)))
            })
            .collect();
        let best = pairwise.iter().map(|p| p.2.confidence).fold(0.0, f64::max);
        if best < min_confidence {
            attempt.note = format!("the map pose verifies with no one scan (best {best:.3} < {min_confidence:.3})");
            return Ok(rec);
        }
        let why = format!(
            "scan {k} verifies better on the map at a pose this edge contradicts ({:.3} against {:.3})",
            found_v.confidence,
            attempt.current_confidence.unwrap_or(0.0)
        );
        // each edge between k and a map scan, by whether the pose it implies for k agrees
        let mut agreeing = Vec::new();
        for i in 0..rec.edges.len() {
            let Some((j, x)) = implied_pose(&rec, &rec.edges[i], k).filter(|(j, _)| others.contains(j)) else {
                continue;
            };
            let e = &mut rec.edges[i];
            if same_basin(&x, &pose, voxel) {
                if e.information.is_some() {
                    agreeing.push(j);
                }
            } else if e.status == EdgeStatus::Kept {
                e.status = EdgeStatus::Outvoted(why.clone());
                e.information = None;
                e.line_process = None;
                e.rms_displacement = None;
            }
        }
        let mut new_edges: Vec<(usize, Rigid, Verification)> = pairwise
            .into_iter()
            .filter(|(j, _, v)| v.confidence >= EDGE_FLOOR * min_confidence && !agreeing.contains(j))
            .collect();
        new_edges.sort_by(|a, b| b.2.confidence.total_cmp(&a.2.confidence));
        new_edges.truncate(MAX_MAP_EDGES.saturating_sub(agreeing.len()).max(1));
        for (j, t, v) in new_edges {
            let (t, information) = self.fine.finish(k, j, &t);
            rec.edges.push(ReconstructionEdge {
                target: j,
                source: k,
                transform: t,
                confidence: v.confidence,
                method: Method::Fpfh,
                status: EdgeStatus::Kept,
                line_process: None,
                rms_displacement: None,
                bridge: false,
                origin: EdgeOrigin::ScanToMap,
                time_s: 0.0,
                information: Some(information),
            });
        }
        attempt.moved = true;
        attempt.note = format!("placed on the map (best pairwise check {best:.3})");
        solve_again(rec)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::reconstruct::fixtures::{edge, record};

    /// A triangle 0–1–2 with a chain 2–3–4 hanging off it, scan 5 unlinked: the weak scans are
    /// the chain's far ends, nearest first, then the unlinked; the map for scan 3 leaves out 4,
    /// which only 3 places.
    #[test]
    fn weak_scans_and_the_map_without_them() {
        let kept = EdgeStatus::Kept;
        let edges = vec![
            edge(0, 1, kept.clone(), false),
            edge(1, 2, kept.clone(), false),
            edge(0, 2, kept.clone(), false),
            edge(3, 2, kept.clone(), true),
            edge(3, 4, kept.clone(), true),
            edge(4, 5, EdgeStatus::Failed("no overlap".into()), false),
            edge(1, 5, EdgeStatus::Rejected, false),
        ];
        let mut poses = vec![Some(Rigid::identity()); 5];
        poses.push(None);
        let rec = record(poses, edges, vec![5]);
        assert_eq!(weak_scans(&rec), vec![3, 4, 5]);
        assert_eq!(anchored_without(&rec, 3), vec![0, 1, 2]);
        assert_eq!(anchored_without(&rec, 4), vec![0, 1, 2, 3]);
        assert_eq!(anchored_without(&rec, 5), vec![0, 1, 2, 3, 4]);
        assert_eq!(anchored_without(&rec, 1), vec![0, 2, 3, 4], "0–2 still links them");
    }
}
