//! Which weights, with which configuration (SPEC §10): the bundled model by default, the
//! configuration a checkpoint carries as metadata when none is named, an explicit one otherwise.

use crate::{Error, Result};
use burn::prelude::Device;
use sgnet_model::config::ModelConfig;
use sgnet_model::geotr::GeoTransformer;
use sgnet_model::weights::{checkpoint_config, identify};
use std::path::{Path, PathBuf};

/// The project's `assets` folder (bundled weights, demo pair): `$SGNET_ASSETS`, else that of the
/// source tree this was built from, else `./assets` (a binary copied to another machine and run
/// from a checkout's root). None when none exists.
pub fn assets_dir() -> Option<PathBuf> {
    let env = std::env::var_os("SGNET_ASSETS").map(PathBuf::from);
    let repo = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../assets");
    [env, Some(repo), Some(PathBuf::from("assets"))]
        .into_iter()
        .flatten()
        .find(|p| p.is_dir())
        .map(|p| p.canonicalize().unwrap_or(p))
}

/// The weights used when none are given: `$SGNET_WEIGHTS` when it names a file, else the bundled
/// `weights/sgnet-small.safetensors` of [`assets_dir`]. None when neither exists.
pub fn bundled_weights() -> Option<PathBuf> {
    if let Some(p) = std::env::var_os("SGNET_WEIGHTS").map(PathBuf::from).filter(|p| p.is_file()) {
        return Some(p);
    }
    assets_dir().map(|a| a.join("weights/sgnet-small.safetensors")).filter(|p| p.is_file())
}

/// A model ready to run: the network, its configuration and where its weights came from.
#[derive(Debug, Clone)]
pub struct LoadedModel {
    pub model: GeoTransformer,
    pub config: ModelConfig,
    pub weights: PathBuf,
}

/// The configuration for `weights`: `config` when given (a built-in name or a TOML file), else the
/// checkpoint's metadata, else the built-in configuration its parameters fit (official releases).
pub fn resolve_config(weights: &Path, config: Option<&str>) -> Result<ModelConfig> {
    if let Some(c) = config {
        return Ok(ModelConfig::load(c)?);
    }
    if let Some(cfg) = checkpoint_config(weights)? {
        return Ok(cfg);
    }
    match identify(weights)? {
        Some(name) => Ok(ModelConfig::load(&name)?),
        None => Err(Error::InvalidInput(format!(
            "{}: the checkpoint carries no configuration and fits none of the built-in ones; name the TOML it was \
             trained with (--config FILE.toml)",
            weights.display()
        ))),
    }
}

/// Loads `weights` (default: [`bundled_weights`]) strictly with the configuration from
/// [`resolve_config`].
pub fn load_model(weights: Option<&Path>, config: Option<&str>, device: &Device) -> Result<LoadedModel> {
    let weights = match weights {
        Some(w) => w.to_path_buf(),
        None => bundled_weights().ok_or_else(|| {
            Error::NotAvailable(
                "no bundled weights in this installation (assets/weights, $SGNET_WEIGHTS): pass the weights \
                 (--weights: a GeoTransformer .pth.tar, .safetensors or .bpk)"
                    .into(),
            )
        })?,
    };
    if !weights.is_file() {
        return Err(Error::Io(sgnet_io::Error::Read {
            path: weights.clone(),
            source: std::io::Error::new(std::io::ErrorKind::NotFound, "no such checkpoint file"),
        }));
    }
    let config = resolve_config(&weights, config)?;
    let model = GeoTransformer::load(&config, &weights, device)?;
    Ok(LoadedModel { model, config, weights })
}
