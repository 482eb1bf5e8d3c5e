//! Local-to-global registration (SPEC §7, GeoTransformer's LGR): mutual top-k dense
//! correspondences inside each patch pair, one weighted-Procrustes hypothesis per patch with
//! ≥ 3 correspondences, the hypothesis with the most global inliers seeds 5 global refinements.

use sgnet_geom::{weighted_procrustes, Rigid};

#[derive(Debug, Clone, PartialEq)]
pub struct LgrConfig {
    pub topk: usize,
    pub acceptance_radius: f64,
    pub mutual: bool,
    pub confidence_threshold: f64,
    pub correspondence_threshold: usize,
    pub correspondence_limit: Option<usize>,
    pub num_refinement_steps: usize,
}

impl Default for LgrConfig {
    /// 3DMatch values.
    fn default() -> Self {
        LgrConfig {
            topk: 3,
            acceptance_radius: 0.1,
            mutual: true,
            confidence_threshold: 0.05,
            correspondence_threshold: 3,
            correspondence_limit: None,
            num_refinement_steps: 5,
        }
    }
}

/// B patch pairs: K_r ref and K_s src points each, masks, and log assignment scores (B, K_r, K_s).
pub struct PatchPairs<'a> {
    pub b: usize,
    pub k_ref: usize,
    pub k_src: usize,
    pub ref_points: &'a [[f32; 3]],
    pub src_points: &'a [[f32; 3]],
    pub ref_masks: &'a [bool],
    pub src_masks: &'a [bool],
    pub log_scores: &'a [f32],
}

#[derive(Debug, Clone, PartialEq)]
pub struct LgrOutput {
    /// Dense correspondences (row-major over (patch, ref slot, src slot)); IR/FMR use these.
    pub ref_corr_points: Vec<[f32; 3]>,
    pub src_corr_points: Vec<[f32; 3]>,
    pub corr_scores: Vec<f32>,
    /// Patch pair of each correspondence.
    pub corr_patch: Vec<u32>,
    pub transform: Rigid,
    /// Inliers of the final transform among the correspondences.
    pub num_inliers: usize,
}

/// Indices of the `k` largest of `v` (ties: lower index first).
fn topk(v: impl Iterator<Item = (usize, f32)>, k: usize) -> Vec<usize> {
    let mut all: Vec<(usize, f32)> = v.collect();
    all.sort_by(|a, b| b.1.total_cmp(&a.1).then(a.0.cmp(&b.0)));
    all.truncate(k);
    all.into_iter().map(|(i, _)| i).collect()
}

/// `compute_correspondence_matrix` on probabilities (B, K_r, K_s).
pub fn correspondence_matrix(p: &PatchPairs, probs: &[f32], cfg: &LgrConfig) -> Vec<bool> {
    let (kr, ks) = (p.k_ref, p.k_src);
    let thr = cfg.confidence_threshold as f32;
    let mut row_ok = vec![false; p.b * kr * ks];
    let mut col_ok = vec![false; p.b * kr * ks];
    for b in 0..p.b {
        let base = b * kr * ks;
        for i in 0..kr {
            for j in topk((0..ks).map(|j| (j, probs[base + i * ks + j])), cfg.topk) {
                row_ok[base + i * ks + j] = probs[base + i * ks + j] > thr;
            }
        }
        for j in 0..ks {
            for i in topk((0..kr).map(|i| (i, probs[base + i * ks + j])), cfg.topk) {
                col_ok[base + i * ks + j] = probs[base + i * ks + j] > thr;
            }
        }
    }
    (0..p.b * kr * ks)
        .map(|e| {
            let (b, i, j) = (e / (kr * ks), (e / ks) % kr, e % ks);
            let sel = if cfg.mutual { row_ok[e] && col_ok[e] } else { row_ok[e] || col_ok[e] };
            sel && p.ref_masks[b * kr + i] && p.src_masks[b * ks + j]
        })
        .collect()
}

