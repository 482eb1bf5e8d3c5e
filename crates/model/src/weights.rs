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
    #[error("{}: the checkpoint does not fit the configuration {config}: {details}; {}", path.display(), for_which(.checkpoint_for))]
    Mismatch {
        path: PathBuf,
        config: String,
        /// The first few misfits and their count (one line).
        details: String,
        /// The configuration the checkpoint is for: its metadata, or the built-in one its keys fit.
        checkpoint_for: Option<String>,
    },
    #[error("{}: unknown checkpoint type; expected .pth/.pth.tar/.pt, .safetensors or .bpk", path.display())]
    UnknownType { path: PathBuf },
}

fn for_which(c: &Option<String>) -> String {
    match c {
        Some(name) => format!("the checkpoint is for {name}: use --config {name}, or leave the configuration out"),
        None => "it fits no built-in configuration: pass --config with the TOML it was trained with".into(),
    }
}

/// How many misfits a mismatch names before it only counts the rest.
const MISFITS_SHOWN: usize = 4;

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
    let official = |k: &str| k.replace(".kpconv.", ".KPConv.");
    let mut misfits: Vec<String> = r
        .errors
        .iter()
        .map(|e| match e {
            burn::store::ApplyError::ShapeMismatch { path, expected, found } => {
                format!("{} is {:?}, expected {:?}", official(path), found.as_slice(), expected.as_slice())
            }
            e => official(&e.to_string()),
        })
        .collect();
    misfits.extend(r.missing.iter().map(|(k, _)| format!("{} missing", official(k))));
    misfits.extend(
        r.unused
            .iter()
            .filter(|k| !allow_unused_prefixes.iter().any(|p| k.starts_with(p)))
            .map(|k| format!("{} unexpected", official(k))),
    );
    if misfits.is_empty() {
        return Ok(());
    }
    let shown = misfits.iter().take(MISFITS_SHOWN).cloned().collect::<Vec<_>>().join(", ");
    let more = misfits.len().saturating_sub(MISFITS_SHOWN);
    let details = format!(
        "{} parameter{} differ ({shown}{})",
        misfits.len(),
        if misfits.len() == 1 { "" } else { "s" },
        if more > 0 { format!(", and {more} more") } else { String::new() }
    );
    Err(WeightsError::Mismatch {
        path: path.to_path_buf(),
        config: config.into(),
        details,
        checkpoint_for: identify(path).ok().flatten(),
    })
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
            // partial and unvalidated: the misfits come back as a structured result for `report`
            let mut store = PytorchStore::from_file(path).allow_partial(true).validate(false);
            if nested {
                store = store.with_top_level_key("model");
            }
            official_names!(store);
            module.load_from(&mut store).map_err(|e| read_err(e.to_string()))?
        }
        CheckpointKind::Safetensors => {
            let mut store = SafetensorsStore::from_file(path)
                .with_from_adapter(PyTorchToBurnAdapter)
                .allow_partial(true)
                .validate(false);
            official_names!(store);
            module.load_from(&mut store).map_err(|e| read_err(e.to_string()))?
        }
        CheckpointKind::Burnpack => {
            let mut store = burn::store::BurnpackStore::from_file(path).allow_partial(true).validate(false);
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

/// The configuration a checkpoint carries as metadata (key `config`, TOML: the safetensors and
/// burnpack files this project writes); None for a file without it, such as the official releases.
pub fn checkpoint_config(path: &Path) -> Result<Option<crate::config::ModelConfig>, WeightsError> {
    let read_err = |msg: String| WeightsError::Read { path: path.to_path_buf(), msg };
    let text = match checkpoint_kind(path) {
        Some(CheckpointKind::Safetensors) => {
            let header = safetensors_header(path)?;
            header.get("__metadata__").and_then(|m| m.get("config")).and_then(|c| c.as_str()).map(str::to_string)
        }
        Some(CheckpointKind::Burnpack) => {
            let r = burn::store::burn_pack::Reader::from_file(path).map_err(|e| read_err(e.to_string()))?;
            r.metadata().get("config").cloned()
        }
        Some(CheckpointKind::Pytorch) => None,
        None => return Err(WeightsError::UnknownType { path: path.to_path_buf() }),
    };
    match text {
        Some(t) => crate::config::ModelConfig::from_toml(&t, &format!("{} (metadata)", path.display()))
            .map(Some)
            .map_err(|e| read_err(format!("its configuration metadata is invalid: {e}"))),
        None => Ok(None),
    }
}

/// The JSON header of a safetensors file (8-byte length, then the header).
fn safetensors_header(path: &Path) -> Result<serde_json::Value, WeightsError> {
    use std::io::Read;
    let read_err = |msg: String| WeightsError::Read { path: path.to_path_buf(), msg };
    let mut f = std::fs::File::open(path).map_err(|e| read_err(e.to_string()))?;
    let mut len = [0u8; 8];
    f.read_exact(&mut len).map_err(|_| read_err("shorter than a safetensors header".into()))?;
    let n = u64::from_le_bytes(len);
    let size = f.metadata().map(|m| m.len()).unwrap_or(0);
    if n > size.saturating_sub(8) || n > 100 << 20 {
        return Err(read_err(format!(
            "safetensors header of {n} bytes in a file of {size}: truncated or not safetensors"
        )));
    }
    let mut buf = vec![0u8; n as usize];
    f.read_exact(&mut buf).map_err(|e| read_err(e.to_string()))?;
    serde_json::from_slice(&buf).map_err(|e| read_err(format!("safetensors header is not JSON: {e}")))
}

/// Official key → element count of every tensor in a checkpoint (α excluded).
fn checkpoint_sizes(path: &Path) -> Result<std::collections::BTreeMap<String, usize>, WeightsError> {
    let read_err = |msg: String| WeightsError::Read { path: path.to_path_buf(), msg };
    let mut out = std::collections::BTreeMap::new();
    match checkpoint_kind(path) {
        Some(CheckpointKind::Safetensors) => {
            let header = safetensors_header(path)?;
            for (k, v) in header.as_object().into_iter().flatten() {
                if let Some(shape) = v.get("shape").and_then(|s| s.as_array()) {
                    out.insert(k.clone(), shape.iter().filter_map(|d| d.as_u64()).product::<u64>() as usize);
                }
            }
        }
        Some(CheckpointKind::Pytorch) => {
            use burn::store::pytorch_reader::PytorchReader;
            let r = PytorchReader::with_top_level_key(path, "model")
                .or_else(|_| PytorchReader::new(path))
                .map_err(|e| read_err(e.to_string()))?;
            for (k, t) in r.tensors() {
                out.insert(k.clone(), t.shape().iter().product());
            }
        }
        Some(CheckpointKind::Burnpack) => {
            let r = burn::store::burn_pack::Reader::from_file(path).map_err(|e| read_err(e.to_string()))?;
            for t in r.into_tensors().map_err(|e| read_err(e.to_string()))? {
                out.insert(official_key(&t.name), t.shape.num_elements());
            }
        }
        None => return Err(WeightsError::UnknownType { path: path.to_path_buf() }),
    }
    out.remove(ALPHA_KEY);
    Ok(out)
}

/// A module path in the official spelling: `KPConv`, and PyTorch's `weight`/`bias` for burn's
/// LayerNorm `gamma`/`beta` (what `PyTorchToBurnAdapter` maps on loading).
fn official_key(path: &str) -> String {
    let k = path.replace(".kpconv.", ".KPConv.");
    if let Some(stem) = k.strip_suffix(".gamma") {
        format!("{stem}.weight")
    } else if let Some(stem) = k.strip_suffix(".beta") {
        format!("{stem}.bias")
    } else {
        k
    }
}

/// Official key → element count of the parameters of a model built with `cfg` (α excluded).
fn model_sizes(cfg: &crate::config::ModelConfig) -> std::collections::BTreeMap<String, usize> {
    let m = crate::geotr::GeoTransformer::new(cfg, &burn::prelude::Device::flex());
    m.collect(None, None, false)
        .into_iter()
        .map(|t| (official_key(&t.name), t.shape.num_elements()))
        .filter(|(k, _)| !k.ends_with(ALPHA_KEY))
        .collect()
}

/// The configuration a checkpoint is for: the name in its metadata, else the built-in
/// configuration whose parameters (names and sizes) it holds exactly; None when neither.
pub fn identify(path: &Path) -> Result<Option<String>, WeightsError> {
    if let Some(cfg) = checkpoint_config(path)? {
        return Ok(Some(cfg.name));
    }
    let sizes = checkpoint_sizes(path)?;
    for name in crate::config::ModelConfig::builtin_names() {
        let cfg = crate::config::ModelConfig::load(name)
            .map_err(|e| WeightsError::Read { path: path.to_path_buf(), msg: e.to_string() })?;
        if model_sizes(&cfg) == sizes {
            return Ok(Some(name.to_string()));
        }
    }
    Ok(None)
}
