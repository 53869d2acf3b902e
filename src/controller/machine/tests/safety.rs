//! The safety envelope and the force sign: a robot state that breaks the envelope, a command that
//! would, and a contact force that reads reversed.

use marus_drivers::SafetyLimits;
use nalgebra::Vector3;

use super::super::{ApproachStage, Command, Phase};
use super::script::{DT_S, Rig, robot_commands, stops};
use crate::controller::ControllerConfig;

/// Asserts the sweep was aborted at `aborted_s` with the robot stopped in that step and never
/// commanded after it.
fn assert_aborted_and_stopped(rig: &Rig, aborted_s: f64) {
    assert_eq!(*rig.phase(), Phase::Aborted);
    let at_abort = rig.emitted.iter().filter(|e| (e.time_s - aborted_s).abs() < 1e-9);
    assert!(stops(at_abort), "the aborting step stops the robot");
    let after = robot_commands(
        rig.emitted
            .iter()
            .filter(|e| e.time_s > aborted_s - 1e-9 && e.after == Phase::Aborted),
    );
    assert!(after.is_empty(), "{} commands after the abort", after.len());
}

#[test]
fn a_measured_force_over_the_cap_aborts_and_stops_the_robot() {
    let config = ControllerConfig::default();
    let mut rig = Rig::sweeping(config.clone());
    rig.run_for(1.0);
    rig.arm.force_override = Some(config.safety.max_force_n + 1.0);
    let over_s = rig.now_s() + DT_S;
    let aborted_s = rig
        .run_until(over_s + 0.5, |r| *r.phase() == Phase::Aborted)
        .expect("aborted");
    assert!(
        (aborted_s - over_s).abs() < 1e-9,
        "aborted on the first state over the cap"
    );
    assert_aborted_and_stopped(&rig, aborted_s);
    assert_eq!(rig.abort_reason(), "safety: force 16.0 N over the 15.0 N cap");
}

#[test]
fn a_measured_probe_outside_the_workspace_box_aborts_and_stops_the_robot() {
    let config = ControllerConfig::default();
    let mut rig = Rig::sweeping(config.clone());
    rig.run_for(1.0);
    // Pushed sideways 10 mm past the box's +y face (a person shoving the arm, a bad tool frame).
    let y_max = config.safety.workspace_max_mm[1];
    rig.arm.pose.translation.vector += Vector3::new(0.0, y_max + 10.0 - rig.arm.pose.translation.y, 0.0);
    rig.arm.target = None;
    let out_s = rig.now_s() + DT_S;
    let aborted_s = rig
        .run_until(out_s + 0.5, |r| *r.phase() == Phase::Aborted)
        .expect("aborted");
    assert!(
        (aborted_s - out_s).abs() < 1e-9,
        "aborted on the first state outside the box"
    );
    assert_aborted_and_stopped(&rig, aborted_s);
    let reason = rig.abort_reason();
    assert!(reason.starts_with("safety: probe at"), "{reason}");
    assert!(reason.ends_with("outside the workspace box"), "{reason}");
}

#[test]
fn an_approach_target_outside_the_workspace_box_is_never_sent_and_aborts_the_sweep() {
    // The box's top just above the planned path: the path fits, the approach 30 mm above it does not.
    let probe = Rig::planned(ControllerConfig::default());
    let top_mm = probe
        .controller
        .path()
        .expect("planned")
        .poses()
        .iter()
        .map(|p| p.translation.z)
        .fold(f64::NEG_INFINITY, f64::max);
    let mut safety = SafetyLimits::default();
    safety.workspace_max_mm[2] = top_mm + 10.0;
    let config = ControllerConfig {
        safety,
        ..ControllerConfig::default()
    };
    let mut rig = Rig::planned(config);
    let aborted_s = rig
        .run_until(5.0, |r| *r.phase() == Phase::Aborted)
        .expect("aborted");
    // In the step that set the marker reference: the first approach target is the first refused.
    assert!((0.8..=1.1).contains(&aborted_s), "aborted at {aborted_s:.2} s");
    assert_eq!(rig.phases.len(), 2, "Planning, then Aborted: {:?}", rig.phases);
    assert_aborted_and_stopped(&rig, aborted_s);
    assert!(
        robot_commands(&rig.emitted).is_empty(),
        "no motion command at all (every command is checked against the box as it is emitted)"
    );
    let reason = rig.abort_reason();
    assert!(reason.starts_with("safety: target"), "{reason}");
    assert!(reason.ends_with("outside the workspace box"), "{reason}");
}

#[test]
fn a_contact_force_that_reads_reversed_during_the_descent_aborts_naming_the_sign_setting() {
    let config = ControllerConfig::default();
    let mut rig = Rig::planned(config.clone());
    // The arm reports the reaction: a tool frame or `force_sign` set the wrong way.
    rig.arm.wrench_sign = -1.0;
    let aborted_s = rig
        .run_until(30.0, |r| *r.phase() == Phase::Aborted)
        .expect("aborted");
    let touch = rig
        .states
        .iter()
        .find(|s| s.value.wrench.force_n.z < -0.5 * config.contact_force_n)
        .expect("a reversed reading")
        .time_s;
    // Three readings in a row (the first one included).
    let readings = ((aborted_s - touch) / DT_S).round() + 1.0;
    assert!((readings - 3.0).abs() < 1e-9, "aborted on reading {readings}");
    let before_abort = &rig.phases[rig.phases.len() - 2].1;
    assert!(matches!(
        before_abort,
        Phase::Approach {
            stage: ApproachStage::Descend,
            ..
        }
    ));
    assert!(
        !rig.phases.iter().any(|(_, p)| *p == Phase::Sweep),
        "the sweep never started"
    );
    assert_aborted_and_stopped(&rig, aborted_s);
    let reason = rig.abort_reason();
    assert!(reason.contains("set `force_sign = -1`"), "{reason}");
    assert!(reason.contains("-5.0 N"), "{reason}");
    assert!(
        !rig.emitted
            .iter()
            .any(|e| matches!(e.command, Command::Compound(_))),
        "nothing compounded"
    );
}
