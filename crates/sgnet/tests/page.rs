//! `sgnet::page` (issue 30): the point budget, the quantisation, and bad input as errors that
//! write no page (the pages in a browser: crates/cli/tests/browser.rs).

use sgnet::page::decimate::{bounds, decimate, quantise};
use sgnet::page::{iframe, CloudLayer, Page};
use sgnet::Rigid;

fn plane(n: usize) -> Vec<[f32; 3]> {
    (0..n * n).map(|i| [(i % n) as f32 * 0.01, (i / n) as f32 * 0.01, 0.0]).collect()
}

#[test]
fn decimation_fits_the_budget_and_keeps_the_extent() {
    let p = plane(300);
    for budget in [1, 10, 5000, 30000] {
        let d = decimate(&p, budget);
        assert!(!d.is_empty() && d.len() <= budget, "{} > {budget}", d.len());
    }
    let d = decimate(&p, 5000);
    assert!(d.len() > 2500, "voxel search wastes the budget: {}", d.len());
    let (lo, hi) = bounds(&d);
    assert!(hi[0] - lo[0] > 2.9 && hi[1] - lo[1] > 2.9);
    assert_eq!(decimate(&p, p.len()).len(), p.len());
}

#[test]
fn quantisation_error_is_half_a_step() {
    let p = vec![[-1.0, 2.0, 5.0], [3.0, 2.5, 5.0], [0.123_456, 2.2, 5.0]];
    let q = quantise(&p);
    assert_eq!(q.bytes.len(), 18);
    for (i, pt) in p.iter().enumerate() {
        for d in 0..3 {
            let v = u16::from_le_bytes([q.bytes[i * 6 + d * 2], q.bytes[i * 6 + d * 2 + 1]]);
            let back = q.origin[d] + v as f32 * q.step[d];
            assert!((back - pt[d]).abs() <= q.step[d] * 0.51 + 1e-6, "{back} vs {}", pt[d]);
        }
    }
}

fn cube() -> Vec<[f32; 3]> {
    (0..1000).map(|i| [(i % 10) as f32, ((i / 10) % 10) as f32, (i / 100) as f32]).collect()
}

#[test]
fn a_page_is_self_contained_and_states_its_counts() {
    let pts = cube();
    let mut p = Page::new("view", "a <cube>", 300);
    p.clouds.push(CloudLayer { name: "cube".into(), colour: [1, 2, 3], points: &pts, poses: vec![Rigid::identity()] });
    let (h, s) = p.html().unwrap();
    assert!(s.points_shown <= 300 && s.points_shown > 100 && s.points_total == 1000, "{s:?}");
    assert!(h.contains("a &lt;cube&gt;") && h.contains("\"three\":\"data:text/javascript;base64,"));
    assert!(!h.contains("<script src") && !h.contains("<link"), "nothing loaded from elsewhere");
}

#[test]
fn bad_input_is_an_error_not_a_page() {
    let pts = cube();
    let none: Vec<[f32; 3]> = Vec::new();
    let layer = |points, pose: Rigid| CloudLayer { name: "c".into(), colour: [0; 3], points, poses: vec![pose] };
    let mut p = Page::new("view", "t", 100);
    p.clouds.push(layer(&none, Rigid::identity()));
    assert!(p.html().unwrap_err().to_string().contains("no points"));
    let mut nan = Rigid::identity();
    nan.translation[0] = f64::NAN;
    p.clouds[0] = layer(&pts, nan);
    assert!(p.html().unwrap_err().to_string().contains("not finite"));
    p.clouds[0] = layer(&pts, Rigid::identity());
    p.budget = 0;
    assert!(p.html().unwrap_err().to_string().contains("budget"));
}

#[test]
fn a_cloud_over_the_budget_is_cut_and_the_page_says_so() {
    let big = plane(700);
    let dir = std::env::temp_dir().join(format!("sgnet-page-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let mut p = Page::new("map", "big", 20_000);
    p.clouds.push(CloudLayer { name: "scan".into(), colour: [9, 9, 9], points: &big, poses: vec![Rigid::identity()] });
    let s = p.write(dir.join("big.html")).unwrap();
    assert!(s.points_shown <= 20_000 && s.points_shown > 10_000 && s.points_total == 490_000, "{s:?}");
    let html = std::fs::read_to_string(dir.join("big.html")).unwrap();
    assert!(html.contains("\"shown\":") && html.contains("\"total\":490000"));
    // a page that cannot be drawn writes nothing
    p.budget = 0;
    assert!(p.write(dir.join("none.html")).is_err());
    assert!(!dir.join("none.html").exists());
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn a_notebook_frame_is_ascii_and_escaped() {
    let f = iframe("<p title=\"a\">1–2 · ok</p>", 300);
    assert!(f.is_ascii(), "{f}");
    assert!(f.contains("&lt;p title=&quot;a&quot;&gt;1&#x2013;2 &#xb7; ok&lt;/p&gt;"), "{f}");
}
