//! Loss values and gradients against shared/ref/ops/losses (SPEC §8), ≤ 1e-5.

use burn::prelude::*;
use sgnet_io::npy::read_npy;
use sgnet_model::nn::{float_tensor, to_vec};
use sgnet_train::losses::{coarse_matching_loss, fine_matching_loss, CircleLossConfig};

const TOL: f32 = 1e-5;

fn close(name: &str, a: &[f32], b: &[f32]) {
    assert_eq!(a.len(), b.len(), "{name}");
    let e = a.iter().zip(b).map(|(x, y)| (x - y).abs() / (1.0 + y.abs())).fold(0.0, f32::max);
    eprintln!("{name}: {e:.3e}");
    assert!(e <= TOL, "{name}: {e}");
}

#[test]
fn losses_and_gradients_match_reference() {
    let Some(s) = sgnet_io::shared_dir(env!("CARGO_MANIFEST_DIR")) else { return };
    let d = s.join("ref/ops/losses");
    let arr = |f: &str| read_npy(&d.join(f)).unwrap();
    let device = Device::flex().autodiff();
    let t2 = |f: &str| {
        let a = arr(f);
        float_tensor(a.to_f32_vec(), [a.shape[0], a.shape[1]], &device).require_grad()
    };
    let (rf, sf) = (t2("c_ref_feats.npy"), t2("c_src_feats.npy"));
    let idx = arr("c_gt_node_corr_indices.npy").to_i64_vec();
    let gr: Vec<u32> = idx.iter().step_by(2).map(|&x| x as u32).collect();
    let gs: Vec<u32> = idx.iter().skip(1).step_by(2).map(|&x| x as u32).collect();
    let ov = arr("c_gt_node_corr_overlaps.npy").to_f32_vec();
    let loss = coarse_matching_loss(rf.clone(), sf.clone(), &gr, &gs, &ov, &CircleLossConfig::default());
    close("coarse loss", &to_vec(loss.clone()), &arr("c_loss.npy").to_f32_vec());
    let g = loss.backward();
    close("d coarse / d ref_feats", &to_vec(rf.grad(&g).unwrap()), &arr("c_grad_ref_feats.npy").to_f32_vec());
    close("d coarse / d src_feats", &to_vec(sf.grad(&g).unwrap()), &arr("c_grad_src_feats.npy").to_f32_vec());

    let ms = arr("f_matching_scores.npy");
    let scores = float_tensor(ms.to_f32_vec(), [ms.shape[0], ms.shape[1], ms.shape[2]], &device).require_grad();
    let pts = |f: &str| arr(f).to_f32_vec().chunks(3).map(|c| [c[0], c[1], c[2]]).collect::<Vec<_>>();
    let t = arr("f_transform.npy").to_f64_vec();
    let rows: [[f64; 4]; 4] = std::array::from_fn(|i| std::array::from_fn(|j| t[i * 4 + j]));
    let loss = fine_matching_loss(
        scores.clone(),
        &pts("f_ref_node_corr_knn_points.npy"),
        &pts("f_src_node_corr_knn_points.npy"),
        &arr("f_ref_node_corr_knn_masks.npy").to_bool_vec(),
        &arr("f_src_node_corr_knn_masks.npy").to_bool_vec(),
        &sgnet_geom::Rigid::from_rows(&rows),
        0.05,
    );
    close("fine loss", &to_vec(loss.clone()), &arr("f_loss.npy").to_f32_vec());
    let g = loss.backward();
    close(
        "d fine / d matching_scores",
        &to_vec(scores.grad(&g).unwrap()),
        &arr("f_grad_matching_scores.npy").to_f32_vec(),
    );
}
