//! The page of one registration (issue 30 §2): target and source in two fixed colours, the
//! source at the identity (*before*), the estimated pose (*after*) and the ground truth
//! (*truth*, when known); the correspondences the pose rests on (the estimator's inliers) and a
//! dimmed sample of the rest; the panel with every candidate's score.

use super::{esc, matrix_table, CloudLayer, LineLayer, Page};
use crate::{Method, Registrar, RegistrationResult, Result, Rigid};
use std::fmt::Write as _;

/// Colours shared with the PNG pictures of `sgnet demo`.
pub const TARGET_RGB: [u8; 3] = [240, 160, 30];
pub const SOURCE_RGB: [u8; 3] = [40, 110, 230];
pub const INLIER_RGB: [u8; 3] = [20, 170, 60];
pub const OTHER_RGB: [u8; 3] = [120, 120, 120];
/// The dimmed sample of the correspondences the pose does not rest on.
pub const MAX_OTHER_LINES: usize = 500;
/// Inlier lines drawn at most (an even sample beyond).
pub const MAX_INLIER_LINES: usize = 3000;

/// Which correspondences the kept pose rests on: for FPFH + SC² its inliers (score 1), for the
/// network the estimator's (LGR's, or SC²'s at the same radius): within `radius` (the clouds'
/// units) of their target point under the estimator's pose, before any ICP.
pub fn estimator_inliers(r: &RegistrationResult, radius: f64) -> Vec<bool> {
    if r.method == Method::Fpfh {
        return r.corr_scores.iter().map(|&s| s >= 0.5).collect();
    }
    let pose = r.candidates.iter().find(|c| c.method == r.method).map_or(&r.transform, |c| &c.transform);
    r.src_corr_points.iter().zip(&r.tgt_corr_points).map(|(s, t)| dist(&pose.apply(s), t) < radius).collect()
}

fn dist(a: &[f32; 3], b: &[f32; 3]) -> f64 {
    (0..3).map(|d| ((a[d] - b[d]) as f64).powi(2)).sum::<f64>().sqrt()
}

/// The estimator's inlier radius in the clouds' units: LGR's acceptance radius (SC² on the
/// network's matches uses the same) at the clouds' scale, or SC²'s threshold on the FPFH matches
/// (in voxels of the classical path, the verification's voxel).
pub fn inlier_radius(reg: &Registrar, r: &RegistrationResult) -> f64 {
    if r.method == Method::Fpfh {
        let voxel = r.verification.overlap.tau / crate::verify::OVERLAP_TAU;
        sgnet_reg::GlobalConfig::at_voxel(voxel).inlier_threshold * voxel
    } else {
        reg.config().fine_matching.acceptance_radius / r.scale
    }
}

/// Every `len / n`-th index (all when there are fewer).
pub fn even_sample(idx: &[usize], n: usize) -> Vec<usize> {
    let step = idx.len().div_ceil(n.max(1)).max(1);
    idx.iter().step_by(step).copied().collect()
}

/// One registration and what is known about it.
pub struct RegistrationView<'a> {
    pub title: String,
    pub source: &'a [[f32; 3]],
    pub target: &'a [[f32; 3]],
    pub result: &'a RegistrationResult,
    /// The estimator's inlier radius in the clouds' units (see [`estimator_inliers`]).
    pub inlier_radius: f64,
    /// Below this confidence a candidate fails.
    pub min_confidence: f64,
    pub truth: Option<Rigid>,
    /// More rows of the panel (name, text).
    pub notes: Vec<(String, String)>,
}

impl<'a> RegistrationView<'a> {
    /// The view of `result`, which `reg` registered from `source` onto `target`.
    pub fn new(
        reg: &Registrar,
        source: &'a [[f32; 3]],
        target: &'a [[f32; 3]],
        result: &'a RegistrationResult,
    ) -> Self {
        RegistrationView {
            title: "registration".into(),
            source,
            target,
            result,
            inlier_radius: inlier_radius(reg, result),
            min_confidence: reg.options().min_confidence,
            truth: None,
            notes: Vec::new(),
        }
    }

