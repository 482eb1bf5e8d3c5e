//! Radius neighbours with GeoTransformer's exact rule (SPEC §2.3): same-cloud supports with f32
//! `(dx² + dy²) + dz² < f32(r)²`, sorted by (distance, index), matrix width = max count over the
//! stacked batch truncated to `limit`, padded with the shadow index = number of supports.
//! Candidates come from a dense cell grid (cell ≥ r, 27 cells per query) when the support's
//! bounding box is small enough in cells, else from kiddo; the strict f32 rule always decides.

use crate::cells::{scan, CellGrid};
use kiddo::{ImmutableKdTree, SquaredEuclidean};
use rayon::prelude::*;

/// A row-major (rows × cols) matrix of global support indices; empty slots hold `shadow`.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct NeighborMatrix {
    pub rows: usize,
    pub cols: usize,
    /// Padding index (the total number of support points).
    pub shadow: u32,
    pub data: Vec<u32>,
}

impl NeighborMatrix {
    pub fn row(&self, i: usize) -> &[u32] {
        &self.data[i * self.cols..(i + 1) * self.cols]
    }
    /// Number of real (non-shadow) neighbours of row `i`.
    pub fn count(&self, i: usize) -> usize {
        self.row(i).iter().filter(|&&j| j != self.shadow).count()
    }
}

/// The reference's squared distance, in this exact f32 evaluation order.
#[inline(always)]
pub fn squared_distance(a: &[f32; 3], b: &[f32; 3]) -> f32 {
    let dx = a[0] - b[0];
    let dy = a[1] - b[1];
    let dz = a[2] - b[2];
    dx * dx + dy * dy + dz * dz
}

#[inline]
fn by_distance_then_index(a: &(f32, u32), b: &(f32, u32)) -> std::cmp::Ordering {
    a.0.total_cmp(&b.0).then(a.1.cmp(&b.1))
}

/// A kd-tree over one cloud's points.
pub struct CloudIndex<'a> {
    points: &'a [[f32; 3]],
    tree: Option<ImmutableKdTree<f32, 3>>,
}

impl<'a> CloudIndex<'a> {
    pub fn new(points: &'a [[f32; 3]]) -> Self {
        let tree = if points.is_empty() { None } else { ImmutableKdTree::new_from_slice(points).ok() };
        CloudIndex { points, tree }
    }

    pub fn points(&self) -> &'a [[f32; 3]] {
        self.points
    }

    /// Calls `f(d², j)` for every local index j with `squared_distance < r2` (strict), unsorted.
    pub fn visit_within(&self, q: &[f32; 3], r2: f32, mut f: impl FnMut(f32, u32)) {
        let Some(tree) = &self.tree else { return };
        // inflate so that kiddo's own rounding can never drop a point the f32 rule keeps
        let probe = r2 * (1.0 + 1e-4) + f32::MIN_POSITIVE;
        let pts = self.points;
        tree.query(q).within::<SquaredEuclidean<f32>>(probe).unsorted().visit(|h| {
            let j = h.item;
            let d = squared_distance(q, &pts[j as usize]);
            if d < r2 {
                f(d, j);
            }
        });
    }

    /// Local indices with `squared_distance < r2` (strict), unsorted, into `out`.
    pub fn within_unsorted(&self, q: &[f32; 3], r2: f32, out: &mut Vec<(f32, u32)>) {
        out.clear();
        self.visit_within(q, r2, |d, j| out.push((d, j)));
    }

    /// Like [`Self::within_unsorted`], sorted by (distance, index).
    pub fn within_sorted(&self, q: &[f32; 3], r2: f32, out: &mut Vec<(f32, u32)>) {
        self.within_unsorted(q, r2, out);
        out.sort_unstable_by(by_distance_then_index);
    }

    /// Index and squared distance of the nearest point (ties: lowest index).
    pub fn nearest(&self, q: &[f32; 3]) -> Option<(u32, f32)> {
        let tree = self.tree.as_ref()?;
        let h = tree.query(q).nearest_one::<SquaredEuclidean<f32>>().execute();
        Some((h.item, h.distance))
    }

    /// The `k` nearest points sorted by (distance, index).
    pub fn nearest_k(&self, q: &[f32; 3], k: usize) -> Vec<(f32, u32)> {
        let Some(tree) = &self.tree else {
            return Vec::new();
        };
        let Some(k) = std::num::NonZeroUsize::new(k.min(self.points.len())) else {
            return Vec::new();
        };
        let mut v: Vec<(f32, u32)> = tree
            .query(q)
            .nearest_n::<SquaredEuclidean<f32>>(k)
            .execute()
            .into_iter()
            .map(|h| (h.distance, h.item))
            .collect();
        v.sort_unstable_by(by_distance_then_index);
        v
    }
}

