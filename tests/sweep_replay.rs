//! Replay: a sweep on the digital twin leaves what a replay needs, and
//! `marus sweep --config DIR/replay.toml` re-runs it offline through the controller with the same
//! decisions (every phase change at the same time, the same motion detected, measured and resumed) and the
//! same volumes, voxel for voxel.
//!
//! The twin itself is deterministic: the same scenario and seed give the same files, byte for byte.
//!
//! The sweep's recording also compounds offline into the vessel: `marus compound --labels` segments its
//! frames again and gives the label volume the sweep compounded live, on the grey volume's grid; with
//! `--masks` it compounds masks made elsewhere.
//!
//! A short sweep (a 100 mm line at 20 mm/s, one 30 mm translation halfway) keeps the debug test within a
//! couple of minutes on two cores; the compounding backend is the CPU one.

#![allow(clippy::unwrap_used, clippy::expect_used)]

mod support;

use std::path::{Path, PathBuf};
use std::sync::OnceLock;

use marus::runner::RunOptions;
use marus::session::common::ReplayFiles;
use marus::session::twin::{TwinOptions, run_twin_sweep};
use marus::vessel::{FrameLabeller, SegmenterChoice};
use marus_engine::compound::BackendChoice;
use marus_engine::io::{
    ReadLimits, Sequence, SequenceFrame, frames_from_sequence, read_sequence, write_sequence,
};
use marus_engine::{GrayImage, Volume};
use serde_json::Value;
use support::{marus_command, short_scenario, temp_dir, volume, voxel_difference};

fn report(dir: &Path) -> Value {
    serde_json::from_str(&std::fs::read_to_string(dir.join("report.json")).unwrap()).unwrap()
}

/// Voxels that differ, and the largest difference in grey levels.
fn difference(a: &Volume, b: &Volume) -> (usize, u8) {
    assert_eq!(a.geometry, b.geometry, "the volumes' grids differ");
    voxel_difference(a, b)
}

/// The short twin sweep that the replay and the offline-label tests read (run once per test run), in
/// Cargo's temporary folder for integration tests.
fn original_sweep() -> &'static (PathBuf, ReplayFiles) {
    static SWEEP: OnceLock<(PathBuf, ReplayFiles)> = OnceLock::new();
    SWEEP.get_or_init(|| {
        let dir = Path::new(env!("CARGO_TARGET_TMPDIR")).join("sweep-replay-original");
        if dir.exists() {
            std::fs::remove_dir_all(&dir).unwrap();
        }
        std::fs::create_dir_all(&dir).unwrap();
        let options = TwinOptions::with_run(RunOptions {
            backend: BackendChoice::Cpu,
            ..RunOptions::default()
        });
        let sweep = run_twin_sweep(short_scenario(), &options, &dir, &mut |_, _| {}).unwrap();
        let replay = sweep
            .files
            .replay
            .clone()
            .expect("a twin sweep leaves the replay inputs");
        (dir, replay)
    })
}

#[test]
fn a_twin_sweep_replayed_from_its_folder_makes_the_same_decisions_and_volume() {
    let (original, replay_files) = original_sweep();
    for path in [
        &replay_files.robot_log,
        &replay_files.marker_log,
        &replay_files.config,
    ] {
        assert!(path.is_file(), "{} missing", path.display());
    }
    assert!(replay_files.camera_dir.join("times.txt").is_file());
    let before = report(original);
    eprintln!("original: {before}");
    assert_eq!(before["outcome"], "done", "{}", before["abort_reason"]);
    assert_eq!(
        before["segments"], 2,
        "the motion is detected and the sweep resumed"
    );
    assert_eq!(before["motions"][0]["decision"], "resume");

    let replayed = temp_dir("marus-replay-again-");
    let output = marus_command()
        .args(["sweep", "--quiet", "--backend", "cpu", "--config"])
        .arg(&replay_files.config)
        .arg("--output")
        .arg(replayed.path())
        .output()
        .unwrap();
    assert!(
        output.status.success(),
        "marus sweep --config failed: {}",
        String::from_utf8_lossy(&output.stderr)
    );
    let after = report(replayed.path());
    eprintln!("replayed: {after}");

    // The same decisions at the same times.
    for key in [
        "outcome",
        "segments",
        "frames",
        "frames_compounded",
        "frames_skipped",
        "duration_s",
        "timeline",
    ] {
        assert_eq!(before[key], after[key], "`{key}` differs");
    }
    let (motions_before, motions_after) = (
        before["motions"].as_array().unwrap(),
        after["motions"].as_array().unwrap(),
    );
    assert_eq!(motions_before.len(), motions_after.len());
    for (b, a) in motions_before.iter().zip(motions_after) {
        for key in [
            "cause",
            "onset_s",
            "detected_s",
            "halted_s",
            "e_mc_mm",
            "decision",
            "breakpoint_mm",
        ] {
            assert_eq!(b[key], a[key], "motion `{key}` differs");
        }
    }
    // The same volumes, voxel for voxel (bound: 0 differing voxels).
    for name in ["volume.mha", "volume_uncompensated.mha"] {
        let (a, b) = (volume(&original.join(name)), volume(&replayed.path().join(name)));
        let (differing, largest) = difference(&a, &b);
        let lit = a.voxels.iter().filter(|v| **v > 0).count();
        eprintln!(
            "{name}: {lit} non-zero voxels, {differing} differ (largest difference {largest} grey levels)"
        );
        assert!(lit > 10_000, "{name} is nearly empty: {lit} voxels");
        assert_eq!(
            differing, 0,
            "{name}: {differing} voxels differ, by up to {largest} grey levels"
        );
    }
    // The replay leaves its own replay inputs: a replay of a replay is possible too.
    assert!(replayed.path().join("replay.toml").is_file());
    assert!(replayed.path().join("robot.jsonl").is_file());
}

