//! Intrinsic Shape Signatures saliency (SPEC §12.3; the paper's λ₁₀ = λ₂₁ = 0.6, Open3D's
//! `compute_iss_keypoints` rule): per point the mean-centred scatter matrix of the support points
//! strictly within `salient_radius`, eigenvalues e₀ ≥ e₁ ≥ e₂; candidate iff e₁/e₀ < λ₁₀ and
//! e₂/e₁ < λ₂₁; keypoint iff candidate, ≥ `min_neighbors` supports within `non_max_radius` and its
//! e₂ is the largest there (non-candidates count as 0). Salient score γ = (1 − e₁/e₀)(1 − e₂/e₁).
//! [`augment`] is SGNet's salient superpoint augmentation on top (SPEC §12.3, PROPOSED "snap").

use crate::neighbors::{CloudIndex, RadiusIndex};
use crate::squared_distance;
use rayon::prelude::*;

#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct IssConfig {
    pub salient_radius: f32,
    pub non_max_radius: f32,
    /// λ₁₀: bound on e₁/e₀.
    pub gamma_10: f32,
    /// λ₂₁: bound on e₂/e₁.
    pub gamma_21: f32,
    pub min_neighbors: usize,
}

impl Default for IssConfig {
    fn default() -> Self {
        IssConfig::indoor()
    }
}

impl IssConfig {
    /// SPEC §12.9 for indoor scans (r_salient 0.15 m, r_nms = ⅔ r_salient).
    pub fn indoor() -> Self {
        IssConfig { salient_radius: 0.15, non_max_radius: 0.10, gamma_10: 0.6, gamma_21: 0.6, min_neighbors: 5 }
    }
    /// SPEC §12.9 for KITTI (r_salient 3.0 m).
    pub fn outdoor() -> Self {
        IssConfig { salient_radius: 3.0, non_max_radius: 2.0, gamma_10: 0.6, gamma_21: 0.6, min_neighbors: 5 }
    }
}

/// Eigen-analysis of one neighbourhood.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct IssPoint {
    /// e₀ ≥ e₁ ≥ e₂ (zeros when there were too few neighbours).
    pub eigenvalues: [f64; 3],
    pub candidate: bool,
    /// γ ∈ [0, 1]; 0 when undefined.
    pub gamma: f32,
}

/// Result over a whole cloud.
#[derive(Debug, Clone, PartialEq)]
pub struct IssResult {
    pub per_point: Vec<IssPoint>,
    /// Indices of the keypoints, ascending.
    pub keypoints: Vec<usize>,
}

/// ISS analysis of `query` against the supports in `index`.
/// `index` is built for at least `cfg.salient_radius`.
pub fn iss_at(index: &RadiusIndex, query: &[f32; 3], cfg: &IssConfig) -> IssPoint {
    let r2 = cfg.salient_radius * cfg.salient_radius;
    let (n, s, m) = moments_within(index, query, r2);
    if n < cfg.min_neighbors.max(1) {
        return IssPoint::default();
    }
    let nf = n as f64;
    let c = [s[0] / nf, s[1] / nf, s[2] / nf];
    // the mean-centred scatter: E[ddᵀ] − E[d]E[d]ᵀ
    let cov = [
        m[0] / nf - c[0] * c[0],
        m[1] / nf - c[0] * c[1],
        m[2] / nf - c[0] * c[2],
        m[3] / nf - c[1] * c[1],
        m[4] / nf - c[1] * c[2],
        m[5] / nf - c[2] * c[2],
    ];
    let [e0, e1, e2] = symmetric_eigenvalues(cov).map(|x| x.max(0.0));
    let r10 = if e0 > 0.0 { Some(e1 / e0) } else { None };
    let r21 = if e1 > 0.0 { Some(e2 / e1) } else { None };
    let candidate = matches!((r10, r21), (Some(a), Some(b)) if a < cfg.gamma_10 as f64 && b < cfg.gamma_21 as f64);
    let gamma = match (r10, r21) {
        (Some(a), Some(b)) => ((1.0 - a) * (1.0 - b)) as f32,
        _ => 0.0,
    };
    IssPoint { eigenvalues: [e0, e1, e2], candidate, gamma }
}

/// Lanes of the vectorised scatter sums.
const W: usize = 8;

