//! The training loop (SPEC §13): Adam (ε 1e-8, coupled L2 weight decay 1e-6), lr 1e-4 × 0.95 per
//! epoch (KITTI: every 4), one pair per step, augmentation as GeoTransformer (SPEC §1.1), JSONL log,
//! burnpack checkpoints of model and optimizer each epoch.

use crate::losses::{coarse_matching_loss, fine_matching_loss, CircleLossConfig};
use burn::optim::decay::WeightDecayConfig;
use burn::optim::{AdamConfig, GradientsParams, ModuleOptimizer};
use burn::prelude::*;
use nalgebra::{Matrix3, Rotation3, Vector3};
use sgnet_geom::{build_pyramid, Rigid};
use sgnet_model::config::ModelConfig;
use sgnet_model::geotr::GeoTransformer;
use sgnet_model::nn::to_vec;
use std::io::Write;
use std::path::{Path, PathBuf};
use std::time::Instant;

/// One training pair: ref (target), src, and T mapping src into ref.
#[derive(Debug, Clone)]
pub struct Sample {
    pub name: String,
    pub ref_points: Vec<[f32; 3]>,
    pub src_points: Vec<[f32; 3]>,
    pub transform: Rigid,
}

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
}

/// Above this many superpoints per cloud the N²·d embedding and its gradient do not fit in memory.
pub const MAX_TRAIN_SUPERPOINTS: usize = 2000;

/// Reads a pairs folder (the layout of shared/data/pairs).
pub fn load_pair(dir: &Path) -> Result<Sample, TrainError> {
    let pick = |names: &[&str]| names.iter().map(|n| dir.join(n)).find(|p| p.exists());
    let (Some(r), Some(s), Some(g)) =
        (pick(&["ref.npy", "tgt_xyz.ply"]), pick(&["src.npy", "src_xyz.ply"]), pick(&["gt.txt"]))
    else {
        return Err(TrainError::NotAPair(dir.to_path_buf()));
    };
    Ok(Sample {
        name: dir.file_name().map(|n| n.to_string_lossy().into_owned()).unwrap_or_default(),
        ref_points: sgnet_io::read_point_cloud(r)?.points,
        src_points: sgnet_io::read_point_cloud(s)?.points,
        transform: Rigid::from_rows(&sgnet_io::read_transform(g)?),
    })
}

/// Every pairs folder at or below `root`, sorted.
pub fn find_pairs(root: &Path) -> Result<Vec<Sample>, TrainError> {
    let mut dirs = Vec::new();
    let mut stack = vec![root.to_path_buf()];
    while let Some(d) = stack.pop() {
        if d.join("gt.txt").exists() {
            dirs.push(d);
            continue;
        }
        if let Ok(rd) = std::fs::read_dir(&d) {
            for e in rd.flatten() {
                if e.path().is_dir() {
                    stack.push(e.path());
                }
            }
        }
    }
    dirs.sort();
    if dirs.is_empty() {
        return Err(TrainError::NoData(root.to_path_buf()));
    }
    dirs.iter().map(|d| load_pair(d)).collect()
}

/// splitmix64: the run's only source of randomness (seeded, so a run is reproducible).
#[derive(Debug, Clone, Copy, serde::Serialize, serde::Deserialize)]
pub struct Rng(pub u64);

impl Rng {
    pub fn next_u64(&mut self) -> u64 {
        self.0 = self.0.wrapping_add(0x9E3779B97F4A7C15);
        let mut z = self.0;
        z = (z ^ (z >> 30)).wrapping_mul(0xBF58476D1CE4E5B9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94D049BB133111EB);
        z ^ (z >> 31)
    }
    /// Uniform in [0, 1).
    pub fn uniform(&mut self) -> f64 {
        (self.next_u64() >> 11) as f64 / (1u64 << 53) as f64
    }
}

