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
    /// Without gradients the iterations run fused on the host ([`log_sinkhorn_host`]).
    pub fn forward(&self, scores: Tensor<3>, row_masks: Tensor<2, Bool>, col_masks: Tensor<2, Bool>) -> Tensor<3> {
        if !scores.device().is_autodiff() {
            let [b, m, n] = scores.dims();
            let device = scores.device();
            let alpha = crate::nn::to_vec(self.alpha.val())[0];
            let rm: Vec<bool> = row_masks.into_data().convert::<bool>().try_into_vec::<bool>().unwrap_or_default();
            let cm: Vec<bool> = col_masks.into_data().convert::<bool>().try_into_vec::<bool>().unwrap_or_default();
            let out = log_sinkhorn_host(&crate::nn::to_vec(scores), b, m, n, &rm, &cm, alpha, self.num_iterations);
            return crate::nn::float_tensor(out, [b, m + 1, n + 1], &device);
        }
        self.forward_graph(scores, row_masks, col_masks)
    }

    /// The differentiable form (training).
    pub fn forward_graph(
        &self,
        scores: Tensor<3>,
        row_masks: Tensor<2, Bool>,
        col_masks: Tensor<2, Bool>,
    ) -> Tensor<3> {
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

/// Log-domain Sinkhorn of one batch on the host, in f32 with the graph path's operation order.
#[allow(clippy::too_many_arguments)]
pub fn log_sinkhorn_host(
    scores: &[f32],
    b: usize,
    m: usize,
    n: usize,
    rm: &[bool],
    cm: &[bool],
    alpha: f32,
    iters: usize,
) -> Vec<f32> {
    use rayon::prelude::*;
    let inf = INF as f32;
    let (m1, n1) = (m + 1, n + 1);
    let mut out = vec![0f32; b * m1 * n1];
    out.par_chunks_mut(m1 * n1).enumerate().for_each(|(bi, z)| {
        let row_ok = |i: usize| i == m || rm[bi * m + i];
        let col_ok = |j: usize| j == n || cm[bi * n + j];
        for i in 0..m1 {
            for j in 0..n1 {
                z[i * n1 + j] = if !row_ok(i) || !col_ok(j) {
                    -inf
                } else if i == m || j == n {
                    alpha
                } else {
                    scores[(bi * m + i) * n + j]
                };
            }
        }
        let nr = (0..m).filter(|&i| rm[bi * m + i]).count() as f32;
        let nc = (0..n).filter(|&j| cm[bi * n + j]).count() as f32;
        let norm = -(nr + nc).ln();
        let mu: Vec<f32> = (0..m1)
            .map(|i| {
                if !row_ok(i) {
                    -inf
                } else if i == m {
                    nc.ln() + norm
                } else {
                    norm
                }
            })
            .collect();
        let nu: Vec<f32> = (0..n1)
            .map(|j| {
                if !col_ok(j) {
                    -inf
                } else if j == n {
                    nr.ln() + norm
                } else {
                    norm
                }
            })
            .collect();
        let zt: Vec<f32> = (0..n1 * m1).map(|e| z[(e % m1) * n1 + e / m1]).collect();
        let mut u = vec![0f32; m1];
        let mut v = vec![0f32; n1];
        let lse = |row: &[f32], add: &[f32]| {
            let mx = row.iter().zip(add).map(|(a, b)| a + b).fold(f32::NEG_INFINITY, f32::max);
            let s: f32 = row.iter().zip(add).map(|(a, b)| (a + b - mx).exp()).sum();
            s.ln() + mx
        };
        for _ in 0..iters {
            for i in 0..m1 {
                u[i] = mu[i] - lse(&z[i * n1..(i + 1) * n1], &v);
            }
            for j in 0..n1 {
                v[j] = nu[j] - lse(&zt[j * m1..(j + 1) * m1], &u);
            }
        }
        for i in 0..m1 {
            for j in 0..n1 {
                z[i * n1 + j] = z[i * n1 + j] + u[i] + v[j] - norm;
            }
        }
    });
    out
}
