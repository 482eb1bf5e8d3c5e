//! The cliques of MAC (Zhang et al., CVPR 2023, §3.1–3.2): the second-order compatibility graph,
//! every maximal clique by Bron–Kerbosch with Tomita's pivot in the degeneracy order of Eppstein,
//! Löffler & Strash (bit rows per neighbourhood), and node-guided selection.

use nalgebra::Vector3;
use rayon::prelude::*;

/// The second-order graph: per vertex its neighbours (ascending) and edge weights.
pub(crate) struct Graph {
    pub adj: Vec<Vec<(u32, f32)>>,
}

impl Graph {
    /// SOG of the correspondences `s[i] ↔ t[i]` at threshold `tau`, first-order edges kept at
    /// weights ≥ `keep`, and only where each end has the other among its `max_degree` strongest
    /// (a set of mostly inliers is a nearly complete graph, whose neighbourhoods would make the
    /// graph and the clique search quadratic per vertex; its strongest edges keep its cliques).
    pub fn second_order(s: &[Vector3<f64>], t: &[Vector3<f64>], tau: f64, keep: f64, max_degree: usize) -> Self {
        let n = s.len();
        let strongest: Vec<Vec<(u32, f32)>> = (0..n)
            .into_par_iter()
            .map(|i| {
                let mut row: Vec<(u32, f32)> = (0..n)
                    .filter(|&j| j != i)
                    .filter_map(|j| {
                        let d = (s[i] - s[j]).norm() - (t[i] - t[j]).norm();
                        let w = 1.0 - d * d / (tau * tau);
                        (w >= keep).then_some((j as u32, w as f32))
                    })
                    .collect();
                if row.len() > max_degree {
                    // the strongest first, the lower index on ties
                    let by_weight = |a: &(u32, f32), b: &(u32, f32)| b.1.total_cmp(&a.1).then(a.0.cmp(&b.0));
                    row.select_nth_unstable_by(max_degree - 1, by_weight);
                    row.truncate(max_degree);
                    row.sort_unstable_by_key(|x| x.0);
                }
                row
            })
            .collect();
        let has = |i: usize, j: u32| strongest[i].binary_search_by_key(&j, |x| x.0).is_ok();
        let fog: Vec<Vec<(u32, f32)>> = (0..n)
            .into_par_iter()
            .map(|i| strongest[i].iter().copied().filter(|&(j, _)| has(j as usize, i as u32)).collect())
            .collect();
        // SOG_ij = FOG_ij · Σ_k FOG_ik FOG_kj, by merging the two sorted rows
        let adj = (0..n)
            .into_par_iter()
            .map(|i| {
                let ri = &fog[i];
                ri.iter()
                    .filter_map(|&(j, wij)| {
                        let rj = &fog[j as usize];
                        let (mut a, mut b, mut sum) = (0, 0, 0f32);
                        while a < ri.len() && b < rj.len() {
                            match ri[a].0.cmp(&rj[b].0) {
                                std::cmp::Ordering::Less => a += 1,
                                std::cmp::Ordering::Greater => b += 1,
                                std::cmp::Ordering::Equal => {
                                    sum += ri[a].1 * rj[b].1;
                                    a += 1;
                                    b += 1;
                                }
                            }
                        }
                        (sum > 0.0).then_some((j, wij * sum))
                    })
                    .collect()
            })
            .collect();
        Graph { adj }
    }

    fn weight(&self, i: u32, j: u32) -> f32 {
        let r = &self.adj[i as usize];
        r.binary_search_by_key(&j, |x| x.0).map(|k| r[k].1).unwrap_or(0.0)
    }

    /// A degeneracy order (repeatedly the vertex of least remaining degree) as each vertex's rank.
    fn degeneracy_rank(&self) -> Vec<usize> {
        let n = self.adj.len();
        let mut deg: Vec<usize> = self.adj.iter().map(Vec::len).collect();
        let maxd = deg.iter().copied().max().unwrap_or(0);
        let mut buckets: Vec<Vec<u32>> = vec![Vec::new(); maxd + 1];
        for (v, &d) in deg.iter().enumerate() {
            buckets[d].push(v as u32);
        }
        let (mut rank, mut done) = (vec![usize::MAX; n], 0);
        let mut d = 0;
        while done < n {
            // a bucket may hold stale entries of vertices whose degree fell since
            match buckets[d].pop() {
                Some(v) if rank[v as usize] == usize::MAX && deg[v as usize] == d => {
                    rank[v as usize] = done;
                    done += 1;
                    for &(u, _) in &self.adj[v as usize] {
                        let u = u as usize;
                        if rank[u] == usize::MAX && deg[u] > 0 {
                            deg[u] -= 1;
                            buckets[deg[u]].push(u as u32);
                            d = d.min(deg[u]);
                        }
                    }
                }
                Some(_) => {}
                None => d += 1,
            }
        }
        rank
    }

