//! The HTML pages (issue 30) in a real browser: headless Chromium with software WebGL
//! (SwiftShader) opens each kind of page from disk, the page marks itself ready with the counts
//! it drew and raised no script error, and its screenshot holds the clouds' colours. Without a
//! `chromium` on PATH the tests skip with a message, unless `SGNET_REQUIRE_BROWSER=1` (CI) makes
//! that a failure.

use std::path::{Path, PathBuf};
use std::process::Command;

const TARGET: [u8; 3] = [240, 160, 30];
const SOURCE: [u8; 3] = [40, 110, 230];

/// The binary under test: cargo's, or $SGNET_BIN (a copy, when several checkouts share a target dir).
fn sgnet(args: &[&str]) -> (i32, String, String) {
    let bin = std::env::var_os("SGNET_BIN").unwrap_or_else(|| env!("CARGO_BIN_EXE_sgnet").into());
    let out = Command::new(bin).args(args).output().expect("run sgnet");
    (
        out.status.code().unwrap_or(-1),
        String::from_utf8_lossy(&out.stdout).into(),
        String::from_utf8_lossy(&out.stderr).into(),
    )
}

fn assets() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../../assets")
}

/// `chromium` on PATH (or $SGNET_CHROMIUM), or None with a message.
fn chromium() -> Option<PathBuf> {
    let candidate = std::env::var_os("SGNET_CHROMIUM").map(PathBuf::from).unwrap_or_else(|| "chromium".into());
    let works = Command::new(&candidate).arg("--version").output().is_ok_and(|o| o.status.success());
    if works {
        return Some(candidate);
    }
    if std::env::var_os("SGNET_REQUIRE_BROWSER").is_some_and(|v| v == "1") {
        panic!("SGNET_REQUIRE_BROWSER=1 but no chromium runs (Debian: apt-get install chromium)");
    }
    eprintln!("skipped: no chromium on PATH (Debian: apt-get install chromium; SGNET_CHROMIUM names another)");
    None
}

/// What headless Chromium made of a page: its DOM after the scripts ran, its log, the
/// screenshot's RGB pixels.
struct Opened {
    dom: String,
    log: String,
    px: Vec<[u8; 3]>,
}

/// Opens `page` (with `#hash`) in headless Chromium: one run dumps the DOM and takes a screenshot.
fn open(chrome: &Path, page: &Path, hash: &str) -> Opened {
    let profile = tempdir("chrome-profile");
    let shot = profile.join("shot.png");
    let url = format!("file://{}{hash}", page.canonicalize().unwrap().display());
    let mut cmd = Command::new(chrome);
    cmd.args([
        "--headless",
        "--use-angle=swiftshader",
        "--enable-unsafe-swiftshader",
        "--disable-background-networking",
        "--disable-component-update",
        "--disable-sync",
        "--no-first-run",
        "--enable-logging=stderr",
        "--virtual-time-budget=4000",
        "--window-size=1000,700",
        "--dump-dom",
    ]);
    cmd.arg(format!("--user-data-dir={}", profile.display())).arg(format!("--screenshot={}", shot.display()));
    // as root (CI, containers) Chromium's sandbox cannot start
    if is_root() {
        cmd.arg("--no-sandbox");
    }
    let out = cmd.arg(&url).output().expect("run chromium");
    let log = String::from_utf8_lossy(&out.stderr).into_owned();
    let px = pixels(&shot).unwrap_or_else(|e| panic!("{}: no screenshot ({e}): {log}", page.display()));
    let _ = std::fs::remove_dir_all(&profile);
    Opened { dom: String::from_utf8_lossy(&out.stdout).into(), log, px }
}

fn pixels(png_path: &Path) -> Result<Vec<[u8; 3]>, Box<dyn std::error::Error>> {
    let mut dec = png::Decoder::new(std::io::BufReader::new(std::fs::File::open(png_path)?));
    dec.set_transformations(png::Transformations::EXPAND | png::Transformations::STRIP_16);
    let mut reader = dec.read_info()?;
    let mut buf = vec![0; reader.output_buffer_size()];
    let info = reader.next_frame(&mut buf)?;
    let ch = info.color_type.samples();
    Ok(buf[..info.buffer_size()].chunks(ch).map(|p| [p[0], p[1], p[2]]).collect())
}

