//! SGNet's modules (SPEC §12): all switches off ≡ GEO, anchor selection, triangle-embedding
//! invariance, gradients reaching every new parameter, SGN mode end to end.

use burn::module::{Module, ModuleVisitor, Param};
use burn::prelude::*;
use sgnet_geom::Rigid;
use sgnet_model::config::ModelConfig;
use sgnet_model::geotr::GeoTransformer;
use sgnet_model::nn::to_vec;
use sgnet_model::sgn::{farthest_anchors, HighOrderTransformer, HotrConfig};

/// (ref points, src points, shared dir)
type Demo = (Vec<[f32; 3]>, Vec<[f32; 3]>, std::path::PathBuf);

fn demo() -> Option<Demo> {
    let s = sgnet_io::shared_dir(env!("CARGO_MANIFEST_DIR"))?;
    let pair = s.join("data/pairs/3dm_kitchen_6to0_geotr");
    let r = sgnet_io::read_point_cloud(pair.join("ref.npy")).unwrap().points;
    let src = sgnet_io::read_point_cloud(pair.join("src.npy")).unwrap().points;
    Some((r, src, s))
}

/// burn's RNG is one per process and the tests of this file run in parallel: every test that
/// draws from it (a seeded model, or a load, which initialises before it overwrites) holds this
/// lock meanwhile, so a seeded test's weights are the ones its seed gives whatever else runs.
fn rng_lock() -> std::sync::MutexGuard<'static, ()> {
    static RNG: std::sync::Mutex<()> = std::sync::Mutex::new(());
    RNG.lock().unwrap_or_else(|e| e.into_inner())
}

/// [`rng_lock`], then the seed.
fn seeded(device: &Device, seed: u64) -> std::sync::MutexGuard<'static, ()> {
    let guard = rng_lock();
    device.seed(seed);
    guard
}

/// The SGN configuration with every switch off, loaded with GeoTransformer's weights, gives the
/// reference's outputs through the same code path.
#[test]
fn all_switches_off_is_geotransformer() {
    let Some((r, src, s)) = demo() else { return };
    let device = Device::flex();
    let mut cfg = ModelConfig::load("sgnet-small").unwrap();
    cfg.sgn.use_aug = false;
    cfg.sgn.use_hse = false;
    cfg.sgn.use_hotr = false;
    cfg.geotransformer.input_dim = cfg.backbone.coarse_dim();
    cfg.validate().unwrap();
    let rng = rng_lock();
    let m = GeoTransformer::load(&cfg, &s.join("ref/small/small_model.pth.tar"), &device).unwrap();
    let geo_cfg = ModelConfig::load("small").unwrap();
    let g = GeoTransformer::load(&geo_cfg, &s.join("ref/small/small_model.pth.tar"), &device).unwrap();
    drop(rng);
    let (pyr, _) = sgnet_geom::build_pyramid(&r, &src, &cfg.pyramid()).unwrap();
    let a = m.forward(&cfg, &pyr, &device);
    let b = g.forward(&geo_cfg, &pyr, &device);
    assert_eq!(a.node_corr, b.node_corr);
    assert_eq!(to_vec(a.matching_scores), to_vec(b.matching_scores));
    // and the reference's superpoint correspondences on its own pyramid are covered by
    // parity_small.rs, which runs this same forward
    assert!(a.ref_gamma.is_none() && m.hse.is_none() && m.hotr.is_none());
}

#[test]
fn anchors_are_the_k_farthest() {
    let p: Vec<[f32; 3]> = (0..20).map(|i| [i as f32, 0.0, 0.0]).collect();
    let q: Vec<[f32; 3]> = (0..20).map(|i| [0.0, 2.0 * i as f32, 0.0]).collect();
    let (a, k) = farthest_anchors(&p, &q, 5);
    assert_eq!(k, 5);
    // D(i, m) = ½(|i − m| + 2|i − m|): farthest from token 0 are 19, 18, …
    assert_eq!(&a[0..5], &[19, 18, 17, 16, 15]);
    // token 10: 0 (D = 15) then 1 and 19 tie at 13.5 → lower index first
    assert_eq!(&a[50..55], &[0, 1, 19, 2, 18]);
    let (_, k) = farthest_anchors(&p[..4], &q[..4], 64);
    assert_eq!(k, 3, "fewer tokens than K: all others");
}

