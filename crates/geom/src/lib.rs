//! Geometric preprocessing (SPEC §2, §7, §12.3): everything between the files and the network that
//! has no learned parameters.
//!
//! - [`grid`] — voxel-grid subsampling, reference order or sorted (SPEC §2.2).
//! - [`neighbors`] — strict, sorted radius neighbours and a kd-tree wrapper (SPEC §2.3).
//! - [`pyramid`] — the stacked multi-level batch and neighbour-limit calibration (SPEC §2.1, §2.4).
//! - [`iss`] — ISS keypoint saliency (SPEC §12.3).
//! - [`features`] — rotation-invariant per-point shape features (optional backbone inputs).
//! - [`normals`] — PCA normals over a hybrid radius / max-k neighbourhood, with a sign rule.
//! - [`fpfh`] — Fast Point Feature Histograms (Rusu et al. 2009), 33 bins as Open3D.
//! - [`procrustes`] — weighted Kabsch with the reflection fix (SPEC §7).
//! - [`rigid`] — rigid transforms on f32 point arrays.
//! - [`stats`] — point spacing and bounds for reports and auto-scaling.
//! - [`visibility`] — the free space a scan's sensor saw through (a range image about its origin).

mod cells;
mod primes;

pub mod features;
pub mod fpfh;
pub mod grid;
pub mod iss;
pub mod neighbors;
pub mod normals;
pub mod procrustes;
pub mod pyramid;
pub mod rigid;
pub mod stats;
pub mod visibility;

pub use features::{fpfh_inputs, local_shape_features, SHAPE_FEATURES};
pub use fpfh::{compute_fpfh, Fpfh, FPFH_DIM};
pub use grid::{grid_subsample, grid_subsample_stacked, VoxelOrder};
pub use neighbors::{radius_search, squared_distance, CloudIndex, NeighborMatrix, RadiusIndex};
pub use normals::{estimate_normals, has_normal, HybridSearch, Orientation};
pub use procrustes::weighted_procrustes;
pub use pyramid::{build_pyramid, calibrate_neighbor_limits, Pyramid, PyramidConfig, PyramidError, StepTimes};
pub use rigid::{centroid, point_f64, Rigid};
