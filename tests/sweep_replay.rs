//! Replay: a sweep on the digital twin leaves what a replay needs, and
//! `marus sweep --config DIR/replay.toml` re-runs it offline through the controller with the same
//! decisions (every phase change at the same time, the same motion detected, measured and resumed) and the
//! same volumes, voxel for voxel.
//!
//! The twin itself is deterministic: the same scenario and seed give the same files, byte for byte.
//!
//! A short sweep (a 100 mm line at 20 mm/s, one 30 mm translation halfway) keeps the debug test within a
//! couple of minutes on two cores; the compounding backend is the CPU one.

#![allow(clippy::unwrap_used, clippy::expect_used)]

mod support;

use std::path::Path;

use marus::runner::RunOptions;
use marus::session::twin::{TwinOptions, run_twin_sweep};
use marus_engine::Volume;
use marus_engine::compound::BackendChoice;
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

#[test]
fn a_twin_sweep_replayed_from_its_folder_makes_the_same_decisions_and_volume() {
    let original = temp_dir("marus-replay-original-");
    let options = TwinOptions::with_run(RunOptions {
        backend: BackendChoice::Cpu,
        ..RunOptions::default()
    });
    let sweep = run_twin_sweep(short_scenario(), &options, original.path(), &mut |_, _| {}).unwrap();
    let replay_files = sweep
        .files
        .replay
        .as_ref()
        .expect("a twin sweep leaves the replay inputs");
    for path in [
        &replay_files.robot_log,
        &replay_files.marker_log,
        &replay_files.config,
    ] {
        assert!(path.is_file(), "{} missing", path.display());
    }
    assert!(replay_files.camera_dir.join("times.txt").is_file());
    let before = report(original.path());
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
        let (a, b) = (
            volume(&original.path().join(name)),
            volume(&replayed.path().join(name)),
        );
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
