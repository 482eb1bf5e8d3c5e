//! `sgnet train` (SPEC §13): benchmark roots, pairs folders, on-the-fly synthetic pairs or
//! self-pairs; progress bar; validation RR each epoch with the best checkpoint.

use crate::CliError;
use sgnet::evaluate::{evaluate_pairs, pair_dirs, summarize, EvalOptions};
use sgnet_model::config::ModelConfig;
use sgnet_train::synth::{Mixed, SceneKind, SelfPairs, SynthSource};
use sgnet_train::trainer::{Augment, PairSource, Reinit, TrainConfig, TrainHooks, Validation, ValidationPart};
use std::path::PathBuf;

#[derive(clap::Args)]
pub struct TrainArgs {
    #[arg(long, default_value = "small")]
    pub config: String,
    /// A benchmark root (metadata/train.pkl: 3DMatch or KITTI), or pairs folders / trees of them.
    #[arg(long, num_args = 1..)]
    pub data: Vec<PathBuf>,
    /// Draw a new synthetic pair every step: indoor or outdoor (with --data or --self-pairs the
    /// steps alternate between the sources).
    #[arg(long, value_parser = ["indoor", "outdoor"])]
    pub synth: Option<String>,
    /// Steps per epoch of --synth / --self-pairs (the schedule and checkpoint period).
    #[arg(long, default_value_t = 200)]
    pub epoch_len: usize,
    /// Overlap range of --synth pairs (fraction of source points within 5 cm / 30 cm at GT).
    #[arg(long, value_delimiter = ',', default_values_t = [0.1, 0.9])]
    pub overlap: Vec<f64>,
    /// Self-pairs: two overlapping crops of each scan, randomly moved. Scans: cloud files,
    /// folders of them, or pairs folders (both clouds of each pair). With --synth and/or --data
    /// (e.g. `sgnet pseudo-pairs` folders), the steps alternate between the sources.
    #[arg(long, num_args = 1..)]
    pub self_pairs: Vec<PathBuf>,
    /// With several sources, the steps each takes per round, in the order --synth, --self-pairs,
    /// --data of those given (e.g. `--mix 3,1`: three self-pair steps, then one --data step).
    /// Default: one each, in turn.
    #[arg(long, value_delimiter = ',')]
    pub mix: Vec<usize>,
    /// Voxelize each --data pair at the config's input voxel and cut it down to the self-pairs'
    /// 600 superpoints per cloud, a new cut every step (a ball around a random target point and
    /// the same ball in the source's frame), so whole dense scans such as `sgnet pseudo-pairs`
    /// folders cost a step what a self-pair does.
    #[arg(long)]
    pub crop_data: bool,
    /// Largest rotation (degrees) between the two crops of a self-pair (180: any orientation).
    #[arg(long, default_value_t = 180.0)]
    pub self_rotation: f64,
    /// Pairs folders for the validation RR after each epoch (best.bpk keeps the best). Each
    /// argument is a part of the validation set, named by its folder and reported on its own.
    #[arg(long, num_args = 1..)]
    pub val: Vec<PathBuf>,
    /// The parts (folder names of --val) whose pooled RR decides best.bpk, e.g. the real ones;
    /// default: every pair.
    #[arg(long, value_delimiter = ',')]
    pub val_best: Vec<String>,
    /// Run directory: model.bpk, optim.bpk, state.json, log.jsonl, val.jsonl, best.bpk.
    #[arg(long, default_value = "runs/train")]
    pub out: PathBuf,
    #[arg(long)]
    pub max_iters: Option<usize>,
    /// Continue the run in --out (model, optimizer, schedule; the data order follows the step).
    #[arg(long)]
    pub resume: bool,
    /// Start from these weights instead of a random initialisation.
    #[arg(long)]
    pub init: Option<PathBuf>,
    #[arg(long, default_value_t = 1e-4)]
    pub lr: f64,
    /// Learning-rate decay steps in epochs (GeoTransformer: 1 for 3DMatch, 4 for KITTI).
    #[arg(long, default_value_t = 1)]
    pub decay_every: usize,
    /// auto (outdoor for configs with v₀ ≥ 0.1 m), indoor (SPEC §1.1), outdoor (§1.2) or none.
    #[arg(long, default_value = "auto", value_parser = ["auto", "indoor", "outdoor", "none"])]
    pub augment: String,
    /// Largest augmentation rotation in degrees (180: any orientation, as GeoTransformer). Lower
    /// values are a curriculum: small models learn rotation-variant KPConv features far faster.
    #[arg(long, default_value_t = 180.0)]
    pub augment_rotation: f64,
    /// Same as --augment none.
    #[arg(long)]
    pub no_augment: bool,
    /// Clip each parameter's gradient to this norm (GeoTransformer: no clipping).
    #[arg(long)]
    pub grad_clip: Option<f32>,
    /// Weight decay λ (GeoTransformer: 1e-6, coupled). Coupled, through Adam's normalisation it
    /// pulls a parameter whose loss gradient is smaller still to zero at about the learning rate
    /// per step; log.jsonl's health lines and a warning name such groups every epoch.
    #[arg(long, default_value_t = 1e-6)]
    pub weight_decay: f64,
    /// coupled (L2 inside Adam, GeoTransformer's) or decoupled (AdamW, Loshchilov & Hutter 2019:
    /// the decay cannot starve a path whose loss gradient is small). auto: coupled for GEO
    /// configurations (the reference's optimizer), decoupled when an SGN module is on (HOTR's
    /// positional path gets ~1e-6 loss gradients, below coupled L2's pull).
    #[arg(long, default_value = "auto", value_parser = ["auto", "coupled", "decoupled"])]
    pub decay: String,
    /// End with success even when parameter tensors ended all zero (they are named either way).
    #[arg(long)]
    pub allow_dead: bool,
    /// Re-initialise tensors of --init's weights as a fresh model has them, keeping the rest:
    /// `hotr-geometry` (HOTR's angle embeddings W_k/b_k, L_self, L_cross, every HO layer's
    /// proj_p), `dead` (every tensor that is all zero). Restarts paths that starved to zero;
    /// ignored on --resume.
    #[arg(long, value_delimiter = ',', value_parser = ["hotr-geometry", "dead"])]
    pub reinit: Vec<String>,
    /// Data threads preparing pairs ahead of the model.
    #[arg(long, default_value_t = 2)]
    pub workers: usize,
    /// Data-parallel replicas: every optimizer step takes one pair per replica and averages their
    /// gradients. flex: threads on the CPU; wgpu/cuda: GPUs 0..N−1 (cuda with burn's collective
    /// all-reduce). The pairs per step grow with it.
    #[arg(long, default_value_t = 1)]
    pub replicas: usize,
    /// Pairs per optimizer step (default: one per replica). More than --replicas gives each
    /// replica several, longest first, so a step waits less for its largest pair.
    #[arg(long)]
    pub pairs_per_step: Option<usize>,
    #[arg(long, default_value = "flex")]
    pub backend: String,
    #[arg(long, default_value_t = 7351)]
    pub seed: u64,
}