    /// The page, at most `budget` points.
    pub fn page(&self, budget: usize) -> Result<Page<'a>> {
        let r = self.result;
        let mut states = vec!["before".to_string(), "after".to_string()];
        let mut source_poses = vec![Rigid::identity(), r.transform];
        if let Some(t) = &self.truth {
            states.push("truth".into());
            source_poses.push(*t);
        }
        let mut page = Page::new("registration", self.title.clone(), budget);
        page.states = states;
        page.state = 1;
        page.clouds.push(CloudLayer {
            name: "target".into(),
            colour: TARGET_RGB,
            points: self.target,
            poses: vec![Rigid::identity()],
        });
        page.clouds.push(CloudLayer {
            name: "source".into(),
            colour: SOURCE_RGB,
            points: self.source,
            poses: source_poses,
        });
        let mask = estimator_inliers(r, self.inlier_radius);
        let (ins, outs): (Vec<usize>, Vec<usize>) = (0..mask.len()).partition(|&i| mask[i]);
        // an even sample of `all`, named with how many of how many it draws
        let layer = |what: &str, all: &[usize], max: usize, colour, opacity| {
            let shown = even_sample(all, max);
            let count = if shown.len() == all.len() {
                format!("{}", all.len())
            } else {
                format!("{} of {}", shown.len(), all.len())
            };
            LineLayer {
                name: format!("{what} ({count})"),
                colour,
                opacity,
                dashed: false,
                visible: true,
                ends: shown.iter().map(|&i| (r.tgt_corr_points[i], r.src_corr_points[i])).collect(),
                moves: [Some(0), Some(1)],
            }
        };
        page.lines.push(layer("inliers: what the pose rests on", &ins, MAX_INLIER_LINES, INLIER_RGB, 0.9));
        page.lines.push(layer("other matches", &outs, MAX_OTHER_LINES, OTHER_RGB, 0.3));
        page.panel = self.panel(ins.len());
        Ok(page)
    }

    fn panel(&self, inliers: usize) -> String {
        let r = self.result;
        let mut s = String::new();
        let status = match r.status.reason() {
            None => "<span class=\"ok\">ok</span>".to_string(),
            Some(why) => format!("<span class=\"failed\">failed</span>: {}", esc(why)),
        };
        let _ = write!(
            s,
            "<h2>result</h2><table><tr><th>status</th><td>{status}</td></tr>\
             <tr><th>method kept</th><td>{}</td></tr><tr><th>confidence</th><td>{:.3}</td></tr>",
            r.method, r.confidence
        );
        if let Some(t) = &self.truth {
            let (rre, rte) = (sgnet_eval::rre_deg(&r.transform, t), sgnet_eval::rte_m(&r.transform, t));
            let _ = write!(s, "<tr><th>RRE</th><td>{rre:.3}°</td></tr><tr><th>RTE</th><td>{rte:.4}</td></tr>");
        }
        let _ = write!(
            s,
            "<tr><th>time</th><td>{:.2} s</td></tr><tr><th>correspondences</th><td>{} ({inliers} inliers of the \
             estimator)</td></tr><tr><th>points</th><td>source {}, target {}</td></tr>",
            r.timings.total,
            r.src_corr_points.len(),
            self.source.len(),
            self.target.len()
        );
        for (k, v) in &self.notes {
            let _ = write!(s, "<tr><th>{}</th><td>{}</td></tr>", esc(k), esc(v));
        }
        s.push_str(
            "</table><h2>candidates</h2><table><tr><th>method</th><th>confidence</th><th>status</th><th>time</th></tr>",
        );
        for c in &r.candidates {
            let conf = c.verification.confidence;
            let st = if conf >= self.min_confidence {
                "<span class=\"ok\">ok</span>".to_string()
            } else {
                format!("<span class=\"failed\">failed</span>: confidence below {:.2}", self.min_confidence)
            };
            let kept = if c.method == r.method { " (kept)" } else { "" };
            let _ = write!(
                s,
                "<tr><td>{}{kept}</td><td>{conf:.3}</td><td>{st}</td><td>{:.2} s</td></tr>",
                c.method, c.time_s
            );
        }
        for (m, why) in &r.skipped {
            let _ =
                write!(s, "<tr><td>{m}</td><td>–</td><td class=\"dim\">did not run: {}</td><td></td></tr>", esc(why));
        }
        s.push_str("</table><h2>transform (source → target)</h2>");
        s.push_str(&matrix_table(&r.transform));
        s
    }
}
