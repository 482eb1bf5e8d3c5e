//! MAC, registration with maximal cliques (Zhang et al., CVPR 2023), as a hypothesis generator.
//! Two correspondences are compatible when they keep their length: the first-order graph weighs
//! an edge 1 − Δd²/τ² and keeps it only above `compatibility` (0.99 in the authors' code, i.e.
//! Δd < 0.1 τ); the second-order graph weighs it by the first-order weights of the common
//! neighbours, SOG = FOG ⊙ (FOG·FOG), so an edge with none is dropped (§3.1). Every maximal clique
//! of three or more is enumerated (Bron–Kerbosch with Tomita's pivot, in the degeneracy order of
//! Eppstein, Löffler & Strash, on bit rows of each vertex's neighbourhood), and node-guided
//! selection keeps, per correspondence, the clique of highest total edge weight that holds it
//! (§3.2). Each kept clique is solved by Kabsch (instance-equal) and scored over all
//! correspondences by Σ (τ − r)/τ for r < τ (MAE, §3.3); the best distinct poses are refined by
//! reweighted least squares on their inliers, weights 1/(1 + (r/τ)²) (the authors' post-refinement).

use crate::{Estimate, EstimateError, Estimator};
use nalgebra::Vector3;
use rayon::prelude::*;
use sgnet_geom::{weighted_procrustes, Rigid};

#[derive(Debug, Clone, PartialEq)]
pub struct MacConfig {
    /// τ: the compatibility scale and the inlier distance (the clouds' units).
    pub inlier_threshold: f64,
    /// First-order edges kept where 1 − Δd²/τ² is at least this.
    pub compatibility: f64,
    /// The highest-weighted correspondences kept when there are more (the graph is quadratic).
    pub max_correspondences: usize,
    /// Most first-order edges per correspondence (its strongest; see [`Graph::second_order`]).
    pub max_degree: usize,
    /// Most maximal cliques enumerated from one vertex of the degeneracy order (a bound on a
    /// dense neighbourhood's exponential count; the selection sees every vertex's first ones).
    pub max_cliques_per_vertex: usize,
    /// Reweighted least-squares passes on a kept pose's inliers.
    pub refine_iterations: usize,
    /// Poses closer than these to a better one count as the same hypothesis (degrees, × τ).
    pub distinct_deg: f64,
    pub distinct_tau: f64,
}

impl Default for MacConfig {
    fn default() -> Self {
        MacConfig {
            inlier_threshold: 0.1,
            compatibility: 0.99,
            max_correspondences: 5000,
            max_degree: 256,
            max_cliques_per_vertex: 4096,
            refine_iterations: 20,
            distinct_deg: 5.0,
            distinct_tau: 2.0,
        }
    }
}

/// The MAC estimator (see the module documentation).
#[derive(Debug, Clone, Default)]
pub struct Mac {
    pub config: MacConfig,
}

impl Mac {
    pub fn new(config: MacConfig) -> Self {
        Mac { config }
    }
}

fn v3(p: &[f32; 3]) -> Vector3<f64> {
    Vector3::new(p[0] as f64, p[1] as f64, p[2] as f64)
}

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

impl Estimator for Mac {
    fn estimate(&self, src: &[[f32; 3]], tgt: &[[f32; 3]], weights: Option<&[f32]>) -> Result<Estimate, EstimateError> {
        crate::first_hypothesis(self.hypotheses(src, tgt, weights, 1), src.len())
    }

