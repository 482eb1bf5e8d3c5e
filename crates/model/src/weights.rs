//! Checkpoints (SPEC §10). Official GeoTransformer `.pth.tar` ({epoch, iteration, model:
//! state_dict}, torch zip pickle) and safetensors with the official key names load strictly: every
//! parameter must be present with its shape and no key may be left over. The only renames are the
//! ones Rust forces: `KPConv` → `kpconv`, and the encoder blocks of each backbone stage. The scalar
//! `optimal_transport.alpha` (rank 0, which burn tensors cannot hold) is read separately.

use burn::module::Module;
use burn::store::{ModuleSnapshot, PyTorchToBurnAdapter, PytorchStore, SafetensorsStore};
use std::path::{Path, PathBuf};

/// Renames from official keys to module paths (regex, replacement).
pub const KEY_MAP: &[(&str, &str)] = &[(r"\.KPConv\.", ".kpconv.")];

/// The scalar Sinkhorn parameter.
pub const ALPHA_KEY: &str = "optimal_transport.alpha";

#[derive(Debug, thiserror::Error)]
pub enum WeightsError {
    #[error("{}: cannot read the checkpoint: {msg}", path.display())]
    Read { path: PathBuf, msg: String },
    #[error(
        "{}: the checkpoint does not fit this model configuration ({config}).\n{details}\n\
         Check that --config matches the checkpoint (3dmatch, kitti, small or your TOML).",
        path.display()
    )]
    Mismatch { path: PathBuf, config: String, details: String },
    #[error("{}: unknown checkpoint type; expected .pth/.pth.tar/.pt, .safetensors or .bpk", path.display())]
    UnknownType { path: PathBuf },
}

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum CheckpointKind {
    Pytorch,
    Safetensors,
    Burnpack,
}

pub fn checkpoint_kind(path: &Path) -> Option<CheckpointKind> {
    let name = path.file_name()?.to_string_lossy().to_ascii_lowercase();
    if name.ends_with(".safetensors") {
        Some(CheckpointKind::Safetensors)
    } else if name.ends_with(".bpk") {
        Some(CheckpointKind::Burnpack)
    } else if name.ends_with(".pth") || name.ends_with(".pth.tar") || name.ends_with(".pt") || name.ends_with(".tar") {
        Some(CheckpointKind::Pytorch)
    } else {
        None
    }
}

fn report(
    path: &Path,
    config: &str,
    r: &burn::store::ApplyResult,
    allow_unused_prefixes: &[&str],
) -> Result<(), WeightsError> {
    let unused: Vec<&String> =
        r.unused.iter().filter(|k| !allow_unused_prefixes.iter().any(|p| k.starts_with(p))).collect();
    if r.missing.is_empty() && r.errors.is_empty() && unused.is_empty() {
        return Ok(());
    }
    let mut details = String::new();
    if !r.missing.is_empty() {
        details += &format!(
            "missing ({}): {}\n",
            r.missing.len(),
            r.missing.iter().map(|(k, _)| k.as_str()).collect::<Vec<_>>().join(", ")
        );
    }
    if !unused.is_empty() {
        details += &format!(
            "unexpected ({}): {}\n",
            unused.len(),
            unused.iter().map(|s| s.as_str()).collect::<Vec<_>>().join(", ")
        );
    }
    for e in &r.errors {
        details += &format!("{e}\n");
    }
    Err(WeightsError::Mismatch { path: path.to_path_buf(), config: config.into(), details })
}

/// Loads `path` into `module`, whose parameter paths equal the official keys after [`KEY_MAP`]
/// (burnpack files load as saved). `prefix` keeps only keys under it (e.g. `"backbone."`) and strips it.
pub fn load_into<M: Module + ModuleSnapshot>(
    module: &mut M,
    path: &Path,
    prefix: Option<&str>,
    config: &str,
) -> Result<(), WeightsError> {
    let kind = checkpoint_kind(path).ok_or_else(|| WeightsError::UnknownType { path: path.to_path_buf() })?;
    let read_err = |msg: String| WeightsError::Read { path: path.to_path_buf(), msg };
    let strip = prefix.map(|p| format!("^{}", regex_escape(p)));
    let mismatch_or_read = |msg: String| {
        if msg.contains("Shape mismatch") || msg.contains("Missing") || msg.contains("missing") {
            // burn names module paths; show the official key spelling
            WeightsError::Mismatch {
                path: path.to_path_buf(),
                config: config.into(),
                details: msg.replace(".kpconv.", ".KPConv."),
            }
        } else {
            read_err(msg)
        }
    };
    // the same renames and filter on either store type (they share no trait for these builders)
    macro_rules! official_names {
        ($store:ident) => {
            for &(a, b) in KEY_MAP {
                $store = $store.with_key_remapping(a, b);
            }
            $store = $store.with_predicate(|p, _| !p.ends_with(ALPHA_KEY));
            if let Some(s) = &strip {
                $store = $store.with_key_remapping(s, "");
            }
        };
    }
    let r = match kind {
        CheckpointKind::Pytorch => {
            // a training snapshot {epoch, iteration, model} or a bare state dict
            use burn::store::pytorch_reader::PytorchReader;
            let nested = PytorchReader::with_top_level_key(path, "model").is_ok();
            let mut store = PytorchStore::from_file(path).allow_partial(false);
            if nested {
                store = store.with_top_level_key("model");
            }
            official_names!(store);
            module.load_from(&mut store).map_err(|e| mismatch_or_read(e.to_string()))?
        }
        CheckpointKind::Safetensors => {
            let mut store =
                SafetensorsStore::from_file(path).with_from_adapter(PyTorchToBurnAdapter).allow_partial(false);
            official_names!(store);
            module.load_from(&mut store).map_err(|e| mismatch_or_read(e.to_string()))?
        }
        CheckpointKind::Burnpack => {
            let mut store = burn::store::BurnpackStore::from_file(path);
            module.load_from(&mut store).map_err(|e| read_err(e.to_string()))?
        }
    };
    // with a prefix, everything outside it is someone else's business
    let outside: Vec<String> = match prefix {
        Some(_) => r.unused.iter().filter(|k| k.contains('.')).cloned().collect(),
        None => vec![],
    };
    let allowed: Vec<&str> = outside.iter().map(|s| s.as_str()).chain([ALPHA_KEY]).collect();
    report(path, config, &r, &allowed)
}

fn regex_escape(s: &str) -> String {
    s.chars().flat_map(|c| if "\\.+*?()|[]{}^$".contains(c) { vec!['\\', c] } else { vec![c] }).collect()
}