fn is_root() -> bool {
    // /proc/self/status: "Uid: real effective ..."
    std::fs::read_to_string("/proc/self/status")
        .ok()
        .and_then(|s| s.lines().find(|l| l.starts_with("Uid:")).map(|l| l.split_whitespace().nth(1) == Some("0")))
        .unwrap_or(false)
}

fn tempdir(what: &str) -> PathBuf {
    use std::sync::atomic::{AtomicUsize, Ordering};
    static N: AtomicUsize = AtomicUsize::new(0);
    let d =
        std::env::temp_dir().join(format!("sgnet-{what}-{}-{}", std::process::id(), N.fetch_add(1, Ordering::SeqCst)));
    std::fs::create_dir_all(&d).unwrap();
    d
}

/// The value of attribute `name` on the page's `<body>`.
fn body_attr(dom: &str, name: &str) -> Option<String> {
    let body = &dom[dom.find("<body")?..];
    let body = &body[..body.find('>')?];
    let key = format!("{name}=\"");
    let at = body.find(&key)? + key.len();
    Some(body[at..].split('"').next()?.to_string())
}

/// Opens `page`: it must be ready with points (and `min_lines` lines) drawn, no script error.
fn check_ready(chrome: &Path, page: &Path, hash: &str, min_lines: usize) -> Opened {
    let o = open(chrome, page, hash);
    let head = &o.dom[..o.dom.find("<head").unwrap_or(0)];
    assert!(!head.contains("data-error"), "{}: script error: {head}", page.display());
    assert!(!o.log.contains("Uncaught"), "{}: script error in the log: {}", page.display(), o.log);
    assert_eq!(body_attr(&o.dom, "data-ready").as_deref(), Some("1"), "{}: not ready\n{}", page.display(), o.log);
    let points: usize = body_attr(&o.dom, "data-points").unwrap().parse().unwrap();
    let lines: usize = body_attr(&o.dom, "data-lines").unwrap().parse().unwrap();
    assert!(points > 0 && lines >= min_lines, "{}: {points} points, {lines} lines", page.display());
    let ms = body_attr(&o.dom, "data-ready-ms").unwrap();
    eprintln!("{}{hash}: ready after {ms} ms, {points} points, {lines} lines", page.display());
    o
}

fn count(px: &[[u8; 3]], c: [u8; 3]) -> usize {
    px.iter().filter(|p| (0..3).all(|k| (p[k] as i32 - c[k] as i32).abs() <= 12)).count()
}

