//! The facade end to end: configuration from the checkpoint, the reference pose through
//! `Registrar`, typed errors for bad input and mismatched checkpoints.

use sgnet::{Error, Registrar};

fn rotation_angle_deg(a: &[[f64; 4]; 4], b: &[[f64; 4]; 4]) -> f64 {
    let mut tr = 0.0;
    for i in 0..3 {
        for k in 0..3 {
            tr += a[k][i] * b[k][i];
        }
    }
    ((tr - 1.0) / 2.0).clamp(-1.0, 1.0).acos().to_degrees()
}

#[test]
fn the_small_reference_checkpoint_gives_the_reference_pose() {
    let Some(s) = sgnet_io::shared_dir(env!("CARGO_MANIFEST_DIR")) else { return };
    let pair = s.join("data/pairs/3dm_kitchen_6to0_geotr");
    let reg = Registrar::builder()
        .weights(s.join("ref/small/small_model.pth.tar"))
        .method(sgnet::Method::Sgnet)
        .build()
        .unwrap();
    assert_eq!(reg.config().name, "small", "an official-layout file without metadata is identified by its keys");
    let src = sgnet::read_cloud(pair.join("src.npy")).unwrap();
    let tgt = sgnet::read_cloud(pair.join("ref.npy")).unwrap();
    let res = reg.register(&src, &tgt).unwrap();
    let want = sgnet_io::read_transform(s.join("ref/small/estimated_transform.npy")).unwrap();
    let t = res.matrix();
    assert!(rotation_angle_deg(&t, &want) < 0.02);
    let dt = (0..3).map(|i| (t[i][3] - want[i][3]).powi(2)).sum::<f64>().sqrt();
    assert!(dt < 1e-3, "{dt}");
    assert!(!res.status.is_ok() && res.status.reason().unwrap().contains("confidence"));
    assert_eq!(res.src_corr_points.len(), res.tgt_corr_points.len());
    assert!(res.timings.total > 0.0 && res.scale == 1.0);
}

#[test]
fn checkpoints_carry_their_configuration() {
    let Some(s) = sgnet_io::shared_dir(env!("CARGO_MANIFEST_DIR")) else { return };
    let dir = std::env::temp_dir().join(format!("sgnet-facade-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let loaded =
        sgnet::load_model(Some(&s.join("ref/small/small_model.pth.tar")), None, &burn::prelude::Device::flex())
            .unwrap();
    for name in ["w.safetensors", "w.bpk"] {
        let p = dir.join(name);
        if name.ends_with(".bpk") {
            loaded.model.save(&loaded.config, &p).unwrap();
        } else {
            loaded.model.save_safetensors(&loaded.config, &p).unwrap();
        }
        let reg = Registrar::builder().weights(&p).build().unwrap();
        assert_eq!(reg.config().name, "small", "{name}");
        // a wrong explicit configuration: one short line naming both
        let e = Registrar::builder().weights(&p).config("sgnet-3dmatch").build().unwrap_err();
        let msg = e.to_string();
        assert!(matches!(e, Error::Weights(_)), "{msg}");
        assert!(msg.contains("sgnet-3dmatch") && msg.contains("is for small") && msg.len() < 1000, "{msg}");
        assert!(!msg.contains('\n'), "{msg}");
    }
}

#[test]
fn bad_input_is_a_typed_error() {
    let Some(s) = sgnet_io::shared_dir(env!("CARGO_MANIFEST_DIR")) else { return };
    let reg = Registrar::builder().weights(s.join("ref/small/small_model.pth.tar")).build().unwrap();
    let cloud: Vec<[f32; 3]> = (0..400).map(|i| [(i % 20) as f32 * 0.05, (i / 20) as f32 * 0.05, 0.0]).collect();
    let mut nan = cloud.clone();
    nan[9][2] = f32::NAN;
    for (src, want) in [(&nan[..], "NaN"), (&cloud[..3], "at least")] {
        match reg.register(src, &cloud) {
            Err(Error::InvalidInput(m)) => assert!(m.contains(want), "{m}"),
            other => panic!("{other:?}"),
        }
    }
    assert!(matches!(
        Registrar::builder().weights("/no/such/weights.safetensors").build(),
        Err(Error::Io(sgnet_io::Error::Read { .. }))
    ));
    assert!(matches!(Registrar::builder().backend("nope").build(), Err(Error::NotAvailable(_))));
    assert!(matches!(Registrar::builder().min_confidence(2.0).build(), Err(Error::InvalidInput(_))));
}
