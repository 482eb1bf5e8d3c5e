//! Many scans, one map (issue 20): candidate pairs → pairwise registration through the
//! [`Registrar`] (any `--method`, its shared confidence) → each verified pose with the 6×6
//! information of its correspondences (Choi, Zhou & Koltun, CVPR 2015, §4; Open3D's
//! `get_information_matrix_from_point_clouds`) → a robust pose graph ([`sgnet_posegraph`]) whose
//! rejected edges are pruned → scans that no cycle checks are registered once more against the
//! map of the others ([`scan_to_map`]) → one cloud. Scans that no kept edge links to the anchor
//! are named, never placed at random.

#[cfg(test)]
mod fixtures;
#[cfg(test)]
mod held_in;
mod rival;
pub mod scan_to_map;
pub mod stages;
pub mod support;
pub use scan_to_map::{MapAttempt, MapSource};
pub use stages::register_pairs;
pub use support::{ScanSupport, Support};

use crate::registrar::{Method, Registrar};
use crate::{Error, Result};
use sgnet_geom::fpfh::compute_fpfh;
use sgnet_geom::stats::voxel_for_points;
use sgnet_geom::{
    estimate_normals, grid_subsample, has_normal, CloudIndex, HybridSearch, Orientation, Rigid, VoxelOrder,
};
use sgnet_posegraph::{information_matrix, optimize, Components, Edge, GraphConfig};
use std::time::Instant;

/// Up to this many scans every pair is a candidate edge.
pub const ALL_PAIRS_UP_TO: usize = 30;
/// Points each cloud keeps for an edge's information matrix (the verification's resolution).
const INFO_POINTS: usize = 5000;
/// Correspondence distance of the information matrix and the graph, in voxels.
const CORRESPONDENCE_VOXELS: f64 = 1.5;
/// Points each scan keeps for the last, fine ICP of every edge (4× the verification's).
const FINE_POINTS: usize = 4 * INFO_POINTS;
/// The fine ICP may move an edge by less than this (degrees, and voxels of the verification):
/// it refines a verified pose, it does not replace it.
const FINE_MAX_DEG: f64 = 2.0;
const FINE_MAX_VOXELS: f64 = 1.0;

/// Every scan at 20,000 points (`FINE_POINTS`) with its normals, made when an edge first needs it: the last
/// ICP of each edge before it enters the graph. The verification polishes at 5,000 points with
/// correspondences up to 2 voxels, which leaves real fragments 1–3° off their closest fit; point-
/// to-plane ICP at 4× the points and 1 voxel (as Open3D's multi-scale ICP ends finer than it
/// starts) takes the kitchen fragments to within 0.6–2° of the benchmark's poses.
pub struct FineScans<'a> {
    clouds: &'a [Vec<[f32; 3]>],
    scans: Vec<std::sync::OnceLock<Option<FineScan>>>,
}

/// One scan at the fine resolution: its voxel, points and normals.
struct FineScan {
    voxel: f64,
    points: Vec<[f32; 3]>,
    normals: Vec<[f32; 3]>,
}

impl<'a> FineScans<'a> {
    pub fn new(clouds: &'a [Vec<[f32; 3]>]) -> Self {
        FineScans { clouds, scans: (0..clouds.len()).map(|_| std::sync::OnceLock::new()).collect() }
    }

