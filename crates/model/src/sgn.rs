//! SGNet's three modules (SPEC §12): salient superpoint augmentation (AUG, §12.3–12.4), the
//! high-level semantic encoder (HSE, §12.2) and the high-order transformer (HOTR, §12.5–12.7) with
//! feature fusion. Each is a switch; with all three off the model is GeoTransformer exactly. HOTR
//! itself lives in [`crate::hotr`] (re-exported here).

use crate::config::ModelConfig;
use crate::nn::{float_tensor, int_tensor};
use crate::transformer::TransformerLayer;
use burn::module::Param;
use burn::nn::{Linear, LinearConfig};
use burn::prelude::*;
use burn::tensor::activation::relu;
use rayon::prelude::*;
use serde::{Deserialize, Serialize};
pub use sgnet_geom::iss::{augment, Augmented, IssConfig};
use sgnet_geom::{grid_subsample, radius_search, CloudIndex, Pyramid, VoxelOrder};

pub use crate::hotr::*;

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct HseConfig {
    /// d_t.
    pub dim: usize,
    pub heads: usize,
    /// Mega-point voxels as multiples of the superpoint voxel (SPEC A3).
    pub voxel_factors: [f64; 2],
}

impl Default for HseConfig {
    fn default() -> Self {
        HseConfig { dim: 1024, heads: 4, voxel_factors: [2.0, 4.0] }
    }
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct HotrConfig {
    /// Farthest anchors per token.
    pub k: usize,
    /// Layers, [self, cross] repeated.
    pub blocks: usize,
    pub heads: usize,
    /// Width d of the HO transformer.
    pub dim: usize,
    /// Width d_t of its output (fused into the superpoint features).
    pub out_dim: usize,
    /// Angle scale σ_a (degrees).
    pub sigma_a: f64,
    /// Scale σ_h of the saliency difference.
    pub sigma_h: f64,
    /// The triangle geometry of SPEC §12.6 in the HO attention (the angle embeddings through
    /// L_self / L_cross and each layer's proj_p). false: the HO layers attend by features alone,
    /// the paper's ablation row without the geometric embedding; the tensors stay in the file.
    pub geometry: bool,
}

impl Default for HotrConfig {
    fn default() -> Self {
        HotrConfig { k: 64, blocks: 6, heads: 4, dim: 1024, out_dim: 1024, sigma_a: 15.0, sigma_h: 1.0, geometry: true }
    }
}

/// The switches of the paper's ablation table and the module settings (SPEC §12.9).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct SgnConfig {
    pub use_aug: bool,
    pub use_hse: bool,
    pub use_hotr: bool,
    pub iss: IssConfig,
    pub hse: HseConfig,
    pub hotr: HotrConfig,
}

impl Default for SgnConfig {
    fn default() -> Self {
        SgnConfig {
            use_aug: false,
            use_hse: false,
            use_hotr: false,
            iss: IssConfig::indoor(),
            hse: HseConfig::default(),
            hotr: HotrConfig::default(),
        }
    }
}

// ---------------------------------------------------------------------------------------------
// AUG (SPEC §12.3, PROPOSED "snap")

/// AUG's salient superpoints (ref, src) of a collated pair (SPEC §12.3): those computed ahead in
/// `pyramid.salient` when their ISS settings are the config's, else computed here. None when the
/// config has AUG off.
pub fn salient_nodes(cfg: &ModelConfig, pyramid: &Pyramid) -> Option<[Augmented; 2]> {
    if !cfg.sgn.use_aug {
        return None;
    }
    if let Some((iss, pair)) = &pyramid.salient {
        if *iss == cfg.sgn.iss {
            return Some(pair.clone());
        }
    }
    let s = cfg.backbone.num_stages;
    let ([nr_0, _], [nr_c, ns_c]) = (pyramid.lengths[0], pyramid.lengths[s - 1]);
    let (p0, pc) = (&pyramid.points[0], &pyramid.points[s - 1]);
    let (a, b) = rayon::join(
        || augment(&p0[..nr_0], &pc[..nr_c], &cfg.sgn.iss),
        || augment(&p0[nr_0..], &pc[nr_c..nr_c + ns_c], &cfg.sgn.iss),
    );
    Some([a, b])
}

/// For every point, the index of its nearest node (SPEC §12.3: the decoder's first upsampling
/// after snapping, without the radius cut-off).
pub fn nearest_nodes(points: &[[f32; 3]], nodes: &[[f32; 3]]) -> Vec<u32> {
    let index = CloudIndex::new(nodes);
    points.par_iter().map(|p| index.nearest(p).map(|(j, _)| j).unwrap_or(0)).collect()
}

// ---------------------------------------------------------------------------------------------
// HSE (SPEC §12.2)

/// Linear → InstanceNorm (per cloud, per channel, over the given rows; affine) → ReLU.
#[derive(Module, Debug)]
pub struct EdgeMlp {
    pub linear: Linear,
    pub norm_weight: Param<Tensor<1>>,
    pub norm_bias: Param<Tensor<1>>,
}

