//! Registration back end without learned parameters.
//!
//! - [`icp`] — point-to-plane ICP, the optional refinement after LGR (`--refine icp`).
//!
//! LGR (SPEC §7) joins this crate with the network (it consumes the model's correspondences).

pub mod icp;

pub use icp::{estimate_normals, icp_point_to_plane, IcpConfig, IcpError, IcpResult};
