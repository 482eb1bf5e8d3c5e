//! sgnet: point cloud registration with GeoTransformer (GEO mode) and SGNet (SGN mode).
//!
//! The pipeline is written once, here: [`register`] takes two clouds and a model and returns the
//! src → ref transform with its correspondences. The binary (`main.rs`) only parses arguments and
//! writes output.

pub mod device;
pub mod pipeline;

pub use pipeline::{prepare_cloud, register, PipelineError, Registration, Timings};

/// The default weights when `--weights` is not given: `$SGNET_WEIGHTS` (configuration
/// `$SGNET_WEIGHTS_CONFIG`, default sgnet-small), else the bundled
/// `assets/weights/sgnet-small.safetensors` of this checkout. None when neither exists.
pub fn bundled_weights() -> Option<(std::path::PathBuf, String)> {
    if let Some(p) = std::env::var_os("SGNET_WEIGHTS").map(std::path::PathBuf::from).filter(|p| p.exists()) {
        let cfg = std::env::var("SGNET_WEIGHTS_CONFIG").unwrap_or_else(|_| "sgnet-small".into());
        return Some((p, cfg));
    }
    let repo = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../../assets/weights/sgnet-small.safetensors");
    repo.exists().then(|| (repo, "sgnet-small".to_string()))
}
