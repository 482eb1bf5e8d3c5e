//! Training (SPEC §8, §13).
//!
//! - [`data`] — training pairs and their sources, GeoTransformer's augmentation, per-step randomness.
//! - [`datasets`] — 3DMatch/3DLoMatch and KITTI in their official layouts.
//! - [`health`] — per parameter group: loss gradient against the weight decay's pull, ‖w‖/‖w₀‖.
//! - [`losses`] — overlap-aware circle loss on superpoints and the point-matching loss.
//! - [`replicas`] — data parallelism: N replicas per optimizer step, gradients averaged.
//! - [`run`] — a run's folder: atomic checkpoints, validation and the best weights, state, resume.
//! - [`self_pairs`] — self-pairs: two crops of one real scan, one moved, a new pair every step.
//! - [`synth`] — synthetic indoor/outdoor scenes, virtual depth camera and LiDAR, pairs with exact GT.
//! - [`trainer`] — collation, losses per pair, Adam, the loop with checkpoints, validation and resume.

pub mod data;
pub mod datasets;
pub mod health;
pub mod losses;
pub mod replicas;
pub mod run;
pub mod self_pairs;
pub mod synth;
pub mod trainer;
