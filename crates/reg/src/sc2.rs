//! SC²-PCR (Chen et al., CVPR 2022): a robust pose from a correspondence set with many outliers.
//! Two correspondences are compatible when they preserve length, |‖sᵢ−sⱼ‖ − ‖tᵢ−tⱼ‖| < τ (Eq. 3,
//! hard); the second-order measure SC²ᵢⱼ = Cᵢⱼ·Σₖ CᵢₖCₖⱼ counts the correspondences compatible
//! with both (Eq. 5). Seeds: the leading eigenvector of SC² with non-maximum suppression over
//! the source points (§3.3). Per seed, a two-stage consensus set (the k₁ correspondences with the
//! highest SC² to it, then the k₂ with the smallest residuals) is solved by local spectral
//! matching (weighted Kabsch, weights from the set's leading eigenvector). The hypothesis with the
//! most inliers wins (§3.4) and is refined by least squares on its inliers.

use crate::{Estimate, EstimateError, Estimator};
use nalgebra::{DMatrix, Vector3};
use rayon::prelude::*;
use sgnet_geom::{point_f64 as v3, weighted_procrustes, CloudIndex, Rigid};

#[derive(Debug, Clone, PartialEq)]
pub struct Sc2Config {
    /// τ: the compatibility threshold and the inlier distance (the clouds' units).
    pub inlier_threshold: f64,
    /// Seeds are at most this share of the correspondences …
    pub seed_ratio: f64,
    /// … and at most this many.
    pub max_seeds: usize,
    /// Non-maximum suppression radius over the source points (default: τ when 0).
    pub nms_radius: f64,
    /// First-stage consensus set size (by SC² to the seed).
    pub k1: usize,
    /// Second-stage consensus set size (by residual under the first-stage pose).
    pub k2: usize,
    /// The highest-weighted correspondences kept when there are more (SC² is quadratic in them).
    pub max_correspondences: usize,
    /// Least-squares passes on the winner's inliers.
    pub refine_iterations: usize,
}

impl Default for Sc2Config {
    fn default() -> Self {
        Sc2Config {
            inlier_threshold: 0.1,
            seed_ratio: 0.1,
            max_seeds: 100,
            nms_radius: 0.0,
            k1: 30,
            k2: 20,
            max_correspondences: 4000,
            refine_iterations: 10,
        }
    }
}

/// The SC²-PCR estimator (see the module documentation).
#[derive(Debug, Clone, Default)]
pub struct Sc2Pcr {
    pub config: Sc2Config,
}

impl Sc2Pcr {
    pub fn new(config: Sc2Config) -> Self {
        Sc2Pcr { config }
    }
}

/// A square 0/1 matrix as bit rows.
struct BitMatrix {
    words: usize,
    bits: Vec<u64>,
}

impl BitMatrix {
    fn row(&self, i: usize) -> &[u64] {
        &self.bits[i * self.words..(i + 1) * self.words]
    }
}

/// Leading eigenvector of a symmetric non-negative matrix given as sparse rows, by power iteration.
fn leading_eigenvector(rows: &[Vec<(u32, f32)>], iterations: usize) -> Vec<f64> {
    let n = rows.len();
    let mut x = vec![1.0 / (n.max(1) as f64).sqrt(); n];
    for _ in 0..iterations {
        let y: Vec<f64> =
            rows.par_iter().map(|r| r.iter().map(|&(j, w)| w as f64 * x[j as usize]).sum::<f64>()).collect();
        let norm = y.iter().map(|v| v * v).sum::<f64>().sqrt();
        if norm.is_nan() || norm <= 0.0 {
            break;
        }
        let delta: f64 = y.iter().zip(&x).map(|(a, b)| (a / norm - b).abs()).sum();
        x = y.into_iter().map(|v| v / norm).collect();
        if delta < 1e-9 {
            break;
        }
    }
    x
}

/// Leading eigenvector of a small dense symmetric matrix (absolute values: the sign is free).
fn dense_leading(m: DMatrix<f64>) -> Vec<f64> {
    let e = m.symmetric_eigen();
    let k = e.eigenvalues.imax();
    e.eigenvectors.column(k).iter().map(|v| v.abs()).collect()
}

impl Estimator for Sc2Pcr {
    fn estimate(&self, src: &[[f32; 3]], tgt: &[[f32; 3]], weights: Option<&[f32]>) -> Result<Estimate, EstimateError> {
        crate::first_hypothesis(self.hypotheses(src, tgt, weights, 1), src.len())
    }

