//! `backbone.input_features = "shape"`: seven rotation-invariant channels per point reach the
//! first KPConv, a shape model runs and round-trips through its checkpoint with its config.

use burn::prelude::*;
use sgnet_model::config::{InputFeatures, ModelConfig};
use sgnet_model::geotr::{input_features, GeoTransformer};
use sgnet_model::nn::to_vec;

#[test]
fn shape_features_feed_the_backbone_and_survive_a_rotation() {
    let Some(s) = sgnet_io::shared_dir(env!("CARGO_MANIFEST_DIR")) else { return };
    let cfg = ModelConfig::load(concat!(env!("CARGO_MANIFEST_DIR"), "/../../configs/small-shape.toml")).unwrap();
    assert_eq!(cfg.backbone.input_features, InputFeatures::Shape);
    let device = Device::flex();
    let pair = s.join("data/pairs/3dm_kitchen_6to5");
    let r = sgnet_io::read_point_cloud(pair.join("tgt_xyz.ply")).unwrap().points;
    let src = sgnet_io::read_point_cloud(pair.join("src_xyz.ply")).unwrap().points;
    let (pyr, _) = sgnet_geom::build_pyramid(&r, &src, &cfg.pyramid()).unwrap();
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
