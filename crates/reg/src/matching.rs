//! Correspondences from descriptors: mutual nearest neighbours in feature space (the front end of
//! FPFH-based registration, as in SC²-PCR's and Open3D's pipelines), topped up with the best
//! one-way matches when the mutual ones are too few, capped at the closest ones; and the wider
//! set of the k nearest both ways ([`match_features_knn`]).

use rayon::prelude::*;

/// A match: (source index, target index, descriptor distance).
pub type FeatureMatch = (u32, u32, f32);

/// How many matches to keep.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct MatchConfig {
    /// Top the mutual matches up to this many with one-way source → target matches.
    pub min_matches: usize,
    /// Keep at most this many (the closest in descriptor space).
    pub max_matches: usize,
}

impl Default for MatchConfig {
    fn default() -> Self {
        MatchConfig { min_matches: 300, max_matches: 5000 }
    }
}

/// Each query's nearest point: (index, squared distance).
type Nearest = Vec<(u32, f32)>;

/// Rows of `a` per block: one block's products with a target block stay in L2.
const ROWS: usize = 128;
/// Rows of `b` per block.
const COLS: usize = 1024;

/// `out[r·cols + c] = ⟨a[r], b[c]⟩` for row-major `a` (rows × K) and `b` (cols × K): one
/// single-threaded GEMM (the `gemm` crate: the same kernels as burn's CPU backend).
fn dot_block<const K: usize>(a: &[[f32; K]], b: &[[f32; K]], out: &mut [f32]) {
    let (rows, cols) = (a.len(), b.len());
    assert!(out.len() >= rows * cols);
    // SAFETY: the three pointers cover rows×K, cols×K and rows×cols f32 (checked above), and
    // the strides below stay inside them: dst row-major (rows, cols), lhs row-major (rows, K),
    // rhs = bᵀ read from row-major b (column stride K, row stride 1).
    unsafe {
        gemm::gemm(
            rows,
            cols,
            K,
            out.as_mut_ptr(),
            1,
            cols as isize,
            false,
            a.as_ptr() as *const f32,
            1,
            K as isize,
            b.as_ptr() as *const f32,
            K as isize,
            1,
            0.0,
            1.0,
            false,
            false,
            false,
            gemm::Parallelism::None,
        );
    }
}

/// Each query's `NN` nearest points, nearest first: (index, squared distance); unused slots hold
/// `u32::MAX`.
type Knn<const NN: usize> = Vec<[(u32, f32); NN]>;

/// Inserts (j, d) into a sorted top-`NN` list (ties keep the earlier, lower index).
#[inline]
fn insert<const NN: usize>(best: &mut [(u32, f32); NN], j: u32, d: f32) {
    if d < best[NN - 1].1 {
        let mut k = NN - 1;
        while k > 0 && d < best[k - 1].1 {
            best[k] = best[k - 1];
            k -= 1;
        }
        best[k] = (j, d);
    }
}