#[test]
fn triangle_embeddings_are_rigid_invariant_and_see_deformation() {
    let device = Device::flex();
    let _rng = seeded(&device, 3);
    let cfg = HotrConfig { k: 8, dim: 16, out_dim: 16, blocks: 2, ..Default::default() };
    let ho = HighOrderTransformer::new(&cfg, 16, &device);
    let x: Vec<[f32; 3]> = (0..24)
        .map(|i| {
            let t = i as f32;
            [(t * 0.37).sin() * 2.0, (t * 0.91).cos() * 1.5, (t * 0.13).sin() + t * 0.05]
        })
        .collect();
    let (anchors, kk) = farthest_anchors(&x, &x, 8);
    let base = ho.triangle_embeddings(&x, &anchors, kk, &device);
    let t = Rigid::from_axis_angle(nalgebra::Vector3::new(0.3, -1.0, 0.5), 1.1, nalgebra::Vector3::new(5.0, -2.0, 0.7));
    let moved = ho.triangle_embeddings(&t.apply_all(&x), &anchors, kk, &device);
    let mut bent = x.clone();
    for p in bent.iter_mut().take(6) {
        p[2] += 0.8;
    }
    let bent = ho.triangle_embeddings(&bent, &anchors, kk, &device);
    for k in 0..3 {
        let a = to_vec(base.g[k].clone());
        let b = to_vec(moved.g[k].clone());
        let c = to_vec(bent.g[k].clone());
        let inv = a.iter().zip(&b).map(|(x, y)| (x - y).abs()).fold(0.0, f32::max);
        let dev = a.iter().zip(&c).map(|(x, y)| (x - y).abs()).fold(0.0, f32::max);
        eprintln!("g_{}: rigid {inv:.2e}, deformed {dev:.2e}", k + 1);
        assert!(inv <= 1e-5, "g_{} changes under a rigid motion: {inv}", k + 1);
        assert!(dev > 1e-2, "g_{} ignores a deformation: {dev}", k + 1);
    }
}

struct GradCheck<'a> {
    grads: &'a burn::optim::GradientsParams,
    zero: Vec<String>,
    seen: usize,
    path: Vec<String>,
}

impl ModuleVisitor for GradCheck<'_> {
    fn enter_module(&mut self, name: &str, _container: &str) {
        self.path.push(name.to_string());
    }
    fn exit_module(&mut self, _name: &str, _container: &str) {
        self.path.pop();
    }
    fn visit_float<const D: usize>(&mut self, param: &Param<Tensor<D>>) {
        let name = self.path.join(".");
        if !name.starts_with("hse") && !name.starts_with("hotr") && !name.starts_with("fusion") {
            return;
        }
        if !param.val().is_require_grad() {
            return; // buffers (div_term)
        }
        self.seen += 1;
        let g = self.grads.get::<D>(param.id);
        let nz = g.map(|g| to_vec(g).iter().any(|v| *v != 0.0)).unwrap_or(false);
        if !nz {
            self.zero.push(name);
        }
    }
}

/// One backward pass of SGN mode on the demo pair: every parameter of HSE, HOTR and the fusion
/// gets a non-zero gradient (the angle-embedding tables included, through the arg-max gather).
#[test]
fn gradients_reach_every_new_parameter() {
    let Some((r, src, _)) = demo() else { return };
    let device = Device::flex().autodiff();
    let _rng = seeded(&device, 11);
    let cfg = ModelConfig::load("sgnet-small").unwrap();
    let model = GeoTransformer::new(&cfg, &device);
    let (pyr, _) = sgnet_geom::build_pyramid(&r, &src, &cfg.pyramid()).unwrap();
    let out = model.forward(&cfg, &pyr, &device);
    let [b, k1, _] = out.matching_scores.dims();
    // a loss over the valid assignment entries (the fine loss of training has this support)
    let loss = out.matching_scores.slice([0..b, 0..k1 - 1, 0..k1 - 1]).clamp_min(-50.0).sum();
    let grads = burn::optim::GradientsParams::from_grads(loss.backward(), &model);
    let mut v = GradCheck { grads: &grads, zero: Vec::new(), seen: 0, path: Vec::new() };
    model.visit(&mut v);
    eprintln!("new parameters checked: {}", v.seen);
    assert!(v.seen > 40, "visited {}", v.seen);
    assert!(v.zero.is_empty(), "parameters without gradient: {:?}", v.zero);
}

