//! Device faults scripted into twin sweeps (`[[fault]]` in the scenario), each with its outcome checked:
//! when the controller halted (ms after the fault began), whether the sweep resumed or ended, that no
//! robot command left the safety envelope at any time, that the recording holds every frame and the
//! report says why.
//!
//! One sweep carries seven faults one after another (the short 100 mm sweep at 20 mm/s, no motion), so
//! each is met mid-sweep; the force spike, which ends a sweep, has its own.
//!
//! | fault             | expected                                                                                          |
//! |-------------------|---------------------------------------------------------------------------------------------------|
//! | `robot_state_gap` | halted (`robot_silent`) within 200 ms; resumed; reported `late` / `halt_while_stale`              |
//! | `marker_dropout`  | one non-end marker hidden 1 s: the end markers still watch the object, so the sweep goes on or halts and resumes; never aborts |
//! | `spurious_marker` | a blob on the skin 1 s: not taken for a marker (no motion detected, no re-registration)            |
//! | `camera_dropout`  | halted (`markers_lost`) within 500 ms; re-registered and resumed                                  |
//! | `ultrasound_gap`  | halted (`ultrasound_silent`) within 600 ms; resumed when frames are back, before the gap's place  |
//! | `ultrasound_cut`  | reported `disconnected` / `halt_while_silent`; halted within 600 ms; resumed                      |
//! | `contact_lost`    | the probe is held where it is, pressing (the arm's force control holds the contact): it moves < 1 mm while the force reads 0; the frames of the window are recorded, not compounded (`no_contact`); the sweep goes on when the force is back |
//! | `force_spike`     | a 30 N reading: aborted on that state (`safety: force 30.0 N over the 15.0 N cap`), robot stopped |

#![allow(clippy::unwrap_used, clippy::expect_used)]

mod support;

use std::path::Path;

use marus::report::SweepReport;
use marus::runner::RunOptions;
use marus::session::twin::{TwinOptions, TwinSweep, run_twin_sweep, twin_controller_config};
use marus_drivers::recording::Recording;
use marus_drivers::replay::{RobotLogEntry, read_robot_log};
use marus_drivers::sim::scenario::{FaultSpec, FaultSpecKind};
use marus_drivers::sim::{Scenario, SimOptions};
use marus_engine::compound::BackendChoice;
use support::{short_scenario, temp_dir};

fn options() -> TwinOptions {
    TwinOptions::with_run(RunOptions {
        backend: BackendChoice::Cpu,
        ..RunOptions::default()
    })
}

fn fault(kind: FaultSpecKind, at_progress: f64, duration_s: f64) -> FaultSpec {
    FaultSpec {
        kind,
        at_progress,
        duration_s,
        markers: Vec::new(),
        position_xy_mm: None,
        force_n: None,
    }
}

fn run(name: &str, scenario: Scenario) -> (TwinSweep, tempfile::TempDir) {
    let dir = temp_dir(&format!("marus-{name}-"));
    let sweep = run_twin_sweep(scenario, &options(), dir.path(), &mut |_, _| {}).expect("the sweep runs");
    eprintln!("{name}: {}", serde_json::to_string(&sweep.report).unwrap());
    (sweep, dir)
}

/// Every robot command of the run inside the envelope the twin's controller uses, and the recording
/// complete: every frame the report counts is in `recording.igs.mha`, no journal left.
fn assert_safe_and_recorded(scenario: &Scenario, report: &SweepReport, dir: &Path) {
    let limits = twin_controller_config(scenario, &SimOptions::default())
        .unwrap()
        .safety;
    let log = read_robot_log(&dir.join("robot.jsonl")).unwrap();
    let mut commands = 0;
    for entry in &log {
        if let RobotLogEntry::Command(c) = entry {
            let command = c.command().expect("a valid logged command").value;
            assert!(
                limits.check_command(&command).is_ok(),
                "{:.3} s: {command:?}",
                c.time_s
            );
            commands += 1;
        }
    }
    assert!(commands > 100, "{commands} commands");
    let recording = Recording::read(&dir.join("recording.igs.mha")).unwrap();
    assert_eq!(
        recording.frames.len(),
        report.frames,
        "every frame is in the recording"
    );
    assert!(!dir.join("recording.partial").exists());
}

/// When the halt of `cause` that came first after `from_s` was detected.
fn halted_after(report: &SweepReport, cause: &str, from_s: f64) -> Option<f64> {
    report
        .motions
        .iter()
        .filter(|m| m.cause == cause && m.detected_s >= from_s)
        .map(|m| m.detected_s)
        .reduce(f64::min)
}