    /// The seeds' hypotheses by inliers, each refined by least squares, the best `max` that
    /// differ from every better one by 5° or 2τ.
    fn hypotheses(
        &self,
        src: &[[f32; 3]],
        tgt: &[[f32; 3]],
        weights: Option<&[f32]>,
        max: usize,
    ) -> Result<Vec<Estimate>, EstimateError> {
        let max = max.max(1);
        let cfg = &self.config;
        let tau = cfg.inlier_threshold;
        crate::check_input(src, tgt, weights, tau)?;
        let keep = crate::keep_correspondences(src.len(), weights, cfg.max_correspondences);
        let s: Vec<[f32; 3]> = keep.iter().map(|&i| src[i as usize]).collect();
        let t: Vec<[f32; 3]> = keep.iter().map(|&i| tgt[i as usize]).collect();
        let n = s.len();
        let (sv, tv): (Vec<Vector3<f64>>, Vec<Vector3<f64>>) = (s.iter().map(v3).collect(), t.iter().map(v3).collect());
        let length_gap = |i: usize, j: usize| ((sv[i] - sv[j]).norm() - (tv[i] - tv[j]).norm()).abs();

        // first-order compatibility as bit rows (diagonal zero)
        let words = n.div_ceil(64);
        let bits: Vec<u64> = (0..n)
            .into_par_iter()
            .flat_map_iter(|i| {
                let mut row = vec![0u64; words];
                for j in 0..n {
                    if j != i && length_gap(i, j) < tau {
                        row[j / 64] |= 1 << (j % 64);
                    }
                }
                row
            })
            .collect();
        let c = BitMatrix { words, bits };
        // SC² on the compatible pairs: the number of correspondences compatible with both
        let sc2: Vec<Vec<(u32, f32)>> = (0..n)
            .into_par_iter()
            .map(|i| {
                let ri = c.row(i);
                let mut out = Vec::new();
                for (wi, &word) in ri.iter().enumerate() {
                    let mut m = word;
                    while m != 0 {
                        let j = wi * 64 + m.trailing_zeros() as usize;
                        m &= m - 1;
                        let common: u32 = ri.iter().zip(c.row(j)).map(|(a, b)| (a & b).count_ones()).sum();
                        if common > 0 {
                            out.push((j as u32, common as f32));
                        }
                    }
                }
                out
            })
            .collect();
        let score = leading_eigenvector(&sc2, 30);

        // seeds: local maxima of the score within the NMS radius over the source points
        let nms = if cfg.nms_radius > 0.0 { cfg.nms_radius } else { tau };
        let index = CloudIndex::new(&s);
        let mut buf = Vec::new();
        let mut seeds: Vec<usize> = (0..n)
            .filter(|&i| {
                index.within_unsorted(&s[i], (nms * nms) as f32, &mut buf);
                buf.iter().all(|&(_, j)| score[j as usize] <= score[i])
            })
            .collect();
        seeds.sort_by(|&a, &b| score[b].total_cmp(&score[a]).then(a.cmp(&b)));
        let num_seeds = ((cfg.seed_ratio * n as f64).ceil() as usize).clamp(1, cfg.max_seeds.max(1));
        seeds.truncate(num_seeds);

        let residual = |tr: &Rigid, i: usize| (tr.rotation * sv[i] + tr.translation - tv[i]).norm();
        // local spectral matching on a subset: soft compatibility, its leading eigenvector as weights
        let solve = |set: &[usize]| -> Rigid {
            let m = set.len();
            let mut a = DMatrix::<f64>::zeros(m, m);
            for x in 0..m {
                for y in x + 1..m {
                    let d = length_gap(set[x], set[y]);
                    let v = (1.0 - d * d / (tau * tau)).max(0.0);
                    a[(x, y)] = v;
                    a[(y, x)] = v;
                }
            }
            let w: Vec<f32> = dense_leading(a).into_iter().map(|x| x as f32).collect();
            let ps: Vec<[f32; 3]> = set.iter().map(|&i| s[i]).collect();
            let pt: Vec<[f32; 3]> = set.iter().map(|&i| t[i]).collect();
            weighted_procrustes(&ps, &pt, Some(&w))
        };
        // (inliers, Σ(1 − r²/τ²)) of a pose over all correspondences
        let verify = |tr: &Rigid| {
            (0..n).fold((0usize, 0.0f64), |(k, q), i| {
                let r = residual(tr, i);
                if r < tau {
                    (k + 1, q + 1.0 - r * r / (tau * tau))
                } else {
                    (k, q)
                }
            })
        };
        let hypotheses: Vec<(Rigid, usize, f64)> = seeds
            .par_iter()
            .map(|&seed| {
                // stage 1: the seed and the k₁ − 1 correspondences with the highest SC² to it
                let mut row: Vec<(u32, f32)> = sc2[seed].clone();
                row.sort_by(|a, b| b.1.total_cmp(&a.1).then(a.0.cmp(&b.0)));
                // (the row holds only correspondences compatible with the seed)
                let mut set: Vec<usize> =
                    std::iter::once(seed).chain(row.iter().map(|&(j, _)| j as usize)).take(cfg.k1.max(3)).collect();
                if set.len() < 3 {
                    return (Rigid::identity(), 0, 0.0);
                }
                let t1 = solve(&set);
                // stage 2: the k₂ correspondences nearest the first-stage pose, among the inliers
                let mut by_res: Vec<(f64, usize)> =
                    (0..n).map(|i| (residual(&t1, i), i)).filter(|&(r, _)| r < tau).collect();
                by_res.sort_by(|a, b| a.0.total_cmp(&b.0).then(a.1.cmp(&b.1)));
                let tr = if by_res.len() >= 3 {
                    set = by_res.iter().take(cfg.k2.max(3)).map(|&(_, i)| i).collect();
                    solve(&set)
                } else {
                    t1
                };
                let (k, q) = verify(&tr);
                (tr, k, q)
            })
            .collect();
        // by inliers, then the soft score, then the seed's rank (the first best wins a tie)
        let mut order: Vec<usize> = (0..hypotheses.len()).collect();
        order.sort_by(|&a, &b| {
            let (ha, hb) = (&hypotheses[a], &hypotheses[b]);
            hb.1.cmp(&ha.1).then(hb.2.total_cmp(&ha.2)).then(a.cmp(&b))
        });
        // least squares on a pose's inliers until they stop changing
        let refine = |mut tr: Rigid| -> (Rigid, Vec<usize>) {
            let mut inliers: Vec<usize> = (0..n).filter(|&i| residual(&tr, i) < tau).collect();
            for _ in 0..cfg.refine_iterations {
                if inliers.len() < 3 {
                    break;
                }
                let ps: Vec<[f32; 3]> = inliers.iter().map(|&i| s[i]).collect();
                let pt: Vec<[f32; 3]> = inliers.iter().map(|&i| t[i]).collect();
                let next = weighted_procrustes(&ps, &pt, None);
                let next_inliers: Vec<usize> = (0..n).filter(|&i| residual(&next, i) < tau).collect();
                if next_inliers.len() < inliers.len() {
                    break;
                }
                let same = next_inliers == inliers;
                tr = next;
                inliers = next_inliers;
                if same {
                    break;
                }
            }
            (tr, inliers)
        };
        let mut out: Vec<Estimate> = Vec::new();
        for h in order {
            if out.len() >= max {
                break;
            }
            let raw = hypotheses[h].0;
            let near = |e: &Estimate| {
                let (deg, dist) = crate::finish::pose_change(&e.transform, &raw);
                deg < 5.0 && dist < 2.0 * tau
            };
            if out.iter().any(near) {
                continue;
            }
            let (tr, inliers) = refine(raw);
            out.push(Estimate {
                transform: tr,
                inliers: inliers.into_iter().map(|i| keep[i]).collect(),
                num_correspondences: src.len(),
            });
        }
        if out.is_empty() {
            return Err(EstimateError::TooFewCorrespondences { found: n, needed: 3 });
        }
        Ok(out)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn finds_the_pose_among_ninety_percent_outliers() {
        let gt = Rigid::from_axis_angle(Vector3::new(0.3, -0.2, 1.0), 2.5, Vector3::new(0.4, -1.0, 2.0));
        let (s, t) = crate::testing::outlier_set(&gt, 10, 0.005, 7);
        let est =
            Sc2Pcr::new(Sc2Config { inlier_threshold: 0.05, ..Default::default() }).estimate(&s, &t, None).unwrap();
        assert!((est.transform.rotation - gt.rotation).abs().max() < 1e-2, "{:?}", est.transform);
        assert!((est.transform.translation - gt.translation).abs().max() < 1e-2);
        // the true inliers and at most a few chance ones
        let true_in = est.inliers.iter().filter(|&&i| i % 10 == 0).count();
        assert!(true_in >= 95 && est.inliers.len() <= true_in + 5, "{true_in} of {}", est.inliers.len());
    }

    #[test]
    fn too_few_or_mismatched_correspondences_are_errors() {
        let p = vec![[0.0f32; 3]; 2];
        let e = Sc2Pcr::default();
        assert!(matches!(e.estimate(&p, &p, None), Err(EstimateError::TooFewCorrespondences { .. })));
        assert!(matches!(e.estimate(&p, &p[..1], None), Err(EstimateError::Mismatch { .. })));
        // all at one spot: a pose (identity-like), no NaN
        let q = vec![[1.0f32, 2.0, 3.0]; 10];
        let r = e.estimate(&q, &q, None).unwrap();
        assert!(r.transform.rotation.iter().all(|v| v.is_finite()));
    }
}
