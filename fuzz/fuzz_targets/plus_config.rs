//! PLUS XML configuration input; any result is fine, a panic is not.
#![no_main]

use std::path::Path;

use libfuzzer_sys::fuzz_target;
use marus_engine::io::{parse_plus_config_from_bytes, repository_from_config};

mod common;

fuzz_target!(|data: &[u8]| {
    if let Ok(config) = parse_plus_config_from_bytes(data, Path::new("fuzz.xml"), &common::limits()) {
        let _ = repository_from_config(&config);
    }
});