#[test]
fn sgn_mode_runs_end_to_end() {
    let Some((r, src, _)) = demo() else { return };
    let device = Device::flex();
    let _rng = seeded(&device, 5);
    let cfg = ModelConfig::load("sgnet-small").unwrap();
    let model = GeoTransformer::new(&cfg, &device);
    let (pyr, _) = sgnet_geom::build_pyramid(&r, &src, &cfg.pyramid()).unwrap();
    let out = model.forward(&cfg, &pyr, &device);
    let g = out.ref_gamma.as_ref().unwrap();
    assert!(g.iter().all(|x| (0.0..=1.0).contains(x)) && g.iter().any(|x| *x > 0.0));
    // some superpoints moved onto keypoints
    let moved = out.ref_nodes.iter().zip(&pyr.points[3][..pyr.lengths[3][0]]).filter(|(a, b)| a != b).count();
    assert!(moved > 0);
    assert_eq!(out.node_corr.ref_indices.len(), 256);
    let scores = to_vec(out.matching_scores);
    assert!(scores.iter().all(|x| x.is_finite()));
    eprintln!("{:?}", out.times);

    // salient superpoints computed ahead (a training data thread): the same outputs; ahead under
    // other ISS settings: ignored
    let mut ahead = pyr.clone();
    let pair = sgnet_model::sgn::salient_nodes(&cfg, &pyr).unwrap();
    assert_eq!(pair[0].nodes, out.ref_nodes);
    ahead.salient = Some((cfg.sgn.iss.clone(), pair.clone()));
    let again = model.forward(&cfg, &ahead, &device);
    assert_eq!((&again.ref_nodes, &again.ref_gamma), (&out.ref_nodes, &out.ref_gamma));
    assert_eq!(to_vec(again.matching_scores), scores);
    let mut other = cfg.sgn.iss.clone();
    other.salient_radius *= 2.0;
    let mut wrong = pair;
    wrong[0].gamma.iter_mut().for_each(|g| *g = 0.0);
    ahead.salient = Some((other, wrong));
    assert_eq!(model.forward(&cfg, &ahead, &device).ref_gamma, out.ref_gamma, "a cache of other settings is ignored");
}

