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
    pub num_iterations: usize,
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
        log_sinkhorn_graph(scores, self.alpha.val(), row_masks, col_masks, self.num_iterations)
    }
}

/// The Sinkhorn as a tensor graph (autodiff through every iteration), α a (1) tensor.
pub fn log_sinkhorn_graph(
    scores: Tensor<3>,
    alpha: Tensor<1>,
    row_masks: Tensor<2, Bool>,
    col_masks: Tensor<2, Bool>,
    num_iterations: usize,
) -> Tensor<3> {
    {
        let [b, m, n] = scores.dims();
        let device = scores.device();
        let alpha = alpha.reshape([1, 1, 1]);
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
        for _ in 0..num_iterations {
            u = log_mu.clone() - logsumexp(padded.clone() + v.unsqueeze_dim::<3>(1), 2).reshape([b, m + 1]);
            v = log_nu.clone() - logsumexp(padded.clone() + u.clone().unsqueeze_dim::<3>(2), 1).reshape([b, n + 1]);
        }
        padded + u.unsqueeze_dim::<3>(2) + v.unsqueeze_dim::<3>(1) - norm.unsqueeze_dim::<3>(2)
    }
}

/// The Sinkhorn of one batch on the host: the scaling-domain iteration in f64 (same updates as the
/// log domain; agrees with the graph to ~1e-6), falling back to the f32 log-domain iteration in
/// the graph's operation order where the scalings would leave the f64 range.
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
    let (m1, n1) = (m + 1, n + 1);
    let mut out = vec![0f32; b * m1 * n1];
    out.par_chunks_mut(m1 * n1).enumerate().for_each(|(bi, z)| {
        let p = Problem { scores, bi, m, n, rm, cm, alpha, iters };
        #[cfg(target_arch = "x86_64")]
        {
            if std::arch::is_x86_feature_detected!("avx512f") {
                // SAFETY: the feature was detected at run time.
                return unsafe { p.solve_avx512(z) };
            }
            if std::arch::is_x86_feature_detected!("avx2") {
                // SAFETY: the feature was detected at run time.
                return unsafe { p.solve_avx2(z) };
            }
        }
        p.solve(z)
    });
    out
}

/// Training form of [`log_sinkhorn_host`]: the output and, for a given ∂L/∂output (same shape),
/// ∂L/∂scores (B, M, N) and ∂L/∂α — exact reverse mode through the unrolled iterations, on the
/// host in f64, ~100× cheaper than differentiating the graph of 2·iters log-sum-exps. None when
/// a problem leaves the f64 scaling range (the caller then uses the graph path).
#[allow(clippy::too_many_arguments)]
pub fn log_sinkhorn_host_vjp(
    scores: &[f32],
    b: usize,
    m: usize,
    n: usize,
    rm: &[bool],
    cm: &[bool],
    alpha: f32,
    iters: usize,
    grad_out: &[f32],
) -> Option<(Vec<f32>, Vec<f32>, f64)> {
    use rayon::prelude::*;
    let (m1, n1) = (m + 1, n + 1);
    if iters == 0 {
        return None;
    }
    let per: Vec<Option<(Vec<f32>, Vec<f32>)>> = (0..b)
        .into_par_iter()
        .map(|bi| {
            let p = Problem { scores, bi, m, n, rm, cm, alpha, iters };
            let sc = p.scaling()?;
            let (mut z, mut gz) = (vec![0f32; m1 * n1], vec![0f32; m1 * n1]);
            p.write_output(&sc, &mut z);
            p.vjp(&sc, &grad_out[bi * m1 * n1..(bi + 1) * m1 * n1], &mut gz);
            Some((z, gz))
        })
        .collect();
    let mut out = Vec::with_capacity(b * m1 * n1);
    let mut g_scores = vec![0f32; b * m * n];
    let mut g_alpha = 0f64;
    for (bi, r) in per.into_iter().enumerate() {
        let (z, gz) = r?;
        out.extend_from_slice(&z);
        for i in 0..m1 {
            for j in 0..n1 {
                let v = gz[i * n1 + j];
                if i == m || j == n {
                    g_alpha += v as f64;
                } else {
                    g_scores[(bi * m + i) * n + j] = v;
                }
            }
        }
    }
    Some((out, g_scores, g_alpha))
}

/// One batch entry of [`log_sinkhorn_host`].
struct Problem<'a> {
    scores: &'a [f32],
    bi: usize,
    m: usize,
    n: usize,
    rm: &'a [bool],
    cm: &'a [bool],
    alpha: f32,
    iters: usize,
}

