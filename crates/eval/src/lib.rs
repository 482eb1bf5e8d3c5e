//! Registration metrics and their aggregation (SPEC §9).
//!
//! - [`metrics`] — RRE, RTE, the information-matrix RMSE of the 3DMatch benchmark, inlier ratio,
//!   feature-match recall, registration recall, the KITTI success rule, overlap at a radius.
//! - [`confidence`] — AUROC of a confidence score against success, Youden's threshold.

pub mod confidence;
pub mod metrics;

pub use confidence::{auroc, youden_threshold};
pub use metrics::*;