/// SPEC §1.1 augmentation: Euler rotation A = Rx(c)·Ry(b)·Rz(a) with angles in [0, 2π), applied to
/// ref or src with probability ½ each (pose updated), then uniform noise ±noise/2 per coordinate.
pub fn augment(s: &Sample, rng: &mut Rng, noise: f64) -> Sample {
    let tau = std::f64::consts::TAU;
    let (a, b, c) = (rng.uniform() * tau, rng.uniform() * tau, rng.uniform() * tau);
    let r =
        |axis: Vector3<f64>, ang: f64| *Rotation3::from_axis_angle(&nalgebra::Unit::new_normalize(axis), ang).matrix();
    let rot: Matrix3<f64> = r(Vector3::x(), c) * r(Vector3::y(), b) * r(Vector3::z(), a);
    let rot_t = Rigid::new(rot, Vector3::zeros());
    let mut out = s.clone();
    if rng.uniform() > 0.5 {
        out.ref_points = rot_t.apply_all(&s.ref_points);
        out.transform = Rigid::new(rot * s.transform.rotation, rot * s.transform.translation);
    } else {
        out.src_points = rot_t.apply_all(&s.src_points);
        out.transform = Rigid::new(s.transform.rotation * rot.transpose(), s.transform.translation);
    }
    let mut jitter = |pts: &mut Vec<[f32; 3]>| {
        for p in pts.iter_mut() {
            for v in p.iter_mut() {
                *v += ((rng.uniform() - 0.5) * noise) as f32;
            }
        }
    };
    jitter(&mut out.ref_points);
    jitter(&mut out.src_points);
    out
}

#[derive(Debug, Clone, PartialEq)]
pub struct TrainConfig {
    pub lr: f64,
    pub lr_decay: f64,
    pub decay_every_epochs: usize,
    pub weight_decay: f64,
    pub augment: bool,
    pub noise: f64,
    pub seed: u64,
    pub max_iters: usize,
    pub circle: CircleLossConfig,
}

