//! Host kernels of HOTR's triangle embedding (SPEC §12.6): vertex angles of the triangles
//! (i, j, a ∈ A(i)), a polynomial atan2, and the channel-wise max over anchors of the interpolated
//! angle table as winning (row, weight) per channel for the training form, whose rows are
//! gathered in the graph (the fused inference form is in `host`).

use super::ANGLE_STEP_DEG;
use rayon::prelude::*;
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
/// and `ATAN_POLY`, without libm's call (the triangle angles of HOTR are millions per pass).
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

/// (θ₁, θ₂, θ₃) in degrees of the triangle (x_i, x_j, x_a): atan2(‖u × v‖, u·v) at each vertex,
/// where ‖u × v‖ is twice the triangle's area at all three, so one cross product serves them.
#[inline]
fn vertex_angles(xi: [f32; 3], xj: [f32; 3], xa: [f32; 3]) -> [f32; 3] {
    let (ia, ij, ja) = (sub(xa, xi), sub(xj, xi), sub(xa, xj));
    let c = [ia[1] * ij[2] - ia[2] * ij[1], ia[2] * ij[0] - ia[0] * ij[2], ia[0] * ij[1] - ia[1] * ij[0]];
    let s = (c[0] * c[0] + c[1] * c[1] + c[2] * c[2]).sqrt();
    let dot = |u: [f32; 3], v: [f32; 3]| u[0] * v[0] + u[1] * v[1] + u[2] * v[2];
    // at j: (a − j)·(i − j) = −(ja·ij); at a: (i − a)·(j − a) = ia·ja
    let (d1, d2, d3) = (dot(ia, ij), -dot(ja, ij), dot(ia, ja));
    [atan2_upper(s, d1).to_degrees(), atan2_upper(s, d2).to_degrees(), atan2_upper(s, d3).to_degrees()]
}

/// The table lookups of query row i of one cloud: look[(t·N + j)·K + s] for the angle θ_t of the
/// triangle (x_i, x_j, x_{anchors[s]}). The anchors' coordinates are gathered once and the angles
/// of a key computed over all anchors before their lookups, loops the compiler vectorises.
#[inline(always)]
pub(crate) fn row_lookups(x: &[[f32; 3]], i: usize, anchors: &[u32], rows: usize, look: &mut [(u32, f32)]) {
    let (n, kk) = (x.len(), anchors.len());
    let xa: Vec<[f32; 3]> = anchors.iter().map(|&a| x[a as usize]).collect();
    let mut th = vec![[0f32; 3]; kk];
    for j in 0..n {
        for (o, a) in th.iter_mut().zip(&xa) {
            *o = vertex_angles(x[i], x[j], *a);
        }
        for t in 0..3 {
            for (l, a) in look[(t * n + j) * kk..][..kk].iter_mut().zip(&th) {
                *l = angle_lookup(a[t], rows);
            }
        }
    }
}

/// Channels per block of the host triangle-embedding kernel (one AVX-512 register).
pub(crate) const CB: usize = 16;

/// Table (rows, d) → blocks [d/CB][rows][value CB | slope CB], channels padded with zeros.
pub(crate) fn block_table(t: &[f32], rows: usize, d: usize) -> Vec<f32> {
    block_table_by(t, rows, d, CB)
}

/// [`block_table`] with blocks of `width` channels.
pub(crate) fn block_table_by(t: &[f32], rows: usize, d: usize, width: usize) -> Vec<f32> {
    let nb = d.div_ceil(width);
    let mut out = vec![0f32; nb * rows * 2 * width];
    for b in 0..nb {
        for r in 0..rows {
            let o = &mut out[(b * rows + r) * 2 * width..][..2 * width];
            for c in 0..width.min(d - b * width) {
                let ch = b * width + c;
                let x0 = t[r * d + ch];
                // the last row has no successor; it is never the lower row of an interpolation
                let x1 = if r + 1 < rows { t[(r + 1) * d + ch] } else { x0 };
                o[c] = x0;
                o[width + c] = x1 - x0;
            }
        }
    }
    out
}

/// Table row and weight of an angle (degrees).
#[inline]
pub(crate) fn angle_lookup(theta: f32, rows: usize) -> (u32, f32) {
    let u = theta / ANGLE_STEP_DEG;
    // clamped as a float, so that the conversion is one vector instruction: `as usize` saturates
    // with scalar code, which was a sixth of the kernel (same row for every u, NaN included)
    let lo = u.floor().max(0.0).min((rows - 2) as f32);
    // SAFETY: lo is finite and within [0, rows − 2], which a u32 (and an i32) holds.
    let row = unsafe { lo.to_int_unchecked::<i32>() } as u32;
    (row, u - lo)
}

