//! KPConv-FPN backbone (SPEC §4): encoder stages of a (strided) residual KPConv block plus two
//! residual blocks, nearest-upsampling decoder with skip connections down to level 1. 4 stages
//! (3DMatch) and 5 stages (KITTI), widths from `init_dim`.

use crate::config::BackboneConfig;
use crate::kpconv::KpConv;
use crate::nn::{gather_padded, LastUnaryBlock, NormWrapper, PointGroupNorm, UnaryBlock, LEAKY_SLOPE};
use burn::prelude::*;
use burn::tensor::activation::leaky_relu;
use sgnet_geom::{NeighborMatrix, Pyramid};

/// KPConv → GroupNorm → LeakyReLU.
#[derive(Module, Debug)]
pub struct ConvBlock {
    pub kpconv: KpConv,
    pub norm: NormWrapper,
}

impl ConvBlock {
    pub fn forward(&self, x: Tensor<2>, g: &Conv) -> Tensor<2> {
        let y = self.kpconv.forward(x, g.q, g.s, g.nb, g.nb_index.clone());
        leaky_relu(self.norm.norm.forward(y), LEAKY_SLOPE)
    }
}

/// Bottleneck residual block (SPEC §4.1), strided when queries are the next level.
#[derive(Module, Debug)]
pub struct ResidualBlock {
    pub unary1: UnaryBlock,
    pub kpconv: KpConv,
    pub norm_conv: NormWrapper,
    pub unary2: UnaryBlock,
    pub unary_shortcut: Option<UnaryBlock>,
    strided: bool,
}

impl ResidualBlock {
    /// a → b with bottleneck b/4, GroupNorm groups, KPConv radius/sigma, kernel rotated by `angle`.
    #[allow(clippy::too_many_arguments)]
    pub fn new(
        a: usize,
        b: usize,
        groups: usize,
        radius: f64,
        sigma: f64,
        strided: bool,
        angle: f64,
        device: &Device,
    ) -> Self {
        let m = b / 4;
        ResidualBlock {
            unary1: UnaryBlock::new(a, m, groups, true, device),
            kpconv: KpConv::new(m, m, radius, sigma, angle, device),
            norm_conv: NormWrapper { norm: PointGroupNorm::new(groups, m, device) },
            unary2: UnaryBlock::new(m, b, groups, false, device),
            unary_shortcut: (a != b).then(|| UnaryBlock::new(a, b, groups, false, device)),
            strided,
        }
    }

    pub fn forward(&self, x: Tensor<2>, g: &Conv) -> Tensor<2> {
        let y = self.unary1.forward(x.clone());
        let y = self.kpconv.forward(y, g.q, g.s, g.nb, g.nb_index.clone());
        let y = leaky_relu(self.norm_conv.norm.forward(y), LEAKY_SLOPE);
        let y = self.unary2.forward(y);
        let shortcut = if self.strided {
            // max over the subsampling neighbours; the zero shadow row takes part (SPEC §4.1 quirk)
            let [_, c] = x.dims();
            gather_padded(x, g.nb_index.clone()).reshape([g.nb.rows, g.nb.cols, c]).max_dim(1).reshape([g.nb.rows, c])
        } else {
            x
        };
        let shortcut = match &self.unary_shortcut {
            Some(u) => u.forward(shortcut),
            None => shortcut,
        };
        leaky_relu(y + shortcut, LEAKY_SLOPE)
    }
}

/// The geometry of one convolution: queries, supports, neighbours.
pub struct Conv<'a> {
    pub q: &'a [[f32; 3]],
    pub s: &'a [[f32; 3]],
    pub nb: &'a NeighborMatrix,
    pub nb_index: Tensor<1, Int>,
}

/// The pyramid on the device: neighbour matrices as flattened index tensors.
pub struct BatchTensors<'a> {
    pub pyramid: &'a Pyramid,
    pub neighbors: Vec<Tensor<1, Int>>,
    pub subsampling: Vec<Tensor<1, Int>>,
    /// Column 0 of each upsampling matrix (the nearest coarser point).
    pub upsampling: Vec<Tensor<1, Int>>,
}

