//! Losses (SPEC §8): the overlap-aware weighted circle loss on superpoint features (§8.1) and the
//! point-matching loss on the Sinkhorn log-assignment with dustbin labels (§8.2).

use burn::prelude::*;
use sgnet_geom::Rigid;
use sgnet_model::nn::float_tensor;
use sgnet_model::sinkhorn::logsumexp;

/// `coarse_loss` parameters (3DMatch: λ 24; KITTI: λ 40).
#[derive(Debug, Clone, PartialEq)]
pub struct CircleLossConfig {
    pub positive_margin: f64,
    pub negative_margin: f64,
    pub positive_optimal: f64,
    pub negative_optimal: f64,
    pub log_scale: f64,
    pub positive_overlap: f64,
}

impl Default for CircleLossConfig {
    fn default() -> Self {
        CircleLossConfig {
            positive_margin: 0.1,
            negative_margin: 1.4,
            positive_optimal: 0.1,
            negative_optimal: 1.4,
            log_scale: 24.0,
            positive_overlap: 0.1,
        }
    }
}

fn softplus<const D: usize>(x: Tensor<D>) -> Tensor<D> {
    // log(1 + eˣ) = max(x, 0) + log1p(e^−|x|), stable for large |x|
    x.clone().clamp_min(0.0) + (-x.abs()).exp().log1p()
}

/// SPEC §8.1. `ref_feats` (M, C), `src_feats` (N, C) L2-normalised; GT pairs with overlaps.
pub fn coarse_matching_loss(
    ref_feats: Tensor<2>,
    src_feats: Tensor<2>,
    gt_ref: &[u32],
    gt_src: &[u32],
    gt_overlaps: &[f32],
    cfg: &CircleLossConfig,
) -> Tensor<1> {
    let device = ref_feats.device();
    let [m, _] = ref_feats.dims();
    let [n, _] = src_feats.dims();
    let sq = (ref_feats.matmul(src_feats.transpose()) * -2.0 + 2.0).clamp_min(0.0);
    let d = sq.sqrt();
    let mut overlaps = vec![0f32; m * n];
    for ((&r, &s), &o) in gt_ref.iter().zip(gt_src).zip(gt_overlaps) {
        overlaps[r as usize * n + s as usize] = o;
    }
    let pos: Vec<bool> = overlaps.iter().map(|&o| o as f64 > cfg.positive_overlap).collect();
    let neg: Vec<bool> = overlaps.iter().map(|&o| o == 0.0).collect();
    let any = |mask: &[bool], row: bool, k: usize| -> bool {
        if row {
            (0..n).any(|j| mask[k * n + j])
        } else {
            (0..m).any(|i| mask[i * n + k])
        }
    };
    let row_ok: Vec<bool> = (0..m).map(|i| any(&pos, true, i) && any(&neg, true, i)).collect();
    let col_ok: Vec<bool> = (0..n).map(|j| any(&pos, false, j) && any(&neg, false, j)).collect();
    let f = |v: Vec<bool>| float_tensor(v.iter().map(|&b| b as u8 as f32).collect(), [m, n], &device);
    let (posf, negf) = (f(pos.clone()), f(neg.clone()));
    let scales = float_tensor(
        overlaps.iter().zip(&pos).map(|(&o, &p)| if p { o.sqrt() } else { 0.0 }).collect(),
        [m, n],
        &device,
    );
    let dd = d.clone().detach();
    // weights are constants (no gradient), SPEC §8.1
    let pos_w = ((dd.clone() - (-posf + 1.0) * 1e5) - cfg.positive_optimal).clamp_min(0.0) * scales;
    let neg_w = (-(dd + (-negf + 1.0) * 1e5) + cfg.negative_optimal).clamp_min(0.0);
    let ls = cfg.log_scale;
    let pos_logits = (d.clone() - cfg.positive_margin) * pos_w * ls;
    let neg_logits = (-d + cfg.negative_margin) * neg_w * ls;
    let row = softplus(logsumexp(pos_logits.clone(), 1) + logsumexp(neg_logits.clone(), 1)) / ls; // (M, 1)
    let col = softplus(logsumexp(pos_logits, 0) + logsumexp(neg_logits, 0)) / ls; // (1, N)
    let mean_of = |x: Tensor<2>, mask: &[bool], len: usize| {
        let cnt = mask.iter().filter(|&&b| b).count().max(1) as f64;
        let w = float_tensor(mask.iter().map(|&b| b as u8 as f32).collect(), [len], &device);
        (x.reshape([len]) * w).sum() / cnt
    };
    (mean_of(row, &row_ok, m) + mean_of(col, &col_ok, n)) / 2.0
}