    /// Every maximal clique of ≥ 3 vertices (at most `budget` from each vertex of the degeneracy
    /// order), each as its vertices, ascending, with its total edge weight; in a fixed order.
    /// `guided`: only those that node-guided selection can keep (each vertex's heaviest among the
    /// cliques found from one vertex: a clique heaviest for a vertex overall is heaviest among
    /// those found with it, so [`node_guided`] on the rest selects the same cliques).
    pub fn maximal_cliques(&self, budget: usize, guided: bool) -> Vec<(Vec<u32>, f64)> {
        let rank = self.degeneracy_rank();
        let per_vertex: Vec<Vec<(Vec<u32>, f64)>> = (0..self.adj.len())
            .into_par_iter()
            .map(|v| {
                let nb: Vec<u32> = self.adj[v].iter().map(|x| x.0).collect();
                let m = nb.len();
                if m < 2 {
                    return Vec::new();
                }
                let words = m.div_ceil(64);
                // the neighbourhood's own adjacency as bit rows over its local indices
                let mut rows = vec![0u64; m * words];
                for (a, &u) in nb.iter().enumerate() {
                    let ru = &self.adj[u as usize];
                    let (mut x, mut b) = (0, 0);
                    while x < ru.len() && b < m {
                        match ru[x].0.cmp(&nb[b]) {
                            std::cmp::Ordering::Less => x += 1,
                            std::cmp::Ordering::Greater => b += 1,
                            std::cmp::Ordering::Equal => {
                                rows[a * words + b / 64] |= 1 << (b % 64);
                                x += 1;
                                b += 1;
                            }
                        }
                    }
                }
                // P: the neighbours later in the order; X: the earlier ones (their cliques
                // were found from them)
                let (mut p, mut x) = (vec![0u64; words], vec![0u64; words]);
                for (b, &u) in nb.iter().enumerate() {
                    let set = if rank[u as usize] > rank[v] { &mut p } else { &mut x };
                    set[b / 64] |= 1 << (b % 64);
                }
                let mut found = Vec::new();
                let mut r = Vec::new();
                let mut left = budget;
                let mut bk = Bk { rows: &rows, words, out: &mut found, left: &mut left };
                bk.run(&mut r, p, x);
                let cliques: Vec<(Vec<u32>, f64)> = found
                    .into_iter()
                    .map(|local: Vec<u32>| {
                        let mut c: Vec<u32> = local.iter().map(|&b| nb[b as usize]).collect();
                        c.push(v as u32);
                        c.sort_unstable();
                        let mut w = 0f64;
                        for (a, &i) in c.iter().enumerate() {
                            for &j in &c[a + 1..] {
                                w += self.weight(i, j) as f64;
                            }
                        }
                        (c, w)
                    })
                    .collect();
                if !guided {
                    return cliques;
                }
                // slots: the neighbours (ascending) and v
                let slot = |u: u32| if u as usize == v { m } else { nb.binary_search(&u).unwrap_or(m) };
                let keep = node_guided_by(m + 1, &cliques, slot);
                let mut cliques: Vec<Option<(Vec<u32>, f64)>> = cliques.into_iter().map(Some).collect();
                keep.into_iter().filter_map(|k| cliques[k].take()).collect()
            })
            .collect();
        per_vertex.into_iter().flatten().collect()
    }
}

/// Bron–Kerbosch with Tomita's pivot inside one neighbourhood (local indices, bit rows).
struct Bk<'a> {
    rows: &'a [u64],
    words: usize,
    out: &'a mut Vec<Vec<u32>>,
    left: &'a mut usize,
}

impl Bk<'_> {
    fn row(&self, u: usize) -> &[u64] {
        &self.rows[u * self.words..(u + 1) * self.words]
    }

    /// R ∪ {the root} is a clique; P: candidates extending it; X: vertices already tried.
    fn run(&mut self, r: &mut Vec<u32>, mut p: Vec<u64>, mut x: Vec<u64>) {
        if *self.left == 0 {
            return;
        }
        if p.iter().all(|&w| w == 0) {
            // maximal when nothing tried extends it either; with the root, ≥ 3 vertices
            if x.iter().all(|&w| w == 0) && r.len() >= 2 {
                self.out.push(r.clone());
                *self.left -= 1;
            }
            return;
        }
        // the pivot: the vertex of P ∪ X with the most neighbours in P
        let mut pivot = 0;
        let mut best = -1i64;
        for (wi, (&a, &b)) in p.iter().zip(&x).enumerate() {
            let mut m = a | b;
            while m != 0 {
                let u = wi * 64 + m.trailing_zeros() as usize;
                m &= m - 1;
                let k: u32 = p.iter().zip(self.row(u)).map(|(a, b)| (a & b).count_ones()).sum();
                if k as i64 > best {
                    (best, pivot) = (k as i64, u);
                }
            }
        }
        let cand: Vec<u64> = p.iter().zip(self.row(pivot)).map(|(a, b)| a & !b).collect();
        for (wi, &word) in cand.iter().enumerate() {
            let mut m = word;
            while m != 0 {
                let v = wi * 64 + m.trailing_zeros() as usize;
                m &= m - 1;
                let nv = self.row(v);
                let p2: Vec<u64> = p.iter().zip(nv).map(|(a, b)| a & b).collect();
                let x2: Vec<u64> = x.iter().zip(nv).map(|(a, b)| a & b).collect();
                r.push(v as u32);
                self.run(r, p2, x2);
                r.pop();
                p[v / 64] &= !(1 << (v % 64));
                x[v / 64] |= 1 << (v % 64);
                if *self.left == 0 {
                    return;
                }
            }
        }
    }
}