/// For every row of `a`, its `NN` nearest rows of `b` as (index, squared distance), and the same
/// for every row of `b` against `a`: exhaustive (kd-trees lose to brute force in 33 dimensions),
/// as ‖x‖² + ‖y‖² − 2⟨x, y⟩ with the inner products by blocked GEMM. Ties keep the lowest index.
fn knn_both_ways<const K: usize, const NN: usize>(a: &[[f32; K]], b: &[[f32; K]]) -> (Knn<NN>, Knn<NN>) {
    let m = b.len();
    let empty = [(u32::MAX, f32::INFINITY); NN];
    let norm = |r: &[f32; K]| r.iter().map(|x| x * x).sum::<f32>();
    let bn: Vec<f32> = b.iter().map(norm).collect();
    let parts: Vec<(Knn<NN>, Knn<NN>)> = a
        .par_chunks(ROWS)
        .enumerate()
        .map(|(c, rows)| {
            let mut fwd = vec![empty; rows.len()];
            let mut back = vec![empty; m];
            let an: Vec<f32> = rows.iter().map(norm).collect();
            let mut g = vec![0f32; ROWS * COLS];
            for (cb, cols) in b.chunks(COLS).enumerate() {
                let j0 = cb * COLS;
                dot_block(rows, cols, &mut g);
                for (r, best) in fwd.iter_mut().enumerate() {
                    let i = (c * ROWS + r) as u32;
                    let line = &g[r * cols.len()..(r + 1) * cols.len()];
                    for (jj, (&dot, (&nb, back_j))) in line.iter().zip(bn[j0..].iter().zip(&mut back[j0..])).enumerate()
                    {
                        let d = (an[r] + nb - 2.0 * dot).max(0.0);
                        insert(best, (j0 + jj) as u32, d);
                        insert(back_j, i, d);
                    }
                }
            }
            (fwd, back)
        })
        .collect();
    let mut fwd = Vec::with_capacity(a.len());
    let mut back = vec![empty; m];
    for (f, b) in parts {
        fwd.extend(f);
        for (x, y) in back.iter_mut().zip(b) {
            // chunks come in order: ties keep the lowest index
            for (j, d) in y {
                if j != u32::MAX {
                    insert(x, j, d);
                }
            }
        }
    }
    (fwd, back)
}

/// [`knn_both_ways`] with one neighbour: each row's nearest.
fn nearest_both_ways<const K: usize>(a: &[[f32; K]], b: &[[f32; K]]) -> (Nearest, Nearest) {
    let (f, b) = knn_both_ways::<K, 1>(a, b);
    (f.into_iter().map(|x| x[0]).collect(), b.into_iter().map(|x| x[0]).collect())
}

/// The wider correspondence set at low overlap (issue 28 §1): every source descriptor's 3
/// nearest target descriptors and every target descriptor's 3 nearest source ones, each pair
/// once, sorted by (distance, source index) and capped at `max_matches`. A true match that is
/// only a second or third neighbour (common where little of the clouds overlaps) stays in.
pub fn match_features_knn<const K: usize>(src: &[[f32; K]], tgt: &[[f32; K]], max_matches: usize) -> Vec<FeatureMatch> {
    if src.is_empty() || tgt.is_empty() {
        return Vec::new();
    }
    let (fwd, back) = knn_both_ways::<K, KNN>(src, tgt);
    let mut all: Vec<FeatureMatch> = Vec::with_capacity(KNN * (src.len() + tgt.len()));
    for (i, row) in fwd.iter().enumerate() {
        all.extend(row.iter().filter(|x| x.0 != u32::MAX).map(|&(j, d2)| (i as u32, j, d2.sqrt())));
    }
    for (j, row) in back.iter().enumerate() {
        all.extend(row.iter().filter(|x| x.0 != u32::MAX).map(|&(i, d2)| (i, j as u32, d2.sqrt())));
    }
    all.sort_by_key(|a| (a.0, a.1));
    all.dedup_by(|a, b| (a.0, a.1) == (b.0, b.1));
    all.sort_by(|a, b| a.2.total_cmp(&b.2).then(a.0.cmp(&b.0)).then(a.1.cmp(&b.1)));
    all.truncate(max_matches);
    all
}

/// Neighbours per descriptor of [`match_features_knn`], both ways.
pub const KNN: usize = 3;

