//! `sgnet demo`: registers the bundled pair (assets/demo: two scans of a figurine from CGAL's
//! data, CC0) with the default method and the bundled weights, prints RRE/RTE against its ground
//! truth, which method won, the time, and writes before/after pictures and an interactive page
//! (`view.html`, with the ground truth as a third state).

use crate::pictures::{draw_scene, Scene};
use crate::CliError;
use sgnet::Registrar;
use sgnet_eval::{rre_deg, rte_m};
use sgnet_geom::Rigid;
use std::path::PathBuf;

#[derive(clap::Args)]
pub struct DemoArgs {
    /// Weights (default: the bundled ones, see `sgnet::bundled_weights`).
    #[arg(long)]
    pub weights: Option<PathBuf>,
    /// Configuration of the weights (default: the checkpoint's own).
    #[arg(long)]
    pub config: Option<String>,
    /// Folder for before.png, after.png and view.html.
    #[arg(long, default_value = "demo-output")]
    pub out: PathBuf,
    /// Correspondence lines drawn in the PNGs: up to this many of the estimator's inliers and a
    /// third as many of the other matches (dimmed), evenly sampled.
    #[arg(long, default_value_t = 150)]
    pub lines: usize,
    /// Points view.html keeps over both clouds.
    #[arg(long, default_value_t = sgnet::page::DEFAULT_POINTS)]
    pub html_points: usize,
    /// The refinement after the global step, as `register --refine`: fine (default), none, icp.
    #[arg(long, value_parser = ["fine", "none", "icp"], default_value = "fine")]
    pub refine: String,
    /// auto (default), sgnet or fpfh, as `sgnet register --method`.
    #[arg(long, value_parser = ["auto", "sgnet", "fpfh"], default_value = "auto")]
    pub method: String,
}

/// assets/demo of this checkout.
pub fn demo_dir() -> PathBuf {
    sgnet::weights::assets_dir().unwrap_or_else(|| PathBuf::from("assets")).join("demo")
}

pub fn run(a: DemoArgs) -> Result<(), CliError> {
    let dir = demo_dir();
    let (tgt, src) = sgnet::evaluate::load_pair(&dir)?;
    let gt = Rigid::from_rows(&sgnet_io::read_transform(dir.join("gt.txt"))?).orthonormalized();
    let kind = sgnet::evaluate::Kind::of(&dir);
    let t = std::time::Instant::now();
    let method: sgnet::Method = a.method.parse().map_err(|e: sgnet::Error| CliError::Usage(format!("--{e}")))?;
    let refine: sgnet::Refine = a.refine.parse().map_err(|e: sgnet::Error| CliError::Usage(format!("--{e}")))?;
    let mut b = Registrar::builder().method(method).refine(refine);
    if let Some(w) = &a.weights {
        b = b.weights(w);
    }
    if let Some(c) = &a.config {
        b = b.config(c);
    }
    let reg = b.build()?;
    let r = reg.register(&src, &tgt)?;
    let time = t.elapsed().as_secs_f64();
    let (rre, rte) = (rre_deg(&r.transform, &gt), rte_m(&r.transform, &gt));
    let rmse = sgnet_eval::point_rmse(&src, &r.transform, &gt);
    let ok = kind.success(rre, rte, rmse);
    // the lines the pose rests on (the estimator's inliers) and a dimmed sample of the rest
    let mut view = sgnet::page::RegistrationView::new(&reg, &src, &tgt, &r);
    view.title = "sgnet demo: the bundled pair".into();
    view.truth = Some(gt);
    let mask = sgnet::page::estimator_inliers(&r, view.inlier_radius);
    let (ins, outs): (Vec<usize>, Vec<usize>) = (0..mask.len()).partition(|&i| mask[i]);
    let pick = |idx: &[usize], inlier: bool, n: usize| -> Vec<([f32; 3], [f32; 3], bool)> {
        sgnet::page::registration::even_sample(idx, n)
            .into_iter()
            .map(|i| (r.tgt_corr_points[i], r.src_corr_points[i], inlier))
            .collect()
    };
    let corr: Vec<_> = pick(&outs, false, a.lines / 3).into_iter().chain(pick(&ins, true, a.lines)).collect();
    let drawn_in = corr.iter().filter(|c| c.2).count();
    std::fs::create_dir_all(&a.out).map_err(|e| CliError::Usage(format!("{}: {e}", a.out.display())))?;
    let (before, after, html) = (a.out.join("before.png"), a.out.join("after.png"), a.out.join("view.html"));
    draw_scene(
        &before,
        &Scene {
            title: "before: target (orange), source (blue); green: the estimator's inliers, grey: other matches",
            target: &tgt,
            source: &src,
            lines: &corr,
        },
    )?;
    let moved = r.transform.apply_all(&src);
    let moved_lines: Vec<_> = corr.iter().map(|(t, s, ok)| (*t, r.transform.apply(s), *ok)).collect();
    draw_scene(
        &after,
        &Scene {
            title: "after: source moved by the estimated pose",
            target: &tgt,
            source: &moved,
            lines: &moved_lines,
        },
    )?;
    let stats = view.page(a.html_points)?.write(&html)?;
    println!("demo pair   {} ({} points → {} points; {})", dir.display(), src.len(), tgt.len(), kind.name());
    println!("weights     {} ({})", reg.weights_path().display(), reg.config().name);
    for c in &r.candidates {
        println!("  {:<6} confidence {:.3} in {:.2} s", c.method.as_str(), c.verification.confidence, c.time_s);
    }
    println!("method      {} kept, confidence {:.3} ({})", r.method, r.confidence, r.status.as_str());
    let rule = match kind {
        sgnet::evaluate::Kind::Indoor => "RMSE < 0.2",
        sgnet::evaluate::Kind::Outdoor => "RRE < 5° and RTE < 2",
        sgnet::evaluate::Kind::Object => "RRE < 5°",
    };
    println!(
        "RRE {rre:.3}°  RTE {rte:.4}  RMSE {rmse:.4} (the clouds' units) → {}",
        if ok { format!("success ({rule})") } else { format!("registration FAILED (needs {rule})") }
    );
    println!(
        "correspondences {}: {} inliers of the estimator (drawn green), {} others ({} drawn grey)",
        r.tgt_corr_points.len(),
        ins.len(),
        outs.len(),
        corr.len() - drawn_in
    );
    println!("time        {time:.2} s (load + register)");
    println!("pictures    {} {}", before.display(), after.display());
    println!(
        "page        {} ({} of {} points, {:.1} MB; open it in a browser)",
        html.display(),
        stats.points_shown,
        stats.points_total,
        stats.bytes as f64 / 1e6
    );
    Ok(())
}