    /// The kept cliques' poses by MAE score, the best `max` that differ from every better one by
    /// `distinct_deg` or `distinct_tau`·τ, each refined.
    fn hypotheses(
        &self,
        src: &[[f32; 3]],
        tgt: &[[f32; 3]],
        weights: Option<&[f32]>,
        max: usize,
    ) -> Result<Vec<Estimate>, EstimateError> {
        let cfg = &self.config;
        let tau = cfg.inlier_threshold;
        if !(cfg.compatibility > 0.0 && cfg.compatibility < 1.0) {
            return Err(EstimateError::Config(format!("compatibility {}: expected (0, 1)", cfg.compatibility)));
        }
        crate::check_input(src, tgt, weights, tau)?;
        let keep = crate::keep_correspondences(src.len(), weights, cfg.max_correspondences);
        let sv: Vec<Vector3<f64>> = keep.iter().map(|&i| v3(&src[i as usize])).collect();
        let tv: Vec<Vector3<f64>> = keep.iter().map(|&i| v3(&tgt[i as usize])).collect();
        let n = sv.len();
        let graph = Graph::second_order(&sv, &tv, tau, cfg.compatibility, cfg.max_degree.max(2));
        let cliques = graph.maximal_cliques(cfg.max_cliques_per_vertex.max(1), true);
        let kept = node_guided(n, &cliques);
        if kept.is_empty() {
            return Err(EstimateError::TooFewCorrespondences { found: 0, needed: 3 });
        }
        let residual = |tr: &Rigid, i: usize| (tr.rotation * sv[i] + tr.translation - tv[i]).norm();
        let solve = |set: &[u32], w: Option<&[f32]>| {
            let ps: Vec<[f32; 3]> = set.iter().map(|&i| src[keep[i as usize] as usize]).collect();
            let pt: Vec<[f32; 3]> = set.iter().map(|&i| tgt[keep[i as usize] as usize]).collect();
            weighted_procrustes(&ps, &pt, w)
        };
        let mae =
            |tr: &Rigid| (0..n).map(|i| residual(tr, i)).filter(|&r| r < tau).map(|r| (tau - r) / tau).sum::<f64>();
        let mut scored: Vec<(Rigid, f64, usize)> = kept
            .par_iter()
            .map(|&k| {
                let tr = solve(&cliques[k].0, None);
                (tr, mae(&tr), k)
            })
            .collect();
        scored.sort_by(|a, b| b.1.total_cmp(&a.1).then(a.2.cmp(&b.2)));
        let inliers_of =
            |tr: &Rigid| -> Vec<u32> { (0..n as u32).filter(|&i| residual(tr, i as usize) < tau).collect() };
        // the authors' post-refinement: reweighted Kabsch on the inliers while they grow
        let refine = |mut tr: Rigid| -> Rigid {
            let mut count = 0;
            for _ in 0..cfg.refine_iterations {
                let inl = inliers_of(&tr);
                if inl.len() <= count || inl.len() < 3 {
                    break;
                }
                count = inl.len();
                let w: Vec<f32> =
                    inl.iter().map(|&i| 1.0 / (1.0 + (residual(&tr, i as usize) / tau).powi(2)) as f32).collect();
                tr = solve(&inl, Some(&w));
            }
            tr
        };
        let mut out: Vec<Estimate> = Vec::new();
        for (raw, _, _) in scored {
            if out.len() >= max.max(1) {
                break;
            }
            // distinct before and after the refinement (cliques of one pose refine alike)
            let near = |e: &Estimate, p: &Rigid| {
                let (deg, dist) = crate::finish::pose_change(&e.transform, p);
                deg < cfg.distinct_deg && dist < cfg.distinct_tau * tau
            };
            if out.iter().any(|e| near(e, &raw)) {
                continue;
            }
            let tr = refine(raw);
            if out.iter().any(|e| near(e, &tr)) {
                continue;
            }
            out.push(Estimate {
                inliers: inliers_of(&tr).into_iter().map(|i| keep[i as usize]).collect(),
                transform: tr,
                num_correspondences: src.len(),
            });
        }
        Ok(out)
    }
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

    #[test]
    fn finds_the_pose_among_ninety_five_percent_outliers() {
        let gt = Rigid::from_axis_angle(Vector3::new(0.3, -0.2, 1.0), 2.5, Vector3::new(0.4, -1.0, 2.0));
        let (s, t) = crate::testing::outlier_set(&gt, 20, 0.002, 11);
        let mac = Mac::new(MacConfig { inlier_threshold: 0.05, ..Default::default() });
        let hyps = mac.hypotheses(&s, &t, None, 3).unwrap();
        let best = &hyps[0];
        let (deg, dist) = crate::finish::pose_change(&best.transform, &gt);
        assert!(deg < 0.5 && dist < 0.01, "{deg}° {dist}");
        let true_in = best.inliers.iter().filter(|&&i| i % 20 == 0).count();
        assert!(true_in >= 48 && best.inliers.len() <= true_in + 3, "{true_in} of {}", best.inliers.len());
        // every further pose is distinct from the first
        assert!(hyps[1..].iter().all(|h| {
            let (d, m) = crate::finish::pose_change(&h.transform, &best.transform);
            d >= 5.0 || m >= 0.1
        }));
        // all 3,000 correspondences right: a complete first-order graph, kept to its strongest
        // edges per vertex (without the cap, quadratic neighbourhoods per vertex)
        let (s, _) = crate::testing::outlier_set(&gt, 1, 0.0, 3);
        let many: Vec<[f32; 3]> = s.iter().chain(&s).chain(&s).map(|p| [p[0] * 1.1, p[1], p[2] * 0.9]).collect();
        let all = mac.estimate(&many, &gt.apply_all(&many), None).unwrap();
        let (deg, dist) = crate::finish::pose_change(&all.transform, &gt);
        assert!(deg < 1e-3 && dist < 1e-4 && all.inliers.len() == many.len(), "{deg}° {dist} {}", all.inliers.len());
        // bad settings and inputs are errors, not panics
        let bad = Mac::new(MacConfig { compatibility: 1.0, ..Default::default() });
        assert!(matches!(bad.estimate(&s, &t, None), Err(EstimateError::Config(_))));
        assert!(matches!(mac.estimate(&s[..2], &t[..2], None), Err(EstimateError::TooFewCorrespondences { .. })));
        assert!(matches!(mac.estimate(&s, &t[..5], None), Err(EstimateError::Mismatch { .. })));
    }
}
