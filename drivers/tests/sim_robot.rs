//! The simulated arm: limits, reaching, admittance on flat and curved tops, refusals, stop, force cap.
#![allow(clippy::unwrap_used, missing_docs)]

mod sim_support;

use marus_drivers::sim::Scenario;
use marus_drivers::sim::scenario::{MotionSpec, PhantomSpec, PoseSpec};
use marus_drivers::{ControlMode, DeviceError, RobotArm, RobotState, SafetyViolation, Stamped};
use nalgebra::{Point3, UnitQuaternion, Vector3};
use sim_support::{along_normal, command, down_at, record_states, run_command, twin, twin_with_home};

fn position(s: &Stamped<RobotState>) -> Vector3<f64> {
    s.value.base_from_probe.translation.vector
}

/// Largest speed and acceleration from finite differences of the 200 Hz states.
fn measured_max_speed_and_accel(states: &[Stamped<RobotState>]) -> (f64, f64) {
    let mut max_speed: f64 = 0.0;
    let mut max_accel: f64 = 0.0;
    for w in states.windows(3) {
        let dt = w[1].time_s - w[0].time_s;
        let v1 = (position(&w[1]) - position(&w[0])) / dt;
        let v2 = (position(&w[2]) - position(&w[1])) / dt;
        max_speed = max_speed.max(v1.norm()).max(v2.norm());
        max_accel = max_accel.max(((v2 - v1) / dt).norm());
    }
    (max_speed, max_accel)
}

#[test]
fn a_move_respects_speed_and_acceleration_limits_and_reaches_the_target() {
    let mut devices = twin(Scenario::default());
    let start = devices.handle.base_from_probe();
    let target_position = start.translation.vector + Vector3::new(-150.0, -100.0, 80.0);
    let turn = UnitQuaternion::from_axis_angle(&Vector3::z_axis(), 0.5);
    let mut target = start;
    target.translation.vector = target_position;
    target.rotation = turn * start.rotation;
    let states = run_command(&mut devices, target, None, 100.0, 3.5);
    let (max_speed, max_accel) = measured_max_speed_and_accel(&states);
    // 195.2 mm at 100 mm/s with 500 mm/s² ramps: about 2.15 s.
    assert!(
        max_speed <= 100.0 * 1.0005 && max_speed > 99.0,
        "max speed {max_speed:.3} mm/s"
    );
    assert!(
        max_accel <= 500.0 * 1.0005 && max_accel > 400.0,
        "max acceleration {max_accel:.1} mm/s²"
    );
    let reached = states
        .iter()
        .find(|s| (position(s) - target_position).norm() < 0.01)
        .map(|s| s.time_s)
        .unwrap();
    eprintln!(
        "move: max speed {max_speed:.3} mm/s, max accel {max_accel:.1} mm/s², within 0.01 mm after {reached:.3} s"
    );
    assert!(reached < 2.3, "reached within 0.01 mm after {reached:.3} s");
    let last = states.last().unwrap();
    assert!((position(last) - target_position).norm() < 1e-6);
    assert!(last.value.base_from_probe.rotation.angle_to(&target.rotation) < 1e-6);
    // Angular speed limit 1 rad/s: 0.5 rad takes more than 0.5 s.
    let angular_speeds = states.windows(2).map(|w| {
        w[0].value
            .base_from_probe
            .rotation
            .angle_to(&w[1].value.base_from_probe.rotation)
            / (w[1].time_s - w[0].time_s)
    });
    let max_angular = angular_speeds.fold(0.0, f64::max);
    assert!(max_angular <= 1.0005, "angular speed {max_angular:.4} rad/s");
    assert!(
        states
            .iter()
            .all(|s| s.value.mode == ControlMode::Position && !s.value.halted)
    );
}

#[test]
fn states_are_published_at_200_hz_with_their_time() {
    let mut devices = twin(Scenario::default());
    let states = record_states(&mut devices, 1.0);
    assert_eq!(states.len(), 200);
    for w in states.windows(2) {
        assert!((w[1].time_s - w[0].time_s - 0.005).abs() < 1e-9);
    }
    assert!((states.last().unwrap().time_s - 1.0).abs() < 1e-9);
}

