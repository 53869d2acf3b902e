//! MetaImage input, read as a PLUS sequence and as a volume; any result is fine, a panic is not.
#![no_main]

use std::path::Path;

use libfuzzer_sys::fuzz_target;
use marus_engine::io::{frames_from_sequence, parse_metaimage_volume_from_bytes, parse_sequence_from_bytes};

mod common;

fuzz_target!(|data: &[u8]| {
    let limits = common::limits();
    if let Ok(seq) = parse_sequence_from_bytes(data, Path::new("fuzz.mha"), &limits) {
        // Whatever was read must go through the transform repository without panicking.
        let _ = frames_from_sequence(&seq, None, "ImageToReference");
        let _ = frames_from_sequence(&seq, None, "ProbeToTracker");
    }
    let _ = parse_metaimage_volume_from_bytes(data, Path::new("fuzz.mha"), &limits);
});
