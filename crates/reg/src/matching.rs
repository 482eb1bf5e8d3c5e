//! Correspondences from descriptors: mutual nearest neighbours in feature space (the front end of
//! FPFH-based registration, as in SC²-PCR's and Open3D's pipelines), topped up with the best
//! one-way matches when the mutual ones are too few, capped at the closest ones.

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

/// For every row of `a`, the nearest row of `b` as (index, squared distance), and the same for
/// every row of `b` against `a`: one exhaustive pass over all pairs (kd-trees lose to brute force
/// in 33 dimensions), with `b` transposed so the inner loop runs over contiguous target values.
fn nearest_both_ways<const K: usize>(a: &[[f32; K]], b: &[[f32; K]]) -> (Nearest, Nearest) {
    let m = b.len();
    let mut bt = vec![0f32; K * m];
    for (j, row) in b.iter().enumerate() {
        for k in 0..K {
            bt[k * m + j] = row[k];
        }
    }
    let bn: Vec<f32> = b.iter().map(|r| r.iter().map(|x| x * x).sum()).collect();
    const CHUNK: usize = 64;
    let parts: Vec<(Nearest, Nearest)> = a
        .par_chunks(CHUNK)
        .enumerate()
        .map(|(c, rows)| {
            let mut fwd = Vec::with_capacity(rows.len());
            let mut back = vec![(u32::MAX, f32::INFINITY); m];
            let mut acc = vec![0f32; m];
            for (r, q) in rows.iter().enumerate() {
                let i = (c * CHUNK + r) as u32;
                let qn: f32 = q.iter().map(|x| x * x).sum();
                acc.copy_from_slice(&bn);
                for k in 0..K {
                    let f = -2.0 * q[k];
                    for (x, y) in acc.iter_mut().zip(&bt[k * m..(k + 1) * m]) {
                        *x += f * y;
                    }
                }
                let mut best = (u32::MAX, f32::INFINITY);
                for (j, &d) in acc.iter().enumerate() {
                    let d = (d + qn).max(0.0);
                    if d < best.1 {
                        best = (j as u32, d);
                    }
                    if d < back[j].1 {
                        back[j] = (i, d);
                    }
                }
                fwd.push(best);
            }
            (fwd, back)
        })
        .collect();
    let mut fwd = Vec::with_capacity(a.len());
    let mut back = vec![(u32::MAX, f32::INFINITY); m];
    for (f, b) in parts {
        fwd.extend(f);
        for (x, y) in back.iter_mut().zip(b) {
            // chunks come in order: ties keep the lowest index
            if y.1 < x.1 {
                *x = y;
            }
        }
    }
    (fwd, back)
}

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