/// The scaling-domain iterates of one problem over its valid rows and columns (dustbins last).
struct Scaling {
    rows: Vec<usize>,
    cols: Vec<usize>,
    k: Vec<f64>,
    rmax: Vec<f32>,
    mu: Vec<f64>,
    nu: Vec<f64>,
    alphas: Vec<f64>,
    betas: Vec<f64>,
    log_norm: f64,
}

/// e^x for x ≤ 0 (log-sum-exp terms), branch-free so that it vectorises: Cody–Waite reduction
/// x = k·ln2 + r and a degree-6 polynomial (Cephes expf coefficients, ~1 ulp). Inputs below −87
/// give ~1e-38 instead of smaller values (no effect next to the row maximum's e⁰ = 1).
#[inline(always)]
fn exp_neg(x: f32) -> f32 {
    let x = x.clamp(-87.0, 0.0);
    let k = (x * std::f32::consts::LOG2_E + 0.5).floor();
    let r = x - k * 0.693_359_4 - k * -2.121_944_4e-4;
    let mut p = 1.987_569_1e-4f32;
    p = p * r + 1.398_2e-3;
    p = p * r + 8.333_452e-3;
    p = p * r + 4.166_579_6e-2;
    p = p * r + 1.666_666_5e-1;
    p = p * r + 0.5;
    let y = p * r * r + r + 1.0;
    y * f32::from_bits(((k as i32 + 127) as u32) << 23)
}

/// out[r] = log Σ_c exp(x[c·R + r] + add[c]) for r < R: the log-sum-exp of every row of a
/// column-major block at once, so the inner loops run along contiguous memory with no horizontal
/// reductions. Per row the terms are summed in c order, as a row-wise loop would.
#[inline(always)]
fn lse_many(x: &[f32], rows: usize, add: &[f32], mx: &mut [f32], acc: &mut [f32], out: &mut [f32]) {
    mx.fill(f32::NEG_INFINITY);
    for (c, &a) in add.iter().enumerate() {
        for (m, &v) in mx.iter_mut().zip(&x[c * rows..(c + 1) * rows]) {
            let t = v + a;
            *m = if t > *m { t } else { *m };
        }
    }
    acc.fill(0.0);
    for (c, &a) in add.iter().enumerate() {
        for ((s, &v), &m) in acc.iter_mut().zip(&x[c * rows..(c + 1) * rows]).zip(mx.iter()) {
            *s += exp_neg(v + a - m);
        }
    }
    for ((o, &s), &m) in out.iter_mut().zip(acc.iter()).zip(mx.iter()) {
        *o = s.ln() + m;
    }
}

