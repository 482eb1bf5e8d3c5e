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

fn grad_norms(which: &str) -> Option<Vec<(String, f64)>> {
    let s = sgnet_io::shared_dir(env!("CARGO_MANIFEST_DIR"))?;
    let pair = load_pair(&s.join("data/pairs/3dm_kitchen_6to5")).unwrap();
    let mcfg = ModelConfig::load("small").unwrap();
    let device = Device::flex().autodiff();
    device.seed(5);
    let model = GeoTransformer::new(&mcfg, &device);
    let pyr = collate(&mcfg, &pair).unwrap();
    let out = model.forward_train(&mcfg, &pyr, &pair.transform, 1, &device);
    let (c, f) = training_losses(&out, &mcfg, &pair.transform, &CircleLossConfig::default(), &device);
    let loss = if which == "coarse" { c } else { f };
    let grads = burn::optim::GradientsParams::from_grads(loss.backward(), &model);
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
    let s = sgnet_io::shared_dir(env!("CARGO_MANIFEST_DIR"))?;
    let pair = load_pair(&s.join("data/pairs/3dm_kitchen_6to5")).unwrap();
    let mcfg = ModelConfig::load("small").unwrap();
    let device = Device::flex().autodiff();
    device.seed(5);
    let model = GeoTransformer::new(&mcfg, &device);
    let pyr = collate(&mcfg, &pair).unwrap();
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
    let grads = burn::optim::GradientsParams::from_grads(loss.backward(), &model);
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
