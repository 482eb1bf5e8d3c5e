//! GeoTransformer, GEO mode (SPEC §6.6): backbone → geometric transformer → superpoint matching →
//! patches → Sinkhorn. The inference path never sees a ground-truth pose (SPEC §6.4 pitfall);
//! LGR (SPEC §7) runs on the result in `sgnet-reg`.

use crate::backbone::{BackboneOutput, BatchTensors, KpConvFpn};
use crate::config::ModelConfig;
use crate::matching::{point_to_node_partition, superpoint_matching, NodeCorrespondences, Partition};
use crate::nn::{gather_padded, int_tensor, to_vec};
use crate::sinkhorn::LearnableLogOptimalTransport;
use crate::transformer::{GeometricTransformer, TransformerOutput};
use crate::weights::{self, WeightsError, ALPHA_KEY};
use burn::prelude::*;
use burn::store::{BurnpackStore, ModuleSnapshot};
use sgnet_geom::Pyramid;
use std::path::Path;
use std::time::Instant;

#[derive(Module, Debug)]
pub struct GeoTransformer {
    pub backbone: KpConvFpn,
    pub transformer: GeometricTransformer,
    pub optimal_transport: LearnableLogOptimalTransport,
}

/// Wall time of each stage of one forward pass (seconds).
#[derive(Debug, Clone, Default, serde::Serialize)]
pub struct StageTimes {
    pub backbone: f64,
    pub geometric_embedding: f64,
    pub attention: f64,
    pub matching: f64,
    pub sinkhorn: f64,
}

/// Everything one inference pass produces; ref first, src second.
pub struct GeoOutput {
    pub backbone: BackboneOutput,
    pub transformer: TransformerOutput,
    pub ref_partition: Partition,
    pub src_partition: Partition,
    pub node_corr: NodeCorrespondences,
    /// (B, K+1, K+1) log assignment with dustbins.
    pub matching_scores: Tensor<3>,
    /// (B·K) patch points and masks of the selected node pairs.
    pub ref_knn_points: Vec<[f32; 3]>,
    pub src_knn_points: Vec<[f32; 3]>,
    pub ref_knn_masks: Vec<bool>,
    pub src_knn_masks: Vec<bool>,
    pub k: usize,
    pub times: StageTimes,
}

fn read_alpha(path: &Path) -> Result<f32, WeightsError> {
    let err = |msg: String| WeightsError::Read { path: path.to_path_buf(), msg };
    match weights::checkpoint_kind(path) {
        Some(weights::CheckpointKind::Pytorch) => {
            use burn::store::pytorch_reader::PytorchReader;
            let reader = PytorchReader::with_top_level_key(path, "model")
                .or_else(|_| PytorchReader::new(path))
                .map_err(|e| err(e.to_string()))?;
            let t = reader.get(ALPHA_KEY).ok_or_else(|| err(format!("missing key {ALPHA_KEY}")))?;
            let b = t.read().map_err(|e| err(e.to_string()))?;
            let b: [u8; 4] = b
                .get(..4)
                .and_then(|s| s.try_into().ok())
                .ok_or_else(|| err(format!("{ALPHA_KEY} is not a float32 scalar")))?;
            Ok(f32::from_le_bytes(b))
        }
        Some(weights::CheckpointKind::Safetensors) => {
            let bytes = std::fs::read(path).map_err(|e| err(e.to_string()))?;
            safetensors_scalar(&bytes, ALPHA_KEY).ok_or_else(|| err(format!("missing or malformed {ALPHA_KEY}")))
        }
        _ => Err(WeightsError::UnknownType { path: path.to_path_buf() }),
    }
}

/// A float32 scalar out of a safetensors file (8-byte header length, JSON header, data).
fn safetensors_scalar(bytes: &[u8], key: &str) -> Option<f32> {
    let n = u64::from_le_bytes(bytes.get(..8)?.try_into().ok()?) as usize;
    let header: serde_json::Value = serde_json::from_slice(bytes.get(8..8 + n)?).ok()?;
    let entry = header.get(key)?;
    if entry.get("dtype")?.as_str()? != "F32" {
        return None;
    }
    let off = entry.get("data_offsets")?.as_array()?;
    let a = off.first()?.as_u64()? as usize + 8 + n;
    Some(f32::from_le_bytes(bytes.get(a..a + 4)?.try_into().ok()?))
}

impl GeoTransformer {
    /// Random initialisation (training from scratch, benchmarks).
    pub fn new(cfg: &ModelConfig, device: &Device) -> Self {
        GeoTransformer {
            backbone: KpConvFpn::new(&cfg.backbone, device),
            transformer: GeometricTransformer::new(&cfg.geotransformer, device),
            optimal_transport: LearnableLogOptimalTransport::new(cfg.matching.num_sinkhorn_iterations, device),
        }
    }

    /// Loads an official `.pth.tar`, a safetensors file with official keys, or our `.bpk`, strictly.
    pub fn load(cfg: &ModelConfig, path: &Path, device: &Device) -> Result<Self, WeightsError> {
        let mut m = GeoTransformer::new(cfg, device);
        if weights::checkpoint_kind(path) == Some(weights::CheckpointKind::Burnpack) {
            weights::load_into(&mut m, path, None, &cfg.name)?;
            return Ok(m);
        }
        weights::load_into(&mut m, path, None, &cfg.name)?;
        let alpha = read_alpha(path)?;
        m.optimal_transport.set_alpha(alpha, device);
        Ok(m)
    }