/// Node-guided selection: per vertex, the clique of highest weight holding it (the first on
/// ties); the kept cliques' indices, ascending.
pub(crate) fn node_guided(n: usize, cliques: &[(Vec<u32>, f64)]) -> Vec<usize> {
    node_guided_by(n, cliques, |v| v as usize)
}

/// [`node_guided`] with the vertices mapped to `slot(v)` < `slots`.
fn node_guided_by(slots: usize, cliques: &[(Vec<u32>, f64)], slot: impl Fn(u32) -> usize) -> Vec<usize> {
    let mut best: Vec<Option<(f64, usize)>> = vec![None; slots];
    for (k, (c, w)) in cliques.iter().enumerate() {
        for &v in c {
            let b = &mut best[slot(v)];
            if b.is_none_or(|(bw, _)| *w > bw) {
                *b = Some((*w, k));
            }
        }
    }
    let mut kept: Vec<usize> = best.into_iter().flatten().map(|(_, k)| k).collect();
    kept.sort_unstable();
    kept.dedup();
    kept
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::testing::lcg;

    /// Bron–Kerbosch against a brute force over every vertex subset of small random graphs.
    #[test]
    fn the_maximal_cliques_are_those_of_a_brute_force() {
        let mut st = 5u64;
        for trial in 0..40 {
            let n = 5 + trial % 9;
            let p = 0.3 + 0.5 * lcg(&mut st);
            let mut m = vec![vec![false; n]; n];
            for i in 0..n {
                for j in i + 1..n {
                    let e = lcg(&mut st) < p;
                    (m[i][j], m[j][i]) = (e, e);
                }
            }
            let adj = (0..n).map(|i| (0..n).filter(|&j| m[i][j]).map(|j| (j as u32, 1.0)).collect()).collect();
            let g = Graph { adj };
            let mut got: Vec<Vec<u32>> = g.maximal_cliques(usize::MAX, false).into_iter().map(|c| c.0).collect();
            got.sort();
            let is_clique =
                |s: u32| (0..n).all(|i| (0..n).all(|j| i == j || s >> i & 1 == 0 || s >> j & 1 == 0 || m[i][j]));
            let mut want: Vec<Vec<u32>> = (0u32..1 << n)
                .filter(|&s| s.count_ones() >= 3 && is_clique(s))
                .filter(|&s| (0..n).all(|v| s >> v & 1 == 1 || !is_clique(s | 1 << v)))
                .map(|s| (0..n as u32).filter(|&v| s >> v & 1 == 1).collect())
                .collect();
            want.sort();
            assert_eq!(got, want, "trial {trial}: n = {n}");
            // the per-vertex prefilter selects what node-guided selection over all cliques selects
            let g =
                Graph { adj: (0..n).map(|i| (0..n).filter(|&j| m[i][j]).map(|j| (j as u32, 1.0)).collect()).collect() };
            let pick = |cl: &[(Vec<u32>, f64)]| {
                let mut s: Vec<Vec<u32>> = node_guided(n, cl).into_iter().map(|k| cl[k].0.clone()).collect();
                s.sort();
                s
            };
            assert_eq!(
                pick(&g.maximal_cliques(usize::MAX, true)),
                pick(&g.maximal_cliques(usize::MAX, false)),
                "trial {trial}"
            );
        }
    }

    #[test]
    fn node_guided_selection_keeps_each_vertex_s_heaviest_clique() {
        let cliques = vec![(vec![0, 1, 2], 3.0), (vec![1, 2, 3], 5.0), (vec![3, 4, 5], 1.0), (vec![0, 4, 6], 3.0)];
        // 0: first of the two at 3.0; 1, 2, 3: the 5.0 one; 4, 5: the third and fourth
        assert_eq!(node_guided(7, &cliques), vec![0, 1, 2, 3]);
        assert_eq!(node_guided(7, &cliques[..2]), vec![0, 1]);
    }
}
