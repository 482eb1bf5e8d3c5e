//! The training loop on a real pair: the loss falls, and a resumed run equals an uninterrupted one.

use sgnet_model::config::ModelConfig;
use sgnet_train::trainer::{load_pair, train, Augment, TrainConfig};

fn cfg(iters: usize) -> TrainConfig {
    // one pair, no augmentation: a deterministic overfitting run
    TrainConfig { lr: 1e-3, augment: Augment::None, max_iters: iters, seed: 3, ..Default::default() }
}

/// burn's random initialisation draws from one process-wide generator per device: tests that
/// compare seeded runs must not interleave their draws.
static SERIAL: std::sync::Mutex<()> = std::sync::Mutex::new(());

#[test]
fn loss_falls_and_resume_is_exact() {
    let _guard = SERIAL.lock().unwrap_or_else(|e| e.into_inner());
    let Some(s) = sgnet_io::shared_dir(env!("CARGO_MANIFEST_DIR")) else { return };
    let pair = load_pair(&s.join("data/pairs/3dm_kitchen_6to5")).unwrap();
    let mcfg = ModelConfig::load("small").unwrap();
    let data = vec![pair];
    let root = std::env::temp_dir().join(format!("sgnet-train-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&root);

    let full = train(&mcfg, &data, &root.join("full"), &cfg(12), false, None).unwrap();
    let mean = |r: std::ops::Range<usize>, f: fn(&sgnet_train::trainer::StepLog) -> f64| {
        full[r.clone()].iter().map(f).sum::<f64>() / r.len() as f64
    };
    eprintln!("losses (coarse, fine): {:?}", full.iter().map(|l| (l.c_loss, l.f_loss)).collect::<Vec<_>>());
    // margins measured on this pair: coarse 1.69 → 0.99 (−40%), total −15% in 12 steps
    let (c0, c1) = (mean(0..3, |l| l.c_loss), mean(9..12, |l| l.c_loss));
    let (t0, t1) = (mean(0..3, |l| l.loss), mean(9..12, |l| l.loss));
    assert!(c1 < 0.75 * c0, "coarse loss must fall by ≥ 25%: {c0} → {c1}");
    assert!(t1 < 0.92 * t0, "total loss must fall by ≥ 8%: {t0} → {t1}");
    assert!(full.iter().all(|l| l.loss.is_finite() && l.it_per_s > 0.0 && l.step_s > 0.0));
    assert!(full.iter().all(|l| 1.0 / l.it_per_s >= 0.999 * l.step_s), "wall-clock time covers the step");
    let log = std::fs::read_to_string(root.join("full/log.jsonl")).unwrap();
    let v: serde_json::Value = serde_json::from_str(log.lines().next().unwrap()).unwrap();
    for k in ["iter", "epoch", "loss", "c_loss", "f_loss", "lr", "it_per_s", "step_s"] {
        assert!(v.get(k).is_some(), "log field {k}");
    }

    // 6 steps, stop, resume to 12: the same losses as the uninterrupted run
    let a = train(&mcfg, &data, &root.join("split"), &cfg(6), false, None).unwrap();
    // a stop between checkpoints leaves steps in the log that the resumed run redoes
    let split_log = root.join("split/log.jsonl");
    let mut text = std::fs::read_to_string(&split_log).unwrap();
    text.push_str("{\"iter\":7,\"loss\":9.0}\n");
    std::fs::write(&split_log, text).unwrap();
    let b = train(&mcfg, &data, &root.join("split"), &cfg(12), true, None).unwrap();
    assert_eq!(a.len() + b.len(), 12);
    let iters: Vec<u64> = std::fs::read_to_string(&split_log)
        .unwrap()
        .lines()
        .filter(|l| l.contains("\"loss\""))
        .map(|l| serde_json::from_str::<serde_json::Value>(l).unwrap()["iter"].as_u64().unwrap())
        .collect();
    assert_eq!(iters, (1..=12).collect::<Vec<u64>>(), "each step logged once, the stale one dropped");
    for (x, y) in a.iter().chain(&b).zip(&full) {
        assert_eq!(x.iter, y.iter);
        assert!((x.loss - y.loss).abs() <= 1e-6 * (1.0 + y.loss.abs()), "iter {}: {} vs {}", x.iter, x.loss, y.loss);
    }
}

/// A few dozen steps on one synthetic pair (the data the CPU model is trained on): both losses fall.
#[test]
fn loss_falls_on_a_synthetic_pair() {
    let _guard = SERIAL.lock().unwrap_or_else(|e| e.into_inner());
    use sgnet_train::synth::{synth_pair, SceneKind};
    // the 4th pair of `sgnet synth --seed 100` (synth_indoor_100_00003 of the training set)
    let mut rng = sgnet_train::trainer::Rng(100);
    let mut pairs = Vec::new();
    while pairs.len() < 4 {
        pairs.extend(synth_pair(SceneKind::Indoor, &mut rng, 0.1, 0.9));
    }
    let mut s = pairs.pop().unwrap();
    s.name = "synth_indoor_100_00003".into();
    let mcfg = ModelConfig::load("small").unwrap();
    let root = std::env::temp_dir().join(format!("sgnet-train-synth-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&root);
    let log = train(&mcfg, &vec![s], &root, &cfg(30), false, None).unwrap();
    let mean = |r: std::ops::Range<usize>, f: fn(&sgnet_train::trainer::StepLog) -> f64| {
        log[r.clone()].iter().map(f).sum::<f64>() / r.len() as f64
    };
    eprintln!("losses (coarse, fine): {:?}", log.iter().map(|l| (l.c_loss, l.f_loss)).collect::<Vec<_>>());
    // measured: fine 1.98 → 1.78 (−10%), total 3.64 → 2.73 (−25%), coarse 1.66 → 0.95
    let (f0, f1) = (mean(0..3, |l| l.f_loss), mean(27..30, |l| l.f_loss));
    let (t0, t1) = (mean(0..3, |l| l.loss), mean(27..30, |l| l.loss));
    assert!(f1 < 0.95 * f0, "fine loss must fall by ≥ 5%: {f0} → {f1}");
    assert!(t1 < 0.9 * t0, "total loss must fall by ≥ 10%: {t0} → {t1}");
}

/// `replicas = 2`: each optimizer step averages the gradients of two pairs computed on two
/// threads; the run equals one device accumulating the same pairs (losses and weights ≤ 1e-5).
#[test]
fn two_replicas_equal_one_device_accumulating_the_same_pairs() {
    replicas_equal_one_device(2);
}

/// Three pairs per step on two replicas: one replica takes two of them (longest first); the run
/// still equals one device accumulating the same three pairs.
#[test]
fn more_pairs_than_replicas_equal_one_device_accumulating_them() {
    replicas_equal_one_device(3);
}

fn replicas_equal_one_device(per_step: usize) {
    use burn::prelude::*;
    use sgnet_model::geotr::GeoTransformer;
    use sgnet_model::nn::to_vec;
    use sgnet_train::replicas::{Reduction, Replicas};
    use sgnet_train::trainer::{adam, average_gradients, pair_gradients, prepare, train_with};
    let _guard = SERIAL.lock().unwrap_or_else(|e| e.into_inner());
    let Some(s) = sgnet_io::shared_dir(env!("CARGO_MANIFEST_DIR")) else { return };
    let data = vec![
        load_pair(&s.join("data/pairs/3dm_kitchen_6to5")).unwrap(),
        load_pair(&s.join("data/pairs/3dm_kitchen_6to0_geotr")).unwrap(),
    ];
    let mcfg = ModelConfig::load("small").unwrap();
    let root = std::env::temp_dir().join(format!("sgnet-replicas-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&root);
    std::fs::create_dir_all(&root).unwrap();
    let device = Device::flex().autodiff();
    device.seed(11);
    let init = root.join("init.bpk");
    GeoTransformer::new(&mcfg, &device).save(&mcfg, &init).unwrap();
    let tcfg = TrainConfig { augment: Augment::indoor(), pairs_per_step: per_step, ..cfg(2 * per_step) };
    let replicas = Replicas::threads(&Device::flex(), 2);
    assert_eq!(replicas.reduction(), Reduction::Mean, "flex has no collective in burn 0.22.1");
    let mut hooks = Default::default();
    let log = train_with(&mcfg, &data, &root.join("run"), &tcfg, false, Some(&init), &replicas, &mut hooks).unwrap();
    assert_eq!(log.len(), 2 * per_step);
    // the same two optimizer steps by hand, one pair after the other on one device
    let mut model = GeoTransformer::load(&mcfg, &init, &device).unwrap();
    let mut optim = adam(&tcfg);
    let mut losses = Vec::new();
    for step in 0..2 {
        let mut grads = Vec::new();
        for it in per_step * step..per_step * (step + 1) {
            let p = prepare(data.as_slice(), &mcfg, &tcfg, it).unwrap();
            let (g, c, f, _) =
                pair_gradients(&model, &mcfg, &p.sample, &p.pyramid.unwrap(), p.seed, &tcfg.circle, &device);
            grads.push(g);
            losses.push(c + f);
        }
        let g = average_gradients(&model, grads);
        // the schedule: epoch = first pair of the step / pairs per epoch
        let lr = tcfg.lr * tcfg.lr_decay.powi(((per_step * step) / data.len()) as i32);
        model = optim.step(lr, model, g);
    }
    for (l, want) in log.iter().zip(&losses) {
        assert!((l.loss - want).abs() <= 1e-5 * want.abs().max(1.0), "{} vs {want}", l.loss);
    }
    assert!(
        log[0].pair != log[1].pair && log[per_step - 1].step_s == log[0].step_s,
        "{per_step} pairs per optimizer step"
    );
    assert!(log[per_step].step_s != log[0].step_s, "a new step after {per_step} pairs");
    // the weights: the threads' gradients are bit-identical to one device's, so is the update
    let trained = GeoTransformer::load(&mcfg, &root.join("run/model.bpk"), &device).unwrap();
    let start = GeoTransformer::load(&mcfg, &init, &device).unwrap();
    let w = |m: &GeoTransformer| to_vec(m.backbone.encoder1_1.kpconv.weights.val());
    let (a, b, w0) = (w(&trained), w(&model), w(&start));
    let max = |x: &[f32], y: &[f32]| x.iter().zip(y).map(|(p, q)| (p - q).abs()).fold(0f32, f32::max);
    assert!(max(&b, &w0) > 1e-4, "the steps moved the weights");
    assert!(max(&a, &b) <= 1e-6, "runs differ by {}", max(&a, &b));
}
