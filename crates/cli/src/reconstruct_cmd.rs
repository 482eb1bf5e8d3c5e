//! `sgnet reconstruct SCANS...|DIR --out map.ply`: many scans to one map through
//! `sgnet::reconstruct` (pairwise registration + robust pose graph); writes the merged cloud,
//! the poses (.log and JSON) and a top-view picture of the map with its pose graph.

use crate::register_cmd::MethodArgs;
use crate::CliError;
use sgnet::page::scan_colour;
use sgnet::reconstruct::{EdgeOrigin, EdgeStatus, MapAttempt, MapSource, Reconstruction, Support};
use sgnet::{ReconstructOptions, Rigid};
use sgnet_io::metadata::{format_log, LogEntry};
use sgnet_io::{read_point_cloud_with, write_atomic, write_ply, write_ply_rgb, ReadOptions};
use std::path::{Path, PathBuf};

#[derive(clap::Args)]
pub struct ReconstructArgs {
    /// Scan files, or folders whose cloud files (sorted by name) are the scans.
    #[arg(required = true)]
    pub scans: Vec<PathBuf>,
    /// The merged cloud (binary PLY).
    #[arg(long)]
    pub out: PathBuf,
    /// Every placed scan's pose (3DMatch .log: `k k n` then the 4×4 mapping scan k into the map).
    #[arg(long)]
    pub poses: Option<PathBuf>,
    /// A top view of the map, scans coloured, with the pose graph (kept edges solid, rejected dashed).
    #[arg(long)]
    pub png: Option<PathBuf>,
    /// Voxel of the merged cloud in the scans' units (default: the registration's resolution).
    #[arg(long)]
    pub voxel: Option<f64>,
    /// Colour each scan's points in the merged cloud.
    #[arg(long)]
    pub colors: bool,
    /// Print one JSON object instead of text.
    #[arg(long)]
    pub json: bool,
    /// Skip points with NaN/inf coordinates instead of failing.
    #[arg(long)]
    pub drop_invalid: bool,
    /// Above 30 scans: successors in the given order each scan is paired with.
    #[arg(long, default_value_t = 2)]
    pub window: usize,
    /// Above 30 scans: loop candidates per scan (most alike by a global FPFH descriptor).
    #[arg(long, default_value_t = 3)]
    pub loop_candidates: usize,
    /// Skip the scan-to-map stage (scans that no cycle checks, or unlinked, registered again
    /// against the map of the others).
    #[arg(long)]
    pub no_scan_to_map: bool,
    /// An interactive page of the map: scans coloured (show / hide each), the pose graph.
    #[arg(long)]
    pub html: Option<PathBuf>,
    /// Points the page keeps over all scans (voxel-decimated beyond).
    #[arg(long, default_value_t = sgnet::page::DEFAULT_POINTS)]
    pub html_points: usize,
    /// Leave unplaced the scans that rest on a bridge (a kept edge no loop checks) rather than
    /// place them on that one registration.
    #[arg(long)]
    pub strict: bool,
    #[command(flatten)]
    pub m: MethodArgs,
}

/// The scan files of `inputs`: files as given, folders expanded to their cloud files by name.
pub fn scan_files(inputs: &[PathBuf]) -> Result<Vec<PathBuf>, CliError> {
    let mut out = Vec::new();
    for p in inputs {
        if p.is_dir() {
            let mut files: Vec<PathBuf> = std::fs::read_dir(p)
                .map_err(|e| CliError::Usage(format!("{}: {e}", p.display())))?
                .filter_map(|e| e.ok().map(|e| e.path()))
                .filter(|f| {
                    f.is_file()
                        && f.extension().and_then(|x| x.to_str()).is_some_and(|x| {
                            ["ply", "pcd", "npy", "pth", "bin", "xyz", "txt", "csv"]
                                .contains(&x.to_ascii_lowercase().as_str())
                        })
                        && !f.file_name().is_some_and(|n| n.to_string_lossy().starts_with("poses"))
                })
                .collect();
            files.sort();
            out.extend(files);
        } else {
            out.push(p.clone());
        }
    }
    if out.len() < 2 {
        return Err(CliError::Usage(format!("{} scan(s) found: a reconstruction needs at least two", out.len())));
    }
    Ok(out)
}