/// The count, Σd and Σddᵀ (upper triangle) of d = p − q over the supports strictly within r2 of q,
/// in f64 about the query. Every candidate of a run is tested and summed with weight 0 or 1 in W
/// lanes, so the loop has no branch per hit and vectorises (the order of the f64 sums is the only
/// difference from a fold over the hits).
fn moments_within(index: &RadiusIndex, q: &[f32; 3], r2: f32) -> (usize, [f64; 3], [f64; 6]) {
    #[cfg(target_arch = "x86_64")]
    {
        if std::arch::is_x86_feature_detected!("avx512f") {
            // SAFETY: the feature was detected at run time.
            return unsafe { moments_avx512(index, q, r2) };
        }
        if std::arch::is_x86_feature_detected!("avx2") {
            // SAFETY: the feature was detected at run time.
            return unsafe { moments_avx2(index, q, r2) };
        }
    }
    moments_generic(index, q, r2)
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx512f")]
fn moments_avx512(index: &RadiusIndex, q: &[f32; 3], r2: f32) -> (usize, [f64; 3], [f64; 6]) {
    moments_generic(index, q, r2)
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
fn moments_avx2(index: &RadiusIndex, q: &[f32; 3], r2: f32) -> (usize, [f64; 3], [f64; 6]) {
    moments_generic(index, q, r2)
}

/// Adds one support at d = p − q to the sums: count, Σd (3), Σddᵀ (6).
#[inline(always)]
fn add_support(sums: &mut [f64; 10], p: &[f32; 3], q: &[f32; 3]) {
    let d = [(p[0] - q[0]) as f64, (p[1] - q[1]) as f64, (p[2] - q[2]) as f64];
    let terms = [1.0, d[0], d[1], d[2], d[0] * d[0], d[0] * d[1], d[0] * d[2], d[1] * d[1], d[1] * d[2], d[2] * d[2]];
    for (s, t) in sums.iter_mut().zip(terms) {
        *s += t;
    }
}

#[inline(always)]
fn moments_generic(index: &RadiusIndex, q: &[f32; 3], r2: f32) -> (usize, [f64; 3], [f64; 6]) {
    // W lanes each of: count, Σd (3), Σddᵀ (6); the hits of a run's last partial chunk and of a
    // kd-tree index go to `rest`
    let mut acc = [[0f64; W]; 10];
    let mut rest = [0f64; 10];
    match index.candidate_runs(q) {
        None => {
            rest = index.fold_within(q, r2, rest, |mut sums, _, _, p| {
                add_support(&mut sums, &p, q);
                sums
            })
        }
        Some(runs) => {
            for [xs, ys, zs] in runs {
                let n = xs.len();
                let (ys, zs) = (&ys[..n], &zs[..n]);
                let full = n - n % W;
                for ((x, y), z) in xs.chunks_exact(W).zip(ys.chunks_exact(W)).zip(zs.chunks_exact(W)) {
                    let (mut w, mut d, mut hits) = ([0f64; W], [[0f64; W]; 3], 0u32);
                    for l in 0..W {
                        // squared_distance's arithmetic (q − p squares as p − q), so the same supports
                        let (dx, dy, dz) = (q[0] - x[l], q[1] - y[l], q[2] - z[l]);
                        let hit = dx * dx + dy * dy + dz * dz < r2;
                        w[l] = if hit { 1.0 } else { 0.0 };
                        hits |= (hit as u32) << l;
                    }
                    if hits == 0 {
                        // sparse runs (a LiDAR sweep's cells near the sensor) skip their misses whole
                        continue;
                    }
                    for l in 0..W {
                        d[0][l] = (x[l] - q[0]) as f64 * w[l];
                        d[1][l] = (y[l] - q[1]) as f64 * w[l];
                        d[2][l] = (z[l] - q[2]) as f64 * w[l];
                    }
                    for l in 0..W {
                        acc[0][l] += w[l];
                        acc[1][l] += d[0][l];
                        acc[2][l] += d[1][l];
                        acc[3][l] += d[2][l];
                        acc[4][l] += d[0][l] * d[0][l];
                        acc[5][l] += d[0][l] * d[1][l];
                        acc[6][l] += d[0][l] * d[2][l];
                        acc[7][l] += d[1][l] * d[1][l];
                        acc[8][l] += d[1][l] * d[2][l];
                        acc[9][l] += d[2][l] * d[2][l];
                    }
                }
                for k in full..n {
                    let p = [xs[k], ys[k], zs[k]];
                    if squared_distance(q, &p) < r2 {
                        add_support(&mut rest, &p, q);
                    }
                }
            }
        }
    }
    let sum = |k: usize| acc[k].iter().sum::<f64>() + rest[k];
    let n = sum(0) as usize;
    (n, [sum(1), sum(2), sum(3)], [sum(4), sum(5), sum(6), sum(7), sum(8), sum(9)])
}

/// Eigenvalues e₀ ≥ e₁ ≥ e₂ of the symmetric 3×3 matrix (a₀₀, a₀₁, a₀₂, a₁₁, a₁₂, a₂₂), in closed
/// form (Smith 1961: the trigonometric solution of the characteristic cubic), a few times cheaper
/// than an iterative solver. A pair of (nearly) equal eigenvalues keeps half the digits (√ε of the
/// largest, ~1e-8: far below what an ISS ratio or threshold resolves); where the pair is the small
/// one, a line (e₁ < 1e-3 e₀), that would be a large share of them, so the iterative solver takes
/// over there.
pub fn symmetric_eigenvalues(a: [f64; 6]) -> [f64; 3] {
    let [a00, a01, a02, a11, a12, a22] = a;
    let off = a01 * a01 + a02 * a02 + a12 * a12;
    let q = (a00 + a11 + a22) / 3.0;
    let (b00, b11, b22) = (a00 - q, a11 - q, a22 - q);
    let p2 = b00 * b00 + b11 * b11 + b22 * b22 + 2.0 * off;
    if p2 <= f64::MIN_POSITIVE {
        // a multiple of the identity
        return [q; 3];
    }
    let p = (p2 / 6.0).sqrt();
    // det((A − qI) / p) / 2 = cos 3φ
    let det = b00 * (b11 * b22 - a12 * a12) - a01 * (a01 * b22 - a12 * a02) + a02 * (a01 * a12 - b11 * a02);
    let r = (det / (2.0 * p * p * p)).clamp(-1.0, 1.0);
    let phi = r.acos() / 3.0;
    let e0 = q + 2.0 * p * phi.cos();
    let e2 = q + 2.0 * p * (phi + 2.0 * std::f64::consts::FRAC_PI_3).cos();
    let e1 = 3.0 * q - e0 - e2;
    // rounding can swap e₁ with a neighbour where two are (nearly) equal
    let mut e = [e0, e1, e2];
    e.sort_by(|x, y| y.total_cmp(x));
    if e[1] < 1e-3 * e[0] {
        // a line (rare in scans, so its cost does not show)
        let m = nalgebra::Matrix3::new(a00, a01, a02, a01, a11, a12, a02, a12, a22);
        let v = m.symmetric_eigen().eigenvalues;
        e = [v[0], v[1], v[2]];
        e.sort_by(|x, y| y.total_cmp(x));
    }
    e
}

/// ISS over every point of `points` (each point is a query against all of them).
pub fn iss_keypoints(points: &[[f32; 3]], cfg: &IssConfig) -> IssResult {
    iss_keypoints_in(&RadiusIndex::new(points, cfg.salient_radius), cfg)
}

/// [`iss_keypoints`] over the points of `index` (built for at least `cfg.salient_radius`), for
/// callers that query the same index again.
pub fn iss_keypoints_in(index: &RadiusIndex, cfg: &IssConfig) -> IssResult {
    let points = index.points();
    let per_point: Vec<IssPoint> = points.par_iter().map(|q| iss_at(index, q, cfg)).collect();
    let nms_index = RadiusIndex::new(points, cfg.non_max_radius);
    let saliency = |i: usize| {
        if per_point[i].candidate {
            per_point[i].eigenvalues[2]
        } else {
            0.0
        }
    };
    let nms2 = cfg.non_max_radius * cfg.non_max_radius;
    let keypoints: Vec<usize> = (0..points.len())
        .into_par_iter()
        .filter(|&i| {
            // Open3D only suppresses among points with positive saliency; e₂ at rounding level
            // (a flat patch) is zero saliency, not a keypoint.
            let e = per_point[i].eigenvalues;
            if !per_point[i].candidate || e[2] <= e[0] * 1e-9 {
                return false;
            }
            // the maximum test stops at the first higher neighbour (most candidates meet one within
            // a few hits); a survivor's pass has visited every support, so it counts them too
            let mine = saliency(i);
            let mut supports = 0usize;
            let highest = nms_index.all_within(&points[i], nms2, |_, j| {
                supports += 1;
                saliency(j as usize) <= mine
            });
            highest && supports >= cfg.min_neighbors
        })
        .collect();
    IssResult { per_point, keypoints }
}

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
    // one index for the dense cloud's ISS and the nodes' γ below
    let dense_index = RadiusIndex::new(dense, cfg.salient_radius);
    let iss = iss_keypoints_in(&dense_index, cfg);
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
    let out: Vec<([f32; 3], f32)> = nodes
        .par_iter()
        .zip(best.par_iter())
        .map(|(p, b)| match b {
            Some((g, kp)) => (dense[*kp], *g),
            None => (*p, iss_at(&dense_index, p, cfg).gamma),
        })
        .collect();
    Augmented {
        snapped: best.iter().filter(|b| b.is_some()).count(),
        keypoints: iss.keypoints.len(),
        nodes: out.iter().map(|o| o.0).collect(),
        gamma: out.iter().map(|o| o.1).collect(),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn plane(n: usize, h: f32) -> Vec<[f32; 3]> {
        (0..n * n).map(|i| [(i % n) as f32 * h, (i / n) as f32 * h, 0.0]).collect()
    }

    #[test]
    fn a_plane_is_not_salient() {
        let pts = plane(30, 0.02);
        let r = iss_keypoints(&pts, &IssConfig::indoor());
        // e₂ = 0 everywhere: no keypoint, not even at the plane's border
        assert!(r.keypoints.is_empty());
        // away from the border the neighbourhood is isotropic in the plane: e₁/e₀ ≈ 1, γ ≈ 0
        for (p, s) in pts.iter().zip(&r.per_point) {
            if p[0] > 0.16 && p[0] < 0.42 && p[1] > 0.16 && p[1] < 0.42 {
                assert!(!s.candidate && s.gamma < 0.1, "{p:?}: {s:?}");
            }
        }
    }

    #[test]
    fn box_edges_are_salient_and_thresholds_hold() {
        // three orthogonal faces meeting at the origin
        let h = 0.02;
        let mut pts = Vec::new();
        for i in 0..25 {
            for j in 0..25 {
                let (a, b) = (i as f32 * h, j as f32 * h);
                pts.push([a, b, 0.0]);
                if i > 0 {
                    pts.push([a, 0.0, b]);
                }
                if i > 0 && j > 0 {
                    pts.push([0.0, a, b]);
                }
            }
        }
        let cfg = IssConfig::indoor();
        let r = iss_keypoints(&pts, &cfg);
        assert!(!r.keypoints.is_empty());
        for &k in &r.keypoints {
            let p = pts[k];
            let e = r.per_point[k].eigenvalues;
            assert!(e[1] / e[0] < cfg.gamma_10 as f64 && e[2] / e[1] < cfg.gamma_21 as f64);
            let near_zero = p.iter().filter(|&&c| c < 0.06).count();
            assert!(near_zero >= 2, "keypoint {p:?} should lie on an edge or at the corner");
        }
        // γ is high on an edge and near zero in the middle of a face. (At the trihedral corner
        // itself the scatter is symmetric, e₁ = e₂, so ISS does not fire there: by design.)
        let index = RadiusIndex::new(&pts, cfg.salient_radius);
        let edge = iss_at(&index, &[0.0, 0.25, 0.0], &cfg);
        let face = iss_at(&index, &[0.3, 0.3, 0.0], &cfg);
        assert!(edge.candidate && edge.gamma > 0.3, "edge {edge:?}");
        assert!(!face.candidate && face.gamma < 0.05, "face {face:?}");
    }

    #[test]
    fn closed_form_eigenvalues_match_an_iterative_solver() {
        // random scatters, and the degenerate ones: a plane, a line, a sphere, repeated values
        let mut seed = 12345u64;
        let mut rnd = || {
            seed = seed.wrapping_mul(6364136223846793005).wrapping_add(1442695040888963407);
            (seed >> 11) as f64 / (1u64 << 53) as f64 - 0.5
        };
        let mut cases: Vec<[f64; 6]> = (0..3000)
            .map(|i| {
                let v: Vec<[f64; 3]> = (0..3).map(|_| [rnd(), rnd(), rnd()]).collect();
                // a volume, a line, a plane
                let w = match i % 3 {
                    0 => [rnd().abs(), rnd().abs(), rnd().abs()],
                    1 => [rnd().abs(), rnd().abs() * 1e-3, rnd().abs() * 1e-7],
                    _ => [1.0, 1.0 - 1e-6 * rnd().abs(), rnd().abs() * 1e-7],
                };
                let mut a = [0f64; 6];
                for (k, (i, j)) in [(0, 0), (0, 1), (0, 2), (1, 1), (1, 2), (2, 2)].into_iter().enumerate() {
                    a[k] = (0..3).map(|t| w[t] * v[t][i] * v[t][j]).sum();
                }
                a
            })
            .collect();
        cases.extend([
            [1.0, 0.0, 0.0, 1.0, 0.0, 0.0],
            [1.0, 0.0, 0.0, 1.0, 0.0, 1.0],
            [2.0, 1.0, 0.0, 2.0, 0.0, 3.0],
            [1.0, 1.0, 1.0, 1.0, 1.0, 1.0],
            [0.0; 6],
            [4.0, 0.0, 0.0, 1.0, 0.0, 1.0],
        ]);
        for a in cases {
            let m = nalgebra::Matrix3::new(a[0], a[1], a[2], a[1], a[3], a[4], a[2], a[4], a[5]);
            let mut want: Vec<f64> = m.symmetric_eigen().eigenvalues.iter().copied().collect();
            want.sort_by(|x, y| y.total_cmp(x));
            let got = symmetric_eigenvalues(a);
            let scale = want[0].abs().max(want[2].abs()).max(1e-300);
            for k in 0..3 {
                assert!((got[k] - want[k]).abs() <= 2e-8 * scale, "{a:?}: {got:?} vs {want:?}");
            }
        }
    }

    #[test]
    fn too_few_neighbours_is_undefined() {
        let pts = vec![[0.0f32; 3], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0]];
        let r = iss_keypoints(&pts, &IssConfig::indoor());
        assert!(r.keypoints.is_empty() && r.per_point.iter().all(|p| p.gamma == 0.0));
    }

    /// The scatter sums of a fold over the hits, in the order they come.
    fn folded(pts: &[[f32; 3]], q: &[f32; 3], r2: f32) -> (usize, [f64; 3], [f64; 6]) {
        let mut out = (0usize, [0f64; 3], [0f64; 6]);
        for p in pts.iter().filter(|p| squared_distance(q, p) < r2) {
            let d = [(p[0] - q[0]) as f64, (p[1] - q[1]) as f64, (p[2] - q[2]) as f64];
            out.0 += 1;
            for k in 0..3 {
                out.1[k] += d[k];
            }
            for (m, (a, b)) in out.2.iter_mut().zip([(0, 0), (0, 1), (0, 2), (1, 1), (1, 2), (2, 2)]) {
                *m += d[a] * d[b];
            }
        }
        out
    }

    #[test]
    fn vectorised_scatter_sums_match_a_fold_over_the_hits() {
        // a noisy curved sheet (grid index) and the same points spread over a kilometre with a
        // few far outliers, so that the index falls back to the kd-tree
        let mut state = 12345u64;
        let mut rnd = || {
            state = state.wrapping_mul(6364136223846793005).wrapping_add(1442695040888963407);
            (state >> 40) as f32 / (1u64 << 24) as f32
        };
        let sheet: Vec<[f32; 3]> = (0..3000)
            .map(|_| {
                let (u, v) = (rnd(), rnd());
                [u, v, 0.2 * (3.0 * u).sin() * v + 0.003 * rnd()]
            })
            .collect();
        let mut spread = sheet.clone();
        spread.extend([[1000.0, 1000.0, 1000.0], [-1000.0, 500.0, -800.0]]);
        let r = 0.08f32;
        for (pts, grid) in [(&sheet, true), (&spread, false)] {
            let index = RadiusIndex::new(pts, r);
            assert_eq!(index.candidate_runs(&pts[0]).is_some(), grid);
            for q in pts.iter().step_by(37) {
                let (n, s, m) = moments_within(&index, q, r * r);
                let (n0, s0, m0) = folded(pts, q, r * r);
                assert_eq!(n, n0, "the same supports");
                for (a, b) in s.iter().chain(&m).zip(s0.iter().chain(&m0)) {
                    assert!((a - b).abs() <= 1e-12 * b.abs().max(1e-6), "{a} vs {b}");
                }
            }
        }
    }
}
