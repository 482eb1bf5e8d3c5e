//! GEO-mode parity with the official implementation on shared/ref/small (SPEC §11.2): the saved
//! collated pyramid goes in, every saved intermediate must come out within shared/ref/README.md's
//! tolerances.

use burn::prelude::*;
use sgnet_geom::{NeighborMatrix, Pyramid};
use sgnet_io::npy::read_npy;
use sgnet_model::backbone::{BatchTensors, KpConvFpn};
use sgnet_model::config::ModelConfig;
use sgnet_model::nn::to_vec;
use std::path::{Path, PathBuf};

/// shared/ref/README.md: features of a float32 port agree to "about 1e-5 absolute, or relative
/// 1e-5". Measured here: mean |a − b| ~ 4e-7 everywhere, with a few ill-conditioned rows (a
/// near-zero GroupNorm variance downstream) reaching 3e-5. Bound: |a − b| ≤ FEATURE_TOL·(1 + |b|)
/// on every entry and a mean error under MEAN_TOL.
const FEATURE_TOL: f32 = 5e-5;
const MEAN_TOL: f32 = 1e-6;

fn small_dir() -> Option<PathBuf> {
    sgnet_io::shared_dir(env!("CARGO_MANIFEST_DIR")).map(|s| s.join("ref/small"))
}

fn matrix(p: &Path, shadow: usize) -> NeighborMatrix {
    let a = read_npy(p).unwrap();
    let (rows, cols) = (a.shape[0], a.shape[1]);
    NeighborMatrix { rows, cols, shadow: shadow as u32, data: a.to_i64_vec().into_iter().map(|v| v as u32).collect() }
}

/// The reference's collated batch as our Pyramid.
fn ref_pyramid(d: &Path) -> Pyramid {
    let mut points = Vec::new();
    let mut lengths = Vec::new();
    for l in 0..4 {
        points.push(read_npy(&d.join(format!("in_points_{l}.npy"))).unwrap().to_points().unwrap());
        let len = read_npy(&d.join(format!("in_lengths_{l}.npy"))).unwrap().to_i64_vec();
        lengths.push([len[0] as usize, len[1] as usize]);
    }
    let n = |l: usize| points[l].len();
    Pyramid {
        neighbors: (0..4).map(|l| matrix(&d.join(format!("in_neighbors_{l}.npy")), n(l))).collect(),
        subsampling: (0..3).map(|l| matrix(&d.join(format!("in_subsampling_{l}.npy")), n(l))).collect(),
        upsampling: (0..3).map(|l| matrix(&d.join(format!("in_upsampling_{l}.npy")), n(l + 1))).collect(),
        points,
        lengths,
        inputs: None,
        salient: None,
    }
}

fn assert_close(name: &str, got: Vec<f32>, want: &Path, tol: f32) {
    let w = read_npy(want).unwrap();
    let w = w.to_f32_vec();
    assert_eq!(got.len(), w.len(), "{name}: size");
    let (mut worst, mut at, mut abs) = (0f32, 0usize, 0f32);
    for (i, (a, b)) in got.iter().zip(&w).enumerate() {
        let e = (a - b).abs() / (1.0 + b.abs());
        abs = abs.max((a - b).abs());
        if e > worst || e.is_nan() {
            worst = e;
            at = i;
        }
    }
    let mean = got.iter().zip(&w).map(|(a, b)| (a - b).abs()).sum::<f32>() / w.len().max(1) as f32;
    eprintln!("{name}: max abs error {abs:.3e}, max scaled error {worst:.3e}, mean abs error {mean:.3e}");
    assert!(mean <= MEAN_TOL, "{name}: mean abs error {mean}");
    if std::env::var("SGNET_DEBUG_PARITY").is_ok() {
        let cols = w.len() / read_npy(want).unwrap().shape[0];
        let mut e: Vec<(f32, usize)> = got.iter().zip(&w).enumerate().map(|(i, (a, b))| ((a - b).abs(), i)).collect();
        e.sort_by(|a, b| b.0.total_cmp(&a.0));
        let rows: Vec<(usize, usize, f32)> = e.iter().take(12).map(|&(x, i)| (i / cols, i % cols, x)).collect();
        let mean: f32 = e.iter().map(|x| x.0).sum::<f32>() / e.len() as f32;
        eprintln!("  worst (row, col, err): {rows:?}; mean abs err {mean:.3e}");
    }
    assert!(worst <= tol, "{name}: scaled error {worst} at {at} ({} vs {})", got[at], w[at]);
}

