//! Parameter health in training (SPEC §13's Adam with L2 weight decay, and decoupled decay after
//! Loshchilov & Hutter, ICLR 2019): per parameter group, the loss gradient's norm against the
//! weight decay's pull and the weights' norm against their start, so that a path the decay starves
//! (the bundled sgnet-small lost HOTR's whole positional path this way) is named within an epoch.
//!
//! A group is the module that holds its parameters (`hotr.l_self` for `hotr.l_self.weight` and
//! `.bias`): small enough that one starved projection is not hidden by a busy neighbour.
//!
//! - Coupled L2 (GeoTransformer's Adam): the gradient Adam normalises is ∇loss + λw, so the decay
//!   pulls with ‖λw‖ in the loss gradient's own units; a group whose mean ‖∇loss‖ over an epoch
//!   stays below it shrinks by about the learning rate per step whatever its loss says: starved.
//! - Decoupled (AdamW): w ← w(1 − ηλ) − η·m̂/√v̂. The decay no longer competes inside Adam's
//!   normalisation, so any non-zero loss gradient keeps its full step; the pull reported is ‖λw‖
//!   per unit learning rate, and a group is starved only when its loss gradient is exactly zero.

use burn::module::{Module, ModuleVisitor, Param};
use burn::optim::GradientsParams;
use burn::prelude::*;
use sgnet_model::nn::to_vec;
use std::collections::BTreeMap;

/// How the optimizer applies weight decay.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum DecayMode {
    /// L2 added to the gradient before Adam's moments (GeoTransformer, PyTorch `Adam(weight_decay)`).
    Coupled,
    /// AdamW: the weights shrink by ηλ outside Adam's normalisation.
    Decoupled,
}

impl DecayMode {
    pub fn parse(s: &str) -> Option<Self> {
        match s {
            "coupled" | "l2" => Some(DecayMode::Coupled),
            "decoupled" | "adamw" => Some(DecayMode::Decoupled),
            _ => None,
        }
    }
    pub fn name(self) -> &'static str {
        match self {
            DecayMode::Coupled => "coupled",
            DecayMode::Decoupled => "decoupled",
        }
    }
}

/// One group's figures over an epoch.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct GroupHealth {
    pub group: String,
    /// Parameters in the group.
    pub size: usize,
    /// Mean over the epoch's steps of ‖∇loss‖ (all of the group's tensors together).
    pub grad_norm: f64,
    /// ‖λw‖ at the epoch's end: the decay's pull (gradient units when coupled, per unit
    /// learning rate when decoupled).
    pub decay_pull: f64,
    /// ‖w‖ at the epoch's end.
    pub w_norm: f64,
    /// ‖w‖ / ‖w₀‖, w₀ the weights the run started from (NaN for a group that started at zero).
    pub w_ratio: f64,
    /// The loss reached the group this epoch (it had a gradient).
    pub trainable: bool,
    /// The loss gradient stayed below the decay's pull (see the module doc).
    pub starved: bool,
}

/// Squared norms per group of a module's parameters, or of their gradients.
/// With gradients, the size counts only the parameters that have one (a constant table held as a
/// parameter has none).
fn group_sq_norms<M: Module>(m: &M, grads: Option<&GradientsParams>) -> BTreeMap<String, (f64, usize)> {
    struct V<'a> {
        path: Vec<String>,
        grads: Option<&'a GradientsParams>,
        out: BTreeMap<String, (f64, usize)>,
    }
    impl ModuleVisitor for V<'_> {
        fn enter_module(&mut self, name: &str, _container: &str) {
            self.path.push(name.to_string());
        }
        fn exit_module(&mut self, _name: &str, _container: &str) {
            self.path.pop();
        }
        fn visit_float<const D: usize>(&mut self, param: &Param<Tensor<D>>) {
            // the path ends with the parameter's own name: its group is the module above it
            let group = self.path[..self.path.len().saturating_sub(1)].join(".");
            let t = match self.grads {
                Some(g) => g.get::<D>(param.id),
                None => Some(param.val()),
            };
            let size = if t.is_some() { param.val().shape().num_elements() } else { 0 };
            // on the host in f64: a starving path's gradients (1e-7 and below) square below f32's range
            let sq = t.map(|t| to_vec(t).iter().map(|&x| (x as f64) * (x as f64)).sum()).unwrap_or(0.0);
            let e = self.out.entry(group).or_insert((0.0, 0));
            e.0 += sq;
            e.1 += size;
        }
    }
    let mut v = V { path: Vec::new(), grads, out: BTreeMap::new() };
    m.visit(&mut v);
    v.out
}

/// Accumulates the loss gradients' norms per group over an epoch.
#[derive(Debug, Clone)]
pub struct Health {
    mode: DecayMode,
    decay: f64,
    start: BTreeMap<String, f64>,
    /// Per group: the summed gradient norm and the steps in which it had a gradient.
    sums: BTreeMap<String, (f64, usize)>,
    steps: usize,
}

impl Health {
    /// Starts from the weights' norms `start` (group → ‖w₀‖), e.g. [`Health::norms`] of the
    /// run's initial model.
    pub fn new(mode: DecayMode, decay: f64, start: BTreeMap<String, f64>) -> Self {
        Health { mode, decay, start, sums: BTreeMap::new(), steps: 0 }
    }

    /// ‖w‖ per group.
    pub fn norms<M: Module>(m: &M) -> BTreeMap<String, f64> {
        group_sq_norms(m, None).into_iter().map(|(k, (sq, _))| (k, sq.sqrt())).collect()
    }