pub fn run(a: ReconstructArgs) -> Result<(), CliError> {
    if let Some(v) = a.voxel.filter(|v| !(v.is_finite() && *v > 0.0)) {
        return Err(CliError::Usage(format!("--voxel {v}: expected a positive size in the scans' units")));
    }
    // output folders checked before the (long) run, not after it
    for out in std::iter::once(&a.out).chain(&a.poses).chain(&a.png).chain(&a.html) {
        if let Some(dir) = out.parent().filter(|d| !d.as_os_str().is_empty() && !d.is_dir()) {
            return Err(CliError::Usage(format!("{}: the folder {} does not exist", out.display(), dir.display())));
        }
    }
    let files = scan_files(&a.scans)?;
    let opts = ReadOptions { drop_non_finite: a.drop_invalid, ..Default::default() };
    let clouds =
        files.iter().map(|f| read_point_cloud_with(f, opts).map(|c| c.points)).collect::<Result<Vec<_>, _>>()?;
    // the edges skip the registrar's refinement in the facade: each gets reconstruct's fine ICP
    let reg = a.m.builder()?.build()?;
    let options = ReconstructOptions {
        window: a.window,
        loop_candidates: a.loop_candidates,
        scan_to_map: !a.no_scan_to_map,
        ..Default::default()
    };
    let pairs = sgnet::reconstruct::candidate_pairs(&clouds, &options).len();
    let name = |k: usize| files[k].file_name().map_or(k.to_string(), |n| n.to_string_lossy().into_owned());
    if !a.json {
        eprintln!("{} scans, {pairs} candidate pairs", files.len());
    }
    let bar = crate::progress::progress(pairs, "edges");
    let mut rec = sgnet::reconstruct(&reg, &clouds, &options, |done, _| bar.set_position(done as u64))?;
    bar.finish_and_clear();
    if a.strict {
        rec.unplace_bridge_only();
    }
    if rec.unlinked.len() + 1 == files.len() {
        return Err(CliError::Usage(format!(
            "no pair of scans registered with a verified pose ({} candidate pairs tried): nothing links; check that \
             the scans overlap, or try --method",
            rec.edges.len()
        )));
    }
    let voxel = a.voxel.unwrap_or(rec.max_correspondence_distance / 1.5);
    let (points, labels) = rec.merge(&clouds, voxel);
    if a.colors {
        let rgb: Vec<[u8; 3]> = labels.iter().map(|&l| scan_colour(l as usize)).collect();
        write_ply_rgb(&a.out, &points, &rgb)?;
    } else {
        write_ply(&a.out, &points)?;
    }
    if let Some(p) = &a.poses {
        write_atomic(p, format_log(&log_entries(&rec)).as_bytes())?;
    }
    if let Some(p) = &a.png {
        draw_map(p, &rec, &clouds)?;
    }
    if let Some(p) = &a.html {
        let names: Vec<String> = (0..files.len()).map(name).collect();
        let (t, title) = (std::time::Instant::now(), format!("sgnet reconstruct: {} scans", files.len()));
        let stats = sgnet::page::map_page(&title, &rec, &clouds, &names, a.html_points)?.write(p)?;
        crate::html_cmd::report("page", p, &stats, t.elapsed().as_secs_f64());
    }
    if a.json {
        println!("{}", json(&rec, &files, points.len(), voxel));
    } else {
        print_text(&rec, &name, points.len(), voxel, &a.out);
    }
    Ok(())
}

/// The placed scans' poses as `.log` entries.
pub fn log_entries(rec: &Reconstruction) -> Vec<LogEntry> {
    let n = rec.poses.len();
    rec.poses
        .iter()
        .enumerate()
        .filter_map(|(k, p)| p.map(|p| LogEntry { ref_id: k, src_id: k, num_fragments: n, transform: p.to_rows() }))
        .collect()
}