/// The fused host form of HOTR's positional inputs (inference) equals the graph form (training).
#[test]
fn hotr_host_and_graph_positional_inputs_agree() {
    let device = Device::flex();
    let _rng = seeded(&device, 9);
    let cfg = HotrConfig { k: 6, dim: 16, out_dim: 16, blocks: 2, sigma_h: 0.5, ..Default::default() };
    let ho = HighOrderTransformer::new(&cfg, 16, &device);
    let p: Vec<[f32; 3]> = (0..12)
        .map(|i| {
            let t = i as f32;
            [t.sin(), (t * 0.7).cos(), t * 0.1]
        })
        .collect();
    let q: Vec<[f32; 3]> = (0..12)
        .map(|i| {
            let t = i as f32;
            [t.cos() + 2.0, (t * 0.3).sin(), -t * 0.2]
        })
        .collect();
    let (anchors, kk) = farthest_anchors(&p, &q, 6);
    // one channel block of the host kernel, and two with the second partial (d = 40)
    for (dim, ho) in
        [(16, ho), (40, HighOrderTransformer::new(&HotrConfig { dim: 40, out_dim: 40, ..cfg.clone() }, 16, &device))]
    {
        let [gs, gr, dl] = ho.positional_inputs_host(&p, &q, &anchors, kk, &device);
        let es = ho.triangle_embeddings(&p, &anchors, kk, &device);
        let er = ho.triangle_embeddings(&q, &anchors, kk, &device);
        let n = p.len();
        let t = |x: Tensor<2>, e: usize| to_vec(x.reshape([n, n, e]).swap_dims(1, 2));
        let sum = |g: &[Tensor<2>]| g[0].clone() + g[1].clone() + g[2].clone();
        let delta = Tensor::cat((0..3).map(|k| (es.g[k].clone() - er.g[k].clone()) / 0.5).collect::<Vec<_>>(), 1);
        for (name, a, b) in [
            ("g_src", to_vec(gs), t(sum(&es.g), dim)),
            ("g_ref", to_vec(gr), t(sum(&er.g), dim)),
            ("delta", to_vec(dl), t(delta, 3 * dim)),
        ] {
            let e = a.iter().zip(&b).map(|(x, y)| (x - y).abs()).fold(0.0, f32::max);
            // same arithmetic in the same order: bit-identical
            assert!(e == 0.0, "d = {dim}, {name}: {e}");
        }
    }
    let n = p.len();
    // the training form (arg-max on the host, rows gathered in the graph) gives the same values
    let ad = Device::flex().autodiff();
    ad.seed(9);
    let ho_ad = HighOrderTransformer::new(&cfg, 16, &ad);
    let host = ho_ad.positional_inputs_host(&p, &q, &anchors, kk, &ad);
    let graph = ho_ad.positional_inputs_graph(&p, &q, &anchors, kk, &ad);
    for (name, a, b) in [("g_src", 0, 0), ("g_ref", 1, 1), ("delta", 2, 2)] {
        let (a, b) = (to_vec(graph[a].clone()), to_vec(host[b].clone()));
        assert_eq!(a.len(), b.len(), "{name}");
        let e = a.iter().zip(&b).map(|(x, y)| (x - y).abs()).fold(0.0, f32::max);
        assert!(e <= 1e-6, "autodiff {name}: {e}");
    }
    // and its gradient reaches every angle projection: ∂/∂W_k of Σ (g_src + g_ref + Δ)·r for a
    // fixed r equals the finite difference of the host form
    let r: Vec<f32> = (0..n * 5 * 16 * n).map(|i| ((i * 7919) % 13) as f32 / 13.0 - 0.5).collect();
    let weigh = |t: [Tensor<3>; 3], dev: &Device| {
        let [a, b, c] = t;
        let flat = Tensor::cat(vec![a.reshape([n * 16 * n]), b.reshape([n * 16 * n]), c.reshape([n * 48 * n])], 0);
        (flat * sgnet_model::nn::float_tensor(r.clone(), [n * 5 * 16 * n], dev)).sum()
    };
    let grads = weigh(graph, &ad).backward();
    for k in 0..3 {
        let g = to_vec(ho_ad.angle_proj[k].weight.grad(&grads).expect("gradient of W_k"));
        for (row, col) in [(3, 5), (11, 2)] {
            let bump = |delta: f32| {
                let mut h = ho_ad.clone();
                let mut v = to_vec(h.angle_proj[k].weight.val());
                v[row * 16 + col] += delta;
                h.angle_proj[k].weight =
                    burn::module::Param::from_tensor(sgnet_model::nn::float_tensor(v, [16, 16], &ad));
                let out: Vec<f32> =
                    h.positional_inputs_host(&p, &q, &anchors, kk, &ad).into_iter().flat_map(to_vec).collect();
                out.iter().zip(&r).map(|(a, b)| *a as f64 * *b as f64).sum::<f64>()
            };
            // a max of linear maps is piecewise linear: where a winner switches within ε of the
            // point on one side (a kink; 1 in 360 entries over 60 seeds at ε = 1e-4, 9 at 1e-3),
            // the difference on the other side is still exact, so one of the three must agree
            let eps = 1e-4;
            let (lo, mid, hi) = (bump(-eps), bump(0.0), bump(eps));
            let e = eps as f64;
            let fds = [(hi - lo) / (2.0 * e), (hi - mid) / e, (mid - lo) / e];
            let an = g[row * 16 + col] as f64;
            assert!(
                fds.iter().any(|fd| (fd - an).abs() <= 0.05 * (1.0 + an.abs())),
                "W_{k}[{row},{col}]: autodiff {an}, finite differences (central, right, left) {fds:?}"
            );
        }
    }
}

