//! Shared by the fuzz targets: the engine readers' small limits, and the seed writer each target runs
//! when `scripts/fuzz.sh` asks for its corpus (`MARUS_FUZZ_WRITE_SEEDS=DIR`).

#![allow(dead_code)] // Each target uses its own part of this module.

use std::path::Path;

use marus_engine::io::ReadLimits;

/// 16 MiB of decoded data, 1 MiB of header, 100k frames.
pub fn limits() -> ReadLimits {
    ReadLimits {
        max_bytes: 16 << 20,
        max_header_bytes: 1 << 20,
        max_frames: 100_000,
        max_config_bytes: 1 << 20,
        max_xml_depth: 64,
    }
}

/// With `MARUS_FUZZ_WRITE_SEEDS=DIR` set, writes `seeds()` there (`name` -> bytes) and exits: the
/// seeds come from the library's own writers, so they stay valid as the formats evolve. Runs in the
/// target's init, before libFuzzer reads any corpus.
pub fn write_seeds_if_asked(seeds: impl FnOnce() -> Vec<(String, Vec<u8>)>) {
    let Some(dir) = std::env::var_os("MARUS_FUZZ_WRITE_SEEDS") else {
        return;
    };
    let dir = Path::new(&dir);
    let written = std::fs::create_dir_all(dir).and_then(|()| {
        let seeds = seeds();
        for (name, bytes) in &seeds {
            std::fs::write(dir.join(name), bytes)?;
        }
        Ok(seeds.len())
    });
    match written {
        Ok(count) => {
            eprintln!("wrote {count} seeds to {}", dir.display());
            std::process::exit(0);
        }
        Err(e) => {
            eprintln!("cannot write the seeds to {}: {e}", dir.display());
            std::process::exit(2);
        }
    }
}

/// The input as text, as the CLI reads its files (`read_to_string` refuses what is not UTF-8).
pub fn text(data: &[u8]) -> Option<&str> {
    std::str::from_utf8(data).ok()
}
