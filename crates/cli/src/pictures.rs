//! PNG output: the bundled font for plot text, an atomic PNG writer, scene pictures and plots.

use crate::CliError;

/// DejaVu Sans (Bitstream Vera licence, assets/fonts/DejaVu-LICENSE.txt): plot text without a
/// system font library.
static FONT: &[u8] = include_bytes!("../../../assets/fonts/DejaVuSans.ttf");

pub fn register_font() {
    static ONCE: std::sync::Once = std::sync::Once::new();
    ONCE.call_once(|| {
        // a failure only loses the text of the plots
        let _ = plotters::style::register_font("sans-serif", plotters::style::FontStyle::Normal, FONT);
    });
}

/// Encodes an RGB8 buffer and writes it atomically (no partial file on failure).
pub fn write_png(path: &std::path::Path, rgb: &[u8], w: u32, h: u32) -> Result<(), CliError> {
    let mut out = Vec::new();
    {
        let mut enc = png::Encoder::new(&mut out, w, h);
        enc.set_color(png::ColorType::Rgb);
        enc.set_depth(png::BitDepth::Eight);
        // plots are mostly flat colour: the best deflate level and adaptive filtering cut them ~10×
        enc.set_compression(png::Compression::Best);
        enc.set_adaptive_filter(png::AdaptiveFilterType::Adaptive);
        let mut wr = enc.write_header().map_err(|e| CliError::Usage(format!("{}: {e}", path.display())))?;
        wr.write_image_data(rgb).map_err(|e| CliError::Usage(format!("{}: {e}", path.display())))?;
    }
    sgnet_io::write_atomic(path, &out)?;
    Ok(())
}

/// Colours of the registration pictures.
const SRC_RGB: (u8, u8, u8) = (40, 110, 230);
const TGT_RGB: (u8, u8, u8) = (240, 160, 30);

/// One picture: top (x–y) and side (x–z) views of target and source, with correspondence lines
/// (green: what the pose rests on, the estimator's inliers; light grey: other matches).
pub struct Scene<'a> {
    pub title: &'a str,
    pub target: &'a [[f32; 3]],
    pub source: &'a [[f32; 3]],
    /// (target point, source point as drawn, inlier); inliers are drawn last, on top
    pub lines: &'a [([f32; 3], [f32; 3], bool)],
}

pub fn draw_scene(path: &std::path::Path, s: &Scene) -> Result<(), CliError> {
    use plotters::prelude::*;
    register_font();
    let (w, h) = (1400u32, 720u32);
    let mut buf = vec![0u8; (w * h * 3) as usize];
    let all = s.target.iter().chain(s.source.iter());
    let (mut lo, mut hi) = ([f64::INFINITY; 3], [f64::NEG_INFINITY; 3]);
    for p in all {
        for d in 0..3 {
            lo[d] = lo[d].min(p[d] as f64);
            hi[d] = hi[d].max(p[d] as f64);
        }
    }
    if !lo[0].is_finite() {
        return Err(CliError::Usage(format!("{}: nothing to draw", path.display())));
    }
    let mut draw = || -> Result<(), Box<dyn std::error::Error>> {
        let root = BitMapBackend::with_buffer(&mut buf, (w, h)).into_drawing_area();
        root.fill(&WHITE)?;
        let root = root.titled(s.title, ("sans-serif", 26))?;
        let panels = root.split_evenly((1, 2));
        for (panel, (ax, name)) in panels.iter().zip([(1usize, "top view (x–y)"), (2, "side view (x–z)")]) {
            // equal axis scales: pad the shorter range
            let (cx, cy) = ((lo[0] + hi[0]) / 2.0, (lo[ax] + hi[ax]) / 2.0);
            let half = ((hi[0] - lo[0]).max(hi[ax] - lo[ax]) / 2.0).max(1e-6) * 1.05;
            let mut chart = ChartBuilder::on(panel)
                .caption(name, ("sans-serif", 18))
                .margin(10)
                .x_label_area_size(30)
                .y_label_area_size(50)
                .build_cartesian_2d(cx - half..cx + half, cy - half..cy + half)?;
            chart.configure_mesh().disable_mesh().draw()?;
            let px = |p: &[f32; 3]| (p[0] as f64, p[ax] as f64);
            let (tr, tg, tb) = TGT_RGB;
            let (sr, sg, sb) = SRC_RGB;
            chart.draw_series(s.target.iter().map(|p| Pixel::new(px(p), RGBColor(tr, tg, tb))))?;
            chart.draw_series(s.source.iter().map(|p| Pixel::new(px(p), RGBColor(sr, sg, sb))))?;
            chart.draw_series(s.lines.iter().map(|(t, q, ok)| {
                let c = if *ok { RGBColor(20, 170, 60) } else { RGBColor(215, 215, 215) };
                PathElement::new(vec![px(t), px(q)], c.stroke_width(1))
            }))?;
        }
        root.present()?;
        Ok(())
    };
    draw().map_err(|e| CliError::Usage(format!("{}: {e}", path.display())))?;
    write_png(path, &buf, w, h)
}

/// RR (%) against σ as a PNG, written atomically.
pub fn plot_noise(
    path: &std::path::Path,
    rows: &[(f64, sgnet::evaluate::Summary)],
    label: &str,
) -> Result<(), CliError> {
    plot_recall(path, rows, label, "Registration recall under Gaussian noise", "noise σ (model units)")
}

