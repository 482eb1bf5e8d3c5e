//! `sgnet bench prep`: pyramid construction on a pair, median over runs (SPEC §2; the reference
//! C++/nanoflann collate takes 0.23 s on the 2-core machine, shared/ref/README.md).

use crate::CliError;
use sgnet_geom::{build_pyramid, PyramidConfig, StepTimes};
use std::path::Path;
use std::time::Instant;

const DEMO_SRC: &[u8] = include_bytes!("../../../assets/demo/src.npy");
const DEMO_REF: &[u8] = include_bytes!("../../../assets/demo/ref.npy");
/// shared/ref/README.md: preprocessing of the PyTorch/C++ reference per pair.
const REFERENCE_PREP_S: f64 = 0.23;

/// (ref, src) points.
pub type Pair = (Vec<[f32; 3]>, Vec<[f32; 3]>);

pub fn demo_pair() -> Pair {
    let parse = |b: &[u8]| {
        sgnet_io::parse_point_cloud(b, sgnet_io::Format::Npy, Default::default())
            .expect("the bundled demo pair is valid")
            .points
    };
    (parse(DEMO_REF), parse(DEMO_SRC))
}

fn load_pair(dir: &Path) -> Result<Pair, CliError> {
    let pick = |names: &[&str]| names.iter().map(|n| dir.join(n)).find(|p| p.exists());
    let r = pick(&["ref.npy", "tgt_xyz.ply"])
        .ok_or_else(|| CliError::Usage(format!("{}: no ref.npy or tgt_xyz.ply", dir.display())))?;
    let s = pick(&["src.npy", "src_xyz.ply"])
        .ok_or_else(|| CliError::Usage(format!("{}: no src.npy or src_xyz.ply", dir.display())))?;
    Ok((sgnet_io::read_point_cloud(r)?.points, sgnet_io::read_point_cloud(s)?.points))
}

fn median(mut v: Vec<f64>) -> f64 {
    v.sort_by(f64::total_cmp);
    v[v.len() / 2]
}

pub fn prep(pair: Option<&Path>, runs: usize, json: bool) -> Result<(), CliError> {
    let (ref_, src) = match pair {
        Some(d) => load_pair(d)?,
        None => demo_pair(),
    };
    let cfg = PyramidConfig::threedmatch();
    let runs = runs.max(1);
    build_pyramid(&ref_, &src, &cfg)?; // warm-up (thread pool, page faults)
    let mut totals = Vec::new();
    let mut steps: Vec<StepTimes> = Vec::new();
    let mut counts = Vec::new();
    for _ in 0..runs {
        let t = Instant::now();
        let (p, s) = build_pyramid(&ref_, &src, &cfg)?;
        totals.push(t.elapsed().as_secs_f64());
        steps.push(s);
        counts = p.lengths.iter().map(|l| l[0] + l[1]).collect();
    }
    let med = |f: fn(&StepTimes) -> f64| median(steps.iter().map(f).collect());
    let total = median(totals.clone());
    let threads = rayon::current_num_threads();
    if json {
        let v = serde_json::json!({
            "total_s": total,
            "steps": {
                "subsample_s": med(|s| s.subsample_s),
                "neighbors_s": med(|s| s.neighbors_s),
                "subsampling_s": med(|s| s.subsampling_s),
                "upsampling_s": med(|s| s.upsampling_s),
            },
            "runs": runs,
            "threads": threads,
            "points_per_level": counts,
            "reference_s": REFERENCE_PREP_S,
            "ratio_to_reference": total / REFERENCE_PREP_S,
        });
        println!("{v}");
    } else {
        println!(
            "pyramid (3DMatch config, 4 levels, limits {:?}) on {} + {} points, {threads} threads, median of {runs}:",
            cfg.neighbor_limits,
            ref_.len(),
            src.len()
        );
        println!("  points per level   {counts:?}");
        println!("  voxel subsampling  {:8.4} s", med(|s| s.subsample_s));
        println!("  neighbors          {:8.4} s", med(|s| s.neighbors_s));
        println!("  subsampling        {:8.4} s", med(|s| s.subsampling_s));
        println!("  upsampling         {:8.4} s", med(|s| s.upsampling_s));
        println!(
            "  total              {total:8.4} s  ({:.2}× the reference's {REFERENCE_PREP_S} s)",
            total / REFERENCE_PREP_S
        );
    }
    Ok(())
}