/// SPEC §8.2 labels: 1 where a ref and a src patch point lie within `radius` at the GT, on the
/// src dustbin for ref points without a match and on the ref dustbin for unmatched src points.
/// Returns the (B, K+1, K+1) labels and their count.
#[allow(clippy::too_many_arguments)]
pub fn fine_labels(
    b: usize,
    k: usize,
    ref_points: &[[f32; 3]],
    src_points: &[[f32; 3]],
    ref_masks: &[bool],
    src_masks: &[bool],
    transform: &Rigid,
    radius: f32,
) -> (Vec<f32>, f64) {
    let k1 = k + 1;
    let src_t = transform.apply_all(src_points);
    let r2 = radius * radius;
    let mut labels = vec![0f32; b * k1 * k1];
    for p in 0..b {
        let mut col_hit = vec![false; k];
        for i in 0..k {
            let mut row_hit = false;
            for j in 0..k {
                let (ri, sj) = (p * k + i, p * k + j);
                if ref_masks[ri]
                    && src_masks[sj]
                    && sgnet_model::transformer::pairwise_sq_distance(&ref_points[ri], &src_t[sj]) < r2
                {
                    labels[(p * k1 + i) * k1 + j] = 1.0;
                    row_hit = true;
                    col_hit[j] = true;
                }
            }
            if !row_hit && ref_masks[p * k + i] {
                labels[(p * k1 + i) * k1 + k] = 1.0;
            }
        }
        for j in 0..k {
            if !col_hit[j] && src_masks[p * k + j] {
                labels[(p * k1 + k) * k1 + j] = 1.0;
            }
        }
    }
    let count = labels.iter().filter(|&&l| l > 0.0).count().max(1) as f64;
    (labels, count)
}

/// SPEC §8.2. `matching_scores` (B, K+1, K+1) log-assignment; patch points (B·K) and masks;
/// `transform` maps src into ref; `radius` = fine_loss.positive_radius.
#[allow(clippy::too_many_arguments)]
pub fn fine_matching_loss(
    matching_scores: Tensor<3>,
    ref_points: &[[f32; 3]],
    src_points: &[[f32; 3]],
    ref_masks: &[bool],
    src_masks: &[bool],
    transform: &Rigid,
    radius: f32,
) -> Tensor<1> {
    let device = matching_scores.device();
    let [b, k1, _] = matching_scores.dims();
    let (labels, count) = fine_labels(b, k1 - 1, ref_points, src_points, ref_masks, src_masks, transform, radius);
    let l = float_tensor(labels, [b, k1, k1], &device);
    -(matching_scores * l).sum() / count
}

/// The fine loss of the training form: the Sinkhorn ran on the host (`out.matching_scores` holds
/// its value), so the loss is its value plus a zero-valued surrogate Σ S ⊙ ∂L/∂S + α·∂L/∂α whose
/// gradient is the exact reverse mode through the iterations ([`log_sinkhorn_host_vjp`]).
/// Falls back to the graph Sinkhorn where the host scaling leaves the f64 range.
///
/// [`log_sinkhorn_host_vjp`]: sgnet_model::sinkhorn::log_sinkhorn_host_vjp
pub fn fine_matching_loss_host(
    fine: &sgnet_model::geotr::FineInputs,
    ref_points: &[[f32; 3]],
    src_points: &[[f32; 3]],
    transform: &Rigid,
    radius: f32,
) -> Tensor<1> {
    let device = fine.scores.device();
    let [b, k, _] = fine.scores.dims();
    let k1 = k + 1;
    let (rm, cm) = (&fine.row_masks, &fine.col_masks);
    let (labels, count) = fine_labels(b, k, ref_points, src_points, rm, cm, transform, radius);
    let grad_out: Vec<f32> = labels.iter().map(|l| -(*l as f64 / count) as f32).collect();
    let alpha = sgnet_model::nn::to_vec(fine.alpha.clone())[0];
    let scores = sgnet_model::nn::to_vec(fine.scores.clone());
    let iters = fine.num_iterations;
    match sgnet_model::sinkhorn::log_sinkhorn_host_vjp(&scores, b, k, k, rm, cm, alpha, iters, &grad_out) {
        Some((out, g_scores, g_alpha)) => {
            let value = -labels.iter().zip(&out).map(|(l, o)| (*l * *o) as f64).sum::<f64>() / count;
            let surrogate =
                (fine.scores.clone() * float_tensor(g_scores, [b, k, k], &device)).sum() + fine.alpha.clone() * g_alpha;
            surrogate.clone() - surrogate.detach() + value
        }
        None => {
            let mask =
                |m: &[bool]| Tensor::<2, Bool>::from_data(burn::tensor::TensorData::new(m.to_vec(), [b, k]), &device);
            let ms = sgnet_model::sinkhorn::log_sinkhorn_graph(
                fine.scores.clone(),
                fine.alpha.clone(),
                mask(rm),
                mask(cm),
                iters,
            );
            let l = float_tensor(labels, [b, k1, k1], &device);
            -(ms * l).sum() / count
        }
    }
}
