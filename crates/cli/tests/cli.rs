//! End-to-end runs of the `sgnet` binary.

use std::process::Command;

/// The bundled sgnet-small weights of this checkout (assets/weights).
fn bundled_weights() -> std::path::PathBuf {
    std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../../assets/weights/sgnet-small.safetensors")
}

/// A safetensors file with HOTR's triangle-geometry tensors (angle embedding, L_self, L_cross,
/// the layers' proj_p) set to zero, the rest as in `bytes`.
fn zero_hotr_geometry(bytes: &[u8]) -> Vec<u8> {
    let n = u64::from_le_bytes(bytes[..8].try_into().unwrap()) as usize;
    let header: serde_json::Value = serde_json::from_slice(&bytes[8..8 + n]).unwrap();
    let mut out = bytes.to_vec();
    let mut zeroed = 0;
    for (k, v) in header.as_object().unwrap() {
        let geometry = ["angle_proj", "l_self", "l_cross", "proj_p"].iter().any(|t| k.contains(t));
        if k.starts_with("hotr.") && geometry {
            let o = &v["data_offsets"];
            let (a, b) = (o[0].as_u64().unwrap() as usize, o[1].as_u64().unwrap() as usize);
            out[8 + n + a..8 + n + b].fill(0);
            zeroed += 1;
        }
    }
    assert_eq!(zeroed, 22, "W_k, b_k (3), L_self, L_cross, six proj_p: weights and biases");
    out
}

fn sgnet(args: &[&str]) -> (i32, String, String) {
    // SGNET_TEST_BIN: a copy of the binary, where a shared target folder may be rebuilt meanwhile
    let bin = std::env::var_os("SGNET_TEST_BIN").unwrap_or_else(|| env!("CARGO_BIN_EXE_sgnet").into());
    let out = Command::new(bin).args(args).output().expect("run sgnet");
    (
        out.status.code().unwrap_or(-1),
        String::from_utf8_lossy(&out.stdout).into(),
        String::from_utf8_lossy(&out.stderr).into(),
    )
}

#[test]
fn info_prints_points_bounds_and_spacing_for_every_pair_file() {
    let Some(s) = sgnet_io::shared_dir(env!("CARGO_MANIFEST_DIR")) else { return };
    let pairs = s.join("data/pairs");
    let cases = [
        ("3dm_kitchen_6to0_geotr/src.npy", 15953, Some(0.025)),
        ("3dm_kitchen_6to0_geotr/ref.npy", 18977, Some(0.025)),
        ("3dm_kitchen_6to5/cloud_bin_5.pth", 19084, Some(0.025)),
        ("3dlm_kitchen_34to21_predator/cloud_bin_34.pth", 14602, Some(0.025)),
        ("3dlm_kitchen_34to21_predator/cloud_bin_21.pth", 25337, Some(0.025)),
        ("smallgicp_source_to_target/source.ply", 69792, None),
        ("smallgicp_source_to_target/target.ply", 69088, None),
        ("bunny_045to000/bun045.ply", 40097, None),
        ("bunny_045to000/bun000.ply", 40256, None),
        ("pcl_bun0to4/bun0.pcd", 397, None),
        ("pcl_bun0to4/bun4.pcd", 361, None),
    ];
    for (f, n, spacing) in cases {
        let path = pairs.join(f);
        let (code, out, err) = sgnet(&["info", "--json", path.to_str().unwrap()]);
        assert_eq!(code, 0, "{f}: {err}");
        let v: serde_json::Value = serde_json::from_str(out.trim()).unwrap();
        assert_eq!(v["points"], n, "{f}");
        let sp = v["spacing"].as_f64().unwrap();
        assert!(sp > 0.0);
        if let Some(want) = spacing {
            // barycentres of neighbouring 2.5 cm voxels sit closer than one voxel apart
            assert!(sp > 0.4 * want && sp < want, "{f}: spacing {sp}");
        }
        let (lo, hi) = (v["min"].as_array().unwrap(), v["max"].as_array().unwrap());
        assert!((0..3).all(|k| lo[k].as_f64() <= hi[k].as_f64()));
        // human-readable form too
        let (code, out, _) = sgnet(&["info", path.to_str().unwrap()]);
        assert_eq!(code, 0);
        assert!(out.contains(&format!("points   {n}")) && out.contains("spacing"), "{out}");
    }
}