/// Fixed-radius search over one cloud, for queries of radius ≤ the one it was built for: a cell
/// grid of that side (27 cells per query), or the kd-tree where the grid would be too large.
pub struct RadiusIndex<'a>(Search<'a>);

enum Search<'a> {
    Grid(CellGrid<'a>),
    Tree(CloudIndex<'a>),
}

impl<'a> RadiusIndex<'a> {
    pub fn new(points: &'a [[f32; 3]], radius: f32) -> Self {
        RadiusIndex(match CellGrid::new(points, radius) {
            Some(g) => Search::Grid(g),
            None => Search::Tree(CloudIndex::new(points)),
        })
    }

    pub fn points(&self) -> &'a [[f32; 3]] {
        match &self.0 {
            Search::Grid(g) => g.points,
            Search::Tree(t) => t.points(),
        }
    }

    /// Calls `f(d², j)` for every point with d² < r2 (r2 at most the build radius squared),
    /// unsorted: for callers that fold the supports as they come (no buffer).
    pub fn visit_within(&self, q: &[f32; 3], r2: f32, mut f: impl FnMut(f32, u32)) {
        self.fold_within(q, r2, (), |(), d, j, _| f(d, j))
    }

    /// Folds `f(acc, d², j, point j)` over every point with d² < r2 (r2 at most the build radius
    /// squared), unsorted. The accumulator passes by value, so a fold of sums (a scatter matrix)
    /// stays in registers where a closure over `&mut` sums would go through memory at every hit.
    pub fn fold_within<A>(&self, q: &[f32; 3], r2: f32, init: A, mut f: impl FnMut(A, f32, u32, [f32; 3]) -> A) -> A {
        match &self.0 {
            Search::Grid(g) => g.fold_within(q, r2, init, f),
            Search::Tree(t) => {
                let pts = t.points();
                let mut acc = Some(init);
                t.visit_within(q, r2, |d, j| acc = acc.take().map(|a| f(a, d, j, pts[j as usize])));
                acc.expect("the fold's state is put back after every hit")
            }
        }
    }

    /// Runs of points, given per axis, that together hold every point within the build radius
    /// of `q` and others besides: for callers that test the distance themselves, vectorised over
    /// a run (ISS's scatter). None for a kd-tree index (use [`Self::fold_within`]).
    pub fn candidate_runs(&self, q: &[f32; 3]) -> Option<impl Iterator<Item = [&[f32]; 3]> + '_> {
        let Search::Grid(g) = &self.0 else { return None };
        Some(g.ranges(q).map(|r| g.run(r)))
    }

    /// Whether `f(d², j)` holds for every point with d² < r2 (r2 at most the build radius
    /// squared), stopping at the first that fails (ISS's non-maximum suppression).
    pub fn all_within(&self, q: &[f32; 3], r2: f32, mut f: impl FnMut(f32, u32) -> bool) -> bool {
        match &self.0 {
            // a failed test skips the rest of its run's hits, then the other runs
            Search::Grid(g) => {
                g.ranges(q).all(|r| scan(q, r2, g.run(r.clone()), &g.order[r], true, &mut |ok, d, j, _| ok && f(d, j)))
            }
            Search::Tree(t) => {
                let mut all = true;
                t.visit_within(q, r2, |d, j| all = all && f(d, j));
                all
            }
        }
    }

    /// (d², index) of every point with d² < r2 (r2 at most the build radius squared), unsorted.
    pub fn within_unsorted(&self, q: &[f32; 3], r2: f32, out: &mut Vec<(f32, u32)>) {
        out.clear();
        self.visit_within(q, r2, |d, j| out.push((d, j)));
    }

    /// Index and squared distance of the nearest point with d² < r2 (ties: lowest index), r2 at
    /// most the build radius squared: what [`CloudIndex::nearest`] finds where it is that near,
    /// at the cost of a radius search (a far query looks at 27 cells, not down a tree).
    pub fn nearest_within(&self, q: &[f32; 3], r2: f32) -> Option<(u32, f32)> {
        let mut best: Option<(u32, f32)> = None;
        self.visit_within(q, r2, |d, j| {
            if best.is_none_or(|(bj, bd)| d < bd || (d == bd && j < bj)) {
                best = Some((j, d));
            }
        });
        best
    }

    /// Hits as sortable keys: d² ≥ 0, so its f32 bits order like the value; (d², index) order
    /// is the order of `bits << 32 | index`.
    fn within_keys(&self, q: &[f32; 3], r2: f32, out: &mut Vec<u64>) {
        out.clear();
        self.visit_within(q, r2, |d, j| out.push(((d.to_bits() as u64) << 32) | j as u64));
    }
}

