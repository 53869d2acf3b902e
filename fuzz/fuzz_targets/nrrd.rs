//! NRRD input read as a volume; any result is fine, a panic is not.
#![no_main]

use std::path::Path;

use libfuzzer_sys::fuzz_target;
use marus_engine::io::parse_nrrd_volume_from_bytes;

mod common;

fuzz_target!(|data: &[u8]| {
    let _ = parse_nrrd_volume_from_bytes(data, Path::new("fuzz.nrrd"), &common::limits());
});