/// Training form of the positional inputs of one cloud: per query row i, key j, angle kind t and
/// channel c, the winning anchor's lower table row `lo` (u16: the tables have 1,801 rows), its
/// interpolation weight (first maximum on ties, as the strict `>` of the inference kernel) and
/// the value there (value + slope·w, the graph form's arithmetic).
/// Written in the (i, t, c, j) order of the transposed (N, 3d, N) layout, so the rows gathered in
/// the graph are the layer's positional input without a transpose. The
/// angles are computed per (i, j) as they are needed, never stored.
pub(crate) struct TrainKernel<'a> {
    pub x: &'a [[f32; 3]],
    pub anchors: &'a [u32],
    pub kk: usize,
    pub rows: usize,
    pub d: usize,
    /// `block_table` layout per angle kind.
    pub blocked: &'a [Vec<f32>],
}

impl TrainKernel<'_> {
    /// Every query row's winners: (lower row, weight, value), each N·3d·N in the (i, t, c, j)
    /// order.
    pub fn winners(&self) -> (Vec<u16>, Vec<f32>, Vec<f32>) {
        let (n, d) = (self.x.len(), self.d);
        assert!(self.rows <= usize::from(u16::MAX), "angle tables of {} rows", self.rows);
        let len = n * 3 * d * n;
        let (mut lo, mut w, mut val) = (vec![0u16; len], vec![0f32; len], vec![0f32; len]);
        if n > 0 && self.kk > 0 {
            lo.par_chunks_mut(3 * d * n)
                .zip(w.par_chunks_mut(3 * d * n))
                .zip(val.par_chunks_mut(3 * d * n))
                .enumerate()
                .for_each_init(Vec::new, |look, (i, ((lo_i, w_i), v_i))| self.row(i, look, lo_i, w_i, v_i));
        }
        (lo, w, val)
    }

    /// Row i: `lo`, `w` and `val` are its (3, d, N) slices.
    pub fn row(&self, i: usize, look: &mut Vec<(u32, f32)>, lo: &mut [u16], w: &mut [f32], val: &mut [f32]) {
        #[cfg(target_arch = "x86_64")]
        {
            if std::arch::is_x86_feature_detected!("avx512f") {
                // SAFETY: the feature was detected at run time.
                return unsafe { self.row_avx512(i, look, lo, w, val) };
            }
            if std::arch::is_x86_feature_detected!("avx2") {
                // SAFETY: the feature was detected at run time.
                return unsafe { self.row_avx2(i, look, lo, w, val) };
            }
        }
        self.row_generic(i, look, lo, w, val)
    }

    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx512f")]
    fn row_avx512(&self, i: usize, look: &mut Vec<(u32, f32)>, lo: &mut [u16], w: &mut [f32], val: &mut [f32]) {
        self.row_generic(i, look, lo, w, val)
    }

    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx2")]
    fn row_avx2(&self, i: usize, look: &mut Vec<(u32, f32)>, lo: &mut [u16], w: &mut [f32], val: &mut [f32]) {
        self.row_generic(i, look, lo, w, val)
    }

    #[inline(always)]
    fn row_generic(&self, i: usize, look: &mut Vec<(u32, f32)>, lo: &mut [u16], w: &mut [f32], val: &mut [f32]) {
        let (x, kk, d, rows) = (self.x, self.kk, self.d, self.rows);
        let n = x.len();
        let anchors = &self.anchors[i * kk..(i + 1) * kk];
        // the lookups of every key first, look[(t·N + j)·K + s], then one (angle kind, block)
        // table at a time so that its rows stay in L2 while every key reads them
        look.resize(3 * n * kk, (0, 0.0));
        row_lookups(x, i, anchors, rows, look);
        // per key the block's maxima and winning anchors, stored key-major (two vector stores),
        // then written channel by channel as contiguous runs of the (N, 3d, N) layout
        let (mut tile_v, mut tile_s) = (vec![0f32; n * CB], vec![0u32; n * CB]);
        for t in 0..3 {
            // channel blocks of the (value, slope) table: fixed-width loops that vectorise
            for b in 0..d.div_ceil(CB) {
                let tab = &self.blocked[t][b * rows * 2 * CB..(b + 1) * rows * 2 * CB];
                let lk_t = &look[t * n * kk..(t + 1) * n * kk];
                for ((lk, tv), ts) in
                    lk_t.chunks_exact(kk).zip(tile_v.chunks_exact_mut(CB)).zip(tile_s.chunks_exact_mut(CB))
                {
                    let (v, best) = arg_max_over(tab, lk);
                    tv.copy_from_slice(&v);
                    ts.copy_from_slice(&best);
                }
                for c in 0..CB.min(d - b * CB) {
                    let ch = b * CB + c;
                    let o = (t * d + ch) * n;
                    let runs = lo[o..o + n].iter_mut().zip(&mut w[o..o + n]).zip(&mut val[o..o + n]);
                    for (j, ((lo, w), val)) in runs.enumerate() {
                        let (row, wt) = lk_t[j * kk + tile_s[j * CB + c] as usize];
                        *lo = row as u16;
                        *w = wt;
                        *val = tile_v[j * CB + c];
                    }
                }
            }
        }
    }
}

