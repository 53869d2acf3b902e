//! STUDY.toml (`marus study`): `StudyFile::from_toml_str` (parse + the settings' checks) and the grid it
//! expands to. The jobs (globs, hashing the inputs) read files, which this target does not: it calls
//! only what works on the text. Properties: nothing panics; every setting of a valid study passes its
//! own check and has a name, and the grid holds the product of its lists' lengths.
#![no_main]

use std::path::Path;

use libfuzzer_sys::fuzz_target;
use marus_study::StudyFile;

mod common;

fuzz_target!(init: common::write_seeds_if_asked(Vec::new), |data: &[u8]| {
    let Some(text) = common::text(data) else { return };
    let Ok(study) = StudyFile::from_toml_str(text, Path::new("STUDY.toml")) else { return };
    let g = &study.settings;
    let expected: usize = [
        g.method.as_ref().map(Vec::len),
        g.compounding.as_ref().map(Vec::len),
        g.accumulation.as_ref().map(Vec::len),
        g.spacing_mm.as_ref().map(Vec::len),
        g.fill_holes.as_ref().map(Vec::len),
        g.backend.as_ref().map(Vec::len),
    ]
    .iter()
    .map(|n| n.unwrap_or(1))
    .product();
    if expected > 100_000 {
        return;
    }
    let settings = study.settings();
    assert_eq!(settings.len(), expected);
    for setting in settings.iter().chain(study.reference().iter()) {
        setting.validate().unwrap_or_else(|e| panic!("a setting of a valid study fails its check: {e}"));
        assert!(!setting.name().is_empty());
    }
});
