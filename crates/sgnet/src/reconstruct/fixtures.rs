//! Hand-built edges and reconstructions for the tests of the solve logic (issues 20 and 32):
//! identity poses, confidence 0.5, anchor 0.

use super::{EdgeOrigin, EdgeStatus, Reconstruction, ReconstructionEdge, ReconstructionTimings};
use crate::registrar::Method;
use sgnet_geom::Rigid;

pub(super) fn edge(target: usize, source: usize, status: EdgeStatus, bridge: bool) -> ReconstructionEdge {
    ReconstructionEdge {
        target,
        source,
        transform: Rigid::identity(),
        confidence: 0.5,
        method: Method::Fpfh,
        status,
        line_process: None,
        rms_displacement: None,
        bridge,
        origin: EdgeOrigin::Registered,
        time_s: 0.0,
        information: None,
    }
}

pub(super) fn record(
    poses: Vec<Option<Rigid>>,
    edges: Vec<ReconstructionEdge>,
    unlinked: Vec<usize>,
) -> Reconstruction {
    Reconstruction {
        poses,
        edges,
        unlinked,
        anchor: 0,
        max_correspondence_distance: 0.1,
        map_attempts: Vec::new(),
        timings: ReconstructionTimings::default(),
    }
}