/// Two runs of the twin on the same scenario (same noise seed) leave byte-identical recordings, logs and
/// volumes: every random draw of the twin and of the calibration is seeded, and nothing depends on the
/// host's clock or thread timing.
#[test]
fn the_twin_gives_the_same_files_for_the_same_seed() {
    let options = TwinOptions::with_run(RunOptions {
        backend: BackendChoice::Cpu,
        ..RunOptions::default()
    });
    let runs: Vec<tempfile::TempDir> = (0..2)
        .map(|run| {
            let dir = temp_dir(&format!("marus-twin-determinism-{run}-"));
            run_twin_sweep(short_scenario(), &options, dir.path(), &mut |_, _| {}).unwrap();
            dir
        })
        .collect();
    for name in [
        "recording.igs.mha",
        "robot.jsonl",
        "markers.jsonl",
        "camera/times.txt",
        "volume.mha",
        "volume_uncompensated.mha",
        "replay.toml",
    ] {
        let (a, b) = (
            std::fs::read(runs[0].path().join(name)).unwrap(),
            std::fs::read(runs[1].path().join(name)).unwrap(),
        );
        let differing = a.iter().zip(&b).filter(|(x, y)| x != y).count() + a.len().abs_diff(b.len());
        eprintln!("{name}: {} bytes, {differing} differ", a.len());
        assert!(!a.is_empty(), "{name} is empty");
        assert_eq!(differing, 0, "{name}: {differing} bytes differ between two runs");
    }
    let (a, b) = (report(runs[0].path()), report(runs[1].path()));
    for key in [
        "outcome",
        "segments",
        "frames",
        "frames_compounded",
        "timeline",
        "motions",
    ] {
        assert_eq!(a[key], b[key], "report `{key}` differs");
    }
}

/// Voxels at or above half in `volume`, as reference points (mm).
fn lumen_points(volume: &Volume) -> Vec<nalgebra::Point3<f64>> {
    let g = &volume.geometry;
    let to_reference = g.reference_from_volume();
    let [nx, ny, _] = g.dims;
    volume
        .voxels
        .iter()
        .enumerate()
        .filter(|(_, v)| **v >= 128)
        .map(|(index, _)| {
            let (i, j, k) = (
                index as u32 % nx,
                index as u32 / nx % ny,
                index as u32 / (nx * ny),
            );
            to_reference.transform_point(&nalgebra::Point3::new(f64::from(i), f64::from(j), f64::from(k)))
        })
        .collect()
}

/// Whether the voxel of `volume` nearest `p` holds lumen.
fn lumen_at(volume: &Volume, p: &nalgebra::Point3<f64>) -> bool {
    let index = volume.geometry.volume_from_reference().transform_point(p);
    let [i, j, k] = [index.x, index.y, index.z].map(f64::round);
    if [i, j, k].iter().any(|c| *c < 0.0) {
        return false;
    }
    volume.get(i as u32, j as u32, k as u32).is_some_and(|v| v >= 128)
}

