//! `marus register`'s MARKERS.json: `inputs::RegisterInput::from_json_str` (parse + checks), then what
//! the command computes: `register_markers` and the RESULT.json it writes. An odd first byte also tries
//! `--method paper`. Property: nothing panics (NaN, infinities, empty or mismatched lists, huge numbers).
#![no_main]

use libfuzzer_sys::fuzz_target;
use marus::inputs::RegisterInput;
use marus_pipeline::registration::{RegistrationFile, register_markers};
use nalgebra::{Point3, Rotation3, Translation3};

mod common;

fn seeds() -> Vec<(String, Vec<u8>)> {
    let markers = [
        [0.0, 0.0, 800.0],
        [60.0, 5.0, 810.0],
        [10.0, 70.0, 790.0],
        [70.0, 60.0, 805.0],
        [35.0, 30.0, 830.0],
    ];
    let motion = Translation3::new(3.0, -2.0, 1.0) * Rotation3::from_euler_angles(0.02, -0.01, 0.05);
    let after: Vec<[f64; 3]> = markers
        .iter()
        .map(|m| {
            let p = motion * Point3::from(*m);
            [p.x, p.y, p.z]
        })
        .collect();
    let json = |extra: &str| {
        format!(
            "{{\"before_mm\": {}, \"after_mm\": {}{extra}}}",
            serde_json::to_string(&markers).unwrap_or_default(),
            serde_json::to_string(&after).unwrap_or_default()
        )
        .into_bytes()
    };
    vec![
        ("markers.json".into(), json("")),
        (
            "markers-all.json".into(),
            json(
                ", \"path_mm\": [[0,0,800],[20,10,805],[40,20,810]], \"marker_sd_mm\": [0.7, 1.5], \"frames_averaged\": 30, \"method\": \"paper\"",
            ),
        ),
    ]
}

fuzz_target!(init: common::write_seeds_if_asked(seeds), |data: &[u8]| {
    let Some(text) = common::text(data) else { return };
    let method = (data.first().is_some_and(|b| b % 2 == 1)).then_some("paper");
    let Ok(input) = RegisterInput::from_json_str(text, "MARKERS.json", method) else { return };
    let Ok(registration) = register_markers(&input.before_mm, &input.after_mm, input.path_mm.as_deref(), &input.params)
    else {
        return;
    };
    let over_path = input.path_mm.as_ref().is_some_and(|p| !p.is_empty());
    let _ = serde_json::to_string_pretty(&RegistrationFile::from_registration(&registration, over_path));
});
