//! Self-contained HTML pages that show clouds in 3-D (issue 30): three.js (vendored under
//! `vendor/three`, MIT) and its orbit controls inlined as `data:` URLs of an import map, so a page
//! opens from disk with no network; points decimated to a budget and quantised to 16 bits per
//! axis (base64); poses per view state (*before* / *after* / *truth*) applied in the browser.
//!
//! [`Page`] is the general model (clouds, line sets, states, an info panel); [`RegistrationView`]
//! builds the page of one registration, [`map_page`] that of a reconstruction, [`report`] the
//! evaluation index. The page marks itself ready (`data-ready`, `data-points`, `data-lines` on
//! `<body>`) once it drew, and records a script error in `data-error`.

pub mod decimate;
mod map;
pub mod registration;
pub mod report;

pub use decimate::decimate;
pub use map::{map_page, scan_colour, view_page};
pub use registration::{estimator_inliers, RegistrationView};

use crate::{Error, Result, Rigid};
use base64::Engine as _;
use std::fmt::Write as _;

/// The vendored three.js release.
pub const THREE_VERSION: &str = "0.170.0";
/// Points per page unless told otherwise (`--html-points`).
pub const DEFAULT_POINTS: usize = 300_000;

static THREE: &str = include_str!("../../vendor/three/three.module.min.js");
static ORBIT: &str = include_str!("../../vendor/three/OrbitControls.js");
static VIEWER_JS: &str = include_str!("viewer.js");
static VIEWER_CSS: &str = include_str!("viewer.css");

/// One cloud of a page, with its pose in each view state.
pub struct CloudLayer<'a> {
    pub name: String,
    pub colour: [u8; 3],
    pub points: &'a [[f32; 3]],
    /// One pose per state of the page, or one for all.
    pub poses: Vec<Rigid>,
}

/// Line segments (correspondences, pose-graph edges); an end may follow a cloud's pose.
pub struct LineLayer {
    pub name: String,
    pub colour: [u8; 3],
    pub opacity: f32,
    pub dashed: bool,
    pub visible: bool,
    pub ends: Vec<([f32; 3], [f32; 3])>,
    /// The cloud whose pose moves each end (`None`: the end is in the page's frame).
    pub moves: [Option<usize>; 2],
}

/// A page: what it shows and the info panel beside it.
pub struct Page<'a> {
    /// registration, map, view (the test and the page's script read it).
    pub kind: &'static str,
    pub title: String,
    /// Names of the view states (e.g. before / after / truth); at least one.
    pub states: Vec<String>,
    /// The state shown first.
    pub state: usize,
    pub clouds: Vec<CloudLayer<'a>>,
    pub lines: Vec<LineLayer>,
    /// HTML of the info panel (escaped by its builder, see [`esc`]).
    pub panel: String,
    /// Points the page keeps over all its clouds.
    pub budget: usize,
}

/// What a written page holds.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct PageStats {
    pub bytes: usize,
    pub points_shown: usize,
    pub points_total: usize,
    pub lines: usize,
}

