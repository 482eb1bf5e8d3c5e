//! Reconstruction as three stages with serialisable edges (issue 29), so that any executor — rayon
//! here, a Dask cluster from Python — can run the middle one:
//!
//! 1. [`plan`]: the candidate pairs (every pair up to [`super::ALL_PAIRS_UP_TO`] scans, else the
//!    window and the loop candidates of [`super::candidate_pairs`]);
//! 2. [`edge`]: one pair registered, verified, polished by the fine ICP and given its 6×6
//!    information (Choi, Zhou & Koltun, CVPR 2015, §4) — a pure function of the two clouds and the
//!    registrar's settings, returning a [`PairEdge`] that serde writes and reads back exactly;
//! 3. [`solve`]: the robust pose graph and its pruning, the re-verification at graph poses, and the
//!    scan-to-map and rival checks ([`super::scan_to_map`]) — on all the clouds at once.
//!
//! [`super::reconstruct`] is plan → edges on rayon → solve in one process.

use super::{
    candidate_pairs, scan_to_map, EdgeOrigin, EdgeStatus, FineScans, ReconstructOptions, Reconstruction,
    ReconstructionEdge,
};
use crate::registrar::{Method, Options, Refine, Registrar, Status};
use crate::verify::Verifier;
use crate::{Error, Result};
use rayon::prelude::*;
use sgnet_geom::Rigid;
use std::sync::Mutex;
use std::time::Instant;

/// One registered candidate pair as it leaves the edge stage: what [`solve`] needs of it.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct PairEdge {
    pub target: usize,
    pub source: usize,
    /// Source → target as registered (and polished, when verified).
    #[serde(with = "crate::serial::rigid_rows")]
    pub transform: Rigid,
    pub confidence: f64,
    pub method: Method,
    /// Why the registration did not verify (or could not run); `None` for a verified pose.
    pub failure: Option<String>,
    pub time_s: f64,
    /// The 6×6 information of a verified pose (rows) and its correspondence distance.
    pub information: Option<([[f64; 6]; 6], f64)>,
}

impl PairEdge {
    /// The edge as the solve stage takes it: kept (to be judged by the graph) or failed.
    pub fn into_edge(self) -> ReconstructionEdge {
        ReconstructionEdge {
            target: self.target,
            source: self.source,
            transform: self.transform,
            confidence: self.confidence,
            method: self.method,
            status: self.failure.map_or(EdgeStatus::Kept, EdgeStatus::Failed),
            line_process: None,
            rms_displacement: None,
            bridge: false,
            origin: EdgeOrigin::Registered,
            time_s: self.time_s,
            information: self.information.map(|(m, d)| (crate::serial::matrix6_from_rows(&m), d)),
        }
    }
}

/// The candidate pairs (target, source) of `clouds` under `options`.
pub fn plan(clouds: &[Vec<[f32; 3]>], options: &ReconstructOptions) -> Result<Vec<(usize, usize)>> {
    plan_checks(clouds.len(), options)?;
    Ok(candidate_pairs(clouds, options))
}

/// Registers the pair (`pair.0` = target, `pair.1` = source) of the two clouds given: the edge
/// stage as a pure function, for an executor that holds only these two scans.
pub fn edge(registrar: &Registrar, target: &[[f32; 3]], source: &[[f32; 3]], pair: (usize, usize)) -> Result<PairEdge> {
    if pair.0 == pair.1 {
        return Err(Error::InvalidInput(format!("pair ({}, {}): a scan with itself", pair.0, pair.1)));
    }
    let clouds = [target.to_vec(), source.to_vec()];
    let mut e = register_edge(&*edge_registrar(registrar)?, &FineScans::new(&clouds), 0, 1)?;
    (e.target, e.source) = pair;
    Ok(e)
}

/// `registrar` as the edges use it: without a refinement of its own (`--refine`), since each
/// verified edge gets the fine ICP of [`FineScans::polish`] and its information at that pose; so
/// an edge is the same from the CLI, `eval --reconstruct` and Python whatever the caller's setting.
fn edge_registrar(registrar: &Registrar) -> Result<std::borrow::Cow<'_, Registrar>> {
    if registrar.options().refine == Refine::None {
        return Ok(std::borrow::Cow::Borrowed(registrar));
    }
    let mut r = registrar.clone();
    r.set_options(Options { refine: Refine::None, ..*registrar.options() })?;
    Ok(std::borrow::Cow::Owned(r))
}

