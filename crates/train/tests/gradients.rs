//! The coarse (circle) loss must reach the KPConv encoder and the geometric transformer; the fine
//! loss must reach the decoder and the Sinkhorn α (SPEC §8, §12.7).

use burn::module::{Module, ModuleVisitor, Param};
use burn::prelude::*;
use sgnet_model::config::ModelConfig;
use sgnet_model::geotr::GeoTransformer;
use sgnet_model::nn::to_vec;
use sgnet_train::losses::CircleLossConfig;
use sgnet_train::trainer::{collate, load_pair, training_losses};

struct Norms<'a> {
    grads: &'a burn::optim::GradientsParams,
    path: Vec<String>,
    out: Vec<(String, f64)>,
}
impl ModuleVisitor for Norms<'_> {
    fn enter_module(&mut self, name: &str, _c: &str) {
        self.path.push(name.to_string());
    }
    fn exit_module(&mut self, _n: &str, _c: &str) {
        self.path.pop();
    }
    fn visit_float<const D: usize>(&mut self, param: &Param<Tensor<D>>) {
        if !param.val().is_require_grad() {
            return;
        }
        let n =
            self.grads.get::<D>(param.id).map(|g| to_vec(g).iter().map(|v| (*v as f64).powi(2)).sum::<f64>().sqrt());
        self.out.push((self.path.join("."), n.unwrap_or(0.0)));
    }
}

/// The small model (seeded) on the demo pair's pyramid, on an autodiff device.
struct Setup {
    pair: sgnet_train::trainer::Sample,
    mcfg: ModelConfig,
    device: Device,
    model: GeoTransformer,
    pyr: sgnet_geom::Pyramid,
    /// burn's RNG is global: a test seeding it while another draws would get another model.
    _serial: std::sync::MutexGuard<'static, ()>,
}

static SERIAL: std::sync::Mutex<()> = std::sync::Mutex::new(());

fn setup() -> Option<Setup> {
    let s = sgnet_io::shared_dir(env!("CARGO_MANIFEST_DIR"))?;
    let serial = SERIAL.lock().unwrap_or_else(|e| e.into_inner());
    let pair = load_pair(&s.join("data/pairs/3dm_kitchen_6to5")).unwrap();
    let mcfg = ModelConfig::load("small").unwrap();
    let device = Device::flex().autodiff();
    device.seed(5);
    let model = GeoTransformer::new(&mcfg, &device);
    let pyr = collate(&mcfg, &pair).unwrap();
    Some(Setup { pair, mcfg, device, model, pyr, _serial: serial })
}

fn grad_norms(which: &str) -> Option<Vec<(String, f64)>> {
    let Setup { pair, mcfg, device, model, pyr, _serial: _held } = setup()?;
    let out = model.forward_train(&mcfg, &pyr, &pair.transform, 1, &device);
    let (c, f) = training_losses(&out, &mcfg, &pair.transform, &CircleLossConfig::default(), &device);
    let loss = if which == "coarse" { c } else { f };
    let grads = model.gradients(loss, &out);
    let mut v = Norms { grads: &grads, path: Vec::new(), out: Vec::new() };
    model.visit(&mut v);
    Some(v.out)
}

#[test]
fn coarse_loss_reaches_encoder_and_transformer() {
    let Some(n) = grad_norms("coarse") else { return };
    let zero: Vec<&String> = n
        .iter()
        .filter(|(p, g)| (p.starts_with("backbone.encoder") || p.starts_with("transformer")) && *g == 0.0)
        .map(|(p, _)| p)
        .collect();
    for (p, g) in n.iter().filter(|(p, _)| p.contains("encoder1_1") || p.contains("in_proj") || p.contains("out_proj"))
    {
        eprintln!("coarse grad ‖{p}‖ = {g:.3e}");
    }
    assert!(zero.is_empty(), "coarse loss does not reach: {zero:?}");
}