impl<'a> BatchTensors<'a> {
    pub fn new(pyramid: &'a Pyramid, device: &Device) -> Self {
        let flat = |m: &NeighborMatrix| {
            let v: Vec<i64> = m.data.iter().map(|&j| j as i64).collect();
            crate::nn::int_tensor(v, [m.data.len()], device)
        };
        let col0 = |m: &NeighborMatrix| {
            let v: Vec<i64> =
                (0..m.rows).map(|i| if m.cols > 0 { m.row(i)[0] as i64 } else { m.shadow as i64 }).collect();
            crate::nn::int_tensor(v, [m.rows], device)
        };
        BatchTensors {
            pyramid,
            neighbors: pyramid.neighbors.iter().map(flat).collect(),
            subsampling: pyramid.subsampling.iter().map(flat).collect(),
            upsampling: pyramid.upsampling.iter().map(col0).collect(),
        }
    }

    fn same(&self, l: usize) -> Conv<'_> {
        let p = &self.pyramid.points[l];
        Conv { q: p, s: p, nb: &self.pyramid.neighbors[l], nb_index: self.neighbors[l].clone() }
    }

    fn down(&self, l: usize) -> Conv<'_> {
        Conv {
            q: &self.pyramid.points[l + 1],
            s: &self.pyramid.points[l],
            nb: &self.pyramid.subsampling[l],
            nb_index: self.subsampling[l].clone(),
        }
    }
}

#[derive(Module, Debug)]
pub struct KpConvFpn {
    pub encoder1_1: ConvBlock,
    pub encoder1_2: ResidualBlock,
    pub encoder2_1: ResidualBlock,
    pub encoder2_2: ResidualBlock,
    pub encoder2_3: ResidualBlock,
    pub encoder3_1: ResidualBlock,
    pub encoder3_2: ResidualBlock,
    pub encoder3_3: ResidualBlock,
    pub encoder4_1: ResidualBlock,
    pub encoder4_2: ResidualBlock,
    pub encoder4_3: ResidualBlock,
    pub encoder5_1: Option<ResidualBlock>,
    pub encoder5_2: Option<ResidualBlock>,
    pub encoder5_3: Option<ResidualBlock>,
    pub decoder4: Option<UnaryBlock>,
    pub decoder3: UnaryBlock,
    pub decoder2: LastUnaryBlock,
}

/// Outputs of the backbone; `stages[s]` is the last encoder output of stage s + 1.
pub struct BackboneOutput {
    /// Coarse (superpoint) features, level S−1.
    pub feats_c: Tensor<2>,
    /// Fine features, level 1 (not normalised).
    pub feats_f: Tensor<2>,
    /// Output of `encoder1_1` (kept for parity checks).
    pub encoder1_1: Tensor<2>,
    pub stages: Vec<Tensor<2>>,
    /// Decoder outputs from level S−2 down to level 1.
    pub decoders: Vec<Tensor<2>>,
}

impl KpConvFpn {
    pub fn new(cfg: &BackboneConfig, device: &Device) -> Self {
        assert!(matches!(cfg.num_stages, 4 | 5), "KPConv-FPN is defined for 4 or 5 stages");
        let g = cfg.group_norm;
        let d = cfg.init_dim;
        let r = |l: usize| cfg.init_radius() * (1u64 << l) as f64;
        let s = |l: usize| cfg.init_sigma() * (1u64 << l) as f64;
        let mut angle_seed = 0u64;
        let mut angle = || {
            // deterministic per-layer rotation of the kernel (SPEC §3.1 draws it at random)
            angle_seed += 1;
            (angle_seed as f64 * 2.399963229728653) % std::f64::consts::TAU
        };
        let mut res = |a: usize, b: usize, l: usize, strided: bool| {
            ResidualBlock::new(a, b, g, r(l), s(l), strided, angle(), device)
        };
        let encoder1_2 = res(d, 2 * d, 0, false);
        let (e21, e22, e23) = (res(2 * d, 2 * d, 0, true), res(2 * d, 4 * d, 1, false), res(4 * d, 4 * d, 1, false));
        let (e31, e32, e33) = (res(4 * d, 4 * d, 1, true), res(4 * d, 8 * d, 2, false), res(8 * d, 8 * d, 2, false));
        let (e41, e42, e43) = (res(8 * d, 8 * d, 2, true), res(8 * d, 16 * d, 3, false), res(16 * d, 16 * d, 3, false));
        let five = cfg.num_stages == 5;
        let (e51, e52, e53) = if five {
            (
                Some(res(16 * d, 16 * d, 3, true)),
                Some(res(16 * d, 32 * d, 4, false)),
                Some(res(32 * d, 32 * d, 4, false)),
            )
        } else {
            (None, None, None)
        };
        KpConvFpn {
            encoder1_1: ConvBlock {
                kpconv: KpConv::new(cfg.input_dim, d, r(0), s(0), angle(), device),
                norm: NormWrapper { norm: PointGroupNorm::new(g, d, device) },
            },
            encoder1_2,
            encoder2_1: e21,
            encoder2_2: e22,
            encoder2_3: e23,
            encoder3_1: e31,
            encoder3_2: e32,
            encoder3_3: e33,
            encoder4_1: e41,
            encoder4_2: e42,
            encoder4_3: e43,
            encoder5_1: e51,
            encoder5_2: e52,
            encoder5_3: e53,
            decoder4: five.then(|| UnaryBlock::new(48 * d, 16 * d, g, true, device)),
            decoder3: UnaryBlock::new(24 * d, 8 * d, g, true, device),
            decoder2: LastUnaryBlock::new(12 * d, cfg.output_dim, device),
        }
    }

