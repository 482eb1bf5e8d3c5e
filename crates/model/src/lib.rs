//! The networks (SPEC §3–§7): GeoTransformer-exact GEO mode in burn.
//!
//! - [`config`] — TOML configurations (3dmatch, kitti, small).
//! - [`kpconv`], [`backbone`] — rigid KPConv and the KPConv-FPN (SPEC §3, §4).
//! - [`inputs`] — per-point inputs: ones, shape features, FPFH.
//! - [`nn`] — GroupNorm over a stacked batch, unary blocks, tensor helpers.
//! - [`weights`] — official checkpoints (`.pth.tar`, safetensors) and our own format (SPEC §10).

pub mod backbone;
pub mod config;
pub mod geotr;
pub mod hotr;
pub mod inputs;
pub mod kpconv;
pub mod matching;
pub mod nn;
pub mod sgn;
pub mod sinkhorn;
pub mod transformer;
pub mod weights;
