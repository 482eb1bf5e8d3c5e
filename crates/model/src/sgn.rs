//! SGNet's three modules (SPEC §12): salient superpoint augmentation (AUG, §12.3–12.4), the
//! high-level semantic encoder (HSE, §12.2) and the high-order transformer (HOTR, §12.5–12.7) with
//! feature fusion. Each is a switch; with all three off the model is GeoTransformer exactly.

use crate::nn::{float_tensor, int_tensor, to_vec};
use crate::transformer::{Positional, SinusoidalEmbedding, TransformerLayer};
use burn::module::Param;
use burn::nn::{Linear, LinearConfig};
use burn::prelude::*;
use burn::tensor::activation::relu;
use rayon::prelude::*;
use serde::{Deserialize, Serialize};
use sgnet_geom::iss::{iss_at, iss_keypoints, IssConfig};
use sgnet_geom::{grid_subsample, radius_search, squared_distance, CloudIndex, VoxelOrder};

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct HseConfig {
    /// d_t.
    pub dim: usize,
    pub heads: usize,
    /// Mega-point voxels as multiples of the superpoint voxel (SPEC A3).
    pub voxel_factors: [f64; 2],
}

impl Default for HseConfig {
    fn default() -> Self {
        HseConfig { dim: 1024, heads: 4, voxel_factors: [2.0, 4.0] }
    }
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct HotrConfig {
    /// Farthest anchors per token.
    pub k: usize,
    /// Layers, [self, cross] repeated.
    pub blocks: usize,
    pub heads: usize,
    /// Width d of the HO transformer.
    pub dim: usize,
    /// Width d_t of its output (fused into the superpoint features).
    pub out_dim: usize,
    /// Angle scale σ_a (degrees).
    pub sigma_a: f64,
    /// Scale σ_h of the saliency difference.
    pub sigma_h: f64,
}

impl Default for HotrConfig {
    fn default() -> Self {
        HotrConfig { k: 64, blocks: 6, heads: 4, dim: 1024, out_dim: 1024, sigma_a: 15.0, sigma_h: 1.0 }
    }
}

/// The switches of the paper's ablation table and the module settings (SPEC §12.9).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct SgnConfig {
    pub use_aug: bool,
    pub use_hse: bool,
    pub use_hotr: bool,
    pub iss: IssConfig,
    pub hse: HseConfig,
    pub hotr: HotrConfig,
}

impl Default for SgnConfig {
    fn default() -> Self {
        SgnConfig {
            use_aug: false,
            use_hse: false,
            use_hotr: false,
            iss: IssConfig::indoor(),
            hse: HseConfig::default(),
            hotr: HotrConfig::default(),
        }
    }
}

// ---------------------------------------------------------------------------------------------
// AUG (SPEC §12.3, PROPOSED "snap")

/// Superpoints after augmentation: coordinates N' and salient scores γ.
#[derive(Debug, Clone, PartialEq)]
pub struct Augmented {
    pub nodes: Vec<[f32; 3]>,
    pub gamma: Vec<f32>,
    /// Nodes moved onto a keypoint.
    pub snapped: usize,
    pub keypoints: usize,
}

/// ISS on the dense cloud; every keypoint goes to its nearest node; a node owning keypoints moves
/// to the one with the largest γ (ties: lowest index) and takes its γ; other nodes keep their
/// coordinate and get the ISS γ at it.
pub fn augment(dense: &[[f32; 3]], nodes: &[[f32; 3]], cfg: &IssConfig) -> Augmented {
    let iss = iss_keypoints(dense, cfg);
    let node_index = CloudIndex::new(nodes);
    let mut best: Vec<Option<(f32, usize)>> = vec![None; nodes.len()];
    for &kp in &iss.keypoints {
        let Some((n, _)) = node_index.nearest(&dense[kp]) else { continue };
        let g = iss.per_point[kp].gamma;
        let slot = &mut best[n as usize];
        if slot.is_none_or(|(bg, bi)| g > bg || (g == bg && kp < bi)) {
            *slot = Some((g, kp));
        }
    }
    let dense_index = CloudIndex::new(dense);
    let out: Vec<([f32; 3], f32)> = nodes
        .par_iter()
        .zip(best.par_iter())
        .map_init(Vec::new, |buf, (p, b)| match b {
            Some((g, kp)) => (dense[*kp], *g),
            None => (*p, iss_at(&dense_index, p, cfg, buf).gamma),
        })
        .collect();
    Augmented {
        snapped: best.iter().filter(|b| b.is_some()).count(),
        keypoints: iss.keypoints.len(),
        nodes: out.iter().map(|o| o.0).collect(),
        gamma: out.iter().map(|o| o.1).collect(),
    }
}