#[test]
fn fine_loss_reaches_decoder_and_sinkhorn() {
    let Some(n) = grad_norms("fine") else { return };
    let zero: Vec<&String> = n
        .iter()
        .filter(|(p, g)| (p.starts_with("backbone.decoder") || p.starts_with("optimal_transport")) && *g == 0.0)
        .map(|(p, _)| p)
        .collect();
    assert!(zero.is_empty(), "fine loss does not reach: {zero:?}");
}

/// Parameter gradients of one fine-loss backward pass.
fn fine_grads(host: bool) -> Option<Vec<(String, Vec<f32>)>> {
    struct All<'a> {
        grads: &'a burn::optim::GradientsParams,
        path: Vec<String>,
        out: Vec<(String, Vec<f32>)>,
    }
    impl ModuleVisitor for All<'_> {
        fn enter_module(&mut self, name: &str, _c: &str) {
            self.path.push(name.to_string());
        }
        fn exit_module(&mut self, _n: &str, _c: &str) {
            self.path.pop();
        }
        fn visit_float<const D: usize>(&mut self, param: &Param<Tensor<D>>) {
            if let Some(g) = self.grads.get::<D>(param.id) {
                self.out.push((self.path.join("."), to_vec(g)));
            }
        }
    }
    let Setup { pair, mcfg, device, model, pyr, _serial: _held } = setup()?;
    let out = model.forward_train(&mcfg, &pyr, &pair.transform, 1, &device);
    let fine = out.fine_inputs.as_ref().expect("training form keeps the Sinkhorn inputs");
    let radius = mcfg.matching.ground_truth_matching_radius as f32;
    let loss = if host {
        sgnet_train::losses::fine_matching_loss_host(
            fine,
            &out.ref_knn_points,
            &out.src_knn_points,
            &pair.transform,
            radius,
        )
    } else {
        let [b, k, _] = fine.scores.dims();
        let mask = |m: &[bool]| Tensor::<2, Bool>::from_data(TensorData::new(m.to_vec(), [b, k]), &device);
        let ms = sgnet_model::sinkhorn::log_sinkhorn_graph(
            fine.scores.clone(),
            fine.alpha.clone(),
            mask(&fine.row_masks),
            mask(&fine.col_masks),
            fine.num_iterations,
        );
        sgnet_train::losses::fine_matching_loss(
            ms,
            &out.ref_knn_points,
            &out.src_knn_points,
            &fine.row_masks,
            &fine.col_masks,
            &pair.transform,
            radius,
        )
    };
    eprintln!("fine loss ({}): {}", if host { "host VJP" } else { "graph" }, to_vec(loss.clone())[0]);
    let grads = model.gradients(loss, &out);
    let mut v = All { grads: &grads, path: Vec::new(), out: Vec::new() };
    model.visit(&mut v);
    Some(v.out)
}

/// Training runs the Sinkhorn on the host and applies its VJP: the loss and every parameter
/// gradient equal autodiff through the graph's 100 iterations.
#[test]
fn host_sinkhorn_gradients_equal_the_graph() {
    let (Some(h), Some(g)) = (fine_grads(true), fine_grads(false)) else { return };
    assert_eq!(h.len(), g.len());
    assert!(h.iter().any(|(p, _)| p.starts_with("optimal_transport")));
    // biases in front of a GroupNorm have a zero gradient up to rounding: measure each
    // parameter against the largest gradient of the model, not its own
    let global = g.iter().flat_map(|(_, v)| v.iter()).fold(0f32, |a, x| a.max(x.abs()));
    let mut worst = 0f32;
    for ((ph, vh), (pg, vg)) in h.iter().zip(&g) {
        assert_eq!(ph, pg);
        let scale = vg.iter().fold(0f32, |a, x| a.max(x.abs())).max(1e-3 * global);
        let d = vh.iter().zip(vg).map(|(a, b)| (a - b).abs()).fold(0f32, f32::max) / scale;
        worst = worst.max(d);
        assert!(d < 1e-3, "{ph}: max |Δ| / max |g| = {d} (max |g| {scale:.3e}, model {global:.3e})");
    }
    eprintln!("{} parameters, worst relative gradient difference {worst:.2e}", h.len());
}