pub fn run(a: TrainArgs) -> Result<(), CliError> {
    let cfg = ModelConfig::load(&a.config)?;
    if a.overlap.len() != 2 || !(0.0..=1.0).contains(&a.overlap[0]) || !(a.overlap[0]..=1.0).contains(&a.overlap[1]) {
        return Err(CliError::Usage(format!("--overlap {:?}: need MIN,MAX with 0 ≤ MIN ≤ MAX ≤ 1", a.overlap)));
    }
    let n_sources =
        usize::from(a.synth.is_some()) + usize::from(!a.self_pairs.is_empty()) + usize::from(!a.data.is_empty());
    if !a.mix.is_empty() && (a.mix.len() != n_sources || a.mix.contains(&0)) {
        return Err(CliError::Usage(format!(
            "--mix {:?}: give one weight of at least 1 per source ({n_sources} given: --synth, --self-pairs, --data in that order)",
            a.mix
        )));
    }
    let replicas = sgnet::device::replicas(&a.backend, a.replicas)?;
    let synth = a.synth.as_ref().map(|kind| {
        let kind = if kind == "outdoor" { SceneKind::Outdoor } else { SceneKind::Indoor };
        Box::new(SynthSource {
            kind,
            seed: a.seed,
            epoch_len: a.epoch_len.max(1),
            overlap: (a.overlap[0], a.overlap[1]),
        }) as Box<dyn PairSource>
    });
    let selfp = if a.self_pairs.is_empty() {
        None
    } else {
        let mut sp = SelfPairs::from_paths(&a.self_pairs, &cfg, a.seed)?;
        sp.epoch_len = a.epoch_len.max(1);
        sp.max_angle = a.self_rotation.clamp(0.0, 180.0).to_radians();
        let rescaled = sp.scales.iter().filter(|&&x| x != 1.0).count();
        eprintln!("self-pairs from {} scans ({rescaled} brought to the model's scale)", sp.scans.len());
        Some(Box::new(sp) as Box<dyn PairSource>)
    };
    let data: Option<Box<dyn PairSource>> = if a.data.is_empty() {
        None
    } else {
        let root = a.data.first().filter(|d| a.data.len() == 1 && d.join("metadata/train.pkl").exists());
        Some(match root {
            Some(r) => {
                let ds = sgnet_train::datasets::threedmatch(r, "train")
                    .or_else(|_| sgnet_train::datasets::kitti(r, "train"))?;
                eprintln!("{}", ds.summary("training set"));
                Box::new(ds)
            }
            None => {
                let mut folders = Vec::new();
                for d in &a.data {
                    folders.extend(sgnet_train::trainer::find_pairs(d)?);
                }
                Box::new(folders)
            }
        })
    };
    let data = match data {
        Some(d) if a.crop_data => Some(Box::new(sgnet_train::data::Cropped {
            inner: d,
            voxel: cfg.backbone.init_voxel_size as f32,
            superpoint_voxel: cfg.superpoint_voxel() as f32,
            max_superpoints: sgnet_train::self_pairs::MAX_VIEW_SUPERPOINTS,
            seed: a.seed,
        }) as Box<dyn PairSource>),
        d => d,
    };
    let mut sources: Vec<Box<dyn PairSource>> = [synth, selfp, data].into_iter().flatten().collect();
    let source: Box<dyn PairSource> = match sources.len() {
        0 => {
            return Err(CliError::Usage(
                "give --data (pairs folders or a benchmark root), --synth or --self-pairs".into(),
            ))
        }
        1 => sources.remove(0),
        _ => Box::new(Mixed { sources, weights: a.mix.clone(), epoch_len: a.epoch_len.max(1) }),
    };
    if source.is_empty() {
        return Err(CliError::Usage("no training pairs on disk".into()));
    }
    let augment = match (a.no_augment, a.augment.as_str()) {
        (true, _) | (_, "none") => Augment::None,
        (_, "indoor") => Augment::indoor(),
        (_, "outdoor") => Augment::outdoor(),
        _ => Augment::for_config(&cfg),
    }
    .with_rotation(a.augment_rotation.clamp(0.0, 180.0).to_radians());
    let tcfg = TrainConfig {
        lr: a.lr,
        decay_every_epochs: a.decay_every,
        augment,
        seed: a.seed,
        max_iters: a.max_iters.unwrap_or(source.len()),
        grad_clip: a.grad_clip,
        weight_decay: a.weight_decay,
        decay_mode: decay_mode(&a.decay, &cfg),
        workers: a.workers,
        pairs_per_step: a.pairs_per_step.unwrap_or(0),
        reinit: a.reinit.iter().map(|r| if r == "dead" { Reinit::Dead } else { Reinit::HotrGeometry }).collect(),
        ..Default::default()
    };
    eprintln!(
        "training {} on {} pairs per epoch for {} iterations ({augment:?}), {} replica(s) on {} ({:?}) → {}",
        cfg.name,
        source.len(),
        tcfg.max_iters,
        replicas.len(),
        a.backend,
        replicas.reduction(),
        a.out.display()
    );
    let bar = crate::progress::progress(tcfg.max_iters, "train");
    let mut hooks = TrainHooks {
        on_step: Some(Box::new(|l| {
            bar.set_position(l.iter as u64);
            bar.set_message(format!(
                "loss {:.3} (c {:.3} f {:.3}) PIR {:.2} lr {:.1e} {:.2} it/s",
                l.loss, l.c_loss, l.f_loss, l.pir, l.lr, l.it_per_s
            ));
            if bar.is_hidden() && l.iter % 10 == 0 {
                eprintln!(
                    "iter {} epoch {} loss {:.4} (coarse {:.4}, fine {:.4}) PIR {:.3} lr {:.2e} {:.2} it/s",
                    l.iter, l.epoch, l.loss, l.c_loss, l.f_loss, l.pir, l.lr, l.it_per_s
                );
            }
        })),
        validate: None,
    };
    let parts = validation_parts(&a.val, &a.val_best)?;
    let val_dirs: Vec<PathBuf> = parts.iter().flat_map(|p| p.dirs.iter().cloned()).collect();
    if !val_dirs.is_empty() {
        let vcfg = cfg.clone();
        hooks.validate = Some(Box::new(move |weights: &std::path::Path| {
            let device = burn::prelude::Device::flex();
            let m = sgnet_model::geotr::GeoTransformer::load(&vcfg, weights, &device).map_err(|e| e.to_string())?;
            // the network alone: under `auto` the classical path would win the pairs it fails
            let opts = sgnet::Options { method: sgnet::Method::Sgnet, ..Default::default() };
            let reg = sgnet::Registrar::from_model(m, vcfg.clone(), device, opts).map_err(|e| e.to_string())?;
            let (res, _) =
                evaluate_pairs(Some(&reg), &val_dirs, &EvalOptions::default(), &mut ()).map_err(|e| e.to_string())?;
            // results come in val_dirs' order: part by part
            let mut at = 0;
            let mut deciding = Vec::new();
            let mut reports = Vec::new();
            for p in &parts {
                let mine = &res[at..at + p.dirs.len()];
                at += p.dirs.len();
                if p.decides_best {
                    deciding.extend_from_slice(mine);
                }
                let sm = summarize(mine);
                reports.push(ValidationPart {
                    name: p.name.clone(),
                    registration_recall: sm.registration_recall,
                    pairs: sm.pairs,
                    decides_best: p.decides_best,
                });
            }
            let sm = summarize(&deciding);
            let per_part: Vec<String> = reports
                .iter()
                .map(|r| format!("{} {:.1}% of {}", r.name, 100.0 * r.registration_recall, r.pairs))
                .collect();
            eprintln!(
                "validation (the network alone): RR {:.1}% over {} pairs deciding best.bpk; {}",
                100.0 * sm.registration_recall,
                sm.pairs,
                per_part.join(", ")
            );
            Ok(Validation {
                registration_recall: sm.registration_recall,
                pairs: sm.pairs,
                rre_deg: sm.rre_deg,
                rte_m: sm.rte_m,
                parts: reports,
            })
        }));
    }
    let log = sgnet_train::trainer::train_with(
        &cfg,
        source.as_ref(),
        &a.out,
        &tcfg,
        a.resume,
        a.init.as_deref(),
        &replicas,
        &mut hooks,
    )?;
    bar.finish_and_clear();
    if let Some(l) = log.last() {
        println!(
            "iter {} epoch {} loss {:.4} (coarse {:.4}, fine {:.4}) PIR {:.3} lr {:.2e} {:.2} it/s",
            l.iter, l.epoch, l.loss, l.c_loss, l.f_loss, l.pir, l.lr, l.it_per_s
        );
    }
    // the run itself is done and kept; weights that lost tensors for good are an error unless allowed
    let dead = sgnet_train::trainer::check_dead_parameters(&cfg, &a.out, a.allow_dead)?;
    if !dead.is_empty() {
        println!("{} parameter tensors are all zero (allowed by --allow-dead): {}", dead.len(), dead.join(", "));
    }
    Ok(())
}

