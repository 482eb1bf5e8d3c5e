//! The training loop (SPEC §13): Adam (ε 1e-8, coupled L2 weight decay 1e-6; decoupled AdamW as an
//! option), lr 1e-4 × 0.95 per epoch (KITTI: every 4), one pair per step, augmentation as
//! GeoTransformer (SPEC §1.1 indoor, §1.2 outdoor), pairs loaded/augmented/collated by worker
//! threads ahead of the model, JSONL log with each epoch's parameter health ([`crate::health`]),
//! burnpack checkpoints of model and optimizer each epoch, validation RR and the best checkpoint.

use crate::health::{DecayMode, Health};
use crate::losses::{coarse_matching_loss, fine_matching_loss, CircleLossConfig};
use crate::replicas::Replicas;
pub use crate::run::RunDir;
use crate::run::{check_decay_mode, drop_entries_after, EpochEnd};
use burn::optim::decay::WeightDecayConfig;
use burn::optim::grad_clipping::GradientClippingConfig;
use burn::optim::{AdamConfig, AdamWConfig, GradientsParams, ModuleOptimizer};
use burn::prelude::*;
use sgnet_geom::{build_pyramid, Rigid};

use crate::data::limit_points;
pub use crate::data::{augment, find_pairs, load_pair, step_rng, Augment, PairSource, Rng, Sample, POINT_LIMIT};
use sgnet_model::config::ModelConfig;
use sgnet_model::geotr::GeoTransformer;
use sgnet_model::nn::to_vec;
use std::io::Write;
use std::path::{Path, PathBuf};
use std::time::Instant;

#[derive(Debug, thiserror::Error)]
pub enum TrainError {
    #[error(transparent)]
    Io(#[from] sgnet_io::Error),
    #[error("{0}: a pairs folder needs src/tgt clouds (src.npy + ref.npy, or src_xyz.ply + tgt_xyz.ply) and gt.txt")]
    NotAPair(PathBuf),
    #[error("no training pairs under {0}")]
    NoData(PathBuf),
    #[error("{path}: {msg}")]
    Checkpoint { path: PathBuf, msg: String },
    #[error(transparent)]
    Weights(#[from] sgnet_model::weights::WeightsError),
    #[error(
        "pair {pair}: {nodes} superpoints in one cloud (at most {max}): the data is not at this \
         configuration's scale (input voxel {voxel} m) — use the matching config (e.g. kitti for LiDAR) or rescale the data"
    )]
    Scale { pair: String, nodes: usize, max: usize, voxel: f64 },
    #[error("pair {pair}: {source}")]
    Pyramid { pair: String, source: sgnet_geom::PyramidError },
    #[error(
        "{} parameter tensor(s) ended all zero, out of the network for good: {}; the run is kept in {}. \
         Their loss gradients stayed below the weight decay's pull (the health lines of log.jsonl name \
         them by epoch): train with --decay decoupled or a smaller --weight-decay, from weights where \
         they are alive, or pass --allow-dead to accept them",
        names.len(), names.join(", "), run.display()
    )]
    DeadParameters { run: PathBuf, names: Vec<String> },
}

/// The run's saved weights, checked for tensors that ended all zero (an error naming them
/// unless `allow`; with `allow`, their names).
pub fn check_dead_parameters(mcfg: &ModelConfig, run: &Path, allow: bool) -> Result<Vec<String>, TrainError> {
    let model = GeoTransformer::load(mcfg, &RunDir(run.to_path_buf()).model(), &Device::flex())?;
    let names = sgnet_model::nn::zero_parameters(&model);
    if names.is_empty() || allow {
        return Ok(names);
    }
    Err(TrainError::DeadParameters { run: run.to_path_buf(), names })
}

/// Above this many superpoints per cloud the N²·d embedding and its gradient do not fit in memory.
pub const MAX_TRAIN_SUPERPOINTS: usize = 2000;

