//! SGNet's high-order transformer (HOTR, SPEC §12.5–12.7): tokens are the top candidate
//! superpoint correspondences, anchors the K farthest tokens, and the positional input of a token
//! pair is the max over anchors of triangle-angle embeddings. The angle table is interpolated on
//! the host (with the winning rows gathered in the graph when training).

use crate::nn::{float_tensor, int_tensor, to_vec};
use crate::transformer::{Positional, SinusoidalEmbedding, TransformerLayer};
use burn::nn::{Linear, LinearConfig};
use burn::prelude::*;
use rayon::prelude::*;
use sgnet_geom::squared_distance;

pub use crate::sgn::HotrConfig;

/// The K farthest tokens of each token (SPEC §12.5): D(i, m) = ½(‖p_i − p_m‖ + ‖q_i − q_m‖), m ≠ i,
/// ties lower index. Row-major (N_c, K') with K' = min(K, N_c − 1).
pub fn farthest_anchors(p: &[[f32; 3]], q: &[[f32; 3]], k: usize) -> (Vec<u32>, usize) {
    let n = p.len();
    let kk = k.min(n.saturating_sub(1));
    let rows: Vec<Vec<u32>> = (0..n)
        .into_par_iter()
        .map(|i| {
            let mut d: Vec<(f32, u32)> = (0..n)
                .filter(|&m| m != i)
                .map(|m| {
                    (0.5 * (squared_distance(&p[i], &p[m]).sqrt() + squared_distance(&q[i], &q[m]).sqrt()), m as u32)
                })
                .collect();
            d.sort_by(|a, b| b.0.total_cmp(&a.0).then(a.1.cmp(&b.1)));
            d.into_iter().take(kk).map(|x| x.1).collect()
        })
        .collect();
    (rows.into_iter().flatten().collect(), kk)
}

/// ∠(u, v) = atan2(‖u × v‖, u·v) ∈ [0, π], 0 for zero-length vectors.
pub fn vector_angle(u: [f32; 3], v: [f32; 3]) -> f32 {
    let c = [u[1] * v[2] - u[2] * v[1], u[2] * v[0] - u[0] * v[2], u[0] * v[1] - u[1] * v[0]];
    let s = (c[0] * c[0] + c[1] * c[1] + c[2] * c[2]).sqrt();
    let d = 0.0 + u[0] * v[0] + u[1] * v[1] + u[2] * v[2];
    atan2_upper(s, d)
}

/// atan(t) ≈ t·P(t²) on [0, 1]: least-squares minimax fit of degree 15, within 1.1e-7 rad in f32.
const ATAN_POLY: [f32; 8] = [
    0.999_999_34,
    -0.333_298_56,
    0.199_464_92,
    -0.139_082_25,
    0.096_410_915,
    -0.055_896_37,
    0.021_851_39,
    -0.004_051_247_6,
];

/// atan2(y, x) for y ≥ 0 (the upper half plane, where every vector angle lies): octant reduction
/// and [`ATAN_POLY`], without libm's call (the triangle angles of HOTR are millions per pass).
/// Within 5e-7 rad (two f32 steps at π) of `f32::atan2`; 0 at the origin.
#[inline(always)]
pub fn atan2_upper(y: f32, x: f32) -> f32 {
    let ax = x.abs();
    let swap = y > ax;
    let (num, den) = if swap { (ax, y) } else { (y, ax) };
    let t = if den > 0.0 { num / den } else { 0.0 };
    let t2 = t * t;
    let mut p = ATAN_POLY[7];
    for &c in ATAN_POLY[..7].iter().rev() {
        p = p * t2 + c;
    }
    let a = t * p;
    let a = if swap { std::f32::consts::FRAC_PI_2 - a } else { a };
    if x < 0.0 {
        std::f32::consts::PI - a
    } else {
        a
    }
}

fn sub(a: [f32; 3], b: [f32; 3]) -> [f32; 3] {
    [a[0] - b[0], a[1] - b[1], a[2] - b[2]]
}

