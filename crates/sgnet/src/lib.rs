//! sgnet: point cloud registration with GeoTransformer (GEO mode) and SGNet (SGN mode).
//!
//! The library behind the `sgnet` command and the Python package. [`Registrar`] is the facade:
//! it loads a checkpoint (the bundled weights by default; an official GeoTransformer `.pth.tar`,
//! a safetensors file with the official key names, or a burnpack `.bpk`), takes its
//! configuration from the checkpoint's metadata unless one is named, and registers two clouds
//! through the pipeline of SPEC §6.6: scale → input resolution → pyramid → network →
//! local-to-global registration → optional ICP.
//!
//! ```no_run
//! use sgnet::{read_cloud, Refine, Registrar};
//!
//! let reg = Registrar::builder().refine(Refine::Icp).build()?;
//! let res = reg.register(&read_cloud("src.ply")?, &read_cloud("tgt.ply")?)?;
//! if res.status.is_ok() {
//!     println!("{:?}", res.matrix());
//! }
//! # Ok::<(), sgnet::Error>(())
//! ```
//!
//! A registrar is built from a checkpoint; the clouds are plain `[f32; 3]` slices. Invalid input
//! is an [`Error`]; a pose the correspondences do not support comes back with
//! [`Status::Failed`] and the reason:
//!
//! ```
//! let reg = sgnet::Registrar::new();
//! # let Ok(reg) = reg else { return Ok(()) }; // a source tree without the bundled weights
//! let few = vec![[0.0f32, 0.0, 0.0]; 3];
//! assert!(matches!(reg.register(&few, &few), Err(sgnet::Error::InvalidInput(_))));
//! # Ok::<(), sgnet::Error>(())
//! ```
//!
//! [`evaluate`] scores pairs folders and the official benchmarks; [`pipeline`] holds the stages
//! for callers that bring their own preprocessing; [`page`] writes the interactive HTML views
//! (registration, evaluation report, map, clouds) that the command line and Python share.

mod classical;
pub mod device;
mod error;
pub mod evaluate;
mod options;
pub mod page;
pub mod pipeline;
pub mod pseudo;
pub mod reconstruct;
mod refine;
mod registrar;
mod result;
mod serial;
pub mod verify;
pub mod weights;

pub use error::{Error, Result};
pub use pipeline::{PipelineError, Timings};
pub use reconstruct::{reconstruct, ReconstructOptions, Reconstruction};
pub use registrar::{
    check_cloud, Candidate, Estimator, Method, Normals, Options, Refine, Refinement, Registrar, RegistrarBuilder,
    RegistrationResult, Scale, Search, SearchReport, Status, MIN_CONFIDENCE, MIN_POINTS,
};
pub use sgnet_geom::Rigid;
pub use sgnet_model::config::ModelConfig;
pub use verify::Verification;
pub use weights::{bundled_weights, load_model, resolve_config, LoadedModel};

/// Reads a point cloud file in any supported format (PLY, PCD, NPY, torch `.pth`, KITTI `.bin`,
/// XYZ/TXT/CSV); a point with NaN/inf coordinates is an error.
pub fn read_cloud(path: impl AsRef<std::path::Path>) -> Result<Vec<[f32; 3]>> {
    Ok(sgnet_io::read_point_cloud(path)?.points)
}

/// [`read_cloud`], skipping points with NaN/inf coordinates instead (organised depth images).
pub fn read_cloud_dropping_invalid(path: impl AsRef<std::path::Path>) -> Result<Vec<[f32; 3]>> {
    let opts = sgnet_io::ReadOptions { drop_non_finite: true, ..Default::default() };
    Ok(sgnet_io::read_point_cloud_with(path, opts)?.points)
}