/// For every point, the index of its nearest node (SPEC §12.3: the decoder's first upsampling
/// after snapping, without the radius cut-off).
pub fn nearest_nodes(points: &[[f32; 3]], nodes: &[[f32; 3]]) -> Vec<u32> {
    let index = CloudIndex::new(nodes);
    points.par_iter().map(|p| index.nearest(p).map(|(j, _)| j).unwrap_or(0)).collect()
}

// ---------------------------------------------------------------------------------------------
// HSE (SPEC §12.2)

/// Linear → InstanceNorm (per cloud, per channel, over the given rows; affine) → ReLU.
#[derive(Module, Debug)]
pub struct EdgeMlp {
    pub linear: Linear,
    pub norm_weight: Param<Tensor<1>>,
    pub norm_bias: Param<Tensor<1>>,
}

impl EdgeMlp {
    pub fn new(d_in: usize, d_out: usize, device: &Device) -> Self {
        EdgeMlp {
            linear: LinearConfig::new(d_in, d_out).init(device),
            norm_weight: Param::from_tensor(Tensor::ones([d_out], device)),
            norm_bias: Param::from_tensor(Tensor::zeros([d_out], device)),
        }
    }
    pub fn forward(&self, x: Tensor<2>) -> Tensor<2> {
        let y = self.linear.forward(x);
        let mean = y.clone().mean_dim(0);
        let c = y - mean;
        let var = c.clone().square().mean_dim(0);
        let y =
            c / (var + 1e-5).sqrt() * self.norm_weight.val().unsqueeze_dim(0) + self.norm_bias.val().unsqueeze_dim(0);
        relu(y)
    }
}

#[derive(Module, Debug)]
pub struct SemanticEncoder {
    /// C_c → d_t when they differ (SPEC A7).
    pub in_proj: Option<Linear>,
    pub sa_sup: TransformerLayer,
    pub pool: Vec<EdgeMlp>,
    pub sa_mega: TransformerLayer,
    pub ca_mega: TransformerLayer,
    pub up: Vec<EdgeMlp>,
    superpoint_voxel: f64,
    superpoint_radius: f64,
    voxel_factors: [f64; 2],
}

/// One cloud's pooling pyramid above the superpoints.
struct MegaLevels {
    /// levels[0] = superpoints, [1] = first pooling, [2] = mega points
    points: Vec<Vec<[f32; 3]>>,
}

impl SemanticEncoder {
    pub fn new(
        cfg: &HseConfig,
        coarse_dim: usize,
        superpoint_voxel: f64,
        superpoint_radius: f64,
        device: &Device,
    ) -> Self {
        let d = cfg.dim;
        SemanticEncoder {
            in_proj: (coarse_dim != d).then(|| LinearConfig::new(coarse_dim, d).init(device)),
            sa_sup: TransformerLayer::new(d, cfg.heads, false, device),
            pool: (0..2).map(|_| EdgeMlp::new(2 * d, d, device)).collect(),
            sa_mega: TransformerLayer::new(d, cfg.heads, false, device),
            ca_mega: TransformerLayer::new(d, cfg.heads, false, device),
            up: (0..2).map(|_| EdgeMlp::new(2 * d, d, device)).collect(),
            superpoint_voxel,
            superpoint_radius,
            voxel_factors: cfg.voxel_factors,
        }
    }

    fn levels(&self, nodes: &[[f32; 3]]) -> MegaLevels {
        let l1 = grid_subsample(nodes, (self.superpoint_voxel * self.voxel_factors[0]) as f32, VoxelOrder::Reference);
        let l2 = grid_subsample(&l1, (self.superpoint_voxel * self.voxel_factors[1]) as f32, VoxelOrder::Reference);
        MegaLevels { points: vec![nodes.to_vec(), l1, l2] }
    }