/// Vertex angles (θ₁ at i, θ₂ at j, θ₃ at a) of the triangles (i, j, a ∈ A(i)) of one cloud, in
/// degrees: (N_c, N_c, K', 3) row-major.
pub fn triangle_angles(x: &[[f32; 3]], anchors: &[u32], kk: usize) -> Vec<f32> {
    let n = x.len();
    // filled in place, a row i per task: a flat_map collect concatenated per-thread pieces
    let mut out = vec![0f32; n * n * kk * 3];
    if kk > 0 {
        out.par_chunks_mut(n * kk * 3).enumerate().for_each(|(i, row)| {
            let anchors = &anchors[i * kk..(i + 1) * kk];
            for (j, o) in row.chunks_exact_mut(kk * 3).enumerate() {
                for (s, &a) in anchors.iter().enumerate() {
                    o[3 * s..3 * s + 3].copy_from_slice(&vertex_angles(x[i], x[j], x[a as usize]));
                }
            }
        });
    }
    out
}

/// (θ₁, θ₂, θ₃) in degrees of the triangle (x_i, x_j, x_a).
#[inline]
fn vertex_angles(xi: [f32; 3], xj: [f32; 3], xa: [f32; 3]) -> [f32; 3] {
    [
        vector_angle(sub(xa, xi), sub(xj, xi)).to_degrees(),
        vector_angle(sub(xa, xj), sub(xi, xj)).to_degrees(),
        vector_angle(sub(xi, xa), sub(xj, xa)).to_degrees(),
    ]
}

/// Channels per block of the host triangle-embedding kernel (one AVX-512 register).
const CB: usize = 16;

/// Table (rows, d) → blocks [d/CB][rows][value CB | slope CB], channels padded with zeros.
fn block_table(t: &[f32], rows: usize, d: usize) -> Vec<f32> {
    let nb = d.div_ceil(CB);
    let mut out = vec![0f32; nb * rows * 2 * CB];
    for b in 0..nb {
        for r in 0..rows {
            let o = &mut out[(b * rows + r) * 2 * CB..][..2 * CB];
            for c in 0..CB.min(d - b * CB) {
                let ch = b * CB + c;
                let x0 = t[r * d + ch];
                // the last row has no successor; it is never the lower row of an interpolation
                let x1 = if r + 1 < rows { t[(r + 1) * d + ch] } else { x0 };
                o[c] = x0;
                o[CB + c] = x1 - x0;
            }
        }
    }
    out
}

/// Table row and weight of an angle (degrees).
#[inline]
fn angle_lookup(theta: f32, rows: usize) -> (u32, f32) {
    let u = theta / ANGLE_STEP_DEG;
    let lo = (u.floor() as usize).min(rows - 2);
    (lo as u32, u - lo as f32)
}

/// Channel-wise max over the anchors of the interpolated table rows of one channel block.
#[inline(always)]
fn max_over(tab: &[f32], lk: &[(u32, f32)]) -> [f32; CB] {
    // four independent accumulators hide the latency of the max chain; max is exact, so the
    // grouping does not change the result
    let mut v = [[f32::NEG_INFINITY; CB]; 4];
    let mut chunks = lk.chunks_exact(4);
    for ch in &mut chunks {
        for a in 0..4 {
            max_step(&mut v[a], tab, ch[a]);
        }
    }
    for &x in chunks.remainder() {
        max_step(&mut v[0], tab, x);
    }
    let mut out = v[0];
    for a in 1..4 {
        for c in 0..CB {
            out[c] = if v[a][c] > out[c] { v[a][c] } else { out[c] };
        }
    }
    out
}

#[inline(always)]
fn max_step(v: &mut [f32; CB], tab: &[f32], (lo, w): (u32, f32)) {
    let r: &[f32; 2 * CB] = tab[lo as usize * 2 * CB..][..2 * CB].try_into().expect("block row");
    for c in 0..CB {
        let e = r[c] + r[CB + c] * w;
        // not f32::max: its NaN rule costs a compare and blend per step (no NaN reaches here)
        v[c] = if e > v[c] { e } else { v[c] };
    }
}

