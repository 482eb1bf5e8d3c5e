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
    let (_, want) = f32s(&d.join("output.npy"));
    let mut outputs = Vec::new();
    for mode in [sgnet_model::config::EmbeddingMode::Exact, sgnet_model::config::EmbeddingMode::Table] {
        let cfg = sgnet_model::config::GeoTransformerConfig { hidden_dim: 32, embedding: mode, ..Default::default() };
        let mut emb = sgnet_model::transformer::GeometricStructureEmbedding::new(&cfg, &device);
        emb.proj_d = linear(&d.join("w_proj_d_weight.npy"), &d.join("w_proj_d_bias.npy"), &device);
        emb.proj_a = linear(&d.join("w_proj_a_weight.npy"), &d.join("w_proj_a_bias.npy"), &device);
        let (_, div) = f32s(&d.join("w_embedding_div_term.npy"));
        assert!(max_err(&to_vec(emb.embedding.div_term.val()), &div) < 1e-7, "div_term formula");
        let out = to_vec(emb.forward(&pts, &device));
        let e = max_err(&out, &want);
        eprintln!("embedding {mode:?}: {e:.3e}");
        assert!(e <= FEATURE_TOL, "embedding {mode:?} error {e}");
        outputs.push(out);
    }
    let e = outputs[0].iter().zip(&outputs[1]).map(|(a, b)| (a - b).abs()).fold(0.0, f32::max);
    eprintln!("embedding table vs exact: {e:.3e}");
    assert!(e <= FEATURE_TOL, "table vs exact {e}");
}

fn bools(p: &Path) -> Vec<bool> {
    read_npy(p).unwrap().to_bool_vec()
}

#[test]
fn sinkhorn_cases() {
    let Some(d) = ops("sinkhorn") else { return };
    let device = Device::flex();
    let (_, alpha) = f32s(&d.join("alpha.npy"));
    let mut ot = sgnet_model::sinkhorn::LearnableLogOptimalTransport::new(100, &device);
    ot.set_alpha(alpha[0], &device);
    for case in ["A", "B"] {
        let (shape, scores) = f32s(&d.join(format!("{case}_scores.npy")));
        let (b, m, n) = (shape[0], shape[1], shape[2]);
        let (rm, cm) = if case == "B" {
            (bools(&d.join("B_row_masks.npy")), bools(&d.join("B_col_masks.npy")))
        } else {
            (vec![true; b * m], vec![true; b * n])
        };
        let to_mask = |v: Vec<bool>, s: [usize; 2]| Tensor::<2, Bool>::from_data(TensorData::new(v, s), &device);
        let (_, want) = f32s(&d.join(format!("{case}_output.npy")));
        let input = || float_tensor(scores.clone(), [b, m, n], &device);
        // the host fast path (inference) and the differentiable graph (training) must both match
        let host = to_vec(ot.forward(input(), to_mask(rm.clone(), [b, m]), to_mask(cm.clone(), [b, n])));
        let graph = to_vec(ot.forward_graph(input(), to_mask(rm.clone(), [b, m]), to_mask(cm.clone(), [b, n])));
        for (path, out) in [("host", host), ("graph", graph)] {
            // masked rows/columns are ~ −1e12 with f32 cancellation: compare valid entries only
            let mut worst = 0f32;
            for bi in 0..b {
                for i in 0..=m {
                    for j in 0..=n {
                        let row_ok = i == m || rm[bi * m + i];
                        let col_ok = j == n || cm[bi * n + j];
                        if row_ok && col_ok {
                            let k = (bi * (m + 1) + i) * (n + 1) + j;
                            worst = worst.max((out[k] - want[k]).abs() / (1.0 + want[k].abs()));
                        } else {
                            assert!(out[(bi * (m + 1) + i) * (n + 1) + j] < -1e11);
                        }
                    }
                }
            }
            eprintln!("sinkhorn {case} {path}: {worst:.3e}");
            assert!(worst <= FEATURE_TOL, "sinkhorn {case} {path}: {worst}");
        }
    }
}