/// `radius_search(queries, supports, r, limit)` of the reference on stacked batches: cloud c of the
/// queries searches only cloud c of the supports. `limit = 0` means unlimited.
pub fn radius_search(
    queries: &[[f32; 3]],
    q_lengths: &[usize],
    supports: &[[f32; 3]],
    s_lengths: &[usize],
    radius: f32,
    limit: usize,
) -> NeighborMatrix {
    assert_eq!(q_lengths.len(), s_lengths.len(), "one support cloud per query cloud");
    let r2 = radius * radius;
    let shadow = supports.len() as u32;
    // Rows are written into a flat buffer `cap` wide (the limit, or the largest count when
    // unlimited), then compacted to the true width.
    let (mut q0, mut s0) = (0usize, 0usize);
    let mut blocks: Vec<(Vec<u32>, Vec<u32>, usize)> = Vec::new();
    for (&nq, &ns) in q_lengths.iter().zip(s_lengths) {
        let index = RadiusIndex::new(&supports[s0..s0 + ns], radius);
        let offset = s0 as u32;
        let queries = &queries[q0..q0 + nq];
        let cap = if limit > 0 {
            limit
        } else {
            queries
                .par_iter()
                .map_init(Vec::new, |buf, q| {
                    index.within_keys(q, r2, buf);
                    buf.len()
                })
                .max()
                .unwrap_or(0)
        };
        let mut data = vec![shadow; nq * cap];
        let mut counts = vec![0u32; nq];
        if cap > 0 {
            data.par_chunks_mut(cap).zip(counts.par_iter_mut()).zip(queries.par_iter()).for_each_init(
                Vec::new,
                |buf, ((row, count), q)| {
                    index.within_keys(q, r2, buf);
                    let keep = buf.len().min(cap);
                    if keep < buf.len() {
                        buf.select_nth_unstable(keep - 1);
                        buf.truncate(keep);
                    }
                    buf.sort_unstable();
                    for (slot, &key) in row.iter_mut().zip(buf.iter()) {
                        *slot = key as u32 + offset;
                    }
                    *count = keep as u32;
                },
            );
        }
        blocks.push((data, counts, cap));
        q0 += nq;
        s0 += ns;
    }
    let cols = blocks.iter().flat_map(|(_, c, _)| c.iter().map(|&c| c as usize)).max().unwrap_or(0);
    let rows = q0;
    let mut data = Vec::with_capacity(rows * cols);
    for (block, counts, cap) in &blocks {
        if *cap == cols {
            data.extend_from_slice(block);
        } else if *cap == 0 {
            data.resize(data.len() + counts.len() * cols, shadow);
        } else {
            for r in block.chunks(*cap) {
                let n = r.len().min(cols);
                data.extend_from_slice(&r[..n]);
                data.resize(data.len() + cols - n, shadow);
            }
        }
    }
    NeighborMatrix { rows, cols, shadow, data }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn strict_radius_sorted_and_padded() {
        let ref_pts = [[0.0f32, 0.0, 0.0], [1.0, 0.0, 0.0], [0.5, 0.0, 0.0]];
        let src_pts = [[10.0f32, 0.0, 0.0]];
        let all: Vec<[f32; 3]> = ref_pts.iter().chain(src_pts.iter()).copied().collect();
        let m = radius_search(&all, &[3, 1], &all, &[3, 1], 1.0, 0);
        assert_eq!(m.cols, 3);
        assert_eq!(m.row(0), &[0, 2, 4]); // distance exactly 1.0 is excluded (strict <); shadow = 4
        assert_eq!(m.row(2), &[2, 0, 1]); // tie of 0 and 1 at 0.5: index order
        assert_eq!(m.row(3), &[3, 4, 4]); // src cloud only, global index
        let m = radius_search(&all, &[3, 1], &all, &[3, 1], 1.0, 1);
        assert_eq!(m.cols, 1);
    }

    /// The nearest point within r by the radius search is the kd-tree's nearest wherever that is
    /// nearer than r, and nothing elsewhere; a tie goes to the lower index.
    #[test]
    fn nearest_within_matches_the_tree() {
        let mut s = 7u64;
        let mut r = || {
            s = s.wrapping_mul(6364136223846793005).wrapping_add(1442695040888963407);
            ((s >> 40) as f32) / (1u64 << 24) as f32
        };
        let pts: Vec<[f32; 3]> = (0..3000).map(|_| [r(), r(), 0.2 * r()]).collect();
        let (tree, grid) = (CloudIndex::new(&pts), RadiusIndex::new(&pts, 0.05));
        let mut found = 0;
        for _ in 0..2000 {
            let q = [1.4 * r() - 0.2, 1.4 * r() - 0.2, 0.6 * r() - 0.2];
            let (j, d) = tree.nearest(&q).unwrap();
            match grid.nearest_within(&q, 0.05 * 0.05) {
                Some((k, e)) => {
                    found += 1;
                    assert!(d < 0.0025 && e == squared_distance(&q, &pts[k as usize]) && (k == j || e == d), "{q:?}");
                }
                None => assert!(d >= 0.0025 * (1.0 - 1e-5), "{q:?}: the tree has {d}"),
            }
        }
        assert!(found > 200 && found < 2000, "{found} of 2000 queries have a point within r");
        let twins = [[0.0f32, 0.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 0.0]];
        let g = RadiusIndex::new(&twins, 0.5);
        assert_eq!(g.nearest_within(&[0.1, 0.0, 0.0], 0.25), Some((0, squared_distance(&[0.1, 0.0, 0.0], &twins[0]))));
        assert_eq!(g.nearest_within(&[0.5, 0.0, 0.0], 0.2), None);
    }

    #[test]
    fn all_within_stops_at_the_first_failure_and_agrees_with_a_visit() {
        let pts: Vec<[f32; 3]> = (0..400).map(|i| [(i % 20) as f32 * 0.01, (i / 20) as f32 * 0.01, 0.0]).collect();
        let index = RadiusIndex::new(&pts, 0.05);
        for (i, q) in pts.iter().enumerate() {
            let below = |j: u32| (j as usize) <= i + 25;
            let mut all = true;
            index.visit_within(q, 0.05 * 0.05, |_, j| all &= below(j));
            let mut calls_after_failure = 0;
            let mut failed = false;
            let got = index.all_within(q, 0.05 * 0.05, |_, j| {
                calls_after_failure += failed as usize;
                failed |= !below(j);
                below(j)
            });
            assert_eq!(got, all);
            assert_eq!(calls_after_failure, 0, "no test after the first failure");
        }
    }
}