    /// Adds one optimizer step's loss gradients (before the decay is applied).
    pub fn observe<M: Module>(&mut self, m: &M, grads: &GradientsParams) {
        for (k, (sq, with_grad)) in group_sq_norms(m, Some(grads)) {
            let e = self.sums.entry(k).or_insert((0.0, 0));
            e.0 += sq.sqrt();
            e.1 += (with_grad > 0) as usize;
        }
        self.steps += 1;
    }

    /// Steps observed since the last report.
    pub fn steps(&self) -> usize {
        self.steps
    }

    /// The epoch's figures per group at the weights `m`, and a fresh epoch.
    pub fn report<M: Module>(&mut self, m: &M) -> Vec<GroupHealth> {
        let steps = self.steps.max(1) as f64;
        let rows = group_sq_norms(m, None)
            .into_iter()
            .map(|(group, (sq, size))| {
                let w_norm = sq.sqrt();
                let (sum, with_grad) = self.sums.get(&group).copied().unwrap_or((0.0, 0));
                let grad_norm = sum / steps;
                // a group the loss never reaches (constants, a frozen part) is not being starved
                let trainable = with_grad > 0;
                let decay_pull = self.decay * w_norm;
                let w0 = self.start.get(&group).copied().unwrap_or(0.0);
                let starved = trainable
                    && match self.mode {
                        DecayMode::Coupled => decay_pull > 0.0 && grad_norm < decay_pull,
                        DecayMode::Decoupled => decay_pull > 0.0 && grad_norm == 0.0,
                    };
                let w_ratio = if w0 > 0.0 { w_norm / w0 } else { f64::NAN };
                GroupHealth { group, size, grad_norm, decay_pull, w_norm, w_ratio, trainable, starved }
            })
            .collect();
        self.sums.clear();
        self.steps = 0;
        rows
    }
}

/// The one-line warning for an epoch's starved groups, if any.
pub fn starvation_warning(epoch: usize, rows: &[GroupHealth], mode: DecayMode) -> Option<String> {
    let starved: Vec<&GroupHealth> = rows.iter().filter(|r| r.starved).collect();
    if starved.is_empty() {
        return None;
    }
    let names: Vec<String> = starved
        .iter()
        .take(8)
        .map(|r| {
            format!("{} (‖∇‖ {:.1e} < pull {:.1e}, ‖w‖/‖w₀‖ {:.2})", r.group, r.grad_norm, r.decay_pull, r.w_ratio)
        })
        .collect();
    let more = if starved.len() > 8 { format!(" and {} more", starved.len() - 8) } else { String::new() };
    let fix = match mode {
        DecayMode::Coupled => {
            "they shrink by about the learning rate per step; --decay decoupled or a smaller --weight-decay keeps them"
        }
        DecayMode::Decoupled => "their loss gradient is zero: the path no longer reaches the loss",
    };
    Some(format!(
        "warning: epoch {epoch}: {} parameter group(s) got a loss gradient below the weight decay's pull: {}{more}; {fix}",
        starved.len(),
        names.join(", ")
    ))
}

#[cfg(test)]
mod tests {
    use super::*;
    use burn::nn::{Linear, LinearConfig};

    #[derive(Module, Debug)]
    struct Toy {
        strong: Linear,
        faint: Linear,
        frozen: Linear,
    }

    /// A path whose loss gradient is 1e-6 of its neighbour's is starved under coupled L2 at
    /// GeoTransformer's λ = 1e-6 scaled up to 1e-3, and not under decoupled decay.
    #[test]
    fn a_planted_faint_path_is_reported_as_starved() {
        let device = Device::flex().autodiff();
        let lin = || LinearConfig::new(4, 4).init(&device);
        let toy = Toy { strong: lin(), faint: lin(), frozen: lin().no_grad() };
        let start = Health::norms(&toy);
        assert_eq!(start.keys().cloned().collect::<Vec<_>>(), ["faint", "frozen", "strong"]);
        let mut coupled = Health::new(DecayMode::Coupled, 1e-3, start.clone());
        let mut decoupled = Health::new(DecayMode::Decoupled, 1e-3, start);
        for s in 0..3 {
            let x = Tensor::<2>::ones([8, 4], &device).mul_scalar(1.0 + s as f32);
            let faint = toy.faint.forward(x.clone()).sum().mul_scalar(1e-6);
            let loss = toy.strong.forward(x.clone()).sum() + faint + toy.frozen.forward(x).sum();
            let grads = GradientsParams::from_grads(loss.backward(), &toy);
            coupled.observe(&toy, &grads);
            decoupled.observe(&toy, &grads);
        }
        assert_eq!(coupled.steps(), 3);
        let rows = coupled.report(&toy);
        let by = |n: &str| rows.iter().find(|r| r.group == n).unwrap().clone();
        assert!(by("faint").starved && !by("strong").starved, "{rows:?}");
        // a part without gradients (frozen, or a constant table) is not starving
        assert!(!by("frozen").trainable && !by("frozen").starved, "{rows:?}");
        assert!(by("faint").grad_norm > 0.0 && by("faint").grad_norm < by("faint").decay_pull);
        assert!((by("strong").w_ratio - 1.0).abs() < 1e-12 && by("strong").size == 20);
        let w = starvation_warning(3, &rows, DecayMode::Coupled).unwrap();
        assert!(w.contains("faint") && !w.contains("strong"), "{w}");
        assert!(decoupled.report(&toy).iter().all(|r| !r.starved));
        // the report starts a new epoch
        assert_eq!(coupled.steps(), 0);
        assert!(coupled.report(&toy).iter().all(|r| r.grad_norm == 0.0));
    }
}