    /// The scans, as given.
    pub fn clouds(&self) -> &'a [Vec<[f32; 3]>] {
        self.clouds
    }

    /// Scan `k` at the fine resolution; `None` for a scan too small to grid.
    fn scan(&self, k: usize) -> Option<&FineScan> {
        self.scans[k]
            .get_or_init(|| {
                let c = &self.clouds[k];
                let v = voxel_for_points(c, c, FINE_POINTS)?;
                let pts = grid_subsample(c, v as f32, VoxelOrder::Sorted);
                let normals = estimate_normals(&pts, &HybridSearch::new(2.0 * v, 30), Orientation::None);
                Some(FineScan { voxel: v, points: pts, normals })
            })
            .as_ref()
    }

    /// `pose` (scan `s` → scan `t`) refined by the fine ICP, or as it was where that fails or
    /// would move it further than a refinement may.
    pub fn polish(&self, s: usize, t: usize, pose: &Rigid) -> Rigid {
        self.polish_within(s, t, pose, voxel_for_points(&self.clouds[s], &self.clouds[t], INFO_POINTS))
    }

    /// [`FineScans::polish`] with the pair's verification voxel given (the guard's unit).
    fn polish_within(&self, s: usize, t: usize, pose: &Rigid, coarse: Option<f64>) -> Rigid {
        let (Some(src), Some(tgt)) = (self.scan(s), self.scan(t)) else { return *pose };
        let coarse = coarse.unwrap_or(f64::INFINITY);
        let cfg = sgnet_reg::IcpConfig {
            max_correspondence_distance: src.voxel.max(tgt.voxel) as f32,
            max_iterations: 30,
            ..Default::default()
        };
        match sgnet_reg::icp_point_to_plane_with_normals(&src.points, &tgt.points, &tgt.normals, pose, &cfg) {
            Ok(r)
                if sgnet_eval::metrics::rre_deg(&r.transform, pose) < FINE_MAX_DEG
                    && (r.transform.translation - pose.translation).norm() < FINE_MAX_VOXELS * coarse =>
            {
                r.transform
            }
            _ => *pose,
        }
    }

    /// [`FineScans::polish`], then the edge's information matrix at the refined pose.
    pub(crate) fn finish(&self, s: usize, t: usize, pose: &Rigid) -> (Rigid, (nalgebra::Matrix6<f64>, f64)) {
        // one voxel for the guard and the information: both at the verification's resolution
        let (src, tgt) = (&self.clouds[s], &self.clouds[t]);
        let voxel = voxel_for_points(src, tgt, INFO_POINTS);
        let pose = self.polish_within(s, t, pose, voxel);
        (pose, information_at(src, tgt, &pose, voxel.unwrap_or(1.0)))
    }
}

#[derive(Debug, Clone, PartialEq)]
pub struct ReconstructOptions {
    /// Above [`ALL_PAIRS_UP_TO`] scans: each scan is paired with this many next in the given order …
    pub window: usize,
    /// … and with this many others whose global descriptor (mean FPFH) is most alike.
    pub loop_candidates: usize,
    /// The scan whose frame is the map's.
    pub anchor: usize,
    /// After the first solve, re-verify the failed pairs at the poses the graph implies, then
    /// register the scans that no cycle checks (and the unlinked ones) again against the map of
    /// the others ([`scan_to_map`]).
    pub scan_to_map: bool,
}

impl Default for ReconstructOptions {
    fn default() -> Self {
        ReconstructOptions { window: 2, loop_candidates: 3, anchor: 0, scan_to_map: true }
    }
}

/// Where an edge's pose comes from.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize)]
#[serde(rename_all = "snake_case")]
pub enum EdgeOrigin {
    /// The pair's own registration.
    Registered,
    /// A pair whose registration did not verify, re-verified at the pose the graph implies for it
    /// (polished by ICP): a loop closure the first registration missed.
    GraphPose,
    /// The scan-to-map registration of its source (its pose: the source's map pose).
    ScanToMap,
}

/// What became of one candidate pair.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
#[serde(rename_all = "snake_case")]
pub enum EdgeStatus {
    /// Registered, verified and consistent with the other edges.
    Kept,
    /// Registered and verified, but the pose graph's optimum switched it off.
    Rejected,
    /// The registration did not verify (or failed); never in the graph.
    Failed(String),
    /// Verified, but a scan-to-map registration of one of its scans verifies better on the map
    /// and contradicts it: taken out of the graph (why).
    Outvoted(String),
}

#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct ReconstructionEdge {
    pub target: usize,
    pub source: usize,
    /// Source → target as registered.
    #[serde(serialize_with = "crate::registrar::rows")]
    pub transform: Rigid,
    pub confidence: f64,
    pub method: Method,
    pub status: EdgeStatus,
    /// The pose graph's line process (1 = fully trusted), for edges that entered the graph.
    pub line_process: Option<f64>,
    /// How far the final poses move this edge's correspondences from its own pose (RMS).
    pub rms_displacement: Option<f64>,
    /// A kept edge no cycle of kept edges checks: the scans beyond it hang on this one
    /// registration alone, so a wrong pose there cannot be voted out.
    pub bridge: bool,
    /// Where the edge's pose comes from.
    pub origin: EdgeOrigin,
    pub time_s: f64,
    /// The 6×6 information of a verified registration (and its correspondence distance): what
    /// puts the edge in the pose graph. `None` for failed ones.
    #[serde(skip)]
    pub information: Option<(nalgebra::Matrix6<f64>, f64)>,
}