/// Presses with 5 N at `xy` (object frame) along the surface normal; returns (time from first contact
/// until the force stays within ±0.5 N of 5 N, final force, final indentation).
fn press(scenario: Scenario, xy: (f64, f64)) -> (f64, f64, f64, Vector3<f64>) {
    let base_from_object = scenario.base_from_object_initial();
    let phantom = scenario.phantom_shape();
    let contact = phantom.top_point(nalgebra::Point2::new(xy.0, xy.1));
    let normal =
        base_from_object.rotation * phantom.top_normal(nalgebra::Point2::new(xy.0, xy.1)).into_inner();
    let on_surface = base_from_object * contact;
    let target = along_normal(on_surface, normal, base_from_object.rotation * Vector3::x());
    let mut start = target;
    start.translation.vector += normal * 20.0;
    let mut devices = twin_with_home(scenario, start);
    let states = run_command(&mut devices, target, Some(5.0), 30.0, 4.0);
    let first_contact = states
        .iter()
        .find(|s| s.value.wrench.force_n.z > 0.05)
        .unwrap()
        .time_s;
    let last_outside = states
        .iter()
        .rposition(|s| (s.value.wrench.force_n.norm() - 5.0).abs() > 0.5)
        .unwrap();
    let settle = states[last_outside + 1].time_s - first_contact;
    let last = states.last().unwrap();
    (
        settle,
        last.value.wrench.force_n.z,
        devices.handle.indentation_mm(),
        last.value.wrench.force_n,
    )
}

#[test]
fn the_admittance_settles_at_5_n_on_flat_and_curved_tops() {
    let flat = Scenario::default();
    let (settle, force, indentation, wrench) = press(flat, (20.0, 3.0));
    eprintln!("flat: settle {settle:.3} s, force {force:.4} N, indentation {indentation:.4} mm");
    assert!(settle < 0.6, "flat: settled within ±0.5 N after {settle:.3} s");
    assert!((force - 5.0).abs() < 0.01, "flat: {force:.4} N");
    assert!(
        (indentation - 5.0 / 1.5).abs() < 0.01,
        "flat: {indentation:.3} mm"
    );
    assert!(wrench.xy().norm() < 1e-6);

    let curved = Scenario {
        phantom: PhantomSpec {
            top_radius_mm: 80.0,
            ..PhantomSpec::default()
        },
        ..Scenario::default()
    };
    // 35 mm off the crest the surface is tilted by 26 degrees.
    let (settle, force, indentation, wrench) = press(curved, (-40.0, 35.0));
    eprintln!("curved: settle {settle:.3} s, force {force:.4} N, indentation {indentation:.4} mm");
    assert!(settle < 0.6, "curved: settled within ±0.5 N after {settle:.3} s");
    assert!((force - 5.0).abs() < 0.01, "curved: {force:.4} N");
    assert!(
        (indentation - 5.0 / 1.5).abs() < 0.01,
        "curved: {indentation:.3} mm"
    );
    assert!(
        wrench.xy().norm() < 1e-6,
        "the probe is along the normal: no side force"
    );
}

#[test]
fn the_force_holds_while_sliding_over_a_tilted_top() {
    // The block is pitched 4 degrees: along x the surface rises 0.7 mm per 10 mm.
    let scenario = Scenario {
        object: PoseSpec {
            position_mm: [600.0, 0.0, 150.0],
            rpy_deg: [0.0, 4.0, 0.0],
        },
        ..Scenario::default()
    };
    let base_from_object = scenario.base_from_object_initial();
    let start = base_from_object * Point3::new(-100.0, 0.0, 0.0);
    let mut devices = twin_with_home(scenario, down_at(start + Vector3::new(0.0, 0.0, 10.0)));
    run_command(&mut devices, down_at(start), Some(5.0), 30.0, 2.0);
    let end = base_from_object * Point3::new(100.0, 0.0, 0.0);
    let states = run_command(&mut devices, down_at(end), Some(5.0), 10.0, 19.0);
    let forces: Vec<f64> = states.iter().map(|s| s.value.wrench.force_n.norm()).collect();
    let (low, high) = forces
        .iter()
        .fold((f64::MAX, 0.0f64), |(l, h), f| (l.min(*f), h.max(*f)));
    eprintln!("sliding: force {low:.3}..{high:.3} N");
    assert!(
        low > 4.5 && high < 5.5,
        "force between {low:.3} and {high:.3} N while sliding at 10 mm/s"
    );
    let travelled = (position(states.last().unwrap()) - start.coords).xy().norm();
    assert!(travelled > 185.0, "travelled {travelled:.1} mm");
}

