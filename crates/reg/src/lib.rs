//! Registration back end without learned parameters.
//!
//! - [`lgr`] — local-to-global registration from patch-pair assignments (SPEC §7).
//! - [`icp`] — point-to-plane ICP, the optional refinement after LGR (`--refine icp`).

pub mod icp;
pub mod lgr;

pub use lgr::{local_to_global_registration, LgrConfig, LgrOutput, PatchPairs};

pub use icp::{estimate_normals, icp_point_to_plane, IcpConfig, IcpError, IcpResult};