#[test]
fn compound_labels_a_recording_as_the_sweep_did_live_and_compounds_given_masks() {
    let (original, _) = original_sweep();
    let live = volume(&original.join("vessel.mha"));
    let out = temp_dir("marus-offline-labels-");
    let recording = original.join("recording.igs.mha");
    let spacing = live.geometry.spacing_mm.x.to_string();
    let compound = |extra: &[&std::ffi::OsStr], grey: &str, labels: &str| {
        let output = marus_command()
            .args([
                "compound",
                "--backend",
                "cpu",
                "--method",
                "pnn",
                "--spacing",
                &spacing,
            ])
            .arg("--input")
            .arg(&recording)
            .arg("--output")
            .arg(out.path().join(grey))
            .arg("--labels")
            .arg(out.path().join(labels))
            .args(extra)
            .output()
            .unwrap();
        (output.status.success(), support::printed(&output))
    };
    let surface = out.path().join("lumen.vtk");
    let (ok, printed) = compound(
        &["--surface".as_ref(), surface.as_os_str()],
        "grey.mha",
        "labels.mha",
    );
    assert!(ok, "marus compound --labels failed: {printed}");
    eprintln!("{printed}");
    let grey = volume(&out.path().join("grey.mha"));
    let labels = volume(&out.path().join("labels.mha"));
    assert_eq!(
        labels.geometry, grey.geometry,
        "the label and grey volumes share their grid"
    );
    let label_map = volume(&out.path().join("labels_label.mha"));
    assert!(label_map.voxels.iter().all(|&v| v <= 1));
    assert_eq!(
        label_map.voxels.iter().map(|&v| usize::from(v)).sum::<usize>(),
        labels.voxels.iter().filter(|&&v| v >= 128).count()
    );
    assert!(surface.is_file());

    // The live label volume lies on the sweep's grid, the offline one on the recording's automatic
    // extent: compared where each one's lumen is, looked up in the other. The two lattices are offset
    // by a fraction of a voxel, which moves the wall of a 3 mm lumen by up to a quarter voxel each side:
    // Dice at least 0.93, and the same lumen volume within 2 %.
    let (offline_points, live_points) = (lumen_points(&labels), lumen_points(&live));
    let found_live = offline_points.iter().filter(|p| lumen_at(&live, p)).count();
    let found_offline = live_points.iter().filter(|p| lumen_at(&labels, p)).count();
    let dice = (found_live + found_offline) as f64 / (offline_points.len() + live_points.len()) as f64;
    eprintln!(
        "lumen voxels: {} offline, {} live; Dice {dice:.3}",
        offline_points.len(),
        live_points.len()
    );
    assert!(live_points.len() > 10_000, "the live vessel is nearly empty");
    assert!(
        dice >= 0.95,
        "offline and live label volumes agree with Dice {dice:.3}"
    );

    // The same masks given as a label map sequence (0/1) compound to the same label volume, byte for byte.
    let sequence = read_sequence(&recording, &ReadLimits::default()).unwrap();
    let frames = frames_from_sequence(&sequence, None, "ImageToReference").unwrap();
    let mut labeller = FrameLabeller::new(&SegmenterChoice::Classical).unwrap();
    let mut masks = Sequence::new(sequence.image_size);
    for frame in &frames {
        let mask = labeller.label(frame).unwrap();
        let label_map: Vec<u8> = mask.pixels().iter().map(|&v| u8::from(v > 0)).collect();
        let image = GrayImage::new(mask.width(), mask.height(), label_map).unwrap();
        masks
            .frames
            .push(SequenceFrame::new(Some(image), Some(frame.timestamp_s)));
    }
    let masks_path = out.path().join("masks.igs.mha");
    write_sequence(&masks_path, &masks, true).unwrap();
    let (ok, printed) = compound(
        &["--masks".as_ref(), masks_path.as_os_str()],
        "grey2.mha",
        "labels2.mha",
    );
    assert!(ok, "marus compound --masks failed: {printed}");
    let given = volume(&out.path().join("labels2.mha"));
    assert_eq!(given.geometry, labels.geometry);
    let (differing, largest) = voxel_difference(&given, &labels);
    assert_eq!(
        differing, 0,
        "{differing} voxels differ by up to {largest} grey levels"
    );

    // A mask sequence that does not fit the recording is refused, naming the problem, before any
    // volume is written.
    masks.frames.pop();
    write_sequence(&masks_path, &masks, true).unwrap();
    let (ok, printed) = compound(
        &["--masks".as_ref(), masks_path.as_os_str()],
        "grey3.mha",
        "labels3.mha",
    );
    assert!(!ok && printed.contains("masks for"), "{printed}");
    assert!(!printed.contains("panicked"), "{printed}");
    for written in ["grey3.mha", "labels3.mha"] {
        assert!(
            !out.path().join(written).exists(),
            "{written} was written for a refused mask sequence"
        );
    }
}