impl ReconstructionEdge {
    /// Its status in words, as the CLI's table and the map page say it.
    pub fn status_text(&self) -> String {
        match &self.status {
            EdgeStatus::Kept if self.bridge => "kept (a bridge: no loop checks it)".to_string(),
            EdgeStatus::Kept => "kept".to_string(),
            EdgeStatus::Rejected => "rejected by the pose graph".to_string(),
            EdgeStatus::Failed(why) => format!("failed: {why}"),
            EdgeStatus::Outvoted(why) => format!("outvoted: {why}"),
        }
    }
}

#[derive(Debug, Clone, Default, PartialEq, serde::Serialize)]
pub struct ReconstructionTimings {
    pub candidates: f64,
    pub registration: f64,
    pub optimisation: f64,
    /// The scan-to-map stage, its graph solves included.
    pub scan_to_map: f64,
    pub total: f64,
}

#[derive(Debug, Clone, PartialEq)]
pub struct Reconstruction {
    /// Each scan's pose in the map (the anchor's frame); `None` where nothing links the scan.
    pub poses: Vec<Option<Rigid>>,
    pub edges: Vec<ReconstructionEdge>,
    /// The scans without a pose.
    pub unlinked: Vec<usize>,
    /// The scan whose frame is the map's.
    pub anchor: usize,
    /// The graph's correspondence distance (the clouds' units).
    pub max_correspondence_distance: f64,
    /// What the scan-to-map stage tried, scan by scan.
    pub map_attempts: Vec<MapAttempt>,
    pub timings: ReconstructionTimings,
}

impl Reconstruction {
    /// Every placed scan in the map frame, voxelized at `voxel` (one point per occupied voxel),
    /// with the index of the scan each point came from.
    pub fn merge(&self, clouds: &[Vec<[f32; 3]>], voxel: f64) -> (Vec<[f32; 3]>, Vec<u32>) {
        let mut points = Vec::new();
        let mut labels = Vec::new();
        for (k, (c, p)) in clouds.iter().zip(&self.poses).enumerate() {
            if let Some(p) = p {
                let moved = p.apply_all(c);
                let kept = if voxel > 0.0 { grid_subsample(&moved, voxel as f32, VoxelOrder::Sorted) } else { moved };
                labels.extend(std::iter::repeat_n(k as u32, kept.len()));
                points.extend(kept);
            }
        }
        if voxel <= 0.0 {
            return (points, labels);
        }
        // one point per voxel over all scans: the first scan's point wins a shared voxel
        let mut seen = std::collections::HashSet::new();
        let mut out = (Vec::new(), Vec::new());
        for (p, l) in points.into_iter().zip(labels) {
            let key = [0, 1, 2].map(|i| (p[i] as f64 / voxel).floor() as i64);
            if seen.insert(key) {
                out.0.push(p);
                out.1.push(l);
            }
        }
        out
    }
}

/// The pairs (target, source) to register: all of them for up to [`ALL_PAIRS_UP_TO`] scans,
/// else each scan's `window` successors and its `loop_candidates` most alike by descriptor.
pub fn candidate_pairs(clouds: &[Vec<[f32; 3]>], options: &ReconstructOptions) -> Vec<(usize, usize)> {
    let n = clouds.len();
    if n <= ALL_PAIRS_UP_TO {
        return (0..n).flat_map(|t| (t + 1..n).map(move |s| (t, s))).collect();
    }
    let mut pairs: std::collections::BTreeSet<(usize, usize)> = std::collections::BTreeSet::new();
    for t in 0..n {
        for s in t + 1..(t + 1 + options.window).min(n) {
            pairs.insert((t, s));
        }
    }
    let d: Vec<Option<[f64; 33]>> = clouds.iter().map(|c| descriptor(c)).collect();
    for t in 0..n {
        let Some(dt) = d[t] else { continue };
        let mut others: Vec<(f64, usize)> = (0..n)
            .filter(|&s| s.abs_diff(t) > options.window)
            .filter_map(|s| d[s].map(|ds| (dt.iter().zip(&ds).map(|(a, b)| a * b).sum::<f64>(), s)))
            .collect();
        others.sort_by(|a, b| b.0.total_cmp(&a.0).then(a.1.cmp(&b.1)));
        for &(_, s) in others.iter().take(options.loop_candidates) {
            pairs.insert((t.min(s), t.max(s)));
        }
    }
    pairs.into_iter().collect()
}

