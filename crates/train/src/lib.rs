//! Training (SPEC §8, §13).
//!
//! - [`losses`] — overlap-aware circle loss on superpoints and the point-matching loss.

pub mod losses;