#[derive(Debug, Clone, PartialEq)]
pub struct TrainConfig {
    pub lr: f64,
    pub lr_decay: f64,
    pub decay_every_epochs: usize,
    pub weight_decay: f64,
    /// Coupled L2 (GeoTransformer's Adam, the default) or decoupled (AdamW).
    pub decay_mode: DecayMode,
    pub augment: Augment,
    pub seed: u64,
    pub max_iters: usize,
    pub circle: CircleLossConfig,
    /// Per-parameter gradient-norm clipping (burn's `GradientClipping::Norm`); GeoTransformer: none.
    pub grad_clip: Option<f32>,
    /// Threads that load, augment and collate pairs ahead of the model.
    pub workers: usize,
    /// Pairs per optimizer step; fewer than the replicas (0) means one per replica.
    pub pairs_per_step: usize,
    /// At the start of a run (not on resume), tensors re-initialised as a fresh model has them.
    pub reinit: Vec<Reinit>,
}

/// What `TrainConfig::reinit` re-initialises (issue 31: weights whose paths starved to zero).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Reinit {
    /// HOTR's triangle geometry: W_k/b_k, L_self, L_cross and every HO layer's proj_p.
    HotrGeometry,
    /// Every parameter tensor that is all zero (after subnormals are flushed on load).
    Dead,
}

impl Default for TrainConfig {
    fn default() -> Self {
        TrainConfig {
            lr: 1e-4,
            lr_decay: 0.95,
            decay_every_epochs: 1,
            weight_decay: 1e-6,
            decay_mode: DecayMode::Coupled,
            augment: Augment::indoor(),
            seed: 7351,
            max_iters: usize::MAX,
            circle: CircleLossConfig::default(),
            grad_clip: None,
            workers: 2,
            pairs_per_step: 0,
            reinit: Vec::new(),
        }
    }
}

/// One logged step.
#[derive(Debug, Clone, serde::Serialize)]
pub struct StepLog {
    pub iter: usize,
    pub epoch: usize,
    pub pair: String,
    pub loss: f64,
    pub c_loss: f64,
    pub f_loss: f64,
    /// Patch inlier ratio: share of the predicted superpoint correspondences that overlap at the
    /// GT (GeoTransformer's PIR; the coarse loss moves slowly, this shows matching directly).
    pub pir: f64,
    pub lr: f64,
    /// Pairs per second of wall-clock time: the pairs of this optimizer step over the time from
    /// the end of the previous one (or the start of the loop) to the end of this one, so waiting
    /// for data, checkpoints and validation count.
    pub it_per_s: f64,
    /// Seconds of the optimizer step alone (forward, losses, backward of its pairs, Adam).
    pub step_s: f64,
}

/// The optimizer of `cfg`: Adam with coupled L2, or AdamW (same ε and betas).
pub fn adam(cfg: &TrainConfig) -> ModuleOptimizer {
    let clip = cfg.grad_clip.map(GradientClippingConfig::Norm);
    match cfg.decay_mode {
        DecayMode::Coupled => AdamConfig::new()
            .with_epsilon(1e-8)
            .with_weight_decay(Some(WeightDecayConfig::new(cfg.weight_decay as f32)))
            .with_grad_clipping(clip)
            .init(),
        DecayMode::Decoupled => AdamWConfig::new()
            .with_epsilon(1e-8)
            .with_weight_decay(cfg.weight_decay as f32)
            .with_grad_clipping(clip)
            .init(),
    }
}

/// The collated batch of a training pair, or why the pair does not fit the configuration.
pub fn collate(mcfg: &ModelConfig, sample: &Sample) -> Result<sgnet_geom::Pyramid, TrainError> {
    let (mut pyr, _) = build_pyramid(&sample.ref_points, &sample.src_points, &mcfg.pyramid())
        .map_err(|source| TrainError::Pyramid { pair: sample.name.clone(), source })?;
    let top = pyr.lengths[mcfg.backbone.num_stages - 1];
    let nodes = top[0].max(top[1]);
    if nodes > MAX_TRAIN_SUPERPOINTS {
        return Err(TrainError::Scale {
            pair: sample.name.clone(),
            nodes,
            max: MAX_TRAIN_SUPERPOINTS,
            voxel: mcfg.backbone.init_voxel_size,
        });
    }
    // inputs other than ones (FPFH, shape) here in the data thread, not in the model's step
    pyr.inputs = sgnet_model::inputs::host_inputs(mcfg, &pyr).map(|v| (mcfg.backbone.input_dim, v));
    // and SGNet's salient superpoints (ISS), pure geometry as well
    pyr.salient = sgnet_model::sgn::salient_nodes(mcfg, &pyr).map(|pair| (mcfg.sgn.iss.clone(), pair));
    Ok(pyr)
}