/// A rotation-invariant global descriptor: the unit-length mean FPFH at 2,000 points.
fn descriptor(cloud: &[[f32; 3]]) -> Option<[f64; 33]> {
    let v = voxel_for_points(cloud, cloud, 2000)?;
    let pts = grid_subsample(cloud, v as f32, VoxelOrder::Sorted);
    let normals = estimate_normals(&pts, &HybridSearch::new(2.0 * v, 30), Orientation::TowardsCentroid);
    let f = compute_fpfh(&pts, &normals, &HybridSearch::new(5.0 * v, 100));
    let mut d = [0f64; 33];
    for (feat, n) in f.iter().zip(&normals) {
        if has_normal(n) {
            for (a, b) in d.iter_mut().zip(feat.iter()) {
                *a += *b as f64;
            }
        }
    }
    let norm = d.iter().map(|x| x * x).sum::<f64>().sqrt();
    (norm > 0.0).then(|| d.map(|x| x / norm))
}

/// The information of a verified edge `src → tgt` at `pose` and its correspondence distance, at
/// `voxel` (the verification's resolution).
fn information_at(src: &[[f32; 3]], tgt: &[[f32; 3]], pose: &Rigid, voxel: f64) -> (nalgebra::Matrix6<f64>, f64) {
    let dist = CORRESPONDENCE_VOXELS * voxel;
    (edge_information(src, tgt, pose, voxel, dist), dist)
}

/// The information matrix of `src → tgt` at `pose`: the source points (at `voxel`) with a target
/// point within `dist` after the pose, and how many there are.
fn edge_information(src: &[[f32; 3]], tgt: &[[f32; 3]], pose: &Rigid, voxel: f64, dist: f64) -> nalgebra::Matrix6<f64> {
    let s = grid_subsample(src, voxel as f32, VoxelOrder::Sorted);
    let t = grid_subsample(tgt, voxel as f32, VoxelOrder::Sorted);
    let index = CloudIndex::new(&t);
    let d2 = (dist * dist) as f32;
    let matched: Vec<[f32; 3]> =
        s.into_iter().filter(|p| index.nearest(&pose.apply(p)).is_some_and(|(_, dd)| dd <= d2)).collect();
    information_matrix(&matched)
}

/// Registers every candidate pair of `clouds` with `registrar` and optimises the pose graph;
/// `progress(done, total)` after each pair. The [`stages`] in one process: plan → edges on
/// rayon's pool → solve.
pub fn reconstruct(
    registrar: &Registrar,
    clouds: &[Vec<[f32; 3]>],
    options: &ReconstructOptions,
    progress: impl FnMut(usize, usize) + Send,
) -> Result<Reconstruction> {
    let t_all = Instant::now();
    let clock = Instant::now();
    let pairs = stages::plan(clouds, options)?;
    let candidates = clock.elapsed().as_secs_f64();
    let clock = Instant::now();
    let fine = FineScans::new(clouds);
    let edges = stages::register_pairs_parallel(registrar, &fine, &pairs, progress)?;
    let registration = clock.elapsed().as_secs_f64();
    let mut rec = stages::solve_with(&fine, registrar.options(), options, edges)?;
    rec.timings.candidates = candidates;
    rec.timings.registration = registration;
    rec.timings.total = t_all.elapsed().as_secs_f64();
    Ok(rec)
}

