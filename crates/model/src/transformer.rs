//! Geometric Transformer (SPEC §5): interleaved sinusoidal embedding, geometric structure
//! embedding r_ij = proj_d(SinEmb(ρ_ij)) + max_m proj_a(SinEmb(α_ijm)), RPE self-attention
//! (score (q·k + q·p)/√d_h), sequential cross-attention (ref first, src sees the updated ref),
//! post-LayerNorm, ReLU feed-forward 2×, out_proj. Embedding indices are geometry (no gradient)
//! and are computed on the host in the reference's f32 formulas.

use crate::config::{AngleReduction, BlockKind, EmbeddingMode, GeoTransformerConfig};
use crate::nn::float_tensor;
use burn::module::Param;
use burn::nn::{LayerNorm, LayerNormConfig, Linear, LinearConfig};
use burn::prelude::*;
use burn::tensor::activation::{relu, softmax};
use rayon::prelude::*;

/// Interleaved sin/cos embedding (SPEC §5.1): channel 2i = sin(x·div_i), 2i+1 = cos(x·div_i).
#[derive(Module, Debug)]
pub struct SinusoidalEmbedding {
    /// (d/2) frequencies, a checkpoint buffer.
    pub div_term: Param<Tensor<1>>,
}

impl SinusoidalEmbedding {
    pub fn new(d: usize, device: &Device) -> Self {
        let div: Vec<f32> = (0..d / 2).map(|i| ((2 * i) as f32 * (-(10000f32.ln()) / d as f32)).exp()).collect();
        SinusoidalEmbedding { div_term: Param::from_tensor(float_tensor(div, [d / 2], device)).set_require_grad(false) }
    }

    /// (P,) indices → (P, d)
    pub fn forward(&self, x: Tensor<1>) -> Tensor<2> {
        let [p] = x.dims();
        let div = self.div_term.val().detach();
        let [h] = div.dims();
        let omegas = x.reshape([p, 1]) * div.reshape([1, h]); // (P, d/2)
        Tensor::stack::<3>(vec![omegas.clone().sin(), omegas.cos()], 2).reshape([p, 2 * h]).detach()
    }
}

#[derive(Module, Debug)]
pub struct GeometricStructureEmbedding {
    pub embedding: SinusoidalEmbedding,
    pub proj_d: Linear,
    pub proj_a: Linear,
    sigma_d: f64,
    sigma_a: f64,
    angle_k: usize,
    reduction_max: bool,
    tabulated: bool,
}

/// Table step of [`EmbeddingMode::Table`] in index units.
pub const TABLE_STEP: f32 = 1.0 / 512.0;

/// Distance and angle indices of one cloud (SPEC §5.2): ρ (N·N) and α (N·N·k), row-major.
pub struct EmbeddingIndices {
    pub n: usize,
    pub k: usize,
    pub d: Vec<f32>,
    pub a: Vec<f32>,
}

/// ‖a‖² − 2a·b + ‖b‖², clamped at 0 (GeoTransformer `pairwise_distance`). The dot product is
/// the fused multiply-add chain the reference's BLAS evaluates (matched on shared/ref: the
/// diagonal's rounding residue, which the sinusoidal embedding sees, is then identical).
pub fn pairwise_sq_distance(a: &[f32; 3], b: &[f32; 3]) -> f32 {
    let aa = a[0] * a[0] + a[1] * a[1] + a[2] * a[2];
    let bb = b[0] * b[0] + b[1] * b[1] + b[2] * b[2];
    let ab = a[2].mul_add(b[2], a[1].mul_add(b[1], a[0] * b[0]));
    (aa - 2.0 * ab + bb).max(0.0)
}