/// The test models of the learned segmenter, made by `pipeline/tests/onnx/make_unet.py` (Python's
/// `onnx`, installed by `scripts/setup.sh`) into `dir`.
#[cfg(feature = "onnx")]
fn onnx_models(dir: &Path) {
    let script = concat!(env!("CARGO_MANIFEST_DIR"), "/pipeline/tests/onnx/make_unet.py");
    let out = std::process::Command::new("python3")
        .arg(script)
        .arg(dir)
        .output()
        .unwrap_or_else(|e| panic!("cannot run python3 ({e}): run scripts/setup.sh"));
    assert!(
        out.status.success(),
        "{script} failed (Python's numpy and onnx come with scripts/setup.sh):\n{}",
        String::from_utf8_lossy(&out.stderr)
    );
}

/// Dice of the lumen (>= half) of two label volumes on the same grid.
#[cfg(feature = "onnx")]
fn lumen_dice(a: &Volume, b: &Volume) -> f64 {
    assert_eq!(a.geometry, b.geometry);
    let (mut both, mut total) = (0usize, 0usize);
    for (x, y) in a.voxels.iter().zip(&b.voxels) {
        let (x, y) = (*x >= 128, *y >= 128);
        both += usize::from(x && y);
        total += usize::from(x) + usize::from(y);
    }
    2.0 * both as f64 / total.max(1) as f64
}

/// A learned segmenter (here the test models' hand-made dark-region detector, an ONNX network run by
/// tract) in both places the lumen is segmented: offline (`marus compound --model`) it finds the lumen
/// the classical segmenter finds, and live (`run.segmenter_model`) its label volume meets the twin's
/// true vessel. A model file that cannot be used stops either before anything is compounded.
#[cfg(feature = "onnx")]
#[test]
fn a_learned_segmenter_labels_the_vessel_offline_and_live() {
    let models = temp_dir("marus-onnx-models-");
    onnx_models(models.path());
    let model = models.path().join("dark_probability.onnx");
    let (original, _) = original_sweep();
    let recording = original.join("recording.igs.mha");
    let out = temp_dir("marus-onnx-labels-");
    let compound = |name: &str, model: Option<&Path>| {
        let mut command = marus_command();
        command
            .args(["compound", "--backend", "cpu", "--input"])
            .arg(&recording)
            .arg("--output")
            .arg(out.path().join(format!("{name}_grey.mha")))
            .arg("--labels")
            .arg(out.path().join(format!("{name}.mha")));
        if let Some(model) = model {
            command.arg("--model").arg(model);
        }
        let output = command.output().unwrap();
        (output.status.success(), support::printed(&output))
    };
    let (ok, printed) = compound("classical", None);
    assert!(ok, "{printed}");
    let (ok, printed) = compound("learned", Some(&model));
    assert!(ok, "marus compound --model failed: {printed}");
    eprintln!("{printed}");
    let classical = volume(&out.path().join("classical.mha"));
    let learned = volume(&out.path().join("learned.mha"));
    let dice = lumen_dice(&classical, &learned);
    eprintln!("offline: learned against classical labels, Dice {dice:.3}");
    assert!(
        dice >= 0.85,
        "the learned and classical label volumes agree with Dice {dice:.3}"
    );

    let not_a_model = models.path().join("not_a_model.onnx");
    std::fs::write(&not_a_model, "this is not ONNX").unwrap();
    let (ok, printed) = compound("refused", Some(&not_a_model));
    assert!(!ok && printed.contains("not_a_model.onnx"), "{printed}");
    assert!(
        !out.path().join("refused_grey.mha").exists(),
        "a refused model stops the run before the grey volume"
    );

    // Live, in the sweep.
    let live = temp_dir("marus-onnx-live-");
    let options = TwinOptions::with_run(RunOptions {
        backend: BackendChoice::Cpu,
        segmenter_model: Some(model.clone()),
        ..RunOptions::default()
    });
    let sweep = run_twin_sweep(short_scenario(), &options, live.path(), &mut |_, _| {}).unwrap();
    let vessel = sweep
        .report
        .vessel_model
        .as_ref()
        .expect("the vessel was modelled");
    let truth = vessel
        .compensated
        .as_ref()
        .and_then(|c| c.truth)
        .expect("the compensated vessel against the twin's");
    eprintln!(
        "live with the learned segmenter: {:?}, {truth:?}",
        vessel.segmentation
    );
    assert!(truth.dice >= 0.85, "Dice {:.3}", truth.dice);
    assert!(truth.centerline_error_mm <= 0.5, "{truth:?}");

    let refused = TwinOptions::with_run(RunOptions {
        segmenter_model: Some(not_a_model),
        ..RunOptions::default()
    });
    let Err(error) = run_twin_sweep(short_scenario(), &refused, live.path(), &mut |_, _| {}) else {
        panic!("a sweep with an unusable model does not start");
    };
    assert!(error.to_string().contains("segmenter_model"), "{error}");
}
