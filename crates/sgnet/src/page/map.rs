//! The page of a reconstruction (issue 30 §4): every placed scan in its own colour at its map
//! pose, the pose graph between the scans' centres (kept edges solid, bridges marked, rejected
//! or outvoted ones dashed), the unlinked scans named and the scan-to-map moves listed; and the
//! plain clouds page of `sgnet view` (§5).

use super::{esc, CloudLayer, LineLayer, Page};
use crate::reconstruct::{EdgeStatus, MapSource, Reconstruction, ReconstructionEdge};
use crate::{Error, Result, Rigid};
use std::fmt::Write as _;

/// A distinct colour per scan (golden-ratio hues).
pub fn scan_colour(k: usize) -> [u8; 3] {
    let h = (k as f64 * 0.618_033_988_75).fract() * 6.0;
    let x = 1.0 - (h % 2.0 - 1.0).abs();
    let (r, g, b) = match h as usize {
        0 => (1.0, x, 0.0),
        1 => (x, 1.0, 0.0),
        2 => (0.0, 1.0, x),
        3 => (0.0, x, 1.0),
        4 => (x, 0.0, 1.0),
        _ => (1.0, 0.0, x),
    };
    [r, g, b].map(|v: f64| (40.0 + 180.0 * v) as u8)
}

fn centroid(points: &[[f32; 3]]) -> [f32; 3] {
    let mut c = [0.0f64; 3];
    for p in points {
        for d in 0..3 {
            c[d] += p[d] as f64;
        }
    }
    c.map(|v| (v / points.len().max(1) as f64) as f32)
}

/// The map page of `rec` over `clouds` (named by `names`), at most `budget` points.
pub fn map_page<'a>(
    title: &str,
    rec: &Reconstruction,
    clouds: &'a [Vec<[f32; 3]>],
    names: &[String],
    budget: usize,
) -> Result<Page<'a>> {
    if clouds.len() != rec.poses.len() || names.len() != clouds.len() {
        return Err(Error::InvalidInput(format!(
            "{} clouds, {} names and {} poses: one of each per scan",
            clouds.len(),
            names.len(),
            rec.poses.len()
        )));
    }
    let mut page = Page::new("map", title, budget);
    let mut centre: Vec<Option<[f32; 3]>> = vec![None; clouds.len()];
    for (k, (cloud, pose)) in clouds.iter().zip(&rec.poses).enumerate() {
        let Some(pose) = pose else { continue };
        centre[k] = Some(pose.apply(&centroid(cloud)));
        page.clouds.push(CloudLayer {
            name: names[k].clone(),
            colour: scan_colour(k),
            points: cloud,
            poses: vec![*pose],
        });
    }
    if page.clouds.is_empty() {
        return Err(Error::InvalidInput("no scan has a pose: the map page has nothing to show".into()));
    }
    let layer = |name: &str, colour, dashed, pick: &dyn Fn(&ReconstructionEdge) -> bool| {
        let ends: Vec<_> =
            rec.edges.iter().filter(|e| pick(e)).filter_map(|e| Some((centre[e.target]?, centre[e.source]?))).collect();
        LineLayer { name: name.into(), colour, opacity: 1.0, dashed, visible: true, ends, moves: [None, None] }
    };
    let kept = |e: &ReconstructionEdge| e.status == EdgeStatus::Kept;
    page.lines.push(layer("kept edges", [30, 30, 30], false, &|e: &ReconstructionEdge| kept(e) && !e.bridge));
    page.lines.push(layer("bridges (kept, no loop checks them)", [220, 30, 30], false, &|e: &ReconstructionEdge| {
        kept(e) && e.bridge
    }));
    page.lines.push(layer("rejected / outvoted edges", [150, 150, 150], true, &|e: &ReconstructionEdge| {
        matches!(e.status, EdgeStatus::Rejected | EdgeStatus::Outvoted(_))
    }));
    page.lines.retain(|l| !l.ends.is_empty());
    page.panel = panel(rec, names);
    Ok(page)
}

fn panel(rec: &Reconstruction, names: &[String]) -> String {
    let mut s = String::new();
    let count = |f: &dyn Fn(&EdgeStatus) -> bool| rec.edges.iter().filter(|e| f(&e.status)).count();
    let _ = write!(
        s,
        "<h2>map</h2><p>{} of {} scans placed (anchor {}); edges: {} kept ({} bridges), {} rejected, {} outvoted, \
         {} failed; {:.1} s.</p>",
        rec.poses.len() - rec.unlinked.len(),
        rec.poses.len(),
        esc(&names[rec.anchor]),
        count(&|s: &EdgeStatus| *s == EdgeStatus::Kept),
        rec.edges.iter().filter(|e| e.status == EdgeStatus::Kept && e.bridge).count(),
        count(&|s: &EdgeStatus| *s == EdgeStatus::Rejected),
        count(&|s: &EdgeStatus| matches!(s, EdgeStatus::Outvoted(_))),
        count(&|s: &EdgeStatus| matches!(s, EdgeStatus::Failed(_))),
        rec.timings.total
    );
    if !rec.unlinked.is_empty() {
        s.push_str("<h2>not linked (no verified edge reaches them)</h2><ul>");
        for &k in &rec.unlinked {
            let _ = write!(s, "<li class=\"failed\">{}</li>", esc(&names[k]));
        }
        s.push_str("</ul>");
    }
    let moves: Vec<_> = rec.map_attempts.iter().filter(|m| m.moved || m.source == MapSource::Registration).collect();
    if !moves.is_empty() {
        s.push_str("<h2>scan-to-map</h2><ul>");
        for m in moves {
            let c = |c: Option<f64>| c.map_or("–".to_string(), |c| format!("{c:.3}"));
            let _ = write!(
                s,
                "<li>{}{}: {} (its pose {}, found {})</li>",
                esc(&names[m.scan]),
                if m.moved { " <b>moved</b>" } else { "" },
                esc(&m.note),
                c(m.current_confidence),
                c(m.found_confidence)
            );
        }
        s.push_str("</ul>");
    }
    s.push_str("<h2>edges</h2><table><tr><th>target</th><th>source</th><th>conf</th><th>status</th></tr>");
    for e in &rec.edges {
        let status = e.status_text();
        let _ = write!(
            s,
            "<tr><td>{}</td><td>{}</td><td>{:.3}</td><td>{}</td></tr>",
            esc(&names[e.target]),
            esc(&names[e.source]),
            e.confidence,
            esc(&status)
        );
    }
    s.push_str("</table>");
    s
}

/// The clouds of `sgnet view`: each file its colour, the first one optionally moved.
pub fn view_page<'a>(
    clouds: &'a [(String, Vec<[f32; 3]>)],
    first_pose: Option<Rigid>,
    budget: usize,
) -> Result<Page<'a>> {
    let title = clouds.iter().map(|c| c.0.as_str()).collect::<Vec<_>>().join(" + ");
    let mut page = Page::new("view", title, budget);
    let fixed = [super::registration::SOURCE_RGB, super::registration::TARGET_RGB];
    for (k, (name, pts)) in clouds.iter().enumerate() {
        let pose = if k == 0 { first_pose.unwrap_or_else(Rigid::identity) } else { Rigid::identity() };
        let colour = fixed.get(k).copied().unwrap_or_else(|| scan_colour(k));
        page.clouds.push(CloudLayer { name: name.clone(), colour, points: pts, poses: vec![pose] });
    }
    if first_pose.is_some() {
        page.panel = "<p>The first cloud is shown moved by the transform given.</p>".into();
    }
    Ok(page)
}