/// The two losses of a training forward (SPEC §8): circle loss on the superpoint features
/// against the GT node correspondences, point-matching loss on the Sinkhorn output (0 without
/// patch pairs).
pub fn training_losses(
    out: &sgnet_model::geotr::GeoOutput,
    mcfg: &ModelConfig,
    transform: &Rigid,
    circle: &CircleLossConfig,
    device: &Device,
) -> (Tensor<1>, Tensor<1>) {
    let gt = out.gt_corr.as_ref().expect("training forward returns GT correspondences");
    let c = coarse_matching_loss(
        out.transformer.ref_feats_norm.clone(),
        out.transformer.src_feats_norm.clone(),
        &gt.ref_indices,
        &gt.src_indices,
        &gt.overlaps,
        circle,
    );
    let [b, _, _] = out.matching_scores.dims();
    let radius = mcfg.matching.ground_truth_matching_radius as f32;
    let f = if let (true, Some(fine)) = (b > 0, &out.fine_inputs) {
        crate::losses::fine_matching_loss_host(fine, &out.ref_knn_points, &out.src_knn_points, transform, radius)
    } else if b > 0 {
        fine_matching_loss(
            out.matching_scores.clone(),
            &out.ref_knn_points,
            &out.src_knn_points,
            &out.ref_knn_masks,
            &out.src_knn_masks,
            transform,
            mcfg.matching.ground_truth_matching_radius as f32,
        )
    } else {
        Tensor::zeros([1], device)
    };
    (c, f)
}

/// Forward (training form), losses and backward of one pair: its gradients, coarse and fine loss
/// and PIR.
#[allow(clippy::too_many_arguments)]
pub fn pair_gradients(
    model: &GeoTransformer,
    mcfg: &ModelConfig,
    sample: &Sample,
    pyr: &sgnet_geom::Pyramid,
    seed: u64,
    circle: &CircleLossConfig,
    device: &Device,
) -> (GradientsParams, f64, f64, f64) {
    let out = model.forward_train(mcfg, pyr, &sample.transform, seed, device);
    let (c, f) = training_losses(&out, mcfg, &sample.transform, circle, device);
    let (cv, fv) = (to_vec(c.clone())[0] as f64, to_vec(f.clone())[0] as f64);
    let pir = patch_inlier_ratio(&out);
    let loss = c + f;
    (model.gradients(loss, &out), cv, fv, pir)
}

/// The mean of the replicas' gradients, parameter by parameter (a parameter one replica has no
/// gradient for counts as zero there, as in a summed loss).
pub fn average_gradients(model: &GeoTransformer, mut grads: Vec<GradientsParams>) -> GradientsParams {
    use burn::module::{ModuleVisitor, Param};
    if grads.len() == 1 {
        return grads.pop().unwrap_or_default();
    }
    struct Mean<'a> {
        grads: &'a mut [GradientsParams],
        out: GradientsParams,
    }
    impl ModuleVisitor for Mean<'_> {
        fn visit_float<const D: usize>(&mut self, param: &Param<Tensor<D>>) {
            let n = self.grads.len() as f32;
            let parts: Vec<Tensor<D>> = self.grads.iter_mut().filter_map(|g| g.remove::<D>(param.id)).collect();
            if let Some(sum) = parts.into_iter().reduce(|a, b| a + b) {
                self.out.register(param.id, sum / n);
            }
        }
    }
    let mut v = Mean { grads: &mut grads, out: GradientsParams::new() };
    model.visit(&mut v);
    v.out
}

/// Forward (training form), losses, backward, one Adam step.
#[allow(clippy::too_many_arguments)]
pub fn train_step(
    model: GeoTransformer,
    optim: &mut ModuleOptimizer,
    mcfg: &ModelConfig,
    sample: &Sample,
    pyr: &sgnet_geom::Pyramid,
    lr: f64,
    seed: u64,
    circle: &CircleLossConfig,
    device: &Device,
) -> (GeoTransformer, f64, f64, f64) {
    let (grads, c, f, pir) = pair_gradients(&model, mcfg, sample, pyr, seed, circle, device);
    (optim.step(lr, model, grads).flush_subnormals(), c, f, pir)
}