/// HOTR with `geometry = false` attends by features alone: its positional tensors do not reach the
/// output, while with geometry on they do; `reinit_geometry` gives a zeroed path fresh values and
/// keeps every other tensor (issue 31).
#[test]
fn hotr_geometry_switch_and_reinit() {
    let device = Device::flex();
    let _rng = seeded(&device, 5);
    let nodes: Vec<[f32; 3]> =
        (0..20).map(|i| [(i as f32 * 0.7).sin() * 2.0, (i as f32 * 0.3).cos(), i as f32 * 0.1]).collect();
    let h = |seed: f32| {
        let v: Vec<f32> = (0..20 * 16).map(|i| ((i as f32 + seed) * 0.37).sin()).collect();
        sgnet_model::nn::float_tensor(v, [20, 16], &device)
    };
    let idx: Vec<u32> = (0..12).collect();
    let run = |ho: &HighOrderTransformer| {
        let (a, b) = ho.forward(&nodes, &nodes, h(0.0), h(1.0), &idx, &idx);
        [to_vec(a), to_vec(b)].concat()
    };
    let zeroed = |mut ho: HighOrderTransformer| {
        let z = |l: &mut burn::nn::Linear| {
            l.weight = Param::from_tensor(l.weight.val().zeros_like());
            l.bias = l.bias.take().map(|b| Param::from_tensor(b.val().zeros_like()));
        };
        ho.angle_proj.iter_mut().for_each(z);
        z(&mut ho.l_self);
        z(&mut ho.l_cross);
        ho.layers.iter_mut().for_each(|l| z(l.attention.attention.proj_p.as_mut().unwrap()));
        ho
    };
    let diff = |a: &[f32], b: &[f32]| a.iter().zip(b).map(|(x, y)| (x - y).abs()).fold(0.0, f32::max);
    for geometry in [true, false] {
        let cfg = HotrConfig { k: 6, dim: 16, out_dim: 16, blocks: 2, geometry, ..Default::default() };
        device.seed(5);
        let ho = HighOrderTransformer::new(&cfg, 16, &device);
        let live = run(&ho);
        let mut dead = zeroed(ho.clone());
        let at_zero = run(&dead);
        let d = diff(&live, &at_zero);
        if geometry {
            assert!(d > 1e-4, "the triangle geometry does not reach HOTR's output: {d}");
        } else {
            assert_eq!(d, 0.0, "geometry off, yet the positional tensors change the output");
        }
        let kept = to_vec(dead.in_proj.weight.val());
        dead.reinit_geometry(HighOrderTransformer::new(&cfg, 16, &device));
        assert!(sgnet_model::nn::zero_parameters(&dead).iter().all(|n| n.contains("norm.beta")));
        assert_eq!(to_vec(dead.in_proj.weight.val()), kept, "only the geometry is re-initialised");
        let d = diff(&run(&dead), &at_zero);
        assert_eq!(d > 1e-4, geometry, "re-initialised geometry moves the output only when on: {d}");
    }
}

/// `reinit_zero_parameters` replaces exactly the all-zero tensors by the fresh module's.
#[test]
fn only_all_zero_tensors_are_reinitialised() {
    let device = Device::flex();
    let _rng = seeded(&device, 9);
    let cfg = HotrConfig { k: 6, dim: 8, out_dim: 8, blocks: 2, ..Default::default() };
    let mut ho = HighOrderTransformer::new(&cfg, 8, &device);
    let fresh = HighOrderTransformer::new(&cfg, 8, &device);
    ho.l_self.weight = Param::from_tensor(ho.l_self.weight.val().zeros_like());
    let kept = to_vec(ho.in_proj.weight.val());
    let (ho, names) = sgnet_model::nn::reinit_zero_parameters(ho, &fresh);
    assert_eq!(names, vec!["l_self.weight".to_string()]);
    assert_eq!(to_vec(ho.l_self.weight.val()), to_vec(fresh.l_self.weight.val()));
    assert_eq!(to_vec(ho.in_proj.weight.val()), kept);
}

/// The bundled `sgnet-small` weights with their configuration.
fn bundled(device: &Device) -> (ModelConfig, GeoTransformer) {
    let path = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../../assets/weights/sgnet-small.safetensors");
    let cfg = ModelConfig::load("sgnet-small").unwrap();
    let model = {
        let _rng = rng_lock();
        GeoTransformer::load(&cfg, &path, device).unwrap()
    };
    (cfg, model)
}