/// Channel-wise max over the anchors of one channel block with the first anchor reaching it
/// (strict `>`: the first maximum on ties, as the graph form's gather expects).
#[inline(always)]
fn arg_max_over(tab: &[f32], lk: &[(u32, f32)]) -> ([f32; CB], [u32; CB]) {
    let mut v = [f32::NEG_INFINITY; CB];
    let mut best = [0u32; CB];
    for (s, &(lo, wt)) in lk.iter().enumerate() {
        let r: &[f32; 2 * CB] = tab[lo as usize * 2 * CB..][..2 * CB].try_into().expect("block row");
        let code = s as u32;
        for c in 0..CB {
            let e = r[c] + r[CB + c] * wt;
            let m = e > v[c];
            v[c] = if m { e } else { v[c] };
            best[c] = if m { code } else { best[c] };
        }
    }
    (v, best)
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The arg-max is the first maximum, ties included (repeated anchors tie exactly; the first
    /// one must win, as the graph form's gather expects).
    #[test]
    fn the_arg_max_keeps_the_first_maximum_on_ties() {
        let rows = 40;
        let t: Vec<f32> = (0..rows * CB).map(|i| ((i * 7919 % 101) as f32 / 101.0 - 0.5) * ((i % 3) as f32)).collect();
        let tab = block_table(&t, rows, CB);
        let mut st = 3u64;
        for kk in [1, 3, 4, 7, 9, 32] {
            let lk: Vec<(u32, f32)> = (0..kk)
                .map(|_| {
                    st = st.wrapping_mul(6364136223846793005).wrapping_add(1442695040888963407);
                    // few distinct rows and weights: many exact ties
                    (((st >> 33) % 5) as u32 * 7, ((st >> 20) % 3) as f32 * 0.25)
                })
                .collect();
            let (v, best) = arg_max_over(&tab, &lk);
            for c in 0..CB {
                let e: Vec<f32> = lk
                    .iter()
                    .map(|&(lo, w)| {
                        let r = &tab[lo as usize * 2 * CB..];
                        r[c] + r[CB + c] * w
                    })
                    .collect();
                let first = (0..kk).fold(0, |b, s| if e[s] > e[b] { s } else { b });
                assert_eq!((v[c], best[c] as usize), (e[first], first), "K = {kk}, channel {c}");
            }
        }
    }

    /// The float clamp of `angle_lookup` picks the row and weight the saturating integer form did,
    /// at bin edges, the ends of [0°, 180°], beyond them and for NaN.
    #[test]
    fn the_angle_lookup_clamps_as_the_integer_form() {
        let rows = (180.0 / ANGLE_STEP_DEG).round() as usize + 1;
        let integer = |theta: f32| {
            let u = theta / ANGLE_STEP_DEG;
            let lo = (u.floor() as usize).min(rows - 2);
            (lo as u32, u - lo as f32)
        };
        let mut thetas: Vec<f32> = (0..=1_800_000).map(|i| i as f32 * 1e-4).collect();
        thetas.extend((0..rows).map(|r| r as f32 * ANGLE_STEP_DEG));
        thetas.extend([-1.0, -0.0, 180.0, 180.05, 200.0, 1e9, f32::INFINITY]);
        for theta in thetas {
            assert_eq!(angle_lookup(theta, rows), integer(theta), "θ = {theta}");
        }
        let (lo, w) = angle_lookup(f32::NAN, rows);
        assert!(lo == 0 && w.is_nan());
    }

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
