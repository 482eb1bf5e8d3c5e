//! Fuzz target: the torch parser must return Ok or a typed error on any input, never panic.
#![no_main]
use libfuzzer_sys::fuzz_target;

fuzz_target!(|data: &[u8]| {
    if let Ok(a) = sgnet_io::torch::parse_torch_array(data) { let _ = a.to_points(); }
});
