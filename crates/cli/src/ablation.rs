//! `sgnet eval --ablation` (the AUG/HOTR/HSE rows of SGNet's ablation table, SPEC §12.9) and
//! `sgnet eval --noise` (registration recall against Gaussian noise, with a PNG plot like the
//! paper's noise figure): the rows come from `sgnet::evaluate`; this prints and plots them.

use crate::eval_cmd::{Bar, EvalArgs};
use crate::CliError;
use sgnet::evaluate::{ablation, noise_sweep, EvalOptions, Summary};
use sgnet::{ModelConfig, Registrar};

pub fn run(a: &EvalArgs, cfg: &ModelConfig, reg: Option<&Registrar>, opts: &EvalOptions) -> Result<(), CliError> {
    let table = ablation(cfg, reg, a.oracle, a.ablation_weights.as_deref(), &a.pairs, opts, &mut Bar::new())?;
    let tick = |b: bool| if b { "✓" } else { "" };
    let mut md = String::from(
        "| row | AUG | HOTR | HSE | RR (%) | RRE (°) | RTE (m) | weights |\n|---|---|---|---|---|---|---|---|\n",
    );
    for r in &table {
        if r.summary.is_none() {
            eprintln!("ablation row {}: no weights (put {}.bpk in --ablation-weights); skipped", r.row, r.row);
        }
        let (rr, rre, rte) = r.summary.map(|s| (100.0 * s.registration_recall, s.rre_deg, s.rte_m)).unwrap_or((
            f64::NAN,
            f64::NAN,
            f64::NAN,
        ));
        md += &format!(
            "| {} | {} | {} | {} | {rr:.1} | {rre:.3} | {rte:.3} | {} |\n",
            r.row,
            tick(r.aug),
            tick(r.hotr),
            tick(r.hse),
            r.weights
        );
    }
    if let Some(p) = &a.markdown {
        sgnet_io::write_atomic(p, md.as_bytes())?;
    }
    if a.json {
        println!("{}", serde_json::json!({ "ablation": table }));
    } else {
        print!("{md}");
    }
    Ok(())
}

pub fn noise(a: &EvalArgs, reg: Option<&Registrar>, levels: &[f64], label: &str) -> Result<(), CliError> {
    let rows = noise_sweep(reg, &a.pairs, levels, a.seed, &mut Bar::new()).map_err(|e| match e {
        sgnet::Error::InvalidInput(m) => CliError::Usage(format!("--{m}")),
        e => e.into(),
    })?;
    plot_noise(&a.plot, &rows, label)?;
    if a.json {
        let j: Vec<_> = rows.iter().map(|(s, sm)| serde_json::json!({ "sigma": s, "summary": sm })).collect();
        println!("{}", serde_json::json!({ "noise": j, "plot": a.plot }));
    } else {
        println!("{:>10} {:>8} {:>9} {:>9}", "sigma", "RR(%)", "RRE(°)", "RTE(m)");
        for (s, sm) in &rows {
            println!("{s:>10.4} {:>8.1} {:>9.3} {:>9.3}", 100.0 * sm.registration_recall, sm.rre_deg, sm.rte_m);
        }
        println!("plot: {}", a.plot.display());
    }
    Ok(())
}

/// RR (%) against σ as a PNG, written atomically.
pub fn plot_noise(path: &std::path::Path, rows: &[(f64, Summary)], label: &str) -> Result<(), CliError> {
    use plotters::prelude::*;
    crate::pictures::register_font();
    let (w, h) = (800u32, 500u32);
    let mut buf = vec![0u8; (w * h * 3) as usize];
    let xmax = rows.iter().map(|r| r.0).fold(0.0, f64::max).max(1e-3) * 1.05;
    let mut draw = || -> Result<(), Box<dyn std::error::Error>> {
        let root = BitMapBackend::with_buffer(&mut buf, (w, h)).into_drawing_area();
        root.fill(&WHITE)?;
        let mut chart = ChartBuilder::on(&root)
            .caption("Registration recall under Gaussian noise", ("sans-serif", 24))
            .margin(16)
            .x_label_area_size(44)
            .y_label_area_size(56)
            .build_cartesian_2d(0f64..xmax, 0f64..100f64)?;
        chart.configure_mesh().x_desc("noise σ (model units)").y_desc("RR (%)").draw()?;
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
    crate::pictures::write_png(path, &buf, w, h)
}