/// Share of the predicted node correspondences that are GT-overlapping node pairs.
pub fn patch_inlier_ratio(out: &sgnet_model::geotr::GeoOutput) -> f64 {
    let Some(gt) = out.gt_corr.as_ref() else { return 0.0 };
    let set: std::collections::HashSet<(u32, u32)> =
        gt.ref_indices.iter().copied().zip(gt.src_indices.iter().copied()).collect();
    let nc = &out.node_corr;
    let hits = nc.ref_indices.iter().zip(&nc.src_indices).filter(|(r, s)| set.contains(&(**r, **s))).count();
    hits as f64 / nc.ref_indices.len().max(1) as f64
}

/// Trains for `cfg.max_iters` steps over `data` (cycling epochs), resuming from `out` when it
/// holds a previous run. Returns the log of this call's steps.
/// The result of one validation pass (registration recall over the validation pairs).
#[derive(Debug, Clone, serde::Serialize)]
pub struct Validation {
    /// RR over the parts that decide the best checkpoint (all pairs unless the caller names them).
    pub registration_recall: f64,
    pub pairs: usize,
    pub rre_deg: f64,
    pub rte_m: f64,
    /// Per part of the validation set (e.g. real self-pairs, pseudo pairs, generated rooms).
    pub parts: Vec<ValidationPart>,
}

/// One part of a validation set.
#[derive(Debug, Clone, serde::Serialize)]
pub struct ValidationPart {
    pub name: String,
    pub registration_recall: f64,
    pub pairs: usize,
    /// Whether this part's pairs count for `best.bpk`.
    pub decides_best: bool,
}

/// What a caller plugs into the loop: a step observer (progress bar) and a validation pass run on
/// each epoch's saved weights (the inference pipeline lives downstream of training).
#[derive(Default)]
pub struct TrainHooks<'a> {
    pub on_step: Option<StepHook<'a>>,
    pub validate: Option<ValidateHook<'a>>,
}

pub type StepHook<'a> = Box<dyn FnMut(&StepLog) + 'a>;
/// Weights file → validation result.
pub type ValidateHook<'a> = Box<dyn Fn(&Path) -> Result<Validation, String> + 'a>;

/// A pair made ready for the model by a worker.
/// A training pair as the loop consumes it: point-limited, augmented, collated, with the seed of
/// its GT patch sampling; all drawn from (seed, step).
pub struct Prepared {
    pub iter: usize,
    pub sample: Sample,
    pub seed: u64,
    pub pyramid: Result<sgnet_geom::Pyramid, TrainError>,
}

/// The pair of step `iter`, exactly as the loop's data workers prepare it.
pub fn prepare<D: PairSource + ?Sized>(
    data: &D,
    mcfg: &ModelConfig,
    cfg: &TrainConfig,
    iter: usize,
) -> Result<Prepared, TrainError> {
    let mut rng = step_rng(cfg.seed, iter);
    let mut sample = data.get(data.item_of_step(iter))?;
    limit_points(&mut sample.ref_points, &mut rng);
    limit_points(&mut sample.src_points, &mut rng);
    let sample = augment(&sample, &mut rng, cfg.augment);
    let seed = rng.next_u64();
    let pyramid = collate(mcfg, &sample);
    Ok(Prepared { iter, sample, seed, pyramid })
}

/// Trains without hooks (tests, scripts).
pub fn train<D: PairSource + ?Sized>(
    mcfg: &ModelConfig,
    data: &D,
    out: &Path,
    cfg: &TrainConfig,
    resume: bool,
    init: Option<&Path>,
) -> Result<Vec<StepLog>, TrainError> {
    train_with(mcfg, data, out, cfg, resume, init, &Replicas::threads(&Device::flex(), 1), &mut TrainHooks::default())
}