pub fn json(rec: &Reconstruction, files: &[PathBuf], points: usize, voxel: f64) -> serde_json::Value {
    serde_json::json!({
        "scans": files.iter().zip(&rec.poses).zip(rec.support()).enumerate().map(|(k, ((f, p), s))| serde_json::json!({
            "index": k,
            "path": f,
            "pose": p.map(|p| p.to_rows()),
            "support": s,
        })).collect::<Vec<_>>(),
        "edges": rec.edges,
        "unlinked": rec.unlinked,
        "scan_to_map": rec.map_attempts,
        "max_correspondence_distance": rec.max_correspondence_distance,
        "map_points": points,
        "voxel": voxel,
        "timings": rec.timings,
    })
}

fn print_text(rec: &Reconstruction, name: &dyn Fn(usize) -> String, points: usize, voxel: f64, out: &Path) {
    println!("{:<28} {:<28} {:<6} {:>6} {:>6}  status", "target", "source", "method", "conf", "l");
    for e in &rec.edges {
        let status = e.status_text();
        let status = match e.origin {
            EdgeOrigin::Registered => status,
            EdgeOrigin::GraphPose => format!("{status} (at the graph's pose)"),
            EdgeOrigin::ScanToMap => format!("{status} (scan-to-map)"),
        };
        let l = e.line_process.map_or("-".to_string(), |l| format!("{l:.2}"));
        println!(
            "{:<28} {:<28} {:<6} {:>6.3} {:>6}  {status}",
            name(e.target),
            name(e.source),
            e.method.as_str(),
            e.confidence,
            l
        );
    }
    let support = rec.support();
    println!("{:<28} {:<12} {:>10} {:>10} {:>8}", "scan", "support", "kept edges", "loop edges", "bridges");
    for s in &support {
        let kind = match (s.support, s.placed) {
            (Support::Anchor, _) => "anchor",
            (Support::Loops, _) => "loops",
            (Support::BridgeOnly, true) => "bridge only",
            (Support::BridgeOnly, false) => "left out",
            (Support::Unlinked, _) => "unlinked",
        };
        println!("{:<28} {kind:<12} {:>10} {:>10} {:>8}", name(s.scan), s.kept_edges, s.loop_edges, s.bridges);
    }
    let kept = rec.edges.iter().filter(|e| e.status == EdgeStatus::Kept).count();
    let weak: Vec<String> =
        support.iter().filter(|s| s.support == Support::BridgeOnly && s.placed).map(|s| name(s.scan)).collect();
    let left: Vec<String> =
        support.iter().filter(|s| s.support == Support::BridgeOnly && !s.placed).map(|s| name(s.scan)).collect();
    let weakly = match weak.len() {
        0 => String::new(),
        w => format!(" ({w} weakly: on one unchecked edge, no loop checks {})", weak.join(", ")),
    };
    println!(
        "{} of {} scans placed{weakly}; {kept} of {} edges kept; map {points} points at voxel {voxel:.4} → {}",
        rec.poses.iter().filter(|p| p.is_some()).count(),
        rec.poses.len(),
        rec.edges.len(),
        out.display()
    );
    if !left.is_empty() {
        println!("left unplaced by --strict (each rests on one unchecked edge): {}", left.join(", "));
    }
    let c = |c: Option<f64>| c.map_or("-".to_string(), |c| format!("{c:.3}"));
    let rivals: Vec<&MapAttempt> = rec.map_attempts.iter().filter(|m| m.source == MapSource::RejectedEdge).collect();
    for m in rec.map_attempts.iter().filter(|m| m.source == MapSource::Registration) {
        println!(
            "scan-to-map {}: {} (confidence on the map: its pose {}, the map registration {})",
            name(m.scan),
            m.note,
            c(m.current_confidence),
            c(m.found_confidence)
        );
    }
    if !rivals.is_empty() {
        let moved: Vec<&&MapAttempt> = rivals.iter().filter(|m| m.moved).collect();
        println!("rival poses of rejected edges checked on the map: {} scans, {} moved", rivals.len(), moved.len());
        for m in moved {
            println!(
                "scan-to-map {}: {} (confidence on the map: its pose {}, the rival {})",
                name(m.scan),
                m.note,
                c(m.current_confidence),
                c(m.found_confidence)
            );
        }
    }
    for &k in &rec.unlinked {
        println!("not linked (no verified edge reaches it): {}", name(k));
    }
    let t = &rec.timings;
    println!(
        "time {:.2} s: registration {:.2} s, scan-to-map {:.2} s, pose graph {:.3} s ({:.1}%)",
        t.total,
        t.registration,
        t.scan_to_map,
        t.optimisation,
        100.0 * t.optimisation / t.total.max(1e-9)
    );
}