/// The per-query-row work of `positional_inputs_host`.
struct PosKernel<'a> {
    p: &'a [[f32; 3]],
    q: &'a [[f32; 3]],
    anchors: &'a [u32],
    kk: usize,
    rows: usize,
    d: usize,
    inv_h: f32,
    tables: &'a [Vec<f32>],
}

impl PosKernel<'_> {
    fn row(&self, i: usize, look: &mut Vec<(u32, f32)>, gs: &mut [f32], gr: &mut [f32], dl: &mut [f32]) {
        #[cfg(target_arch = "x86_64")]
        {
            if std::arch::is_x86_feature_detected!("avx512f") {
                // SAFETY: the feature was detected at run time.
                return unsafe { self.row_avx512(i, look, gs, gr, dl) };
            }
            if std::arch::is_x86_feature_detected!("avx2") {
                // SAFETY: the feature was detected at run time.
                return unsafe { self.row_avx2(i, look, gs, gr, dl) };
            }
        }
        self.row_generic(i, look, gs, gr, dl)
    }

    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx512f")]
    fn row_avx512(&self, i: usize, look: &mut Vec<(u32, f32)>, gs: &mut [f32], gr: &mut [f32], dl: &mut [f32]) {
        self.row_generic(i, look, gs, gr, dl)
    }

    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx2")]
    fn row_avx2(&self, i: usize, look: &mut Vec<(u32, f32)>, gs: &mut [f32], gr: &mut [f32], dl: &mut [f32]) {
        self.row_generic(i, look, gs, gr, dl)
    }

    /// Lookups of row i: look[((cloud·3 + t)·N + j)·K + s]; then per channel block and key j the
    /// max over the anchors, written transposed (channel-major, key-minor).
    #[inline(always)]
    fn row_generic(&self, i: usize, look: &mut Vec<(u32, f32)>, gs: &mut [f32], gr: &mut [f32], dl: &mut [f32]) {
        let (n, kk, d, rows) = (self.p.len(), self.kk, self.d, self.rows);
        let anchors = &self.anchors[i * kk..(i + 1) * kk];
        look.resize(6 * n * kk, (0, 0.0));
        for (cloud, x) in [self.p, self.q].into_iter().enumerate() {
            for j in 0..n {
                for (s, &a) in anchors.iter().enumerate() {
                    let th = vertex_angles(x[i], x[j], x[a as usize]);
                    for t in 0..3 {
                        look[((cloud * 3 + t) * n + j) * kk + s] = angle_lookup(th[t], rows);
                    }
                }
            }
        }
        for b in 0..d.div_ceil(CB) {
            let (c0, width) = (b * CB, CB.min(d - b * CB));
            let tabs: [&[f32]; 3] = std::array::from_fn(|t| &self.tables[t][b * rows * 2 * CB..][..rows * 2 * CB]);
            for j in 0..n {
                let (mut ss, mut sr) = ([0f32; CB], [0f32; CB]);
                for t in 0..3 {
                    let vs = max_over(tabs[t], &look[(t * n + j) * kk..][..kk]);
                    let vr = max_over(tabs[t], &look[((3 + t) * n + j) * kk..][..kk]);
                    for c in 0..width {
                        // Σ_t in the order ((0 + g₁) + g₂) + g₃, as the graph path
                        ss[c] += vs[c];
                        sr[c] += vr[c];
                        dl[(t * d + c0 + c) * n + j] = (vs[c] - vr[c]) * self.inv_h;
                    }
                }
                for c in 0..width {
                    gs[(c0 + c) * n + j] = ss[c];
                    gr[(c0 + c) * n + j] = sr[c];
                }
            }
        }
    }
}

/// One (i, j) of a triangle embedding: channel maxima and the winning (table row, weight).
/// Training form of the triangle-embedding max: per (i, j) and angle kind, the flat table index
/// (row·d + channel) and interpolation weight of the winning anchor of every channel (first
/// maximum on ties, as the strict `>` of the inference kernels).
struct ArgmaxKernel<'a> {
    angles: &'a [f32],
    kk: usize,
    rows: usize,
    d: usize,
    /// `block_table` layout per angle kind.
    blocked: &'a [Vec<f32>],
}

