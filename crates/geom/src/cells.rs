//! The dense cell grid behind [`crate::RadiusIndex`] (SPEC §2.3's candidates): points bucketed
//! into cubic cells of side ≥ r, so that every support within r of a query lies in the 27 cells
//! around it, with the coordinates in cell order per axis for vectorised distance tests.

use crate::neighbors::squared_distance;
use std::ops::Range;

/// Points bucketed into cubic cells of side ≥ r (counting sort), so that every support within r
/// of a query lies in the 27 cells around the query's cell.
pub(crate) struct CellGrid<'a> {
    pub(crate) points: &'a [[f32; 3]],
    origin: [f64; 3],
    inv_cell: f64,
    dims: [i64; 3],
    /// starts[c]..starts[c + 1] indexes `order` and `sorted` for cell c.
    starts: Vec<u32>,
    pub(crate) order: Vec<u32>,
    /// The points' coordinates in cell order, one array per axis: a query scans its rows of
    /// cells as contiguous memory, eight distances at a time.
    sorted: [Vec<f32>; 3],
}

/// Above this many cells (16 MB of offsets) the kd-tree is used instead.
const MAX_GRID_CELLS: i64 = 1 << 22;

impl<'a> CellGrid<'a> {
    pub(crate) fn new(points: &'a [[f32; 3]], radius: f32) -> Option<Self> {
        if points.is_empty() || radius.is_nan() || radius <= 0.0 {
            return None;
        }
        let cell = radius as f64 * (1.0 + 1e-6);
        let mut lo = [f64::INFINITY; 3];
        let mut hi = [f64::NEG_INFINITY; 3];
        for p in points {
            for k in 0..3 {
                lo[k] = lo[k].min(p[k] as f64);
                hi[k] = hi[k].max(p[k] as f64);
            }
        }
        let inv_cell = 1.0 / cell;
        let mut dims = [0i64; 3];
        for k in 0..3 {
            dims[k] = ((hi[k] - lo[k]) * inv_cell).floor() as i64 + 1;
        }
        let n_cells = dims[0].checked_mul(dims[1])?.checked_mul(dims[2])?;
        if n_cells > MAX_GRID_CELLS {
            return None;
        }
        let mut g = CellGrid {
            points,
            origin: lo,
            inv_cell,
            dims,
            starts: vec![0; n_cells as usize + 1],
            order: vec![0; points.len()],
            sorted: Default::default(),
        };
        let cells: Vec<u32> = points.iter().map(|p| g.cell_of(p)).collect();
        for &c in &cells {
            g.starts[c as usize + 1] += 1;
        }
        for c in 0..n_cells as usize {
            g.starts[c + 1] += g.starts[c];
        }
        let mut fill = g.starts.clone();
        for (i, &c) in cells.iter().enumerate() {
            g.order[fill[c as usize] as usize] = i as u32;
            fill[c as usize] += 1;
        }
        g.sorted = [0, 1, 2].map(|k| g.order.iter().map(|&j| points[j as usize][k]).collect());
        Some(g)
    }

    fn coords(&self, p: &[f32; 3]) -> [i64; 3] {
        let mut c = [0i64; 3];
        for k in 0..3 {
            c[k] = ((p[k] as f64 - self.origin[k]) * self.inv_cell).floor() as i64;
        }
        c
    }

    fn cell_of(&self, p: &[f32; 3]) -> u32 {
        let c = self.coords(p);
        let c = [c[0].clamp(0, self.dims[0] - 1), c[1].clamp(0, self.dims[1] - 1), c[2].clamp(0, self.dims[2] - 1)];
        (c[0] + self.dims[0] * (c[1] + self.dims[1] * c[2])) as u32
    }

    /// The ranges of `order` and `sorted` of the 27 cells around q's, one per row of three cells
    /// (cells x−1..x+1 are contiguous there).
    pub(crate) fn ranges(&self, q: &[f32; 3]) -> impl Iterator<Item = Range<usize>> {
        // gathered first, so that a caller's loop over them is one plain loop (ISS's scatter
        // vectorises in it)
        let c = self.coords(q);
        let span = |k: usize| ((c[k] - 1).max(0), (c[k] + 1).min(self.dims[k] - 1));
        let ((x0, x1), (y0, y1), (z0, z1)) = (span(0), span(1), span(2));
        let (mut out, mut len) = ([(0usize, 0usize); 9], 0);
        if x0 <= x1 {
            for z in z0..=z1 {
                for y in y0..=y1 {
                    let row = self.dims[0] * (y + self.dims[1] * z);
                    out[len] =
                        (self.starts[(row + x0) as usize] as usize, self.starts[(row + x1) as usize + 1] as usize);
                    len += 1;
                }
            }
        }
        out.into_iter().take(len).map(|(a, b)| a..b)
    }

    /// The coordinates of the points of `r` (a range of [`Self::ranges`]), per axis.
    pub(crate) fn run(&self, r: Range<usize>) -> [&[f32]; 3] {
        let [xs, ys, zs] = &self.sorted;
        [&xs[r.clone()], &ys[r.clone()], &zs[r]]
    }

    pub(crate) fn fold_within<A>(
        &self,
        q: &[f32; 3],
        r2: f32,
        acc: A,
        mut f: impl FnMut(A, f32, u32, [f32; 3]) -> A,
    ) -> A {
        self.ranges(q).fold(acc, |acc, r| scan(q, r2, self.run(r.clone()), &self.order[r], acc, &mut f))
    }
}

/// Folds `f(acc, d², ids[k], point k)` over every k with d² = |q − point k|² < r2, the points
/// given per axis: the distances of eight candidates at a time (vectorised; [`squared_distance`]'s
/// arithmetic, so the same hits), then the hits among them in order.
#[inline]
pub(crate) fn scan<A>(
    q: &[f32; 3],
    r2: f32,
    [xs, ys, zs]: [&[f32]; 3],
    ids: &[u32],
    mut acc: A,
    f: &mut impl FnMut(A, f32, u32, [f32; 3]) -> A,
) -> A {
    const W: usize = 8;
    let n = ids.len();
    let (xs, ys, zs) = (&xs[..n], &ys[..n], &zs[..n]);
    let full = n - n % W;
    for (((x, y), z), id) in xs.chunks_exact(W).zip(ys.chunks_exact(W)).zip(zs.chunks_exact(W)).zip(ids.chunks_exact(W))
    {
        let mut d = [0f32; W];
        for l in 0..W {
            let (dx, dy, dz) = (q[0] - x[l], q[1] - y[l], q[2] - z[l]);
            d[l] = dx * dx + dy * dy + dz * dz;
        }
        let mut hits = 0u32;
        for (l, &dl) in d.iter().enumerate() {
            hits |= ((dl < r2) as u32) << l;
        }
        while hits != 0 {
            let l = hits.trailing_zeros() as usize;
            acc = f(acc, d[l], id[l], [x[l], y[l], z[l]]);
            hits &= hits - 1;
        }
    }
    for k in full..n {
        let p = [xs[k], ys[k], zs[k]];
        let d = squared_distance(q, &p);
        if d < r2 {
            acc = f(acc, d, ids[k], p);
        }
    }
    acc
}
