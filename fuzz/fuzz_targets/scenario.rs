//! Scenario TOML (`marus sweep --scenario`): `Scenario::from_toml_str` (parse + `validate`), then what
//! the twin derives from a valid scenario. Properties: nothing panics; a valid scenario written back
//! with `to_toml_string` parses and validates again, to the same text.
#![no_main]

use libfuzzer_sys::fuzz_target;
use marus_drivers::sim::Scenario;

mod common;

fn seeds() -> Vec<(String, Vec<u8>)> {
    vec![(
        "builtin_demo.toml".into(),
        Scenario::builtin_demo().to_toml_string().into_bytes(),
    )]
}

fuzz_target!(init: common::write_seeds_if_asked(seeds), |data: &[u8]| {
    let Some(text) = common::text(data) else { return };
    let Ok(scenario) = Scenario::from_toml_str(text) else { return };
    let _ = scenario.phantom_shape();
    let _ = scenario.base_from_camera();
    let _ = scenario.intrinsics();
    let _ = scenario.line_points_xy();
    let _ = scenario.marker_centres_object();
    let _ = scenario.poses_after_motions();
    let written = scenario.to_toml_string();
    let again = Scenario::from_toml_str(&written)
        .unwrap_or_else(|e| panic!("a valid scenario, written back, is refused: {e}\n{written}"));
    assert_eq!(again.to_toml_string(), written);
});