impl ArgmaxKernel<'_> {
    fn run(&self, ij: usize, look: &mut Vec<(u32, f32)>, idx: [&mut [i64]; 3], wts: [&mut [f32]; 3]) {
        #[cfg(target_arch = "x86_64")]
        {
            if std::arch::is_x86_feature_detected!("avx512f") {
                // SAFETY: the feature was detected at run time.
                return unsafe { self.run_avx512(ij, look, idx, wts) };
            }
            if std::arch::is_x86_feature_detected!("avx2") {
                // SAFETY: the feature was detected at run time.
                return unsafe { self.run_avx2(ij, look, idx, wts) };
            }
        }
        self.run_generic(ij, look, idx, wts)
    }

    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx512f")]
    fn run_avx512(&self, ij: usize, look: &mut Vec<(u32, f32)>, idx: [&mut [i64]; 3], wts: [&mut [f32]; 3]) {
        self.run_generic(ij, look, idx, wts)
    }

    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx2")]
    fn run_avx2(&self, ij: usize, look: &mut Vec<(u32, f32)>, idx: [&mut [i64]; 3], wts: [&mut [f32]; 3]) {
        self.run_generic(ij, look, idx, wts)
    }

    #[inline(always)]
    fn run_generic(&self, ij: usize, look: &mut Vec<(u32, f32)>, idx: [&mut [i64]; 3], wts: [&mut [f32]; 3]) {
        let (kk, d, rows) = (self.kk, self.d, self.rows);
        look.resize(kk, (0, 0.0));
        for (t, (out_i, out_w)) in idx.into_iter().zip(wts).enumerate() {
            for (s, l) in look.iter_mut().enumerate() {
                *l = angle_lookup(self.angles[(ij * kk + s) * 3 + t], rows);
            }
            // channel blocks of the (value, slope) table: fixed-width loops that vectorise
            for b in 0..d.div_ceil(CB) {
                let tab = &self.blocked[t][b * rows * 2 * CB..(b + 1) * rows * 2 * CB];
                let mut v = [f32::NEG_INFINITY; CB];
                let mut best = [0u32; CB];
                for (s, &(lo, w)) in look.iter().enumerate() {
                    let r: &[f32; 2 * CB] = tab[lo as usize * 2 * CB..][..2 * CB].try_into().expect("block row");
                    let code = s as u32;
                    for c in 0..CB {
                        let e = r[c] + r[CB + c] * w;
                        let m = e > v[c];
                        v[c] = if m { e } else { v[c] };
                        best[c] = if m { code } else { best[c] };
                    }
                }
                for c in 0..CB.min(d - b * CB) {
                    let (lo, w) = look[best[c] as usize];
                    out_i[b * CB + c] = (lo as usize * d + b * CB + c) as i64;
                    out_w[b * CB + c] = w;
                }
            }
        }
    }
}

/// Table step of the angle embedding (degrees, SPEC §12.6).
pub const ANGLE_STEP_DEG: f32 = 0.1;

#[derive(Module, Debug)]
pub struct HighOrderTransformer {
    pub in_proj: Linear,
    pub embedding: SinusoidalEmbedding,
    /// W^A_k, k = 1, 2, 3 (shared by both clouds and all layers).
    pub angle_proj: Vec<Linear>,
    pub l_self: Linear,
    pub l_cross: Linear,
    pub layers: Vec<TransformerLayer>,
    pub out_proj: Linear,
    k: usize,
    sigma_a: f64,
    sigma_h: f64,
}

/// Triangle embeddings g_k of one cloud, k = 1..3, each (N_c², d).
pub struct TriangleEmbeddings {
    pub g: Vec<Tensor<2>>,
}