/// The loop. Checkpoints (model, optimizer, state) are written atomically at every epoch end and
/// at the last step; `best.bpk` keeps the weights of the best validation RR. Each optimizer step
/// takes `pairs_per_step` pairs, at least one per replica (one: GeoTransformer's batch of one); the model and optimizer live
/// on the replicas' main device.
#[allow(clippy::too_many_arguments)]
pub fn train_with<D: PairSource + ?Sized>(
    mcfg: &ModelConfig,
    data: &D,
    out: &Path,
    cfg: &TrainConfig,
    resume: bool,
    init: Option<&Path>,
    replicas: &Replicas,
    hooks: &mut TrainHooks,
) -> Result<Vec<StepLog>, TrainError> {
    let run = RunDir(out.to_path_buf());
    std::fs::create_dir_all(out).map_err(|e| TrainError::Checkpoint { path: out.to_path_buf(), msg: e.to_string() })?;
    if data.is_empty() {
        return Err(TrainError::NoData(out.to_path_buf()));
    }
    let device = replicas.main().clone();
    device.seed(cfg.seed);
    let ck = |msg: String| TrainError::Checkpoint { path: out.to_path_buf(), msg };
    let mut best: Option<f64> = None;
    let mut w0 = None;
    let (mut model, mut optim, start) = if resume && run.state().exists() {
        let st: serde_json::Value = serde_json::from_slice(&std::fs::read(run.state()).map_err(|e| ck(e.to_string()))?)
            .map_err(|e| ck(e.to_string()))?;
        check_decay_mode(&st, cfg).map_err(ck)?;
        let model = GeoTransformer::load(mcfg, &run.model(), &device)?;
        let optim = adam(cfg).load(run.optim()).map_err(|e| ck(format!("optimizer state: {e}")))?;
        best = st["best_val_rr"].as_f64();
        w0 = serde_json::from_value(st["w0_norms"].clone()).ok();
        (model, optim, st["iter"].as_u64().unwrap_or(0) as usize)
    } else {
        let model = match init {
            Some(p) => match GeoTransformer::load(mcfg, p, &device) {
                Ok(m) => m,
                // new inputs (shape, fpfh) from weights trained on ones: the first KPConv spread
                // over the new channels, the model starting as the old one
                Err(e) if mcfg.backbone.input_features != sgnet_model::config::InputFeatures::Ones => {
                    let m = GeoTransformer::adapt_inputs_from_ones(mcfg, p, &device).map_err(|w| {
                        TrainError::Checkpoint {
                            path: p.to_path_buf(),
                            msg: format!(
                                "not a {} checkpoint ({e}), nor weights trained on ones inputs ({w})",
                                mcfg.name
                            ),
                        }
                    })?;
                    eprintln!(
                        "{}: weights trained on ones; the first KPConv adapted to {} inputs",
                        p.display(),
                        mcfg.backbone.input_features.name()
                    );
                    m
                }
                // an SGN run from a GEO checkpoint: warm start (SPEC A20); the strict error if not
                Err(e) if mcfg.sgn.use_aug || mcfg.sgn.use_hse || mcfg.sgn.use_hotr => {
                    let m =
                        GeoTransformer::warm_start_from_geo(mcfg, p, &device).map_err(|w| TrainError::Checkpoint {
                            path: p.to_path_buf(),
                            msg: format!(
                                "not a {} checkpoint ({e}), nor GEO-mode weights to warm-start from ({w})",
                                mcfg.name
                            ),
                        })?;
                    eprintln!("{}: GEO-mode weights; SGN modules warm-started (SPEC A20)", p.display());
                    m
                }
                Err(e) => return Err(e.into()),
            },
            None => GeoTransformer::new(mcfg, &device),
        };
        let mut model = model;
        if cfg.reinit.contains(&Reinit::HotrGeometry) {
            if !model.reinit_hotr_geometry(mcfg, &device) {
                return Err(ck(format!("{} has no HOTR whose geometry could be re-initialised", mcfg.name)));
            }
            eprintln!("HOTR's triangle geometry re-initialised");
        }
        if cfg.reinit.contains(&Reinit::Dead) {
            let (m, names) = sgnet_model::nn::reinit_zero_parameters(model, &GeoTransformer::new(mcfg, &device));
            model = m;
            eprintln!(
                "{} all-zero tensor(s) re-initialised{}{}",
                names.len(),
                if names.is_empty() { "" } else { ": " },
                names.join(", ")
            );
        }
        (model, adam(cfg), 0)
    };
    if start > 0 {
        // steps logged after the checkpoint were lost with the stop and are redone now
        for path in [run.log(), run.0.join("val.jsonl")] {
            drop_entries_after(&path, start)?;
        }
    }
    // ‖w₀‖ per group: the weights this run started from (kept in state.json across resumes)
    let w0 = w0.unwrap_or_else(|| Health::norms(&model));
    let mut health = Health::new(cfg.decay_mode, cfg.weight_decay, w0.clone());
    let mut log = Vec::new();
    let mut logf =
        std::fs::OpenOptions::new().create(true).append(true).open(run.log()).map_err(|e| ck(e.to_string()))?;
    let target = cfg.max_iters;
    let workers = cfg.workers.max(1);
    let mut skipped = 0usize;
    std::thread::scope(|scope| -> Result<(), TrainError> {
        // worker w prepares steps start + w, start + w + W, …; the loop takes them in step order
        let mut queues = Vec::with_capacity(workers);
        for w in 0..workers {
            let (tx, rx) = std::sync::mpsc::sync_channel::<Result<Prepared, TrainError>>(1);
            scope.spawn(move || {
                let mut it = start + w;
                while it < target {
                    if tx.send(prepare(data, mcfg, cfg, it)).is_err() {
                        break;
                    }
                    it += workers;
                }
            });
            queues.push(rx);
        }
        let mut last = Instant::now();
        let mut iter0 = start;
        while iter0 < target {
            // the pairs of this optimizer step: one per replica, in step order
            let batch = cfg.pairs_per_step.max(replicas.len()).min(target - iter0);
            let mut prepared = Vec::with_capacity(batch);
            for it in iter0..iter0 + batch {
                let p = queues[(it - start) % workers].recv().map_err(|_| ck("a data worker stopped".into()))??;
                debug_assert_eq!(p.iter, it);
                prepared.push(p);
            }
            let epoch = iter0 / data.len();
            let lr = cfg.lr * cfg.lr_decay.powi((epoch / cfg.decay_every_epochs.max(1)) as i32);
            let t = Instant::now();
            let mut ready = Vec::new();
            for p in prepared {
                match p.pyramid {
                    Ok(pyr) => ready.push((p.iter, p.sample, p.seed, pyr)),
                    // a pair that does not fit is skipped (and the run fails when none of an epoch fits)
                    Err(e @ (TrainError::Scale { .. } | TrainError::Pyramid { .. })) => {
                        skipped += 1;
                        if skipped >= data.len() {
                            return Err(e);
                        }
                        eprintln!("skipping: {e}");
                    }
                    Err(e) => return Err(e),
                }
            }
            if !ready.is_empty() {
                skipped = 0;
                let pairs: Vec<_> = ready.iter().map(|(_, sample, seed, pyr)| (sample, pyr, *seed)).collect();
                let (grads, losses) = replicas.gradients(&model, mcfg, &pairs, &cfg.circle);
                health.observe(&model, &grads);
                model = optim.step(lr, model, grads).flush_subnormals();
                let (step_s, wall) = (t.elapsed().as_secs_f64(), last.elapsed().as_secs_f64());
                last = Instant::now();
                for ((it, sample, _, _), (c, f, pir)) in ready.iter().zip(losses) {
                    let entry = StepLog {
                        iter: it + 1,
                        epoch,
                        pair: sample.name.clone(),
                        loss: c + f,
                        c_loss: c,
                        f_loss: f,
                        pir,
                        lr,
                        step_s,
                        it_per_s: ready.len() as f64 / wall,
                    };
                    writeln!(logf, "{}", serde_json::to_string(&entry).unwrap_or_default())
                        .map_err(|e| ck(e.to_string()))?;
                    if let Some(f) = hooks.on_step.as_mut() {
                        f(&entry);
                    }
                    log.push(entry);
                }
            }
            let end = iter0 + batch;
            iter0 = end;
            let iter = end;
            // an epoch boundary inside this step's pairs, or the last step
            if (end - batch + 1..=end).any(|it| it % data.len() == 0) || iter == target {
                if health.steps() > 0 {
                    let rows = health.report(&model);
                    let line = serde_json::json!({
                        "iter": iter, "epoch": epoch, "decay": cfg.decay_mode.name(),
                        "weight_decay": cfg.weight_decay, "health": rows,
                    });
                    writeln!(logf, "{line}").map_err(|e| ck(e.to_string()))?;
                    if let Some(w) = crate::health::starvation_warning(epoch, &rows, cfg.decay_mode) {
                        eprintln!("{w}");
                    }
                }
                let ends = EpochEnd { run: &run, mcfg, cfg, iter, epoch, w0: &w0 };
                ends.checkpoint(&model, &optim, hooks.validate.as_ref(), &mut best)?;
            }
        }
        Ok(())
    })?;
    Ok(log)
}
