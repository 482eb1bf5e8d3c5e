//! RANSAC on a correspondence set with Open3D's prunes (`registration_ransac_based_on_feature_matching`,
//! Zhou, Park & Koltun 2018): each iteration draws 3 correspondences, drops them unless every edge
//! keeps its length within the similarity ratio (`CorrespondenceCheckerBasedOnEdgeLength`, 0.9),
//! solves Kabsch, drops the pose unless the 3 points land within τ (`…BasedOnDistance`), and scores it
//! by its inliers among all correspondences (within τ). The iteration count shrinks with the best
//! inlier ratio w as log(1 − confidence) / log(1 − w³). Unlike Open3D it returns the best few
//! distinct poses ([`Estimator::hypotheses`]), so that a verification on the clouds can choose.

use crate::{Estimate, EstimateError, Estimator};
use nalgebra::Vector3;
use rayon::prelude::*;
use sgnet_geom::{point_f64 as v3, weighted_procrustes, Rigid};

#[derive(Debug, Clone, PartialEq)]
pub struct RansacConfig {
    /// τ: the inlier distance and the distance prune (the clouds' units).
    pub inlier_threshold: f64,
    /// The edge-length prune: every edge of the sample within this ratio.
    pub edge_similarity: f64,
    pub max_iterations: usize,
    /// Stop once this probability of having drawn an all-inlier sample is reached.
    pub confidence: f64,
    pub seed: u64,
    /// Poses closer than these to a better one count as the same hypothesis (degrees, × τ).
    pub distinct_deg: f64,
    pub distinct_tau: f64,
}

impl Default for RansacConfig {
    fn default() -> Self {
        RansacConfig {
            inlier_threshold: 0.1,
            edge_similarity: 0.9,
            max_iterations: 100_000,
            confidence: 0.999,
            seed: 28,
            distinct_deg: 5.0,
            distinct_tau: 2.0,
        }
    }
}

#[derive(Debug, Clone, Default)]
pub struct Ransac {
    pub config: RansacConfig,
}

impl Ransac {
    pub fn new(config: RansacConfig) -> Self {
        Ransac { config }
    }
}

/// Iterations per parallel batch: the stopping rule is checked between batches, so the result
/// does not depend on the thread count.
const BATCH: usize = 2048;
/// The best poses each batch keeps.
const KEEP: usize = 16;

/// SplitMix64: a small deterministic generator per iteration.
fn mix(mut z: u64) -> u64 {
    z = z.wrapping_add(0x9E37_79B9_7F4A_7C15);
    z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    z ^ (z >> 31)
}

/// Whether two poses are within (deg, dist) of each other.
fn near(a: &Rigid, b: &Rigid, deg: f64, dist: f64) -> bool {
    let (d, t) = crate::finish::pose_change(a, b);
    d < deg && t < dist
}

impl Ransac {
    /// (pose, inliers) of the best poses, best first, at most `max` and pairwise distinct.
    fn search(&self, src: &[[f32; 3]], tgt: &[[f32; 3]], max: usize) -> Result<Vec<(Rigid, usize)>, EstimateError> {
        let cfg = &self.config;
        let tau = cfg.inlier_threshold;
        crate::check_input(src, tgt, None, tau)?;
        let n = src.len();
        let (sv, tv): (Vec<Vector3<f64>>, Vec<Vector3<f64>>) =
            (src.iter().map(v3).collect(), tgt.iter().map(v3).collect());
        let tau2 = tau * tau;
        let count = |tr: &Rigid| {
            sv.iter().zip(&tv).filter(|(s, t)| (tr.rotation * **s + tr.translation - **t).norm_squared() < tau2).count()
        };
        let sim = cfg.edge_similarity;
        let edge_ok = |i: usize, j: usize| {
            let (a, b) = ((sv[i] - sv[j]).norm(), (tv[i] - tv[j]).norm());
            a >= sim * b && b >= sim * a
        };
        let trial = |it: u64| -> Option<(Rigid, usize)> {
            let mut r = mix(cfg.seed ^ mix(it));
            let mut pick = || {
                r = mix(r);
                (r % n as u64) as usize
            };
            let (i, j, k) = (pick(), pick(), pick());
            if i == j || j == k || i == k || !(edge_ok(i, j) && edge_ok(j, k) && edge_ok(i, k)) {
                return None;
            }
            let ps = [src[i], src[j], src[k]];
            let pt = [tgt[i], tgt[j], tgt[k]];
            let tr = weighted_procrustes(&ps, &pt, None);
            if [i, j, k].iter().any(|&x| (tr.rotation * sv[x] + tr.translation - tv[x]).norm_squared() >= tau2) {
                return None;
            }
            Some((tr, count(&tr)))
        };
        let mut best: Vec<(Rigid, usize)> = Vec::new();
        let mut done = 0usize;
        let mut needed = cfg.max_iterations;
        while done < needed.min(cfg.max_iterations) {
            let size = BATCH.min(cfg.max_iterations - done);
            let mut found: Vec<(Rigid, usize, u64)> = (done..done + size)
                .into_par_iter()
                .filter_map(|it| trial(it as u64).map(|(t, c)| (t, c, it as u64)))
                .collect();
            // by inliers, then iteration: the same order whatever the threads did
            found.sort_by(|a, b| b.1.cmp(&a.1).then(a.2.cmp(&b.2)));
            found.truncate(KEEP * 4);
            for (t, c, _) in found {
                best.push((t, c));
            }
            best.sort_by_key(|a| std::cmp::Reverse(a.1));
            best = distinct(best, KEEP.max(max), cfg.distinct_deg, cfg.distinct_tau * tau);
            done += size;
            if let Some(&(_, c)) = best.first() {
                let w = c as f64 / n as f64;
                if w > 0.0 {
                    let k = (1.0 - cfg.confidence).ln() / (1.0 - w * w * w).max(1e-12).ln();
                    needed = if k.is_finite() { k.ceil().max(1.0) as usize } else { cfg.max_iterations };
                }
            }
        }
        // least squares on each pose's inliers (twice: the inlier set settles)
        let mut out: Vec<(Rigid, usize)> = best
            .into_iter()
            .map(|(mut t, mut c)| {
                for _ in 0..2 {
                    let idx: Vec<usize> = (0..n)
                        .filter(|&i| (t.rotation * sv[i] + t.translation - tv[i]).norm_squared() < tau2)
                        .collect();
                    if idx.len() < 3 {
                        break;
                    }
                    let ps: Vec<[f32; 3]> = idx.iter().map(|&i| src[i]).collect();
                    let pt: Vec<[f32; 3]> = idx.iter().map(|&i| tgt[i]).collect();
                    let next = weighted_procrustes(&ps, &pt, None);
                    let nc = count(&next);
                    if nc < c {
                        break;
                    }
                    (t, c) = (next, nc);
                }
                (t, c)
            })
            .collect();
        out.sort_by_key(|a| std::cmp::Reverse(a.1));
        Ok(distinct(out, max, cfg.distinct_deg, cfg.distinct_tau * tau))
    }
}