/// Issue 31 §1: in the bundled model, on the demo pair, the triangle geometry moves HOTR's
/// attention logits. In the first HO self layer the logit of query i and key j is q_i·k_j (the
/// feature term) plus q_i·proj_p(L_self(g_ij)) (the geometric term); only their spread over the
/// keys j matters to the softmax. Both spreads are printed; the geometric one must not vanish
/// (it was exactly zero in the files of stages 2–8).
#[test]
fn the_bundled_hotr_geometry_reaches_its_attention_logits() {
    let Some((r, src, _)) = demo() else { return };
    let device = Device::flex();
    let (cfg, model) = bundled(&device);
    let (pyr, _) = sgnet_geom::build_pyramid(&r, &src, &cfg.pyramid()).unwrap();
    let out = model.forward(&cfg, &pyr, &device);
    let ho = model.hotr.as_ref().unwrap();
    let (ri, si) = (&out.node_corr.ref_indices, &out.node_corr.src_indices);
    let p: Vec<[f32; 3]> = si.iter().map(|&s| out.src_nodes[s as usize]).collect();
    let q: Vec<[f32; 3]> = ri.iter().map(|&r| out.ref_nodes[r as usize]).collect();
    let (anchors, kk) = farthest_anchors(&p, &q, cfg.sgn.hotr.k);
    let [g, _, _] = ho.positional_inputs_host(&p, &q, &anchors, kk, &device);
    let n = p.len();
    let d = cfg.sgn.hotr.dim;
    let g = to_vec(g); // (n, d, n)
    let ix = sgnet_model::nn::int_tensor(si.iter().map(|&s| s as i64).collect(), [n], &device);
    let xs = ho.in_proj.forward(out.transformer.src_feats.clone().select(0, ix));
    let att = &ho.layers[0].attention.attention;
    let qv = to_vec(att.proj_q.forward(xs.clone()));
    let kv = to_vec(att.proj_k.forward(xs));
    let (ws, wp) = (to_vec(ho.l_self.weight.val()), to_vec(att.proj_p.as_ref().unwrap().weight.val()));
    // y = x·W with W (d_in, d_out): q·((x·W_s)·W_p) = x·(W_s·(W_p·q)); the biases add per-query constants
    let spread = |row: &[f32]| {
        let m = row.iter().sum::<f32>() / row.len() as f32;
        (row.iter().map(|x| (x - m) * (x - m)).sum::<f32>() / row.len() as f32).sqrt()
    };
    let (mut feat, mut geom) = (0f64, 0f64);
    for i in 0..n {
        let qi = &qv[i * d..(i + 1) * d];
        let u: Vec<f32> = (0..d).map(|a| (0..d).map(|b| wp[a * d + b] * qi[b]).sum()).collect();
        let w: Vec<f32> = (0..d).map(|a| (0..d).map(|b| ws[a * d + b] * u[b]).sum()).collect();
        let f: Vec<f32> = (0..n).map(|j| (0..d).map(|c| qi[c] * kv[j * d + c]).sum()).collect();
        let t: Vec<f32> = (0..n).map(|j| (0..d).map(|c| g[(i * d + c) * n + j] * w[c]).sum()).collect();
        feat += (spread(&f) as f64).powi(2);
        geom += (spread(&t) as f64).powi(2);
    }
    let (feat, geom) = ((feat / n as f64).sqrt(), (geom / n as f64).sqrt());
    eprintln!(
        "HO layer 0 logit spread over keys: feature term {feat:.4}, geometric term {geom:.4} ({:.3}×)",
        geom / feat
    );
    assert!(feat.is_finite() && geom.is_finite() && geom > 1e-3 * feat, "{feat} {geom}");
}

/// The angle table's interpolation against the exact embedding SinEmb(θ/σ_a)·W_k + b_k (SPEC
/// §12.6 bounds the table's error at ~1e-5): triangles (x_i, x_j, x_a) with x_i at the origin, one
/// anchor on the x axis and x_j at angle θ, on the bundled weights; θ₁ = θ, θ₂ = θ₃ = (180° − θ)/2.
#[test]
fn the_angle_table_follows_the_exact_embedding() {
    let device = Device::flex();
    let (cfg, model) = bundled(&device);
    let ho = model.hotr.as_ref().unwrap();
    let d = cfg.sgn.hotr.dim;
    // 1,801 angles over [0°, 180°], off the table's grid but for the ends: the table's values per
    // triangle, then the exact embedding of all their angles in one pass per kind
    let (mut got, mut angles) = ([vec![], vec![], vec![]], [vec![], vec![], vec![]]);
    for step in 0..=1800 {
        let theta = (step as f32 * 0.1).to_radians();
        let x = vec![[0.0, 0.0, 0.0], [theta.cos(), theta.sin(), 0.0], [1.0, 0.0, 0.0]];
        let anchors = vec![2u32, 2, 1];
        let g = ho.triangle_embeddings(&x, &anchors, 1, &device);
        let th = sgnet_model::sgn::triangle_angles(&x, &anchors, 1);
        // pair (i = 0, j = 1): row 1 of the (N², d) embeddings; its angles at (0·3 + 1)·3
        for k in 0..3 {
            got[k].extend_from_slice(&to_vec(g.g[k].clone())[d..2 * d]);
            angles[k].push(th[3 + k] / cfg.sgn.hotr.sigma_a as f32);
        }
    }
    let mut worst = 0f32;
    for k in 0..3 {
        let m = angles[k].len();
        let emb = ho.embedding.forward(sgnet_model::nn::float_tensor(angles[k].clone(), [m], &device));
        let exact = to_vec(ho.angle_proj[k].forward(emb));
        for (a, b) in got[k].iter().zip(&exact) {
            worst = worst.max((a - b).abs());
        }
    }
    eprintln!("angle table: largest difference to the exact embedding {worst:.2e}");
    assert!(worst < 1e-5, "{worst}");
}