/// Registers the pair (t, s) of `fine`'s clouds; a verified pose is polished and gets its
/// information matrix. A registration the method refuses is a failed edge, not an error.
fn register_edge(registrar: &Registrar, fine: &FineScans, t: usize, s: usize) -> Result<PairEdge> {
    let clouds = fine.clouds();
    let polish = registrar.options().method != Method::Auto;
    let c = Instant::now();
    let mut information = None;
    let (failure, transform, confidence, method) = match registrar.register(&clouds[s], &clouds[t]) {
        Ok(r) => {
            let (mut transform, mut confidence) = (r.transform, r.confidence);
            let failure = match r.status {
                Status::Ok => None,
                Status::Failed(why) => Some(why),
            };
            if failure.is_none() {
                // every verified pair ICP-refined before the graph (Choi et al.'s pipeline):
                // a raw SC² pose a degree or two off its optimum would read as a disagreement;
                // `auto` has already polished its kept pose with the same verifier
                if let Some(v) = polish.then(|| Verifier::new(&clouds[s], &clouds[t])).flatten() {
                    let (pose, ver) = v.polish(&transform);
                    if ver.confidence > confidence {
                        (transform, confidence) = (pose, ver.confidence);
                    }
                }
                let (pose, (info, dist)) = fine.finish(s, t, &transform);
                (transform, information) = (pose, Some((crate::serial::matrix6_rows(&info), dist)));
            }
            (failure, transform, confidence, r.method)
        }
        Err(e @ (Error::InvalidInput(_) | Error::Classical(_) | Error::Pipeline(_) | Error::Pyramid(_))) => {
            (Some(e.to_string()), Rigid::identity(), 0.0, registrar.options().method)
        }
        Err(e) => return Err(e),
    };
    Ok(PairEdge {
        target: t,
        source: s,
        transform,
        confidence,
        method,
        failure,
        time_s: c.elapsed().as_secs_f64(),
        information,
    })
}

fn check_pairs(n: usize, pairs: &[(usize, usize)]) -> Result<()> {
    match pairs.iter().find(|&&(t, s)| t >= n || s >= n || t == s) {
        Some((t, s)) => Err(Error::InvalidInput(format!("pair ({t}, {s}) of {n} scans"))),
        None => Ok(()),
    }
}

/// Registers each pair (target, source) of `clouds` one after another; a verified pose is refined
/// by `fine` (made of the same clouds) and gets its information matrix.
pub fn register_pairs(
    registrar: &Registrar,
    clouds: &[Vec<[f32; 3]>],
    fine: &FineScans,
    pairs: &[(usize, usize)],
    mut progress: impl FnMut(usize, usize),
) -> Result<Vec<ReconstructionEdge>> {
    check_pairs(clouds.len(), pairs)?;
    let registrar = &*edge_registrar(registrar)?;
    let mut edges = Vec::with_capacity(pairs.len());
    for (done, &(t, s)) in pairs.iter().enumerate() {
        edges.push(register_edge(registrar, fine, t, s)?.into_edge());
        progress(done + 1, pairs.len());
    }
    Ok(edges)
}

/// [`register_pairs`] with the pairs on rayon's pool (each edge depends on its two scans alone,
/// so the order they finish in changes nothing); `progress(done, total)` as each one ends.
pub fn register_pairs_parallel(
    registrar: &Registrar,
    fine: &FineScans,
    pairs: &[(usize, usize)],
    progress: impl FnMut(usize, usize) + Send,
) -> Result<Vec<PairEdge>> {
    check_pairs(fine.clouds().len(), pairs)?;
    let registrar = &*edge_registrar(registrar)?;
    // the count and the call under one lock, so that `done` only grows
    let progress = Mutex::new((0, progress));
    pairs
        .par_iter()
        .map(|&(t, s)| {
            let e = register_edge(registrar, fine, t, s)?;
            if let Ok(mut p) = progress.lock() {
                p.0 += 1;
                let done = p.0;
                (p.1)(done, pairs.len());
            }
            Ok(e)
        })
        .collect()
}

/// The solve stage on the edges of [`edge`] (any order): the pose graph over `clouds`, then, with
/// `options.scan_to_map`, the retries at graph poses and the scan-to-map and rival checks under
/// the registrar's `settings` (its confidence bar and normals).
pub fn solve(
    settings: &Options,
    clouds: &[Vec<[f32; 3]>],
    options: &ReconstructOptions,
    edges: Vec<PairEdge>,
) -> Result<Reconstruction> {
    let n = clouds.len();
    plan_checks(n, options)?;
    check_pairs(n, &edges.iter().map(|e| (e.target, e.source)).collect::<Vec<_>>())?;
    solve_with(&FineScans::new(clouds), settings, options, edges)
}

fn plan_checks(n: usize, options: &ReconstructOptions) -> Result<()> {
    if n < 2 {
        return Err(Error::InvalidInput(format!("{n} scan(s): a reconstruction needs at least two")));
    }
    if options.anchor >= n {
        return Err(Error::InvalidInput(format!("anchor scan {} of {n}: expected an existing scan", options.anchor)));
    }
    Ok(())
}

/// [`solve`] with the fine scans the edges were polished on (shared in one process).
pub(super) fn solve_with(
    fine: &FineScans,
    settings: &Options,
    options: &ReconstructOptions,
    edges: Vec<PairEdge>,
) -> Result<Reconstruction> {
    let edges: Vec<ReconstructionEdge> = edges.into_iter().map(PairEdge::into_edge).collect();
    let mut rec = super::solve(fine.clouds().len(), options.anchor, edges)?;
    if options.scan_to_map {
        rec = scan_to_map::retry_at_graph_poses(fine, rec, settings.min_confidence)?;
        let (refined, attempts) = scan_to_map::refine(fine, rec, settings.min_confidence, settings.normals)?;
        rec = refined;
        rec.map_attempts = attempts;
    }
    Ok(rec)
}
