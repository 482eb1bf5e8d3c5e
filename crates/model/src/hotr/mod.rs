//! SGNet's high-order transformer (HOTR, SPEC §12.5–12.7): tokens are the top candidate
//! superpoint correspondences, anchors the K farthest tokens, and the positional input of a token
//! pair is the max over anchors of triangle-angle embeddings. The angle table is interpolated on
//! the host (with the winning rows gathered in the graph when training); the host kernels are in
//! `kernels`.

use crate::nn::{float_tensor, int_tensor, to_vec};
use crate::transformer::{Positional, SinusoidalEmbedding, TransformerLayer};
use burn::nn::{Linear, LinearConfig};
use burn::prelude::*;
use rayon::prelude::*;
use sgnet_geom::squared_distance;

mod host;
mod kernels;
mod tape;
use host::PosKernel;
use kernels::{angle_lookup, block_table, block_table_by, TrainKernel};
pub use kernels::{atan2_upper, triangle_angles, vector_angle};
pub use tape::PositionalTape;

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
    geometry: bool,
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
            geometry: cfg.geometry,
        }
    }

    /// The triangle-geometry tensors (W_k, b_k, L_self, L_cross, every layer's proj_p) set to
    /// `fresh`'s, a newly initialised module of the same configuration: the restart of a path that
    /// starved to zero (issue 31), the rest of the trained module kept.
    pub fn reinit_geometry(&mut self, fresh: HighOrderTransformer) {
        self.angle_proj = fresh.angle_proj;
        self.l_self = fresh.l_self;
        self.l_cross = fresh.l_cross;
        for (l, f) in self.layers.iter_mut().zip(fresh.layers) {
            l.attention.attention.proj_p = f.attention.attention.proj_p;
        }
    }

    /// SinEmb(θ/σ_a) on the θ grid of [`ANGLE_STEP_DEG`]: (rows, d), the input of every W_k.
    fn angle_embedding(&self, device: &Device) -> (Tensor<2>, usize) {
        let rows = (180.0 / ANGLE_STEP_DEG).round() as usize + 2;
        let scale = (1.0 / self.sigma_a) as f32;
        let grid: Vec<f32> = (0..rows).map(|b| b as f32 * ANGLE_STEP_DEG * scale).collect();
        (self.embedding.forward(float_tensor(grid, [rows], device)), rows)
    }

    /// The three angle tables T_k = SinEmb(θ/σ_a)·W_k + b_k on that grid, each (rows, d).
    fn angle_tables(&self, device: &Device) -> (Vec<Tensor<2>>, usize) {
        let (emb, rows) = self.angle_embedding(device);
        (self.tables_of(&emb), rows)
    }

    fn tables_of(&self, emb: &Tensor<2>) -> Vec<Tensor<2>> {
        self.angle_proj.iter().map(|l| l.forward(emb.clone())).collect()
    }

    /// g_k(i, j) = max_{a ∈ A(i)} [SinEmb(θ_k/σ_a)·W_k + b_k] by table interpolation, each
    /// (N_c², d): the plain form, for inspection and tests, without gradients (training uses
    /// [`Self::positional_inputs_graph`], inference [`Self::positional_inputs_host`]).
    pub fn triangle_embeddings(
        &self,
        x: &[[f32; 3]],
        anchors: &[u32],
        kk: usize,
        device: &Device,
    ) -> TriangleEmbeddings {
        let n = x.len();
        let angles = triangle_angles(x, anchors, kk);
        let (tables, rows) = self.angle_tables(device);
        let host: Vec<Vec<f32>> = tables.iter().map(|t| to_vec(t.clone().detach())).collect();
        let d = host[0].len() / rows;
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
        TriangleEmbeddings { g }
    }

    /// Training form of the positional inputs, the same values as [`Self::positional_inputs_host`]
    /// with gradients to W_k: the winning (row, weight) of every (i, k, channel, j) is found on the
    /// host (`TrainKernel`), and the two table rows are gathered and interpolated in the graph,
    /// already in the transposed (N, k·d, N) layout. Two gathers per cloud from the stacked
    /// tables; Σ_k is a sum over the k axis and the Δ of the three kinds is one difference.
    pub fn positional_inputs_graph(
        &self,
        p: &[[f32; 3]],
        q: &[[f32; 3]],
        anchors: &[u32],
        kk: usize,
        device: &Device,
    ) -> [Tensor<3>; 3] {
        let n = p.len();
        let (tables, rows) = self.angle_tables(device);
        let d = tables[0].dims()[1];
        if n == 0 || kk == 0 {
            let z = |e: usize| Tensor::zeros([n, e, n], device);
            return [z(d), z(d), z(3 * d)];
        }
        let blocked: Vec<Vec<f32>> = tables.iter().map(|t| block_table(&to_vec(t.clone().detach()), rows, d)).collect();
        // values and slopes (T[r + 1] − T[r]) of the stacked tables, flat: a row r ≤ rows − 2 never
        // reaches across into the next table, so the slope rows at the seams are never read
        let stacked = Tensor::cat(tables, 0);
        let slopes = Tensor::cat(
            vec![
                stacked.clone().slice([1..3 * rows, 0..d]) - stacked.clone().slice([0..3 * rows - 1, 0..d]),
                Tensor::zeros([1, d], device),
            ],
            0,
        )
        .reshape([3 * rows * d]);
        let values = stacked.reshape([3 * rows * d]);
        let per_cloud = |x: &[[f32; 3]]| -> Tensor<4> {
            let (lo, w, _) = TrainKernel { x, anchors, kk, rows, d, blocked: &blocked }.winners();
            let shape = [n * 3 * d * n];
            // flat index ((t·rows + lo)·d + c) into the stacked tables, from the (i, t, c, j) order
            let flat = lo.iter().enumerate().map(|(o, &lo)| {
                let (t, c) = (o / (d * n) % 3, o / n % d);
                ((t * rows + usize::from(lo)) * d + c) as i64
            });
            let ix = int_tensor(flat.collect(), shape, device);
            let w = float_tensor(w, shape, device);
            // value + slope·w, the host kernels' arithmetic
            (values.clone().select(0, ix.clone()) + slopes.clone().select(0, ix) * w).reshape([n, 3, d, n])
        };
        let (es, er) = (per_cloud(p), per_cloud(q));
        let sum = |e: Tensor<4>| e.sum_dim(1).reshape([n, d, n]);
        let delta = ((es.clone() - er.clone()) / self.sigma_h).reshape([n, 3 * d, n]);
        [sum(es), sum(er), delta]
    }

    /// Inference form of the positional inputs: Σ_k g^src_k, Σ_k g^ref_k and cat_k[(g^src_k −
    /// g^ref_k)/σ_h], built on the host directly in the transposed (N, e, N) layout, one query row
    /// at a time (peak memory: the three outputs). Same arithmetic as `triangle_embeddings`, bit for
    /// bit; the tables are blocked by 32 channels and read one (angle kind, block) at a time, so that
    /// the max over anchors streams from L2 cache (~460 KB of (value, slope) rows).
    pub fn positional_inputs_host(
        &self,
        p: &[[f32; 3]],
        q: &[[f32; 3]],
        anchors: &[u32],
        kk: usize,
        device: &Device,
    ) -> [Tensor<3>; 3] {
        let n = p.len();
        let (tables, rows) = self.angle_tables(device);
        let tables: Vec<Vec<f32>> = tables.into_iter().map(to_vec).collect();
        let d = tables[0].len() / rows;
        let blocked: Vec<Vec<f32>> = tables.iter().map(|t| block_table_by(t, rows, d, host::CB)).collect();
        let inv_h = (1.0 / self.sigma_h) as f32;
        let (len, dlen) = (n * d * n, n * 3 * d * n);
        let (gs, gr, dl) = if n > 0 && kk > 0 {
            let kernel = PosKernel { p, q, anchors, kk, rows, d, inv_h, tables: &blocked };
            // every element is written by its row's kernel: no zero fill of the ~40 MB first
            let (mut gs, mut gr, mut dl) = (Vec::with_capacity(len), Vec::with_capacity(len), Vec::with_capacity(dlen));
            gs.spare_capacity_mut()[..len]
                .par_chunks_mut(d * n)
                .zip(gr.spare_capacity_mut()[..len].par_chunks_mut(d * n))
                .zip(dl.spare_capacity_mut()[..dlen].par_chunks_mut(3 * d * n))
                .enumerate()
                .for_each_init(Vec::new, |look, (i, ((gs_i, gr_i), dl_i))| kernel.row(i, look, gs_i, gr_i, dl_i));
            // SAFETY: `PosKernel::row` writes all of its row's d·N, d·N and 3d·N elements.
            unsafe {
                gs.set_len(len);
                gr.set_len(len);
                dl.set_len(dlen);
            }
            (gs, gr, dl)
        } else {
            (vec![0f32; len], vec![0f32; len], vec![0f32; dlen])
        };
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
        let (r, s, _) = self.forward_with_tape(ref_nodes, src_nodes, ref_h, src_h, ref_idx, src_idx, false);
        (r, s)
    }

    /// [`Self::forward`], and with `taped` on an autodiff device (training) the positional inputs
    /// enter as leaves ([`Self::positional_inputs_taped`]): the returned tape must then be applied
    /// after the backward ([`PositionalTape::register`]) for W_k, b_k to get their gradient.
    #[allow(clippy::too_many_arguments)]
    pub fn forward_with_tape(
        &self,
        ref_nodes: &[[f32; 3]],
        src_nodes: &[[f32; 3]],
        ref_h: Tensor<2>,
        src_h: Tensor<2>,
        ref_idx: &[u32],
        src_idx: &[u32],
        taped: bool,
    ) -> (Tensor<2>, Tensor<2>, Option<PositionalTape>) {
        let device = ref_h.device();
        let q: Vec<[f32; 3]> = ref_idx.iter().map(|&r| ref_nodes[r as usize]).collect();
        let p: Vec<[f32; 3]> = src_idx.iter().map(|&s| src_nodes[s as usize]).collect();
        // L_self and L_cross are folded into each layer's proj_p (Positional::pre), so the
        // (N_c², d) projections ḡ are never formed (SPEC §12.6 complexity note).
        let mut tape = None;
        let geometry = self.geometry.then(|| {
            let (anchors, kk) = farthest_anchors(&p, &q, self.k);
            if device.is_autodiff() && taped {
                let (x, t) = self.positional_inputs_taped(&p, &q, &anchors, kk, &device);
                tape = Some(t);
                x
            } else if device.is_autodiff() {
                self.positional_inputs_graph(&p, &q, &anchors, kk, &device)
            } else {
                self.positional_inputs_host(&p, &q, &anchors, kk, &device)
            }
        });
        let lin = |l: &Linear| {
            (
                l.weight.val(),
                l.bias.as_ref().map(|b| b.val()).unwrap_or_else(|| Tensor::zeros([l.weight.dims()[1]], &device)),
            )
        };
        let (ws, bs) = lin(&self.l_self);
        let (wc, bc) = lin(&self.l_cross);
        let pos = |xt: Option<&Tensor<3>>, w: &Tensor<2>, b: &Tensor<1>| {
            xt.map(|xt| Positional { xt: xt.clone(), pre: Some((w.clone(), b.clone())) })
        };
        let [g_src, g_ref, delta] = match &geometry {
            Some([a, b, c]) => [Some(a), Some(b), Some(c)],
            None => [None, None, None],
        };
        let ix = |v: &[u32]| int_tensor(v.iter().map(|&x| x as i64).collect(), [v.len()], &device);
        let mut xs = self.in_proj.forward(src_h.select(0, ix(src_idx)));
        let mut xr = self.in_proj.forward(ref_h.select(0, ix(ref_idx)));
        for (l, layer) in self.layers.iter().enumerate() {
            if l % 2 == 0 {
                xs = layer.forward_positional(xs.clone(), xs, pos(g_src, &ws, &bs));
                xr = layer.forward_positional(xr.clone(), xr, pos(g_ref, &ws, &bs));
            } else {
                // ref queries see −Δ: L_cross(−Δ) = −Δ·W + b
                xr = layer.forward_positional(xr, xs.clone(), pos(delta, &(-wc.clone()), &bc));
                xs = layer.forward_positional(xs, xr.clone(), pos(delta, &wc, &bc));
            }
        }
        (self.out_proj.forward(xr), self.out_proj.forward(xs), tape)
    }
}