    /// Max-pooling of `f` (at `fine`) onto `coarse`: f_i = MAX_j h(cat[f_j, f_j − f_centre(i)]).
    fn pool_step(&self, mlp: &EdgeMlp, f: Tensor<2>, fine: &[[f32; 3]], coarse: &[[f32; 3]], radius: f64) -> Tensor<2> {
        let device = f.device();
        let [_, d] = f.dims();
        let m = radius_search(coarse, &[coarse.len()], fine, &[fine.len()], radius as f32, 0);
        let index = CloudIndex::new(fine);
        let mut rows: Vec<Vec<u32>> =
            (0..m.rows).map(|i| m.row(i).iter().copied().filter(|&j| j != m.shadow).collect()).collect();
        for (i, r) in rows.iter_mut().enumerate() {
            if r.is_empty() {
                r.push(index.nearest(&coarse[i]).map(|x| x.0).unwrap_or(0));
            }
        }
        let h = rows.iter().map(Vec::len).max().unwrap_or(1);
        let (mut ej, mut ec, mut slot) = (Vec::new(), Vec::new(), vec![0i64; rows.len() * h]);
        for (i, r) in rows.iter().enumerate() {
            for (s, &j) in r.iter().enumerate() {
                slot[i * h + s] = ej.len() as i64;
                ej.push(j as i64);
                ec.push(r[0] as i64); // centre: the nearest finer point (SPEC A1)
            }
        }
        let e = ej.len();
        for (i, r) in rows.iter().enumerate() {
            for s in r.len()..h {
                slot[i * h + s] = e as i64; // the −∞ padding row
            }
        }
        let fj = f.clone().select(0, int_tensor(ej, [e], &device));
        let fc = f.select(0, int_tensor(ec, [e], &device));
        let edges = mlp.forward(Tensor::cat(vec![fj.clone(), fj - fc], 1));
        let padded = Tensor::cat(vec![edges, Tensor::full([1, d], -1e9, &device)], 0);
        padded
            .select(0, int_tensor(slot, [rows.len() * h], &device))
            .reshape([rows.len(), h, d])
            .max_dim(1)
            .reshape([rows.len(), d])
    }

    /// f_j ← h(cat[f_j, f_nearest-coarse(j)]).
    fn up_step(
        &self,
        mlp: &EdgeMlp,
        skip: Tensor<2>,
        coarse_f: Tensor<2>,
        fine: &[[f32; 3]],
        coarse: &[[f32; 3]],
    ) -> Tensor<2> {
        let device = skip.device();
        let nn: Vec<i64> = nearest_nodes(fine, coarse).into_iter().map(|x| x as i64).collect();
        let n = nn.len();
        let up = coarse_f.select(0, int_tensor(nn, [n], &device));
        mlp.forward(Tensor::cat(vec![skip, up], 1))
    }

    /// (superpoints, F̂) of both clouds → F̃ (N, d_t) of both.
    pub fn forward(
        &self,
        ref_nodes: &[[f32; 3]],
        src_nodes: &[[f32; 3]],
        ref_f: Tensor<2>,
        src_f: Tensor<2>,
    ) -> (Tensor<2>, Tensor<2>) {
        let proj = |x: Tensor<2>| match &self.in_proj {
            Some(l) => l.forward(x),
            None => x,
        };
        let (r0, s0) = (proj(ref_f), proj(src_f));
        let r0 = self.sa_sup.forward(r0.clone(), r0, None);
        let s0 = self.sa_sup.forward(s0.clone(), s0, None);
        let (lr, ls) = (self.levels(ref_nodes), self.levels(src_nodes));
        let radius = [self.superpoint_radius, 2.0 * self.superpoint_radius];
        let down = |x0: Tensor<2>, lv: &MegaLevels| {
            let x1 = self.pool_step(&self.pool[0], x0, &lv.points[0], &lv.points[1], radius[0]);
            let x2 = self.pool_step(&self.pool[1], x1.clone(), &lv.points[1], &lv.points[2], radius[1]);
            (x1, x2)
        };
        let (r1, r2) = down(r0.clone(), &lr);
        let (s1, s2) = down(s0.clone(), &ls);
        let r2 = self.sa_mega.forward(r2.clone(), r2, None);
        let s2 = self.sa_mega.forward(s2.clone(), s2, None);
        let r2 = self.ca_mega.forward(r2, s2.clone(), None);
        let s2 = self.ca_mega.forward(s2, r2.clone(), None);
        let upward = |x0: Tensor<2>, x1: Tensor<2>, x2: Tensor<2>, lv: &MegaLevels| {
            let u1 = self.up_step(&self.up[0], x1, x2, &lv.points[1], &lv.points[2]);
            self.up_step(&self.up[1], x0, u1, &lv.points[0], &lv.points[1])
        };
        (upward(r0, r1, r2, &lr), upward(s0, s1, s2, &ls))
    }
}

