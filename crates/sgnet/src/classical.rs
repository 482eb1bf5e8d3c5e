//! The classical path of `--method fpfh` (issue 18 §2–3, issue 28 §1): FPFH + SC²-PCR
//! (`sgnet_reg::global`) on the caller's clouds at the verification voxel, as a
//! [`RegistrationResult`] whose correspondences are all the mutual FPFH matches, SC²'s inliers
//! scored 1 and the rest 0; and, where that pose does not verify, the wider search
//! (`sgnet_reg::search`) on the same descriptors, every hypothesis judged by the shared
//! verification ([`judge`]).

use crate::options::{Method, Normals, Search};
use crate::result::{RegistrationResult, Status};
use crate::verify::{Verification, Verifier};
use crate::{Result, Timings};
use sgnet_geom::Rigid;
use sgnet_reg::{register_described, search_hypotheses, Described, Generator, GlobalConfig, Hypothesis, SearchConfig};
use std::time::Instant;

/// Both clouds described once (voxel grid, normals, FPFH) for the standard and the wider search.
pub(crate) struct Classical {
    cfg: GlobalConfig,
    src: Described,
    tgt: Described,
    describe_s: f64,
}

/// Hypotheses polished and verified per search: the best by their raw verification.
const POLISHED: usize = 6;
/// SC²'s next-best poses kept beside its best, as rivals to the kept pose ([`Verifier::rival`]).
const ALTERNATIVES: usize = 7;

impl Classical {
    /// Describes `src` and `tgt` (the caller's units) at `voxel`.
    pub(crate) fn new(src: &[[f32; 3]], tgt: &[[f32; 3]], voxel: f64, normals: Normals) -> Result<Self> {
        let t = Instant::now();
        let cfg = GlobalConfig {
            orientation: normals.orientation(),
            alternatives: ALTERNATIVES,
            ..GlobalConfig::at_voxel(voxel)
        };
        let s = Described::new(src, &cfg, "source")?;
        let g = Described::new(tgt, &cfg, "target")?;
        Ok(Classical { cfg, src: s, tgt: g, describe_s: t.elapsed().as_secs_f64() })
    }

    /// FPFH + SC² on the mutual matches, and SC²'s next-best distinct poses.
    pub(crate) fn register(&self) -> Result<(RegistrationResult, Vec<Rigid>)> {
        let t = Instant::now();
        let r = register_described(&self.src, &self.tgt, &self.cfg)?;
        let inliers = r.estimate.inliers.len();
        let n = r.estimate.num_correspondences;
        // every mutual FPFH match, as the network reports all its dense correspondences (so IR and
        // FMR keep their usual meaning); the score marks SC²'s inliers
        let mut corr_scores = vec![0.0f32; r.src_corr_points.len()];
        for &i in &r.estimate.inliers {
            corr_scores[i as usize] = 1.0;
        }
        let elapsed = self.describe_s + t.elapsed().as_secs_f64();
        let alternatives = r.alternatives.iter().map(|e| e.transform).collect();
        let result = RegistrationResult {
            transform: r.estimate.transform,
            confidence: 0.0,
            verification: Verification::default(),
            method: Method::Fpfh,
            candidates: Vec::new(),
            skipped: Vec::new(),
            inlier_ratio: inliers as f64 / n.max(1) as f64,
            status: Status::Ok,
            corr_scores,
            src_corr_points: r.src_corr_points,
            tgt_corr_points: r.tgt_corr_points,
            num_superpoint_correspondences: 0,
            scale: 1.0,
            input_points: r.points,
            superpoints: (0, 0),
            refinement: None,
            refinement_skipped: None,
            search: None,
            timings: Timings { fpfh: elapsed, total: elapsed, ..Default::default() },
        };
        Ok((result, alternatives))
    }

    /// The wider search's hypotheses (none when `search` names no generator).
    pub(crate) fn hypotheses(&self, search: Search) -> Result<Vec<Hypothesis>> {
        let generators: Vec<Generator> = search.generators();
        if generators.is_empty() {
            return Ok(Vec::new());
        }
        let cfg = SearchConfig { generators, ..Default::default() };
        Ok(search_hypotheses(&self.src, &self.tgt, &self.cfg, &cfg)?)
    }
}

/// The hypotheses the shared verification scores best: all verified as proposed, the
/// [`POLISHED`] best of those polished ([`Verifier::polish`]) and verified again, in that order.
pub(crate) fn judge(verifier: &Verifier, hyps: &[Hypothesis]) -> Vec<(Rigid, Verification, Generator)> {
    let mut raw: Vec<(usize, f64)> =
        hyps.iter().enumerate().map(|(i, h)| (i, verifier.verify(&h.transform).confidence)).collect();
    raw.sort_by(|a, b| b.1.total_cmp(&a.1).then(a.0.cmp(&b.0)));
    raw.truncate(POLISHED);
    raw.into_iter()
        .map(|(i, _)| {
            let (t, v) = verifier.polish(&hyps[i].transform);
            (t, v, hyps[i].generator)
        })
        .collect()
}
