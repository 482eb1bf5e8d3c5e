//! Learnable log-domain optimal transport with a dustbin (SPEC §6.5, SuperGlue style): scores padded
//! with α, invalid rows/columns at −1e12, marginals −ln(n_r + n_c) (dustbins ln n_c/ln n_r more),
//! alternating log-sum-exp updates, output Z + u + v − norm.

use burn::module::Param;
use burn::prelude::*;

const INF: f64 = 1e12;

#[derive(Module, Debug)]
pub struct LearnableLogOptimalTransport {
    /// The dustbin score α (a scalar in the checkpoint).
    pub alpha: Param<Tensor<1>>,
    num_iterations: usize,
}

/// Max-shifted log-sum-exp along `dim` (kept).
pub fn logsumexp<const D: usize>(x: Tensor<D>, dim: usize) -> Tensor<D> {
    let m = x.clone().max_dim(dim).detach();
    (x - m.clone()).exp().sum_dim(dim).log() + m
}

impl LearnableLogOptimalTransport {
    pub fn new(num_iterations: usize, device: &Device) -> Self {
        LearnableLogOptimalTransport { alpha: Param::from_tensor(Tensor::ones([1], device)), num_iterations }
    }

    pub fn set_alpha(&mut self, alpha: f32, device: &Device) {
        self.alpha = Param::from_tensor(Tensor::from_data(TensorData::new(vec![alpha], [1]), device));
    }

    /// scores (B, M, N), masks (B, M) / (B, N) (true = valid) → (B, M+1, N+1) log assignment.
    pub fn forward(&self, scores: Tensor<3>, row_masks: Tensor<2, Bool>, col_masks: Tensor<2, Bool>) -> Tensor<3> {
        let [b, m, n] = scores.dims();
        let device = scores.device();
        let alpha = self.alpha.val().reshape([1, 1, 1]);
        let padded_col = alpha.clone().expand([b, m, 1]);
        let padded_row = alpha.expand([b, 1, n + 1]);
        let padded = Tensor::cat(vec![Tensor::cat(vec![scores, padded_col], 2), padded_row], 1);
        let false_col = Tensor::<2, Bool>::from_data(TensorData::new(vec![false; b], [b, 1]), &device);
        let row_invalid = Tensor::cat(vec![row_masks.clone().bool_not(), false_col.clone()], 1); // (B, M+1)
        let col_invalid = Tensor::cat(vec![col_masks.clone().bool_not(), false_col], 1); // (B, N+1)
        let score_mask = row_invalid
            .clone()
            .unsqueeze_dim::<3>(2)
            .expand([b, m + 1, n + 1])
            .bool_or(col_invalid.clone().unsqueeze_dim::<3>(1).expand([b, m + 1, n + 1]));
        let padded = padded.mask_fill(score_mask, -INF);
        let n_r = row_masks.float().sum_dim(1); // (B, 1)
        let n_c = col_masks.float().sum_dim(1);
        let norm = -(n_r.clone() + n_c.clone()).log(); // (B, 1)
        let log_mu =
            Tensor::cat(vec![norm.clone().expand([b, m]), n_c.log() + norm.clone()], 1).mask_fill(row_invalid, -INF);
        let log_nu =
            Tensor::cat(vec![norm.clone().expand([b, n]), n_r.log() + norm.clone()], 1).mask_fill(col_invalid, -INF);
        let mut u = Tensor::<2>::zeros([b, m + 1], &device);
        let mut v = Tensor::<2>::zeros([b, n + 1], &device);
        for _ in 0..self.num_iterations {
            u = log_mu.clone() - logsumexp(padded.clone() + v.unsqueeze_dim::<3>(1), 2).reshape([b, m + 1]);
            v = log_nu.clone() - logsumexp(padded.clone() + u.clone().unsqueeze_dim::<3>(2), 1).reshape([b, n + 1]);
        }
        padded + u.unsqueeze_dim::<3>(2) + v.unsqueeze_dim::<3>(1) - norm.unsqueeze_dim::<3>(2)
    }
}
