//! GeoTransformer, GEO mode (SPEC §6.6): backbone → geometric transformer → superpoint matching →
//! patches → Sinkhorn. The inference path never sees a ground-truth pose (SPEC §6.4 pitfall);
//! LGR (SPEC §7) runs on the result in `sgnet-reg`.

use crate::backbone::{BackboneOutput, BatchTensors, KpConvFpn};
use crate::config::ModelConfig;
use crate::matching::{point_to_node_partition, NodeCorrespondences, Partition};
use crate::nn::{float_tensor, gather_padded, int_tensor, to_vec};
use crate::sgn::{nearest_nodes, salient_nodes, Fusion, HighOrderTransformer, SemanticEncoder};
use crate::sinkhorn::LearnableLogOptimalTransport;
use crate::transformer::{GeometricTransformer, TransformerOutput};
use crate::weights::{self, WeightsError, ALPHA_KEY};
use burn::prelude::*;
use burn::store::{BurnpackStore, ModuleSnapshot};
use sgnet_geom::{Pyramid, Rigid};
use std::path::Path;
use std::time::Instant;

pub use crate::inputs::input_features;

#[derive(Module, Debug)]
pub struct GeoTransformer {
    pub backbone: KpConvFpn,
    pub transformer: GeometricTransformer,
    pub optimal_transport: LearnableLogOptimalTransport,
    /// SGNet's semantic encoder (SPEC §12.2), when `sgn.use_hse`.
    pub hse: Option<SemanticEncoder>,
    /// SGNet's high-order transformer (SPEC §12.6), when `sgn.use_hotr`.
    pub hotr: Option<HighOrderTransformer>,
    pub fusion: Option<Fusion>,
}

/// Wall time of each stage of one forward pass (seconds).
#[derive(Debug, Clone, Default, serde::Serialize, serde::Deserialize)]
pub struct StageTimes {
    /// Encoder (the KPConv decoder is `decoder`).
    pub backbone: f64,
    pub decoder: f64,
    pub aug: f64,
    pub hse: f64,
    pub hotr: f64,
    pub geometric_embedding: f64,
    pub attention: f64,
    pub matching: f64,
    pub sinkhorn: f64,
}

/// The Sinkhorn's inputs in the graph: (B, K, K) scores, the learnable α (1), and the masks.
pub struct FineInputs {
    pub scores: Tensor<3>,
    pub alpha: Tensor<1>,
    pub row_masks: Vec<bool>,
    pub col_masks: Vec<bool>,
    pub num_iterations: usize,
}