impl HighOrderTransformer {
    pub fn new(cfg: &HotrConfig, in_dim: usize, device: &Device) -> Self {
        let d = cfg.dim;
        let lin = |a, b| LinearConfig::new(a, b).init(device);
        HighOrderTransformer {
            in_proj: lin(in_dim, d),
            embedding: SinusoidalEmbedding::new(d, device),
            angle_proj: (0..3).map(|_| lin(d, d)).collect(),
            l_self: lin(d, d),
            l_cross: lin(3 * d, d),
            layers: (0..cfg.blocks).map(|_| TransformerLayer::new(d, cfg.heads, true, device)).collect(),
            out_proj: lin(d, cfg.out_dim),
            k: cfg.k,
            sigma_a: cfg.sigma_a,
            sigma_h: cfg.sigma_h,
        }
    }

    /// g_k(i, j) = max_{a ∈ A(i)} [SinEmb(θ_k/σ_a)·W_k + b_k] by table interpolation: the max is
    /// taken on the host; with gradients on, the chosen (row, weight) per channel is gathered from
    /// the table in the graph so that W_k receives the gradient of the maximum.
    pub fn triangle_embeddings(
        &self,
        x: &[[f32; 3]],
        anchors: &[u32],
        kk: usize,
        device: &Device,
    ) -> TriangleEmbeddings {
        let n = x.len();
        let angles = triangle_angles(x, anchors, kk);
        let rows = (180.0 / ANGLE_STEP_DEG).round() as usize + 2;
        let scale = (1.0 / self.sigma_a) as f32;
        let grid: Vec<f32> = (0..rows).map(|b| b as f32 * ANGLE_STEP_DEG * scale).collect();
        let emb = self.embedding.forward(float_tensor(grid, [rows], device));
        let tables: Vec<Tensor<2>> = (0..3).map(|t| self.angle_proj[t].forward(emb.clone())).collect();
        let d = tables[0].dims()[1];
        // gradients wanted: an autodiff device (non-leaf tensors do not report require_grad)
        if !device.is_autodiff() || kk == 0 {
            let host: Vec<Vec<f32>> = tables.iter().map(|t| to_vec(t.clone())).collect();
            let g = (0..3)
                .map(|t| {
                    let per: Vec<Vec<f32>> = (0..n * n)
                        .into_par_iter()
                        .map(|ij| {
                            let mut v = vec![if kk == 0 { 0.0 } else { f32::NEG_INFINITY }; d];
                            for s in 0..kk {
                                let (lo, w) = angle_lookup(angles[(ij * kk + s) * 3 + t], rows);
                                let lo = lo as usize;
                                let (r0, r1) = (&host[t][lo * d..(lo + 1) * d], &host[t][(lo + 1) * d..(lo + 2) * d]);
                                for c in 0..d {
                                    let e = r0[c] + (r1[c] - r0[c]) * w;
                                    v[c] = if e > v[c] { e } else { v[c] };
                                }
                            }
                            v
                        })
                        .collect();
                    float_tensor(per.into_iter().flatten().collect(), [n * n, d], device)
                })
                .collect();
            return TriangleEmbeddings { g };
        }
        // with gradients: the winning (row, weight) per (i, j, channel) on the host, then the
        // two table rows gathered and interpolated in the graph so that W_k gets the gradient
        let host: Vec<Vec<f32>> = tables.iter().map(|t| to_vec(t.clone().detach())).collect();
        let mut idx = vec![vec![0i64; n * n * d]; 3];
        let mut wts = vec![vec![0f32; n * n * d]; 3];
        {
            let [i0, i1, i2] = &mut idx[..] else { unreachable!() };
            let [w0, w1, w2] = &mut wts[..] else { unreachable!() };
            let blocked: Vec<Vec<f32>> = host.iter().map(|t| block_table(t, rows, d)).collect();
            let k = ArgmaxKernel { angles: &angles, kk, rows, d, blocked: &blocked };
            i0.par_chunks_mut(d)
                .zip(i1.par_chunks_mut(d))
                .zip(i2.par_chunks_mut(d))
                .zip(w0.par_chunks_mut(d).zip(w1.par_chunks_mut(d)).zip(w2.par_chunks_mut(d)))
                .enumerate()
                .for_each_init(Vec::new, |look, (ij, (((a, b), c), ((x, y), z)))| {
                    k.run(ij, look, [a, b, c], [x, y, z])
                });
        }
        let g = (0..3)
            .map(|t| {
                let table = tables[t].clone();
                let lower = table.clone().reshape([rows * d]);
                let upper = table.slice([1..rows, 0..d]).reshape([(rows - 1) * d]);
                let ix = int_tensor(std::mem::take(&mut idx[t]), [n * n * d], device);
                let w = float_tensor(std::mem::take(&mut wts[t]), [n * n * d], device);
                let a = lower.select(0, ix.clone());
                let b = upper.select(0, ix);
                (a.clone() + (b - a) * w).reshape([n * n, d])
            })
            .collect();
        TriangleEmbeddings { g }
    }

