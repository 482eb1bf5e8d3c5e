//! MAC, registration with maximal cliques (Zhang et al., CVPR 2023), as a hypothesis generator.
//! Two correspondences are compatible when they keep their length: the first-order graph weighs
//! an edge 1 − Δd²/τ² and keeps it only above `compatibility` (0.99 in the authors' code, i.e.
//! Δd < 0.1 τ); the second-order graph weighs it by the first-order weights of the common
//! neighbours, SOG = FOG ⊙ (FOG·FOG), so an edge with none is dropped (§3.1). Every maximal clique
//! of three or more is enumerated (Bron–Kerbosch with Tomita's pivot, in the degeneracy order of
//! Eppstein, Löffler & Strash, on bit rows of each vertex's neighbourhood), and node-guided
//! selection keeps, per correspondence, the clique of highest total edge weight that holds it
//! (§3.2). Each kept clique is solved by Kabsch (instance-equal) and scored over all
//! correspondences by Σ (τ − r)/τ for r < τ (MAE, §3.3); the best distinct poses are refined by
//! reweighted least squares on their inliers, weights 1/(1 + (r/τ)²) (the authors' post-refinement).

mod cliques;

use crate::{Estimate, EstimateError, Estimator};
use cliques::{node_guided, Graph};
use nalgebra::Vector3;
use rayon::prelude::*;
use sgnet_geom::{point_f64 as v3, weighted_procrustes, Rigid};

#[derive(Debug, Clone, PartialEq)]
pub struct MacConfig {
    /// τ: the compatibility scale and the inlier distance (the clouds' units).
    pub inlier_threshold: f64,
    /// First-order edges kept where 1 − Δd²/τ² is at least this.
    pub compatibility: f64,
    /// The highest-weighted correspondences kept when there are more (the graph is quadratic).
    pub max_correspondences: usize,
    /// Most first-order edges per correspondence: its strongest, kept where both ends agree.
    pub max_degree: usize,
    /// Most maximal cliques enumerated from one vertex of the degeneracy order (a bound on a
    /// dense neighbourhood's exponential count; the selection sees every vertex's first ones).
    pub max_cliques_per_vertex: usize,
    /// Reweighted least-squares passes on a kept pose's inliers.
    pub refine_iterations: usize,
    /// Poses closer than these to a better one count as the same hypothesis (degrees, × τ).
    pub distinct_deg: f64,
    pub distinct_tau: f64,
}

impl Default for MacConfig {
    fn default() -> Self {
        MacConfig {
            inlier_threshold: 0.1,
            compatibility: 0.99,
            max_correspondences: 5000,
            max_degree: 256,
            max_cliques_per_vertex: 4096,
            refine_iterations: 20,
            distinct_deg: 5.0,
            distinct_tau: 2.0,
        }
    }
}

/// The MAC estimator (see the module documentation).
#[derive(Debug, Clone, Default)]
pub struct Mac {
    pub config: MacConfig,
}

impl Mac {
    pub fn new(config: MacConfig) -> Self {
        Mac { config }
    }
}

impl Estimator for Mac {
    fn estimate(&self, src: &[[f32; 3]], tgt: &[[f32; 3]], weights: Option<&[f32]>) -> Result<Estimate, EstimateError> {
        crate::first_hypothesis(self.hypotheses(src, tgt, weights, 1), src.len())
    }

