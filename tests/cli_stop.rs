//! Stopping a real `marus sweep` process on the digital twin from outside, as an operator or the system
//! would:
//!
//! - SIGINT mid-sweep: the robot gets its stop at once, then only free moves that lift the probe off the
//!   patient by the approach height (no pressing command, every command inside the safety envelope); the
//!   recording and the report are finished, the outcome is `interrupted`, and the process exits with 130.
//! - SIGINT twice: the process quits at once after the stop command (130), before the sweep's end.
//! - SIGKILL at three points of the sweep: `marus recover` rebuilds the recording from the journal with
//!   every frame whose record reached the file before the kill, identical to the same frames of an
//!   uninterrupted run of the same scenario (the twin is deterministic), and the recovered volume is,
//!   voxel for voxel, the volume of those frames.
//!
//! The sweep is the short one of the replay tests (a 100 mm line, one 30 mm motion halfway), on the CPU
//! backend.

#![allow(clippy::unwrap_used, clippy::expect_used)]

mod support;

use std::path::{Path, PathBuf};
use std::process::{Child, ExitStatus, Stdio};
use std::time::{Duration, Instant};

use marus::runner::RunOptions;
use marus::session::twin::twin_controller_config;
use marus_drivers::recording::{RecordedFrame, Recording};
use marus_drivers::replay::{RobotLogEntry, read_robot_log};
use marus_drivers::sim::SimOptions;
use marus_engine::TrackedFrame;
use marus_engine::compound::{BackendChoice, GeometrySpec, compound};
use nalgebra::{Point3, Vector3};
use serde_json::Value;
use support::{marus, marus_command, printed, short_scenario, temp_dir, volume, voxel_difference};

/// A process that does not end within this long is stuck.
const PROCESS_LIMIT: Duration = Duration::from_secs(600);

fn scenario_file(dir: &Path) -> PathBuf {
    let path = dir.join("short.toml");
    std::fs::write(&path, short_scenario().to_toml_string()).unwrap();
    path
}

fn spawn_sweep(scenario: &Path, output: &Path) -> Child {
    marus_command()
        .args(["sweep", "--quiet", "--backend", "cpu", "--scenario"])
        .arg(scenario)
        .arg("--output")
        .arg(output)
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .expect("marus sweep starts")
}

/// The journal's complete records: (all, compounded).
fn journal_records(output: &Path) -> (usize, usize) {
    let Ok(text) = std::fs::read_to_string(output.join("recording.partial/frames.jsonl")) else {
        return (0, 0);
    };
    let complete: Vec<&str> = text.split_inclusive('\n').filter(|l| l.ends_with('\n')).collect();
    let compounded = complete
        .iter()
        .filter(|l| l.contains("\"compounded\":true"))
        .count();
    (complete.len(), compounded)
}

/// Waits until the journal holds `compounded` compounded records; the sweep must still be running.
fn wait_for_compounded(child: &mut Child, output: &Path, compounded: usize) -> (usize, usize) {
    let started = Instant::now();
    loop {
        let records = journal_records(output);
        if records.1 >= compounded {
            return records;
        }
        if let Some(status) = child.try_wait().unwrap() {
            panic!("the sweep ended ({status}) before {compounded} frames were compounded: {records:?}");
        }
        assert!(started.elapsed() < PROCESS_LIMIT, "no progress: {records:?}");
        std::thread::sleep(Duration::from_millis(5));
    }
}

fn signal(child: &Child, name: &str) {
    let status = std::process::Command::new("kill")
        .args([format!("-{name}"), child.id().to_string()])
        .status()
        .expect("kill runs");
    assert!(status.success());
}

fn wait(child: &mut Child) -> ExitStatus {
    let started = Instant::now();
    loop {
        if let Some(status) = child.try_wait().unwrap() {
            return status;
        }
        assert!(started.elapsed() < PROCESS_LIMIT, "the process did not end");
        std::thread::sleep(Duration::from_millis(20));
    }
}

fn report(dir: &Path) -> Value {
    serde_json::from_str(&std::fs::read_to_string(dir.join("report.json")).unwrap()).unwrap()
}