/// Everything one inference pass produces; ref first, src second.
pub struct GeoOutput {
    pub backbone: BackboneOutput,
    pub transformer: TransformerOutput,
    pub ref_partition: Partition,
    pub src_partition: Partition,
    pub node_corr: NodeCorrespondences,
    /// Ground-truth node correspondences (training form only).
    pub gt_corr: Option<crate::matching::GtNodeCorrespondences>,
    /// (B, K+1, K+1) log assignment with dustbins. In the training form on an autodiff device
    /// this is the host Sinkhorn's value (no graph); the loss differentiates it through
    /// `fine_inputs` with the host VJP.
    pub matching_scores: Tensor<3>,
    /// Training form only: the Sinkhorn's differentiable inputs.
    pub fine_inputs: Option<FineInputs>,
    /// (B·K) patch points and masks of the selected node pairs.
    pub ref_knn_points: Vec<[f32; 3]>,
    pub src_knn_points: Vec<[f32; 3]>,
    pub ref_knn_masks: Vec<bool>,
    pub src_knn_masks: Vec<bool>,
    pub k: usize,
    /// Superpoint coordinates actually used (snapped under AUG), ref and src.
    pub ref_nodes: Vec<[f32; 3]>,
    pub src_nodes: Vec<[f32; 3]>,
    /// Salient scores γ per superpoint (AUG on).
    pub ref_gamma: Option<Vec<f32>>,
    pub src_gamma: Option<Vec<f32>>,
    /// Training form on an autodiff device with HOTR's geometry: the backward of its leaf
    /// positional inputs, applied by [`GeoTransformer::gradients`].
    pub hotr_tape: Option<crate::hotr::PositionalTape>,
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
        let c_c = cfg.backbone.coarse_dim();
        let sp_voxel = cfg.backbone.init_voxel_size * (1u64 << (cfg.backbone.num_stages - 1)) as f64;
        let sp_radius = cfg.backbone.init_radius() * (1u64 << (cfg.backbone.num_stages - 1)) as f64;
        let sgn = &cfg.sgn;
        GeoTransformer {
            backbone: KpConvFpn::new(&cfg.backbone, device),
            transformer: GeometricTransformer::new(&cfg.geotransformer, device),
            optimal_transport: LearnableLogOptimalTransport::new(cfg.matching.num_sinkhorn_iterations, device),
            hse: sgn.use_hse.then(|| SemanticEncoder::new(&sgn.hse, c_c, sp_voxel, sp_radius, device)),
            hotr: sgn.use_hotr.then(|| HighOrderTransformer::new(&sgn.hotr, cfg.geotransformer.output_dim, device)),
            fusion: sgn.use_hotr.then(|| Fusion::new(c_c, sgn.hotr.out_dim, device)),
        }
    }

    /// Loads an official `.pth.tar`, a safetensors file with official keys, or our `.bpk`, strictly.
    pub fn load(cfg: &ModelConfig, path: &Path, device: &Device) -> Result<Self, WeightsError> {
        let mut m = GeoTransformer::new(cfg, device);
        weights::load_into(&mut m, path, None, &cfg.name)?;
        if weights::checkpoint_kind(path) != Some(weights::CheckpointKind::Burnpack) {
            let alpha = read_alpha(path)?;
            m.optimal_transport.set_alpha(alpha, device);
        }
        Ok(m.flush_subnormals())
    }

    /// The same network with subnormal parameter values set to zero ([`crate::nn::FlushSubnormals`]).
    pub fn flush_subnormals(self) -> Self {
        self.map(&mut crate::nn::FlushSubnormals)
    }

    /// HOTR's triangle-geometry tensors re-initialised as a fresh model of `cfg` has them (drawn
    /// from the device's seeded generator), everything else kept: the restart of a positional path
    /// that starved to zero (issue 31). False when the configuration has no HOTR.
    pub fn reinit_hotr_geometry(&mut self, cfg: &ModelConfig, device: &Device) -> bool {
        match &mut self.hotr {
            Some(h) => {
                h.reinit_geometry(HighOrderTransformer::new(&cfg.sgn.hotr, cfg.geotransformer.output_dim, device));
                true
            }
            None => false,
        }
    }

    /// SGN mode warm-started from a GEO-mode checkpoint of the same backbone and transformer
    /// widths (SPEC A20): backbone, transformer and α copied; the transformer's input projection
    /// gets zero rows for the HSE channels (cat[F̂, F̃]: F̂ first) and the fusion is [I | 0], so
    /// the model starts as the GEO network exactly while HSE and HOTR begin to learn. The GEO
    /// configuration is `cfg` with every SGN switch off and the input width of F̂ alone.
    pub fn warm_start_from_geo(cfg: &ModelConfig, path: &Path, device: &Device) -> Result<Self, WeightsError> {
        let mut geo_cfg = cfg.clone();
        geo_cfg.sgn.use_aug = false;
        geo_cfg.sgn.use_hse = false;
        geo_cfg.sgn.use_hotr = false;
        geo_cfg.geotransformer.input_dim = cfg.backbone.coarse_dim();
        let geo = GeoTransformer::load(&geo_cfg, path, device)?;
        let mut m = GeoTransformer::new(cfg, device);
        m.backbone = geo.backbone;
        m.optimal_transport = geo.optimal_transport;
        let mut tr = geo.transformer;
        let extra = cfg.geotransformer.input_dim - geo_cfg.geotransformer.input_dim;
        if extra > 0 {
            // rebuilt from host values: a parameter must be a leaf of the autodiff graph
            let [rows, out] = tr.in_proj.weight.dims(); // (in, out)
            let mut w = to_vec(tr.in_proj.weight.val());
            w.resize((rows + extra) * out, 0.0);
            tr.in_proj.weight = burn::module::Param::from_tensor(float_tensor(w, [rows + extra, out], device));
        }
        m.transformer = tr;
        if cfg.sgn.use_hotr {
            m.fusion = Some(Fusion::warm_start(cfg.backbone.coarse_dim(), cfg.sgn.hotr.out_dim, device));
        }
        Ok(m)
    }

    /// Saves as safetensors in the official GeoTransformer layout (PyTorch names and Linear
    /// orientation, `.KPConv.`, rank-0-compatible α) with the configuration as metadata, through a
    /// temp file + rename. What `load` reads back, and what other tools read as a state dict.
    pub fn save_safetensors(&self, cfg: &ModelConfig, path: &Path) -> Result<(), WeightsError> {
        use burn::store::{BurnToPyTorchAdapter, SafetensorsStore};
        let err = |msg: String| WeightsError::Read { path: path.to_path_buf(), msg };
        let tmp = path.with_extension("tmp.safetensors");
        let toml = toml::to_string(cfg).unwrap_or_default();
        let mut store = SafetensorsStore::from_file(&tmp)
            .with_to_adapter(BurnToPyTorchAdapter)
            .with_key_remapping(r"\.kpconv\.", ".KPConv.")
            .metadata("config", toml)
            .metadata("format", "sgnet GeoTransformer/SGNet state dict (official key names)")
            .overwrite(true);
        self.save_into(&mut store).map_err(|e| err(e.to_string()))?;
        std::fs::rename(&tmp, path).map_err(|e| err(e.to_string()))
    }

    /// Saves in burn's own format (burnpack) with the configuration as metadata; atomic.
    pub fn save(&self, cfg: &ModelConfig, path: &Path) -> Result<(), WeightsError> {
        let toml = toml::to_string(cfg).unwrap_or_default();
        let mut store = BurnpackStore::from_file(path).overwrite(true).metadata("config", toml);
        self.save_into(&mut store).map_err(|e| WeightsError::Read { path: path.to_path_buf(), msg: e.to_string() })
    }

    /// One pass on a collated pair (GEO mode, or SGN mode with the modules the config switches
    /// on; every step below is the identity for a module that is off). No ground truth is used.
    pub fn forward(&self, cfg: &ModelConfig, pyramid: &Pyramid, device: &Device) -> GeoOutput {
        self.forward_with(cfg, pyramid, None, device)
    }

    /// Training form (SPEC §6.4, §12.10 A12): with the ground-truth pose, the patch pairs of the
    /// fine part are GT node correspondences (overlap > `overlap_threshold`, at most `num_targets`,
    /// drawn with `seed`) instead of the predicted ones; everything else is the inference path.
    pub fn forward_train(
        &self,
        cfg: &ModelConfig,
        pyramid: &Pyramid,
        transform: &Rigid,
        seed: u64,
        device: &Device,
    ) -> GeoOutput {
        self.forward_with(cfg, pyramid, Some((transform, seed)), device)
    }

    fn forward_with(
        &self,
        cfg: &ModelConfig,
        pyramid: &Pyramid,
        train: Option<(&Rigid, u64)>,
        device: &Device,
    ) -> GeoOutput {
        let s = cfg.backbone.num_stages;
        let bt = BatchTensors::new(pyramid, device);
        let mut times = StageTimes::default();
        let t = Instant::now();
        let feats = input_features(cfg, pyramid, device);
        // AUG (SPEC §12.3) needs only the points: it runs beside the encoder, on the cores its
        // kernels leave idle (inference; a training pyramid brings it computed ahead)
        let ((e11, stages), (salient, aug_s)) = rayon::join(
            || {
                let out = self.backbone.encode(feats, &bt);
                let _ = to_vec(out.1[s - 1].clone().slice([0..1, 0..1])); // sync for honest timing
                out
            },
            || {
                let t = Instant::now();
                (salient_nodes(cfg, pyramid), t.elapsed().as_secs_f64())
            },
        );
        let feats_c = stages[s - 1].clone();
        times.backbone = t.elapsed().as_secs_f64();

        let [nr_c, ns_c] = pyramid.lengths[s - 1];
        let [nr_f, ns_f] = pyramid.lengths[1];
        let pc = &pyramid.points[s - 1];
        let pf = &pyramid.points[1];
        let (ref_f, src_f) = (&pf[..nr_f], &pf[nr_f..nr_f + ns_f]);

        // AUG: superpoints snapped onto ISS keypoints of the dense clouds (its own time, overlapped
        // with the backbone's)
        let (ref_nodes, src_nodes, ref_gamma, src_gamma) = match salient {
            Some([a, b]) => (a.nodes, b.nodes, Some(a.gamma), Some(b.gamma)),
            None => (pc[..nr_c].to_vec(), pc[nr_c..nr_c + ns_c].to_vec(), None, None),
        };
        times.aug = aug_s;
        let k = cfg.matching.num_points_in_patch;
        let ref_partition = point_to_node_partition(ref_f, &ref_nodes, k);
        let src_partition = point_to_node_partition(src_f, &src_nodes, k);

        let [_, cc] = feats_c.dims();
        let rfc = feats_c.clone().slice([0..nr_c, 0..cc]);
        let sfc = feats_c.clone().slice([nr_c..nr_c + ns_c, 0..cc]);
        // HSE (SPEC §12.2): semantic features concatenated to the transformer input
        let t = Instant::now();
        let (rin, sin) = match &self.hse {
            Some(hse) => {
                let (fr, fs) = hse.forward(&ref_nodes, &src_nodes, rfc.clone(), sfc.clone());
                (Tensor::cat(vec![rfc.clone(), fr], 1), Tensor::cat(vec![sfc.clone(), fs], 1))
            }
            None => (rfc.clone(), sfc.clone()),
        };
        times.hse = t.elapsed().as_secs_f64();
        let tr = self.transformer.forward_timed(
            &ref_nodes,
            &src_nodes,
            rin,
            sin,
            &mut times.geometric_embedding,
            &mut times.attention,
        );

        let t = Instant::now();
        let h = cfg.geotransformer.output_dim;
        let saliency = match (&ref_gamma, &src_gamma) {
            (Some(a), Some(b)) => Some((a.as_slice(), b.as_slice())),
            _ => None,
        };
        let node_corr = crate::matching::salient_matching(
            &to_vec(tr.ref_feats_norm.clone()),
            &to_vec(tr.src_feats_norm.clone()),
            h,
            &ref_partition.node_masks,
            &src_partition.node_masks,
            cfg.matching.num_correspondences,
            cfg.matching.dual_normalization,
            saliency,
        );
        times.matching = t.elapsed().as_secs_f64();

        // HOTR (SPEC §12.6–12.7): high-order features of the candidates, fused into F̂
        let t = Instant::now();
        let mut hotr_tape = None;
        let coarse = match (&self.hotr, &self.fusion) {
            (Some(hotr), Some(fusion)) if !node_corr.ref_indices.is_empty() => {
                let (rh, sh) = (tr.ref_feats.clone(), tr.src_feats.clone());
                let (ri, si) = (&node_corr.ref_indices, &node_corr.src_indices);
                // training: the positional inputs as leaves, their backward on the host
                let (fo_r, fo_s, tape) =
                    hotr.forward_with_tape(&ref_nodes, &src_nodes, rh, sh, ri, si, train.is_some());
                hotr_tape = tape;
                let fr = fusion.forward(rfc, fo_r, &node_corr.ref_indices);
                let fs = fusion.forward(sfc, fo_s, &node_corr.src_indices);
                Tensor::cat(vec![fr, fs], 0)
            }
            _ => feats_c.clone(),
        };
        times.hotr = t.elapsed().as_secs_f64();
        let t = Instant::now();
        let first_up = cfg.sgn.use_aug.then(|| {
            let [nr_u, _] = pyramid.lengths[s - 2];
            let pu = &pyramid.points[s - 2];
            let mut idx: Vec<i64> = nearest_nodes(&pu[..nr_u], &ref_nodes).into_iter().map(|x| x as i64).collect();
            idx.extend(nearest_nodes(&pu[nr_u..], &src_nodes).into_iter().map(|x| (x as usize + nr_c) as i64));
            let n = idx.len();
            int_tensor(idx, [n], device)
        });
        let (feats_f, decoders) = self.backbone.decode(coarse, &stages, &bt, first_up);
        let _ = to_vec(feats_f.clone().slice([0..1, 0..1]));
        times.decoder = t.elapsed().as_secs_f64();
        let bb = BackboneOutput { feats_c, feats_f, encoder1_1: e11, stages, decoders };

        let t = Instant::now();
        // GT targets (training only)
        let gt = train.map(|(t, _)| {
            crate::matching::gt_node_correspondences(
                &ref_nodes,
                &src_nodes,
                &ref_partition,
                &src_partition,
                ref_f,
                src_f,
                t,
                cfg.matching.ground_truth_matching_radius as f32,
            )
        });
        let (pair_ref, pair_src) = match (&gt, train) {
            (Some(g), Some((_, seed))) => {
                let mut sel: Vec<usize> =
                    (0..g.overlaps.len()).filter(|&i| g.overlaps[i] as f64 > cfg.matching.overlap_threshold).collect();
                if sel.len() > cfg.matching.num_targets {
                    // uniform sample without replacement (partial Fisher–Yates, splitmix64)
                    let mut state = seed;
                    for i in 0..cfg.matching.num_targets {
                        state = state.wrapping_add(0x9E3779B97F4A7C15);
                        let mut z = state;
                        z = (z ^ (z >> 30)).wrapping_mul(0xBF58476D1CE4E5B9);
                        z = (z ^ (z >> 27)).wrapping_mul(0x94D049BB133111EB);
                        z ^= z >> 31;
                        let j = i + (z % (sel.len() - i) as u64) as usize;
                        sel.swap(i, j);
                    }
                    sel.truncate(cfg.matching.num_targets);
                }
                (
                    sel.iter().map(|&i| g.ref_indices[i]).collect::<Vec<u32>>(),
                    sel.iter().map(|&i| g.src_indices[i]).collect::<Vec<u32>>(),
                )
            }
            _ => (node_corr.ref_indices.clone(), node_corr.src_indices.clone()),
        };
        let b = pair_ref.len();
        let gather = |p: &Partition, nodes: &[u32]| -> (Vec<u32>, Vec<bool>) {
            let mut idx = Vec::with_capacity(nodes.len() * k);
            let mut msk = Vec::with_capacity(nodes.len() * k);
            for &n in nodes {
                idx.extend_from_slice(&p.knn_indices[n as usize * k..(n as usize + 1) * k]);
                msk.extend_from_slice(&p.knn_masks[n as usize * k..(n as usize + 1) * k]);
            }
            (idx, msk)
        };
        let (ri, rm) = gather(&ref_partition, &pair_ref);
        let (si, sm) = gather(&src_partition, &pair_src);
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
        times.matching += t.elapsed().as_secs_f64();

        let t = Instant::now();
        let mask = |m: &[bool]| Tensor::<2, Bool>::from_data(TensorData::new(m.to_vec(), [b, k]), device);
        let mut fine_inputs = None;
        let matching_scores = if b == 0 {
            Tensor::zeros([0, k + 1, k + 1], device)
        } else if train.is_some() && device.is_autodiff() {
            // the 2·iters log-sum-exp graph costs more than the rest of the fine stage: run the
            // iterations on the host and let the loss apply their exact VJP
            let ot = &self.optimal_transport;
            let alpha = ot.alpha.val();
            let a = to_vec(alpha.clone())[0];
            let out =
                crate::sinkhorn::log_sinkhorn_host(&to_vec(scores.clone()), b, k, k, &rm, &sm, a, ot.num_iterations);
            fine_inputs = Some(FineInputs {
                scores,
                alpha,
                row_masks: rm.clone(),
                col_masks: sm.clone(),
                num_iterations: ot.num_iterations,
            });
            float_tensor(out, [b, k + 1, k + 1], device)
        } else {
            self.optimal_transport.forward(scores, mask(&rm), mask(&sm))
        };
        let _ = to_vec(matching_scores.clone().slice([0..1, 0..1, 0..1]));
        times.sinkhorn = t.elapsed().as_secs_f64();
        GeoOutput {
            backbone: bb,
            transformer: tr,
            ref_partition,
            src_partition,
            node_corr,
            gt_corr: gt,
            matching_scores,
            fine_inputs,
            ref_knn_points,
            src_knn_points,
            ref_knn_masks: rm,
            src_knn_masks: sm,
            k,
            ref_nodes,
            src_nodes,
            ref_gamma,
            src_gamma,
            hotr_tape,
            times,
        }
    }

    /// The gradients of `loss`, a function of `out` (this model's training forward): the backward
    /// pass, and HOTR's positional backward where `out` has one (without it W_k, b_k would get
    /// none).
    pub fn gradients(&self, loss: Tensor<1>, out: &GeoOutput) -> burn::optim::GradientsParams {
        let mut grads = loss.backward();
        let mut params = burn::optim::GradientsParams::from_module(&mut grads, self);
        if let Some(tape) = &out.hotr_tape {
            tape.register(&grads, &mut params);
        }
        params
    }
}