/// Training's leaf positional inputs with the host backward (`positional_inputs_taped` and its
/// tape) give the graph form's values and, for any loss on them, its gradients to W_k and b_k.
#[test]
fn hotr_taped_positional_inputs_match_the_graph_form() {
    let ad = Device::flex().autodiff();
    let _rng = seeded(&ad, 13);
    let cfg = HotrConfig { k: 5, dim: 16, out_dim: 16, blocks: 2, sigma_h: 0.7, ..Default::default() };
    let ho = HighOrderTransformer::new(&cfg, 16, &ad);
    let pt = |i: usize, a: f32, b: f32| {
        let t = i as f32;
        [(t * a).sin() + b, (t * 0.37).cos(), t * 0.13 - b]
    };
    let p: Vec<[f32; 3]> = (0..11).map(|i| pt(i, 1.0, 0.0)).collect();
    let q: Vec<[f32; 3]> = (0..11).map(|i| pt(i, 0.6, 1.5)).collect();
    let (anchors, kk) = farthest_anchors(&p, &q, 5);
    let n = p.len();
    let r: Vec<f32> = (0..n * 5 * 16 * n).map(|i| ((i * 7919) % 17) as f32 / 17.0 - 0.5).collect();
    let weigh = |t: [Tensor<3>; 3]| {
        let [a, b, c] = t;
        let flat = Tensor::cat(vec![a.reshape([n * 16 * n]), b.reshape([n * 16 * n]), c.reshape([n * 48 * n])], 0);
        (flat * sgnet_model::nn::float_tensor(r.clone(), [n * 5 * 16 * n], &ad)).sum()
    };
    let graph = ho.positional_inputs_graph(&p, &q, &anchors, kk, &ad);
    let (leaves, tape) = ho.positional_inputs_taped(&p, &q, &anchors, kk, &ad);
    for (k, (a, b)) in graph.iter().zip(&leaves).enumerate() {
        let (a, b) = (to_vec(a.clone()), to_vec(b.clone()));
        let e = a.iter().zip(&b).map(|(x, y)| (x - y).abs()).fold(0.0, f32::max);
        assert!(e <= 1e-6, "values of output {k}: {e}");
    }
    let want = burn::optim::GradientsParams::from_grads(weigh(graph).backward(), &ho);
    let grads = weigh(leaves).backward();
    let mut got = burn::optim::GradientsParams::new();
    tape.register(&grads, &mut got);
    for (k, l) in ho.angle_proj.iter().enumerate() {
        let (w, g) = (to_vec(want.get::<2>(l.weight.id).unwrap()), to_vec(got.get::<2>(l.weight.id).unwrap()));
        let scale = w.iter().map(|x| x.abs()).fold(0.0, f32::max);
        let e = w.iter().zip(&g).map(|(x, y)| (x - y).abs()).fold(0.0, f32::max);
        assert!(scale > 0.0 && e <= 1e-4 * scale, "W_{k}: max error {e} of {scale}");
        let b = l.bias.as_ref().unwrap().id;
        let (w, g) = (to_vec(want.get::<1>(b).unwrap()), to_vec(got.get::<1>(b).unwrap()));
        let scale = w.iter().map(|x| x.abs()).fold(0.0, f32::max);
        let e = w.iter().zip(&g).map(|(x, y)| (x - y).abs()).fold(0.0, f32::max);
        assert!(scale > 0.0 && e <= 1e-4 * scale, "b_{k}: max error {e} of {scale}");
    }
}
