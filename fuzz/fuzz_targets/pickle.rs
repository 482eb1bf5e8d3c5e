//! Fuzz target: the pickle parser must return Ok or a typed error on any input, never panic.
#![no_main]
use libfuzzer_sys::fuzz_target;

fuzz_target!(|data: &[u8]| {
    if let Ok((v, _)) = sgnet_io::pickle::parse_pickle(data) { let _ = v.to_ndarray(); let _ = sgnet_io::metadata::parse_3dmatch_pkl(data); let _ = sgnet_io::metadata::parse_kitti_pkl(data); }
});