impl Page<'_> {
    /// A page with one state and no panel.
    pub fn new(kind: &'static str, title: impl Into<String>, budget: usize) -> Self {
        Page {
            kind,
            title: title.into(),
            states: vec!["view".into()],
            state: 0,
            clouds: Vec::new(),
            lines: Vec::new(),
            panel: String::new(),
            budget,
        }
    }

    fn check(&self) -> Result<()> {
        let bad = |m: String| Err(Error::InvalidInput(m));
        if self.budget == 0 {
            return bad("a page needs a point budget of at least 1 (--html-points)".into());
        }
        if self.clouds.is_empty() {
            return bad("a page needs at least one cloud".into());
        }
        if self.clouds.len() > self.budget {
            return bad(format!(
                "{} clouds but a budget of {} points: raise --html-points to at least the number of clouds",
                self.clouds.len(),
                self.budget
            ));
        }
        if self.states.is_empty() || self.state >= self.states.len() {
            return bad("a page needs its first state among its states".into());
        }
        for c in &self.clouds {
            if c.points.is_empty() {
                return bad(format!("{}: no points to show", c.name));
            }
            if c.points.iter().any(|p| p.iter().any(|v| !v.is_finite())) {
                return bad(format!("{}: a point has NaN/inf coordinates", c.name));
            }
            if c.poses.len() != 1 && c.poses.len() != self.states.len() {
                return bad(format!("{}: {} poses for {} states", c.name, c.poses.len(), self.states.len()));
            }
            for (k, pose) in c.poses.iter().enumerate() {
                let rows = pose.to_rows();
                if rows.iter().flatten().any(|v| !v.is_finite()) {
                    let state = self.states.get(k).map_or("", String::as_str);
                    return bad(format!("{}: its {state} pose is not finite (NaN/inf)", c.name));
                }
            }
        }
        for l in &self.lines {
            if l.moves.iter().flatten().any(|&i| i >= self.clouds.len()) {
                return bad(format!("{}: its lines follow a cloud the page does not have", l.name));
            }
            if l.ends.iter().any(|(a, b)| a.iter().chain(b).any(|v| !v.is_finite())) {
                return bad(format!("{}: a line end has NaN/inf coordinates", l.name));
            }
        }
        Ok(())
    }

    /// The page as one HTML document.
    pub fn html(&self) -> Result<(String, PageStats)> {
        self.check()?;
        let b64 = |b: &[u8]| base64::engine::general_purpose::STANDARD.encode(b);
        let total: usize = self.clouds.iter().map(|c| c.points.len()).sum();
        let mut shown = 0;
        let mut clouds = Vec::new();
        for c in &self.clouds {
            // each cloud its share of the budget
            let share = ((self.budget as u128 * c.points.len() as u128 / total as u128) as usize).max(1);
            let kept = decimate(c.points, share);
            shown += kept.len();
            let q = decimate::quantise(&kept);
            clouds.push(serde_json::json!({
                "name": c.name,
                "colour": hex(c.colour),
                "shown": kept.len(),
                "total": c.points.len(),
                "origin": q.origin,
                "step": q.step,
                "q": b64(&q.bytes),
                "poses": c.poses.iter().map(|p| p.to_rows().concat()).collect::<Vec<_>>(),
            }));
        }
        let mut nlines = 0;
        let lines: Vec<_> = self
            .lines
            .iter()
            .map(|l| {
                nlines += l.ends.len();
                let (a, b): (Vec<[f32; 3]>, Vec<[f32; 3]>) = l.ends.iter().copied().unzip();
                serde_json::json!({
                    "name": l.name,
                    "colour": hex(l.colour),
                    "opacity": l.opacity,
                    "dashed": l.dashed,
                    "visible": l.visible,
                    "a": b64(&decimate::float_bytes(&a)),
                    "b": b64(&decimate::float_bytes(&b)),
                    "moves": l.moves,
                })
            })
            .collect();
        let data = serde_json::json!({
            "kind": self.kind,
            "title": self.title,
            "states": self.states,
            "state": self.state,
            "shown": shown,
            "total": total,
            "three": THREE_VERSION,
            "clouds": clouds,
            "lines": lines,
        });
        // `</` inside a script element would end it
        let data = data.to_string().replace("</", "<\\/");
        let imports = serde_json::json!({ "imports": {
            "three": format!("data:text/javascript;base64,{}", b64(THREE.as_bytes())),
            "three/addons/controls/OrbitControls.js": format!("data:text/javascript;base64,{}", b64(ORBIT.as_bytes())),
        }});
        let mut h = String::with_capacity(data.len() + 1_400_000);
        let _ = write!(
            h,
            "<!DOCTYPE html>\n<html lang=\"en\"><head><meta charset=\"utf-8\">\n<title>{title}</title>\n\
             <meta name=\"generator\" content=\"sgnet {ver} (three.js {THREE_VERSION})\">\n\
             <script>window.sgnetError=function(m){{document.documentElement.setAttribute('data-error',String(m));\
             var e=document.getElementById('sgnet-error');if(e){{e.textContent='This page could not draw: '+m;e.hidden=false;}}}};\
             window.addEventListener('error',function(e){{sgnetError(e.message||'script error');}});\
             window.addEventListener('unhandledrejection',function(e){{sgnetError(e.reason&&e.reason.message||e.reason);}});</script>\n\
             <style>{VIEWER_CSS}</style>\n<script type=\"importmap\">{imports}</script>\n</head>\n\
             <body data-kind=\"{kind}\">\n<div id=\"panel\"><h1>{title}</h1>\
             <p id=\"sgnet-error\" class=\"error\" hidden></p><div id=\"controls\"></div>\n{panel}</div>\n\
             <div id=\"view\"></div>\n<script type=\"application/json\" id=\"sgnet-data\">{data}</script>\n\
             <script type=\"module\">{VIEWER_JS}</script>\n</body></html>\n",
            title = esc(&self.title),
            ver = env!("CARGO_PKG_VERSION"),
            kind = self.kind,
            panel = self.panel,
        );
        let stats = PageStats { bytes: h.len(), points_shown: shown, points_total: total, lines: nlines };
        Ok((h, stats))
    }

    /// Writes the page atomically (no partial file on failure).
    pub fn write(&self, path: impl AsRef<std::path::Path>) -> Result<PageStats> {
        let (h, stats) = self.html()?;
        sgnet_io::write_atomic(path.as_ref(), h.as_bytes())?;
        Ok(stats)
    }
}

/// `#rrggbb`.
pub fn hex(c: [u8; 3]) -> String {
    format!("#{:02x}{:02x}{:02x}", c[0], c[1], c[2])
}

/// Text escaped for HTML.
pub fn esc(s: &str) -> String {
    let mut o = String::with_capacity(s.len());
    for ch in s.chars() {
        match ch {
            '&' => o.push_str("&amp;"),
            '<' => o.push_str("&lt;"),
            '>' => o.push_str("&gt;"),
            '"' => o.push_str("&quot;"),
            '\'' => o.push_str("&#39;"),
            c => o.push(c),
        }
    }
    o
}

/// A 4×4 transform as an HTML table.
pub fn matrix_table(t: &Rigid) -> String {
    let mut s = String::from("<table class=\"matrix\">");
    for row in t.to_rows() {
        s.push_str("<tr>");
        for v in row {
            let _ = write!(s, "<td>{v:.6}</td>");
        }
        s.push_str("</tr>");
    }
    s.push_str("</table>");
    s
}

/// A standalone page as an `<iframe srcdoc>` (notebooks: the page keeps its own document, so its
/// import map applies); ASCII only, so that the page survives any encoding of the document
/// around it.
pub fn iframe(html: &str, height_px: u32) -> String {
    let mut doc = String::with_capacity(html.len() + html.len() / 8);
    for ch in esc(html).chars() {
        if ch.is_ascii() {
            doc.push(ch);
        } else {
            let _ = write!(doc, "&#x{:x};", ch as u32);
        }
    }
    format!(
        "<iframe srcdoc=\"{doc}\" style=\"width:100%;height:{height_px}px;border:1px solid #ccc\" \
         sandbox=\"allow-scripts\"></iframe>"
    )
}