pub fn embedding_indices(points: &[[f32; 3]], sigma_d: f64, sigma_a: f64, k: usize) -> EmbeddingIndices {
    let n = points.len();
    let dist: Vec<f32> =
        (0..n * n).into_par_iter().map(|ij| pairwise_sq_distance(&points[ij / n], &points[ij % n]).sqrt()).collect();
    let sd = sigma_d as f32;
    let d: Vec<f32> = dist.iter().map(|&x| x / sd).collect();
    let factor_a = (180.0 / (sigma_a * std::f64::consts::PI)) as f32;
    let kk = k.min(n.saturating_sub(1));
    let a: Vec<f32> = (0..n)
        .into_par_iter()
        .flat_map_iter(|i| {
            let row = &dist[i * n..(i + 1) * n];
            let mut order: Vec<u32> = (0..n as u32).collect();
            order.sort_by(|&x, &y| row[x as usize].total_cmp(&row[y as usize]).then(x.cmp(&y)));
            let p = points[i];
            let knn: Vec<[f32; 3]> = order[1..=kk]
                .iter()
                .map(|&m| {
                    let q = points[m as usize];
                    [q[0] - p[0], q[1] - p[1], q[2] - p[2]]
                })
                .collect();
            let mut out = Vec::with_capacity(n * kk);
            for j in 0..n {
                let q = points[j];
                let w = [q[0] - p[0], q[1] - p[1], q[2] - p[2]];
                for u in &knn {
                    let c = [u[1] * w[2] - u[2] * w[1], u[2] * w[0] - u[0] * w[2], u[0] * w[1] - u[1] * w[0]];
                    let sin = (c[0] * c[0] + c[1] * c[1] + c[2] * c[2]).sqrt();
                    // a reduction starting from +0, as torch.sum: −0 would turn atan2 into π
                    let cos = 0.0 + u[0] * w[0] + u[1] * w[1] + u[2] * w[2];
                    out.push(sin.atan2(cos) * factor_a);
                }
            }
            out
        })
        .collect();
    EmbeddingIndices { n, k: kk, d, a }
}

impl GeometricStructureEmbedding {
    pub fn new(cfg: &GeoTransformerConfig, device: &Device) -> Self {
        let h = cfg.hidden_dim;
        GeometricStructureEmbedding {
            embedding: SinusoidalEmbedding::new(h, device),
            proj_d: LinearConfig::new(h, h).init(device),
            proj_a: LinearConfig::new(h, h).init(device),
            sigma_d: cfg.sigma_d,
            sigma_a: cfg.sigma_a,
            angle_k: cfg.angle_k,
            reduction_max: cfg.reduction_a == AngleReduction::Max,
            tabulated: cfg.embedding == EmbeddingMode::Table,
        }
    }

    /// `proj(SinEmb(x))` for many scalars x ≥ 0: exactly, or by interpolation in a table built
    /// for this call (rows at multiples of TABLE_STEP up to max x).
    fn embed(&self, x: &[f32], proj: &Linear, device: &Device) -> Tensor<2> {
        if !self.tabulated || x.is_empty() {
            return proj.forward(self.embedding.forward(float_tensor(x.to_vec(), [x.len()], device)));
        }
        let max = x.iter().copied().fold(0.0f32, f32::max);
        let rows = (max / TABLE_STEP).floor() as usize + 2;
        let grid: Vec<f32> = (0..rows).map(|i| i as f32 * TABLE_STEP).collect();
        let table = proj.forward(self.embedding.forward(float_tensor(grid, [rows], device)));
        let mut lo = Vec::with_capacity(x.len());
        let mut w = Vec::with_capacity(x.len());
        for &v in x {
            let t = v / TABLE_STEP;
            let i = (t.floor() as usize).min(rows - 2);
            lo.push(i as i64);
            w.push(t - i as f32);
        }
        let hi: Vec<i64> = lo.iter().map(|i| i + 1).collect();
        let n = x.len();
        let w = float_tensor(w, [n, 1], device);
        let a = table.clone().select(0, crate::nn::int_tensor(lo, [n], device));
        let b = table.select(0, crate::nn::int_tensor(hi, [n], device));
        a.clone() + (b - a) * w
    }

    /// (N, 3) superpoints → (N, N, d) embedding.
    pub fn forward(&self, points: &[[f32; 3]], device: &Device) -> Tensor<3> {
        let idx = embedding_indices(points, self.sigma_d, self.sigma_a, self.angle_k);
        self.forward_indices(&idx, device)
    }