#[test]
fn registration_and_view_pages_draw_in_chromium() {
    let Some(chrome) = chromium() else { return };
    let dir = tempdir("pages");
    // the demo's page: before / after / truth
    let out = dir.join("demo");
    let (code, text, err) = sgnet(&["demo", "--method", "fpfh", "--out", out.to_str().unwrap()]);
    assert_eq!(code, 0, "{err}");
    assert!(text.contains("view.html"), "{text}");
    let page = out.join("view.html");
    let after = check_ready(&chrome, &page, "", 1);
    assert_eq!(body_attr(&after.dom, "data-state").as_deref(), Some("after"));
    let before = check_ready(&chrome, &page, "#before", 1);
    assert_eq!(body_attr(&before.dom, "data-state").as_deref(), Some("before"));
    let (after, before) = (after.px, before.px);
    for (name, px) in [("after", &after), ("before", &before)] {
        let (t, s) = (count(px, TARGET), count(px, SOURCE));
        assert!(t > 200 && s > 200, "{name}: {t} target and {s} source pixels");
    }
    let differ = after.iter().zip(&before).filter(|(a, b)| a != b).count();
    assert!(differ > 1000, "before and after look the same ({differ} pixels differ)");

    // `sgnet view` of the two demo clouds, the source moved by the ground truth
    let demo = assets().join("demo");
    let view = dir.join("view.html");
    let (code, _, err) = sgnet(&[
        "view",
        demo.join("src_xyz.ply").to_str().unwrap(),
        demo.join("tgt_xyz.ply").to_str().unwrap(),
        "--transform",
        demo.join("gt.txt").to_str().unwrap(),
        "--out",
        view.to_str().unwrap(),
    ]);
    assert_eq!(code, 0, "{err}");
    let px = check_ready(&chrome, &view, "", 0).px;
    assert!(count(&px, TARGET) > 200 && count(&px, SOURCE) > 200);
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn report_and_map_pages_draw_in_chromium() {
    let Some(chrome) = chromium() else { return };
    let dir = tempdir("report");
    // the evaluation report: index.html links each pair's page
    let report = dir.join("report");
    let demo = assets().join("demo");
    let (code, _, err) =
        sgnet(&["eval", "--pairs", demo.to_str().unwrap(), "--method", "fpfh", "--html", report.to_str().unwrap()]);
    assert_eq!(code, 0, "{err}");
    let index = open(&chrome, &report.join("index.html"), "");
    assert_eq!(body_attr(&index.dom, "data-pairs").as_deref(), Some("1"), "{}", index.dom);
    assert!(!index.log.contains("Uncaught") && index.px.iter().any(|p| p != &[255; 3]));
    let href = index.dom.split("<a href=\"").nth(1).expect("a pair links its page").split('"').next().unwrap();
    let pair_page = report.join(href);
    let px = check_ready(&chrome, &pair_page, "#truth", 1).px;
    assert!(count(&px, TARGET) > 200 && count(&px, SOURCE) > 200);

    // a map of a generated sequence
    let seq = dir.join("seq");
    let (code, _, err) = sgnet(&["synth", "--sequence", "4", "--kind", "indoor", "--out", seq.to_str().unwrap()]);
    assert_eq!(code, 0, "{err}");
    let map = dir.join("map.html");
    let (code, _, err) = sgnet(&[
        "reconstruct",
        seq.to_str().unwrap(),
        "--out",
        dir.join("map.ply").to_str().unwrap(),
        "--method",
        "fpfh",
        "--html",
        map.to_str().unwrap(),
    ]);
    assert_eq!(code, 0, "{err}");
    let o = check_ready(&chrome, &map, "", 1);
    assert!(o.dom.contains("kept edges"), "the pose graph is listed");
    let px = o.px;
    let colours = (0..4).filter(|&k| count(&px, sgnet::page::scan_colour(k)) > 100).count();
    assert!(colours >= 3, "{colours} of 4 scan colours on the map");
    let _ = std::fs::remove_dir_all(&dir);
}

/// Bad requests to the page writer are usage errors that write no page.
#[test]
fn a_page_that_cannot_be_drawn_is_an_error_not_a_file() {
    let dir = tempdir("bad-page");
    let demo = assets().join("demo");
    let page = dir.join("v.html");
    let src = demo.join("src_xyz.ply");
    let (code, _, err) = sgnet(&["view", src.to_str().unwrap(), "--html-points", "0", "--out", page.to_str().unwrap()]);
    assert_ne!(code, 0);
    assert!(err.contains("budget"), "{err}");
    std::fs::write(dir.join("nan.txt"), "1 0 0 nan\n0 1 0 0\n0 0 1 0\n0 0 0 1\n").unwrap();
    let nan = dir.join("nan.txt");
    let (code, _, err) =
        sgnet(&["view", src.to_str().unwrap(), "--transform", nan.to_str().unwrap(), "--out", page.to_str().unwrap()]);
    assert_ne!(code, 0);
    assert!(err.to_lowercase().contains("nan") || err.contains("finite"), "{err}");
    assert!(!page.exists(), "no page written");
    let _ = std::fs::remove_dir_all(&dir);
}
