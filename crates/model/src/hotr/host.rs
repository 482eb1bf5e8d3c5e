//! The inference kernel of HOTR's positional inputs (SPEC §12.6 evaluation scheme, issue 31 §5):
//! per query row i, Σ_k g^src_k, Σ_k g^ref_k and cat_k[(g^src_k − g^ref_k)/σ_h] in the transposed
//! (N, e, N) layout, with the max over anchors of the interpolated angle tables fused. Same
//! arithmetic as `HighOrderTransformer::triangle_embeddings`, bit for bit.

use super::kernels::row_lookups;
use std::mem::MaybeUninit;

/// Channels per block of the inference kernel: two AVX-512 registers, so that each anchor's
/// (row, weight) is loaded once per 32 channels (16 per block: 1.1× the time at d = 32).
pub(crate) const CB: usize = 32;

/// An output element, written once by its row's kernel (the outputs are not zero-filled first).
type Out = MaybeUninit<f32>;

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

/// The per-query-row work of `positional_inputs_host`; the tables in `block_table_by(.., CB)`
/// layout.
pub(crate) struct PosKernel<'a> {
    pub p: &'a [[f32; 3]],
    pub q: &'a [[f32; 3]],
    pub anchors: &'a [u32],
    pub kk: usize,
    pub rows: usize,
    pub d: usize,
    pub inv_h: f32,
    pub tables: &'a [Vec<f32>],
}

impl PosKernel<'_> {
    pub fn row(&self, i: usize, look: &mut Vec<(u32, f32)>, gs: &mut [Out], gr: &mut [Out], dl: &mut [Out]) {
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
    fn row_avx512(&self, i: usize, look: &mut Vec<(u32, f32)>, gs: &mut [Out], gr: &mut [Out], dl: &mut [Out]) {
        self.row_generic(i, look, gs, gr, dl)
    }

    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx2")]
    fn row_avx2(&self, i: usize, look: &mut Vec<(u32, f32)>, gs: &mut [Out], gr: &mut [Out], dl: &mut [Out]) {
        self.row_generic(i, look, gs, gr, dl)
    }

    /// Lookups of row i: look[((cloud·3 + t)·N + j)·K + s]; then per channel block and key j the
    /// max over the anchors, written transposed (channel-major, key-minor).
    #[inline(always)]
    fn row_generic(&self, i: usize, look: &mut Vec<(u32, f32)>, gs: &mut [Out], gr: &mut [Out], dl: &mut [Out]) {
        let (n, kk, d, rows) = (self.p.len(), self.kk, self.d, self.rows);
        let anchors = &self.anchors[i * kk..(i + 1) * kk];
        look.resize(6 * n * kk, (0, 0.0));
        let (ls, lr) = look.split_at_mut(3 * n * kk);
        row_lookups(self.p, i, anchors, rows, ls);
        row_lookups(self.q, i, anchors, rows, lr);
        // one (block, angle kind) table at a time: its 230 KB of (value, slope) rows stay in L2
        // while every key j reads them (all three at once would not fit); per key the block's
        // maxima go to a key-major tile, then each channel's keys are one contiguous run
        let (mut ts, mut tr) = (vec![0f32; n * CB], vec![0f32; n * CB]);
        for b in 0..d.div_ceil(CB) {
            let (c0, width) = (b * CB, CB.min(d - b * CB));
            for t in 0..3 {
                let tab = &self.tables[t][b * rows * 2 * CB..][..rows * 2 * CB];
                for (j, (vs, vr)) in ts.chunks_exact_mut(CB).zip(tr.chunks_exact_mut(CB)).enumerate() {
                    vs.copy_from_slice(&max_over(tab, &look[(t * n + j) * kk..][..kk]));
                    vr.copy_from_slice(&max_over(tab, &look[((3 + t) * n + j) * kk..][..kk]));
                }
                for c in 0..width {
                    let o = (c0 + c) * n;
                    let od = (t * d + c0 + c) * n;
                    let runs = gs[o..o + n].iter_mut().zip(&mut gr[o..o + n]).zip(&mut dl[od..od + n]);
                    for (j, ((gs, gr), dl)) in runs.enumerate() {
                        let (vs, vr) = (ts[j * CB + c], tr[j * CB + c]);
                        // Σ_t in the order ((0 + g₁) + g₂) + g₃: the first kind writes 0 + g₁
                        if t == 0 {
                            gs.write(0.0 + vs);
                            gr.write(0.0 + vr);
                        } else {
                            // SAFETY: written by the first kind of this block, above.
                            unsafe {
                                *gs.assume_init_mut() += vs;
                                *gr.assume_init_mut() += vr;
                            }
                        }
                        dl.write((vs - vr) * self.inv_h);
                    }
                }
            }
        }
    }
}