/// The host VJP (training) equals autodiff through the graph's unrolled iterations, on the
/// reference case B (masks) with a loss weighting every valid entry differently.
#[test]
fn sinkhorn_host_gradient_equals_graph_autodiff() {
    let Some(d) = ops("sinkhorn") else { return };
    let device = Device::flex().autodiff();
    let (_, alpha) = f32s(&d.join("alpha.npy"));
    let mut ot = sgnet_model::sinkhorn::LearnableLogOptimalTransport::new(100, &device);
    ot.set_alpha(alpha[0], &device);
    let (shape, scores) = f32s(&d.join("B_scores.npy"));
    let (b, m, n) = (shape[0], shape[1], shape[2]);
    let (rm, cm) = (bools(&d.join("B_row_masks.npy")), bools(&d.join("B_col_masks.npy")));
    let to_mask = |v: Vec<bool>, s: [usize; 2]| Tensor::<2, Bool>::from_data(TensorData::new(v, s), &device);
    // a loss like the fine loss: −Σ w ⊙ out over valid entries, w varying
    let w: Vec<f32> = (0..b * (m + 1) * (n + 1)).map(|e| ((e * 37) % 11) as f32 * 0.01).collect();
    let x = float_tensor(scores.clone(), [b, m, n], &device).require_grad();
    let out = ot.forward_graph(x.clone(), to_mask(rm.clone(), [b, m]), to_mask(cm.clone(), [b, n]));
    let valid: Vec<f32> = (0..b * (m + 1) * (n + 1))
        .map(|e| {
            let (bi, i, j) = (e / ((m + 1) * (n + 1)), e / (n + 1) % (m + 1), e % (n + 1));
            ((i == m || rm[bi * m + i]) && (j == n || cm[bi * n + j])) as u8 as f32
        })
        .collect();
    let wv: Vec<f32> = w.iter().zip(&valid).map(|(a, b)| -a * b).collect();
    let loss = (out * float_tensor(wv.clone(), [b, m + 1, n + 1], &device)).sum();
    let grads = loss.backward();
    let want = to_vec(x.grad(&grads).unwrap());
    let want_alpha = to_vec(ot.alpha.val().grad(&grads).unwrap())[0];
    let (_, got, got_alpha) =
        sgnet_model::sinkhorn::log_sinkhorn_host_vjp(&scores, b, m, n, &rm, &cm, alpha[0], 100, &wv).unwrap();
    let scale = want.iter().fold(0f32, |a, v| a.max(v.abs()));
    let worst = want.iter().zip(&got).map(|(a, b)| (a - b).abs()).fold(0f32, f32::max) / scale;
    eprintln!("sinkhorn VJP: max |Δ| / max |g| = {worst:.3e}; dα graph {want_alpha:.6} host {got_alpha:.6}");
    assert!(worst < 1e-4, "{worst}");
    assert!(((got_alpha as f32) - want_alpha).abs() <= 1e-4 * (1.0 + want_alpha.abs()));
}

#[test]
fn superpoint_matching_and_partition() {
    let Some(d) = ops("superpoint_matching") else { return };
    let (_, rf) = f32s(&d.join("ref_feats.npy"));
    let (_, sf) = f32s(&d.join("src_feats.npy"));
    let c = rf.len() / 40;
    let out = sgnet_model::matching::superpoint_matching(
        &rf,
        &sf,
        c,
        &bools(&d.join("ref_masks.npy")),
        &bools(&d.join("src_masks.npy")),
        64,
        true,
    );
    let want_r = read_npy(&d.join("out_ref_corr_indices.npy")).unwrap().to_i64_vec();
    let want_s = read_npy(&d.join("out_src_corr_indices.npy")).unwrap().to_i64_vec();
    let (_, want_c) = f32s(&d.join("out_corr_scores.npy"));
    assert_eq!(out.ref_indices.iter().map(|&x| x as i64).collect::<Vec<_>>(), want_r, "coarse indices exact");
    assert_eq!(out.src_indices.iter().map(|&x| x as i64).collect::<Vec<_>>(), want_s);
    assert!(max_err(&out.scores, &want_c) <= FEATURE_TOL);

    let pts: Vec<[f32; 3]> = f32s(&d.join("p2n_points.npy")).1.chunks(3).map(|c| [c[0], c[1], c[2]]).collect();
    let nodes: Vec<[f32; 3]> = f32s(&d.join("p2n_nodes.npy")).1.chunks(3).map(|c| [c[0], c[1], c[2]]).collect();
    let p = sgnet_model::matching::point_to_node_partition(&pts, &nodes, 16);
    let want_p2n = read_npy(&d.join("p2n_point_to_node.npy")).unwrap().to_i64_vec();
    assert_eq!(p.point_to_node.iter().map(|&x| x as i64).collect::<Vec<_>>(), want_p2n);
    assert_eq!(p.node_masks, bools(&d.join("p2n_node_masks.npy")));
    let want_idx = read_npy(&d.join("p2n_node_knn_indices.npy")).unwrap().to_i64_vec();
    let want_m = bools(&d.join("p2n_node_knn_masks.npy"));
    assert_eq!(p.knn_masks, want_m);
    for j in 0..nodes.len() {
        let mut a: Vec<i64> = p.knn_indices[j * 16..(j + 1) * 16].iter().map(|&x| x as i64).collect();
        let mut b = want_idx[j * 16..(j + 1) * 16].to_vec();
        a.sort_unstable();
        b.sort_unstable();
        assert_eq!(a, b, "patch {j} as a set");
    }
}

