//! `sgnet bench train`: one training iteration (SPEC §13: training forward with GT targets and
//! both losses, backward, Adam step) on the benchmark pair, median of the runs after a warm-up.
//! With `--against` a second configuration's step runs interleaved with it, repetition by
//! repetition (the order alternating), so that a cost ratio comes from one process on one machine
//! state: a VM's speed drifts by tens of per cent within an hour, more than the ratios measured.

use crate::bench::{bench_pair, device_memory_mb, median, peak_rss_mb};
use crate::CliError;
use burn::optim::ModuleOptimizer;
use sgnet_model::geotr::{GeoTransformer, StageTimes};
use sgnet_train::losses::CircleLossConfig;
use sgnet_train::replicas::Replicas;
use sgnet_train::trainer::{Sample, TrainConfig};
use std::time::Instant;

/// shared/ref/README.md: one PyTorch training iteration of the full 3DMatch config, 2 threads.
const REFERENCE_TRAIN_S: f64 = 10.26;

/// One configuration's model, optimiser and pair, stepped on demand.
struct StepBench {
    cfg: sgnet_model::config::ModelConfig,
    reps: Replicas,
    model: Option<GeoTransformer>,
    optim: ModuleOptimizer,
    sample: Sample,
    tcfg: TrainConfig,
    circle: CircleLossConfig,
    /// Per timed run: collate, forward + loss, backward, Adam, total (seconds).
    rows: Vec<[f64; 5]>,
    stage_times: Vec<StageTimes>,
    gpu: Option<f64>,
}

impl StepBench {
    fn new(config: &str, backend: &str, replicas: usize, sample: Sample) -> Result<Self, CliError> {
        let cfg = sgnet_model::config::ModelConfig::load(config)?;
        let reps = sgnet::device::replicas(backend, replicas)?;
        let device = reps.main().clone();
        device.seed(7351);
        let model = GeoTransformer::new(&cfg, &device);
        let tcfg = TrainConfig::default();
        let optim = sgnet_train::trainer::adam(&tcfg);
        Ok(StepBench {
            cfg,
            reps,
            model: Some(model),
            optim,
            sample,
            tcfg,
            circle: CircleLossConfig::default(),
            rows: Vec::new(),
            stage_times: Vec::new(),
            gpu: None,
        })
    }

    /// One optimizer step; `timed` keeps its times (false: the warm-up).
    fn step(&mut self, run: usize, timed: bool) -> Result<(), CliError> {
        let device = self.reps.main().clone();
        let mut model = self.model.take().expect("the model is put back after every step");
        let t0 = Instant::now();
        let pyr = sgnet_train::trainer::collate(&self.cfg, &self.sample)?;
        let t1 = Instant::now();
        let (t2, t3) = if self.reps.len() == 1 {
            let out = model.forward_train(&self.cfg, &pyr, &self.sample.transform, run as u64, &device);
            let (c, f) =
                sgnet_train::trainer::training_losses(&out, &self.cfg, &self.sample.transform, &self.circle, &device);
            if timed {
                self.stage_times.push(out.times.clone());
            }
            let loss = c + f;
            let _ = sgnet_model::nn::to_vec(loss.clone()); // forward done
            let t2 = Instant::now();
            let grads = model.gradients(loss, &out);
            let t3 = Instant::now();
            model = self.optim.step(self.tcfg.lr, model, grads);
            (t2, t3)
        } else {
            let n = self.reps.len();
            let pairs: Vec<_> = (0..n).map(|i| (&self.sample, &pyr, (run * n + i) as u64)).collect();
            let (grads, _) = self.reps.gradients(&model, &self.cfg, &pairs, &self.circle);
            let t3 = Instant::now();
            model = self.optim.step(self.tcfg.lr, model, grads);
            (t1, t3) // forward and backward of the replicas overlap: all of it counts as backward
        };
        let _ = sgnet_model::nn::to_vec(model.backbone.encoder1_1.kpconv.weights.val().slice(0..1)); // step done
        let t4 = Instant::now();
        self.model = Some(model);
        self.gpu = match (self.gpu, device_memory_mb(&device)) {
            (Some(a), Some(b)) => Some(a.max(b)),
            (a, b) => a.or(b),
        };
        let s = |a: Instant, b: Instant| (b - a).as_secs_f64();
        if timed {
            self.rows.push([s(t0, t1), s(t1, t2), s(t2, t3), s(t3, t4), s(t0, t4)]);
        }
        Ok(())
    }

    fn med(&self, k: usize) -> f64 {
        median(self.rows.iter().map(|r| r[k]).collect())
    }

    /// Per timed run: the step without collation (the trainer's data threads collate ahead).
    fn steps(&self) -> Vec<f64> {
        self.rows.iter().map(|r| r[4] - r[0]).collect()
    }

    fn stages(&self) -> Vec<(&'static str, f64)> {
        // forward stages (lazy backends attribute work to the stage that forces it)
        let st = |f: fn(&StageTimes) -> f64| median(self.stage_times.iter().map(f).collect());
        vec![
            ("backbone", st(|t| t.backbone)),
            ("AUG", st(|t| t.aug)),
            ("HSE", st(|t| t.hse)),
            ("geometric_embedding", st(|t| t.geometric_embedding)),
            ("attention", st(|t| t.attention)),
            ("HOTR", st(|t| t.hotr)),
            ("decoder", st(|t| t.decoder)),
            ("matching", st(|t| t.matching)),
            ("sinkhorn", st(|t| t.sinkhorn)),
        ]
    }

