//! Limits shared by the fuzz targets: small enough that no input can make a target allocate much.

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