impl EdgeMlp {
    pub fn new(d_in: usize, d_out: usize, device: &Device) -> Self {
        EdgeMlp {
            linear: LinearConfig::new(d_in, d_out).init(device),
            norm_weight: Param::from_tensor(Tensor::ones([d_out], device)),
            norm_bias: Param::from_tensor(Tensor::zeros([d_out], device)),
        }
    }
    pub fn forward(&self, x: Tensor<2>) -> Tensor<2> {
        let y = self.linear.forward(x);
        let mean = y.clone().mean_dim(0);
        let c = y - mean;
        let var = c.clone().square().mean_dim(0);
        let y =
            c / (var + 1e-5).sqrt() * self.norm_weight.val().unsqueeze_dim(0) + self.norm_bias.val().unsqueeze_dim(0);
        relu(y)
    }
}

#[derive(Module, Debug)]
pub struct SemanticEncoder {
    /// C_c → d_t when they differ (SPEC A7).
    pub in_proj: Option<Linear>,
    pub sa_sup: TransformerLayer,
    pub pool: Vec<EdgeMlp>,
    pub sa_mega: TransformerLayer,
    pub ca_mega: TransformerLayer,
    pub up: Vec<EdgeMlp>,
    superpoint_voxel: f64,
    superpoint_radius: f64,
    voxel_factors: [f64; 2],
}

/// One cloud's pooling pyramid above the superpoints.
struct MegaLevels {
    /// levels[0] = superpoints, [1] = first pooling, [2] = mega points
    points: Vec<Vec<[f32; 3]>>,
}

impl SemanticEncoder {
    pub fn new(
        cfg: &HseConfig,
        coarse_dim: usize,
        superpoint_voxel: f64,
        superpoint_radius: f64,
        device: &Device,
    ) -> Self {
        let d = cfg.dim;
        SemanticEncoder {
            in_proj: (coarse_dim != d).then(|| LinearConfig::new(coarse_dim, d).init(device)),
            sa_sup: TransformerLayer::new(d, cfg.heads, false, device),
            pool: (0..2).map(|_| EdgeMlp::new(2 * d, d, device)).collect(),
            sa_mega: TransformerLayer::new(d, cfg.heads, false, device),
            ca_mega: TransformerLayer::new(d, cfg.heads, false, device),
            up: (0..2).map(|_| EdgeMlp::new(2 * d, d, device)).collect(),
            superpoint_voxel,
            superpoint_radius,
            voxel_factors: cfg.voxel_factors,
        }
    }

    fn levels(&self, nodes: &[[f32; 3]]) -> MegaLevels {
        let l1 = grid_subsample(nodes, (self.superpoint_voxel * self.voxel_factors[0]) as f32, VoxelOrder::Reference);
        let l2 = grid_subsample(&l1, (self.superpoint_voxel * self.voxel_factors[1]) as f32, VoxelOrder::Reference);
        MegaLevels { points: vec![nodes.to_vec(), l1, l2] }
    }

    /// Max-pooling of `f` (at `fine`) onto `coarse`: f_i = MAX_j h(cat[f_j, f_j − f_centre(i)]).
    fn pool_step(&self, mlp: &EdgeMlp, f: Tensor<2>, fine: &[[f32; 3]], coarse: &[[f32; 3]], radius: f64) -> Tensor<2> {
        let device = f.device();
        let [_, d] = f.dims();
        let m = radius_search(coarse, &[coarse.len()], fine, &[fine.len()], radius as f32, 0);
        let index = CloudIndex::new(fine);
        let mut rows: Vec<Vec<u32>> =
            (0..m.rows).map(|i| m.row(i).iter().copied().filter(|&j| j != m.shadow).collect()).collect();
        for (i, r) in rows.iter_mut().enumerate() {
            if r.is_empty() {
                r.push(index.nearest(&coarse[i]).map(|x| x.0).unwrap_or(0));
            }
        }
        let h = rows.iter().map(Vec::len).max().unwrap_or(1);
        let (mut ej, mut ec, mut slot) = (Vec::new(), Vec::new(), vec![0i64; rows.len() * h]);
        for (i, r) in rows.iter().enumerate() {
            for (s, &j) in r.iter().enumerate() {
                slot[i * h + s] = ej.len() as i64;
                ej.push(j as i64);
                ec.push(r[0] as i64); // centre: the nearest finer point (SPEC A1)
            }
        }
        let e = ej.len();
        for (i, r) in rows.iter().enumerate() {
            for s in r.len()..h {
                slot[i * h + s] = e as i64; // the −∞ padding row
            }
        }
        let fj = f.clone().select(0, int_tensor(ej, [e], &device));
        let fc = f.select(0, int_tensor(ec, [e], &device));
        let edges = mlp.forward(Tensor::cat(vec![fj.clone(), fj - fc], 1));
        let padded = Tensor::cat(vec![edges, Tensor::full([1, d], -1e9, &device)], 0);
        padded
            .select(0, int_tensor(slot, [rows.len() * h], &device))
            .reshape([rows.len(), h, d])
            .max_dim(1)
            .reshape([rows.len(), d])
    }