    pub fn forward_indices(&self, idx: &EmbeddingIndices, device: &Device) -> Tensor<3> {
        if self.tabulated && !device.is_autodiff() && idx.k > 0 && self.reduction_max {
            return self.forward_indices_host(idx, device);
        }
        let (n, k) = (idx.n, idx.k);
        let d_emb = self.embed(&idx.d, &self.proj_d, device);
        let [_, h] = d_emb.dims();
        let out = d_emb.reshape([n, n, h]);
        if k == 0 {
            return out;
        }
        let mut acc: Option<Tensor<2>> = None;
        for m in 0..k {
            let col: Vec<f32> = idx.a.iter().skip(m).step_by(k).copied().collect();
            let e = self.embed(&col, &self.proj_a, device);
            acc = Some(match acc {
                None => e,
                Some(prev) if self.reduction_max => prev.max_pair(e),
                Some(prev) => prev + e,
            });
        }
        let mut a_emb = acc.expect("k > 0");
        if !self.reduction_max {
            a_emb = a_emb / k as f64;
        }
        out + a_emb.reshape([n, n, h])
    }
}

impl GeometricStructureEmbedding {
    /// Inference fast path of the table mode: tables on the device, interpolation and the max
    /// over angles fused in one host pass (no (N², d) temporaries); same numbers as the graph path.
    fn forward_indices_host(&self, idx: &EmbeddingIndices, device: &Device) -> Tensor<3> {
        let (n, k) = (idx.n, idx.k);
        let table = |x: &[f32], proj: &Linear| -> (Vec<f32>, usize, usize) {
            let max = x.iter().copied().fold(0.0f32, f32::max);
            let rows = (max / TABLE_STEP).floor() as usize + 2;
            let grid: Vec<f32> = (0..rows).map(|i| i as f32 * TABLE_STEP).collect();
            let t = proj.forward(self.embedding.forward(float_tensor(grid, [rows], device)));
            let [_, h] = t.dims();
            (crate::nn::to_vec(t), rows, h)
        };
        let (td, rd, h) = table(&idx.d, &self.proj_d);
        let (ta, ra, _) = table(&idx.a, &self.proj_a);
        let lerp = |t: &[f32], rows: usize, x: f32, out: &mut [f32], first: bool| {
            let u = x / TABLE_STEP;
            let i = (u.floor() as usize).min(rows - 2);
            let w = u - i as f32;
            let (a, b) = (&t[i * h..(i + 1) * h], &t[(i + 1) * h..(i + 2) * h]);
            for c in 0..h {
                let v = a[c] + (b[c] - a[c]) * w;
                out[c] = if first { v } else { out[c].max(v) };
            }
        };
        let mut out = vec![0f32; n * n * h];
        out.par_chunks_mut(h).enumerate().for_each_init(
            || vec![0f32; h],
            |buf, (ij, row)| {
                for m in 0..k {
                    lerp(&ta, ra, idx.a[ij * k + m], buf, m == 0);
                }
                lerp(&td, rd, idx.d[ij], row, true);
                for c in 0..h {
                    row[c] += buf[c];
                }
            },
        );
        float_tensor(out, [n, n, h], device)
    }
}

/// Multi-head attention, with the relative position term when `proj_p` is present.
#[derive(Module, Debug)]
pub struct MultiHeadAttention {
    pub proj_q: Linear,
    pub proj_k: Linear,
    pub proj_v: Linear,
    pub proj_p: Option<Linear>,
    num_heads: usize,
}

/// A positional input of an attention layer: raw features, stored transposed as Xᵀ (N, e, M), and
/// an optional affine map (W (e, d_pos), b) applied before the layer's `proj_p` (HOTR's L_self /
/// L_cross, SPEC §12.6). Transposed once so every layer multiplies without a copy.
pub struct Positional {
    pub xt: Tensor<3>,
    pub pre: Option<(Tensor<2>, Tensor<1>)>,
}

impl Positional {
    /// From X (N, M, e).
    pub fn plain(x: Tensor<3>) -> Self {
        Positional { xt: x.swap_dims(1, 2), pre: None }
    }
}

impl MultiHeadAttention {
    /// x_q (N, d), x_kv (M, d), pos (N, M, d) → (N, d)
    pub fn forward(&self, x_q: Tensor<2>, x_kv: Tensor<2>, pos: Option<Tensor<3>>) -> Tensor<2> {
        self.forward_positional(x_q, x_kv, pos.map(Positional::plain))
    }

