//! Rigid KPConv (SPEC §3): linear kernel-point influence max(0, 1 − ‖y − κ_k‖/σ) with
//! y = s_j − q_i, sum over neighbours and kernel points, divided by the number of neighbours whose
//! input features have a positive sum (reference quirk), plus bias. The influences depend only on
//! geometry and the frozen kernel points, so they are computed on the host in the reference's f32
//! order and enter the graph as constants.

use crate::nn::{float_tensor, gather_padded, to_vec};
use burn::module::Param;
use burn::prelude::*;
use rayon::prelude::*;
use sgnet_geom::NeighborMatrix;

#[derive(Module, Debug)]
pub struct KpConv {
    /// (K, C_in, C_out)
    pub weights: Param<Tensor<3>>,
    pub bias: Param<Tensor<1>>,
    /// (K, 3), a checkpoint buffer (never trained).
    pub kernel_points: Param<Tensor<2>>,
    sigma: f64,
}

/// SPEC §3.1: the unit-radius "center" disposition of 15 points.
pub const KERNEL_DISPOSITION_15: [[f64; 3]; 15] = [
    [0.0, 0.0, 0.0],
    [-0.4982061244651975, 0.4182679671551277, 0.1173671831925196],
    [-0.24123564899318725, -0.3421404836489065, -0.5115480969173494],
    [-0.2828808007398322, -0.5861426591615737, 0.11553227719987667],
    [0.29054036421745955, -0.10093209154426704, -0.5850910017747533],
    [0.428200390449578, 0.39929883025634566, -0.3068181339821517],
    [-0.635864927863347, -0.08196440772765984, -0.16090402983021967],
    [-0.4318108191655937, -0.14729416644105348, 0.4783095747872299],
    [-0.0446660016247351, 0.2797321413633876, 0.5972330819203726],
    [0.22552417024986607, -0.344625435411299, 0.5079465901181037],
    [0.6388921231157457, -0.16914905918114065, -0.011901081494663384],
    [-0.22552414870165857, 0.3446254511305206, -0.5079465890257602],
    [0.4905466554531465, 0.26880703235056747, 0.35219206363799427],
    [0.25233083792271604, -0.5970665260439326, -0.12951142127628598],
    [0.03415393794300986, 0.6585834126638934, 0.04513958377027336],
];

impl KpConv {
    /// Fresh layer for training from scratch (SPEC §13): weights and bias ~ U(±1/√(C_in·C_out)),
    /// kernel points = disposition · radius rotated about z by `angle` (jitter left out).
    pub fn new(c_in: usize, c_out: usize, radius: f64, sigma: f64, angle: f64, device: &Device) -> Self {
        let k = KERNEL_DISPOSITION_15.len();
        let bound = 1.0 / ((c_in * c_out) as f64).sqrt();
        let dist = burn::tensor::Distribution::Uniform(-bound, bound);
        let (c, s) = (angle.cos(), angle.sin());
        let kp: Vec<f32> = KERNEL_DISPOSITION_15
            .iter()
            .flat_map(|p| {
                let (x, y, z) = (p[0] * radius, p[1] * radius, p[2] * radius);
                // row vector times [[c, −s, 0], [s, c, 0], [0, 0, 1]]
                [(x * c + y * s) as f32, (-x * s + y * c) as f32, z as f32]
            })
            .collect();
        KpConv {
            weights: Param::from_tensor(Tensor::random([k, c_in, c_out], dist, device)),
            bias: Param::from_tensor(Tensor::random([c_out], dist, device)),
            kernel_points: Param::from_tensor(float_tensor(kp, [k, 3], device)).set_require_grad(false),
            sigma,
        }
    }

    /// `s_feats` (N_s, C_in) at `s_points`; output (N_q, C_out) at `q_points`; `nb` rows index
    /// `s_points` (shadow = N_s); `nb_index` is `nb` flattened as a tensor.
    pub fn forward(
        &self,
        s_feats: Tensor<2>,
        q_points: &[[f32; 3]],
        s_points: &[[f32; 3]],
        nb: &NeighborMatrix,
        nb_index: Tensor<1, Int>,
    ) -> Tensor<2> {
        let [k, c_in, c_out] = self.weights.dims();
        let device = s_feats.device();
        let (m, h) = (nb.rows, nb.cols);
        debug_assert_eq!(m, q_points.len());
        if h == 0 {
            return self.bias.val().unsqueeze_dim::<2>(0).repeat_dim(0, m);
        }
        let kp = to_vec(self.kernel_points.val());
        let w = float_tensor(influences(q_points, s_points, nb, &kp, self.sigma as f32), [m, k, h], &device);
        let nf = gather_padded(s_feats, nb_index).reshape([m, h, c_in]);
        let count = nf.clone().sum_dim(2).greater_elem(0.0).float().sum_dim(1).reshape([m, 1]).clamp_min(1.0);
        let weighted = w.matmul(nf).reshape([m, k * c_in]);
        let out = weighted.matmul(self.weights.val().reshape([k * c_in, c_out]));
        out / count + self.bias.val().unsqueeze_dim(0)
    }
}

/// (M, K, H) influences, row-major; shadow slots are 0.
pub fn influences(q: &[[f32; 3]], s: &[[f32; 3]], nb: &NeighborMatrix, kp: &[f32], sigma: f32) -> Vec<f32> {
    let (m, h) = (nb.rows, nb.cols);
    let k = kp.len() / 3;
    let mut out = vec![0f32; m * k * h];
    out.par_chunks_mut(k * h).enumerate().for_each(|(i, row)| {
        let qi = q[i];
        for (slot, &j) in nb.row(i).iter().enumerate() {
            if j == nb.shadow {
                continue;
            }
            let sj = s[j as usize];
            let y = [sj[0] - qi[0], sj[1] - qi[1], sj[2] - qi[2]];
            for kk in 0..k {
                let dx = y[0] - kp[3 * kk];
                let dy = y[1] - kp[3 * kk + 1];
                let dz = y[2] - kp[3 * kk + 2];
                let d2 = dx * dx + dy * dy + dz * dz;
                let w = 1.0 - d2.sqrt() / sigma;
                row[kk * h + slot] = if w > 0.0 { w } else { 0.0 };
            }
        }
    });
    out
}
