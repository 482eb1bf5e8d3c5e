//! The wgpu backend against flex (issue 14): inference with the small reference checkpoint on a
//! crop of a shared 3DMatch pair, and training steps from the same weights. CI runs these on
//! Mesa's lavapipe (a CPU Vulkan driver), so the crop is small. Without a Vulkan adapter they
//! skip with a message, unless `SGNET_REQUIRE_WGPU=1` (CI) makes that a failure.
#![cfg(feature = "wgpu")]

use burn::module::{Module, ModuleVisitor, Param};
use burn::optim::GradientsParams;
use burn::prelude::*;
use sgnet_geom::Rigid;
use sgnet_model::config::ModelConfig;
use sgnet_model::geotr::GeoTransformer;
use sgnet_model::nn::to_vec;
use sgnet_train::trainer::{adam, collate, pair_gradients, Sample, TrainConfig};

/// Whether a Vulkan driver is installed (Linux: an ICD manifest). Without one wgpu's automatic
/// choice falls back to OpenGL, which on Mesa's llvmpipe ran these tests for over 25 minutes and
/// then deadlocked in wgpu-hal's GL device: they need Vulkan (lavapipe) or a real GPU.
fn has_vulkan_driver() -> bool {
    if !cfg!(target_os = "linux") || std::env::var_os("VK_ICD_FILENAMES").is_some() {
        return true;
    }
    ["/usr/share/vulkan/icd.d", "/etc/vulkan/icd.d", "/usr/local/share/vulkan/icd.d"]
        .iter()
        .any(|d| std::fs::read_dir(d).is_ok_and(|mut e| e.next().is_some()))
}

/// The default wgpu adapter, if one answers a tiny computation.
fn wgpu_device() -> Option<Device> {
    let probe = std::panic::catch_unwind(|| {
        if !has_vulkan_driver() {
            return None;
        }
        let d = Device::wgpu(Default::default());
        let t = Tensor::<1>::from_floats([1.0, 2.0, 3.0], &d) * 2.0;
        (to_vec(t) == [2.0, 4.0, 6.0]).then_some(d)
    });
    match probe {
        Ok(Some(d)) => Some(d),
        _ if std::env::var_os("SGNET_REQUIRE_WGPU").is_some_and(|v| v == "1") => {
            panic!("SGNET_REQUIRE_WGPU=1 but no Vulkan wgpu adapter works (Debian: apt-get install mesa-vulkan-drivers libvulkan1)")
        }
        _ => {
            eprintln!(
                "skipping: no Vulkan wgpu adapter (Debian: apt-get install mesa-vulkan-drivers libvulkan1 for lavapipe)"
            );
            None
        }
    }
}

/// A few thousand points of each cloud of 3dm_kitchen_6to0: those within `r` of a point in the
/// overlap (the ref centroid), src taken where it lands there at the ground truth.
fn crop(s: &std::path::Path, r: f32) -> (Vec<[f32; 3]>, Vec<[f32; 3]>, Rigid) {
    let dir = s.join("data/pairs/3dm_kitchen_6to0_geotr");
    let ref_ = sgnet::read_cloud(dir.join("ref.npy")).unwrap();
    let src = sgnet::read_cloud(dir.join("src.npy")).unwrap();
    let gt = Rigid::from_rows(&sgnet_io::read_transform(dir.join("gt.txt")).unwrap());
    let n = ref_.len() as f32;
    let c = (0..3).map(|k| ref_.iter().map(|p| p[k]).sum::<f32>() / n).collect::<Vec<_>>();
    let near = |p: &[f32; 3]| (0..3).map(|k| (p[k] - c[k]).powi(2)).sum::<f32>() < r * r;
    let ref_crop: Vec<_> = ref_.iter().copied().filter(near).collect();
    let src_crop: Vec<_> = src.iter().copied().filter(|p| near(&gt.apply(p))).collect();
    (ref_crop, src_crop, gt)
}

fn angle_deg(a: &Rigid, b: &Rigid) -> f64 {
    let r = a.rotation.transpose() * b.rotation;
    ((r.trace() - 1.0) / 2.0).clamp(-1.0, 1.0).acos().to_degrees()
}

