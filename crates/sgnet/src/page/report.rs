//! The evaluation report (issue 30 §3): `index.html` with the per-method table and each pair's
//! row, failures first, linking to the pair's registration page (which carries its truth pose).

use super::esc;
use crate::evaluate::{summarize, PairResult};
use std::fmt::Write as _;

/// One method's rows and, per pair, the page its row links to (relative to the index).
pub struct MethodRows<'a> {
    pub method: &'a str,
    pub pairs: &'a [PairResult],
    pub pages: Vec<Option<String>>,
}

/// `index.html`: the summary table, then each method's pairs (failures first), and the plots
/// (relative image paths) below.
pub fn index_html(title: &str, methods: &[MethodRows], plots: &[String]) -> String {
    let mut s = format!(
        "<!DOCTYPE html>\n<html lang=\"en\"><head><meta charset=\"utf-8\"><title>{t}</title><style>\
         body{{font:14px/1.4 system-ui,sans-serif;margin:16px;color:#222}}table{{border-collapse:collapse;margin:8px 0 20px}}\
         td,th{{border:1px solid #ccc;padding:3px 8px;text-align:right}}td:first-child,th:first-child{{text-align:left}}\
         .no{{background:#fde8e8}}.yes{{background:#e8f6ec}}img{{max-width:100%}}</style></head>\
         <body data-kind=\"report\" data-ready=\"1\" data-pairs=\"{n}\"><h1>{t}</h1>\n<table><tr><th>method</th><th>RR (%)</th><th>successes</th><th>mean RRE (°)</th>\
         <th>mean RTE</th><th>mean time (s)</th></tr>",
        t = esc(title),
        n = methods.iter().map(|m| m.pairs.len()).sum::<usize>()
    );
    for m in methods {
        let sm = summarize(m.pairs);
        let mean_time = m.pairs.iter().map(|r| r.time_s).sum::<f64>() / m.pairs.len().max(1) as f64;
        let _ = write!(
            s,
            "<tr><td>{}</td><td>{:.1}</td><td>{}/{}</td><td>{}</td><td>{}</td><td>{mean_time:.2}</td></tr>",
            esc(m.method),
            100.0 * sm.registration_recall,
            sm.successes,
            m.pairs.len(),
            num(sm.rre_deg),
            num(sm.rte_m)
        );
    }
    s.push_str(
        "</table>\n<p>RRE/RTE are means over the successes. Each pair opens its registration \
                page (before / after / truth).</p>\n",
    );
    for m in methods {
        let _ = write!(
            s,
            "<h2>{}</h2><table><tr><th>pair</th><th>kind</th><th>success</th><th>RRE (°)</th><th>RTE</th>\
             <th>RMSE</th><th>confidence</th><th>status</th><th>kept</th><th>time (s)</th></tr>",
            esc(m.method)
        );
        let mut order: Vec<usize> = (0..m.pairs.len()).collect();
        order.sort_by_key(|&i| m.pairs[i].success);
        for i in order {
            let r = &m.pairs[i];
            let name = match m.pages.get(i).and_then(|p| p.as_deref()) {
                Some(href) => format!("<a href=\"{}\">{}</a>", esc(href), esc(&r.name)),
                None => esc(&r.name),
            };
            let yes = if r.success { "yes" } else { "no" };
            let _ = write!(
                s,
                "<tr class=\"{yes}\"><td>{name}</td><td>{}</td><td>{yes}</td><td>{}</td><td>{}</td><td>{}</td>\
                 <td>{}</td><td>{}</td><td>{}</td><td>{:.2}</td></tr>",
                r.kind,
                num(r.rre_deg),
                num(r.rte_m),
                num(r.rmse_m),
                r.confidence.map_or("–".into(), |c| format!("{c:.3}")),
                r.status.unwrap_or("–"),
                r.winner.unwrap_or("–"),
                r.time_s
            );
        }
        s.push_str("</table>\n");
    }
    for p in plots {
        let _ = writeln!(s, "<p><img src=\"{}\" alt=\"{}\"></p>", esc(p), esc(p));
    }
    s.push_str("</body></html>\n");
    s
}

/// Three decimals, or a dash where there is no value (no success, a refused pair).
fn num(v: f64) -> String {
    if v.is_finite() {
        format!("{v:.3}")
    } else {
        "–".into()
    }
}