    /// f_j ← h(cat[f_j, f_nearest-coarse(j)]).
    fn up_step(
        &self,
        mlp: &EdgeMlp,
        skip: Tensor<2>,
        coarse_f: Tensor<2>,
        fine: &[[f32; 3]],
        coarse: &[[f32; 3]],
    ) -> Tensor<2> {
        let device = skip.device();
        let nn: Vec<i64> = nearest_nodes(fine, coarse).into_iter().map(|x| x as i64).collect();
        let n = nn.len();
        let up = coarse_f.select(0, int_tensor(nn, [n], &device));
        mlp.forward(Tensor::cat(vec![skip, up], 1))
    }

    /// (superpoints, F̂) of both clouds → F̃ (N, d_t) of both.
    pub fn forward(
        &self,
        ref_nodes: &[[f32; 3]],
        src_nodes: &[[f32; 3]],
        ref_f: Tensor<2>,
        src_f: Tensor<2>,
    ) -> (Tensor<2>, Tensor<2>) {
        let proj = |x: Tensor<2>| match &self.in_proj {
            Some(l) => l.forward(x),
            None => x,
        };
        let (r0, s0) = (proj(ref_f), proj(src_f));
        let r0 = self.sa_sup.forward(r0.clone(), r0, None);
        let s0 = self.sa_sup.forward(s0.clone(), s0, None);
        let (lr, ls) = (self.levels(ref_nodes), self.levels(src_nodes));
        let radius = [self.superpoint_radius, 2.0 * self.superpoint_radius];
        let down = |x0: Tensor<2>, lv: &MegaLevels| {
            let x1 = self.pool_step(&self.pool[0], x0, &lv.points[0], &lv.points[1], radius[0]);
            let x2 = self.pool_step(&self.pool[1], x1.clone(), &lv.points[1], &lv.points[2], radius[1]);
            (x1, x2)
        };
        let (r1, r2) = down(r0.clone(), &lr);
        let (s1, s2) = down(s0.clone(), &ls);
        let r2 = self.sa_mega.forward(r2.clone(), r2, None);
        let s2 = self.sa_mega.forward(s2.clone(), s2, None);
        let r2 = self.ca_mega.forward(r2, s2.clone(), None);
        let s2 = self.ca_mega.forward(s2, r2.clone(), None);
        let upward = |x0: Tensor<2>, x1: Tensor<2>, x2: Tensor<2>, lv: &MegaLevels| {
            let u1 = self.up_step(&self.up[0], x1, x2, &lv.points[1], &lv.points[2]);
            self.up_step(&self.up[1], x0, u1, &lv.points[0], &lv.points[1])
        };
        (upward(r0, r1, r2, &lr), upward(s0, s1, s2, &ls))
    }
}

/// fused(s) = Linear(cat[F̂(s), F_o(s)]) with F_o(s) the mean over the tokens of node s (0 if none).
#[derive(Module, Debug)]
pub struct Fusion {
    pub linear: Linear,
}

impl Fusion {
    /// From scratch: PyTorch's default Linear initialisation (SPEC §13).
    pub fn new(coarse_dim: usize, ho_dim: usize, device: &Device) -> Self {
        Fusion { linear: LinearConfig::new(coarse_dim + ho_dim, coarse_dim).init(device) }
    }

    /// Warm start from a GeoTransformer checkpoint: W = [I | 0], b = 0 (SPEC A20), so the decoder
    /// first sees F̂ unchanged. (HOTR then gets gradients only once W's second block moves.)
    pub fn warm_start(coarse_dim: usize, ho_dim: usize, device: &Device) -> Self {
        let mut w = vec![0f32; (coarse_dim + ho_dim) * coarse_dim];
        for i in 0..coarse_dim {
            w[i * coarse_dim + i] = 1.0;
        }
        Fusion {
            linear: Linear {
                weight: Param::from_tensor(float_tensor(w, [coarse_dim + ho_dim, coarse_dim], device)),
                bias: Some(Param::from_tensor(Tensor::zeros([coarse_dim], device))),
            },
        }
    }

    /// `coarse` (N, C_c), `fo` (N_c, d_t) with token nodes `idx` → (N, C_c).
    pub fn forward(&self, coarse: Tensor<2>, fo: Tensor<2>, idx: &[u32]) -> Tensor<2> {
        let device = coarse.device();
        let [n, _] = coarse.dims();
        let nc = idx.len();
        let mut count = vec![0f32; n];
        for &s in idx {
            count[s as usize] += 1.0;
        }
        let mut a = vec![0f32; n * nc];
        for (m, &s) in idx.iter().enumerate() {
            a[s as usize * nc + m] = 1.0 / count[s as usize];
        }
        let per_node = float_tensor(a, [n, nc], &device).matmul(fo);
        self.linear.forward(Tensor::cat(vec![coarse, per_node], 1))
    }
}
