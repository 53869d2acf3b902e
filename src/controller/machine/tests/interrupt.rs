//! The operator's stop (SIGINT, SIGTERM): the robot stops in the step that takes it, the probe is
//! retracted in free space, and the sweep ends as interrupted, whatever else happens meanwhile.

use nalgebra::{Translation3, Vector3};

use super::super::{Command, Event, INTERRUPT_RETRACT_S, Phase};
use super::script::{Motion, Rig, distance_mm, robot_commands};
use crate::controller::ControllerConfig;

fn interrupt(by: &str) -> Event {
    Event::Interrupt { by: by.to_string() }
}

#[test]
fn an_interrupt_mid_sweep_stops_the_robot_at_once_retracts_the_probe_and_ends_interrupted() {
    let config = ControllerConfig::default();
    let mut rig = Rig::sweeping(config.clone());
    rig.ultrasound_online = true;
    rig.run_for(2.0);
    let interrupted_s = rig.now_s();
    let here = rig.states.last().expect("states").value.base_from_probe;
    let before_interrupt = rig.emitted.len();
    let commands = rig.feed(interrupt("SIGINT"));
    assert!(
        matches!(commands.first(), Some(Command::StopRobot)),
        "the first command is the stop: {commands:?}"
    );
    assert_eq!(*rig.phase(), Phase::Stopping);
    // A motion of the object meanwhile changes nothing: the sweep ends.
    rig.motions.push(Motion::shift(
        interrupted_s + 0.1,
        0.5,
        Vector3::new(0.0, 15.0, 0.0),
    ));
    let ended_s = rig
        .run_until(interrupted_s + 5.0, |r| r.controller.finished())
        .expect("ended within 5 s");
    assert_eq!(rig.abort_reason(), "interrupted by SIGINT");
    assert_eq!(rig.controller.log().interrupted_by.as_deref(), Some("SIGINT"));
    assert_eq!(*rig.phase(), Phase::Aborted);
    assert!(
        rig.controller.log().motions.is_empty(),
        "no halt after the interrupt"
    );

    // Only free moves to 30 mm up the probe axis from where it was, and the probe got there.
    let up = here * Translation3::new(0.0, 0.0, -config.approach_height_mm);
    let retract = robot_commands(&rig.emitted[before_interrupt..]);
    assert!(!retract.is_empty());
    for (e, c) in &retract {
        assert_eq!(c.contact_force_n, None, "{:.2} s: free move", e.time_s);
        assert!(distance_mm(&c.base_from_probe, &up) < 1e-9, "{:.2} s", e.time_s);
    }
    let last = rig.states.last().expect("states").value.base_from_probe;
    assert!(distance_mm(&last, &up) <= config.position_tolerance_mm);
    let retract_s = ended_s - interrupted_s;
    assert!(
        (0.7..=0.9).contains(&retract_s),
        "30 mm at 40 mm/s took {retract_s:.2} s"
    );
    // Frames after the interrupt are recorded, not compounded.
    let late = rig
        .recorded()
        .into_iter()
        .filter(|f| f.time_s > interrupted_s + 1e-9)
        .collect::<Vec<_>>();
    assert!(
        !late.is_empty() && late.iter().all(|f| !f.compounded),
        "{} late frames",
        late.len()
    );
}

#[test]
fn an_interrupt_while_planning_ends_the_sweep_at_once() {
    let mut rig = Rig::new(ControllerConfig::default());
    rig.run_for(0.2);
    let commands = rig.feed(interrupt("SIGTERM"));
    assert!(
        matches!(commands.as_slice(), [Command::StopRobot, ..]),
        "{commands:?}"
    );
    assert_eq!(*rig.phase(), Phase::Aborted);
    assert_eq!(rig.abort_reason(), "interrupted by SIGTERM");
    assert!(robot_commands(&rig.emitted).is_empty(), "nothing moved");
}

#[test]
fn an_interrupt_whose_retract_the_robot_does_not_carry_out_ends_after_the_retract_time() {
    let mut rig = Rig::sweeping(ControllerConfig::default());
    rig.run_for(1.0);
    let interrupted_s = rig.now_s();
    rig.feed(interrupt("SIGINT"));
    // The arm goes silent: no state, so no retract progress.
    rig.robot_online = false;
    let ended_s = rig
        .run_until(interrupted_s + 2.0 * INTERRUPT_RETRACT_S, |r| {
            r.controller.finished()
        })
        .expect("ended");
    let waited = ended_s - interrupted_s;
    assert!(
        (INTERRUPT_RETRACT_S..=INTERRUPT_RETRACT_S + 0.02).contains(&waited),
        "ended {waited:.2} s after the interrupt"
    );
    let reason = rig.abort_reason();
    assert!(
        reason.starts_with("interrupted by SIGINT; the probe was not retracted: not done within 10 s"),
        "{reason}"
    );
    // A second interrupt after the end changes nothing.
    assert!(rig.feed(interrupt("SIGINT")).is_empty());
}
