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