/// Matches between descriptor sets, sorted by (distance, source index). Empty when either set is.
pub fn match_features<const K: usize>(src: &[[f32; K]], tgt: &[[f32; K]], cfg: &MatchConfig) -> Vec<FeatureMatch> {
    if src.is_empty() || tgt.is_empty() {
        return Vec::new();
    }
    let (fwd, back) = nearest_both_ways(src, tgt);
    let by_distance = |a: &FeatureMatch, b: &FeatureMatch| a.2.total_cmp(&b.2).then(a.0.cmp(&b.0));
    let (mut mutual, mut one_way): (Vec<FeatureMatch>, Vec<FeatureMatch>) = fwd
        .iter()
        .enumerate()
        .map(|(i, &(j, d2))| (i as u32, j, d2.sqrt()))
        .partition(|&(i, j, _)| back[j as usize].0 == i);
    mutual.sort_by(by_distance);
    if mutual.len() < cfg.min_matches {
        one_way.sort_by(by_distance);
        mutual.extend(one_way.into_iter().take(cfg.min_matches - mutual.len()));
        mutual.sort_by(by_distance);
    }
    mutual.truncate(cfg.max_matches);
    mutual
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The blocked GEMM search finds the same nearest rows as a plain double loop (distances to
    /// 1e-4 relative), both ways, across several row and column blocks.
    #[test]
    fn nearest_both_ways_equals_the_plain_search() {
        let mut s = 7u64;
        let mut r = || {
            s = s.wrapping_mul(6364136223846793005).wrapping_add(1442695040888963407);
            ((s >> 40) as f32) / (1u64 << 24) as f32
        };
        let a: Vec<[f32; 33]> = (0..300).map(|_| std::array::from_fn(|_| r())).collect();
        let b: Vec<[f32; 33]> = (0..2500).map(|_| std::array::from_fn(|_| r())).collect();
        let d = |x: &[f32; 33], y: &[f32; 33]| x.iter().zip(y).map(|(p, q)| (p - q) * (p - q)).sum::<f32>();
        let (fwd, back) = nearest_both_ways(&a, &b);
        for (i, &(j, dd)) in fwd.iter().enumerate() {
            let best = b.iter().map(|y| d(&a[i], y)).fold(f32::INFINITY, f32::min);
            assert!((d(&a[i], &b[j as usize]) - best).abs() <= 1e-4 * best && (dd - best).abs() <= 1e-4 * best);
        }
        for (j, &(i, _)) in back.iter().enumerate() {
            let best = a.iter().map(|x| d(x, &b[j])).fold(f32::INFINITY, f32::min);
            assert!((d(&a[i as usize], &b[j]) - best).abs() <= 1e-4 * best, "target {j}");
        }
    }

    #[test]
    fn knn_matches_hold_the_second_neighbours_both_ways_once() {
        let src = [[0.0f32, 0.0], [1.0, 0.0], [5.0, 5.0]];
        let tgt = [[0.1f32, 0.0], [1.1, 0.0]];
        let m = match_features_knn(&src, &tgt, 100);
        // every pair is within 3 neighbours one way or the other: all 6, each once
        assert_eq!(m.len(), 6);
        assert!(m[0].0 == m[0].1 && m[0].0 < 2 && m[0].2 < 0.11, "{:?}", m[0]);
        assert!(m.windows(2).all(|w| w[0].2 <= w[1].2));
        assert_eq!(match_features_knn(&src, &tgt, 2).len(), 2);
        // the same nearest neighbours as the one-neighbour search
        let (f1, _) = nearest_both_ways(&src, &tgt);
        let (f3, _) = knn_both_ways::<2, 3>(&src, &tgt);
        assert!(f1.iter().zip(&f3).all(|(a, b)| a.0 == b[0].0));
    }

    #[test]
    fn mutual_matches_first_then_one_way_to_the_minimum() {
        let src = [[0.0f32, 0.0], [1.0, 0.0], [5.0, 5.0]];
        let tgt = [[0.1f32, 0.0], [1.1, 0.0]];
        let m = match_features(&src, &tgt, &MatchConfig { min_matches: 0, max_matches: 10 });
        let mut pairs: Vec<(u32, u32)> = m.iter().map(|x| (x.0, x.1)).collect();
        pairs.sort();
        assert_eq!(pairs, vec![(0, 0), (1, 1)]);
        let m = match_features(&src, &tgt, &MatchConfig { min_matches: 3, max_matches: 10 });
        assert_eq!(m.len(), 3);
        assert_eq!((m[2].0, m[2].1), (2, 1), "the one-way match of the far point comes last");
        let m = match_features(&src, &tgt, &MatchConfig { min_matches: 3, max_matches: 1 });
        assert_eq!(m.len(), 1);
        assert!(match_features::<2>(&[], &tgt, &MatchConfig::default()).is_empty());
    }
}
