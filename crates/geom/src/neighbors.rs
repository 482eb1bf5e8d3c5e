//! Radius neighbours with GeoTransformer's exact rule (SPEC §2.3): same-cloud supports with f32
//! `(dx² + dy²) + dz² < f32(r)²`, sorted by (distance, index), matrix width = max count over the
//! stacked batch truncated to `limit`, padded with the shadow index = number of supports.
//! kiddo finds the candidates (with a slightly inflated radius); the strict f32 rule decides.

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

    /// Local indices with `squared_distance < r2` (strict), sorted by (distance, index), into `out`.
    pub fn within_sorted(&self, q: &[f32; 3], r2: f32, out: &mut Vec<(f32, u32)>) {
        out.clear();
        let Some(tree) = &self.tree else { return };
        // inflate so that kiddo's own rounding can never drop a point the f32 rule keeps
        let probe = r2 * (1.0 + 1e-4) + f32::MIN_POSITIVE;
        let hits = tree.query(q).within::<SquaredEuclidean<f32>>(probe).unsorted().execute();
        for h in hits {
            let j = h.item as u32;
            let d = squared_distance(q, &self.points[j as usize]);
            if d < r2 {
                out.push((d, j));
            }
        }
        out.sort_unstable_by(|a, b| a.0.total_cmp(&b.0).then(a.1.cmp(&b.1)));
    }

    /// Index and squared distance of the nearest point (ties: lowest index).
    pub fn nearest(&self, q: &[f32; 3]) -> Option<(u32, f32)> {
        let tree = self.tree.as_ref()?;
        let h = tree.query(q).nearest_one::<SquaredEuclidean<f32>>().execute();
        Some((h.item as u32, h.distance))
    }

    /// The `k` nearest points sorted by (distance, index).
    pub fn nearest_k(&self, q: &[f32; 3], k: usize) -> Vec<(f32, u32)> {
        let Some(tree) = &self.tree else { return Vec::new() };
        let Some(k) = std::num::NonZeroUsize::new(k.min(self.points.len())) else { return Vec::new() };
        let mut v: Vec<(f32, u32)> = tree
            .query(q)
            .nearest_n::<SquaredEuclidean<f32>>(k)
            .execute()
            .into_iter()
            .map(|h| (h.distance, h.item as u32))
            .collect();
        v.sort_unstable_by(|a, b| a.0.total_cmp(&b.0).then(a.1.cmp(&b.1)));
        v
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
    let mut rows: Vec<Vec<u32>> = Vec::with_capacity(queries.len());
    let (mut q0, mut s0) = (0usize, 0usize);
    for (&nq, &ns) in q_lengths.iter().zip(s_lengths) {
        let index = CloudIndex::new(&supports[s0..s0 + ns]);
        let offset = s0 as u32;
        let part: Vec<Vec<u32>> = queries[q0..q0 + nq]
            .par_iter()
            .map_init(Vec::new, |buf, q| {
                index.within_sorted(q, r2, buf);
                let keep = if limit > 0 { buf.len().min(limit) } else { buf.len() };
                buf[..keep].iter().map(|&(_, j)| j + offset).collect()
            })
            .collect();
        rows.extend(part);
        q0 += nq;
        s0 += ns;
    }
    let shadow = supports.len() as u32;
    let cols = rows.iter().map(Vec::len).max().unwrap_or(0);
    let mut data = vec![shadow; rows.len() * cols];
    for (i, r) in rows.iter().enumerate() {
        data[i * cols..i * cols + r.len()].copy_from_slice(r);
    }
    NeighborMatrix { rows: rows.len(), cols, shadow, data }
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
}
