//! `sgnet pseudo-pairs SCANS... --out DIR`: pairs folders from scans of one place, each with a
//! verified pseudo ground truth (`sgnet::pseudo`), ready for `sgnet train --data DIR`.

use crate::register_cmd::MethodArgs;
use crate::CliError;
use sgnet::pseudo::{pseudo_pairs, PSEUDO_MIN_CONFIDENCE};
use sgnet::Refine;
use sgnet_io::{read_point_cloud, write_atomic, write_ply, write_transform, TransformFormat};
use std::path::PathBuf;

#[derive(clap::Args)]
pub struct PseudoArgs {
    /// Scan files, or folders of them; scans whose names differ only in their numbers are one place.
    #[arg(required = true)]
    pub scans: Vec<PathBuf>,
    /// Where the kept pairs folders go (one per pair: src_xyz.ply, tgt_xyz.ply, gt.txt, SOURCE.md).
    #[arg(long)]
    pub out: PathBuf,
    /// The confidence bar a pose must clear (stricter than `register`'s).
    #[arg(long, default_value_t = PSEUDO_MIN_CONFIDENCE)]
    pub bar: f64,
    /// What the scans show, written to each SOURCE.md (`sgnet eval`'s success rule follows it).
    #[arg(long, value_parser = ["indoor", "outdoor", "object"], default_value = "indoor")]
    pub kind: String,
    /// Write each pair at this model configuration's scale (e.g. sgnet-small), as `synth --kind
    /// self` does, so that `sgnet train --data` takes it; the factor goes into SOURCE.md.
    #[arg(long)]
    pub scale_to: Option<String>,
    /// Print one JSON object instead of text.
    #[arg(long)]
    pub json: bool,
    #[command(flatten)]
    pub m: MethodArgs,
}

pub fn run(a: PseudoArgs) -> Result<(), CliError> {
    let files = crate::reconstruct_cmd::scan_files(&a.scans)?;
    let names: Vec<String> =
        files.iter().map(|f| f.file_stem().map_or(String::new(), |n| n.to_string_lossy().into_owned())).collect();
    let clouds = files.iter().map(|f| read_point_cloud(f).map(|c| c.points)).collect::<Result<Vec<_>, _>>()?;
    // the pseudo ground truth must not come from the network it will train: `auto` means fpfh here
    let mut b = a.m.builder()?.refine(Refine::Icp);
    if a.m.method == "auto" {
        b = b.method(sgnet::Method::Fpfh);
    }
    let reg = b.build()?;
    let bar = crate::progress::progress(0, "pairs");
    let pairs = pseudo_pairs(&reg, &clouds, &names, a.bar, |done, total| {
        bar.set_length(total as u64);
        bar.set_position(done as u64);
    })?;
    bar.finish_and_clear();
    let scale_cfg = a.scale_to.as_deref().map(sgnet::ModelConfig::load).transpose()?;
    std::fs::create_dir_all(&a.out).map_err(|e| CliError::Usage(format!("{}: {e}", a.out.display())))?;
    let mut written = Vec::new();
    for p in pairs.iter().filter(|p| p.rejected.is_none()) {
        let (t, s) = (&names[p.target], &names[p.source]);
        let dir = a.out.join(format!("{s}__to__{t}"));
        std::fs::create_dir_all(&dir).map_err(|e| CliError::Usage(format!("{}: {e}", dir.display())))?;
        let f =
            scale_cfg.as_ref().map_or(1.0, |c| sgnet::pipeline::choose_scale(&clouds[p.target], &clouds[p.source], c));
        let mut gt = p.transform;
        gt.translation *= f;
        write_ply(dir.join("src_xyz.ply"), &sgnet::pipeline::scale_points(&clouds[p.source], f))?;
        write_ply(dir.join("tgt_xyz.ply"), &sgnet::pipeline::scale_points(&clouds[p.target], f))?;
        write_transform(dir.join("gt.txt"), &gt.to_rows(), TransformFormat::Text)?;
        let kind = &a.kind;
        let cycle = p.cycle.map_or("no cycle (fewer than three scans of this place)".to_string(), |(r, v)| {
            format!("closes a cycle with a third scan within {r:.3}° and {v:.2} voxels")
        });
        let md = format!(
            "# {s} → {t}\n\nKind: {kind}.\n\n**Pseudo ground truth**: `gt.txt` was not measured. `sgnet pseudo-pairs` \
             estimated it ({method}, then point-to-plane ICP, which converged).\n\nIt was kept because:\n\
             - its shared confidence is {c:.3}, at or above the bar {bar:.2};\n- {cycle}.\n\n\
             Coordinates: the scans' own multiplied by {f} (`--scale-to`).\n\n\
             Sources: `{sp}` (source) and `{tp}` (target); see their own provenance and licences.\n",
            method = reg.options().method,
            c = p.confidence,
            bar = a.bar,
            sp = files[p.source].display(),
            tp = files[p.target].display(),
        );
        write_atomic(&dir.join("SOURCE.md"), md.as_bytes())?;
        written.push(dir);
    }
    if a.json {
        let v = serde_json::json!({
            "pairs": pairs.iter().map(|p| serde_json::json!({
                "target": names[p.target], "source": names[p.source], "confidence": p.confidence,
                "cycle": p.cycle, "kept": p.rejected.is_none(), "reason": p.rejected, "transform": p.transform.to_rows(),
            })).collect::<Vec<_>>(),
            "kept": written.len(),
            "rejected": pairs.len() - written.len(),
            "out": a.out,
        });
        println!("{v}");
        return Ok(());
    }
    for p in &pairs {
        let verdict = p.rejected.as_deref().map_or("kept".to_string(), |w| format!("rejected: {w}"));
        println!("{:<32} → {:<32} {:.3}  {verdict}", names[p.source], names[p.target], p.confidence);
    }
    println!("{} of {} pairs kept → {}", written.len(), pairs.len(), a.out.display());
    if pairs.is_empty() {
        println!("no two scans share a place (names that differ only in their numbers)");
    }
    Ok(())
}