impl Problem<'_> {
    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx512f")]
    fn solve_avx512(&self, z: &mut [f32]) {
        self.solve(z)
    }

    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx2")]
    fn solve_avx2(&self, z: &mut [f32]) {
        self.solve(z)
    }

    #[inline(always)]
    fn solve(&self, z: &mut [f32]) {
        if !self.solve_scaling(z) {
            self.solve_log(z)
        }
    }

    /// The same iteration in the scaling domain: with K = exp(Z − rowmax) and α = e^{u+rowmax},
    /// β = e^v, the updates are α = μ / Kβ and β = ν / Kᵀα — two f64 mat-vecs per iteration
    /// instead of two full passes of exponentials, so it is ~10× faster. Mathematically equal to
    /// the log-domain updates; None when the scalings leave the f64 range, which needs score
    /// spreads above ~700 (then the log domain runs instead). Keeps every iterate for the VJP.
    #[inline(always)]
    fn scaling(&self) -> Option<Scaling> {
        let Problem { scores, bi, m, n, rm, cm, alpha, iters } = *self;
        let rows: Vec<usize> = (0..=m).filter(|&i| i == m || rm[bi * m + i]).collect();
        let cols: Vec<usize> = (0..=n).filter(|&j| j == n || cm[bi * n + j]).collect();
        let (r, c) = (rows.len(), cols.len());
        let (nr, nc) = ((r - 1) as f64, (c - 1) as f64);
        if r == 1 || c == 1 {
            return None;
        }
        let score = |i: usize, j: usize| if i == m || j == n { alpha } else { scores[(bi * m + i) * n + j] };
        // K over the valid rows and columns only (row-major r × c); masked entries contribute 0
        let mut k = vec![0f64; r * c];
        let mut rmax = vec![0f32; r];
        for (a, &i) in rows.iter().enumerate() {
            let mx = cols.iter().map(|&j| score(i, j)).fold(f32::NEG_INFINITY, f32::max);
            rmax[a] = mx;
            for (b, &j) in cols.iter().enumerate() {
                k[a * c + b] = exp_neg(score(i, j) - mx) as f64;
            }
        }
        let norm = 1.0 / (nr + nc);
        let mu: Vec<f64> = (0..r).map(|a| if a == r - 1 { nc * norm } else { norm }).collect();
        let nu: Vec<f64> = (0..c).map(|b| if b == c - 1 { nr * norm } else { norm }).collect();
        // alphas[t] = α^{t+1}; betas[t] = β^t (β^0 = 1)
        let mut alphas = vec![0f64; iters * r];
        let mut betas = vec![1f64; (iters + 1) * c];
        for t in 0..iters {
            let (prev, rest) = betas.split_at_mut((t + 1) * c);
            let be = &prev[t * c..];
            let al = &mut alphas[t * r..(t + 1) * r];
            for a in 0..r {
                let row = &k[a * c..(a + 1) * c];
                al[a] = mu[a] / row.iter().zip(be).map(|(x, y)| x * y).sum::<f64>();
            }
            let kt_a = &mut rest[..c];
            kt_a.fill(0.0);
            for a in 0..r {
                let w = al[a];
                for (s, &x) in kt_a.iter_mut().zip(&k[a * c..(a + 1) * c]) {
                    *s += x * w;
                }
            }
            for b in 0..c {
                kt_a[b] = nu[b] / kt_a[b];
            }
        }
        if !alphas.iter().chain(&betas).all(|x| x.is_finite() && *x > 0.0) {
            return None;
        }
        Some(Scaling { rows, cols, k, rmax, mu, nu, alphas, betas, log_norm: norm.ln() })
    }

    /// Z + u + v − norm with u = ln α − rowmax, v = ln β; masked entries at −INF.
    fn write_output(&self, sc: &Scaling, z: &mut [f32]) {
        let Problem { scores, bi, m, n, alpha, iters, .. } = *self;
        let (r, c) = (sc.rows.len(), sc.cols.len());
        let al = &sc.alphas[(iters - 1) * r..iters * r];
        let lb: Vec<f64> = sc.betas[iters * c..].iter().map(|x| x.ln()).collect();
        z.fill(-INF as f32);
        for (a, &i) in sc.rows.iter().enumerate() {
            let ua = al[a].ln() - sc.rmax[a] as f64 - sc.log_norm;
            for (b, &j) in sc.cols.iter().enumerate() {
                let zij = if i == m || j == n { alpha } else { scores[(bi * m + i) * n + j] };
                z[i * (n + 1) + j] = (zij as f64 + ua + lb[b]) as f32;
            }
        }
    }

    #[inline(always)]
    fn solve_scaling(&self, z: &mut [f32]) -> bool {
        if self.iters == 0 {
            return false;
        }
        match self.scaling() {
            Some(sc) => {
                self.write_output(&sc, z);
                true
            }
            None => false,
        }
    }

    /// Reverse mode through the unrolled iterations (the reference differentiates the same
    /// 100 updates with autograd): given G = ∂L/∂out, returns ∂L/∂Z over the padded matrix.
    /// With A^t = K·α^t·β^{t−1}/μ (row softmax) and B^t = K·α^t·β^t/ν (column softmax), the
    /// adjoints run gu −= B^t·gv, gv ← −A^tᵀ·gu, and ∂L/∂Z = G − K ⊙ Σ_t (α^t y^tᵀ + p^t β^{t−1}ᵀ).
    fn vjp(&self, sc: &Scaling, grad_out: &[f32], gz: &mut [f32]) {
        let Problem { n, iters, .. } = *self;
        let (r, c) = (sc.rows.len(), sc.cols.len());
        let n1 = n + 1;
        let g = |a: usize, b: usize| grad_out[sc.rows[a] * n1 + sc.cols[b]] as f64;
        let mut gu: Vec<f64> = (0..r).map(|a| (0..c).map(|b| g(a, b)).sum()).collect();
        let mut gv: Vec<f64> = (0..c).map(|b| (0..r).map(|a| g(a, b)).sum()).collect();
        let mut acc = vec![0f64; r * c];
        let (mut y, mut p) = (vec![0f64; c], vec![0f64; r]);
        for t in (0..iters).rev() {
            let al = &sc.alphas[t * r..(t + 1) * r];
            let be = &sc.betas[(t + 1) * c..(t + 2) * c];
            let be_prev = &sc.betas[t * c..(t + 1) * c];
            for b in 0..c {
                y[b] = be[b] * gv[b] / sc.nu[b];
            }
            for a in 0..r {
                let row = &sc.k[a * c..(a + 1) * c];
                gu[a] -= al[a] * row.iter().zip(&y).map(|(x, w)| x * w).sum::<f64>();
                p[a] = al[a] * gu[a] / sc.mu[a];
            }
            gv.fill(0.0);
            for a in 0..r {
                let (row, acc_row) = (&sc.k[a * c..(a + 1) * c], &mut acc[a * c..(a + 1) * c]);
                let (xa, pa) = (al[a], p[a]);
                for b in 0..c {
                    gv[b] -= row[b] * pa;
                    acc_row[b] += xa * y[b] + pa * be_prev[b];
                }
            }
            for b in 0..c {
                gv[b] *= be_prev[b];
            }
            gu.fill(0.0);
        }
        gz.fill(0.0);
        for (a, &i) in sc.rows.iter().enumerate() {
            for (b, &j) in sc.cols.iter().enumerate() {
                gz[i * n1 + j] = (g(a, b) - sc.k[a * c + b] * acc[a * c + b]) as f32;
            }
        }
    }

    #[inline(always)]
    fn solve_log(&self, z: &mut [f32]) {
        let Problem { scores, bi, m, n, rm, cm, alpha, iters } = *self;
        let inf = INF as f32;
        let (m1, n1) = (m + 1, n + 1);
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
        let k = m1.max(n1);
        let (mut mx, mut acc, mut l) = (vec![0f32; k], vec![0f32; k], vec![0f32; k]);
        for _ in 0..iters {
            // rows of Z (lse over j) from Zᵀ, columns of Z (lse over i) from Z
            lse_many(&zt, m1, &v, &mut mx[..m1], &mut acc[..m1], &mut l[..m1]);
            for i in 0..m1 {
                u[i] = mu[i] - l[i];
            }
            lse_many(z, n1, &u, &mut mx[..n1], &mut acc[..n1], &mut l[..n1]);
            for j in 0..n1 {
                v[j] = nu[j] - l[j];
            }
        }
        for i in 0..m1 {
            for j in 0..n1 {
                z[i * n1 + j] = z[i * n1 + j] + u[i] + v[j] - norm;
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn vectorised_exp_is_within_two_ulp_of_libm() {
        let mut worst = 0f64;
        for i in 0..=870_000 {
            let x = -(i as f32) * 1e-4;
            let (a, b) = (exp_neg(x) as f64, (x as f64).exp());
            worst = worst.max(((a - b) / b).abs());
        }
        assert!(worst < 2.4e-7, "max relative error {worst}");
        assert_eq!(exp_neg(0.0), 1.0);
        assert!(exp_neg(-1e12) < 1e-37);
    }

    #[test]
    fn scaling_domain_equals_the_log_domain() {
        // 2 problems, 40 × 50 with masks, scores spread over ±8 (fine-matching range)
        let (b, m, n) = (2, 40, 50);
        let scores: Vec<f32> = (0..b * m * n).map(|e| ((e * 7919) % 1601) as f32 * 0.01 - 8.0).collect();
        let rm: Vec<bool> = (0..b * m).map(|e| e % 7 != 3).collect();
        let cm: Vec<bool> = (0..b * n).map(|e| e % 5 != 1).collect();
        for bi in 0..b {
            let p = Problem { scores: &scores, bi, m, n, rm: &rm, cm: &cm, alpha: 0.7314, iters: 100 };
            let (mut fast, mut slow) = (vec![0f32; (m + 1) * (n + 1)], vec![0f32; (m + 1) * (n + 1)]);
            assert!(p.solve_scaling(&mut fast));
            p.solve_log(&mut slow);
            let mut worst = 0f32;
            for i in 0..=m {
                for j in 0..=n {
                    let ok = (i == m || rm[bi * m + i]) && (j == n || cm[bi * n + j]);
                    if ok {
                        worst = worst.max((fast[i * (n + 1) + j] - slow[i * (n + 1) + j]).abs());
                    } else {
                        assert!(fast[i * (n + 1) + j] < -1e11);
                    }
                }
            }
            assert!(worst < 2e-5, "problem {bi}: max |Δ| {worst}");
        }
    }

    #[test]
    fn lse_matches_the_direct_sum() {
        let row: Vec<f32> = (0..37).map(|i| ((i * 7919) % 101) as f32 * 0.13 - 6.0).collect();
        let add: Vec<f32> = (0..37).map(|i| ((i * 104_729) % 53) as f32 * 0.05).collect();
        let direct = {
            let m = row.iter().zip(&add).map(|(a, b)| (a + b) as f64).fold(f64::NEG_INFINITY, f64::max);
            row.iter().zip(&add).map(|(a, b)| ((a + b) as f64 - m).exp()).sum::<f64>().ln() + m
        };
        // one row as a 1-row column-major block
        let (mut mx, mut acc, mut out) = ([0f32], [0f32], [0f32]);
        lse_many(&row, 1, &add, &mut mx, &mut acc, &mut out);
        assert!((out[0] as f64 - direct).abs() < 2e-6);
    }
}
