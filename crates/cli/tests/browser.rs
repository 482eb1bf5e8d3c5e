//! The HTML pages (issue 30) in a real browser: headless Chromium with software WebGL
//! (SwiftShader) opens each kind of page from disk, the page marks itself ready with the counts
//! it drew and raised no script error, and its screenshot holds the clouds' colours. Without a
//! `chromium` on PATH the tests skip with a message, unless `SGNET_REQUIRE_BROWSER=1` (CI) makes
//! that a failure.

use std::path::{Path, PathBuf};
use std::process::Command;

const TARGET: [u8; 3] = [240, 160, 30];
const SOURCE: [u8; 3] = [40, 110, 230];

fn sgnet(args: &[&str]) -> (i32, String, String) {
    let out = Command::new(env!("CARGO_BIN_EXE_sgnet")).args(args).output().expect("run sgnet");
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

/// Runs headless Chromium on `page` (with `#hash`): `--dump-dom` when `shot` is None, else a
/// screenshot into `shot`. Returns the DOM (or stdout) and stderr.
fn browse(chrome: &Path, page: &Path, hash: &str, shot: Option<&Path>) -> (String, String) {
    let profile = tempdir("chrome-profile");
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
    ]);
    cmd.arg(format!("--user-data-dir={}", profile.display()));
    // root (CI, containers): Chromium's sandbox needs user namespaces it does not get there
    if is_root() {
        cmd.arg("--no-sandbox");
    }
    match shot {
        Some(p) => cmd.arg(format!("--screenshot={}", p.display())),
        None => cmd.arg("--dump-dom"),
    };
    let out = cmd.arg(&url).output().expect("run chromium");
    let _ = std::fs::remove_dir_all(&profile);
    (String::from_utf8_lossy(&out.stdout).into(), String::from_utf8_lossy(&out.stderr).into())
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
    let d = std::env::temp_dir().join(format!("sgnet-{what}-{}-{}", std::process::id(), N.fetch_add(1, Ordering::SeqCst)));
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

/// Opens `page`: it must be ready with points (and `min_lines` lines) drawn and no script error.
fn check_ready(chrome: &Path, page: &Path, min_lines: usize) -> String {
    let (dom, log) = browse(chrome, page, "", None);
    let head = &dom[..dom.find("<head").unwrap_or(0)];
    assert!(!head.contains("data-error"), "{}: script error: {head}", page.display());
    assert!(!log.contains("Uncaught"), "{}: script error in the log: {log}", page.display());
    assert_eq!(body_attr(&dom, "data-ready").as_deref(), Some("1"), "{}: not ready\n{log}", page.display());
    let points: usize = body_attr(&dom, "data-points").unwrap().parse().unwrap();
    let lines: usize = body_attr(&dom, "data-lines").unwrap().parse().unwrap();
    assert!(points > 0 && lines >= min_lines, "{}: {points} points, {lines} lines", page.display());
    eprintln!("{}: ready after {} ms, {points} points, {lines} lines", page.display(), body_attr(&dom, "data-ready-ms").unwrap());
    dom
}

/// The screenshot's RGB pixels.
fn screenshot(chrome: &Path, page: &Path, hash: &str) -> Vec<[u8; 3]> {
    let shot = page.with_extension(format!("{}.png", hash.trim_start_matches('#')));
    let _ = std::fs::remove_file(&shot);
    let (_, log) = browse(chrome, page, hash, Some(&shot));
    let file = std::fs::File::open(&shot).unwrap_or_else(|e| panic!("{}: no screenshot ({e}): {log}", shot.display()));
    let mut dec = png::Decoder::new(std::io::BufReader::new(file));
    dec.set_transformations(png::Transformations::EXPAND | png::Transformations::STRIP_16);
    let mut reader = dec.read_info().unwrap();
    let mut buf = vec![0; reader.output_buffer_size()];
    let info = reader.next_frame(&mut buf).unwrap();
    let ch = info.color_type.samples();
    buf[..info.buffer_size()].chunks(ch).map(|p| [p[0], p[1], p[2]]).collect()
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
    let dom = check_ready(&chrome, &page, 1);
    assert_eq!(body_attr(&dom, "data-state").as_deref(), Some("after"));
    let after = screenshot(&chrome, &page, "#after");
    let before = screenshot(&chrome, &page, "#before");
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
    check_ready(&chrome, &view, 0);
    let px = screenshot(&chrome, &view, "");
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
    let index = std::fs::read_to_string(report.join("index.html")).unwrap();
    let href = index.split("<a href=\"").nth(1).expect("a pair links its page").split('"').next().unwrap();
    let pair_page = report.join(href);
    check_ready(&chrome, &pair_page, 1);
    let px = screenshot(&chrome, &pair_page, "#truth");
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
    let dom = check_ready(&chrome, &map, 1);
    assert!(dom.contains("kept edges"), "the pose graph is listed");
    let px = screenshot(&chrome, &map, "");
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