    /// Inference form of the positional inputs: Σ_k g^src_k, Σ_k g^ref_k and cat_k[(g^src_k −
    /// g^ref_k)/σ_h], built on the host directly in the transposed (N, e, N) layout, one query row
    /// at a time (peak memory: the three outputs). Same arithmetic as `triangle_embeddings`, bit for
    /// bit; the tables are blocked by 16 channels so that the 64-anchor max streams from L2 cache
    /// (the (value, slope) rows of one block for the three angles fit in ~0.7 MB).
    pub fn positional_inputs_host(
        &self,
        p: &[[f32; 3]],
        q: &[[f32; 3]],
        anchors: &[u32],
        kk: usize,
        device: &Device,
    ) -> [Tensor<3>; 3] {
        let n = p.len();
        let rows = (180.0 / ANGLE_STEP_DEG).round() as usize + 2;
        let scale = (1.0 / self.sigma_a) as f32;
        let grid: Vec<f32> = (0..rows).map(|b| b as f32 * ANGLE_STEP_DEG * scale).collect();
        let emb = self.embedding.forward(float_tensor(grid, [rows], device));
        let tables: Vec<Vec<f32>> = (0..3).map(|t| to_vec(self.angle_proj[t].forward(emb.clone()))).collect();
        let d = tables[0].len() / rows;
        let blocked: Vec<Vec<f32>> = tables.iter().map(|t| block_table(t, rows, d)).collect();
        let inv_h = (1.0 / self.sigma_h) as f32;
        let mut gs = vec![0f32; n * d * n];
        let mut gr = vec![0f32; n * d * n];
        let mut dl = vec![0f32; n * 3 * d * n];
        if n > 0 && kk > 0 {
            let kernel = PosKernel { p, q, anchors, kk, rows, d, inv_h, tables: &blocked };
            gs.par_chunks_mut(d * n)
                .zip(gr.par_chunks_mut(d * n))
                .zip(dl.par_chunks_mut(3 * d * n))
                .enumerate()
                .for_each_init(Vec::new, |look, (i, ((gs_i, gr_i), dl_i))| kernel.row(i, look, gs_i, gr_i, dl_i));
        }
        [
            float_tensor(gs, [n, d, n], device),
            float_tensor(gr, [n, d, n], device),
            float_tensor(dl, [n, 3 * d, n], device),
        ]
    }