/// `--decay`: auto keeps GeoTransformer's coupled L2 in GEO mode and decouples it when an SGN
/// module trains (`sgnet train` of sgnet-small: 24 steps from a fresh model shrank HOTR's
/// positional tensors by 1.8–2.8 % under coupled L2, 0.0 % decoupled).
fn decay_mode(arg: &str, cfg: &ModelConfig) -> sgnet_train::health::DecayMode {
    use sgnet_train::health::DecayMode;
    DecayMode::parse(arg).unwrap_or(if cfg.sgn.use_aug || cfg.sgn.use_hse || cfg.sgn.use_hotr {
        DecayMode::Decoupled
    } else {
        DecayMode::Coupled
    })
}

/// One `--val` argument: its pairs folders and whether they decide best.bpk.
struct ValPart {
    name: String,
    dirs: Vec<PathBuf>,
    decides_best: bool,
}

/// The parts of the validation set, in argument order; `best` names the deciding ones (empty: all).
fn validation_parts(val: &[PathBuf], best: &[String]) -> Result<Vec<ValPart>, CliError> {
    let mut parts = Vec::new();
    for v in val {
        let dirs = pair_dirs(std::slice::from_ref(v));
        if dirs.is_empty() {
            return Err(CliError::Usage(format!(
                "--val {}: no pairs folders (src/tgt clouds + gt.txt) there",
                v.display()
            )));
        }
        let name = v.file_name().map(|n| n.to_string_lossy().into_owned()).unwrap_or_else(|| v.display().to_string());
        if parts.iter().any(|p: &ValPart| p.name == name) {
            return Err(CliError::Usage(format!("--val: two parts named {name}: give each part its own folder name")));
        }
        let decides_best = best.is_empty() || best.contains(&name);
        parts.push(ValPart { name, dirs, decides_best });
    }
    if let Some(b) = best.iter().find(|b| !parts.iter().any(|p| &p.name == *b)) {
        let names: Vec<&str> = parts.iter().map(|p| p.name.as_str()).collect();
        return Err(CliError::Usage(format!("--val-best {b}: not a --val part (the parts: {})", names.join(", "))));
    }
    Ok(parts)
}