#[test]
fn sigint_stops_the_robot_retracts_the_probe_and_finishes_everything_as_interrupted() {
    let dir = temp_dir("marus-sigint");
    let scenario = scenario_file(dir.path());
    let out = dir.path().join("sweep");
    let mut child = spawn_sweep(&scenario, &out);
    let (recorded_before, _) = wait_for_compounded(&mut child, &out, 20);
    signal(&child, "INT");
    let status = wait(&mut child);
    let output = child.wait_with_output().unwrap();
    assert_eq!(status.code(), Some(130), "{status}: {}", printed(&output));

    let report = report(&out);
    assert_eq!(report["outcome"], "interrupted", "{report:#}");
    assert_eq!(
        report["abort_reason"], "interrupted by SIGINT",
        "{}",
        report["abort_reason"]
    );
    let interrupted_s = report["timeline"]
        .as_array()
        .unwrap()
        .iter()
        .find(|e| e[1] == "interrupted by SIGINT")
        .and_then(|e| e[0].as_f64())
        .expect("the timeline has the interrupt");
    let recording = Recording::read(&out.join("recording.igs.mha")).unwrap();
    assert!(
        recording.frames.len() >= recorded_before,
        "{} frames recorded, {recorded_before} were in the journal at the signal",
        recording.frames.len()
    );
    assert!(
        !out.join("recording.partial").exists(),
        "the recording was finished"
    );
    assert!(out.join("volume.mha").is_file() && out.join("replay.toml").is_file());

    let log = read_robot_log(&out.join("robot.jsonl")).unwrap();
    let config = twin_controller_config(&short_scenario(), &SimOptions::default()).unwrap();
    for entry in &log {
        if let RobotLogEntry::Command(c) = entry {
            let command = c.command().expect("a valid logged command").value;
            assert!(
                config.safety.check_command(&command).is_ok(),
                "a command outside the envelope at {:.3} s: {command:?}",
                c.time_s
            );
        }
    }
    let stop_at = log
        .iter()
        .position(|e| matches!(e, RobotLogEntry::Stop { time_s } if *time_s >= interrupted_s - 1e-9))
        .expect("a stop after the interrupt");
    let RobotLogEntry::Stop { time_s: stop_s } = log[stop_at] else {
        unreachable!()
    };
    assert!(
        stop_s - interrupted_s < 0.011,
        "the stop came {:.3} s after the interrupt",
        stop_s - interrupted_s
    );
    let after = &log[stop_at..];
    assert!(
        after.iter().all(|e| match e {
            RobotLogEntry::Command(c) => c.contact_force_n.is_none(),
            _ => true,
        }),
        "a pressing command after the interrupt"
    );
    // The probe rose along its own axis by the approach height (within the position tolerance).
    let states: Vec<_> = log
        .iter()
        .filter_map(|e| match e {
            RobotLogEntry::State(s) => s.state(),
            _ => None,
        })
        .collect();
    let at_interrupt = states
        .iter()
        .rev()
        .find(|s| s.time_s <= interrupted_s)
        .expect("a state before the interrupt");
    let last = states.last().unwrap();
    let up = at_interrupt.value.base_from_probe.rotation * -Vector3::z();
    let rise_mm = (last.value.base_from_probe.translation.vector
        - at_interrupt.value.base_from_probe.translation.vector)
        .dot(&up);
    assert!(
        (rise_mm - config.approach_height_mm).abs() <= config.position_tolerance_mm,
        "the probe rose {rise_mm:.1} mm after the interrupt, expected {:.1} mm",
        config.approach_height_mm
    );
}

#[test]
fn a_second_sigint_quits_at_once_after_the_stop() {
    let dir = temp_dir("marus-sigint2");
    let scenario = scenario_file(dir.path());
    let out = dir.path().join("sweep");
    let mut child = spawn_sweep(&scenario, &out);
    wait_for_compounded(&mut child, &out, 10);
    signal(&child, "INT");
    // Two signals sent back to back can reach the process as one (a pending signal is not queued
    // twice): the second goes out once the first has been acted on, the robot's stop logged.
    let started = Instant::now();
    while !read_robot_log(&out.join("robot.jsonl"))
        .is_ok_and(|log| log.iter().any(|e| matches!(e, RobotLogEntry::Stop { .. })))
    {
        assert!(
            started.elapsed() < PROCESS_LIMIT,
            "no stop after the first SIGINT"
        );
        std::thread::sleep(Duration::from_millis(2));
    }
    signal(&child, "INT");
    let status = wait(&mut child);
    let output = child.wait_with_output().unwrap();
    assert_eq!(status.code(), Some(130), "{status}: {}", printed(&output));
    assert!(
        String::from_utf8_lossy(&output.stderr).contains("SIGINT again: quitting now"),
        "{}",
        printed(&output)
    );
    // Quitting at once: the sweep did not get to its report.
    assert!(!out.join("report.json").exists());
    let log = read_robot_log(&out.join("robot.jsonl")).unwrap();
    assert!(
        log.iter().any(|e| matches!(e, RobotLogEntry::Stop { .. })),
        "the robot was sent its stop before the process quit"
    );
}