    /// Tokens = candidate correspondences (ref node r_m, src node s_m) with features H (before L2
    /// normalisation) → F_o of the ref and src side, (N_c, d_t) each.
    pub fn forward(
        &self,
        ref_nodes: &[[f32; 3]],
        src_nodes: &[[f32; 3]],
        ref_h: Tensor<2>,
        src_h: Tensor<2>,
        ref_idx: &[u32],
        src_idx: &[u32],
    ) -> (Tensor<2>, Tensor<2>) {
        let device = ref_h.device();
        let n = ref_idx.len();
        let q: Vec<[f32; 3]> = ref_idx.iter().map(|&r| ref_nodes[r as usize]).collect();
        let p: Vec<[f32; 3]> = src_idx.iter().map(|&s| src_nodes[s as usize]).collect();
        let (anchors, kk) = farthest_anchors(&p, &q, self.k);
        let d = self.in_proj.weight.dims()[1];
        // L_self and L_cross are folded into each layer's proj_p (Positional::pre), so the
        // (N_c², d) projections ḡ are never formed (SPEC §12.6 complexity note).
        let [g_src, g_ref, delta] = if device.is_autodiff() {
            let gs = self.triangle_embeddings(&p, &anchors, kk, &device);
            let gr = self.triangle_embeddings(&q, &anchors, kk, &device);
            let tr = |t: Tensor<2>, e: usize| t.reshape([n, n, e]).swap_dims(1, 2);
            let sh = self.sigma_h;
            let delta: Vec<Tensor<2>> = (0..3).map(|k| (gs.g[k].clone() - gr.g[k].clone()) / sh).collect();
            [
                tr(gs.g[0].clone() + gs.g[1].clone() + gs.g[2].clone(), d),
                tr(gr.g[0].clone() + gr.g[1].clone() + gr.g[2].clone(), d),
                tr(Tensor::cat(delta, 1), 3 * d),
            ]
        } else {
            self.positional_inputs_host(&p, &q, &anchors, kk, &device)
        };
        let lin = |l: &Linear| {
            (
                l.weight.val(),
                l.bias.as_ref().map(|b| b.val()).unwrap_or_else(|| Tensor::zeros([l.weight.dims()[1]], &device)),
            )
        };
        let (ws, bs) = lin(&self.l_self);
        let (wc, bc) = lin(&self.l_cross);
        let pos =
            |xt: Tensor<3>, w: &Tensor<2>, b: &Tensor<1>| Some(Positional { xt, pre: Some((w.clone(), b.clone())) });
        let ix = |v: &[u32]| int_tensor(v.iter().map(|&x| x as i64).collect(), [v.len()], &device);
        let mut xs = self.in_proj.forward(src_h.select(0, ix(src_idx)));
        let mut xr = self.in_proj.forward(ref_h.select(0, ix(ref_idx)));
        for (l, layer) in self.layers.iter().enumerate() {
            if l % 2 == 0 {
                xs = layer.forward_positional(xs.clone(), xs, pos(g_src.clone(), &ws, &bs));
                xr = layer.forward_positional(xr.clone(), xr, pos(g_ref.clone(), &ws, &bs));
            } else {
                // ref queries see −Δ: L_cross(−Δ) = −Δ·W + b
                xr = layer.forward_positional(xr, xs.clone(), pos(delta.clone(), &(-wc.clone()), &bc));
                xs = layer.forward_positional(xs, xr.clone(), pos(delta.clone(), &wc, &bc));
            }
        }
        (self.out_proj.forward(xr), self.out_proj.forward(xs))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_polynomial_atan2_follows_libm() {
        // a deterministic sweep of the upper half plane, every magnitude from 1e-6 to 1e3
        let mut worst = 0f32;
        let mut st = 17u64;
        for _ in 0..200_000 {
            st = st.wrapping_mul(6364136223846793005).wrapping_add(1442695040888963407);
            let a = (st >> 40) as f32 / (1u64 << 24) as f32 * std::f32::consts::PI;
            let r = 10f32.powf(((st >> 8) & 0xffff) as f32 / 65535.0 * 9.0 - 6.0);
            let (y, x) = (r * a.sin(), r * a.cos());
            worst = worst.max((atan2_upper(y, x) - y.atan2(x)).abs());
        }
        assert!(worst < 5e-7, "{worst}");
        for (y, x) in [(0.0, 0.0), (0.0, 1.0), (0.0, -1.0), (1.0, 0.0), (1.0, 1.0), (1.0, -1.0), (3.0, -1e-9)] {
            assert!((atan2_upper(y, x) - f32::atan2(y, x)).abs() < 5e-7, "({y}, {x})");
        }
        assert_eq!(vector_angle([0.0; 3], [1.0, 0.0, 0.0]), 0.0);
    }
}
