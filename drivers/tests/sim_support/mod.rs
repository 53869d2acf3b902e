//! Helpers shared by the digital-twin tests.
#![allow(clippy::unwrap_used, dead_code)]

use marus_drivers::sim::robot::probe_pointing_down;
use marus_drivers::sim::{Scenario, SimDevices, SimOptions};
use marus_drivers::{RobotArm, RobotCommand, RobotState, Stamped};
use nalgebra::{Isometry3, Point3, Translation3, UnitQuaternion, Vector3};

/// A twin of `scenario` with default options.
pub fn twin(scenario: Scenario) -> SimDevices {
    SimDevices::new(scenario, SimOptions::default()).unwrap()
}

/// A twin whose probe starts at `home` (base frame).
pub fn twin_with_home(scenario: Scenario, home: Isometry3<f64>) -> SimDevices {
    let mut options = SimOptions::default();
    options.robot.home = Some(home);
    SimDevices::new(scenario, options).unwrap()
}

/// A probe pose pointing straight down at a base-frame position.
pub fn down_at(p: Point3<f64>) -> Isometry3<f64> {
    Isometry3::from_parts(Translation3::from(p.coords), probe_pointing_down())
}

/// A probe pose whose z axis is `-normal` (into the surface) and whose x axis is as close to `heading`
/// as possible, at `p`.
pub fn along_normal(p: Point3<f64>, normal: Vector3<f64>, heading: Vector3<f64>) -> Isometry3<f64> {
    let z = -normal.normalize();
    let y = z.cross(&heading).normalize();
    let x = y.cross(&z);
    let rotation = nalgebra::Rotation3::from_basis_unchecked(&[x, y, z]);
    Isometry3::from_parts(
        Translation3::from(p.coords),
        UnitQuaternion::from_rotation_matrix(&rotation),
    )
}

/// A command.
pub fn command(target: Isometry3<f64>, force_n: Option<f64>, speed_mm_s: f64) -> RobotCommand {
    RobotCommand {
        base_from_probe: target,
        contact_force_n: force_n,
        max_speed_mm_s: speed_mm_s,
    }
}

/// Advances the twin to `until_s` in 5 ms steps (the state rate) and returns every published state.
pub fn record_states(devices: &mut SimDevices, until_s: f64) -> Vec<Stamped<RobotState>> {
    let mut states = Vec::new();
    let mut t = devices.handle.time_s();
    while t < until_s - 1e-9 {
        t += 0.005;
        devices.clock.advance_to(t);
        states.push(devices.robot.latest_state().unwrap().unwrap());
    }
    states
}

/// Commands `target` and runs for `duration_s`, returning the states.
pub fn run_command(
    devices: &mut SimDevices,
    target: Isometry3<f64>,
    force_n: Option<f64>,
    speed_mm_s: f64,
    duration_s: f64,
) -> Vec<Stamped<RobotState>> {
    devices
        .robot
        .command(&command(target, force_n, speed_mm_s))
        .unwrap();
    let until = devices.handle.time_s() + duration_s;
    record_states(devices, until)
}