/// RR (%) against an x value (noise σ, rotation angle) as a PNG, written atomically.
pub fn plot_recall(
    path: &std::path::Path,
    rows: &[(f64, sgnet::evaluate::Summary)],
    label: &str,
    title: &str,
    x_desc: &str,
) -> Result<(), CliError> {
    use plotters::prelude::*;
    register_font();
    let (w, h) = (800u32, 500u32);
    let mut buf = vec![0u8; (w * h * 3) as usize];
    let xmax = rows.iter().map(|r| r.0).fold(0.0, f64::max).max(1e-3) * 1.05;
    let mut draw = || -> Result<(), Box<dyn std::error::Error>> {
        let root = BitMapBackend::with_buffer(&mut buf, (w, h)).into_drawing_area();
        root.fill(&WHITE)?;
        let mut chart = ChartBuilder::on(&root)
            .caption(title, ("sans-serif", 24))
            .margin(16)
            .x_label_area_size(44)
            .y_label_area_size(56)
            .build_cartesian_2d(0f64..xmax, 0f64..100f64)?;
        chart.configure_mesh().x_desc(x_desc).y_desc("RR (%)").draw()?;
        let pts: Vec<(f64, f64)> = rows.iter().map(|(s, sm)| (*s, 100.0 * sm.registration_recall)).collect();
        chart
            .draw_series(LineSeries::new(pts.clone(), BLUE.stroke_width(2)))?
            .label(label)
            .legend(|(x, y)| PathElement::new(vec![(x, y), (x + 20, y)], BLUE.stroke_width(2)));
        chart.draw_series(pts.iter().map(|&p| Circle::new(p, 4, BLUE.filled())))?;
        chart.configure_series_labels().border_style(BLACK).background_style(WHITE).draw()?;
        root.present()?;
        Ok(())
    };
    draw().map_err(|e| CliError::Usage(format!("plot: {e}")))?;
    write_png(path, &buf, w, h)
}

/// One run's curve: its label and (x, loss, coarse, fine, PIR) per logged step, moving-averaged.
pub struct Curve {
    pub label: String,
    pub points: Vec<[f64; 5]>,
}

/// Training curves (log.jsonl of one or more runs): total/coarse/fine loss on top, PIR below,
/// against the step or the wall-clock minutes.
pub fn plot_curves(path: &std::path::Path, curves: &[Curve], x_desc: &str) -> Result<(), CliError> {
    use plotters::prelude::*;
    register_font();
    let (w, h) = (1000u32, 760u32);
    let mut buf = vec![0u8; (w * h * 3) as usize];
    let all = || curves.iter().flat_map(|c| c.points.iter());
    let xmax = all().map(|p| p[0]).fold(0.0, f64::max).max(1.0);
    let lmax = all().map(|p| p[1]).fold(0.0, f64::max).max(1e-3) * 1.05;
    let pmax = all().map(|p| p[4]).fold(0.0, f64::max).max(0.05) * 1.1;
    let colors = [BLUE, RED, RGBColor(20, 150, 60), RGBColor(150, 60, 170), RGBColor(200, 120, 0)];
    let mut draw = || -> Result<(), Box<dyn std::error::Error>> {
        let root = BitMapBackend::with_buffer(&mut buf, (w, h)).into_drawing_area();
        root.fill(&WHITE)?;
        let (top, bottom) = root.split_vertically(h / 2);
        let mut lc = ChartBuilder::on(&top)
            .caption("loss (solid: total, dashed: coarse)", ("sans-serif", 20))
            .margin(12)
            .x_label_area_size(36)
            .y_label_area_size(56)
            .build_cartesian_2d(0f64..xmax, 0f64..lmax)?;
        lc.configure_mesh().x_desc(x_desc).y_desc("loss").draw()?;
        let mut pc = ChartBuilder::on(&bottom)
            .caption("patch inlier ratio (PIR)", ("sans-serif", 20))
            .margin(12)
            .x_label_area_size(36)
            .y_label_area_size(56)
            .build_cartesian_2d(0f64..xmax, 0f64..pmax)?;
        pc.configure_mesh().x_desc(x_desc).y_desc("PIR").draw()?;
        for (c, col) in curves.iter().zip(colors.iter().cycle()) {
            let col = *col;
            lc.draw_series(LineSeries::new(c.points.iter().map(|p| (p[0], p[1])), col.stroke_width(2)))?
                .label(c.label.clone())
                .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 20, y)], col.stroke_width(2)));
            lc.draw_series(DashedLineSeries::new(c.points.iter().map(|p| (p[0], p[2])), 6, 4, col.stroke_width(1)))?;
            pc.draw_series(LineSeries::new(c.points.iter().map(|p| (p[0], p[4])), col.stroke_width(2)))?
                .label(c.label.clone())
                .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 20, y)], col.stroke_width(2)));
        }
        lc.configure_series_labels().border_style(BLACK).background_style(WHITE).draw()?;
        pc.configure_series_labels().border_style(BLACK).background_style(WHITE).draw()?;
        root.present()?;
        Ok(())
    };
    draw().map_err(|e| CliError::Usage(format!("plot: {e}")))?;
    write_png(path, &buf, w, h)
}