    /// Saves in burn's own format (burnpack) with the configuration as metadata; atomic.
    pub fn save(&self, cfg: &ModelConfig, path: &Path) -> Result<(), WeightsError> {
        let toml = toml::to_string(cfg).unwrap_or_default();
        let mut store = BurnpackStore::from_file(path).overwrite(true).metadata("config", toml);
        self.save_into(&mut store).map_err(|e| WeightsError::Read { path: path.to_path_buf(), msg: e.to_string() })
    }

    /// Inference on a collated pair. `features` defaults to ones.
    pub fn forward(&self, cfg: &ModelConfig, pyramid: &Pyramid, device: &Device) -> GeoOutput {
        let s = cfg.backbone.num_stages;
        let n0 = pyramid.points[0].len();
        let bt = BatchTensors::new(pyramid, device);
        let mut times = StageTimes::default();
        let t = Instant::now();
        let feats = Tensor::<2>::ones([n0, cfg.backbone.input_dim], device);
        let bb = self.backbone.forward(feats, &bt);
        let _ = to_vec(bb.feats_f.clone().slice([0..1, 0..1])); // sync for honest timing
        times.backbone = t.elapsed().as_secs_f64();

        let [nr_c, ns_c] = pyramid.lengths[s - 1];
        let [nr_f, ns_f] = pyramid.lengths[1];
        let pc = &pyramid.points[s - 1];
        let pf = &pyramid.points[1];
        let (ref_c, src_c) = (&pc[..nr_c], &pc[nr_c..nr_c + ns_c]);
        let (ref_f, src_f) = (&pf[..nr_f], &pf[nr_f..nr_f + ns_f]);
        let k = cfg.matching.num_points_in_patch;
        let ref_partition = point_to_node_partition(ref_f, ref_c, k);
        let src_partition = point_to_node_partition(src_f, src_c, k);

        let [_, cc] = bb.feats_c.dims();
        let rfc = bb.feats_c.clone().slice([0..nr_c, 0..cc]);
        let sfc = bb.feats_c.clone().slice([nr_c..nr_c + ns_c, 0..cc]);
        let tr = self.transformer.forward_timed(
            ref_c,
            src_c,
            rfc,
            sfc,
            &mut times.geometric_embedding,
            &mut times.attention,
        );

        let t = Instant::now();
        let h = cfg.geotransformer.output_dim;
        let node_corr = superpoint_matching(
            &to_vec(tr.ref_feats_norm.clone()),
            &to_vec(tr.src_feats_norm.clone()),
            h,
            &ref_partition.node_masks,
            &src_partition.node_masks,
            cfg.matching.num_correspondences,
            cfg.matching.dual_normalization,
        );
        let b = node_corr.ref_indices.len();
        let gather = |p: &Partition, nodes: &[u32]| -> (Vec<u32>, Vec<bool>) {
            let mut idx = Vec::with_capacity(nodes.len() * k);
            let mut msk = Vec::with_capacity(nodes.len() * k);
            for &n in nodes {
                idx.extend_from_slice(&p.knn_indices[n as usize * k..(n as usize + 1) * k]);
                msk.extend_from_slice(&p.knn_masks[n as usize * k..(n as usize + 1) * k]);
            }
            (idx, msk)
        };
        let (ri, rm) = gather(&ref_partition, &node_corr.ref_indices);
        let (si, sm) = gather(&src_partition, &node_corr.src_indices);
        let pt = |pts: &[[f32; 3]], idx: &[u32]| {
            idx.iter().map(|&i| pts.get(i as usize).copied().unwrap_or([0.0; 3])).collect::<Vec<_>>()
        };
        let ref_knn_points = pt(ref_f, &ri);
        let src_knn_points = pt(src_f, &si);
        let [_, cf] = bb.feats_f.dims();
        let rff = bb.feats_f.clone().slice([0..nr_f, 0..cf]);
        let sff = bb.feats_f.clone().slice([nr_f..nr_f + ns_f, 0..cf]);
        let ix = |v: &[u32]| int_tensor(v.iter().map(|&x| x as i64).collect(), [v.len()], device);
        let rk = gather_padded(rff, ix(&ri)).reshape([b, k, cf]);
        let sk = gather_padded(sff, ix(&si)).reshape([b, k, cf]);
        let scores = rk.matmul(sk.swap_dims(1, 2)) / (cf as f64).sqrt();
        times.matching = t.elapsed().as_secs_f64();

        let t = Instant::now();
        let mask = |m: &[bool]| Tensor::<2, Bool>::from_data(TensorData::new(m.to_vec(), [b, k]), device);
        let matching_scores = self.optimal_transport.forward(scores, mask(&rm), mask(&sm));
        let _ = to_vec(matching_scores.clone().slice([0..1, 0..1, 0..1]));
        times.sinkhorn = t.elapsed().as_secs_f64();
        GeoOutput {
            backbone: bb,
            transformer: tr,
            ref_partition,
            src_partition,
            node_corr,
            matching_scores,
            ref_knn_points,
            src_knn_points,
            ref_knn_masks: rm,
            src_knn_masks: sm,
            k,
            times,
        }
    }
}