#[test]
fn backbone_matches_reference() {
    let Some(d) = small_dir() else { return };
    let device = Device::flex();
    let cfg = ModelConfig::load("small").unwrap();
    let mut bb = KpConvFpn::new(&cfg.backbone, &device);
    sgnet_model::weights::load_into(&mut bb, &d.join("small_model.pth.tar"), Some("backbone."), "small").unwrap();
    let pyr = ref_pyramid(&d);
    let bt = BatchTensors::new(&pyr, &device);
    let feats = Tensor::<2>::ones([pyr.points[0].len(), 1], &device);
    let out = bb.forward(feats, &bt);
    assert_close("encoder1_1", to_vec(out.encoder1_1), &d.join("bb_encoder1_1.npy"), FEATURE_TOL);
    assert_close("encoder1_2", to_vec(out.stages[0].clone()), &d.join("bb_encoder1_2.npy"), FEATURE_TOL);
    assert_close("encoder2_3", to_vec(out.stages[1].clone()), &d.join("bb_encoder2_3.npy"), FEATURE_TOL);
    assert_close("encoder3_3", to_vec(out.stages[2].clone()), &d.join("bb_encoder3_3.npy"), FEATURE_TOL);
    assert_close("feats_c", to_vec(out.feats_c), &d.join("bb_feats_list_2.npy"), FEATURE_TOL);
    assert_close("decoder3", to_vec(out.decoders[0].clone()), &d.join("bb_feats_list_1.npy"), FEATURE_TOL);
    assert_close("feats_f", to_vec(out.feats_f), &d.join("bb_feats_list_0.npy"), FEATURE_TOL);
}

fn rows(v: Vec<f32>, cols: usize, range: std::ops::Range<usize>) -> Vec<f32> {
    v[range.start * cols..range.end * cols].to_vec()
}

#[test]
fn transformer_matches_reference() {
    let Some(d) = small_dir() else { return };
    let device = Device::flex();
    let cfg = ModelConfig::load("small").unwrap();
    let mut tr = sgnet_model::transformer::GeometricTransformer::new(&cfg.geotransformer, &device);
    sgnet_model::weights::load_into(&mut tr, &d.join("small_model.pth.tar"), Some("transformer."), "small").unwrap();
    let pts = read_npy(&d.join("in_points_3.npy")).unwrap().to_points().unwrap();
    let len = read_npy(&d.join("in_lengths_3.npy")).unwrap().to_i64_vec();
    let (nr, ns) = (len[0] as usize, len[1] as usize);
    let fc = read_npy(&d.join("bb_feats_list_2.npy")).unwrap();
    let c = fc.shape[1];
    let fc = fc.to_f32_vec();
    let rf = sgnet_model::nn::float_tensor(rows(fc.clone(), c, 0..nr), [nr, c], &device);
    let sf = sgnet_model::nn::float_tensor(rows(fc, c, nr..nr + ns), [ns, c], &device);
    let out = tr.forward(&pts[..nr], &pts[nr..], rf, sf);
    assert_close("tr_ref_feats_raw", to_vec(out.ref_feats), &d.join("tr_ref_feats_raw.npy"), FEATURE_TOL);
    assert_close("tr_src_feats_raw", to_vec(out.src_feats), &d.join("tr_src_feats_raw.npy"), FEATURE_TOL);
    assert_close("ref_feats_c", to_vec(out.ref_feats_norm), &d.join("ref_feats_c.npy"), FEATURE_TOL);
    assert_close("src_feats_c", to_vec(out.src_feats_norm), &d.join("src_feats_c.npy"), FEATURE_TOL);
}

