//! The training form of HOTR's positional inputs with a host backward (SPEC §12.6, issue 31 §5):
//! the values of [`HighOrderTransformer::positional_inputs_graph`] computed on the host and handed
//! to the graph as leaves, and their gradient carried to the angle projections W_k, b_k by hand
//! after the backward pass. The graph form gathers 4 × N²·3d table entries and its backward
//! scatters them one by one (burn-flex's N-d select update divides per element); here the
//! gradient of each table entry is summed on the host in parallel and the projection's
//! gradient is one small product, ∂W_k = Embᵀ·∂T_k, ∂b_k = Σ_rows ∂T_k.

use super::kernels::{block_table, TrainKernel};
use super::HighOrderTransformer;
use crate::nn::{float_tensor, to_vec};
use burn::module::ParamId;
use burn::optim::GradientsParams;
use burn::prelude::*;
use burn::tensor::Gradients;
use rayon::prelude::*;

/// What the backward of the leaf positional inputs needs: the leaves, each cloud's winning table
/// entry and weight per (i, k, channel, j), and the angle embedding of the table grid.
#[derive(Debug, Clone)]
pub struct PositionalTape {
    /// Σ_k g^src_k, Σ_k g^ref_k, cat_k (g^src_k − g^ref_k)/σ_h: (N, d, N), (N, d, N), (N, 3d, N).
    leaves: [Tensor<3>; 3],
    /// Per cloud (src, ref): the lower table row and the interpolation weight, in the
    /// (i, k, c, j) order of the (N, 3d, N) layout.
    winners: [(Vec<u16>, Vec<f32>); 2],
    n: usize,
    d: usize,
    rows: usize,
    inv_h: f32,
    /// SinEmb of the grid (rows, e), the input of every W_k.
    emb: Vec<f32>,
    /// (W_k, b_k) of k = 1..3.
    params: Vec<(ParamId, Option<ParamId>)>,
}

impl HighOrderTransformer {
    /// [`Self::positional_inputs_graph`]'s values as leaves of the graph (their own gradients
    /// retained) and the tape that takes those gradients on to W_k, b_k
    /// ([`PositionalTape::register`]). Without the tape's step the angle projections get no
    /// gradient.
    pub fn positional_inputs_taped(
        &self,
        p: &[[f32; 3]],
        q: &[[f32; 3]],
        anchors: &[u32],
        kk: usize,
        device: &Device,
    ) -> ([Tensor<3>; 3], PositionalTape) {
        let n = p.len();
        let (emb, rows) = self.angle_embedding(device);
        let tables = self.tables_of(&emb);
        let d = tables[0].dims()[1];
        let blocked: Vec<Vec<f32>> = tables.iter().map(|t| block_table(&to_vec(t.clone().detach()), rows, d)).collect();
        let inv_h = (1.0 / self.sigma_h) as f32;
        let (ws, wr) = (
            TrainKernel { x: p, anchors, kk, rows, d, blocked: &blocked }.winners(),
            TrainKernel { x: q, anchors, kk, rows, d, blocked: &blocked }.winners(),
        );
        let mut gs = vec![0f32; n * d * n];
        let mut gr = vec![0f32; n * d * n];
        let mut dl = vec![0f32; n * 3 * d * n];
        gs.par_chunks_mut(d * n).zip(gr.par_chunks_mut(d * n)).zip(dl.par_chunks_mut(3 * d * n)).enumerate().for_each(
            |(i, ((gs_i, gr_i), dl_i))| {
                for t in 0..3 {
                    let o = i * 3 * d * n + t * d * n;
                    let (es, er) = (&ws.2[o..o + d * n], &wr.2[o..o + d * n]);
                    for m in 0..d * n {
                        gs_i[m] += es[m];
                        gr_i[m] += er[m];
                        dl_i[t * d * n + m] = (es[m] - er[m]) * inv_h;
                    }
                }
            },
        );
        let emb = to_vec(emb.detach());
        let leaf = |v: Vec<f32>, e: usize| float_tensor(v, [n, e, n], device).require_grad();
        let leaves = [leaf(gs, d), leaf(gr, d), leaf(dl, 3 * d)];
        let params = self.angle_proj.iter().map(|l| (l.weight.id, l.bias.as_ref().map(|b| b.id))).collect();
        // no anchors: zero inputs no table entry produced, so nothing to differentiate
        let live =
            |(lo, w, _): (Vec<u16>, Vec<f32>, Vec<f32>)| if kk == 0 { (Vec::new(), Vec::new()) } else { (lo, w) };
        let tape =
            PositionalTape { leaves: leaves.clone(), winners: [live(ws), live(wr)], n, d, rows, inv_h, emb, params };
        (leaves, tape)
    }
}