/// The first `max` poses (in the given order) that no earlier kept pose is near.
fn distinct(sorted: Vec<(Rigid, usize)>, max: usize, deg: f64, dist: f64) -> Vec<(Rigid, usize)> {
    let mut kept: Vec<(Rigid, usize)> = Vec::new();
    for h in sorted {
        if kept.len() >= max {
            break;
        }
        if !kept.iter().any(|k| near(&k.0, &h.0, deg, dist)) {
            kept.push(h);
        }
    }
    kept
}

impl Estimator for Ransac {
    fn estimate(&self, src: &[[f32; 3]], tgt: &[[f32; 3]], weights: Option<&[f32]>) -> Result<Estimate, EstimateError> {
        crate::first_hypothesis(self.hypotheses(src, tgt, weights, 1), 0)
    }

    /// The best `max` distinct poses; weights are not used (every correspondence is drawn alike,
    /// as Open3D does).
    fn hypotheses(
        &self,
        src: &[[f32; 3]],
        tgt: &[[f32; 3]],
        _weights: Option<&[f32]>,
        max: usize,
    ) -> Result<Vec<Estimate>, EstimateError> {
        let tau2 = self.config.inlier_threshold * self.config.inlier_threshold;
        let found = self.search(src, tgt, max.max(1))?;
        Ok(found
            .into_iter()
            .map(|(t, _)| Estimate {
                inliers: (0..src.len() as u32)
                    .filter(|&i| {
                        let (s, g) = (v3(&src[i as usize]), v3(&tgt[i as usize]));
                        (t.rotation * s + t.translation - g).norm_squared() < tau2
                    })
                    .collect(),
                transform: t,
                num_correspondences: src.len(),
            })
            .collect())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    use crate::testing::lcg;

    /// 5 % inliers (Open3D's RANSAC handles this with 100,000 draws); the answer is the same on
    /// a second run (deterministic), and a second, weaker consensus (4 %) comes back as another
    /// hypothesis.
    #[test]
    fn finds_the_pose_among_ninety_five_percent_outliers_and_ranks_a_rival() {
        let gt = Rigid::from_axis_angle(Vector3::new(0.3, -0.2, 1.0), 2.5, Vector3::new(0.4, -1.0, 2.0));
        let rival = Rigid::from_axis_angle(Vector3::new(1.0, 0.0, 0.0), 1.0, Vector3::new(-2.0, 0.0, 0.0));
        let mut st = 3u64;
        let (mut s, mut t) = (Vec::new(), Vec::new());
        for i in 0..1000 {
            let p = [(3.0 * lcg(&mut st)) as f32, (3.0 * lcg(&mut st)) as f32, (2.0 * lcg(&mut st)) as f32];
            s.push(p);
            let q = if i % 20 == 0 {
                gt.apply(&p)
            } else if i % 25 == 1 {
                rival.apply(&p)
            } else {
                [(3.0 * lcg(&mut st)) as f32, (3.0 * lcg(&mut st)) as f32, (2.0 * lcg(&mut st)) as f32]
            };
            t.push(q);
        }
        let r = Ransac::new(RansacConfig { inlier_threshold: 0.05, ..Default::default() });
        let h = r.hypotheses(&s, &t, None, 3).unwrap();
        assert!(near(&h[0].transform, &gt, 0.5, 0.01), "{:?}", h[0].transform);
        assert!(h[0].inliers.len() >= 50);
        assert!(h.iter().any(|e| near(&e.transform, &rival, 0.5, 0.01)), "the rival consensus is a hypothesis");
        assert_eq!(r.estimate(&s, &t, None).unwrap().transform, h[0].transform);
        assert!(matches!(r.estimate(&s[..2], &t[..2], None), Err(EstimateError::TooFewCorrespondences { .. })));
    }
}
