//! Fuzz target: the xyz parser must return Ok or a typed error on any input, never panic.
#![no_main]
use libfuzzer_sys::fuzz_target;

fuzz_target!(|data: &[u8]| {
    let _ = sgnet_io::xyz::parse_xyz(data);
});