/// The map from above (x–y): each placed scan's points in its colour, the pose graph between
/// the scans' centres (kept edges solid, rejected dashed).
fn draw_map(path: &Path, rec: &Reconstruction, clouds: &[Vec<[f32; 3]>]) -> Result<(), CliError> {
    use plotters::prelude::*;
    crate::pictures::register_font();
    let (w, h) = (1000u32, 1000u32);
    let mut buf = vec![0u8; (w * h * 3) as usize];
    // at most ~20k points drawn per scan
    let placed: Vec<(usize, &Rigid, Vec<[f32; 3]>)> = rec
        .poses
        .iter()
        .enumerate()
        .filter_map(|(k, p)| p.as_ref().map(|p| (k, p)))
        .map(|(k, p)| {
            let step = (clouds[k].len() / 20_000).max(1);
            (k, p, clouds[k].iter().step_by(step).map(|q| p.apply(q)).collect())
        })
        .collect();
    let centre = |k: usize| -> Option<(f64, f64)> {
        let pts = &placed.iter().find(|(i, _, _)| *i == k)?.2;
        let n = pts.len().max(1) as f64;
        Some((pts.iter().map(|p| p[0] as f64).sum::<f64>() / n, pts.iter().map(|p| p[1] as f64).sum::<f64>() / n))
    };
    let all: Vec<[f32; 3]> = placed.iter().flat_map(|(_, _, pts)| pts.iter().copied()).collect();
    let Some((lo, hi)) = sgnet_geom::stats::bounds(&all) else {
        return Err(CliError::Usage(format!("{}: nothing to draw", path.display())));
    };
    let (lo, hi) = (lo.map(f64::from), hi.map(f64::from));
    let mut draw = || -> Result<(), Box<dyn std::error::Error>> {
        let root = BitMapBackend::with_buffer(&mut buf, (w, h)).into_drawing_area();
        root.fill(&WHITE)?;
        let (cx, cy) = ((lo[0] + hi[0]) / 2.0, (lo[1] + hi[1]) / 2.0);
        let half = ((hi[0] - lo[0]).max(hi[1] - lo[1]) / 2.0).max(1e-6) * 1.05;
        let mut chart = ChartBuilder::on(&root)
            .caption(
                "map, top view (x–y): kept edges solid, rejected dashed, ? on one unchecked edge",
                ("sans-serif", 20),
            )
            .margin(12)
            .x_label_area_size(30)
            .y_label_area_size(50)
            .build_cartesian_2d(cx - half..cx + half, cy - half..cy + half)?;
        chart.configure_mesh().disable_mesh().draw()?;
        for (k, _, pts) in &placed {
            let [r, g, b] = scan_colour(*k);
            chart.draw_series(pts.iter().map(|p| Pixel::new((p[0] as f64, p[1] as f64), RGBColor(r, g, b))))?;
        }
        for e in &rec.edges {
            let (Some(a), Some(b)) = (centre(e.target), centre(e.source)) else { continue };
            match e.status {
                EdgeStatus::Kept => {
                    chart.draw_series(std::iter::once(PathElement::new(vec![a, b], BLACK.stroke_width(2))))?;
                }
                EdgeStatus::Rejected | EdgeStatus::Outvoted(_) => {
                    // dashes: 16 segments, every other drawn
                    let at = |t: f64| (a.0 + (b.0 - a.0) * t, a.1 + (b.1 - a.1) * t);
                    chart.draw_series((0..16).step_by(2).map(|i| {
                        PathElement::new(vec![at(i as f64 / 16.0), at((i + 1) as f64 / 16.0)], RED.stroke_width(2))
                    }))?;
                }
                EdgeStatus::Failed(_) => {}
            }
        }
        let support = rec.support();
        for (k, _, _) in &placed {
            if let Some(c) = centre(*k) {
                // a scan that rests on a bridge: a red ring and a question mark
                let weak = support[*k].support == Support::BridgeOnly;
                let (colour, text) = if weak { (RED, format!("{k}?")) } else { (BLACK, format!("{k}")) };
                let label = EmptyElement::at(c)
                    + Circle::new((0, 0), 6, colour.filled())
                    + Circle::new((0, 0), if weak { 11 } else { 6 }, colour.stroke_width(2))
                    + Text::new(text, (8, -22), ("sans-serif", 20).into_font().color(&colour));
                chart.draw_series(std::iter::once(label))?;
            }
        }
        root.present()?;
        Ok(())
    };
    draw().map_err(|e| CliError::Usage(format!("{}: {e}", path.display())))?;
    crate::pictures::write_png(path, &buf, w, h)
}