fn inlier_mask(t: &Rigid, ref_: &[[f32; 3]], src: &[[f32; 3]], radius: f64) -> Vec<bool> {
    ref_.iter()
        .zip(src)
        .map(|(r, s)| {
            let a = t.apply(s);
            let d2: f32 = (0..3).map(|k| (r[k] - a[k]) * (r[k] - a[k])).sum();
            (d2.sqrt() as f64) < radius
        })
        .collect()
}

pub fn local_to_global_registration(p: &PatchPairs, cfg: &LgrConfig) -> LgrOutput {
    let probs: Vec<f32> = p.log_scores.iter().map(|s| s.exp()).collect();
    let corr = correspondence_matrix(p, &probs, cfg);
    let (kr, ks) = (p.k_ref, p.k_src);
    let mut ref_c = Vec::new();
    let mut src_c = Vec::new();
    let mut scores = Vec::new();
    let mut patch = Vec::new();
    for (e, &c) in corr.iter().enumerate() {
        if c {
            let (b, i, j) = (e / (kr * ks), (e / ks) % kr, e % ks);
            ref_c.push(p.ref_points[b * kr + i]);
            src_c.push(p.src_points[b * ks + j]);
            scores.push(probs[e]);
            patch.push(b as u32);
        }
    }
    if ref_c.is_empty() {
        return LgrOutput {
            ref_corr_points: ref_c,
            src_corr_points: src_c,
            corr_scores: scores,
            corr_patch: patch,
            transform: Rigid::identity(),
            num_inliers: 0,
        };
    }
    // verification set (optionally the best `correspondence_limit`)
    let (vr, vs, vw): (Vec<[f32; 3]>, Vec<[f32; 3]>, Vec<f32>) = match cfg.correspondence_limit {
        Some(limit) if scores.len() > limit => {
            let sel = topk(scores.iter().copied().enumerate(), limit);
            (
                sel.iter().map(|&i| ref_c[i]).collect(),
                sel.iter().map(|&i| src_c[i]).collect(),
                sel.iter().map(|&i| scores[i]).collect(),
            )
        }
        _ => (ref_c.clone(), src_c.clone(), scores.clone()),
    };
    // chunks of consecutive correspondences of one patch pair
    let mut chunks = Vec::new();
    let mut start = 0;
    for e in 1..=patch.len() {
        if e == patch.len() || patch[e] != patch[e - 1] {
            if e - start >= cfg.correspondence_threshold {
                chunks.push((start, e));
            }
            start = e;
        }
    }
    let r = cfg.acceptance_radius;
    let weight_by =
        |mask: &[bool]| -> Vec<f32> { vw.iter().zip(mask).map(|(w, &m)| if m { *w } else { 0.0 }).collect() };
    let mut cur = if chunks.is_empty() {
        let t = weighted_procrustes(&vs, &vr, Some(&vw));
        weight_by(&inlier_mask(&t, &vr, &vs, r))
    } else {
        let mut best: Option<(usize, Vec<bool>)> = None;
        for &(a, b) in &chunks {
            let t = weighted_procrustes(&src_c[a..b], &ref_c[a..b], Some(&scores[a..b]));
            let m = inlier_mask(&t, &vr, &vs, r);
            let n = m.iter().filter(|&&x| x).count();
            if best.as_ref().is_none_or(|(bn, _)| n > *bn) {
                best = Some((n, m));
            }
        }
        weight_by(&best.expect("non-empty chunks").1)
    };
    let mut t = weighted_procrustes(&vs, &vr, Some(&cur));
    for _ in 1..cfg.num_refinement_steps.max(1) {
        cur = weight_by(&inlier_mask(&t, &vr, &vs, r));
        t = weighted_procrustes(&vs, &vr, Some(&cur));
    }
    let num_inliers = inlier_mask(&t, &ref_c, &src_c, r).iter().filter(|&&x| x).count();
    LgrOutput {
        ref_corr_points: ref_c,
        src_corr_points: src_c,
        corr_scores: scores,
        corr_patch: patch,
        transform: t,
        num_inliers,
    }
}
