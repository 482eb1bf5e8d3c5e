//! Our own checkpoint format and the 5-stage (KITTI) architecture.

use burn::prelude::*;
use sgnet_model::config::ModelConfig;
use sgnet_model::geotr::GeoTransformer;
use sgnet_model::nn::to_vec;

#[test]
fn burnpack_roundtrip_keeps_every_output() {
    let Some(s) = sgnet_io::shared_dir(env!("CARGO_MANIFEST_DIR")) else { return };
    let device = Device::flex();
    let cfg = ModelConfig::load("small").unwrap();
    let a = GeoTransformer::load(&cfg, &s.join("ref/small/small_model.safetensors"), &device).unwrap();
    let dir = std::env::temp_dir().join(format!("sgnet-bpk-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let path = dir.join("small.bpk");
    a.save(&cfg, &path).unwrap();
    let b = GeoTransformer::load(&cfg, &path, &device).unwrap();
    let pair = s.join("data/pairs/3dm_kitchen_6to0_geotr");
    let r = sgnet_io::read_point_cloud(pair.join("ref.npy")).unwrap().points;
    let src = sgnet_io::read_point_cloud(pair.join("src.npy")).unwrap().points;
    let (pyr, _) = sgnet_geom::build_pyramid(&r, &src, &cfg.pyramid()).unwrap();
    let (oa, ob) = (a.forward(&cfg, &pyr, &device), b.forward(&cfg, &pyr, &device));
    assert_eq!(to_vec(oa.matching_scores.clone()), to_vec(ob.matching_scores), "bit-identical after save/load");
    assert_eq!(to_vec(oa.transformer.ref_feats_norm.clone()), to_vec(ob.transformer.ref_feats_norm));
    // safetensors in the official layout: same outputs after a round trip
    let st = dir.join("small.safetensors");
    b.save_safetensors(&cfg, &st).unwrap();
    let c = GeoTransformer::load(&cfg, &st, &device).unwrap();
    let oc = c.forward(&cfg, &pyr, &device);
    assert_eq!(to_vec(oa.matching_scores.clone()), to_vec(oc.matching_scores), "bit-identical via safetensors");
    assert_eq!(to_vec(oa.transformer.ref_feats_norm), to_vec(oc.transformer.ref_feats_norm));
    // the same key set as the official-layout reference file
    let keys = |p: &std::path::Path| {
        let b = std::fs::read(p).unwrap();
        let n = u64::from_le_bytes(b[..8].try_into().unwrap()) as usize;
        let h: serde_json::Value = serde_json::from_slice(&b[8..8 + n]).unwrap();
        let mut k: Vec<String> = h.as_object().unwrap().keys().filter(|k| *k != "__metadata__").cloned().collect();
        k.sort();
        k
    };
    assert_eq!(keys(&st), keys(&s.join("ref/small/small_model.safetensors")));
    // SGN modules round-trip too
    let scfg = ModelConfig::load("sgnet-small").unwrap();
    device.seed(3);
    let sg = GeoTransformer::new(&scfg, &device);
    let sp = dir.join("sgn.safetensors");
    sg.save_safetensors(&scfg, &sp).unwrap();
    let sg2 = GeoTransformer::load(&scfg, &sp, &device).unwrap();
    let (spyr, _) = sgnet_geom::build_pyramid(&r, &src, &scfg.pyramid()).unwrap();
    assert_eq!(
        to_vec(sg.forward(&scfg, &spyr, &device).matching_scores),
        to_vec(sg2.forward(&scfg, &spyr, &device).matching_scores)
    );
    // a truncated burnpack is an error, not a panic
    let bytes = std::fs::read(&path).unwrap();
    let cut = dir.join("cut.bpk");
    std::fs::write(&cut, &bytes[..bytes.len() / 2]).unwrap();
    assert!(GeoTransformer::load(&cfg, &cut, &device).is_err());
}

#[test]
fn kitti_architecture_runs_on_a_lidar_pair() {
    let Some(s) = sgnet_io::shared_dir(env!("CARGO_MANIFEST_DIR")) else { return };
    let device = Device::flex();
    device.seed(7);
    let mut cfg = ModelConfig::load("kitti").unwrap();
    // same 5-stage structure at CPU-test widths
    cfg.backbone.init_dim = 16;
    cfg.backbone.group_norm = 8;
    cfg.backbone.output_dim = 32;
    cfg.geotransformer.input_dim = 16 << 5;
    cfg.geotransformer.hidden_dim = 32;
    cfg.geotransformer.output_dim = 32;
    cfg.validate().unwrap();
    let model = GeoTransformer::new(&cfg, &device);
    let pair = s.join("data/pairs/smallgicp_source_to_target");
    let v = cfg.backbone.init_voxel_size as f32;
    let vox = |f: &str| {
        sgnet_geom::grid_subsample(&sgnet_io::read_point_cloud(pair.join(f)).unwrap().points, v, Default::default())
    };
    let (r, src) = (vox("tgt_xyz.ply"), vox("src_xyz.ply"));
    let (pyr, _) = sgnet_geom::build_pyramid(&r, &src, &cfg.pyramid()).unwrap();
    assert_eq!(pyr.points.len(), 5);
    let out = model.forward(&cfg, &pyr, &device);
    let [_, c] = out.backbone.feats_c.dims();
    assert_eq!(c, 16 << 5, "2048-d pattern: init_dim·2^5");
    assert_eq!(out.k, 128);
    let ms = to_vec(out.matching_scores);
    assert!(ms.iter().all(|x| x.is_finite()));
}

/// SPEC A20: SGN mode warm-started from GEO weights starts as the GEO network (AUG off, since
/// it moves the superpoints; HSE's zero input rows and the [I | 0] fusion change nothing).
#[test]
fn sgn_warm_start_from_geo_equals_geo() {
    let Some(s) = sgnet_io::shared_dir(env!("CARGO_MANIFEST_DIR")) else { return };
    let device = Device::flex();
    let gcfg = ModelConfig::load("small").unwrap();
    let w = s.join("ref/small/small_model.safetensors");
    let geo = GeoTransformer::load(&gcfg, &w, &device).unwrap();
    let mut scfg = ModelConfig::load("sgnet-small").unwrap();
    scfg.sgn.use_aug = false;
    assert!(GeoTransformer::load(&scfg, &w, &device).is_err(), "a strict SGN load of GEO weights must fail");
    device.seed(4);
    let sgn = GeoTransformer::warm_start_from_geo(&scfg, &w, &device).unwrap();
    let pair = s.join("data/pairs/3dm_kitchen_6to0_geotr");
    let r = sgnet_io::read_point_cloud(pair.join("ref.npy")).unwrap().points;
    let src = sgnet_io::read_point_cloud(pair.join("src.npy")).unwrap().points;
    let (pyr, _) = sgnet_geom::build_pyramid(&r, &src, &gcfg.pyramid()).unwrap();
    let (a, b) = (geo.forward(&gcfg, &pyr, &device), sgn.forward(&scfg, &pyr, &device));
    assert_eq!(a.node_corr.ref_indices, b.node_corr.ref_indices);
    assert_eq!(a.node_corr.src_indices, b.node_corr.src_indices);
    let (x, y) = (to_vec(a.matching_scores), to_vec(b.matching_scores));
    let worst = x.iter().zip(&y).filter(|(p, _)| **p > -1e11).map(|(p, q)| (p - q).abs()).fold(0f32, f32::max);
    eprintln!("warm-started SGN vs GEO: max |Δ matching score| {worst:.2e}");
    assert!(worst < 1e-4, "{worst}");
    // on an autodiff device the parameters are graph leaves (a training run starts from it)
    let ad = Device::flex().autodiff();
    let sgn_ad = GeoTransformer::warm_start_from_geo(&scfg, &w, &ad).unwrap();
    let out = sgn_ad.forward(&scfg, &pyr, &ad);
    let [nb, k1, _] = out.matching_scores.dims();
    let loss = out.matching_scores.slice([0..nb, 0..k1 - 1, 0..k1 - 1]).clamp_min(-50.0).sum();
    let grads = loss.backward();
    assert!(sgn_ad.transformer.in_proj.weight.val().grad(&grads).is_some());
}