/// Finite differences along the analytic gradient, for parameters of every stage. The circle
/// loss treats its weights as constants (detached, as the reference): with optimum = margin
/// (0.1 / 1.4) each term is ls·(d − m)·(d − m)·s, whose true derivative is twice the
/// detached-weight one, so (L(θ + εĝ) − L(θ − εĝ)) / 2ε must be 2‖g‖ exactly — any wrong backward
/// on the way (attention, KPConv, normalisation) would break the ratio.
#[test]
fn coarse_gradient_matches_finite_differences() {
    use burn::module::Param;
    let Some(Setup { pair, mcfg, device, model, pyr, _serial: _held }) = setup() else { return };
    let loss_of = |m: &GeoTransformer| {
        let out = m.forward_train(&mcfg, &pyr, &pair.transform, 1, &device);
        training_losses(&out, &mcfg, &pair.transform, &CircleLossConfig::default(), &device).0
    };
    let loss = loss_of(&model);
    let grads = loss.backward();
    fn check<const D: usize>(
        name: &str,
        model: &GeoTransformer,
        grads: &burn::tensor::Gradients,
        get: fn(&mut GeoTransformer) -> &mut Param<Tensor<D>>,
        loss_of: &dyn Fn(&GeoTransformer) -> Tensor<1>,
    ) -> f64 {
        let mut m = model.clone();
        let p = get(&mut m).val();
        let g = p.grad(grads).expect("gradient");
        let gv = to_vec(g.clone());
        let norm = gv.iter().map(|x| (*x as f64).powi(2)).sum::<f64>().sqrt();
        let eps = 1e-3;
        let dims = p.dims();
        let base = to_vec(p.clone());
        let shifted = |sign: f64| {
            let mut m2 = model.clone();
            let v: Vec<f32> =
                base.iter().zip(&gv).map(|(b, g)| (*b as f64 + sign * eps * *g as f64 / norm) as f32).collect();
            let t = Tensor::<D>::from_data(TensorData::new(v, dims), &p.device());
            *get(&mut m2) = Param::from_tensor(t);
            to_vec(loss_of(&m2))[0] as f64
        };
        let fd = (shifted(1.0) - shifted(-1.0)) / (2.0 * eps);
        let rel = (fd - 2.0 * norm).abs() / (2.0 * norm).max(1e-12);
        eprintln!("{name}: ‖g‖ {norm:.4e}, finite difference {fd:.4e}, relative error {rel:.3}");
        rel
    }
    let lo: &dyn Fn(&GeoTransformer) -> Tensor<1> = &loss_of;
    let errs = [
        check("transformer.in_proj", &model, &grads, |m| &mut m.transformer.in_proj.weight, lo),
        check("transformer.out_proj", &model, &grads, |m| &mut m.transformer.out_proj.weight, lo),
        check(
            "layer0.proj_q",
            &model,
            &grads,
            |m| &mut m.transformer.transformer.layers[0].attention.attention.proj_q.weight,
            lo,
        ),
        check(
            "layer0.proj_p",
            &model,
            &grads,
            |m| &mut m.transformer.transformer.layers[0].attention.attention.proj_p.as_mut().unwrap().weight,
            lo,
        ),
        check(
            "layer1.proj_k",
            &model,
            &grads,
            |m| &mut m.transformer.transformer.layers[1].attention.attention.proj_k.weight,
            lo,
        ),
        check("encoder4_3.kpconv", &model, &grads, |m| &mut m.backbone.encoder4_3.kpconv.weights, lo),
        check("encoder2_1.kpconv", &model, &grads, |m| &mut m.backbone.encoder2_1.kpconv.weights, lo),
        check("encoder1_1.kpconv", &model, &grads, |m| &mut m.backbone.encoder1_1.kpconv.weights, lo),
    ];
    // proj_p sits behind the k = 3 max of the angle embedding (piecewise): a few % off
    assert!(errs.iter().all(|e| *e < 0.1), "{errs:?}");
}