impl Default for TrainConfig {
    fn default() -> Self {
        TrainConfig {
            lr: 1e-4,
            lr_decay: 0.95,
            decay_every_epochs: 1,
            weight_decay: 1e-6,
            augment: true,
            noise: 0.005,
            seed: 7351,
            max_iters: usize::MAX,
            circle: CircleLossConfig::default(),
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
    pub lr: f64,
    pub it_per_s: f64,
}

pub fn adam(cfg: &TrainConfig) -> ModuleOptimizer {
    AdamConfig::new().with_epsilon(1e-8).with_weight_decay(Some(WeightDecayConfig::new(cfg.weight_decay as f32))).init()
}

/// The collated batch of a training pair, or why the pair does not fit the configuration.
pub fn collate(mcfg: &ModelConfig, sample: &Sample) -> Result<sgnet_geom::Pyramid, TrainError> {
    let (pyr, _) = build_pyramid(&sample.ref_points, &sample.src_points, &mcfg.pyramid())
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
    Ok(pyr)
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
) -> (GeoTransformer, f64, f64) {
    let out = model.forward_train(mcfg, pyr, &sample.transform, seed, device);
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
    let f = if b > 0 {
        fine_matching_loss(
            out.matching_scores.clone(),
            &out.ref_knn_points,
            &out.src_knn_points,
            &out.ref_knn_masks,
            &out.src_knn_masks,
            &sample.transform,
            mcfg.matching.ground_truth_matching_radius as f32,
        )
    } else {
        Tensor::zeros([1], device)
    };
    let (cv, fv) = (to_vec(c.clone())[0] as f64, to_vec(f.clone())[0] as f64);
    let loss = c + f;
    let grads = GradientsParams::from_grads(loss.backward(), &model);
    (optim.step(lr, model, grads), cv, fv)
}

/// Training pairs, read when needed (a benchmark's 20,642 pairs do not fit in memory).
pub trait PairSource {
    fn len(&self) -> usize;
    fn get(&self, i: usize) -> Result<Sample, TrainError>;
    fn is_empty(&self) -> bool {
        self.len() == 0
    }
}

impl PairSource for [Sample] {
    fn len(&self) -> usize {
        <[Sample]>::len(self)
    }
    fn get(&self, i: usize) -> Result<Sample, TrainError> {
        Ok(self[i].clone())
    }
}

impl PairSource for Vec<Sample> {
    fn len(&self) -> usize {
        self.as_slice().len()
    }
    fn get(&self, i: usize) -> Result<Sample, TrainError> {
        Ok(self[i].clone())
    }
}

impl PairSource for crate::datasets::Dataset {
    fn len(&self) -> usize {
        self.pairs.len()
    }
    fn get(&self, i: usize) -> Result<Sample, TrainError> {
        self.load(i)
    }
}

/// GeoTransformer's training point limit: a random subset of 30,000 points per cloud.
pub const POINT_LIMIT: usize = 30000;

fn limit_points(points: &mut Vec<[f32; 3]>, rng: &mut Rng) {
    if points.len() <= POINT_LIMIT {
        return;
    }
    for i in 0..POINT_LIMIT {
        let j = i + (rng.next_u64() % (points.len() - i) as u64) as usize;
        points.swap(i, j);
    }
    points.truncate(POINT_LIMIT);
}

/// Where a run keeps its state.
pub struct RunDir(pub PathBuf);

impl RunDir {
    pub fn model(&self) -> PathBuf {
        self.0.join("model.bpk")
    }
    pub fn optim(&self) -> PathBuf {
        self.0.join("optim.bpk")
    }
    pub fn state(&self) -> PathBuf {
        self.0.join("state.json")
    }
    pub fn log(&self) -> PathBuf {
        self.0.join("log.jsonl")
    }
}

/// Trains for `cfg.max_iters` steps over `data` (cycling epochs), resuming from `out` when it
/// holds a previous run. Returns the log of this call's steps.
pub fn train<D: PairSource + ?Sized>(
    mcfg: &ModelConfig,
    data: &D,
    out: &Path,
    cfg: &TrainConfig,
    resume: bool,
    init: Option<&Path>,
) -> Result<Vec<StepLog>, TrainError> {
    let run = RunDir(out.to_path_buf());
    std::fs::create_dir_all(out).map_err(|e| TrainError::Checkpoint { path: out.to_path_buf(), msg: e.to_string() })?;
    let device = Device::flex().autodiff();
    device.seed(cfg.seed);
    let ck = |msg: String| TrainError::Checkpoint { path: out.to_path_buf(), msg };
    let (mut model, mut optim, mut iter, mut rng) = if resume && run.state().exists() {
        let st: serde_json::Value = serde_json::from_slice(&std::fs::read(run.state()).map_err(|e| ck(e.to_string()))?)
            .map_err(|e| ck(e.to_string()))?;
        let model = GeoTransformer::load(mcfg, &run.model(), &device)?;
        let optim = adam(cfg).load(run.optim()).map_err(|e| ck(format!("optimizer state: {e}")))?;
        (model, optim, st["iter"].as_u64().unwrap_or(0) as usize, Rng(st["rng"].as_u64().unwrap_or(cfg.seed)))
    } else {
        let model = match init {
            Some(p) => GeoTransformer::load(mcfg, p, &device)?,
            None => GeoTransformer::new(mcfg, &device),
        };
        (model, adam(cfg), 0, Rng(cfg.seed))
    };
    let mut log = Vec::new();
    let mut logf =
        std::fs::OpenOptions::new().create(true).append(true).open(run.log()).map_err(|e| ck(e.to_string()))?;
    let target = cfg.max_iters;
    let mut skipped = 0usize;
    while iter < target {
        let epoch = iter / data.len();
        let lr = cfg.lr * cfg.lr_decay.powi((epoch / cfg.decay_every_epochs.max(1)) as i32);
        let mut sample = data.get(iter % data.len())?;
        limit_points(&mut sample.ref_points, &mut rng);
        limit_points(&mut sample.src_points, &mut rng);
        let sample = if cfg.augment { augment(&sample, &mut rng, cfg.noise) } else { sample };
        let seed = rng.next_u64();
        let t = Instant::now();
        let pyr = match collate(mcfg, &sample) {
            Ok(p) => {
                skipped = 0;
                p
            }
            // a pair that does not fit is skipped (and the run fails when none fits)
            Err(e @ (TrainError::Scale { .. } | TrainError::Pyramid { .. })) => {
                skipped += 1;
                iter += 1;
                if skipped >= data.len() {
                    return Err(e);
                }
                eprintln!("skipping: {e}");
                continue;
            }
            Err(e) => return Err(e),
        };
        let (m, c, f) = train_step(model, &mut optim, mcfg, &sample, &pyr, lr, seed, &cfg.circle, &device);
        model = m;
        iter += 1;
        let entry = StepLog {
            iter,
            epoch,
            pair: sample.name.clone(),
            loss: c + f,
            c_loss: c,
            f_loss: f,
            lr,
            it_per_s: 1.0 / t.elapsed().as_secs_f64(),
        };
        writeln!(logf, "{}", serde_json::to_string(&entry).unwrap_or_default()).map_err(|e| ck(e.to_string()))?;
        eprintln!(
            "iter {iter}/{target} epoch {epoch} loss {:.4} (coarse {:.4}, fine {:.4}) lr {lr:.2e} {:.2} it/s",
            entry.loss, entry.c_loss, entry.f_loss, entry.it_per_s
        );
        log.push(entry);
        let epoch_end = iter % data.len() == 0;
        if epoch_end || iter == target {
            model.save(mcfg, &run.model())?;
            optim.save(run.optim()).map_err(|e| ck(format!("optimizer state: {e}")))?;
            let st = serde_json::json!({ "iter": iter, "rng": rng.0 });
            sgnet_io::write_atomic(&run.state(), st.to_string().as_bytes())?;
        }
    }
    Ok(log)
}