fn bools(p: &Path) -> Vec<bool> {
    read_npy(p).unwrap().to_bool_vec()
}

fn set_of(points: &[[f32; 3]]) -> Vec<(u32, u32, u32)> {
    let mut v: Vec<(u32, u32, u32)> = points.iter().map(|p| (p[0].to_bits(), p[1].to_bits(), p[2].to_bits())).collect();
    v.sort_unstable();
    v
}

fn pts3(v: Vec<f32>) -> Vec<[f32; 3]> {
    v.chunks(3).map(|c| [c[0], c[1], c[2]]).collect()
}

/// The full inference path on the saved pyramid, with either checkpoint format.
fn full_pipeline(weights: &str) {
    let Some(d) = small_dir() else { return };
    let device = Device::flex();
    let cfg = ModelConfig::load("small").unwrap();
    let model = sgnet_model::geotr::GeoTransformer::load(&cfg, &d.join(weights), &device).unwrap();
    let pyr = ref_pyramid(&d);
    let out = model.forward(&cfg, &pyr, &device);
    let k = out.k;

    // partitions: masks exact, patch members as sets (SPEC §11.2: near-tied distances reorder slots)
    for (name, p) in [("ref", &out.ref_partition), ("src", &out.src_partition)] {
        assert_eq!(p.node_masks, bools(&d.join(format!("{name}_node_masks.npy"))), "{name} node masks");
        assert_eq!(p.knn_masks, bools(&d.join(format!("{name}_node_knn_masks.npy"))), "{name} knn masks");
        let want = read_npy(&d.join(format!("{name}_node_knn_indices.npy"))).unwrap().to_i64_vec();
        for j in 0..p.num_nodes() {
            let mut a: Vec<i64> = p.knn_indices[j * k..(j + 1) * k].iter().map(|&x| x as i64).collect();
            let mut b = want[j * k..(j + 1) * k].to_vec();
            a.sort_unstable();
            b.sort_unstable();
            assert_eq!(a, b, "{name} patch {j}");
        }
    }
    // GT patch correspondences (diagnostic; the inference path above never used the pose)
    let [nr_c, _] = pyr.lengths[3];
    let [nr_f, _] = pyr.lengths[1];
    let t = read_npy(&d.join("in_transform.npy")).unwrap().to_f64_vec();
    let rows: [[f64; 4]; 4] = std::array::from_fn(|i| std::array::from_fn(|j| t[i * 4 + j]));
    let gt = sgnet_model::matching::gt_node_correspondences(
        &pyr.points[3][..nr_c],
        &pyr.points[3][nr_c..],
        &out.ref_partition,
        &out.src_partition,
        &pyr.points[1][..nr_f],
        &pyr.points[1][nr_f..],
        &sgnet_geom::Rigid::from_rows(&rows),
        cfg.matching.ground_truth_matching_radius as f32,
    );
    let want = read_npy(&d.join("gt_node_corr_indices.npy")).unwrap().to_i64_vec();
    let want_o = read_npy(&d.join("gt_node_corr_overlaps.npy")).unwrap().to_f32_vec();
    let mut ours: Vec<(i64, i64, i32)> = (0..gt.ref_indices.len())
        .map(|i| (gt.ref_indices[i] as i64, gt.src_indices[i] as i64, (gt.overlaps[i] * 1e4).round() as i32))
        .collect();
    let mut theirs: Vec<(i64, i64, i32)> =
        (0..want_o.len()).map(|i| (want[2 * i], want[2 * i + 1], (want_o[i] * 1e4).round() as i32)).collect();
    ours.sort_unstable();
    theirs.sort_unstable();
    // The pose is applied in f64 here and in f32 (BLAS) there: a patch point at exactly τ can flip,
    // moving one overlap a little. Same pairs; overlaps equal but for ≤ 1% of them, within 0.05.
    let key = |v: &[(i64, i64, i32)]| v.iter().map(|x| (x.0, x.1)).collect::<Vec<_>>();
    assert_eq!(key(&ours), key(&theirs), "GT node correspondence pairs");
    let moved: Vec<_> = ours.iter().zip(&theirs).filter(|(a, b)| a.2 != b.2).collect();
    eprintln!("GT overlaps differing (boundary points): {moved:?}");
    assert!(moved.len() * 100 <= ours.len() && moved.iter().all(|(a, b)| (a.2 - b.2).abs() <= 500), "{moved:?}");

    // superpoint correspondences: the same (ref, src) pairs with the same score sequence. Two pairs
    // whose scores tie to within the feature tolerance may trade places (the top-k order of near-ties
    // is unspecified, ref/README.md trap 3; seen with AVX-512 GEMMs): `slot[p]` is the reference's
    // position of our p-th pair, and every trade must be between near-tied scores.
    let want_r = read_npy(&d.join("ref_node_corr_indices.npy")).unwrap().to_i64_vec();
    let want_s = read_npy(&d.join("src_node_corr_indices.npy")).unwrap().to_i64_vec();
    let want_sc = read_npy(&d.join("node_corr_scores.npy")).unwrap().to_f32_vec();
    let nc = &out.node_corr;
    assert_eq!(nc.ref_indices.len(), want_r.len(), "number of superpoint correspondences");
    for (a, b) in nc.scores.iter().zip(&want_sc) {
        assert!((a - b).abs() <= FEATURE_TOL * (1.0 + b.abs()), "node score {a} vs {b}");
    }
    let mut taken = vec![false; want_r.len()];
    let slot: Vec<usize> = (0..nc.ref_indices.len())
        .map(|p| {
            let pair = (nc.ref_indices[p] as i64, nc.src_indices[p] as i64);
            let q = (0..want_r.len())
                .find(|&q| !taken[q] && (want_r[q], want_s[q]) == pair)
                .unwrap_or_else(|| panic!("superpoint pair {pair:?} (position {p}) is not the reference's"));
            taken[q] = true;
            let (a, b) = (nc.scores[p], want_sc[q]);
            assert!((a - b).abs() <= 2.0 * FEATURE_TOL * (1.0 + b.abs()), "pair {pair:?} moved {p} → {q}: {a} vs {b}");
            q
        })
        .collect();
    let moved = (0..slot.len()).filter(|&p| slot[p] != p).count();
    eprintln!("superpoint correspondences trading places between near-tied scores: {moved}");
    assert!(moved * 50 <= slot.len(), "{moved} of {} superpoint correspondences reordered", slot.len());

    // Sinkhorn output: per patch pair, map our slots to the reference's by point identity
    let ms = to_vec(out.matching_scores.clone());
    let want_ms = read_npy(&d.join("matching_scores.npy")).unwrap().to_f32_vec();
    let want_rp = pts3(read_npy(&d.join("ref_node_corr_knn_points.npy")).unwrap().to_f32_vec());
    let want_sp = pts3(read_npy(&d.join("src_node_corr_knn_points.npy")).unwrap().to_f32_vec());
    let want_rm = bools(&d.join("ref_node_corr_knn_masks.npy"));
    let want_sm = bools(&d.join("src_node_corr_knn_masks.npy"));
    let b = out.node_corr.ref_indices.len();
    let k1 = k + 1;
    let mut worst = 0f32;
    for p in 0..b {
        let q = slot[p];
        assert_eq!(
            set_of(&out.ref_knn_points[p * k..(p + 1) * k]),
            set_of(&want_rp[q * k..(q + 1) * k]),
            "ref patch {p}"
        );
        assert_eq!(
            set_of(&out.src_knn_points[p * k..(p + 1) * k]),
            set_of(&want_sp[q * k..(q + 1) * k]),
            "src patch {p}"
        );
        let map = |ours: &[[f32; 3]], mo: &[bool], theirs: &[[f32; 3]], mt: &[bool]| -> Vec<Option<usize>> {
            (0..k)
                .map(|i| {
                    if mo[p * k + i] {
                        (0..k).find(|&j| mt[q * k + j] && theirs[q * k + j] == ours[p * k + i])
                    } else {
                        None
                    }
                })
                .collect()
        };
        let rmap = map(&out.ref_knn_points, &out.ref_knn_masks, &want_rp, &want_rm);
        let smap = map(&out.src_knn_points, &out.src_knn_masks, &want_sp, &want_sm);
        for i in 0..k1 {
            let ti = if i == k { Some(k) } else { rmap[i] };
            for j in 0..k1 {
                let tj = if j == k { Some(k) } else { smap[j] };
                if let (Some(ti), Some(tj)) = (ti, tj) {
                    let a = ms[(p * k1 + i) * k1 + j];
                    let w = want_ms[(q * k1 + ti) * k1 + tj];
                    worst = worst.max((a - w).abs() / (1.0 + w.abs()));
                }
            }
        }
    }
    eprintln!("matching_scores (valid entries, slot-matched): max scaled error {worst:.3e}");
    assert!(worst <= FEATURE_TOL, "matching scores {worst}");

    // LGR: the same dense correspondences (as a set) and transform
    let mut scores = Vec::with_capacity(b * k * k);
    for p in 0..b {
        for i in 0..k {
            scores.extend_from_slice(&ms[(p * k1 + i) * k1..(p * k1 + i) * k1 + k]);
        }
    }
    let pairs = sgnet_reg::PatchPairs {
        b,
        k_ref: k,
        k_src: k,
        ref_points: &out.ref_knn_points,
        src_points: &out.src_knn_points,
        ref_masks: &out.ref_knn_masks,
        src_masks: &out.src_knn_masks,
        log_scores: &scores,
    };
    let fm = &cfg.fine_matching;
    let lgr_cfg = sgnet_reg::LgrConfig {
        topk: fm.topk,
        acceptance_radius: fm.acceptance_radius,
        mutual: fm.mutual,
        confidence_threshold: fm.confidence_threshold,
        correspondence_threshold: fm.correspondence_threshold,
        correspondence_limit: fm.correspondence_limit,
        num_refinement_steps: fm.num_refinement_steps,
    };
    let lgr = sgnet_reg::local_to_global_registration(&pairs, &lgr_cfg);
    let want_rc = pts3(read_npy(&d.join("ref_corr_points.npy")).unwrap().to_f32_vec());
    let want_sc = pts3(read_npy(&d.join("src_corr_points.npy")).unwrap().to_f32_vec());
    let pairs_of = |r: &[[f32; 3]], s: &[[f32; 3]]| {
        let mut v: Vec<_> = r.iter().zip(s).map(|(a, b)| (a.map(f32::to_bits), b.map(f32::to_bits))).collect();
        v.sort_unstable();
        v
    };
    assert_eq!(lgr.ref_corr_points.len(), want_rc.len(), "number of dense correspondences");
    assert_eq!(
        pairs_of(&lgr.ref_corr_points, &lgr.src_corr_points),
        pairs_of(&want_rc, &want_sc),
        "dense correspondences"
    );
    let want_t = read_npy(&d.join("estimated_transform.npy")).unwrap().to_f64_vec();
    let t = lgr.transform.to_rows();
    let te = (0..16).map(|i| (t[i / 4][i % 4] - want_t[i]).abs()).fold(0.0, f64::max);
    eprintln!("estimated_transform max abs error {te:.3e}");
    assert!(te <= 1e-5, "transform error {te}");
}

#[test]
fn full_pipeline_from_pth_tar() {
    full_pipeline("small_model.pth.tar");
}

#[test]
fn full_pipeline_from_safetensors() {
    full_pipeline("small_model.safetensors");
}