#[test]
fn commands_outside_the_envelope_are_refused_and_change_nothing() {
    let mut devices = twin(Scenario::default());
    let home = devices.handle.base_from_probe();
    let refused = |result: Result<(), DeviceError>| match result {
        Err(DeviceError::Refused { violation, .. }) => violation,
        other => panic!("expected a refusal, got {other:?}"),
    };
    let outside = down_at(Point3::new(1500.0, 0.0, 300.0));
    assert!(matches!(
        refused(devices.robot.command(&command(outside, None, 50.0))),
        SafetyViolation::Workspace { .. }
    ));
    assert!(matches!(
        refused(devices.robot.command(&command(home, Some(30.0), 50.0))),
        SafetyViolation::Force { .. }
    ));
    assert!(matches!(
        refused(devices.robot.command(&command(home, None, 400.0))),
        SafetyViolation::Speed { .. }
    ));
    let mut nan = home;
    nan.translation.vector.x = f64::NAN;
    assert_eq!(
        refused(devices.robot.command(&command(nan, None, 50.0))),
        SafetyViolation::NonFinite
    );
    assert!(matches!(
        devices.robot.command(&command(home, None, 0.0)),
        Err(DeviceError::Protocol { .. })
    ));
    let states = record_states(&mut devices, 1.0);
    assert!(
        states
            .iter()
            .all(|s| (position(s) - home.translation.vector).norm() == 0.0)
    );
}

#[test]
fn stop_halts_within_the_braking_distance_and_holds() {
    let mut devices = twin(Scenario::default());
    let home = devices.handle.base_from_probe();
    let far = down_at(Point3::from(
        home.translation.vector + Vector3::new(-300.0, 0.0, 0.0),
    ));
    run_command(&mut devices, far, None, 100.0, 1.0);
    let moving = devices.handle.probe_velocity_mm_s().norm();
    assert!((moving - 100.0).abs() < 1e-6);
    let at_stop = devices.handle.base_from_probe().translation.vector;
    devices.robot.stop().unwrap();
    let states = record_states(&mut devices, 2.0);
    let last = states.last().unwrap();
    assert!(last.value.halted && last.value.mode == ControlMode::Position);
    let braking = (position(last) - at_stop).norm();
    eprintln!("stop: braked over {braking:.3} mm");
    // v² / (2 a) at the 1500 mm/s² stop deceleration: 3.33 mm.
    assert!(
        braking <= 100.0 * 100.0 / (2.0 * 1500.0) + 0.2,
        "braked over {braking:.3} mm"
    );
    let still = states
        .iter()
        .position(|s| (position(s) - position(last)).norm() < 1e-9)
        .unwrap();
    assert!(
        states[still].time_s - 1.0 < 0.08,
        "still {:.3} s after stop",
        states[still].time_s - 1.0
    );
    // A new command releases the halt.
    devices.robot.command(&command(home, None, 50.0)).unwrap();
    let states = record_states(&mut devices, 2.1);
    assert!(!states.last().unwrap().value.halted);
}

#[test]
fn the_arm_halts_itself_when_the_object_pushes_past_the_force_cap() {
    // The block rises 30 mm in 0.3 s under a probe pressing with 5 N and backing off at most at its
    // commanded 30 mm/s: the indentation grows by about 20 mm, 5 + 1.5 * 20 = 35 N > the 25 N cap.
    let scenario = Scenario {
        motions: vec![MotionSpec {
            at_progress: 0.5,
            translate_mm: [0.0, 0.0, 30.0],
            duration_s: 0.3,
            ..MotionSpec::default()
        }],
        ..Scenario::default()
    };
    let on_top = Point3::new(600.0, 0.0, 150.0);
    let mut devices = twin_with_home(scenario, down_at(on_top + Vector3::new(0.0, 0.0, 5.0)));
    run_command(&mut devices, down_at(on_top), Some(5.0), 30.0, 1.5);
    assert!((devices.handle.contact_force_n() - 5.0).abs() < 0.05);
    devices.handle.report_sweep_progress(0.5);
    let states = record_states(&mut devices, 4.0);
    assert_eq!(devices.handle.force_trips(), 1);
    let tripped = states.iter().find(|s| s.value.halted).unwrap();
    let tripped_n = tripped.value.wrench.force_n.norm();
    assert!(
        tripped_n > 25.0 && tripped_n < 27.0,
        "tripped at {tripped_n:.2} N"
    );
}