/// `sgnet eval --reconstruct DIR`: the scans of DIR reconstructed, scored against DIR/poses.log.
pub fn run_eval(reg: &sgnet::Registrar, dir: &Path, json_out: bool) -> Result<(), CliError> {
    let files = scan_files(&[dir.to_path_buf()])?;
    let gt_path = dir.join("poses.log");
    let entries = sgnet_io::metadata::read_gt_log(&gt_path)?;
    let mut truth: Vec<Option<Rigid>> = vec![None; files.len()];
    for e in &entries {
        if let Some(t) = truth.get_mut(e.src_id) {
            *t = Some(Rigid::from_rows(&e.transform));
        }
    }
    let truth: Vec<Rigid> = truth
        .into_iter()
        .enumerate()
        .map(|(k, t)| {
            t.ok_or_else(|| {
                CliError::Usage(format!("{}: no pose for scan {k} ({})", gt_path.display(), files[k].display()))
            })
        })
        .collect::<Result<_, _>>()?;
    let clouds =
        files.iter().map(|f| sgnet_io::read_point_cloud(f).map(|c| c.points)).collect::<Result<Vec<_>, _>>()?;
    let options = ReconstructOptions::default();
    let bar = crate::progress::progress(sgnet::reconstruct::candidate_pairs(&clouds, &options).len(), "edges");
    let rec = sgnet::reconstruct(reg, &clouds, &options, |done, _| bar.set_position(done as u64))?;
    bar.finish_and_clear();
    let report = sgnet::evaluate::score_reconstruction(&rec, &truth);
    if json_out {
        let mut v = json(&rec, &files, 0, 0.0);
        v["evaluation"] = serde_json::to_value(&report).unwrap_or_default();
        println!("{v}");
        return Ok(());
    }
    println!("{:<28} {:>9} {:>10}  support", "scan", "RRE(°)", "RTE");
    let support = rec.support();
    for s in &report.scans {
        let name = files[s.index].file_name().map_or(String::new(), |n| n.to_string_lossy().into_owned());
        let how = match support[s.index].support {
            Support::Anchor => "anchor",
            Support::Loops => "loops",
            Support::BridgeOnly => "bridge only (one unchecked edge)",
            Support::Unlinked => "unlinked",
        };
        match (s.rre_deg, s.rte) {
            (Some(r), Some(t)) => println!("{name:<28} {r:>9.3} {t:>10.4}  {how}"),
            _ => println!("{name:<28} {:>9} {:>10}  {how}", "unplaced", "-"),
        }
    }
    let e = &report.edges;
    println!(
        "{} of {} scans placed; ATE (RMSE) {:.4}; worst RRE {:.3}°, RTE {:.4}",
        report.placed,
        files.len(),
        report.ate_rmse,
        report.max_rre_deg,
        report.max_rte
    );
    println!(
        "edges against the truth: kept {} right / {} wrong, rejected {} right / {} wrong, {} failed to verify",
        e.kept_true, e.kept_false, e.rejected_true, e.rejected_false, e.failed
    );
    println!("time {:.2} s (pose graph {:.3} s)", rec.timings.total, rec.timings.optimisation);
    Ok(())
}