    pub fn forward_positional(&self, x_q: Tensor<2>, x_kv: Tensor<2>, pos: Option<Positional>) -> Tensor<2> {
        let [n, d] = x_q.dims();
        let [m, _] = x_kv.dims();
        let h = self.num_heads;
        let c = d / h;
        let heads = |t: Tensor<2>, rows: usize| t.reshape([rows, h, c]).swap_dims(0, 1); // (H, rows, c)
        let q = heads(self.proj_q.forward(x_q), n);
        let k = heads(self.proj_k.forward(x_kv.clone()), m);
        let v = heads(self.proj_v.forward(x_kv), m);
        let mut scores = q.clone().matmul(k.swap_dims(1, 2)); // (H, N, M)
        if let (Some(pp), Some(pos)) = (&self.proj_p, pos) {
            // q_h·(W_p r + b_p)_h = (W_p,hᵀ q_h)·r + q_h·b_p,h: never materialise W_p r (N, M, d).
            // With a pre-map r = X·W₀ + b₀ the query is carried through W₀ too (cheaper than W₀·W_p).
            let wp = pp.weight.val(); // (d_in, d_out), y = x·W
            let [dr, _] = wp.dims();
            let wh = wp.reshape([dr, h, c]).swap_dims(0, 1); // (H, d_in, c)
            let mut qt = q.clone().matmul(wh.swap_dims(1, 2)); // (H, N, d_in)
            let mut qb: Option<Tensor<3>> =
                pp.bias.as_ref().map(|bp| (q.clone() * bp.val().reshape([h, 1, c])).sum_dim(2));
            if let Some((w0, b0)) = pos.pre {
                let [e, _] = w0.dims();
                let shift = (qt.clone() * b0.reshape([1, 1, dr])).sum_dim(2); // (H, N, 1)
                qb = Some(match qb {
                    Some(b) => b + shift,
                    None => shift,
                });
                qt = qt.reshape([h * n, dr]).matmul(w0.transpose()).reshape([h, n, e]);
            }
            let sp = qt.swap_dims(0, 1).matmul(pos.xt); // (N, H, e)·(N, e, M) → (N, H, M)
            let mut sp = sp.swap_dims(0, 1); // (H, N, M)
            if let Some(qb) = qb {
                sp = sp + qb;
            }
            scores = scores + sp;
        }
        let attn = softmax(scores / (c as f64).sqrt(), 2);
        attn.matmul(v).swap_dims(0, 1).reshape([n, d])
    }
}

#[derive(Module, Debug)]
pub struct AttentionLayer {
    pub attention: MultiHeadAttention,
    pub linear: Linear,
    pub norm: LayerNorm,
}

#[derive(Module, Debug)]
pub struct AttentionOutput {
    pub expand: Linear,
    pub squeeze: Linear,
    pub norm: LayerNorm,
}

/// One transformer layer: attention + residual + LN, then FFN + residual + LN.
#[derive(Module, Debug)]
pub struct TransformerLayer {
    pub attention: AttentionLayer,
    pub output: AttentionOutput,
}

impl TransformerLayer {
    pub fn new(d: usize, heads: usize, positional: bool, device: &Device) -> Self {
        let lin = |a, b| LinearConfig::new(a, b).init(device);
        TransformerLayer {
            attention: AttentionLayer {
                attention: MultiHeadAttention {
                    proj_q: lin(d, d),
                    proj_k: lin(d, d),
                    proj_v: lin(d, d),
                    proj_p: positional.then(|| lin(d, d)),
                    num_heads: heads,
                },
                linear: lin(d, d),
                norm: LayerNormConfig::new(d).init(device),
            },
            output: AttentionOutput {
                expand: lin(d, 2 * d),
                squeeze: lin(2 * d, d),
                norm: LayerNormConfig::new(d).init(device),
            },
        }
    }

    pub fn forward(&self, x: Tensor<2>, memory: Tensor<2>, pos: Option<Tensor<3>>) -> Tensor<2> {
        self.forward_positional(x, memory, pos.map(Positional::plain))
    }