#[test]
fn wgpu_inference_equals_flex_on_a_crop_of_a_shared_pair() {
    let Some(s) = sgnet_io::shared_dir(env!("CARGO_MANIFEST_DIR")) else { return };
    let Some(gpu) = wgpu_device() else { return };
    let cfg = ModelConfig::load("small").unwrap();
    let ckpt = s.join("ref/small/small_model.pth.tar");
    let (ref_, src, _) = crop(&s, 0.9);
    eprintln!("crop: {} + {} points", ref_.len(), src.len());
    assert!((1000..8000).contains(&ref_.len()) && (1000..8000).contains(&src.len()));
    let run = |device: &Device| {
        let model = GeoTransformer::load(&cfg, &ckpt, device).unwrap();
        let t = std::time::Instant::now();
        let r = sgnet::pipeline::register(&model, &cfg, &ref_, &src, device).unwrap();
        eprintln!("{device:?}: {:.1} s, {} superpoint pairs", t.elapsed().as_secs_f64(), r.superpoint_pairs.len());
        r
    };
    let (a, b) = (run(&Device::flex()), run(&gpu));
    assert!(!a.superpoint_pairs.is_empty());
    assert_eq!(a.superpoint_pairs, b.superpoint_pairs, "the same superpoint correspondences");
    assert_eq!(a.ref_corr_points.len(), b.ref_corr_points.len());
    let da = angle_deg(&a.transform, &b.transform);
    let dt = (a.transform.translation - b.transform.translation).norm();
    assert!(da < 0.01 && dt < 1e-3, "transforms differ by {da}° and {dt} m");
}

/// The model's gradients on the host, parameter by parameter in the model's order (two loads of a
/// checkpoint give the same order but fresh parameter ids).
fn host_gradients(model: &GeoTransformer, grads: &GradientsParams) -> Vec<Option<Vec<f32>>> {
    struct Host<'a>(&'a GradientsParams, Vec<Option<Vec<f32>>>);
    impl ModuleVisitor for Host<'_> {
        fn visit_float<const D: usize>(&mut self, p: &Param<Tensor<D>>) {
            self.1.push(self.0.get::<D>(p.id).map(to_vec));
        }
    }
    let mut v = Host(grads, Vec::new());
    model.visit(&mut v);
    v.1
}

#[test]
fn wgpu_training_steps_equal_flex() {
    let Some(s) = sgnet_io::shared_dir(env!("CARGO_MANIFEST_DIR")) else { return };
    let Some(gpu) = wgpu_device() else { return };
    let cfg = ModelConfig::load("small").unwrap();
    let ckpt = s.join("ref/small/small_model.pth.tar");
    let (ref_points, src_points, gt) = crop(&s, 0.6);
    eprintln!("crop: {} + {} points", ref_points.len(), src_points.len());
    let sample = Sample { name: "crop".into(), ref_points, src_points, transform: gt };
    let pyr = collate(&cfg, &sample).unwrap();
    // a small rate: Adam moves every parameter by about lr whatever its gradient's size, so
    // rounding-level gradients of opposite sign on the two devices would move them apart by 2·lr
    let tcfg = TrainConfig { lr: 1e-5, ..Default::default() };
    let steps = |device: Device| {
        let device = device.autodiff();
        let mut model = GeoTransformer::load(&cfg, &ckpt, &device).unwrap();
        let mut optim = adam(&tcfg);
        let (mut losses, mut first) = (Vec::new(), None);
        for step in 0..3u64 {
            let (g, c, f, _) = pair_gradients(&model, &cfg, &sample, &pyr, step, &tcfg.circle, &device);
            losses.push((c, f));
            if step == 0 {
                first = Some(host_gradients(&model, &g));
            }
            model = optim.step(tcfg.lr, model, g);
        }
        (losses, first.unwrap())
    };
    let (la, ga) = steps(Device::flex());
    let (lb, gb) = steps(gpu);
    eprintln!("losses flex {la:?}\nlosses wgpu {lb:?}");
    assert_eq!(ga.len(), gb.len());
    // gaps relative to each parameter's largest gradient entry, floored at 1e-3 of the largest
    // over the model: biases ahead of a GroupNorm have gradients of rounding size only (the norm
    // removes their effect), where any relative gap is noise
    let top = ga.iter().flatten().flatten().fold(0f32, |m, v| m.max(v.abs()));
    let mut worst = (0f32, 0usize);
    for (i, (a, b)) in ga.iter().zip(&gb).enumerate() {
        let (Some(a), Some(b)) = (a, b) else {
            assert!(a.is_none() && b.is_none(), "parameter {i}: a gradient on one device only");
            continue;
        };
        let scale = a.iter().chain(b).fold(0f32, |m, v| m.max(v.abs())).max(1e-3 * top);
        let gap = a.iter().zip(b).fold(0f32, |m, (p, q)| m.max((p - q).abs())) / scale;
        if gap > worst.0 {
            worst = (gap, i);
        }
    }
    let with = ga.iter().filter(|g| g.is_some()).count();
    eprintln!("gradients: {with} parameters, worst relative gap {:.2e} (parameter {})", worst.0, worst.1);
    assert!(with > 50, "{with} parameters with gradients");
    assert!(worst.0 < 5e-3, "gradients differ by up to {} of their scale (parameter {})", worst.0, worst.1);
    for ((ca, fa), (cb, fb)) in la.iter().zip(&lb) {
        assert!((ca - cb).abs() <= 1e-4 * ca.abs().max(1.0), "coarse loss {ca} vs {cb}");
        assert!((fa - fb).abs() <= 1e-4 * fa.abs().max(1.0), "fine loss {fa} vs {fb}");
    }
}
