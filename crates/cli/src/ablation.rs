//! `sgnet eval --ablation` (the AUG/HOTR/HSE rows of SGNet's ablation table, SPEC §12.9) and
//! `sgnet eval --noise` (registration recall against Gaussian noise, with a PNG plot like the
//! paper's noise figure).

use crate::eval_cmd::{evaluate_pairs, progress, summarize, EvalArgs, EvalOptions, Summary};
use crate::CliError;
use burn::prelude::Device;
use sgnet_model::config::ModelConfig;
use sgnet_model::geotr::GeoTransformer;
use std::path::PathBuf;

/// The rows of the ablation table: (name, use_aug, use_hotr, use_hse).
pub const ROWS: [(&str, bool, bool, bool); 8] = [
    ("geo", false, false, false),
    ("aug", true, false, false),
    ("hotr", false, true, false),
    ("hse", false, false, true),
    ("aug_hotr", true, true, false),
    ("aug_hse", true, false, true),
    ("hotr_hse", false, true, true),
    ("sgnet", true, true, true),
];

/// Where a row's model comes from.
enum RowModel {
    /// Its own checkpoint in --ablation-weights.
    File(PathBuf, GeoTransformer),
    /// The main checkpoint with AUG and/or HOTR switched off at inference (no retraining).
    Derived(GeoTransformer),
    /// --oracle: no model.
    Oracle,
}

fn row_file(dir: &std::path::Path, row: &str) -> Option<PathBuf> {
    ["bpk", "safetensors", "pth.tar"].iter().map(|e| dir.join(format!("{row}.{e}"))).find(|p| p.exists())
}

pub fn run(
    a: &EvalArgs,
    cfg: &ModelConfig,
    model: Option<GeoTransformer>,
    opts: &EvalOptions,
    device: &Device,
) -> Result<(), CliError> {
    let mut table: Vec<(&str, String, Option<Summary>)> = Vec::new();
    for &(name, aug, hotr, hse) in &ROWS {
        let mut rcfg = cfg.clone();
        rcfg.sgn.use_aug = aug;
        rcfg.sgn.use_hotr = hotr;
        rcfg.sgn.use_hse = hse;
        let row = if a.oracle {
            Some(RowModel::Oracle)
        } else if let Some(p) = a.ablation_weights.as_ref().and_then(|d| row_file(d, name)) {
            if hse != cfg.sgn.use_hse {
                // HSE changes the transformer's input width: the row's own config must say so
                rcfg.geotransformer.input_dim = ModelConfig::load(&a.config)?.geotransformer.input_dim;
            }
            Some(RowModel::File(p.clone(), GeoTransformer::load(&rcfg, &p, device)?))
        } else {
            // derivable: HSE as in the checkpoint, AUG/HOTR only switched off
            match &model {
                Some(m) if hse == cfg.sgn.use_hse && (!aug || cfg.sgn.use_aug) && (!hotr || cfg.sgn.use_hotr) => {
                    let mut d = m.clone();
                    if !hotr {
                        d.hotr = None;
                        d.fusion = None;
                    }
                    Some(RowModel::Derived(d))
                }
                _ => None,
            }
        };
        let (source, m) = match row {
            None => {
                eprintln!("ablation row {name}: no weights (put {name}.bpk in --ablation-weights); skipped");
                table.push((name, "no weights".into(), None));
                continue;
            }
            Some(RowModel::Oracle) => ("oracle".to_string(), None),
            Some(RowModel::File(p, m)) => (p.display().to_string(), Some(m)),
            Some(RowModel::Derived(m)) => ("--weights, switched off at inference".to_string(), Some(m)),
        };
        let bar = progress(a.pairs.len(), name);
        let (results, _) = evaluate_pairs(m.as_ref(), &rcfg, &a.pairs, opts, device, &bar)?;
        bar.finish_and_clear();
        table.push((name, source, Some(summarize(&results))));
    }
    let tick = |b: bool| if b { "✓" } else { "" };
    let mut md = String::from(
        "| row | AUG | HOTR | HSE | RR (%) | RRE (°) | RTE (m) | weights |\n|---|---|---|---|---|---|---|---|\n",
    );
    let mut json = Vec::new();
    for ((name, source, sm), &(_, aug, hotr, hse)) in table.iter().zip(&ROWS) {
        let (rr, rre, rte) =
            sm.map(|s| (100.0 * s.registration_recall, s.rre_deg, s.rte_m)).unwrap_or((f64::NAN, f64::NAN, f64::NAN));
        md += &format!(
            "| {name} | {} | {} | {} | {rr:.1} | {rre:.3} | {rte:.3} | {source} |\n",
            tick(aug),
            tick(hotr),
            tick(hse)
        );
        json.push(
            serde_json::json!({ "row": name, "aug": aug, "hotr": hotr, "hse": hse, "weights": source, "summary": sm }),
        );
    }
    if let Some(p) = &a.markdown {
        sgnet_io::write_atomic(p, md.as_bytes())?;
    }
    if a.json {
        println!("{}", serde_json::json!({ "ablation": json }));
    } else {
        print!("{md}");
    }
    Ok(())
}

pub fn noise(
    a: &EvalArgs,
    cfg: &ModelConfig,
    model: Option<&GeoTransformer>,
    levels: &[f64],
    opts: &EvalOptions,
    device: &Device,
) -> Result<(), CliError> {
    if let Some(bad) = levels.iter().find(|l| !l.is_finite() || **l < 0.0) {
        return Err(CliError::Usage(format!("--noise {bad}: levels must be finite and ≥ 0")));
    }
    let mut rows = Vec::new();
    for &sigma in levels {
        let bar = progress(a.pairs.len(), &format!("σ={sigma}"));
        let (results, _) = evaluate_pairs(model, cfg, &a.pairs, &EvalOptions { noise: sigma, ..*opts }, device, &bar)?;
        bar.finish_and_clear();
        rows.push((sigma, summarize(&results)));
    }
    plot_noise(&a.plot, &rows, &cfg.name)?;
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
