//! Fuzz target: the transform parser must return Ok or a typed error on any input, never panic.
#![no_main]
use libfuzzer_sys::fuzz_target;

fuzz_target!(|data: &[u8]| {
    if let Ok(s) = std::str::from_utf8(data) { let _ = sgnet_io::parse_transform_text(s); }
});
