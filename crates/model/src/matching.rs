//! Patches and superpoint matching (SPEC §6.1–§6.3): point-to-node partition, ground-truth patch
//! correspondences, dual-normalised top-k superpoint matching. All geometry, computed on the host
//! with the reference's formulas and tie rules (first minimum, (value, index) order).

use crate::transformer::pairwise_sq_distance;
use rayon::prelude::*;
use sgnet_geom::Rigid;

/// Patches of one cloud (SPEC §6.1).
#[derive(Debug, Clone, PartialEq)]
pub struct Partition {
    /// Node owning each fine point (first minimum on ties).
    pub point_to_node: Vec<u32>,
    /// Node owns at least one point.
    pub node_masks: Vec<bool>,
    /// (M, K) fine-point indices, ascending distance; invalid slots hold N (the padding row).
    pub knn_indices: Vec<u32>,
    /// (M, K) slot validity.
    pub knn_masks: Vec<bool>,
    pub k: usize,
}

impl Partition {
    pub fn num_nodes(&self) -> usize {
        self.node_masks.len()
    }
    /// (M, K, 3) patch points; padding slots are zero.
    pub fn knn_points(&self, points: &[[f32; 3]]) -> Vec<[f32; 3]> {
        self.knn_indices.iter().map(|&i| points.get(i as usize).copied().unwrap_or([0.0; 3])).collect()
    }
}

/// `point_to_node_partition(points, nodes, K)`: every point goes to its nearest node; each node's
/// patch is its K nearest owned points.
pub fn point_to_node_partition(points: &[[f32; 3]], nodes: &[[f32; 3]], k: usize) -> Partition {
    let n = points.len();
    let m = nodes.len();
    let point_to_node: Vec<u32> = points
        .par_iter()
        .map(|p| {
            let mut best = (f32::INFINITY, 0u32);
            for (j, q) in nodes.iter().enumerate() {
                let d = pairwise_sq_distance(q, p);
                if d < best.0 {
                    best = (d, j as u32);
                }
            }
            best.1
        })
        .collect();
    let mut owned: Vec<Vec<(f32, u32)>> = vec![Vec::new(); m];
    for (i, &j) in point_to_node.iter().enumerate() {
        owned[j as usize].push((pairwise_sq_distance(&nodes[j as usize], &points[i]), i as u32));
    }
    let mut knn_indices = vec![n as u32; m * k];
    let mut knn_masks = vec![false; m * k];
    for (j, list) in owned.iter_mut().enumerate() {
        list.sort_by(|a, b| a.0.total_cmp(&b.0).then(a.1.cmp(&b.1)));
        for (slot, &(_, i)) in list.iter().take(k).enumerate() {
            knn_indices[j * k + slot] = i;
            knn_masks[j * k + slot] = true;
        }
    }
    let node_masks = owned.iter().map(|l| !l.is_empty()).collect();
    Partition { point_to_node, node_masks, knn_indices, knn_masks, k }
}

/// Superpoint correspondences, descending score.
#[derive(Debug, Clone, PartialEq)]
pub struct NodeCorrespondences {
    pub ref_indices: Vec<u32>,
    pub src_indices: Vec<u32>,
    pub scores: Vec<f32>,
}

/// SPEC §6.3 on L2-normalised features (row-major (M, C) and (N, C)): exp(−max(0, 2 − 2⟨f_i, f_j⟩))
/// over valid nodes, optional dual normalisation, top `num` of the flattened matrix.
pub fn superpoint_matching(
    ref_feats: &[f32],
    src_feats: &[f32],
    c: usize,
    ref_masks: &[bool],
    src_masks: &[bool],
    num: usize,
    dual_normalization: bool,
) -> NodeCorrespondences {
    salient_matching(ref_feats, src_feats, c, ref_masks, src_masks, num, dual_normalization, None)
}

/// SGNet's candidates (SPEC §12.4): S = MS ⊙ γ_ref γ_srcᵀ, top `num` by (S, then MS, then flat
/// index); `saliency = None` is GeoTransformer's matching. Scores returned are S.
#[allow(clippy::too_many_arguments)]
pub fn salient_matching(
    ref_feats: &[f32],
    src_feats: &[f32],
    c: usize,
    ref_masks: &[bool],
    src_masks: &[bool],
    num: usize,
    dual_normalization: bool,
    saliency: Option<(&[f32], &[f32])>,
) -> NodeCorrespondences {
    let ri: Vec<usize> = (0..ref_masks.len()).filter(|&i| ref_masks[i]).collect();
    let si: Vec<usize> = (0..src_masks.len()).filter(|&i| src_masks[i]).collect();
    let (m, n) = (ri.len(), si.len());
    let mut s: Vec<f32> = (0..m * n)
        .into_par_iter()
        .map(|ij| {
            let a = &ref_feats[ri[ij / n] * c..ri[ij / n] * c + c];
            let b = &src_feats[si[ij % n] * c..si[ij % n] * c + c];
            let dot: f32 = a.iter().zip(b).fold(0.0, |acc, (x, y)| x.mul_add(*y, acc));
            (-(2.0 - 2.0 * dot).max(0.0)).exp()
        })
        .collect();
    if dual_normalization && m > 0 && n > 0 {
        let row: Vec<f32> = (0..m).map(|i| s[i * n..(i + 1) * n].iter().sum()).collect();
        let col: Vec<f32> = (0..n).map(|j| (0..m).map(|i| s[i * n + j]).sum()).collect();
        for i in 0..m {
            for j in 0..n {
                let v = s[i * n + j];
                s[i * n + j] = (v / row[i]) * (v / col[j]);
            }
        }
    }
    let ms = s.clone();
    if let Some((gr, gs)) = saliency {
        for i in 0..m {
            for j in 0..n {
                s[i * n + j] *= gr[ri[i]] * gs[si[j]];
            }
        }
    }
    let mut order: Vec<u32> = (0..(m * n) as u32).collect();
    let keep = num.min(order.len());
    let cmp = |a: &u32, b: &u32| {
        s[*b as usize].total_cmp(&s[*a as usize]).then(ms[*b as usize].total_cmp(&ms[*a as usize])).then(a.cmp(b))
    };
    if keep < order.len() && keep > 0 {
        order.select_nth_unstable_by(keep - 1, cmp);
        order.truncate(keep);
    }
    order.sort_by(cmp);
    order.truncate(keep);
    NodeCorrespondences {
        ref_indices: order.iter().map(|&f| ri[f as usize / n] as u32).collect(),
        src_indices: order.iter().map(|&f| si[f as usize % n] as u32).collect(),
        scores: order.iter().map(|&f| s[f as usize]).collect(),
    }
}

