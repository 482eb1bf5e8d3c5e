//! Training (SPEC §8, §13).
//!
//! - [`datasets`] — 3DMatch/3DLoMatch and KITTI in their official layouts.
//! - [`losses`] — overlap-aware circle loss on superpoints and the point-matching loss.
//! - [`replicas`] — data parallelism: N replicas per optimizer step, gradients averaged.
//! - [`synth`] — synthetic indoor/outdoor scenes, virtual depth camera and LiDAR, pairs with exact GT.
//! - [`trainer`] — pairs-folder data, augmentation, Adam, the loop with checkpoints and resume.

pub mod datasets;
pub mod losses;
pub mod replicas;
pub mod synth;
pub mod trainer;
