//! FPFH and normals against Open3D 0.20 (`estimate_normals` with a hybrid search, oriented to a
//! camera point, then `compute_fpfh_feature`) on the shipped demo cloud: the reference was written
//! by scripts/fpfh_reference.py for every 20th point.

use sgnet_geom::{compute_fpfh, estimate_normals, HybridSearch, Orientation};

#[test]
fn normals_and_fpfh_match_open3d() {
    let root = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../..");
    let text = std::fs::read_to_string(root.join("crates/geom/tests/data/fpfh_open3d.json")).unwrap();
    let r: serde_json::Value = serde_json::from_str(&text).unwrap();
    let cloud = sgnet_io::read_point_cloud(root.join(r["cloud"].as_str().unwrap())).unwrap().points;
    assert_eq!(cloud.len(), r["num_points"].as_u64().unwrap() as usize);
    let f = |k: &str| r[k].as_f64().unwrap();
    let cam: Vec<f64> = r["camera"].as_array().unwrap().iter().map(|x| x.as_f64().unwrap()).collect();
    let ns = HybridSearch::new(f("normal_radius"), r["normal_max_nn"].as_u64().unwrap() as usize);
    let normals = estimate_normals(&cloud, &ns, Orientation::TowardsPoint([cam[0], cam[1], cam[2]]));
    let fs = HybridSearch::new(f("fpfh_radius"), r["fpfh_max_nn"].as_u64().unwrap() as usize);
    let feats = compute_fpfh(&cloud, &normals, &fs);
    // Open3D gives a point it cannot fit a plane to the normal (0, 0, 1) and keeps it; we give it
    // none and leave it out. Compare where no point within two FPFH radii (the neighbours'
    // neighbours) lacks a normal.
    let index = sgnet_geom::CloudIndex::new(&cloud);
    let r2 = (2.0 * f("fpfh_radius")).powi(2) as f32;
    let clean = |i: usize| {
        let mut nb = Vec::new();
        index.within_unsorted(&cloud[i], r2, &mut nb);
        nb.iter().all(|&(_, j)| sgnet_geom::has_normal(&normals[j as usize]))
    };
    let (mut worst_normal, mut worst_bin, mut total, mut exact) = (0f64, 0f64, 0usize, 0usize);
    let mut off_points = 0;
    for p in r["points"].as_array().unwrap() {
        let i = p["index"].as_u64().unwrap() as usize;
        let n: Vec<f64> = p["normal"].as_array().unwrap().iter().map(|x| x.as_f64().unwrap()).collect();
        let want: Vec<f64> = p["fpfh"].as_array().unwrap().iter().map(|x| x.as_f64().unwrap()).collect();
        // Open3D gives (0, 0, 1) where it cannot fit a plane; we give no normal
        if sgnet_geom::has_normal(&normals[i]) {
            let d = (0..3).map(|k| (normals[i][k] as f64 - n[k]).abs()).fold(0.0, f64::max);
            worst_normal = worst_normal.max(d);
        }
        if !clean(i) {
            continue;
        }
        let diff = (0..33).map(|k| (feats[i][k] as f64 - want[k]).abs()).fold(0.0, f64::max);
        total += 1;
        if diff < 1e-3 {
            exact += 1;
        } else {
            off_points += 1;
        }
        worst_bin = worst_bin.max(diff);
    }
    eprintln!("normals: worst component {worst_normal:.2e}; FPFH: {exact}/{total} points within 1e-3 per bin, worst bin {worst_bin:.2e}");
    assert!(worst_normal < 1e-4, "normals differ by {worst_normal}");
    assert!(total >= 150, "only {total} comparable points");
    // float32 points: a pair exactly on a bin edge may land in the neighbouring bin
    assert!(off_points * 50 <= total, "{off_points} of {total} points differ by more than 1e-3 in a bin");
}
