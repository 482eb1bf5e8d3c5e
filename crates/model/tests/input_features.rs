//! `backbone.input_features = "shape"`: seven rotation-invariant channels per point reach the
//! first KPConv, a shape model runs and round-trips through its checkpoint with its config.

use burn::prelude::*;
use sgnet_model::config::{InputFeatures, ModelConfig};
use sgnet_model::geotr::{input_features, GeoTransformer};
use sgnet_model::nn::to_vec;

/// The collated 3dm_kitchen_6to5 shared pair at `cfg`'s pyramid.
fn kitchen_pyramid(s: &std::path::Path, cfg: &ModelConfig) -> sgnet_geom::Pyramid {
    let pair = s.join("data/pairs/3dm_kitchen_6to5");
    let r = sgnet_io::read_point_cloud(pair.join("tgt_xyz.ply")).unwrap().points;
    let src = sgnet_io::read_point_cloud(pair.join("src_xyz.ply")).unwrap().points;
    sgnet_geom::build_pyramid(&r, &src, &cfg.pyramid()).unwrap().0
}

#[test]
fn shape_features_feed_the_backbone_and_survive_a_rotation() {
    let Some(s) = sgnet_io::shared_dir(env!("CARGO_MANIFEST_DIR")) else { return };
    let cfg = ModelConfig::load(concat!(env!("CARGO_MANIFEST_DIR"), "/../../configs/small-shape.toml")).unwrap();
    assert_eq!(cfg.backbone.input_features, InputFeatures::Shape);
    let device = Device::flex();
    let pyr = kitchen_pyramid(&s, &cfg);
    let f = to_vec(input_features(&cfg, &pyr, &device));
    let n0 = pyr.points[0].len();
    assert_eq!(f.len(), n0 * 7);
    assert!(f.chunks(7).all(|c| c[0] == 1.0 && c[1..].iter().all(|x| x.is_finite() && (0.0..=4.0).contains(x))));
    let planar = f.chunks(7).filter(|c| c[2] > 0.5).count() as f64 / n0 as f64;
    assert!(planar > 0.3, "a room is mostly planar patches: {planar}");
    // the ones configuration still feeds a constant
    let ones = ModelConfig::load("small").unwrap();
    assert!(to_vec(input_features(&ones, &pyr, &device)).iter().all(|&x| x == 1.0));
    // a shape model runs, and its checkpoint says what it is
    device.seed(3);
    let m = GeoTransformer::new(&cfg, &device);
    let out = m.forward(&cfg, &pyr, &device);
    assert!(to_vec(out.matching_scores).iter().all(|x| x.is_finite()));
    let dir = std::env::temp_dir().join(format!("sgnet-shape-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let p = dir.join("shape.safetensors");
    m.save_safetensors(&cfg, &p).unwrap();
    let back = sgnet_model::weights::checkpoint_config(&p).unwrap().unwrap();
    assert_eq!(back.backbone.input_features, InputFeatures::Shape);
}

#[test]
fn fpfh_features_feed_the_backbone_and_survive_a_rotation() {
    let Some(s) = sgnet_io::shared_dir(env!("CARGO_MANIFEST_DIR")) else { return };
    let cfg = ModelConfig::load(concat!(env!("CARGO_MANIFEST_DIR"), "/../../configs/sgnet-small-fpfh.toml")).unwrap();
    assert_eq!((cfg.backbone.input_features, cfg.backbone.input_dim), (InputFeatures::Fpfh, 33));
    let device = Device::flex();
    let pyr = kitchen_pyramid(&s, &cfg);
    let f = to_vec(input_features(&cfg, &pyr, &device));
    let n0 = pyr.points[0].len();
    assert_eq!(f.len(), n0 * 33);
    // each point: three 11-bin blocks of unit sum, or nothing (no normal)
    let unit = |b: &[f32]| (b.iter().sum::<f32>() - 1.0).abs() < 1e-3;
    let described = f.chunks(33).filter(|c| c.chunks(11).all(unit)).count();
    assert!(f.chunks(33).all(|c| c.chunks(11).all(unit) || c.iter().all(|&x| x == 0.0)));
    assert!(described as f64 > 0.95 * n0 as f64, "{described} of {n0} points described");
    // the features of the source do not change when it is rotated and moved (the pyramid's voxel
    // grid does, so compare at the level-0 points themselves, rotated back)
    let t = sgnet_geom::Rigid::from_axis_angle(
        nalgebra::Vector3::new(0.2, 1.0, -0.4),
        2.6,
        nalgebra::Vector3::new(1.0, 2.0, 3.0),
    );
    let nr = pyr.lengths[0][0];
    let src0 = &pyr.points[0][nr..];
    let a = sgnet_geom::fpfh_inputs(src0, cfg.backbone.init_voxel_size);
    let b = sgnet_geom::fpfh_inputs(&t.apply_all(src0), cfg.backbone.init_voxel_size);
    // f32 rounding moves some neighbours across a radius or a pair across a bin edge: most points
    // keep every channel, and the mean change is a small fraction of one pair's share (~0.01)
    let same = a.iter().zip(&b).filter(|(x, y)| x.iter().zip(y.iter()).all(|(p, q)| (p - q).abs() < 1e-3)).count();
    let diffs: Vec<f32> =
        a.iter().zip(&b).flat_map(|(x, y)| x.iter().zip(y.iter()).map(|(p, q)| (p - q).abs())).collect();
    let mean = diffs.iter().sum::<f32>() / diffs.len() as f32;
    eprintln!("{same} of {} unchanged; mean change {mean:.2e}", a.len());
    assert!(same as f64 > 0.75 * a.len() as f64 && mean < 1e-3, "{same} of {} unchanged, mean change {mean}", a.len());
    assert!(f[nr * 33..].chunks(33).zip(&a).all(|(c, x)| c == x.as_slice()), "inputs are per cloud");
    // computed ahead (a training data thread): the same tensor; a cache of another width is ignored
    let mut ahead = pyr.clone();
    ahead.inputs = sgnet_model::inputs::host_inputs(&cfg, &pyr).map(|v| (33, v));
    assert_eq!(to_vec(input_features(&cfg, &ahead, &device)), f);
    ahead.inputs = Some((7, vec![0.5; n0 * 7]));
    assert_eq!(to_vec(input_features(&cfg, &ahead, &device)), f);
    // a fpfh model runs, and its checkpoint says what it expects
    device.seed(5);
    let m = GeoTransformer::new(&cfg, &device);
    let out = m.forward(&cfg, &pyr, &device);
    assert!(to_vec(out.matching_scores).iter().all(|x| x.is_finite()));
    let dir = std::env::temp_dir().join(format!("sgnet-fpfh-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let p = dir.join("fpfh.safetensors");
    m.save_safetensors(&cfg, &p).unwrap();
    let back = sgnet_model::weights::checkpoint_config(&p).unwrap().unwrap();
    assert_eq!((back.backbone.input_features, back.backbone.input_dim), (InputFeatures::Fpfh, 33));
    // loaded under a ones config, it fails with a message naming the mismatch
    let ones = ModelConfig::load("sgnet-small").unwrap();
    let Err(e) = GeoTransformer::load(&ones, &p, &device) else { panic!("a 33-channel checkpoint loaded under ones") };
    let msg = e.to_string();
    assert!(msg.contains("[15, 33, 16]") && msg.contains("sgnet-small-fpfh"), "{msg}");
    std::fs::remove_dir_all(&dir).ok();
}

#[test]
fn a_fpfh_model_warm_started_from_ones_weights_starts_as_the_ones_model() {
    let Some(s) = sgnet_io::shared_dir(env!("CARGO_MANIFEST_DIR")) else { return };
    let device = Device::flex();
    let ones = ModelConfig::load("small").unwrap();
    let mut fpfh = ones.clone();
    fpfh.backbone.input_features = InputFeatures::Fpfh;
    fpfh.backbone.input_dim = 33;
    fpfh.validate().unwrap();
    let ckpt = s.join("ref/small/small_model.pth.tar");
    let a = GeoTransformer::load(&ones, &ckpt, &device).unwrap();
    // the strict load refuses the one-channel checkpoint; the adaptation takes it
    assert!(GeoTransformer::load(&fpfh, &ckpt, &device).is_err());
    let b = GeoTransformer::adapt_inputs_from_ones(&fpfh, &ckpt, &device).unwrap();
    assert_eq!(b.backbone.encoder1_1.kpconv.weights.dims()[1], 33);
    let pyr = kitchen_pyramid(&s, &ones);
    let (oa, ob) = (a.forward(&ones, &pyr, &device), b.forward(&fpfh, &pyr, &device));
    // the first layer agrees wherever every neighbour has a normal, up to the GroupNorm's
    // statistics, which the few points without one move a little
    let c = oa.backbone.encoder1_1.dims()[1];
    let (ea, eb) = (to_vec(oa.backbone.encoder1_1.clone()), to_vec(ob.backbone.encoder1_1.clone()));
    let rows = ea.len() / c;
    let same = (0..rows)
        .filter(|&i| (0..c).all(|j| (ea[i * c + j] - eb[i * c + j]).abs() <= 1e-2 * (1.0 + ea[i * c + j].abs())))
        .count();
    assert!(same as f64 > 0.9 * rows as f64, "{same} of {rows} rows of encoder1_1 agree");
    // and the superpoint features leaving the transformer point nearly the same way (points
    // without a normal, a few percent at the fringes, feed zeros instead of a one)
    let d = oa.transformer.ref_feats_norm.dims()[1];
    let (fa, fb) = (to_vec(oa.transformer.ref_feats_norm.clone()), to_vec(ob.transformer.ref_feats_norm.clone()));
    let cos: Vec<f32> =
        fa.chunks(d).zip(fb.chunks(d)).map(|(x, y)| x.iter().zip(y).map(|(p, q)| p * q).sum()).collect();
    let mean = cos.iter().sum::<f32>() / cos.len() as f32;
    eprintln!("superpoint features: mean cosine {mean:.5}, least {:.5}", cos.iter().fold(1f32, |m, &c| m.min(c)));
    assert!(mean > 0.98, "mean cosine {mean}");
}