    /// The kept cliques' poses by MAE score, the best `max` that differ from every better one by
    /// `distinct_deg` or `distinct_tau`·τ, each refined.
    fn hypotheses(
        &self,
        src: &[[f32; 3]],
        tgt: &[[f32; 3]],
        weights: Option<&[f32]>,
        max: usize,
    ) -> Result<Vec<Estimate>, EstimateError> {
        let cfg = &self.config;
        let tau = cfg.inlier_threshold;
        if !(cfg.compatibility > 0.0 && cfg.compatibility < 1.0) {
            return Err(EstimateError::Config(format!("compatibility {}: expected (0, 1)", cfg.compatibility)));
        }
        crate::check_input(src, tgt, weights, tau)?;
        let keep = crate::keep_correspondences(src.len(), weights, cfg.max_correspondences);
        let sv: Vec<Vector3<f64>> = keep.iter().map(|&i| v3(&src[i as usize])).collect();
        let tv: Vec<Vector3<f64>> = keep.iter().map(|&i| v3(&tgt[i as usize])).collect();
        let n = sv.len();
        let graph = Graph::second_order(&sv, &tv, tau, cfg.compatibility, cfg.max_degree.max(2));
        let cliques = graph.maximal_cliques(cfg.max_cliques_per_vertex.max(1), true);
        let kept = node_guided(n, &cliques);
        if kept.is_empty() {
            return Err(EstimateError::TooFewCorrespondences { found: 0, needed: 3 });
        }
        let residual = |tr: &Rigid, i: usize| (tr.rotation * sv[i] + tr.translation - tv[i]).norm();
        let solve = |set: &[u32], w: Option<&[f32]>| {
            let ps: Vec<[f32; 3]> = set.iter().map(|&i| src[keep[i as usize] as usize]).collect();
            let pt: Vec<[f32; 3]> = set.iter().map(|&i| tgt[keep[i as usize] as usize]).collect();
            weighted_procrustes(&ps, &pt, w)
        };
        let mae =
            |tr: &Rigid| (0..n).map(|i| residual(tr, i)).filter(|&r| r < tau).map(|r| (tau - r) / tau).sum::<f64>();
        let mut scored: Vec<(Rigid, f64, usize)> = kept
            .par_iter()
            .map(|&k| {
                let tr = solve(&cliques[k].0, None);
                (tr, mae(&tr), k)
            })
            .collect();
        scored.sort_by(|a, b| b.1.total_cmp(&a.1).then(a.2.cmp(&b.2)));
        let inliers_of =
            |tr: &Rigid| -> Vec<u32> { (0..n as u32).filter(|&i| residual(tr, i as usize) < tau).collect() };
        // the authors' post-refinement: reweighted Kabsch on the inliers while they grow
        let refine = |mut tr: Rigid| -> Rigid {
            let mut count = 0;
            for _ in 0..cfg.refine_iterations {
                let inl = inliers_of(&tr);
                if inl.len() <= count || inl.len() < 3 {
                    break;
                }
                count = inl.len();
                let w: Vec<f32> =
                    inl.iter().map(|&i| 1.0 / (1.0 + (residual(&tr, i as usize) / tau).powi(2)) as f32).collect();
                tr = solve(&inl, Some(&w));
            }
            tr
        };
        let mut out: Vec<Estimate> = Vec::new();
        for (raw, _, _) in scored {
            if out.len() >= max.max(1) {
                break;
            }
            // distinct before and after the refinement (cliques of one pose refine alike)
            let near = |e: &Estimate, p: &Rigid| {
                let (deg, dist) = crate::finish::pose_change(&e.transform, p);
                deg < cfg.distinct_deg && dist < cfg.distinct_tau * tau
            };
            if out.iter().any(|e| near(e, &raw)) {
                continue;
            }
            let tr = refine(raw);
            if out.iter().any(|e| near(e, &tr)) {
                continue;
            }
            out.push(Estimate {
                inliers: inliers_of(&tr).into_iter().map(|i| keep[i as usize]).collect(),
                transform: tr,
                num_correspondences: src.len(),
            });
        }
        Ok(out)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    #[test]
    fn finds_the_pose_among_ninety_five_percent_outliers() {
        let gt = Rigid::from_axis_angle(Vector3::new(0.3, -0.2, 1.0), 2.5, Vector3::new(0.4, -1.0, 2.0));
        let (s, t) = crate::testing::outlier_set(&gt, 20, 0.002, 11);
        let mac = Mac::new(MacConfig { inlier_threshold: 0.05, ..Default::default() });
        let hyps = mac.hypotheses(&s, &t, None, 3).unwrap();
        let best = &hyps[0];
        let (deg, dist) = crate::finish::pose_change(&best.transform, &gt);
        assert!(deg < 0.5 && dist < 0.01, "{deg}° {dist}");
        let true_in = best.inliers.iter().filter(|&&i| i % 20 == 0).count();
        assert!(true_in >= 48 && best.inliers.len() <= true_in + 3, "{true_in} of {}", best.inliers.len());
        // every further pose is distinct from the first
        assert!(hyps[1..].iter().all(|h| {
            let (d, m) = crate::finish::pose_change(&h.transform, &best.transform);
            d >= 5.0 || m >= 0.1
        }));
        // all 3,000 correspondences right: a complete first-order graph, kept to its strongest
        // edges per vertex (without the cap, quadratic neighbourhoods per vertex)
        let (s, _) = crate::testing::outlier_set(&gt, 1, 0.0, 3);
        let many: Vec<[f32; 3]> = s.iter().chain(&s).chain(&s).map(|p| [p[0] * 1.1, p[1], p[2] * 0.9]).collect();
        let all = mac.estimate(&many, &gt.apply_all(&many), None).unwrap();
        let (deg, dist) = crate::finish::pose_change(&all.transform, &gt);
        assert!(deg < 1e-3 && dist < 1e-4 && all.inliers.len() == many.len(), "{deg}° {dist} {}", all.inliers.len());
        // bad settings and inputs are errors, not panics
        let bad = Mac::new(MacConfig { compatibility: 1.0, ..Default::default() });
        assert!(matches!(bad.estimate(&s, &t, None), Err(EstimateError::Config(_))));
        assert!(matches!(mac.estimate(&s[..2], &t[..2], None), Err(EstimateError::TooFewCorrespondences { .. })));
        assert!(matches!(mac.estimate(&s, &t[..5], None), Err(EstimateError::Mismatch { .. })));
    }
}