impl PositionalTape {
    /// ∂T of the three stacked tables (3·rows·d, f64) from the leaves' gradients in `grads`;
    /// None when no leaf got one (the positional inputs did not reach the loss).
    pub fn table_gradient(&self, grads: &Gradients) -> Option<Vec<f64>> {
        let [gs, gr, gd] = self.leaves.each_ref().map(|l| l.grad(grads).map(to_vec));
        if (gs.is_none() && gr.is_none() && gd.is_none()) || self.winners[0].0.is_empty() {
            return None;
        }
        let (n, d, rows, h) = (self.n, self.d, self.rows, self.inv_h);
        let gs = gs.unwrap_or_else(|| vec![0f32; n * d * n]);
        let gr = gr.unwrap_or_else(|| vec![0f32; n * d * n]);
        let gd = gd.unwrap_or_else(|| vec![0f32; n * 3 * d * n]);
        // one accumulator per thread's share of the query rows, summed at the end; channel-major
        // (kind, channel, row), so that the rows one channel's keys hit (14 KB of f64) stay in L1
        let len = 3 * d * rows;
        let parts = rayon::current_num_threads().clamp(1, n.max(1));
        let chunk = n.div_ceil(parts).max(1);
        let acc = (0..n.div_ceil(chunk))
            .into_par_iter()
            .map(|c| {
                let mut acc = vec![0f64; len];
                for i in c * chunk..((c + 1) * chunk).min(n) {
                    for t in 0..3 {
                        for ch in 0..d {
                            let o = ((i * 3 + t) * d + ch) * n;
                            let b = (i * d + ch) * n;
                            let acc_tc = &mut acc[(t * d + ch) * rows..][..rows];
                            let [(lo_s, w_s), (lo_r, w_r)] =
                                self.winners.each_ref().map(|(lo, w)| (&lo[o..o + n], &w[o..o + n]));
                            let grads = gs[b..b + n].iter().zip(&gr[b..b + n]).zip(&gd[o..o + n]);
                            for (j, ((&gs, &gr), &gd)) in grads.enumerate() {
                                let delta = (gd * h) as f64;
                                for (ge, r, w) in
                                    [(gs as f64 + delta, lo_s[j], w_s[j]), (gr as f64 - delta, lo_r[j], w_r[j])]
                                {
                                    let (r, w) = (usize::from(r), w as f64);
                                    // value T[r] and slope T[r + 1] − T[r], weighted 1 and w
                                    acc_tc[r] += ge * (1.0 - w);
                                    acc_tc[r + 1] += ge * w;
                                }
                            }
                        }
                    }
                }
                acc
            })
            .reduce_with(|mut a, b| {
                a.iter_mut().zip(&b).for_each(|(x, y)| *x += y);
                a
            })?;
        // (kind, channel, row) → the stacked tables' (kind·rows + row, channel)
        let mut out = vec![0f64; len];
        for t in 0..3 {
            for ch in 0..d {
                for (r, &x) in acc[(t * d + ch) * rows..][..rows].iter().enumerate() {
                    out[(t * rows + r) * d + ch] = x;
                }
            }
        }
        Some(out)
    }

    /// Adds ∂W_k = Embᵀ·∂T_k and ∂b_k = Σ_rows ∂T_k to `params` (the gradients of the backward
    /// that produced `grads`).
    pub fn register(&self, grads: &Gradients, params: &mut GradientsParams) {
        let Some(dt) = self.table_gradient(grads) else { return };
        let Some(device) = self.leaves.iter().find_map(|l| l.grad(grads)).map(|g| g.device()) else { return };
        let (d, rows) = (self.d, self.rows);
        let e = self.emb.len() / rows;
        for (t, &(w_id, b_id)) in self.params.iter().enumerate() {
            let dt_t = &dt[t * rows * d..(t + 1) * rows * d];
            let mut dw = vec![0f64; e * d];
            for r in 0..rows {
                let (er, g) = (&self.emb[r * e..(r + 1) * e], &dt_t[r * d..(r + 1) * d]);
                for (a, &x) in er.iter().enumerate() {
                    let x = x as f64;
                    dw[a * d..(a + 1) * d].iter_mut().zip(g).for_each(|(o, &gc)| *o += x * gc);
                }
            }
            let f32s = |v: Vec<f64>| -> Vec<f32> { v.into_iter().map(|x| x as f32).collect() };
            add_gradient(params, w_id, float_tensor(f32s(dw), [e, d], &device));
            if let Some(b_id) = b_id {
                let db: Vec<f64> = (0..d).map(|c| (0..rows).map(|r| dt_t[r * d + c]).sum()).collect();
                add_gradient(params, b_id, float_tensor(f32s(db), [d], &device));
            }
        }
    }
}

/// `g` added to the gradient `params` holds for `id` (registered when it holds none).
fn add_gradient<const D: usize>(params: &mut GradientsParams, id: ParamId, g: Tensor<D>) {
    let sum = match params.remove::<D>(id) {
        Some(old) => old + g,
        None => g,
    };
    params.register(id, sum);
}
