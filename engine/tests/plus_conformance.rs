//! PLUS conformance: the regression cases of PLUS's volume reconstructor (configs, input sequence and
//! PLUS's own output volumes in the repository's `data/plus/`) reproduced by `marus-engine` on both backends.
//!
//! Acceptance (IGSIO's regression tolerance): same dims, origin and spacing as PLUS's volume, and at
//! least 99% of voxels within +-2 grey levels. The measured fractions are printed.
//!
//! What each case exercises:
//! - `SpinePhantom_NN_MEAN` -> `NNMEAN`: nearest-neighbour splat, MEAN with PLUS's per-step integer
//!   truncation (order dependent: reproduced by the per-voxel leader gather), full-image clip rectangle,
//!   STICK hole filling (`StickLengthLimit` 9, 1 stick) reading the accumulation buffer.
//! - `SpinePhantom_LN_MAXI` -> `LNMAXI`: trilinear splat in PLUS's fixed point (weights >= 1/8 only),
//!   MAXIMUM, no hole filling.
//! - `SonixRP_TRUS_D70mm_NN_LATE` -> `NNLATE`: clip rectangle (192,16)+(420,580) that shrinks the
//!   automatic extent, fan mask (angles -45/45, apex (380,20), radii 120..360, with PLUS's 1-pixel edge
//!   margins and the skipped middle segment inside the start radius), LATEST.
//!
//! Every case also checks the automatic extent rule (clipped corners, origin = min, extent rounded).

#![allow(clippy::unwrap_used)]

mod support;

use std::path::PathBuf;

use marus_engine::compound::{BackendChoice, CompoundConfig, CompounderOptions, compound, plus_geometry};
use marus_engine::io::{ReadLimits, frames_from_sequence, read_plus_config, read_sequence, read_volume};
use support::gpu_available;

fn shared(rel: &str) -> PathBuf {
    marus_testdata::plus_file(rel)
}

/// Compounds one PLUS case and compares it with PLUS's reference volume (at least 99 % of voxels within
/// +-2 grey levels); returns how many voxels differ at all.
fn check(config_file: &str, reference: &str, backend: BackendChoice) -> usize {
    let plus = read_plus_config(&shared(&format!("config/{config_file}"))).unwrap();
    let sequence = read_sequence(&shared("SpinePhantomFreehand.igs.mha"), &ReadLimits::default()).unwrap();
    let frames = frames_from_sequence(&sequence, Some(&plus), "ImageToReference").unwrap();
    let reconstruction = plus.reconstruction.as_ref().unwrap();
    let config = CompoundConfig::from_plus(reconstruction).unwrap();
    let spec = plus_geometry(reconstruction, false).unwrap();
    let options = CompounderOptions {
        backend,
        ..CompounderOptions::default()
    };
    let result = compound(&frames, &spec, &config, &options, |_, _| {}).unwrap();
    let expected = read_volume(&shared(&format!("reference/{reference}")), &ReadLimits::default()).unwrap();

    let (got, want) = (&result.volume.geometry, &expected.geometry);
    assert_eq!(got.dims, want.dims, "{reference}: dims");
    assert!(
        (got.spacing_mm - want.spacing_mm).amax() < 1e-9,
        "{reference}: spacing {:?} vs {:?}",
        got.spacing_mm,
        want.spacing_mm
    );
    // PLUS writes the origin with 6 significant digits.
    assert!(
        (got.origin_mm - want.origin_mm).amax() < 1e-3,
        "{reference}: origin {:?} vs {:?}",
        got.origin_mm,
        want.origin_mm
    );

    let n = expected.voxels.len();
    let within = result
        .volume
        .voxels
        .iter()
        .zip(&expected.voxels)
        .filter(|(a, b)| a.abs_diff(**b) <= 2)
        .count();
    let exact = result
        .volume
        .voxels
        .iter()
        .zip(&expected.voxels)
        .filter(|(a, b)| a == b)
        .count();
    let fraction = within as f64 / n as f64;
    println!(
        "{reference} on {}: {:.4}% of {n} voxels within +-2 grey levels, {:.4}% identical",
        result.backend,
        100.0 * fraction,
        100.0 * exact as f64 / n as f64
    );
    assert!(
        fraction >= 0.99,
        "{reference}: only {:.3}% of voxels within +-2",
        100.0 * fraction
    );
    n - exact
}

const CASES: [(&str, &str); 3] = [
    (
        "PlusDeviceSet_VolumeReconstructionOnly_SpinePhantom_NN_MEAN.xml",
        "VolumeReconstructorTestNNMEANvolumeRef.mha",
    ),
    (
        "PlusDeviceSet_VolumeReconstructionOnly_SpinePhantom_LN_MAXI.xml",
        "VolumeReconstructorTestLNMAXIvolumeRef.mha",
    ),
    (
        "PlusDeviceSet_VolumeReconstructionOnly_SonixRP_TRUS_D70mm_NN_LATE.xml",
        "VolumeReconstructorTestNNLATEvolumeRef.mha",
    ),
];

#[test]
fn plus_regression_cases_on_the_cpu_backend() {
    // PLUS made the references single-threaded; the CPU backend reproduces them byte for byte
    // (paste order and PLUS's f64 hole filling).
    for (config, reference) in CASES {
        let differing = check(config, reference, BackendChoice::Cpu);
        assert_eq!(differing, 0, "{reference}: voxels differing from PLUS's volume");
    }
}

#[test]
fn plus_regression_cases_on_the_gpu_backend() {
    if !gpu_available("plus_regression_cases_on_the_gpu_backend") {
        return;
    }
    for (config, reference) in CASES {
        check(config, reference, BackendChoice::Gpu);
    }
}