#[test]
fn bad_input_is_a_clear_error_with_exit_code_1() {
    let dir = std::env::temp_dir().join(format!("sgnet-cli-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let nan = dir.join("nan.xyz");
    std::fs::write(&nan, "1 2 3\nnan 1 1\n").unwrap();
    let (code, _, err) = sgnet(&["info", nan.to_str().unwrap()]);
    assert_eq!(code, 1);
    assert!(err.contains("NaN") && err.contains("--drop-invalid"), "{err}");
    let (code, out, _) = sgnet(&["info", "--drop-invalid", nan.to_str().unwrap()]);
    assert_eq!(code, 0);
    assert!(out.contains("points   1"));
    let (code, _, err) = sgnet(&["info", "/no/such/file.ply"]);
    assert_eq!(code, 1);
    assert!(err.contains("/no/such/file.ply") && err.contains("cannot read"), "{err}");
    let empty = dir.join("empty.ply");
    std::fs::write(&empty, "").unwrap();
    let (code, _, err) = sgnet(&["info", empty.to_str().unwrap()]);
    assert_eq!(code, 1);
    assert_eq!(err.matches("the file is empty").count(), 1, "the chain says each thing once: {err}");
}

#[test]
fn bench_prep_json_reports_total_and_steps() {
    let (code, out, err) = sgnet(&["bench", "prep", "--json", "--runs", "1"]);
    assert_eq!(code, 0, "{err}");
    let v: serde_json::Value = serde_json::from_str(out.trim()).unwrap();
    assert!(v["total_s"].as_f64().unwrap() > 0.0);
    for k in ["subsample_s", "neighbors_s", "subsampling_s", "upsampling_s"] {
        assert!(v["steps"][k].as_f64().is_some(), "{k}");
    }
    // the pyramid of whichever pair was timed: the reference's 3DMatch pair beside ../shared, else
    // the fixed-seed synthetic pair; both are deterministic
    let levels: Vec<u64> = v["points_per_level"].as_array().unwrap().iter().map(|x| x.as_u64().unwrap()).collect();
    let input: u64 = v["input_points"].as_array().unwrap().iter().map(|x| x.as_u64().unwrap()).sum();
    assert_eq!(levels.len(), 4, "{v}");
    assert!(levels[0] <= input && levels.windows(2).all(|w| w[1] < w[0]), "{v}");
    let shared = sgnet_io::shared_dir(env!("CARGO_MANIFEST_DIR")).is_some();
    assert_eq!(v["reference_pair"].as_bool(), Some(shared), "{v}");
    if shared {
        assert!(v["pair"].as_str().unwrap().starts_with("3dm_kitchen_6to0"), "{v}");
        assert_eq!(levels, [34930, 9222, 2571, 710]);
    } else {
        assert!(v["pair"].as_str().unwrap().starts_with("synthetic indoor"), "{v}");
        assert_eq!(levels, [12265, 3229, 853, 237]);
    }
}

#[test]
fn demo_registers_the_bundled_pair_and_draws_it() {
    let dir = std::env::temp_dir().join(format!("sgnet-demo-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    // without --weights: the bundled weights, or a clear "not in this checkout" (exit 3)
    let (code, out, err) = sgnet(&["demo", "--out", dir.join("a").to_str().unwrap()]);
    if bundled_weights().exists() {
        assert_eq!(code, 0, "{err}");
        assert!(out.contains("RRE"), "{out}");
    } else {
        assert_eq!(code, 3);
        assert!(err.contains("bundled weights"), "{err}");
        assert!(!dir.join("a").exists(), "nothing written on failure");
    }
    let Some(s) = sgnet_io::shared_dir(env!("CARGO_MANIFEST_DIR")) else { return };
    let w = s.join("ref/small/small_model.pth.tar");
    let out_dir = dir.join("b");
    let (code, out, err) =
        sgnet(&["demo", "--weights", w.to_str().unwrap(), "--config", "small", "--out", out_dir.to_str().unwrap()]);
    assert_eq!(code, 0, "{err}");
    for k in ["RRE", "RTE", "time", "correspondences"] {
        assert!(out.contains(k), "{k}: {out}");
    }
    for f in ["before.png", "after.png"] {
        let b = std::fs::read(out_dir.join(f)).unwrap();
        assert_eq!(&b[1..4], b"PNG", "{f}");
        assert!(b.len() > 20_000, "{f}: {} bytes", b.len());
    }
}

fn rotation_angle_deg(a: &[[f64; 4]; 4], b: &[[f64; 4]; 4]) -> f64 {
    // angle of Raᵀ·Rb
    let tr: f64 = (0..3).map(|i| (0..3).map(|k| a[k][i] * b[k][i]).sum::<f64>()).sum();
    ((tr - 1.0) / 2.0).clamp(-1.0, 1.0).acos().to_degrees()
}

/// `sgnet register` from files with our own pyramid reproduces the reference transform of
/// shared/ref/small. Remaining difference: 115 + 5 rows of the level-0 neighbour matrices where
/// equidistant grid points tie at the truncation limit (the reference keeps nanoflann's order,
/// we keep (distance, index); see geom's parity test). With the reference's neighbours fed in,
/// model's parity test gets 2e-7.
#[test]
fn register_demo_pair_reproduces_the_reference_transform() {
    let Some(s) = sgnet_io::shared_dir(env!("CARGO_MANIFEST_DIR")) else { return };
    let pair = s.join("data/pairs/3dm_kitchen_6to0_geotr");
    let dir = std::env::temp_dir().join(format!("sgnet-reg-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let out = dir.join("t.txt");
    let aligned = dir.join("aligned.ply");
    let w = s.join("ref/small/small_model.pth.tar");
    let args = [
        "register",
        pair.join("src.npy").to_str().unwrap(),
        pair.join("ref.npy").to_str().unwrap(),
        "--weights",
        w.to_str().unwrap(),
        "--config",
        "small",
        "--method",
        "sgnet",
        "--json",
        "--out",
        out.to_str().unwrap(),
        "--aligned",
        aligned.to_str().unwrap(),
    ]
    .map(String::from);
    let (code, stdout, err) = sgnet(&args.iter().map(|s| s.as_str()).collect::<Vec<_>>());
    assert_eq!(code, 0, "{err}");
    let v: serde_json::Value = serde_json::from_str(stdout.trim()).unwrap();
    let t: [[f64; 4]; 4] = serde_json::from_value(v["transform"].clone()).unwrap();
    assert_eq!(t, sgnet_io::read_transform(&out).unwrap(), "--out holds the printed transform");
    assert_eq!(sgnet_io::read_point_cloud(&aligned).unwrap().len(), 15953);
    assert!(v["num_correspondences"].as_u64().unwrap() > 1000 && v["time_s"].as_f64().unwrap() > 0.0);
    // random weights: the pose explains few correspondences, which is reported, not hidden
    assert_eq!(v["status"], "failed", "{v}");
    assert!(v["failure_reason"].as_str().unwrap().contains("confidence"));
    let want = sgnet_io::read_transform(s.join("ref/small/estimated_transform.npy")).unwrap();
    let rre = rotation_angle_deg(&t, &want);
    let rte = (0..3).map(|i| (t[i][3] - want[i][3]).powi(2)).sum::<f64>().sqrt();
    let max = (0..16).map(|i| (t[i / 4][i % 4] - want[i / 4][i % 4]).abs()).fold(0.0, f64::max);
    eprintln!("vs reference: max entry {max:.2e}, rotation {rre:.4}°, translation {:.3} mm", rte * 1e3);
    assert!(rre < 0.02 && rte < 1e-3 && max < 5e-4, "rre {rre} rte {rte} max {max}");
}

#[test]
fn register_errors_are_clear() {
    let Some(s) = sgnet_io::shared_dir(env!("CARGO_MANIFEST_DIR")) else { return };
    let pair = s.join("data/pairs/3dm_kitchen_6to0_geotr");
    let (src, tgt) = (pair.join("src.npy"), pair.join("ref.npy"));
    let (src, tgt) = (src.to_str().unwrap(), tgt.to_str().unwrap());
    // without --weights: the bundled weights, or a usage error naming --weights
    let (code, out, err) = sgnet(&["register", src, tgt, "--json"]);
    if bundled_weights().exists() {
        assert_eq!(code, 0, "{err}");
        let v: serde_json::Value = serde_json::from_str(&out).unwrap();
        assert!(v["transform"].is_array(), "{out}");
    } else {
        assert_eq!(code, 2, "{err}");
        assert!(err.contains("--weights"), "{err}");
    }
    // small weights into the full-size 3DMatch model: the first misfits, their count, and which
    // configuration the checkpoint is for, in one short message
    let w = s.join("ref/small/small_model.pth.tar");
    let (code, _, err) = sgnet(&["register", src, tgt, "--weights", w.to_str().unwrap(), "--config", "3dmatch"]);
    assert_eq!(code, 1);
    assert!(
        err.contains("does not fit") && err.contains("backbone.encoder1_1") && err.contains("257 parameters"),
        "{err}"
    );
    assert!(err.contains("the checkpoint is for small: use --config small"), "{err}");
    assert!(err.len() < 1000, "{} bytes: {err}", err.len());
    // without --config the configuration is found from the checkpoint itself
    let (code, out, err) = sgnet(&["register", src, tgt, "--weights", w.to_str().unwrap(), "--json"]);
    assert_eq!(code, 0, "{err}");
    assert_eq!(serde_json::from_str::<serde_json::Value>(&out).unwrap()["config"], "small");
    // a corrupt checkpoint
    let dir = std::env::temp_dir().join(format!("sgnet-badw-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let bad = dir.join("bad.pth.tar");
    std::fs::write(&bad, b"PK\x03\x04 this is not a checkpoint").unwrap();
    let (code, _, err) = sgnet(&["register", src, tgt, "--weights", bad.to_str().unwrap(), "--config", "small"]);
    assert_eq!(code, 1);
    assert!(err.contains("bad.pth.tar"), "{err}");
    let (code, _, err) = sgnet(&["register", src, tgt, "--weights", w.to_str().unwrap(), "--config", "nope"]);
    assert_eq!(code, 1);
    assert!(err.contains("unknown configuration"), "{err}");
}

#[test]
fn network_bench_json() {
    let (code, out, err) = sgnet(&["bench", "--config", "small", "--json", "--runs", "1"]);
    assert_eq!(code, 0, "{err}");
    let v: serde_json::Value = serde_json::from_str(out.trim()).unwrap();
    assert!(v["total_s"].as_f64().unwrap() > 0.0);
    for k in ["preprocess", "backbone", "geometric_embedding", "attention", "matching", "sinkhorn", "lgr"] {
        assert!(v["stages"][k].as_f64().is_some(), "{k}");
    }
    for k in ["aug", "hse", "hotr"] {
        // timed around a module that is off: a few microseconds at most
        assert!(v["stages"][k].as_f64().is_some_and(|t| t < 1e-3), "GEO mode has no {k}: {v}");
    }
    assert!(v["peak_rss_mb"].as_f64().unwrap() > 0.0);
    // trained weights, with the configuration they carry
    let w = bundled_weights();
    let (code, out, err) = sgnet(&["bench", "--weights", w.to_str().unwrap(), "--json", "--runs", "1"]);
    assert_eq!(code, 0, "{err}");
    let v: serde_json::Value = serde_json::from_str(out.trim()).unwrap();
    assert_eq!(v["config"], "sgnet-small");
    assert!(v["weights"].as_str().unwrap().ends_with("sgnet-small.safetensors"));
    assert!(v["total_s"].as_f64().unwrap() > 0.0);
    for k in ["aug", "hse", "hotr"] {
        assert!(v["stages"][k].as_f64().unwrap() > 0.0, "SGN mode times {k}: {v}");
    }
}

/// `sgnet bench --components`: SGN mode's module times against GEO mode on the same pair.
#[test]
fn components_bench_json() {
    let (code, out, err) = sgnet(&["bench", "--components", "--config", "sgnet-small", "--json", "--runs", "1"]);
    assert_eq!(code, 0, "{err}");
    let v: serde_json::Value = serde_json::from_str(out.trim()).unwrap();
    for k in ["AUG", "HOTR", "HSE", "attention", "decoder", "backbone"] {
        assert!(v["components"][k].as_f64().unwrap() > 0.0, "{k}: {v}");
    }
    let (s, g) = (v["sgn_total_s"].as_f64().unwrap(), v["geo_total_s"].as_f64().unwrap());
    assert!((v["total_ratio"].as_f64().unwrap() - s / g).abs() < 1e-9);
}

/// SPEC §2.4: calibrating on real 3DMatch pairs lands on the released limits [38, 36, 36, 38]
/// (the coarsest level sees only ~700 rows per pair, far from the 2,000-row stopping rule).
#[test]
fn calibrate_on_3dmatch_pairs_finds_the_released_limits() {
    let Some(s) = sgnet_io::shared_dir(env!("CARGO_MANIFEST_DIR")) else { return };
    let p = s.join("data/pairs");
    let dirs = ["3dm_kitchen_6to0_geotr", "3dm_kitchen_6to5", "3dlm_kitchen_34to21_predator"]
        .map(|d| p.join(d).to_string_lossy().into_owned());
    let mut args = vec!["calibrate", "--config", "3dmatch"];
    args.extend(dirs.iter().map(|s| s.as_str()));
    let (code, out, err) = sgnet(&args);
    assert_eq!(code, 0, "{err}");
    let limits: Vec<i64> = out
        .trim()
        .trim_start_matches("neighbor_limits = ")
        .trim_matches(|c| c == '[' || c == ']')
        .split(", ")
        .map(|x| x.parse().unwrap())
        .collect();
    assert_eq!(&limits[..3], &[38, 36, 36], "{out}");
    assert!((limits[3] - 38).abs() <= 3, "{out}");
}

/// `sgnet register --config sgnet-3dmatch` (random weights: random poses are expected) runs on
/// every pair of shared/data/pairs, objects and LiDAR included (auto scale).
#[test]
fn sgnet_register_runs_on_all_six_pairs() {
    let Some(s) = sgnet_io::shared_dir(env!("CARGO_MANIFEST_DIR")) else { return };
    let dir = std::env::temp_dir().join(format!("sgnet-six-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let w = dir.join("sgnet-3dmatch-random.bpk");
    let (code, _, err) = sgnet(&["init", "--config", "sgnet-3dmatch", "--out", w.to_str().unwrap()]);
    assert_eq!(code, 0, "{err}");
    let mut pairs: Vec<_> = std::fs::read_dir(s.join("data/pairs")).unwrap().map(|e| e.unwrap().path()).collect();
    pairs.sort();
    assert_eq!(pairs.len(), 6);
    for p in pairs {
        let (src, tgt) = (p.join("src_xyz.ply"), p.join("tgt_xyz.ply"));
        let args = [
            "register",
            src.to_str().unwrap(),
            tgt.to_str().unwrap(),
            "--weights",
            w.to_str().unwrap(),
            "--config",
            "sgnet-3dmatch",
            "--json",
        ];
        let (code, out, err) = sgnet(&args);
        assert_eq!(code, 0, "{}: {err}", p.display());
        let v: serde_json::Value = serde_json::from_str(out.trim()).unwrap();
        let t: [[f64; 4]; 4] = serde_json::from_value(v["transform"].clone()).unwrap();
        assert!(t.iter().flatten().all(|x| x.is_finite()), "{}", p.display());
        eprintln!(
            "{}: scale {} corr {} time {:.1} s",
            p.file_name().unwrap().to_string_lossy(),
            v["scale"],
            v["num_correspondences"],
            v["time_s"].as_f64().unwrap()
        );
    }
    let _ = std::fs::remove_file(&w);
}

/// `sgnet synth` writes pairs folders that `sgnet train` consumes; wrong-scale data is a clear error.
#[test]
fn synth_then_train() {
    let dir = std::env::temp_dir().join(format!("sgnet-synth-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    let data = dir.join("data");
    let (code, _, err) = sgnet(&["synth", "--out", data.to_str().unwrap(), "--num", "2", "--seed", "4"]);
    assert_eq!(code, 0, "{err}");
    let pairs: Vec<_> = std::fs::read_dir(&data).unwrap().map(|e| e.unwrap().path()).collect();
    assert_eq!(pairs.len(), 2);
    for p in &pairs {
        for f in ["src_xyz.ply", "tgt_xyz.ply", "gt.txt", "SOURCE.md"] {
            assert!(p.join(f).exists(), "{}/{f}", p.display());
        }
    }
    let run = dir.join("run");
    let (code, out, err) = sgnet(&[
        "train",
        "--config",
        "small",
        "--data",
        data.to_str().unwrap(),
        "--max-iters",
        "2",
        "--out",
        run.to_str().unwrap(),
    ]);
    assert_eq!(code, 0, "{err}");
    assert!(out.contains("iter 2"), "{out}");
    let log = std::fs::read_to_string(run.join("log.jsonl")).unwrap();
    assert_eq!(log.lines().filter(|l| l.contains("\"loss\"")).count(), 2, "two steps");
    assert_eq!(log.lines().filter(|l| l.contains("\"health\"")).count(), 1, "one epoch's parameter health");
    // the run's training curve as a PNG; a log without steps is an error
    let png = dir.join("curve.png");
    let (code, _, err) = sgnet(&["curve", run.to_str().unwrap(), "--x", "minutes", "--out", png.to_str().unwrap()]);
    assert_eq!(code, 0, "{err}");
    assert_eq!(&std::fs::read(&png).unwrap()[1..4], b"PNG");
    std::fs::write(dir.join("empty.jsonl"), "").unwrap();
    let (code, _, err) = sgnet(&["curve", dir.join("empty.jsonl").to_str().unwrap(), "--out", png.to_str().unwrap()]);
    assert_eq!(code, 2, "{err}");
    // LiDAR-scale data into an indoor config
    let lidar = dir.join("lidar");
    let (code, _, err) =
        sgnet(&["synth", "--out", lidar.to_str().unwrap(), "--num", "1", "--kind", "outdoor", "--seed", "5"]);
    assert_eq!(code, 0, "{err}");
    let (code, _, err) = sgnet(&[
        "train",
        "--config",
        "small",
        "--data",
        lidar.to_str().unwrap(),
        "--max-iters",
        "1",
        "--out",
        dir.join("r2").to_str().unwrap(),
    ]);
    assert_eq!(code, 1);
    assert!(err.contains("scale") && err.contains("kitti"), "{err}");
    // one step from the bundled SGN weights names no dead tensor (issue 31: HOTR's geometry alive)
    let one = |w: &std::path::Path, out: &std::path::Path| {
        let (w, out) = (w.to_str().unwrap(), out.to_str().unwrap());
        sgnet(&[
            "train",
            "--config",
            "sgnet-small",
            "--init",
            w,
            "--data",
            data.to_str().unwrap(),
            "--max-iters",
            "1",
            "--out",
            out,
        ])
    };
    let (code, out, err) = one(&bundled_weights(), &dir.join("r4"));
    assert_eq!(code, 0, "{err}");
    assert!(!out.contains("all zero") && !err.contains("all zero"), "{out}{err}");
    // the angle projections learn through the training form's host backward of the tables
    let health_of = |run: &std::path::Path| -> serde_json::Value {
        let log = std::fs::read_to_string(run.join("log.jsonl")).unwrap();
        log.lines()
            .filter_map(|l| serde_json::from_str::<serde_json::Value>(l).ok())
            .find(|v| v["health"].is_array())
            .unwrap()
    };
    let h4 = health_of(&dir.join("r4"));
    for k in 0..3 {
        let g = h4["health"].as_array().unwrap().iter().find(|g| g["group"] == format!("hotr.angle_proj.{k}")).cloned();
        assert!(g.as_ref().and_then(|g| g["grad_norm"].as_f64()).is_some_and(|x| x > 0.0), "angle_proj.{k}: {g:?}");
    }
    // weights whose HOTR positional path weight decay zeroed (the stage-2–8 files, planted): the
    // run ends in an error that names them, its files kept; --allow-dead accepts them
    let w = dir.join("dead.safetensors");
    std::fs::write(&w, zero_hotr_geometry(&std::fs::read(bundled_weights()).unwrap())).unwrap();
    let r3 = dir.join("r3");
    let args = |extra: &[&str]| {
        let mut v = vec!["train", "--config", "sgnet-small", "--init", w.to_str().unwrap()];
        v.extend(["--data", data.to_str().unwrap(), "--max-iters", "1", "--weight-decay", "0"]);
        v.extend(["--out", r3.to_str().unwrap()]);
        v.extend(extra.iter().copied());
        v.into_iter().map(String::from).collect::<Vec<_>>()
    };
    let run = |extra: &[&str]| {
        let a = args(extra);
        sgnet(&a.iter().map(String::as_str).collect::<Vec<_>>())
    };
    let (code, _, err) = run(&[]);
    assert_eq!(code, 1, "{err}");
    assert!(
        err.contains("all zero") && err.contains("hotr.angle_proj.0.weight") && err.contains("--allow-dead"),
        "{err}"
    );
    assert!(r3.join("model.bpk").exists(), "the run is kept");
    // the step's parameter health: the dead group with its zero norm, a live one with its gradient
    let health = health_of(&r3);
    let group = |n: &str| health["health"].as_array().unwrap().iter().find(|g| g["group"] == n).cloned().unwrap();
    assert_eq!(group("hotr.angle_proj.0")["w_norm"].as_f64(), Some(0.0), "{health}");
    assert!(group("hotr.in_proj")["grad_norm"].as_f64().unwrap() > 0.0, "{health}");
    // resumed at its end (no step to take) with --allow-dead: success, the tensors still named
    let (code, out, err) = run(&["--resume", "--allow-dead"]);
    assert_eq!(code, 0, "{err}");
    assert!(out.contains("all zero") && out.contains("hotr.angle_proj.0.weight"), "{out}");
}

/// `sgnet eval --pairs … --oracle`: the ground truth as prediction gives RR 100% on all six pairs;
/// with weights the table lists every pair (random poses from the small reference weights).
#[test]
fn eval_pairs_oracle_and_model() {
    let Some(s) = sgnet_io::shared_dir(env!("CARGO_MANIFEST_DIR")) else { return };
    let mut dirs: Vec<String> = std::fs::read_dir(s.join("data/pairs"))
        .unwrap()
        .map(|e| e.unwrap().path().to_string_lossy().into_owned())
        .collect();
    dirs.sort();
    let mut args = vec!["eval", "--oracle", "--json", "--pairs"];
    args.extend(dirs.iter().map(|d| d.as_str()));
    let (code, out, err) = sgnet(&args);
    assert_eq!(code, 0, "{err}");
    let v: serde_json::Value = serde_json::from_str(out.trim()).unwrap();
    assert_eq!(v["summary"]["registration_recall"], 1.0);
    assert_eq!(v["pairs"].as_array().unwrap().len(), 6);
    for p in v["pairs"].as_array().unwrap() {
        assert!(p["rre_deg"].as_f64().unwrap() < 1e-3 && p["rte_m"].as_f64().unwrap() < 1e-6, "{p}");
        for k in ["name", "success", "rre_deg", "rte_m", "rmse_m", "time_s"] {
            assert!(p.get(k).is_some(), "{k}");
        }
    }
    let dir = std::env::temp_dir().join(format!("sgnet-eval-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let (md, csv) = (dir.join("t.md"), dir.join("t.csv"));
    let w = s.join("ref/small/small_model.pth.tar");
    let (code, out, err) = sgnet(&[
        "eval",
        "--config",
        "small",
        "--weights",
        w.to_str().unwrap(),
        "--markdown",
        md.to_str().unwrap(),
        "--csv",
        csv.to_str().unwrap(),
        "--pairs",
        &dirs[1],
        &dirs[4],
    ]);
    assert_eq!(code, 0, "{err}");
    assert!(out.contains("registration recall"), "{out}");
    assert_eq!(std::fs::read_to_string(&csv).unwrap().lines().count(), 3);
    assert!(std::fs::read_to_string(&md).unwrap().contains("| pair |"));
}

fn copy_dir(from: &std::path::Path, to: &std::path::Path) {
    std::fs::create_dir_all(to).unwrap();
    for e in std::fs::read_dir(from).unwrap() {
        let p = e.unwrap().path();
        let t = to.join(p.file_name().unwrap());
        if p.is_dir() {
            copy_dir(&p, &t);
        } else {
            std::fs::copy(&p, &t).unwrap();
        }
    }
}

/// The 3DMatch protocol (SPEC §9.1) on a dataset root holding the five redkitchen fragments that
/// shared/data has: 1,623 pairs listed, 5 on disk, 4 non-consecutive in the registration set;
/// --oracle gives RR 100%; an interrupted run continues from the per-pair cache.
#[test]
fn threedmatch_protocol_on_available_fragments() {
    let Some(s) = sgnet_io::shared_dir(env!("CARGO_MANIFEST_DIR")) else { return };
    let root = std::env::temp_dir().join(format!("sgnet-bench-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&root);
    copy_dir(&s.join("data/3DMatch/metadata"), &root.join("metadata"));
    let scene = root.join("data/test/7-scenes-redkitchen");
    std::fs::create_dir_all(&scene).unwrap();
    let p = s.join("data/pairs");
    for (src, k) in [
        ("3dm_kitchen_6to0_geotr/ref.npy", 0),
        ("3dm_kitchen_6to0_geotr/src.npy", 6),
        ("3dm_kitchen_6to5/cloud_bin_5.pth", 5),
        ("3dlm_kitchen_34to21_predator/cloud_bin_21.pth", 21),
        ("3dlm_kitchen_34to21_predator/cloud_bin_34.pth", 34),
    ] {
        std::fs::copy(p.join(src), scene.join(format!("cloud_bin_{k}.pth"))).unwrap();
    }
    let cache = root.join("cache");
    let base = [
        "eval",
        "--benchmark",
        "3DMatch",
        "--data",
        root.to_str().unwrap(),
        "--cache",
        cache.to_str().unwrap(),
        "--json",
    ];
    let mut args = base.to_vec();
    let (md, csv) = (root.join("t.md"), root.join("t.csv"));
    args.extend(["--oracle", "--markdown", md.to_str().unwrap(), "--csv", csv.to_str().unwrap()]);
    let (code, out, err) = sgnet(&args);
    assert_eq!(code, 0, "{err}");
    assert!(err.contains("1623 pairs listed, 5 on disk"), "{err}");
    let md = std::fs::read_to_string(&md).unwrap();
    assert!(md.contains("| 7-scenes-redkitchen | 5 | 100.0 |"), "{md}");
    assert_eq!(std::fs::read_to_string(&csv).unwrap().lines().count(), 6);
    let v: serde_json::Value = serde_json::from_str(out.trim()).unwrap();
    assert_eq!(v["summary"]["registration_pairs"], 4);
    assert_eq!(v["summary"]["registration_recall"], 1.0);
    // with weights (the small reference model: random registrations, but every number is computed)
    let w = s.join("ref/small/small_model.pth.tar");
    let mut args = base.to_vec();
    args.extend(["--weights", w.to_str().unwrap(), "--config", "small"]);
    let (code, out, err) = sgnet(&args);
    assert_eq!(code, 0, "{err}");
    let v: serde_json::Value = serde_json::from_str(out.trim()).unwrap();
    assert!(v["summary"]["inlier_ratio"].as_f64().is_some_and(|x| (0.0..=1.0).contains(&x)));
    let cached = std::fs::read_dir(cache.join("3DMatch/small")).unwrap().count();
    assert_eq!(cached, 5, "one cached result per pair");
    // a second run reads the cache and reports the same summary
    let (_, out2, _) = sgnet(&args);
    let v2: serde_json::Value = serde_json::from_str(out2.trim()).unwrap();
    assert_eq!(v["summary"], v2["summary"]);
}

/// The KITTI protocol's plumbing on the official test metadata: no scans are on disk here, so two
/// listed pairs get synthetic LiDAR sweeps at their paths; --oracle (the pkl pose) → RR 100%.
#[test]
fn kitti_protocol_plumbing() {
    let Some(s) = sgnet_io::shared_dir(env!("CARGO_MANIFEST_DIR")) else { return };
    let root = std::env::temp_dir().join(format!("sgnet-kitti-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&root);
    copy_dir(&s.join("data/Kitti/metadata"), &root.join("metadata"));
    let synth = root.join("synth");
    let (code, _, err) =
        sgnet(&["synth", "--out", synth.to_str().unwrap(), "--num", "1", "--kind", "outdoor", "--seed", "5"]);
    assert_eq!(code, 0, "{err}");
    let pair = std::fs::read_dir(&synth).unwrap().next().unwrap().unwrap().path();
    let cloud = sgnet_io::read_point_cloud(pair.join("src_xyz.ply")).unwrap().points;
    let npy = sgnet_io::npy::to_npy_bytes(&sgnet_io::npy::points_to_ndarray(&cloud));
    let test = sgnet_io::metadata::read_kitti_pkl(root.join("metadata/test.pkl")).unwrap();
    for p in &test[..2] {
        for f in [&p.pcd0, &p.pcd1] {
            let path = root.join(f);
            std::fs::create_dir_all(path.parent().unwrap()).unwrap();
            std::fs::write(path, &npy).unwrap();
        }
    }
    let cache = root.join("cache");
    let (code, out, err) = sgnet(&[
        "eval",
        "--benchmark",
        "KITTI",
        "--data",
        root.to_str().unwrap(),
        "--cache",
        cache.to_str().unwrap(),
        "--oracle",
        "--json",
    ]);
    assert_eq!(code, 0, "{err}");
    assert!(err.contains("555 pairs listed, 2 on disk"), "{err}");
    let v: serde_json::Value = serde_json::from_str(out.trim()).unwrap();
    assert_eq!(v["summary"]["registration_recall"], 1.0);
}

fn shared_pairs(s: &std::path::Path) -> Vec<String> {
    let mut dirs: Vec<String> = std::fs::read_dir(s.join("data/pairs"))
        .unwrap()
        .map(|e| e.unwrap().path().to_string_lossy().into_owned())
        .collect();
    dirs.sort();
    dirs
}

/// `--ablation`: eight rows; with --oracle all run; with one SGN checkpoint the rows reachable by
/// switching AUG/HOTR off at inference run and the others say they need their own weights.
#[test]
fn eval_ablation_rows() {
    let Some(s) = sgnet_io::shared_dir(env!("CARGO_MANIFEST_DIR")) else { return };
    let dirs = shared_pairs(&s);
    let (code, out, err) = sgnet(&["eval", "--oracle", "--ablation", "--json", "--pairs", &dirs[0], &dirs[1]]);
    assert_eq!(code, 0, "{err}");
    let v: serde_json::Value = serde_json::from_str(out.trim()).unwrap();
    let rows = v["ablation"].as_array().unwrap();
    assert_eq!(rows.len(), 8);
    assert!(rows.iter().all(|r| r["summary"]["registration_recall"] == 1.0), "{out}");
    let dir = std::env::temp_dir().join(format!("sgnet-abl-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let w = dir.join("sgn.bpk");
    let (code, _, err) = sgnet(&["init", "--config", "sgnet-small", "--out", w.to_str().unwrap()]);
    assert_eq!(code, 0, "{err}");
    let (code, out, err) = sgnet(&[
        "eval",
        "--config",
        "sgnet-small",
        "--weights",
        w.to_str().unwrap(),
        "--ablation",
        "--json",
        "--pairs",
        &dirs[1],
    ]);
    assert_eq!(code, 0, "{err}");
    let v: serde_json::Value = serde_json::from_str(out.trim()).unwrap();
    for r in v["ablation"].as_array().unwrap() {
        // sgnet-small has HSE on: exactly the HSE rows are derivable from its checkpoint
        let ran = r["summary"].is_object();
        assert_eq!(ran, r["hse"] == true, "{r}");
        if ran {
            assert_eq!(r["summary"]["pairs"], 1);
        }
    }
    assert!(err.contains("no weights"), "{err}");
}

/// `eval --pairs` with no weights or config flags: the bundled weights with the configuration
/// their file carries; each pair reports its confidence and status.
#[test]
fn eval_defaults_to_the_bundled_weights() {
    let Some(s) = sgnet_io::shared_dir(env!("CARGO_MANIFEST_DIR")) else { return };
    let bundled = bundled_weights();
    if !bundled.exists() {
        return;
    }
    let pair = s.join("data/pairs/3dm_kitchen_6to5");
    let (code, out, err) = sgnet(&["eval", "--json", "--pairs", pair.to_str().unwrap()]);
    assert_eq!(code, 0, "{err}");
    let v: serde_json::Value = serde_json::from_str(out.trim()).unwrap();
    let p = &v["pairs"][0];
    assert!(p["confidence"].as_f64().is_some_and(|c| (0.0..=1.0).contains(&c)), "{p}");
    assert!(p["status"] == "ok" || p["status"] == "failed", "{p}");
    // export reads the configuration from the checkpoint too
    let dir = std::env::temp_dir().join(format!("sgnet-export-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let out_w = dir.join("w.safetensors");
    let (code, out, err) = sgnet(&["export", "--weights", bundled.to_str().unwrap(), "--out", out_w.to_str().unwrap()]);
    assert_eq!(code, 0, "{err}");
    assert!(out.contains("sgnet-small"), "{out}");
}

/// `--rotate`: RR per angle with the ground truth carried along (at 0° the plain eval's numbers),
/// non-overlapping pairs that come back failed, the confidence's AUROC, and a PNG plot.
#[test]
fn eval_rotation_sweep_and_confidence() {
    let Some(s) = sgnet_io::shared_dir(env!("CARGO_MANIFEST_DIR")) else { return };
    let dirs = shared_pairs(&s);
    let dir = std::env::temp_dir().join(format!("sgnet-rot-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let png = dir.join("rot.png");
    let w = s.join("ref/small/small_model.pth.tar");
    let base = ["eval", "--weights", w.to_str().unwrap(), "--json", "--pairs", &dirs[2], &dirs[3]];
    let mut args = base.to_vec();
    args.extend(["--rotate", "0,90", "--plot", png.to_str().unwrap()]);
    let (code, out, err) = sgnet(&args);
    assert_eq!(code, 0, "{err}");
    let v: serde_json::Value = serde_json::from_str(out.trim()).unwrap();
    let rows = v["rotation"].as_array().unwrap();
    assert_eq!(rows.len(), 2);
    assert_eq!(rows[1]["angle_deg"], 90.0);
    // at 0° the sweep is the plain evaluation
    let (_, plain, _) = sgnet(&base);
    let p: serde_json::Value = serde_json::from_str(plain.trim()).unwrap();
    for k in ["rre_deg", "rte_m", "rmse_m"] {
        assert_eq!(rows[0]["pairs"][0][k], p["pairs"][0][k], "{k}");
    }
    // different places: every one comes back failed, the disjoint random cubes included
    let neg = v["non_overlapping"].as_array().unwrap();
    assert!(neg.iter().any(|n| n["name"] == "two disjoint random cubes"), "{neg:?}");
    assert!(neg.iter().all(|n| n["success"] == false && n["status"] != "ok"), "{neg:?}");
    let c = &v["confidence"];
    assert_eq!(c["registrations"].as_u64().unwrap() as usize, 4 + neg.len());
    assert!(c["threshold_in_use"] == sgnet::MIN_CONFIDENCE, "{c}");
    assert_eq!(&std::fs::read(&png).unwrap()[1..4], b"PNG");
    let (code, _, err) = sgnet(&["eval", "--weights", w.to_str().unwrap(), "--rotate", "200", "--pairs", &dirs[2]]);
    assert_eq!(code, 2, "{err}");
    assert!(err.contains("[0, 180]"), "{err}");
}

/// `synth --kind self`: validation pairs cut from a real scan (independent views), rotated to any
/// orientation, with a ground truth the oracle confirms.
#[test]
fn synth_self_pairs_of_a_real_scan_at_any_rotation() {
    let scan = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../../assets/train-scans/pcl_office1.ply");
    let out = std::env::temp_dir().join(format!("sgnet-selfval-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&out);
    let (code, _, err) = sgnet(&[
        "synth",
        "--kind",
        "self",
        "--scans",
        scan.to_str().unwrap(),
        "--config",
        "small",
        "--num",
        "3",
        "--rotation",
        "180",
        "--seed",
        "9",
        "--out",
        out.to_str().unwrap(),
    ]);
    assert_eq!(code, 0, "{err}");
    let mut dirs: Vec<String> =
        std::fs::read_dir(&out).unwrap().map(|e| e.unwrap().path().to_string_lossy().into_owned()).collect();
    dirs.sort();
    assert_eq!(dirs.len(), 3);
    let angles: Vec<f64> = dirs
        .iter()
        .map(|d| {
            let t = sgnet_io::read_transform(std::path::Path::new(d).join("gt.txt")).unwrap();
            rotation_angle_deg(&t, &[[1.0, 0.0, 0.0, 0.0], [0.0, 1.0, 0.0, 0.0], [0.0, 0.0, 1.0, 0.0], [0.0; 4]])
        })
        .collect();
    assert!(angles.iter().any(|&a| a > 30.0), "{angles:?}");
    let mut args = vec!["eval", "--oracle", "--json", "--pairs"];
    args.extend(dirs.iter().map(|d| d.as_str()));
    let (code, out_json, err) = sgnet(&args);
    assert_eq!(code, 0, "{err}");
    let v: serde_json::Value = serde_json::from_str(out_json.trim()).unwrap();
    assert_eq!(v["summary"]["registration_recall"], 1.0);
    let (code, _, err) = sgnet(&["synth", "--kind", "self", "--out", out.to_str().unwrap()]);
    assert_eq!(code, 2, "{err}");
    assert!(err.contains("--scans"), "{err}");
}

/// `--noise`: one RR per level and a PNG plot.
#[test]
fn eval_noise_levels_and_plot() {
    let Some(s) = sgnet_io::shared_dir(env!("CARGO_MANIFEST_DIR")) else { return };
    let dirs = shared_pairs(&s);
    let dir = std::env::temp_dir().join(format!("sgnet-noise-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let png = dir.join("noise.png");
    let w = s.join("ref/small/small_model.pth.tar");
    let (code, out, err) = sgnet(&[
        "eval",
        "--config",
        "small",
        "--weights",
        w.to_str().unwrap(),
        "--noise",
        "0,0.01,0.05",
        "--plot",
        png.to_str().unwrap(),
        "--json",
        "--pairs",
        &dirs[1],
    ]);
    assert_eq!(code, 0, "{err}");
    let v: serde_json::Value = serde_json::from_str(out.trim()).unwrap();
    let levels = v["noise"].as_array().unwrap();
    assert_eq!(levels.len(), 3);
    assert_eq!(levels[2]["sigma"], 0.05);
    let bytes = std::fs::read(&png).unwrap();
    assert_eq!(&bytes[1..4], b"PNG");
    assert!(bytes.len() > 5000);
    let (code, _, err) = sgnet(&["eval", "--oracle", "--noise", "0,-1", "--pairs", &dirs[1]]);
    assert_eq!(code, 2, "{err}");
    assert!(err.contains("≥ 0"), "{err}");
}

/// On-the-fly synthetic training with validation: val.jsonl per epoch and best.bpk.
#[test]
fn train_synth_on_the_fly_with_validation() {
    let dir = std::env::temp_dir().join(format!("sgnet-fly-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    // a validation set of two parts, the second deciding best.bpk
    let (val, val2) = (dir.join("val"), dir.join("rooms"));
    for (v, seed) in [(&val, "77"), (&val2, "78")] {
        let (code, _, err) = sgnet(&["synth", "--out", v.to_str().unwrap(), "--num", "1", "--seed", seed]);
        assert_eq!(code, 0, "{err}");
    }
    let run = dir.join("run");
    let (code, out, err) = sgnet(&[
        "train",
        "--config",
        "small",
        "--synth",
        "indoor",
        "--epoch-len",
        "2",
        "--max-iters",
        "4",
        "--val",
        val.to_str().unwrap(),
        val2.to_str().unwrap(),
        "--val-best",
        "rooms",
        "--out",
        run.to_str().unwrap(),
    ]);
    assert_eq!(code, 0, "{err}");
    assert!(out.contains("iter 4"), "{out}");
    let log = std::fs::read_to_string(run.join("log.jsonl")).unwrap();
    let names: Vec<String> = log
        .lines()
        .filter(|l| l.contains("\"loss\""))
        .map(|l| serde_json::from_str::<serde_json::Value>(l).unwrap()["pair"].as_str().unwrap().to_string())
        .collect();
    assert_eq!(names.len(), 4);
    // a new pair every step, also across epochs
    assert_eq!(names.iter().collect::<std::collections::HashSet<_>>().len(), 4, "{names:?}");
    let vals = std::fs::read_to_string(run.join("val.jsonl")).unwrap();
    assert_eq!(vals.lines().count(), 2, "{vals}");
    let v: serde_json::Value = serde_json::from_str(vals.lines().next().unwrap()).unwrap();
    let parts = v["validation"]["parts"].as_array().unwrap();
    assert_eq!(parts.len(), 2, "{v}");
    assert_eq!((parts[0]["name"].as_str(), parts[0]["decides_best"].as_bool()), (Some("val"), Some(false)), "{v}");
    assert_eq!((parts[1]["name"].as_str(), parts[1]["decides_best"].as_bool()), (Some("rooms"), Some(true)), "{v}");
    assert_eq!(v["validation"]["pairs"], 1, "only the deciding part: {v}");
    assert!(run.join("best.bpk").exists());
    let left: Vec<_> = std::fs::read_dir(&run).unwrap().map(|e| e.unwrap().file_name()).collect();
    assert!(!left.iter().any(|n| n.to_string_lossy().contains(".tmp")), "{left:?}");
    let st: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(run.join("state.json")).unwrap()).unwrap();
    assert_eq!(st["iter"], 4);
    // validation judges the network alone: four steps from scratch do not register the first
    // part's room, where the classical path of `auto` does
    let rr = |line: &str, part: usize| {
        let v: serde_json::Value = serde_json::from_str(line).unwrap();
        v["validation"]["parts"][part]["registration_recall"].as_f64().unwrap()
    };
    assert!(vals.lines().all(|l| rr(l, 0) == 0.0), "{vals}");
    // best.bpk follows the deciding part alone
    let best = vals.lines().map(|l| rr(l, 1)).fold(0.0, f64::max);
    assert_eq!(st["best_val_rr"].as_f64(), Some(best), "{vals}");
    assert!(err.contains("validation (the network alone"), "{err}");
    // a --val without pairs, or a --val-best that names no part, is a usage error before any training
    let empty = dir.join("empty");
    std::fs::create_dir_all(&empty).unwrap();
    for (k, (val_args, why)) in [
        (vec![empty.to_str().unwrap()], "no pairs folders"),
        (vec![val.to_str().unwrap(), "--val-best", "real"], "--val-best real"),
    ]
    .into_iter()
    .enumerate()
    {
        let out = dir.join(format!("bad{k}"));
        let mut args = vec!["train", "--config", "small", "--synth", "indoor", "--max-iters", "1", "--val"];
        args.extend(val_args);
        args.extend(["--out", out.to_str().unwrap()]);
        let (code, _, err) = sgnet(&args);
        assert_eq!(code, 2, "{err}");
        assert!(err.contains(why), "{err}");
        assert!(!out.exists());
    }
}

/// `sgnet bench train --json`: one timed training iteration with its phases, and with `--against`
/// the other configuration's step interleaved and the ratio of the two.
#[test]
fn bench_train_json() {
    let (code, out, err) =
        sgnet(&["bench", "train", "--config", "small", "--against", "small", "--runs", "1", "--json"]);
    assert_eq!(code, 0, "{err}");
    let v: serde_json::Value = serde_json::from_str(out.trim()).unwrap();
    for k in ["total_s", "forward_s", "backward_s", "optimizer_s", "collate_s"] {
        assert!(v[k].as_f64().is_some_and(|x| x > 0.0), "{k}: {v}");
    }
    let parts =
        ["collate_s", "forward_s", "backward_s", "optimizer_s"].iter().map(|k| v[*k].as_f64().unwrap()).sum::<f64>();
    assert!((parts - v["total_s"].as_f64().unwrap()).abs() < 0.05 * parts, "{v}");
    assert_eq!(v["reference_s"], 10.26);
    let b = &v["against"];
    assert_eq!(b["config"], "small", "{v}");
    let ratios = b["step_ratios"].as_array().unwrap();
    assert_eq!(ratios.len(), 1, "{v}");
    let expect = v["step_s"].as_f64().unwrap() / b["step_s"].as_f64().unwrap();
    assert!((ratios[0].as_f64().unwrap() - expect).abs() < 1e-9 * expect, "{v}");
    assert_eq!(b["median_step_ratio"], ratios[0], "{v}");
}

/// Self-pairs cut from a real 3DMatch scan train end to end.
#[test]
fn train_on_self_pairs_of_a_real_scan() {
    let Some(s) = sgnet_io::shared_dir(env!("CARGO_MANIFEST_DIR")) else { return };
    let dir = std::env::temp_dir().join(format!("sgnet-self-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    let scans = s.join("data/pairs/3dm_kitchen_6to5");
    let (code, out, err) = sgnet(&[
        "train",
        "--config",
        "small",
        "--self-pairs",
        scans.to_str().unwrap(),
        "--max-iters",
        "2",
        "--out",
        dir.to_str().unwrap(),
    ]);
    assert_eq!(code, 0, "{err}");
    assert!(out.contains("iter 2"), "{out}");
    let log = std::fs::read_to_string(dir.join("log.jsonl")).unwrap();
    assert!(
        log.lines().filter(|l| l.contains("\"loss\"")).all(|l| l.contains("\"pair\":\"self_3dm_kitchen_6to5_")),
        "{log}"
    );
}

/// `sgnet downsample`: one centroid per voxel, written as PLY; bad arguments are usage errors
/// and write nothing.
#[test]
fn downsample_writes_the_voxel_grid() {
    let dir = std::env::temp_dir().join(format!("sgnet-down-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).unwrap();
    // 4 × 4 × 1 points 1 cm apart → 2 × 2 voxels of 2 cm
    let mut txt = String::new();
    for i in 0..4 {
        for j in 0..4 {
            txt += &format!("{} {} 0.005\n", 0.005 + 0.01 * i as f64, 0.005 + 0.01 * j as f64);
        }
    }
    let src = dir.join("grid.xyz");
    std::fs::write(&src, txt).unwrap();
    let out = dir.join("down.ply");
    let (code, stdout, err) = sgnet(&["downsample", src.to_str().unwrap(), out.to_str().unwrap(), "--voxel", "0.02"]);
    assert_eq!(code, 0, "{err}");
    assert!(stdout.contains("16 → 4 points"), "{stdout}");
    let pts = sgnet_io::read_point_cloud(&out).unwrap().points;
    assert_eq!(pts.len(), 4);
    assert!(pts
        .iter()
        .all(|p| ((p[0] - 0.01).abs() < 1e-6 || (p[0] - 0.03).abs() < 1e-6) && (p[2] - 0.005).abs() < 1e-6));
    // --scale multiplies first: at ×2 the same voxel sees 1 point per 2 cm cell → 16
    let (code, stdout, _) =
        sgnet(&["downsample", src.to_str().unwrap(), out.to_str().unwrap(), "--voxel", "0.02", "--scale", "2"]);
    assert_eq!(code, 0);
    assert!(stdout.contains("16 → 16 points"), "{stdout}");
    let bad = dir.join("bad.ply");
    let (code, _, err) = sgnet(&["downsample", src.to_str().unwrap(), bad.to_str().unwrap(), "--voxel", "0"]);
    assert_eq!(code, 2, "{err}");
    assert!(err.contains("positive") && !bad.exists(), "{err}");
}

/// `--overlap` takes MIN,MAX within [0, 1].
#[test]
fn train_rejects_a_bad_overlap_range() {
    for bad in ["0.5,0.2", "0.5", "-0.1,0.5", "0.2,1.5"] {
        let arg = format!("--overlap={bad}");
        let (code, _, err) = sgnet(&["train", "--config", "small", "--synth", "indoor", &arg, "--max-iters", "0"]);
        assert_eq!(code, 2, "{bad}: {err}");
        assert!(err.contains("--overlap"), "{bad}: {err}");
    }
}

/// `--mix` takes one weight ≥ 1 per training source.
#[test]
fn train_rejects_a_mix_that_does_not_match_its_sources() {
    for bad in ["1", "1,0", "1,1,1"] {
        let arg = format!("--mix={bad}");
        let (code, _, err) = sgnet(&["train", "--config", "small", "--synth", "indoor", "--data", "missing-dir", &arg]);
        assert_eq!(code, 2, "{bad}: {err}");
        assert!(err.contains("--mix") && err.contains("one weight"), "{bad}: {err}");
    }
}

/// `eval --refine icp` runs ICP after LGR on every pair (the pose changes; the run reports).
#[test]
fn eval_with_icp_refinement() {
    let Some(s) = sgnet_io::shared_dir(env!("CARGO_MANIFEST_DIR")) else { return };
    let w = s.join("ref/small/small_model.safetensors");
    let pair = s.join("data/pairs/3dm_kitchen_6to5");
    let run = |refine: &str| {
        let (code, out, err) = sgnet(&[
            "eval",
            "--pairs",
            pair.to_str().unwrap(),
            "--weights",
            w.to_str().unwrap(),
            "--config",
            "small",
            "--refine",
            refine,
            "--json",
        ]);
        assert_eq!(code, 0, "{err}");
        let v: serde_json::Value = serde_json::from_str(&out).unwrap();
        v["pairs"][0]["rre_deg"].as_f64().unwrap()
    };
    let (plain, icp) = (run("none"), run("icp"));
    eprintln!("RRE without refinement {plain:.3}°, with ICP {icp:.3}°");
    assert!((plain - icp).abs() > 1e-6, "ICP did not change the pose");
}

/// The five 7-scenes-redkitchen fragments of the shared pairs (0, 5, 6, 21, 34) with their
/// ground-truth poses chained from the benchmark's gt.log files (3DMatch and 3DLoMatch list all
/// ten pairs between them): `sgnet reconstruct` writes the map, the poses and the picture, and
/// `sgnet eval --reconstruct` scores it.
#[test]
fn reconstruct_the_five_kitchen_fragments() {
    let Some(s) = sgnet_io::shared_dir(env!("CARGO_MANIFEST_DIR")) else { return };
    let dir = std::env::temp_dir().join(format!("sgnet-k5-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let p = s.join("data/pairs");
    let frags = [
        (0, "3dm_kitchen_6to0_geotr/tgt_xyz.ply"),
        (5, "3dm_kitchen_6to5/tgt_xyz.ply"),
        (6, "3dm_kitchen_6to5/src_xyz.ply"),
        (21, "3dlm_kitchen_34to21_predator/tgt_xyz.ply"),
        (34, "3dlm_kitchen_34to21_predator/src_xyz.ply"),
    ];
    for (id, f) in frags {
        std::fs::copy(p.join(f), dir.join(format!("frag{id:02}.ply"))).unwrap();
    }
    let bench = s.join("data/3DMatch/metadata/benchmarks");
    let mut rel = std::collections::HashMap::new();
    for b in ["3DMatch", "3DLoMatch"] {
        for e in sgnet_io::metadata::read_gt_log(bench.join(b).join("7-scenes-redkitchen/gt.log")).unwrap() {
            rel.insert((e.ref_id, e.src_id), sgnet::Rigid::from_rows(&e.transform));
        }
    }
    let x5 = rel[&(0, 5)];
    let truth = [sgnet::Rigid::identity(), x5, rel[&(0, 6)], x5.compose(&rel[&(5, 21)]), rel[&(0, 34)]];
    // the chain agrees with the pairs it did not use
    let x = |id: usize| truth[frags.iter().position(|f| f.0 == id).unwrap()];
    for (i, j) in [(5, 6), (6, 21), (21, 34), (5, 34)] {
        let e = x(i).compose(&rel[&(i, j)]).inverse().compose(&x(j));
        assert!(e.translation.norm() < 1e-3, "gt.log pair ({i}, {j}) disagrees");
    }
    let entries: Vec<_> = truth
        .iter()
        .enumerate()
        .map(|(k, t)| sgnet_io::metadata::LogEntry { ref_id: k, src_id: k, num_fragments: 5, transform: t.to_rows() })
        .collect();
    std::fs::write(dir.join("poses.log"), sgnet_io::metadata::format_log(&entries)).unwrap();

    // outputs beside the scans' folder, not in it (its cloud files are the scans)
    let o = dir.join("out");
    std::fs::create_dir_all(&o).unwrap();
    let (map, poses, png) = (o.join("map.ply"), o.join("poses.log"), o.join("map.png"));
    let d = dir.to_str().unwrap();
    let (code, out, err) = sgnet(&[
        "reconstruct",
        d,
        "--out",
        map.to_str().unwrap(),
        "--poses",
        poses.to_str().unwrap(),
        "--png",
        png.to_str().unwrap(),
        "--colors",
        "--method",
        "fpfh",
        "--json",
    ]);
    assert_eq!(code, 0, "{err}");
    let v: serde_json::Value = serde_json::from_str(out.trim()).unwrap();
    let pairwise = v["edges"].as_array().unwrap().iter().filter(|e| e["origin"] != "scan_to_map").count();
    assert_eq!(pairwise, 10, "every pair of five");
    assert!(std::fs::metadata(&png).unwrap().len() > 1000);
    assert!(!sgnet::read_cloud(&map).unwrap().is_empty());
    let written = sgnet_io::metadata::read_gt_log(&poses).unwrap();
    assert_eq!(written.len(), 5 - v["unlinked"].as_array().unwrap().len());
    // issue 32: each scan's support; 34 is held by the scan-to-map edges' loop, not one bridge
    let support: Vec<&str> =
        v["scans"].as_array().unwrap().iter().map(|s| s["support"]["support"].as_str().unwrap()).collect();
    assert_eq!(support, ["anchor", "loops", "loops", "loops", "loops"], "{}", v["scans"]);

    let (code, out, err) = sgnet(&["eval", "--reconstruct", d, "--method", "fpfh", "--json"]);
    assert_eq!(code, 0, "{err}");
    let v: serde_json::Value = serde_json::from_str(out.trim()).unwrap();
    let scans = v["evaluation"]["scans"].as_array().unwrap();
    // issue 20's target: every fragment within 5° and 0.2 m. 34 meets each other fragment only
    // at 3DLoMatch overlaps and its one verified pairwise pose (with 21) is wrong: the
    // scan-to-map stage places it against the other four. 21 (0.17 m), two edges from the
    // anchor, needs every edge's fine ICP: with the verification's polish alone it is 0.23 m off
    for s in scans {
        let (r, t) = (s["rre_deg"].as_f64().unwrap(), s["rte"].as_f64().unwrap());
        assert!(r < 5.0 && t < 0.2, "fragment {}: {r}° {t} m", s["index"]);
    }
    let edges = v["edges"].as_array().unwrap();
    // the wrong 21–34 pose: failed by its flat overlap since issue 28 §3, outvoted before
    assert!(
        edges.iter().any(|e| e["target"] == 3
            && e["source"] == 4
            && e["origin"] == "registered"
            && (e["status"].get("outvoted").is_some() || e["status"].get("failed").is_some())),
        "the wrong 21–34 pose is not kept: {edges:?}"
    );
    assert!(edges.iter().filter(|e| e["origin"] == "scan_to_map" && e["status"] == "kept").count() >= 2);
    let _ = std::fs::remove_dir_all(&dir);
}

/// Issue 32: fragments 6, 21 and 34 of the kitchen without the scan-to-map stage form a chain
/// 6–21–34 of two kept edges that no loop checks (21–34 is 126° off; kept with `--min-confidence 0.05`, as its flat overlap fails it at the default bar): both far scans are named
/// bridge-only in the text, the JSON and the summary, and `--strict` leaves them unplaced (not in
/// the poses or the map).
#[test]
fn reconstruct_names_bridge_only_scans_and_strict_leaves_them_out() {
    let Some(s) = sgnet_io::shared_dir(env!("CARGO_MANIFEST_DIR")) else { return };
    let p = s.join("data/pairs");
    let scans = [
        p.join("3dm_kitchen_6to5/src_xyz.ply"),
        p.join("3dlm_kitchen_34to21_predator/tgt_xyz.ply"),
        p.join("3dlm_kitchen_34to21_predator/src_xyz.ply"),
    ];
    let dir = std::env::temp_dir().join(format!("sgnet-strict-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let (map, log) = (dir.join("map.ply"), dir.join("poses.log"));
    let run = |extra: &[&str]| {
        let mut args = vec!["reconstruct"];
        args.extend(scans.iter().map(|f| f.to_str().unwrap()));
        args.extend(["--out", map.to_str().unwrap(), "--poses", log.to_str().unwrap()]);
        args.extend(["--method", "fpfh", "--no-scan-to-map"]);
        args.extend(extra);
        let (code, out, err) = sgnet(&args);
        assert_eq!(code, 0, "{err}");
        out
    };
    // at the default bar the wrong 21–34 edge fails (its overlap is one plane, and the fit on it
    // is loose: issue 28 §3; reported 0.006) and 34 is unlinked; a bar near zero keeps it, the
    // unchecked chain this test is about
    let text = run(&[]);
    assert!(text.contains("2 of 3 scans placed") && text.contains("not linked"), "{text}");
    let run = |extra: &[&str]| run(&[&["--min-confidence", "0.001"], extra].concat());
    let text = run(&[]);
    assert!(text.contains("3 of 3 scans placed (2 weakly: on one unchecked edge"), "{text}");
    let v: serde_json::Value = serde_json::from_str(run(&["--strict", "--json"]).trim()).unwrap();
    let scans = v["scans"].as_array().unwrap();
    assert_eq!(scans[0]["support"]["support"], "anchor", "{v}");
    for s in &scans[1..] {
        assert_eq!(s["support"]["support"], "bridge_only", "{s}");
        assert!(s["pose"].is_null() && s["support"]["placed"] == false, "{s}");
    }
    assert_eq!(sgnet_io::metadata::read_gt_log(&log).unwrap().len(), 1, "only the anchor's pose");
    let _ = std::fs::remove_dir_all(&dir);
}

/// `sgnet synth --sequence`: a generated room seen from a moving depth camera, scans and exact
/// poses; `sgnet eval --reconstruct` places every scan within 2 voxels (ATE). Bad requests are
/// usage errors that write nothing.
#[test]
fn a_generated_sequence_reconstructs() {
    let dir = std::env::temp_dir().join(format!("sgnet-seq-{}", std::process::id()));
    let d = dir.to_str().unwrap();
    let (code, out, err) = sgnet(&["synth", "--sequence", "6", "--kind", "indoor", "--out", d, "--seed", "3"]);
    assert_eq!(code, 0, "{err}");
    assert!(out.contains("6 indoor scans"), "{out}");
    assert_eq!(sgnet_io::metadata::read_gt_log(dir.join("poses.log")).unwrap().len(), 6);
    let (code, out, err) = sgnet(&["eval", "--reconstruct", d, "--method", "fpfh", "--json"]);
    assert_eq!(code, 0, "{err}");
    let v: serde_json::Value = serde_json::from_str(out.trim()).unwrap();
    let e = &v["evaluation"];
    let voxel = v["max_correspondence_distance"].as_f64().unwrap() / 1.5;
    let ate = e["ate_rmse"].as_f64().unwrap();
    eprintln!("ATE {ate:.4} = {:.2} voxels; worst RRE {}", ate / voxel, e["max_rre_deg"]);
    assert_eq!(e["placed"], 6, "{e}");
    assert!(ate <= 2.0 * voxel, "ATE {ate} over 2 voxels ({voxel})");
    let _ = std::fs::remove_dir_all(&dir);
    for bad in [["--sequence", "1", "--kind", "indoor"], ["--sequence", "4", "--kind", "self"]] {
        let other = dir.with_extension("bad");
        let mut args = vec!["synth", "--out", other.to_str().unwrap()];
        args.extend(bad);
        let (code, _, err) = sgnet(&args);
        assert_eq!(code, 2, "{bad:?}: {err}");
        assert!(err.contains("--sequence"), "{err}");
        assert!(!other.exists());
    }
}

/// Two scans that do not overlap: nothing links, a non-zero exit that says so, no map written.
#[test]
fn reconstruct_with_nothing_linking_fails_cleanly() {
    let Some(s) = sgnet_io::shared_dir(env!("CARGO_MANIFEST_DIR")) else { return };
    let p = s.join("data/pairs");
    let out = std::env::temp_dir().join(format!("sgnet-nolink-{}.ply", std::process::id()));
    let a = p.join("bunny_045to000/src_xyz.ply");
    let b = p.join("3dm_kitchen_6to5/tgt_xyz.ply");
    let (code, _, err) = sgnet(&[
        "reconstruct",
        a.to_str().unwrap(),
        b.to_str().unwrap(),
        "--out",
        out.to_str().unwrap(),
        "--method",
        "fpfh",
    ]);
    assert_ne!(code, 0);
    assert!(err.contains("nothing links"), "{err}");
    assert!(!out.exists());
}

/// `sgnet pseudo-pairs`: two places of the shared training scans (two scans each) become pairs
/// folders with a pseudo ground truth that `sgnet eval` reads back as a correct registration.
#[test]
fn pseudo_pairs_from_real_scans_of_one_place() {
    let Some(s) = sgnet_io::shared_dir(env!("CARGO_MANIFEST_DIR")) else { return };
    let t = s.join("data/train-scans");
    let out = std::env::temp_dir().join(format!("sgnet-pseudo-{}", std::process::id()));
    let scans = ["pcl_room_scan1.ply", "pcl_room_scan2.ply", "ethasl_lpm_cloud00000.ply", "ethasl_lpm_cloud00002.ply"];
    let mut args: Vec<String> = vec!["pseudo-pairs".into()];
    args.extend(scans.iter().map(|f| t.join(f).to_string_lossy().into_owned()));
    args.extend(["--out".into(), out.to_string_lossy().into_owned(), "--json".into()]);
    // at the small model's scale, so that `sgnet train --data` takes them
    args.extend(["--scale-to".into(), "sgnet-small".into()]);
    let refs: Vec<&str> = args.iter().map(String::as_str).collect();
    let (code, stdout, err) = sgnet(&refs);
    assert_eq!(code, 0, "{err}");
    let v: serde_json::Value = serde_json::from_str(stdout.trim()).unwrap();
    // one pair per place (the two places never meet)
    assert_eq!(v["pairs"].as_array().unwrap().len(), 2, "{v}");
    assert_eq!(v["kept"], 2, "{v}");
    let dir = out.join("pcl_room_scan2__to__pcl_room_scan1");
    let md = std::fs::read_to_string(dir.join("SOURCE.md")).unwrap();
    assert!(md.contains("Pseudo ground truth") && md.contains("Kind: indoor") && md.contains("multiplied by"), "{md}");
    let (code, stdout, err) = sgnet(&["eval", "--pairs", dir.to_str().unwrap(), "--method", "fpfh", "--json"]);
    assert_eq!(code, 0, "{err}");
    let e: serde_json::Value = serde_json::from_str(stdout.trim()).unwrap();
    assert_eq!(e["pairs"][0]["success"], true, "{e}");
    let _ = std::fs::remove_dir_all(&out);
}
