//! The backbone's per-point inputs (`backbone.input_features`; SPEC §3 keeps GeoTransformer's
//! constant ones, issue 12 b adds local shape features, issue 19 §1 FPFH) and the warm start of a
//! model with new inputs from a checkpoint trained on ones: the first KPConv's weights are spread
//! over the new channels so that the new model starts as the old one.

use crate::config::{InputFeatures, ModelConfig};
use crate::geotr::GeoTransformer;
use crate::nn::{float_tensor, to_vec};
use crate::weights::WeightsError;
use burn::prelude::*;
use sgnet_geom::Pyramid;
use std::path::Path;

/// The backbone's per-point inputs (`backbone.input_features`) as an (N₀, input_dim) tensor:
/// GeoTransformer's ones, or those of [`host_inputs`] (taken from `pyramid.inputs` when a data
/// thread computed them ahead).
pub fn input_features(cfg: &ModelConfig, pyramid: &Pyramid, device: &Device) -> Tensor<2> {
    let (n0, c) = (pyramid.points[0].len(), cfg.backbone.input_dim);
    if cfg.backbone.input_features == InputFeatures::Ones {
        return Tensor::<2>::ones([n0, c], device);
    }
    let values = match &pyramid.inputs {
        Some((width, v)) if *width == c && v.len() == n0 * c => v.clone(),
        _ => host_inputs(cfg, pyramid).expect("inputs other than ones"),
    };
    float_tensor(values, [n0, c], device)
}

/// The per-point inputs other than ones, row-major (N₀, input_dim): the rotation-invariant shape
/// features of each level-0 point's radius neighbourhood, or each level-0 point's FPFH within its
/// own cloud. None for ones (nothing worth computing ahead).
pub fn host_inputs(cfg: &ModelConfig, pyramid: &Pyramid) -> Option<Vec<f32>> {
    match cfg.backbone.input_features {
        InputFeatures::Ones => None,
        InputFeatures::Shape => {
            let f = sgnet_geom::local_shape_features(
                &pyramid.points[0],
                &pyramid.neighbors[0],
                cfg.backbone.init_radius(),
                cfg.neighbor_limits[0],
            );
            Some(f.iter().flatten().copied().collect())
        }
        InputFeatures::Fpfh => {
            let (points, nr) = (&pyramid.points[0], pyramid.lengths[0][0]);
            let voxel = cfg.backbone.init_voxel_size;
            let mut flat = Vec::with_capacity(points.len() * sgnet_geom::FPFH_DIM);
            for cloud in [&points[..nr], &points[nr..]] {
                flat.extend(sgnet_geom::fpfh_inputs(cloud, voxel).iter().flatten());
            }
            Some(flat)
        }
    }
}

/// `cfg` with GeoTransformer's constant one as the only input channel.
pub fn with_ones(cfg: &ModelConfig) -> ModelConfig {
    let mut c = cfg.clone();
    c.backbone.input_features = InputFeatures::Ones;
    c.backbone.input_dim = 1;
    c
}

impl GeoTransformer {
    /// A model with `cfg`'s input features started from weights trained on ones (a checkpoint of
    /// `cfg` with one input channel; for SGN configurations also a GEO-mode one, SPEC A20). The
    /// first KPConv's weight W (K, 1, C) becomes, per input channel c:
    /// - `fpfh`: W/3 on every channel, so on a described point (three unit blocks, a sum of 3)
    ///   it computes W·1 as before;
    /// - `shape`: W on the constant channel 0, zeros elsewhere.
    ///
    /// Either way the new model computes the old one's function at the start (up to points
    /// without a normal, which FPFH leaves at zero) and learns from there.
    pub fn adapt_inputs_from_ones(cfg: &ModelConfig, path: &Path, device: &Device) -> Result<Self, WeightsError> {
        let ones = with_ones(cfg);
        let sgn = cfg.sgn.use_aug || cfg.sgn.use_hse || cfg.sgn.use_hotr;
        let mut m = match GeoTransformer::load(&ones, path, device) {
            Ok(m) => m,
            Err(_) if sgn => GeoTransformer::warm_start_from_geo(&ones, path, device)?,
            Err(e) => return Err(e),
        };
        let kp = &mut m.backbone.encoder1_1.kpconv;
        let [k, one, c_out] = kp.weights.dims();
        debug_assert_eq!(one, 1);
        let w = to_vec(kp.weights.val());
        let c_in = cfg.backbone.input_dim;
        let mut out = vec![0f32; k * c_in * c_out];
        for ki in 0..k {
            let src = &w[ki * c_out..(ki + 1) * c_out];
            for c in 0..c_in {
                let dst = &mut out[(ki * c_in + c) * c_out..(ki * c_in + c + 1) * c_out];
                match cfg.backbone.input_features {
                    InputFeatures::Fpfh => dst.iter_mut().zip(src).for_each(|(d, s)| *d = s / 3.0),
                    _ if c == 0 => dst.copy_from_slice(src),
                    _ => {}
                }
            }
        }
        // rebuilt from host values: a parameter must be a leaf of the autodiff graph
        kp.weights = burn::module::Param::from_tensor(float_tensor(out, [k, c_in, c_out], device));
        Ok(m)
    }
}
