//! End-to-end tests of `marus compound`: the binary on PLUS's own regression case (the repository's
//! `SpinePhantom` sequence and config, compared with PLUS's output volume), flags overriding the config,
//! NRRD output, and bad input (clear errors naming the problem, no panic).

#![allow(clippy::unwrap_used)]

mod support;

use std::path::{Path, PathBuf};

use support::{marus, marus_command, printed, volume};

fn shared(rel: &str) -> PathBuf {
    marus_testdata::plus_file(rel)
}

fn path(p: &Path) -> &str {
    p.to_str().unwrap()
}

const SEQUENCE: &str = "SpinePhantomFreehand.igs.mha";
const NN_MEAN: &str = "config/PlusDeviceSet_VolumeReconstructionOnly_SpinePhantom_NN_MEAN.xml";

/// Same geometry as PLUS's `NNMEAN` volume and at least 99 % of the voxels within +-2 grey levels of it
/// (IGSIO's regression tolerance).
fn assert_matches_plus_nn_mean(output: &Path) {
    let got = volume(output);
    let want = volume(&shared(marus_testdata::NN_MEAN_REFERENCE));
    assert_eq!(got.geometry.dims, want.geometry.dims);
    assert!((got.geometry.origin_mm - want.geometry.origin_mm).amax() < 1e-3);
    assert!((got.geometry.spacing_mm - want.geometry.spacing_mm).amax() < 1e-9);
    let within = got
        .voxels
        .iter()
        .zip(&want.voxels)
        .filter(|(a, b)| a.abs_diff(**b) <= 2)
        .count();
    let fraction = within as f64 / want.voxels.len() as f64;
    assert!(
        fraction >= 0.99,
        "only {:.3}% of voxels within +-2 grey levels of PLUS's volume",
        100.0 * fraction
    );
}

/// The README's `marus compound` example, run as written from the repository's root (only the output
/// goes to a temporary folder): it finds the repository's own PLUS data and reproduces PLUS's volume.
#[test]
fn the_readme_compound_example_runs_as_written() {
    let root = Path::new(env!("CARGO_MANIFEST_DIR"));
    let readme = std::fs::read_to_string(root.join("README.md")).unwrap();
    let line = readme
        .lines()
        .find(|l| l.starts_with("cargo run --release -- compound "))
        .expect("the README shows a `cargo run --release -- compound` example");
    let mut args: Vec<String> = line
        .split_whitespace()
        .skip_while(|w| *w != "--")
        .skip(1)
        .map(str::to_string)
        .collect();
    assert!(args.iter().any(|a| a.starts_with("data/plus/")), "{line}");
    let dir = tempfile::tempdir().unwrap();
    let output = dir.path().join("spine.mha");
    let at = args.iter().position(|a| a == "--output").unwrap() + 1;
    args[at] = path(&output).to_string();
    let out = marus_command().args(&args).current_dir(root).output().unwrap();
    assert!(
        out.status.success(),
        "{line}: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    assert_matches_plus_nn_mean(&output);
}

#[test]
fn compound_reproduces_plus_on_its_regression_case() {
    let dir = tempfile::tempdir().unwrap();
    let output = dir.path().join("nnmean.mha");
    let out = marus(&[
        "compound",
        "--input",
        path(&shared(SEQUENCE)),
        "--config",
        path(&shared(NN_MEAN)),
        "--output",
        path(&output),
        "--backend",
        "cpu",
    ]);
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    assert_matches_plus_nn_mean(&output);
    // The CLI says which backend and adapter it used.
    let said = printed(&out);
    assert!(said.to_lowercase().contains("cpu"), "{said}");
}

#[test]
fn flags_override_the_config_and_nrrd_is_written() {
    let dir = tempfile::tempdir().unwrap();
    let pnn = dir.path().join("pnn.nrrd");
    let vnn = dir.path().join("vnn.nrrd");
    for (method, output) in [("pnn", &pnn), ("vnn", &vnn)] {
        let out = marus(&[
            "compound",
            "--input",
            path(&shared(SEQUENCE)),
            "--config",
            path(&shared(NN_MEAN)),
            "--output",
            path(output),
            "--spacing",
            "0.8",
            "--method",
            method,
            "--backend",
            "cpu",
        ]);
        assert!(
            out.status.success(),
            "{method}: {}",
            String::from_utf8_lossy(&out.stderr)
        );
    }
    let pnn = volume(&pnn);
    let vnn = volume(&vnn);
    // --spacing replaces the config's 0.5 mm on every axis.
    for volume in [&pnn, &vnn] {
        assert!((volume.geometry.spacing_mm.map(|s| (s - 0.8).abs())).amax() < 1e-9);
    }
    assert_eq!(pnn.geometry.dims, vnn.geometry.dims);
    // The SpinePhantom sweep is sparse at 0.8 mm: PNN without hole filling leaves gaps between the
    // frames that VNN's gather fills, so VNN has clearly more non-zero voxels.
    let nonzero = |v: &marus_engine::Volume| v.voxels.iter().filter(|x| **x > 0).count();
    let (n_pnn, n_vnn) = (nonzero(&pnn), nonzero(&vnn));
    assert!(
        n_vnn as f64 > 1.2 * n_pnn as f64,
        "vnn {n_vnn} vs pnn {n_pnn} non-zero voxels"
    );
}

#[test]
fn bad_input_gives_a_clear_error_and_no_panic() {
    let dir = tempfile::tempdir().unwrap();
    let output = dir.path().join("out.mha");
    let missing = dir.path().join("no-such-sequence.igs.mha");
    let truncated = dir.path().join("truncated.igs.mha");
    let bytes = std::fs::read(shared(SEQUENCE)).unwrap();
    std::fs::write(&truncated, &bytes[..bytes.len() / 2]).unwrap();

    let sequence = shared(SEQUENCE);
    let cases: [(Vec<&str>, &str); 4] = [
        (
            vec!["--input", path(&missing), "--output", path(&output)],
            "no-such-sequence.igs.mha",
        ),
        (
            vec!["--input", path(&truncated), "--output", path(&output)],
            "truncated.igs.mha",
        ),
        (
            vec![
                "--input",
                path(&sequence),
                "--output",
                path(&output),
                "--method",
                "cubic",
            ],
            "--method",
        ),
        (
            vec![
                "--input",
                path(&sequence),
                "--output",
                path(&output),
                "--backend",
                "tpu",
            ],
            "--backend",
        ),
    ];
    for (args, named) in cases {
        let mut full = vec!["compound"];
        full.extend(args);
        let out = marus(&full);
        let stderr = String::from_utf8_lossy(&out.stderr);
        assert!(!out.status.success(), "{full:?} succeeded");
        assert!(
            stderr.contains(named),
            "{full:?}: the error does not name {named:?}: {stderr}"
        );
        assert!(!stderr.contains("panicked"), "{full:?} panicked: {stderr}");
        assert!(!output.exists(), "{full:?} wrote an output");
    }
}