    pub fn forward_positional(&self, x: Tensor<2>, memory: Tensor<2>, pos: Option<Positional>) -> Tensor<2> {
        let hdn = self.attention.attention.forward_positional(x.clone(), memory, pos);
        let y = self.attention.norm.forward(self.attention.linear.forward(hdn) + x);
        let z = self.output.squeeze.forward(relu(self.output.expand.forward(y.clone())));
        self.output.norm.forward(y + z)
    }
}

#[derive(Module, Debug)]
pub struct LayerStack {
    pub layers: Vec<TransformerLayer>,
}

#[derive(Module, Debug)]
pub struct GeometricTransformer {
    pub embedding: GeometricStructureEmbedding,
    pub in_proj: Linear,
    pub transformer: LayerStack,
    pub out_proj: Linear,
    blocks: Vec<bool>,
}

/// Transformer outputs of both clouds (before and after L2 normalisation).
pub struct TransformerOutput {
    pub ref_feats: Tensor<2>,
    pub src_feats: Tensor<2>,
    pub ref_feats_norm: Tensor<2>,
    pub src_feats_norm: Tensor<2>,
}

pub fn l2_normalize(x: Tensor<2>) -> Tensor<2> {
    // F.normalize: x / max(‖x‖, 1e-12)
    let n = x.clone().square().sum_dim(1).sqrt().clamp_min(1e-12);
    x / n
}

impl GeometricTransformer {
    pub fn new(cfg: &GeoTransformerConfig, device: &Device) -> Self {
        let h = cfg.hidden_dim;
        GeometricTransformer {
            embedding: GeometricStructureEmbedding::new(cfg, device),
            in_proj: LinearConfig::new(cfg.input_dim, h).init(device),
            transformer: LayerStack {
                layers: cfg
                    .blocks
                    .iter()
                    .map(|b| TransformerLayer::new(h, cfg.num_heads, *b == BlockKind::SelfAttention, device))
                    .collect(),
            },
            out_proj: LinearConfig::new(h, cfg.output_dim).init(device),
            blocks: cfg.blocks.iter().map(|b| *b == BlockKind::SelfAttention).collect(),
        }
    }

    pub fn forward(
        &self,
        ref_points: &[[f32; 3]],
        src_points: &[[f32; 3]],
        ref_feats: Tensor<2>,
        src_feats: Tensor<2>,
    ) -> TransformerOutput {
        let (mut a, mut b) = (0.0, 0.0);
        self.forward_timed(ref_points, src_points, ref_feats, src_feats, &mut a, &mut b)
    }

    /// [`Self::forward`] adding the seconds spent in the embedding and in attention.
    pub fn forward_timed(
        &self,
        ref_points: &[[f32; 3]],
        src_points: &[[f32; 3]],
        ref_feats: Tensor<2>,
        src_feats: Tensor<2>,
        embedding_s: &mut f64,
        attention_s: &mut f64,
    ) -> TransformerOutput {
        let device = ref_feats.device();
        let t = std::time::Instant::now();
        let ref_emb = self.embedding.forward(ref_points, &device);
        let src_emb = self.embedding.forward(src_points, &device);
        let _ = crate::nn::to_vec(src_emb.clone().slice([0..1, 0..1, 0..1]));
        *embedding_s += t.elapsed().as_secs_f64();
        let t = std::time::Instant::now();
        let mut r = self.in_proj.forward(ref_feats);
        let mut s = self.in_proj.forward(src_feats);
        for (layer, &is_self) in self.transformer.layers.iter().zip(&self.blocks) {
            if is_self {
                r = layer.forward(r.clone(), r, Some(ref_emb.clone()));
                s = layer.forward(s.clone(), s, Some(src_emb.clone()));
            } else {
                r = layer.forward(r, s.clone(), None);
                s = layer.forward(s, r.clone(), None);
            }
        }
        let r = self.out_proj.forward(r);
        let s = self.out_proj.forward(s);
        let _ = crate::nn::to_vec(s.clone().slice([0..1, 0..1]));
        *attention_s += t.elapsed().as_secs_f64();
        TransformerOutput {
            ref_feats_norm: l2_normalize(r.clone()),
            src_feats_norm: l2_normalize(s.clone()),
            ref_feats: r,
            src_feats: s,
        }
    }
}
