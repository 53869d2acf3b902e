//! Device faults (the table's first rows): the response depends on the role and the kind of fault only.

use marus_pipeline::CameraIntrinsics;
use nalgebra::Isometry3;

use super::super::{Command, DeviceRole, Event, FaultKind, FaultResponse, Phase, SweepController};
use crate::controller::ControllerConfig;

fn controller() -> SweepController {
    SweepController::new(
        ControllerConfig::default(),
        CameraIntrinsics::azure_kinect_720p(),
        Isometry3::identity(),
        Isometry3::identity(),
    )
}

fn fault(role: DeviceRole, kind: FaultKind) -> Event {
    Event::DeviceFault {
        role,
        kind,
        message: format!("{} said {}", role.name(), kind.name()),
    }
}

fn stops(commands: &[Command]) -> bool {
    commands.iter().any(|c| matches!(c, Command::StopRobot))
}

#[test]
fn a_late_robot_state_halts_instead_of_aborting_and_repeats_are_one_record() {
    let mut c = controller();
    for i in 0..50 {
        let commands = c.step(
            fault(DeviceRole::Robot, FaultKind::Late),
            1.0 + f64::from(i) * 0.005,
        );
        assert!(!stops(&commands), "a late state is not an abort");
    }
    assert_ne!(*c.phase(), Phase::Aborted);
    assert_eq!(c.log().faults.len(), 1, "{:?}", c.log().faults);
    let record = &c.log().faults[0];
    assert_eq!(record.count, 50);
    assert_eq!(record.response, FaultResponse::HaltWhileStale);
    assert!((record.time_s - 1.0).abs() < 1e-12 && (record.last_s - 1.245).abs() < 1e-9);
    // Two seconds later the same fault is a new record: the report shows both gaps.
    c.step(fault(DeviceRole::Robot, FaultKind::Late), 3.5);
    assert_eq!(c.log().faults.len(), 2);
    assert!(c.log().abort_reason.is_none());
}

#[test]
fn malformed_or_late_source_messages_are_skipped() {
    let mut c = controller();
    for role in [DeviceRole::Ultrasound, DeviceRole::Camera, DeviceRole::Markers] {
        for kind in [FaultKind::Malformed, FaultKind::Late] {
            let commands = c.step(fault(role, kind), 2.0);
            assert!(!stops(&commands), "{role:?} {kind:?}");
        }
    }
    assert_ne!(*c.phase(), Phase::Aborted);
    assert_eq!(c.log().faults.len(), 6);
    assert!(
        c.log()
            .faults
            .iter()
            .all(|f| f.response == FaultResponse::Skipped)
    );
}

#[test]
fn a_lost_source_or_a_refused_command_stops_the_robot_and_says_which() {
    for (event, role) in [
        (fault(DeviceRole::Camera, FaultKind::Disconnected), "camera"),
        (fault(DeviceRole::Robot, FaultKind::Refused), "robot"),
        (fault(DeviceRole::Robot, FaultKind::DeviceStop), "robot"),
        (fault(DeviceRole::Markers, FaultKind::Io), "markers"),
        (
            Event::CommandFailed {
                kind: FaultKind::Late,
                message: "the setpoint was not delivered".into(),
            },
            "robot",
        ),
    ] {
        let mut c = controller();
        let commands = c.step(event, 4.0);
        assert!(stops(&commands), "{role}: the robot is stopped");
        assert_eq!(*c.phase(), Phase::Aborted);
        let reason = c.log().abort_reason.clone().unwrap_or_default();
        assert!(reason.starts_with(&format!("{role} fault")), "{reason}");
        assert_eq!(c.log().faults[0].response, FaultResponse::Aborted);
    }
}

#[test]
fn the_time_limit_aborts_naming_it() {
    let mut c = controller();
    let commands = c.step(Event::TimeLimit { limit_s: 900.0 }, 900.5);
    assert!(stops(&commands));
    let reason = c.log().abort_reason.clone().unwrap_or_default();
    assert!(reason.contains("900 s"), "{reason}");
}

#[test]
fn a_dropped_ultrasound_connection_is_left_to_the_frame_watchdog_instead_of_aborting() {
    let mut c = controller();
    let commands = c.step(fault(DeviceRole::Ultrasound, FaultKind::Disconnected), 4.0);
    assert!(!stops(&commands), "no stop for the connection itself");
    assert_ne!(*c.phase(), Phase::Aborted);
    assert_eq!(c.log().faults[0].response, FaultResponse::HaltWhileSilent);
    assert!(c.log().abort_reason.is_none());
}
