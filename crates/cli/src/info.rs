//! `sgnet info`: what a file holds, so users can check units and density before registering;
//! `sgnet downsample`: the voxel grid of SPEC §2.1 as a file-to-file tool.

use crate::CliError;
use sgnet_geom::stats::{bounds, estimate_spacing};
use sgnet_io::{read_point_cloud_with, ReadOptions};
use std::path::PathBuf;

pub fn run(files: &[PathBuf], drop_invalid: bool, json: bool) -> Result<(), CliError> {
    let opts = ReadOptions { drop_non_finite: drop_invalid, ..Default::default() };
    for f in files {
        let cloud = read_point_cloud_with(f, opts)?;
        let (lo, hi) = bounds(&cloud.points).expect("readers never return empty clouds");
        let spacing = estimate_spacing(&cloud.points, 4000);
        let extent = [hi[0] - lo[0], hi[1] - lo[1], hi[2] - lo[2]];
        if json {
            let v = serde_json::json!({
                "file": f.display().to_string(),
                "points": cloud.len(),
                "min": lo, "max": hi, "extent": extent,
                "spacing": spacing,
            });
            println!("{v}");
        } else {
            println!("{}", f.display());
            println!("  points   {}", cloud.len());
            println!("  min      {:>10.4} {:>10.4} {:>10.4}", lo[0], lo[1], lo[2]);
            println!("  max      {:>10.4} {:>10.4} {:>10.4}", hi[0], hi[1], hi[2]);
            println!("  extent   {:>10.4} {:>10.4} {:>10.4}", extent[0], extent[1], extent[2]);
            match spacing {
                Some(s) => println!("  spacing  {s:.5} (median nearest-neighbour distance)"),
                None => println!("  spacing  n/a (fewer than 2 points)"),
            }
        }
    }
    Ok(())
}

pub fn downsample(
    input: &std::path::Path,
    output: &std::path::Path,
    voxel: f64,
    scale: f64,
    drop_invalid: bool,
) -> Result<(), CliError> {
    if !(voxel.is_finite() && voxel > 0.0 && scale.is_finite() && scale > 0.0) {
        return Err(CliError::Usage(format!("--voxel {voxel} --scale {scale}: both must be positive")));
    }
    let opts = ReadOptions { drop_non_finite: drop_invalid, ..Default::default() };
    let cloud = read_point_cloud_with(input, opts)?;
    let pts = sgnet::pipeline::scale_points(&cloud.points, scale);
    let out = sgnet_geom::grid_subsample(&pts, voxel as f32, sgnet_geom::VoxelOrder::Sorted);
    sgnet_io::write_ply(output, &out)?;
    println!("{}: {} → {} points (voxel {voxel}, scale {scale})", output.display(), cloud.len(), out.len());
    Ok(())
}
