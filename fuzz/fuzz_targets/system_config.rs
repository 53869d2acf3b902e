//! SYSTEM.toml (`marus sweep --config`): `SystemConfig::from_toml_str` (parse + `validate`) and the
//! settings derived from it. The calibration files it may name (`base_from_camera_file`, a scenario)
//! are read only when the devices are opened (`SystemConfig::calibration`, `open_devices`), which this
//! target does not call: it reads no file. Properties: nothing panics; a valid config written back with
//! `to_toml_string` parses and validates again, to the same text.
#![no_main]

use std::path::Path;

use libfuzzer_sys::fuzz_target;
use marus::session::system::SystemConfig;

mod common;

fuzz_target!(init: common::write_seeds_if_asked(Vec::new), |data: &[u8]| {
    let Some(text) = common::text(data) else { return };
    let path = Path::new("SYSTEM.toml");
    let Ok(config) = SystemConfig::from_toml_str(text, path) else { return };
    let _ = config.controller_config();
    let _ = config.run_options();
    let _ = config.any_real();
    let written = config.to_toml_string();
    let again = SystemConfig::from_toml_str(&written, path)
        .unwrap_or_else(|e| panic!("a valid SYSTEM.toml, written back, is refused: {e}\n{written}"));
    assert_eq!(again.to_toml_string(), written);
});
