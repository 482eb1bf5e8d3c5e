//! A training run's folder (SPEC §13: checkpoints each epoch, validation RR, the best weights):
//! atomic checkpoints of model and optimizer, `val.jsonl`, `best.bpk`, `state.json` (the step,
//! the best RR, the decay mode and ‖w₀‖ per parameter group for [`crate::health`]), and the
//! log clean-up on resume.

use crate::trainer::{TrainConfig, TrainError, ValidateHook};
use burn::optim::ModuleOptimizer;
use sgnet_model::config::ModelConfig;
use sgnet_model::geotr::GeoTransformer;
use std::collections::BTreeMap;
use std::io::Write;
use std::path::{Path, PathBuf};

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

/// Rewrites a JSON-lines log without its entries past step `iter` (atomically; untouched when
/// it has none).
pub(crate) fn drop_entries_after(path: &Path, iter: usize) -> Result<(), TrainError> {
    let Ok(text) = std::fs::read_to_string(path) else { return Ok(()) };
    let past = |l: &str| {
        serde_json::from_str::<serde_json::Value>(l)
            .ok()
            .and_then(|v| v["iter"].as_u64())
            .is_some_and(|i| i as usize > iter)
    };
    if !text.lines().any(past) {
        return Ok(());
    }
    let kept: String = text.lines().filter(|l| !past(l)).flat_map(|l| [l, "\n"]).collect();
    Ok(sgnet_io::write_atomic(path, kept.as_bytes())?)
}

/// The end of an epoch (or of the run): what is saved, where.
pub(crate) struct EpochEnd<'a> {
    pub run: &'a RunDir,
    pub mcfg: &'a ModelConfig,
    pub cfg: &'a TrainConfig,
    pub iter: usize,
    pub epoch: usize,
    pub w0: &'a BTreeMap<String, f64>,
}

impl EpochEnd<'_> {
    /// Model and optimizer (temp file + rename: an interrupted save never leaves a truncated
    /// checkpoint) and the state, then the validation pass, the best weights and the state again:
    /// a run stopped during the validation resumes from the step its weights are at.
    pub fn checkpoint(
        &self,
        model: &GeoTransformer,
        optim: &ModuleOptimizer,
        validate: Option<&ValidateHook>,
        best: &mut Option<f64>,
    ) -> Result<(), TrainError> {
        let run = self.run;
        let ck = |msg: String| TrainError::Checkpoint { path: run.0.clone(), msg };
        let (tm, to) = (run.0.join("model.tmp.bpk"), run.0.join("optim.tmp.bpk"));
        model.save(self.mcfg, &tm)?;
        optim.save(&to).map_err(|e| ck(format!("optimizer state: {e}")))?;
        std::fs::rename(&tm, run.model()).map_err(|e| ck(e.to_string()))?;
        std::fs::rename(&to, run.optim()).map_err(|e| ck(e.to_string()))?;
        self.write_state(best)?;
        if let Some(v) = validate {
            let val = v(&run.model()).map_err(|e| ck(format!("validation: {e}")))?;
            let line = serde_json::json!({ "iter": self.iter, "epoch": self.epoch, "validation": val });
            let mut vf = std::fs::OpenOptions::new()
                .create(true)
                .append(true)
                .open(run.0.join("val.jsonl"))
                .map_err(|e| ck(e.to_string()))?;
            writeln!(vf, "{line}").map_err(|e| ck(e.to_string()))?;
            if best.is_none_or(|b| val.registration_recall > b) {
                *best = Some(val.registration_recall);
                let bytes = std::fs::read(run.model()).map_err(|e| ck(e.to_string()))?;
                sgnet_io::write_atomic(&run.0.join("best.bpk"), &bytes)?;
            }
            self.write_state(best)?;
        }
        Ok(())
    }

    fn write_state(&self, best: &Option<f64>) -> Result<(), TrainError> {
        let st = serde_json::json!({
            "iter": self.iter,
            "best_val_rr": best,
            "decay": self.cfg.decay_mode.name(),
            "w0_norms": self.w0,
        });
        Ok(sgnet_io::write_atomic(&self.run.state(), st.to_string().as_bytes())?)
    }
}

/// A resumed run keeps its optimizer: Adam's and AdamW's states are not interchangeable.
pub(crate) fn check_decay_mode(state: &serde_json::Value, cfg: &TrainConfig) -> Result<(), String> {
    // runs from before the option had Adam's coupled L2
    let m = state["decay"].as_str().unwrap_or("coupled");
    if m == cfg.decay_mode.name() {
        return Ok(());
    }
    Err(format!(
        "this run was trained with {m} weight decay: resume it with --decay {m} (or start a new run with --init)"
    ))
}