// ---------------------------------------------------------------------------------------------
// HOTR (SPEC §12.5–12.7)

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
    if s == 0.0 && d == 0.0 {
        0.0
    } else {
        s.atan2(d)
    }
}

fn sub(a: [f32; 3], b: [f32; 3]) -> [f32; 3] {
    [a[0] - b[0], a[1] - b[1], a[2] - b[2]]
}

/// Vertex angles (θ₁ at i, θ₂ at j, θ₃ at a) of the triangles (i, j, a ∈ A(i)) of one cloud, in
/// degrees: (N_c, N_c, K', 3) row-major.
pub fn triangle_angles(x: &[[f32; 3]], anchors: &[u32], kk: usize) -> Vec<f32> {
    let n = x.len();
    (0..n * n)
        .into_par_iter()
        .flat_map_iter(|ij| {
            let (i, j) = (ij / n, ij % n);
            anchors[i * kk..(i + 1) * kk].iter().flat_map(move |&a| vertex_angles(x[i], x[j], x[a as usize]))
        })
        .collect()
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

/// fused(s) = Linear(cat[F̂(s), F_o(s)]) with F_o(s) the mean over the tokens of node s (0 if none).
#[derive(Module, Debug)]
pub struct Fusion {
    pub linear: Linear,
}

impl Fusion {
    /// From scratch: PyTorch's default Linear initialisation (SPEC §13).
    pub fn new(coarse_dim: usize, ho_dim: usize, device: &Device) -> Self {
        Fusion { linear: LinearConfig::new(coarse_dim + ho_dim, coarse_dim).init(device) }
    }

    /// Warm start from a GeoTransformer checkpoint: W = [I | 0], b = 0 (SPEC A20), so the decoder
    /// first sees F̂ unchanged. (HOTR then gets gradients only once W's second block moves.)
    pub fn warm_start(coarse_dim: usize, ho_dim: usize, device: &Device) -> Self {
        let mut w = vec![0f32; (coarse_dim + ho_dim) * coarse_dim];
        for i in 0..coarse_dim {
            w[i * coarse_dim + i] = 1.0;
        }
        Fusion {
            linear: Linear {
                weight: Param::from_tensor(float_tensor(w, [coarse_dim + ho_dim, coarse_dim], device)),
                bias: Some(Param::from_tensor(Tensor::zeros([coarse_dim], device))),
            },
        }
    }

    /// `coarse` (N, C_c), `fo` (N_c, d_t) with token nodes `idx` → (N, C_c).
    pub fn forward(&self, coarse: Tensor<2>, fo: Tensor<2>, idx: &[u32]) -> Tensor<2> {
        let device = coarse.device();
        let [n, _] = coarse.dims();
        let nc = idx.len();
        let mut count = vec![0f32; n];
        for &s in idx {
            count[s as usize] += 1.0;
        }
        let mut a = vec![0f32; n * nc];
        for (m, &s) in idx.iter().enumerate() {
            a[s as usize * nc + m] = 1.0 / count[s as usize];
        }
        let per_node = float_tensor(a, [n, nc], &device).matmul(fo);
        self.linear.forward(Tensor::cat(vec![coarse, per_node], 1))
    }
}
