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
    let b = train(&mcfg, &data, &root.join("split"), &cfg(12), true, None).unwrap();
    assert_eq!(a.len() + b.len(), 12);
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
