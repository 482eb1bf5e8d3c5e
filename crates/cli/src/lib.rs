//! sgnet: point cloud registration with GeoTransformer (GEO mode) and SGNet (SGN mode).
//!
//! The pipeline is written once, here: [`register`] takes two clouds and a model and returns the
//! src → ref transform with its correspondences. The binary (`main.rs`) only parses arguments and
//! writes output.

pub mod device;
pub mod pipeline;

pub use pipeline::{prepare_cloud, register, PipelineError, Registration, Timings};
