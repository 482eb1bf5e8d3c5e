//! Parity of the preprocessing with the official C++ ops (SPEC §2, §7, §11.2) on shared/ref:
//! grid subsampling (exact, in the reference's order), radius search (same neighbour sets per row;
//! rows may differ only by which of several *equidistant* points survive truncation, counted and
//! bounded by shared/ref/aux/radius_search_tie_analysis.json), weighted Procrustes (≤ 1e-5) and the
//! demo pair's 4-level pyramid level by level.

use sgnet_geom::{
    build_pyramid, grid_subsample_stacked, radius_search, squared_distance, weighted_procrustes, NeighborMatrix,
    PyramidConfig, VoxelOrder,
};
use sgnet_io::npy::read_npy;
use std::path::{Path, PathBuf};

/// shared/ref/README.md: transform tolerance of a float32 port.
const TRANSFORM_TOL: f64 = 1e-5;

fn shared() -> Option<PathBuf> {
    sgnet_io::shared_dir(env!("CARGO_MANIFEST_DIR"))
}

fn points(p: &Path) -> Vec<[f32; 3]> {
    read_npy(p).unwrap().to_points().unwrap()
}

fn ints(p: &Path) -> (Vec<usize>, Vec<i64>) {
    let a = read_npy(p).unwrap();
    (a.shape.clone(), a.to_i64_vec())
}

/// Compares a neighbour matrix with the reference. Returns the number of rows whose sets differ;
/// panics unless every difference is a choice among points tied at the truncation distance.
fn compare_neighbors(
    name: &str,
    ours: &NeighborMatrix,
    reference: &Path,
    queries: &[[f32; 3]],
    supports: &[[f32; 3]],
) -> usize {
    let (shape, want) = ints(reference);
    assert_eq!(shape, vec![ours.rows, ours.cols], "{name}: shape");
    let shadow = ours.shadow as i64;
    let mut differing = 0;
    for i in 0..ours.rows {
        let mut a: Vec<i64> = ours.row(i).iter().map(|&j| j as i64).filter(|&j| j != shadow).collect();
        let mut b: Vec<i64> =
            want[i * ours.cols..(i + 1) * ours.cols].iter().copied().filter(|&j| j != shadow).collect();
        assert_eq!(a.len(), b.len(), "{name}: row {i} neighbour count");
        a.sort_unstable();
        b.sort_unstable();
        if a == b {
            continue;
        }
        differing += 1;
        let d = |j: i64| squared_distance(&queries[i], &supports[j as usize]);
        let cut = a.iter().map(|&j| d(j)).fold(0f32, f32::max);
        let below = |v: &Vec<i64>| v.iter().copied().filter(|&j| d(j) < cut).collect::<Vec<_>>();
        assert_eq!(below(&a), below(&b), "{name}: row {i} differs below the truncation distance");
        for j in a.iter().chain(&b) {
            if !(a.contains(j) && b.contains(j)) {
                assert_eq!(d(*j), cut, "{name}: row {i}: {j} differs but is not tied at the cut");
            }
        }
    }
    differing
}

#[test]
fn grid_and_radius_ops_match_the_official_cpp() {
    let Some(s) = shared() else { return };
    let d = s.join("ref/ops/grid_radius");
    let pts = points(&d.join("points.npy"));
    let (_, len) = ints(&d.join("lengths.npy"));
    let lengths = [len[0] as usize, len[1] as usize];
    let (sub, sub_len) = grid_subsample_stacked(&pts, &lengths, 0.1, VoxelOrder::Reference);
    let want = points(&d.join("sub_points.npy"));
    let (_, want_len) = ints(&d.join("sub_lengths.npy"));
    assert_eq!(sub_len, vec![want_len[0] as usize, want_len[1] as usize]);
    assert_eq!(sub, want, "grid_subsample: bitwise equal, same order");
    // sorted order: the same set
    let (mut sorted, _) = grid_subsample_stacked(&pts, &lengths, 0.1, VoxelOrder::Sorted);
    let key = |p: &[f32; 3]| (p[0].to_bits(), p[1].to_bits(), p[2].to_bits());
    let mut w = want.clone();
    sorted.sort_by_key(key);
    w.sort_by_key(key);
    assert_eq!(sorted, w);

    let sl = [sub_len[0], sub_len[1]];
    let m = radius_search(&pts, &lengths, &pts, &lengths, 0.125, 0);
    assert_eq!(compare_neighbors("neighbors_unlimited", &m, &d.join("neighbors_unlimited.npy"), &pts, &pts), 0);
    let m = radius_search(&sub, &sl, &pts, &lengths, 0.125, 20);
    let n1 = compare_neighbors("subsampling_20", &m, &d.join("subsampling_20.npy"), &sub, &pts);
    let m = radius_search(&pts, &lengths, &sub, &sl, 0.25, 20);
    let n2 = compare_neighbors("upsampling_20", &m, &d.join("upsampling_20.npy"), &pts, &sub);
    assert_eq!(n1 + n2, 0, "random clouds have no distance ties");
}