/// Whether two recorded frames are the same, bit for bit (the twin is deterministic, so a frame of a
/// killed run and the same frame of a whole run must not differ at all).
fn same_frame(a: &RecordedFrame, b: &RecordedFrame) -> bool {
    a.time_s.to_bits() == b.time_s.to_bits()
        && a.segment == b.segment
        && a.compounded == b.compounded
        && a.reference_from_image == b.reference_from_image
        && a.base_from_probe == b.base_from_probe
        && a.image.pixels() == b.image.pixels()
}

#[test]
fn a_sweep_killed_at_any_point_is_recovered_with_every_flushed_frame() {
    let dir = temp_dir("marus-sigkill");
    let scenario = scenario_file(dir.path());
    let whole = dir.path().join("whole");
    let mut child = spawn_sweep(&scenario, &whole);
    let status = wait(&mut child);
    assert!(
        status.success(),
        "{}",
        printed(&child.wait_with_output().unwrap())
    );
    let reference = Recording::read(&whole.join("recording.igs.mha")).unwrap();
    let compounded_total = reference.frames.iter().filter(|f| f.compounded).count();
    assert!(compounded_total > 50, "{compounded_total}");

    let options = RunOptions {
        backend: BackendChoice::Cpu,
        ..RunOptions::default()
    };
    for fraction in [0.1, 0.5, 0.9] {
        let out = dir.path().join(format!("killed-{fraction}"));
        let mut child = spawn_sweep(&scenario, &out);
        let (seen, _) = wait_for_compounded(&mut child, &out, (compounded_total as f64 * fraction) as usize);
        child.kill().unwrap(); // SIGKILL
        child.wait().unwrap();
        let (flushed, _) = journal_records(&out);
        assert!(flushed >= seen);

        let recovered = marus(&["recover", out.to_str().unwrap(), "--backend", "cpu"]);
        assert!(recovered.status.success(), "{}", printed(&recovered));
        let frames = Recording::read(&out.join("recording.igs.mha")).unwrap().frames;
        assert_eq!(
            frames.len(),
            flushed,
            "killed at {fraction}: every flushed record is recovered"
        );
        let differing = frames
            .iter()
            .zip(&reference.frames)
            .filter(|(a, b)| !same_frame(a, b))
            .count();
        assert_eq!(
            differing, 0,
            "killed at {fraction}: recovered frames differ from the whole run's"
        );

        // The volume of those frames: the whole run's first frames, placed where it compounded them.
        let placed: Vec<TrackedFrame> = reference.frames[..flushed]
            .iter()
            .filter(|f| f.compounded)
            .map(|f| TrackedFrame {
                image: f.image.clone(),
                reference_from_image: f.reference_from_image.unwrap(),
                timestamp_s: f.time_s,
                valid: true,
                segment: 0,
            })
            .collect();
        let spec = GeometrySpec::Auto {
            spacing_mm: [options.spacing_mm; 3],
            recompute_spacing_z: false,
        };
        let expected = compound(
            &placed,
            &spec,
            &options.compound_config(),
            &options.compounder_options(),
            |_, _| {},
        )
        .unwrap()
        .volume;
        let got = volume(&out.join("volume.mha"));
        assert_eq!(got.geometry.dims, expected.geometry.dims, "killed at {fraction}");
        let origin_error = Point3::from(got.geometry.origin_mm) - Point3::from(expected.geometry.origin_mm);
        assert!(
            origin_error.norm() < 1e-6,
            "killed at {fraction}: origin off by {origin_error}"
        );
        let (voxels, levels) = voxel_difference(&got, &expected);
        assert_eq!((voxels, levels), (0, 0), "killed at {fraction}: voxels differ");
        assert!(out.join("volume_uncompensated.mha").is_file());
    }
}