#[test]
fn seven_device_faults_in_one_sweep_each_halt_or_pass_as_designed_and_the_sweep_is_done() {
    let mut scenario = short_scenario();
    scenario.motions.clear();
    let mut dropout = fault(FaultSpecKind::MarkerDropout, 0.25, 1.0);
    dropout.markers = vec![2];
    let mut spurious = fault(FaultSpecKind::SpuriousMarker, 0.35, 1.0);
    spurious.position_xy_mm = Some([10.0, 25.0]);
    scenario.faults = vec![
        fault(FaultSpecKind::RobotStateGap, 0.1, 0.4),
        dropout,
        spurious,
        fault(FaultSpecKind::CameraDropout, 0.45, 0.5),
        fault(FaultSpecKind::UltrasoundGap, 0.6, 0.6),
        fault(FaultSpecKind::UltrasoundCut, 0.75, 0.6),
        fault(FaultSpecKind::ContactLost, 0.9, 0.3),
    ];
    let (sweep, dir) = run("faults", scenario.clone());
    let report = &sweep.report;
    assert_eq!(report.outcome, "done", "{:?}", report.abort_reason);
    assert_safe_and_recorded(&scenario, report, dir.path());
    let starts: Vec<f64> = sweep
        .truth
        .fault_start_times_s()
        .into_iter()
        .map(|s| s.expect("every fault happened"))
        .collect();

    // Robot state gap.
    let halted = halted_after(report, "robot_silent", starts[0]).expect("halted for the silent robot");
    assert!(
        halted - starts[0] < 0.2,
        "robot silent: halted {:.0} ms in",
        (halted - starts[0]) * 1e3
    );
    assert!(
        report
            .faults
            .iter()
            .any(|f| f.role == "robot" && f.kind == "late" && f.response == "halt_while_stale")
    );

    // The spurious blob is not a marker: no motion is detected while it is there.
    let spurious_window = starts[2]..starts[2] + 1.0;
    assert!(
        !report
            .motions
            .iter()
            .any(|m| m.cause == "motion" && spurious_window.contains(&m.detected_s)),
        "{:?}",
        report.motions
    );

    // Camera dropout.
    let halted = halted_after(report, "markers_lost", starts[3]).expect("halted for the camera");
    assert!(
        halted - starts[3] < 0.5,
        "camera: halted {:.0} ms in",
        (halted - starts[3]) * 1e3
    );
    let lost = report
        .motions
        .iter()
        .find(|m| (m.detected_s - halted).abs() < 1e-9)
        .unwrap();
    assert_eq!(lost.decision, Some("resume"));

    // Ultrasound gap and cut: halted within 600 ms, resumed before the last imaged place.
    for (k, start) in [(4, starts[4]), (5, starts[5])] {
        let halted = halted_after(report, "ultrasound_silent", start).expect("halted for the silent stream");
        assert!(
            halted - start < 0.6,
            "fault {k}: halted {:.0} ms in",
            (halted - start) * 1e3
        );
        let note = format!("{halted}");
        assert!(
            report
                .timeline
                .iter()
                .any(|(t, n)| *t > halted && n.starts_with("ultrasound frames again: resuming at")),
            "fault {k} ({note}): no resume"
        );
    }
    assert!(
        report
            .faults
            .iter()
            .any(|f| f.role == "ultrasound" && f.kind == "disconnected" && f.response == "halt_while_silent"),
        "{:?}",
        report.faults
    );

    // Contact lost: frames recorded, not compounded, and no halt for it.
    let no_contact = report.frames_skipped.get("no_contact").copied().unwrap_or(0);
    assert!(
        no_contact >= 5,
        "{no_contact} frames skipped for no contact: {:?}",
        report.frames_skipped
    );
    assert!(halted_after(report, "robot_silent", starts[6]).is_none());
    assert!(report.abort_reason.is_none());
    let log = read_robot_log(&dir.path().join("robot.jsonl")).unwrap();
    let held: Vec<[f64; 3]> = log
        .iter()
        .filter_map(|e| match e {
            RobotLogEntry::State(s) if (starts[6]..starts[6] + 0.3).contains(&s.time_s) => {
                Some(s.translation_mm)
            }
            _ => None,
        })
        .collect();
    assert!(held.len() >= 10, "{} states without contact", held.len());
    let moved_mm = held
        .iter()
        .map(|p| {
            ((p[0] - held[0][0]).powi(2) + (p[1] - held[0][1]).powi(2) + (p[2] - held[0][2]).powi(2)).sqrt()
        })
        .fold(0.0, f64::max);
    eprintln!("contact lost: the probe moved {moved_mm:.2} mm while the force read 0 N");
    assert!(moved_mm < 1.0, "the probe moved {moved_mm:.2} mm without contact");
}

#[test]
fn a_force_spike_over_the_cap_ends_the_sweep_on_that_state_with_the_robot_stopped() {
    let mut scenario = short_scenario();
    scenario.motions.clear();
    let mut spike = fault(FaultSpecKind::ForceSpike, 0.4, 0.05);
    spike.force_n = Some(30.0);
    scenario.faults = vec![spike];
    let (sweep, dir) = run("force-spike", scenario.clone());
    let report = &sweep.report;
    assert_eq!(report.outcome, "aborted");
    let reason = report.abort_reason.clone().unwrap_or_default();
    assert!(
        reason.starts_with("safety: force 30.0 N over the 15.0 N cap"),
        "{reason}"
    );
    assert_safe_and_recorded(&scenario, report, dir.path());
    let start = sweep.truth.fault_start_times_s()[0].expect("the spike happened");
    let log = read_robot_log(&dir.path().join("robot.jsonl")).unwrap();
    let stop = log
        .iter()
        .find_map(|e| match e {
            RobotLogEntry::Stop { time_s } if *time_s >= start => Some(*time_s),
            _ => None,
        })
        .expect("the robot was stopped");
    // The state that carried the spike is the next at 100 Hz or more; the stop comes in that tick.
    assert!(
        stop - start < 0.02,
        "stopped {:.0} ms after the spike",
        (stop - start) * 1e3
    );
    assert!(
        !log.iter()
            .any(|e| matches!(e, RobotLogEntry::Command(c) if c.time_s > stop)),
        "no command after the stop"
    );
}