#[test]
fn procrustes_matches_the_reference() {
    let Some(s) = shared() else { return };
    let d = s.join("ref/ops/procrustes");
    let src = read_npy(&d.join("src_points.npy")).unwrap().to_f32_vec();
    let ref_ = read_npy(&d.join("ref_points.npy")).unwrap().to_f32_vec();
    let w = read_npy(&d.join("weights.npy")).unwrap().to_f32_vec();
    let want = read_npy(&d.join("output_transform.npy")).unwrap().to_f64_vec();
    let rows = |v: &[f32], b: usize| {
        (0..60)
            .map(|i| {
                let o = (b * 60 + i) * 3;
                [v[o], v[o + 1], v[o + 2]]
            })
            .collect::<Vec<_>>()
    };
    for b in 0..4 {
        let t = weighted_procrustes(&rows(&src, b), &rows(&ref_, b), Some(&w[b * 60..(b + 1) * 60])).to_rows();
        for i in 0..4 {
            for j in 0..4 {
                let e = (t[i][j] - want[b * 16 + i * 4 + j]).abs();
                assert!(e <= TRANSFORM_TOL, "batch {b} [{i}][{j}]: {} vs {}", t[i][j], want[b * 16 + i * 4 + j]);
            }
        }
    }
    let want = read_npy(&d.join("unbatched_output_transform.npy")).unwrap().to_f64_vec();
    let t = weighted_procrustes(&rows(&src, 0), &rows(&ref_, 0), None).to_rows();
    for i in 0..16 {
        assert!((t[i / 4][i % 4] - want[i]).abs() <= TRANSFORM_TOL);
    }
}

#[test]
fn demo_pair_pyramid_matches_the_reference_level_by_level() {
    let Some(s) = shared() else { return };
    let pair = s.join("data/pairs/3dm_kitchen_6to0_geotr");
    let ref_ = sgnet_io::read_point_cloud(pair.join("ref.npy")).unwrap().points;
    let src = sgnet_io::read_point_cloud(pair.join("src.npy")).unwrap().points;
    let r = s.join("ref/small");
    let cfg = PyramidConfig::threedmatch();
    let (p, _) = build_pyramid(&ref_, &src, &cfg).unwrap();
    for l in 0..4 {
        let (_, len) = ints(&r.join(format!("in_lengths_{l}.npy")));
        assert_eq!(p.lengths[l], [len[0] as usize, len[1] as usize], "level {l} counts");
        assert_eq!(
            p.points[l],
            points(&r.join(format!("in_points_{l}.npy"))),
            "level {l} points, bitwise and in order"
        );
    }
    // Rows whose truncated neighbour set differs from the reference's only by tie choice; the
    // reference analysis found these counts against a canonical (distance, index) order.
    let bound = |name: &str| -> usize {
        let a: serde_json::Value =
            serde_json::from_slice(&std::fs::read(s.join("ref/aux/radius_search_tie_analysis.json")).unwrap()).unwrap();
        a[name]["rows_truncated_set_differs"].as_u64().unwrap() as usize
    };
    let mut report = Vec::new();
    for l in 0..4 {
        let name = format!("neighbors_{l}");
        let n =
            compare_neighbors(&name, &p.neighbors[l], &r.join(format!("in_{name}.npy")), &p.points[l], &p.points[l]);
        assert!(n <= bound(&name), "{name}: {n} tie rows");
        report.push((name, n));
        if l < 3 {
            let name = format!("subsampling_{l}");
            let n = compare_neighbors(
                &name,
                &p.subsampling[l],
                &r.join(format!("in_{name}.npy")),
                &p.points[l + 1],
                &p.points[l],
            );
            assert!(n <= bound(&name), "{name}: {n} tie rows");
            report.push((name, n));
            let name = format!("upsampling_{l}");
            let n = compare_neighbors(
                &name,
                &p.upsampling[l],
                &r.join(format!("in_{name}.npy")),
                &p.points[l],
                &p.points[l + 1],
            );
            assert!(n <= bound(&name), "{name}: {n} tie rows");
            report.push((name, n));
        }
    }
    eprintln!("tie-only row differences: {report:?}");
}
