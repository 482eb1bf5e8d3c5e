//! Registration metrics and their aggregation (SPEC §9).
//!
//! - [`metrics`] — RRE, RTE, the information-matrix RMSE of the 3DMatch benchmark, inlier ratio,
//!   feature-match recall, registration recall, the KITTI success rule, overlap at a radius.

pub mod metrics;

pub use metrics::*;