/// The pose graph over the edges with an information matrix (verified registrations), `anchor`
/// the map frame: each such edge comes back kept or rejected, the others as they were.
pub fn solve(n: usize, anchor: usize, mut edges: Vec<ReconstructionEdge>) -> Result<Reconstruction> {
    let t_all = Instant::now();
    if anchor >= n {
        return Err(Error::InvalidInput(format!("anchor scan {anchor} of {n}: expected an existing scan")));
    }
    let graph: Vec<(usize, Edge)> = edges
        .iter()
        .enumerate()
        .filter_map(|(i, e)| {
            e.information.map(|(information, _)| {
                let g = Edge {
                    target: e.target,
                    source: e.source,
                    transform: e.transform,
                    information,
                    confidence: e.confidence,
                };
                (i, g)
            })
        })
        .collect();
    let mut distances: Vec<f64> = edges.iter().filter_map(|e| e.information.map(|(_, d)| d)).collect();
    distances.sort_by(f64::total_cmp);
    let dist = distances.get(distances.len() / 2).copied().unwrap_or(0.0);
    let mut timings = ReconstructionTimings::default();
    let mut poses: Vec<Option<Rigid>> = vec![None; n];
    poses[anchor] = Some(Rigid::identity());
    if !graph.is_empty() {
        let clock = Instant::now();
        let list: Vec<Edge> = graph.iter().map(|(_, e)| e.clone()).collect();
        let sol = optimize(n, anchor, &list, &GraphConfig::new(dist))
            .map_err(|e| Error::InvalidInput(format!("pose graph: {e}")))?;
        timings.optimisation = clock.elapsed().as_secs_f64();
        for ((i, _), o) in graph.iter().zip(&sol.edges) {
            let e = &mut edges[*i];
            e.line_process = Some(o.line_process);
            e.rms_displacement = o.rms_displacement.is_finite().then_some(o.rms_displacement);
            e.status = if o.kept { EdgeStatus::Kept } else { EdgeStatus::Rejected };
        }
        poses = sol.poses;
    }
    mark_bridges(n, &mut edges);
    let unlinked = (0..n).filter(|&k| poses[k].is_none()).collect();
    timings.total = t_all.elapsed().as_secs_f64();
    Ok(Reconstruction {
        poses,
        edges,
        unlinked,
        anchor,
        max_correspondence_distance: dist,
        map_attempts: Vec::new(),
        timings,
    })
}

/// Sets [`ReconstructionEdge::bridge`] on each kept edge whose scans no other kept edges join.
fn mark_bridges(n: usize, edges: &mut [ReconstructionEdge]) {
    for e in edges.iter_mut() {
        e.bridge = false;
    }
    let kept: Vec<usize> = (0..edges.len()).filter(|&i| edges[i].status == EdgeStatus::Kept).collect();
    for &i in &kept {
        let mut sets = Components::new(n);
        for &j in kept.iter().filter(|&&j| j != i) {
            sets.union(edges[j].target, edges[j].source);
        }
        edges[i].bridge = sets.find(edges[i].target) != sets.find(edges[i].source);
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Above 30 scans: the successors in order, plus loop candidates, each pair once.
    #[test]
    fn large_sets_pair_neighbours_and_loop_candidates() {
        let mut s = 1u64;
        let mut r = || {
            s = s.wrapping_mul(6364136223846793005).wrapping_add(1442695040888963407);
            ((s >> 40) as f32) / (1u64 << 24) as f32
        };
        // 36 scans of a corner (two planes and a box), alternately shaped
        let clouds: Vec<Vec<[f32; 3]>> = (0..36)
            .map(|k| {
                (0..600)
                    .map(|i| {
                        let (a, b) = (r(), r());
                        match (i + k % 2) % 3 {
                            0 => [a, b, 0.0],
                            1 => [a, 0.0, b],
                            _ => [0.3 + 0.2 * a, 0.3 + 0.2 * b, 0.25],
                        }
                    })
                    .collect()
            })
            .collect();
        let o = ReconstructOptions::default();
        let pairs = candidate_pairs(&clouds, &o);
        for t in 0..35 {
            assert!(pairs.contains(&(t, t + 1)), "({t}, {})", t + 1);
        }
        let mut unique = pairs.clone();
        unique.dedup();
        assert_eq!(unique.len(), pairs.len());
        assert!(pairs.iter().all(|&(t, s)| t < s && s < 36));
        let loops = pairs.iter().filter(|&&(t, s)| s - t > o.window).count();
        assert!(
            loops > 0 && pairs.len() <= 36 * (o.window + o.loop_candidates),
            "{} pairs, {loops} loops",
            pairs.len()
        );
        // small sets: every pair
        assert_eq!(candidate_pairs(&clouds[..5], &o).len(), 10);
    }
}