    fn json(&self, backend: &str) -> serde_json::Value {
        let (prep, fwd, bwd, step, total) = (self.med(0), self.med(1), self.med(2), self.med(3), self.med(4));
        let step_s = median(self.steps());
        let single = self.reps.len() == 1;
        let stages: serde_json::Map<String, serde_json::Value> =
            self.stages().into_iter().map(|(k, v)| (k.to_string(), serde_json::json!(v))).collect();
        serde_json::json!({
            "config": self.cfg.name, "backend": backend, "replicas": self.reps.len(),
            "reduction": format!("{:?}", self.reps.reduction()), "pairs_per_s": self.reps.len() as f64 / step_s,
            "step_s": step_s, "total_s": total, "forward_stages_s": stages, "collate_s": prep,
            "forward_s": single.then_some(fwd), "backward_s": single.then_some(bwd), "gradients_s": fwd + bwd,
            "optimizer_s": step, "device_memory_mb": self.gpu, "runs": self.rows.len(),
            "reference_s": REFERENCE_TRAIN_S, "ratio_to_reference": total / REFERENCE_TRAIN_S,
        })
    }

    fn print(&self, backend: &str) {
        let (prep, fwd, bwd, step, total) = (self.med(0), self.med(1), self.med(2), self.med(3), self.med(4));
        let step_s = median(self.steps());
        let single = self.reps.len() == 1;
        println!(
            "training-step benchmark: config {}, backend {backend}, {} replica(s) ({:?}), benchmark pair with GT, median of {}:",
            self.cfg.name,
            self.reps.len(),
            self.reps.reduction(),
            self.rows.len()
        );
        println!("  collate      {prep:8.3} s");
        if single {
            println!("  forward+loss {fwd:8.3} s");
        } else {
            println!("  forward+loss+backward of {} pairs {bwd:8.3} s", self.reps.len());
        }
        for (k, v) in self.stages().iter().filter(|s| s.1 > 0.0) {
            println!("    {k:<20} {v:8.3} s");
        }
        if single {
            println!("  backward     {bwd:8.3} s");
        }
        println!("  Adam step    {step:8.3} s");
        println!(
            "  total        {total:8.3} s  ({:.2}× the PyTorch reference's {REFERENCE_TRAIN_S} s)",
            total / REFERENCE_TRAIN_S
        );
        println!("  pairs/s      {:8.3}  (step without collation: {step_s:.3} s)", self.reps.len() as f64 / step_s);
        if let Some(g) = self.gpu {
            println!("  device memory {g:7.0} MB reserved");
        }
    }
}

/// Per repetition, `a`'s step over `b`'s.
fn ratios(a: &StepBench, b: &StepBench) -> Vec<f64> {
    a.steps().iter().zip(b.steps()).map(|(x, y)| x / y).collect()
}

/// `sgnet bench train [--against CONFIG]`: see the module documentation. With `replicas` > 1 each
/// timed step is one data-parallel optimizer step over one pair per replica (see
/// `sgnet_train::replicas`); `pairs_per_s` is pairs over the step's time (collation excluded).
pub fn train(
    config: &str,
    against: Option<&str>,
    runs: usize,
    json: bool,
    backend: &str,
    replicas: usize,
) -> Result<(), CliError> {
    let ((ref_points, src_points), gt, _) = bench_pair();
    let sample = Sample { name: "demo".into(), ref_points, src_points, transform: gt };
    let mut b = against.map(|c| StepBench::new(c, backend, replicas, sample.clone())).transpose()?;
    let mut a = StepBench::new(config, backend, replicas, sample)?;
    for run in 0..=runs.max(1) {
        let timed = run > 0;
        // the order alternates, so that neither configuration always follows the other
        if run % 2 == 0 {
            a.step(run, timed)?;
            if let Some(b) = b.as_mut() {
                b.step(run, timed)?;
            }
        } else {
            if let Some(b) = b.as_mut() {
                b.step(run, timed)?;
            }
            a.step(run, timed)?;
        }
    }
    let rss = peak_rss_mb();
    if json {
        let mut out = a.json(backend);
        out["peak_rss_mb"] = serde_json::json!(rss);
        if let Some(b) = &b {
            let r = ratios(&a, b);
            out["against"] = serde_json::json!({
                "config": b.cfg.name, "step_s": median(b.steps()), "bench": b.json(backend),
                "step_ratios": r, "median_step_ratio": median(r.clone()),
            });
        }
        println!("{out}");
    } else {
        a.print(backend);
        if let Some(b) = &b {
            b.print(backend);
            let r = ratios(&a, b);
            let shown: Vec<String> = r.iter().map(|x| format!("{x:.3}")).collect();
            println!(
                "step {} / {} per interleaved repetition: {} (median {:.3}×)",
                a.cfg.name,
                b.cfg.name,
                shown.join(", "),
                median(r.clone())
            );
        }
        if let Some(r) = rss {
            println!("  peak RSS     {r:8.0} MB (the process)");
        }
    }
    Ok(())
}