    pub fn forward(&self, feats: Tensor<2>, b: &BatchTensors) -> BackboneOutput {
        let (e11, stages) = self.encode(feats, b);
        let top = stages.len() - 1;
        let (feats_f, decoders) = self.decode(stages[top].clone(), &stages, b, None);
        BackboneOutput { feats_c: stages[top].clone(), feats_f, encoder1_1: e11, stages, decoders }
    }

    /// Encoder: the output of `encoder1_1` and the last output of every stage (level s).
    pub fn encode(&self, feats: Tensor<2>, b: &BatchTensors) -> (Tensor<2>, Vec<Tensor<2>>) {
        let e11 = self.encoder1_1.forward(feats, &b.same(0));
        let s1 = self.encoder1_2.forward(e11.clone(), &b.same(0));
        let mut stages = vec![s1];
        let blocks: Vec<[&ResidualBlock; 3]> = {
            let mut v = vec![
                [&self.encoder2_1, &self.encoder2_2, &self.encoder2_3],
                [&self.encoder3_1, &self.encoder3_2, &self.encoder3_3],
                [&self.encoder4_1, &self.encoder4_2, &self.encoder4_3],
            ];
            if let (Some(a), Some(c), Some(e)) = (&self.encoder5_1, &self.encoder5_2, &self.encoder5_3) {
                v.push([a, c, e]);
            }
            v
        };
        for (i, [b1, b2, b3]) in blocks.into_iter().enumerate() {
            let l = i + 1; // output level of this stage
            let x = b1.forward(stages.last().unwrap().clone(), &b.down(l - 1));
            let x = b2.forward(x, &b.same(l));
            stages.push(b3.forward(x, &b.same(l)));
        }
        (e11, stages)
    }

    /// Decoder from (possibly fused) coarse features down to level 1; `first_up` replaces the
    /// nearest-coarse-point index of the first upsampling step (SGN mode's snapped nodes).
    pub fn decode(
        &self,
        coarse: Tensor<2>,
        stages: &[Tensor<2>],
        b: &BatchTensors,
        first_up: Option<Tensor<1, Int>>,
    ) -> (Tensor<2>, Vec<Tensor<2>>) {
        let top = stages.len() - 1;
        let mut latent = coarse;
        let mut decoders = Vec::new();
        let mut decs: Vec<&dyn Fn(Tensor<2>) -> Tensor<2>> = Vec::new();
        let d4 = |x| self.decoder4.as_ref().expect("5-stage decoder").forward(x);
        let d3 = |x| self.decoder3.forward(x);
        let d2 = |x| self.decoder2.forward(x);
        if self.decoder4.is_some() {
            decs.push(&d4);
        }
        decs.push(&d3);
        decs.push(&d2);
        let mut first_up = first_up;
        for (i, dec) in decs.into_iter().enumerate() {
            let l = top - 1 - i; // target level
            let idx = first_up.take().unwrap_or_else(|| b.upsampling[l].clone());
            let up = gather_padded(latent, idx);
            latent = dec(Tensor::cat(vec![up, stages[l].clone()], 1));
            decoders.push(latent.clone());
        }
        (latent, decoders)
    }
}
