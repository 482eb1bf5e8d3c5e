//! The interactive HTML pages of the commands (issue 30): `sgnet view FILE...`, and the pages
//! `register`, `demo`, `eval` and `reconstruct` write with `--html` (the pages themselves are
//! `sgnet::page`, shared with the Python package).

use crate::progress::Bar;
use crate::CliError;
use sgnet::evaluate::Progress;
use sgnet::page::{PageStats, RegistrationView};
use sgnet::{Registrar, RegistrationResult, Rigid};
use sgnet_io::{read_point_cloud_with, ReadOptions};
use std::path::{Path, PathBuf};

#[derive(clap::Args)]
pub struct ViewArgs {
    /// Clouds in any supported format (.ply .pcd .npy .pth .bin .xyz/.txt/.csv).
    #[arg(required = true)]
    pub files: Vec<PathBuf>,
    /// A 4×4 transform (text or .json) applied to the first cloud.
    #[arg(long)]
    pub transform: Option<PathBuf>,
    /// The page to write.
    #[arg(long, default_value = "view.html")]
    pub out: PathBuf,
    /// Points the page keeps over all clouds (voxel-decimated beyond).
    #[arg(long, default_value_t = sgnet::page::DEFAULT_POINTS)]
    pub html_points: usize,
    /// Skip points with NaN/inf coordinates instead of failing.
    #[arg(long)]
    pub drop_invalid: bool,
}

pub fn run_view(a: ViewArgs) -> Result<(), CliError> {
    let opts = ReadOptions { drop_non_finite: a.drop_invalid, ..Default::default() };
    let mut clouds = Vec::new();
    for f in &a.files {
        let name = f.file_name().map_or(f.display().to_string(), |n| n.to_string_lossy().into_owned());
        clouds.push((name, read_point_cloud_with(f, opts)?.points));
    }
    let pose = match &a.transform {
        Some(t) => Some(Rigid::from_rows(&sgnet_io::read_transform(t)?).orthonormalized()),
        None => None,
    };
    let t = std::time::Instant::now();
    let stats = sgnet::page::view_page(&clouds, pose, a.html_points)?.write(&a.out)?;
    report("page", &a.out, &stats, t.elapsed().as_secs_f64());
    Ok(())
}

/// One line on stderr about a page written in `secs`.
pub fn report(what: &str, path: &Path, s: &PageStats, secs: f64) {
    eprintln!(
        "{what} {} ({} of {} points, {} lines, {:.2} MB) written in {secs:.3} s",
        path.display(),
        s.points_shown,
        s.points_total,
        s.lines,
        s.bytes as f64 / 1e6
    );
}

/// The registration page of `r` (with the truth when known), written to `path`.
pub fn write_registration(
    path: &Path,
    title: &str,
    reg: &Registrar,
    (src, tgt): (&[[f32; 3]], &[[f32; 3]]),
    r: &RegistrationResult,
    truth: Option<&Rigid>,
    budget: usize,
) -> Result<PageStats, CliError> {
    let mut view = RegistrationView::new(reg, src, tgt, r);
    view.title = title.to_string();
    view.truth = truth.copied();
    Ok(view.page(budget)?.write(path)?)
}

/// `sgnet eval --html DIR`: each pair's page under DIR/pairs as it is registered, and the index.
pub struct EvalPages<'a> {
    pub bar: Bar,
    pub dir: PathBuf,
    pub method: String,
    pub reg: &'a Registrar,
    pub budget: usize,
    /// Pair name → page path relative to DIR.
    pub written: Vec<(String, String)>,
    pub error: Option<CliError>,
    /// Pages are written (`--html` given).
    pub enabled: bool,
}

impl Progress for EvalPages<'_> {
    fn start(&mut self, len: usize, what: &str) {
        self.bar.start(len, what)
    }
    fn advance(&mut self, done: usize, msg: &str) {
        self.bar.advance(done, msg)
    }
    fn finish(&mut self) {
        self.bar.finish()
    }
    fn registered(&mut self, name: &str, src: &[[f32; 3]], tgt: &[[f32; 3]], r: &RegistrationResult, gt: &Rigid) {
        if !self.enabled || self.error.is_some() {
            return;
        }
        let rel = format!("pairs/{}-{:03}-{}.html", self.method, self.written.len(), file_safe(name));
        let title = format!("{name} ({})", self.method);
        match write_registration(&self.dir.join(&rel), &title, self.reg, (src, tgt), r, Some(gt), self.budget) {
            Ok(_) => self.written.push((name.to_string(), rel)),
            Err(e) => {
                self.error.get_or_insert(e);
            }
        }
    }
}

/// One table of the report: its name (a method, a method at an angle), its pairs, and the pages
/// written for them (pair name, path relative to the report).
pub type ReportTable = (String, Vec<sgnet::evaluate::PairResult>, Vec<(String, String)>);

/// A name safe as a file name on any system.
pub fn file_safe(name: &str) -> String {
    name.chars().map(|c| if c.is_ascii_alphanumeric() || "-_.".contains(c) { c } else { '_' }).collect()
}

/// `DIR/index.html` over the methods' rows.
pub fn write_index(dir: &Path, methods: &[ReportTable], plots: &[String]) -> Result<PathBuf, CliError> {
    let rows: Vec<sgnet::page::report::MethodRows> = methods
        .iter()
        .map(|(m, pairs, pages)| sgnet::page::report::MethodRows {
            method: m,
            pairs,
            pages: pairs.iter().map(|p| pages.iter().find(|(n, _)| *n == p.name).map(|(_, rel)| rel.clone())).collect(),
        })
        .collect();
    let html = sgnet::page::report::index_html("sgnet eval", &rows, plots);
    let path = dir.join("index.html");
    sgnet_io::write_atomic(&path, html.as_bytes())?;
    Ok(path)
}

/// Where a sweep's plot goes: `--plot`, else into the `--html` folder, else `default` here.
pub fn plot_path(plot: Option<&PathBuf>, html: Option<&PathBuf>, default: &str) -> Result<PathBuf, CliError> {
    Ok(match (plot, html) {
        (Some(p), _) => p.clone(),
        (None, Some(dir)) => {
            std::fs::create_dir_all(dir).map_err(|e| CliError::Usage(format!("{}: {e}", dir.display())))?;
            dir.join(default)
        }
        (None, None) => PathBuf::from(default),
    })
}

/// A sweep's report: its tables and its plots (copied into `dir` when written elsewhere).
pub fn write_plots_index(dir: &Path, tables: &[ReportTable], plots: &[PathBuf]) -> Result<(), CliError> {
    std::fs::create_dir_all(dir).map_err(|e| CliError::Usage(format!("{}: {e}", dir.display())))?;
    let mut names = Vec::new();
    for p in plots {
        let name = p.file_name().map(|n| n.to_string_lossy().into_owned()).unwrap_or_default();
        let inside = dir.join(&name);
        if p.canonicalize().ok() != inside.canonicalize().ok() {
            std::fs::copy(p, &inside).map_err(|e| CliError::Usage(format!("{}: {e}", inside.display())))?;
        }
        names.push(name);
    }
    let index = write_index(dir, tables, &names)?;
    eprintln!("report {}", index.display());
    Ok(())
}