/// Ground-truth patch correspondences (SPEC §6.2): node pairs whose patches overlap at radius τ
/// under T, with overlap = mean of the two clouds' matched fractions; pairs with overlap > 0.
#[derive(Debug, Clone, PartialEq)]
pub struct GtNodeCorrespondences {
    pub ref_indices: Vec<u32>,
    pub src_indices: Vec<u32>,
    pub overlaps: Vec<f32>,
}

#[allow(clippy::too_many_arguments)]
pub fn gt_node_correspondences(
    ref_nodes: &[[f32; 3]],
    src_nodes: &[[f32; 3]],
    ref_part: &Partition,
    src_part: &Partition,
    ref_points_f: &[[f32; 3]],
    src_points_f: &[[f32; 3]],
    transform: &Rigid,
    radius: f32,
) -> GtNodeCorrespondences {
    let k_r = ref_part.k;
    let k_s = src_part.k;
    let src_nodes_t = transform.apply_all(src_nodes);
    let ref_knn = ref_part.knn_points(ref_points_f);
    let src_knn: Vec<[f32; 3]> = src_part.knn_points(src_points_f).iter().map(|p| transform.apply(p)).collect();
    let dist =
        |a: &[f32; 3], b: &[f32; 3]| ((a[0] - b[0]).powi(2) + (a[1] - b[1]).powi(2) + (a[2] - b[2]).powi(2)).sqrt();
    let patch_radius = |nodes: &[[f32; 3]], knn: &[[f32; 3]], masks: &[bool], k: usize| -> Vec<f32> {
        (0..nodes.len())
            .map(|i| (0..k).filter(|&s| masks[i * k + s]).map(|s| dist(&knn[i * k + s], &nodes[i])).fold(0.0, f32::max))
            .collect()
    };
    let rr = patch_radius(ref_nodes, &ref_knn, &ref_part.knn_masks, k_r);
    let sr = patch_radius(&src_nodes_t, &src_knn, &src_part.knn_masks, k_s);
    let r2 = radius * radius;
    let pairs: Vec<(u32, u32, f32)> = (0..ref_nodes.len())
        .into_par_iter()
        .flat_map_iter(|i| {
            let mut out = Vec::new();
            if !ref_part.node_masks[i] {
                return out;
            }
            for j in 0..src_nodes.len() {
                let node_dist = pairwise_sq_distance(&ref_nodes[i], &src_nodes_t[j]).sqrt();
                if !src_part.node_masks[j] || rr[i] + sr[j] + radius - node_dist <= 0.0 {
                    continue;
                }
                let rv: Vec<usize> = (0..k_r).filter(|&s| ref_part.knn_masks[i * k_r + s]).collect();
                let sv: Vec<usize> = (0..k_s).filter(|&s| src_part.knn_masks[j * k_s + s]).collect();
                let mut src_hit = vec![false; sv.len()];
                let mut ref_hits = 0usize;
                for &a in &rv {
                    let mut hit = false;
                    for (bi, &b) in sv.iter().enumerate() {
                        if pairwise_sq_distance(&ref_knn[i * k_r + a], &src_knn[j * k_s + b]) < r2 {
                            hit = true;
                            src_hit[bi] = true;
                        }
                    }
                    ref_hits += hit as usize;
                }
                let src_hits = src_hit.iter().filter(|&&h| h).count();
                let overlap = 0.5 * (ref_hits as f32 / rv.len() as f32 + src_hits as f32 / sv.len() as f32);
                if overlap > 0.0 {
                    out.push((i as u32, j as u32, overlap));
                }
            }
            out
        })
        .collect();
    GtNodeCorrespondences {
        ref_indices: pairs.iter().map(|p| p.0).collect(),
        src_indices: pairs.iter().map(|p| p.1).collect(),
        overlaps: pairs.iter().map(|p| p.2).collect(),
    }
}
