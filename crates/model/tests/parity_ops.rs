//! The isolated-op cases of shared/ref/ops (SPEC §3, §5.2, §6): inputs and weights from the
//! official code, outputs compared within shared/ref/README.md's tolerances.

use burn::module::Param;
use burn::nn::Linear;
use burn::prelude::*;
use sgnet_io::npy::read_npy;
use sgnet_model::nn::{float_tensor, to_vec};
use std::path::{Path, PathBuf};

const FEATURE_TOL: f32 = 1e-5;

fn ops(name: &str) -> Option<PathBuf> {
    sgnet_io::shared_dir(env!("CARGO_MANIFEST_DIR")).map(|s| s.join("ref/ops").join(name))
}

fn f32s(p: &Path) -> (Vec<usize>, Vec<f32>) {
    let a = read_npy(p).unwrap();
    (a.shape.clone(), a.to_f32_vec())
}

fn max_err(a: &[f32], b: &[f32]) -> f32 {
    assert_eq!(a.len(), b.len());
    a.iter().zip(b).map(|(x, y)| (x - y).abs() / (1.0 + y.abs())).fold(0.0, f32::max)
}

/// A burn Linear from a PyTorch (out, in) weight and bias.
fn linear(w: &Path, b: &Path, device: &Device) -> Linear {
    let (ws, wv) = f32s(w);
    let (_, bv) = f32s(b);
    Linear {
        weight: Param::from_tensor(float_tensor(wv, [ws[0], ws[1]], device).transpose()),
        bias: Some(Param::from_tensor(float_tensor(bv.clone(), [bv.len()], device))),
    }
}

#[test]
fn geometric_structure_embedding() {
    let Some(d) = ops("geo_embedding") else { return };
    let device = Device::flex();
    let pts = read_npy(&d.join("points.npy")).unwrap();
    let pts: Vec<[f32; 3]> = pts.to_f32_vec().chunks(3).map(|c| [c[0], c[1], c[2]]).collect();
    let idx = sgnet_model::transformer::embedding_indices(&pts, 0.2, 15.0, 3);
    let (_, want_d) = f32s(&d.join("d_indices.npy"));
    let (_, want_a) = f32s(&d.join("a_indices.npy"));
    let ed = max_err(&idx.d, &want_d);
    let ea = max_err(&idx.a, &want_a);
    eprintln!("d_indices {ed:.3e}  a_indices {ea:.3e}");
    if std::env::var("SGNET_DEBUG_PARITY").is_ok() {
        for (i, (x, y)) in idx.a.iter().zip(&want_a).enumerate() {
            if (x - y).abs() > 1e-3 {
                eprintln!("a[{}, {}, {}] ours {x} ref {y}", i / 150, (i / 3) % 50, i % 3);
            }
        }
        for (i, (x, y)) in idx.d.iter().zip(&want_d).enumerate() {
            if (x - y).abs() > 1e-5 {
                eprintln!("d[{}, {}] ours {x} ref {y}", i / 50, i % 50);
            }
        }
    }
    assert!(ed <= FEATURE_TOL && ea <= 1e-4, "indices: d {ed} a {ea}");
    let mut cfg = sgnet_model::config::GeoTransformerConfig::default();
    cfg.hidden_dim = 32;
    let mut emb = sgnet_model::transformer::GeometricStructureEmbedding::new(&cfg, &device);
    emb.proj_d = linear(&d.join("w_proj_d_weight.npy"), &d.join("w_proj_d_bias.npy"), &device);
    emb.proj_a = linear(&d.join("w_proj_a_weight.npy"), &d.join("w_proj_a_bias.npy"), &device);
    let (_, div) = f32s(&d.join("w_embedding_div_term.npy"));
    assert!(max_err(&to_vec(emb.embedding.div_term.val()), &div) < 1e-7, "div_term formula");
    let out = to_vec(emb.forward(&pts, &device));
    let (_, want) = f32s(&d.join("output.npy"));
    let e = max_err(&out, &want);
    eprintln!("embedding {e:.3e}");
    assert!(e <= FEATURE_TOL, "embedding error {e}");
}