fn matrix(p: &Path, shadow: usize) -> sgnet_geom::NeighborMatrix {
    let a = read_npy(p).unwrap();
    sgnet_geom::NeighborMatrix {
        rows: a.shape[0],
        cols: a.shape[1],
        shadow: shadow as u32,
        data: a.to_i64_vec().into_iter().map(|v| v as u32).collect(),
    }
}

fn flat_index(m: &sgnet_geom::NeighborMatrix, device: &Device) -> Tensor<1, Int> {
    sgnet_model::nn::int_tensor(m.data.iter().map(|&x| x as i64).collect(), [m.data.len()], device)
}

fn param<const D: usize>(p: &Path, device: &Device) -> Param<Tensor<D>> {
    let (shape, v) = f32s(p);
    let shape: [usize; D] = shape.try_into().unwrap();
    Param::from_tensor(float_tensor(v, shape, device))
}

#[test]
fn kpconv_and_residual_block() {
    let Some(d) = ops("kpconv") else { return };
    let device = Device::flex();
    let pts = |f: &str| f32s(&d.join(f)).1.chunks(3).map(|c| [c[0], c[1], c[2]]).collect::<Vec<[f32; 3]>>();
    let s_points = pts("s_points.npy");
    let q_strided = pts("q_points_strided.npy");
    let (fs, fv) = f32s(&d.join("s_feats.npy"));
    let feats = || float_tensor(fv.clone(), [fs[0], fs[1]], &device);
    let mut conv = sgnet_model::kpconv::KpConv::new(8, 16, 0.0625, 0.05, 0.0, &device);
    conv.weights = param(&d.join("kpconv_weights.npy"), &device);
    conv.bias = param(&d.join("kpconv_bias.npy"), &device);
    conv.kernel_points = param::<2>(&d.join("kpconv_kernel_points.npy"), &device).set_require_grad(false);
    let n = s_points.len();
    for (case, q, nb) in [("same", &s_points, "neighbors_same.npy"), ("strided", &q_strided, "neighbors_strided.npy")] {
        let m = matrix(&d.join(nb), n);
        let out = to_vec(conv.forward(feats(), q, &s_points, &m, flat_index(&m, &device)));
        let (_, want) = f32s(&d.join(format!("kpconv_output_{case}.npy")));
        let e = max_err(&out, &want);
        eprintln!("kpconv {case}: {e:.3e}");
        assert!(e <= FEATURE_TOL, "kpconv {case}: {e}");
    }
    let mut rb = sgnet_model::backbone::ResidualBlock::new(8, 16, 4, 0.0625, 0.05, true, 0.0, &device);
    let lin = |name: &str| {
        linear(
            &d.join(format!("resblock_{name}_mlp_weight.npy")),
            &d.join(format!("resblock_{name}_mlp_bias.npy")),
            &device,
        )
    };
    let gn = |name: &str, g: &mut sgnet_model::nn::PointGroupNorm| {
        g.weight = param(&d.join(format!("resblock_{name}_norm_weight.npy")), &device);
        g.bias = param(&d.join(format!("resblock_{name}_norm_bias.npy")), &device);
    };
    rb.unary1.mlp = lin("unary1");
    gn("unary1_norm", &mut rb.unary1.norm.norm);
    rb.unary2.mlp = lin("unary2");
    gn("unary2_norm", &mut rb.unary2.norm.norm);
    let sc = rb.unary_shortcut.as_mut().unwrap();
    sc.mlp = lin("unary_shortcut");
    gn("unary_shortcut_norm", &mut sc.norm.norm);
    gn("norm_conv", &mut rb.norm_conv.norm);
    rb.kpconv.weights = param(&d.join("resblock_KPConv_weights.npy"), &device);
    rb.kpconv.bias = param(&d.join("resblock_KPConv_bias.npy"), &device);
    rb.kpconv.kernel_points = param::<2>(&d.join("resblock_KPConv_kernel_points.npy"), &device).set_require_grad(false);
    let m = matrix(&d.join("neighbors_strided.npy"), n);
    let g = sgnet_model::backbone::Conv { q: &q_strided, s: &s_points, nb: &m, nb_index: flat_index(&m, &device) };
    let out = to_vec(rb.forward(feats(), &g));
    let (_, want) = f32s(&d.join("resblock_output_strided.npy"));
    let e = max_err(&out, &want);
    eprintln!("residual block (strided): {e:.3e}");
    assert!(e <= FEATURE_TOL, "resblock: {e}");
}
