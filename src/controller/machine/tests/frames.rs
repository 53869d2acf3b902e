//! B-mode frames: recorded always, compounded only while sweeping in contact, after the holdback, and
//! never when taken while the object moved; a loss of contact holds the probe in place, then approaches
//! again.

use marus_drivers::recording::SkipReason;
use nalgebra::Vector3;

use super::super::{Command, HaltCause, MAX_CONTACT_REAPPROACHES, Phase};
use super::script::{DT_S, FRAME_RATE_HZ, Motion, Rig, robot_commands, twin};
use crate::controller::ControllerConfig;

/// Acquisition times of the `Compound` commands with the time each left the controller.
fn compounded(rig: &Rig) -> Vec<(f64, f64)> {
    rig.emitted
        .iter()
        .filter_map(|e| match &e.command {
            Command::Compound(frame) => Some((frame.timestamp_s, e.time_s)),
            _ => None,
        })
        .collect()
}

#[test]
fn frames_while_sweeping_are_recorded_and_compounded_after_the_holdback_and_others_only_recorded() {
    let config = ControllerConfig::default();
    let mut rig = Rig::planned(config.clone());
    rig.ultrasound_online = true;
    let sweep_s = rig
        .run_until(30.0, |r| *r.phase() == Phase::Sweep)
        .expect("sweeping");
    rig.run_for(3.0);
    let now = rig.now_s();
    let log = rig.controller.log();
    let recorded = rig.recorded();
    // Every frame but the last holdback_s's has left as a record, compounded or not.
    let held = log.frames_received - recorded.len();
    let holdback_frames = config.holdback_s * FRAME_RATE_HZ;
    assert!(
        (held as f64 - holdback_frames).abs() <= 1.0,
        "{held} frames held back"
    );
    for frame in &recorded {
        let sweeping = frame.time_s >= sweep_s - 1e-9;
        assert_eq!(frame.compounded, sweeping, "{:.2} s", frame.time_s);
        if !sweeping {
            assert_eq!(frame.skip_reason, Some(SkipReason::NotSweeping));
        }
    }
    let compounded = compounded(&rig);
    let expected = ((now - config.holdback_s - sweep_s) * FRAME_RATE_HZ).floor();
    assert!(
        (compounded.len() as f64 - expected).abs() <= 1.0,
        "{} compounded, {expected} expected",
        compounded.len()
    );
    for (acquired, released) in &compounded {
        let held = released - acquired;
        assert!(
            (config.holdback_s - 1e-9..=config.holdback_s + DT_S + 1e-9).contains(&held),
            "held {held:.3} s"
        );
    }
    // Placed with the robot pose at the frame's own time (a state at every frame's time here).
    for e in &rig.emitted {
        let Command::Compound(frame) = &e.command else {
            continue;
        };
        let state = rig
            .states
            .iter()
            .find(|s| (s.time_s - frame.timestamp_s).abs() < 1e-9)
            .expect("a state at the frame's time");
        let expected = state.value.base_from_probe.to_homogeneous() * twin().probe_from_image;
        let err = (frame.reference_from_image - expected).abs().max();
        assert!(err < 1e-6, "{:.2} s: placed {err} mm off", frame.timestamp_s);
        assert_eq!(frame.segment, 0);
    }
    assert_eq!(log.frames_compounded, compounded.len());
}

#[test]
fn frames_between_a_motions_onset_and_its_detection_are_recorded_but_not_compounded() {
    let config = ControllerConfig::default();
    let mut rig = Rig::sweeping(config.clone());
    rig.ultrasound_online = true;
    rig.run_for(2.0);
    let start_s = rig.now_s();
    rig.motions
        .push(Motion::shift(start_s, 1.0, Vector3::new(15.0, 0.0, 0.0)));
    let halt_s = rig
        .run_until(start_s + 2.0, |r| *r.phase() == Phase::Halted(HaltCause::Motion))
        .expect("halted");
    rig.run_for(config.holdback_s + 0.1);
    let record = rig.last_halt();
    assert!(record.onset_s < halt_s);
    let recorded = rig.recorded();
    let moving: Vec<_> = recorded
        .iter()
        .filter(|f| f.time_s >= record.onset_s - 1e-9 && f.time_s < halt_s - 1e-9)
        .collect();
    let expected = (halt_s - record.onset_s) * FRAME_RATE_HZ;
    assert!(
        (moving.len() as f64 - expected).abs() <= 1.0,
        "{} frames between onset and detection, {expected:.1} expected",
        moving.len()
    );
    for frame in &moving {
        assert!(!frame.compounded, "{:.2} s", frame.time_s);
        assert_eq!(
            frame.skip_reason,
            Some(SkipReason::ObjectMoving),
            "{:.2} s",
            frame.time_s
        );
    }
    let before: Vec<_> = recorded
        .iter()
        .filter(|f| f.time_s < record.onset_s - 1e-9)
        .collect();
    assert!(before.len() >= 40, "{} frames before the onset", before.len());
    assert!(
        before.iter().all(|f| f.compounded),
        "frames before the onset are compounded"
    );
    let latest_compounded = compounded(&rig)
        .iter()
        .map(|(t, _)| *t)
        .fold(f64::NEG_INFINITY, f64::max);
    assert!(
        latest_compounded < record.onset_s,
        "nothing from the onset on is compounded"
    );
}

#[test]
fn a_contact_force_that_drops_to_zero_holds_the_probe_in_place_and_its_frames_are_not_compounded() {
    let config = ControllerConfig::default();
    let mut rig = Rig::sweeping(config.clone());
    rig.ultrasound_online = true;
    rig.run_for(2.0);
    let lost_s = rig.now_s() + DT_S;
    rig.arm.force_override = Some(0.0);
    rig.run_for(0.5);
    let regained_s = rig.now_s() + DT_S;
    let progress_at_regain = rig.controller.status().progress;
    rig.arm.force_override = None;
    rig.run_for(config.holdback_s + 1.0);
    // No halt and no abort: the robot is held where it is in force mode, so its own force control
    // presses back onto the surface, and the path does not move on without the frames.
    assert_eq!(*rig.phase(), Phase::Sweep);
    assert!(
        rig.phases.iter().all(|(t, _)| *t < lost_s),
        "no phase change: {:?}",
        rig.phases
    );
    for (e, c) in robot_commands(rig.since(lost_s)) {
        assert_eq!(
            c.contact_force_n,
            Some(config.contact_force_n),
            "{:.2} s",
            e.time_s
        );
    }
    // The first state without contact arrives one step after the loss began; the probe moves at most the
    // distance of that step and the commanded lead it had then.
    let held: Vec<_> = rig
        .states
        .iter()
        .filter(|s| s.time_s >= lost_s + DT_S && s.time_s < regained_s)
        .map(|s| s.value.base_from_probe.translation.vector)
        .collect();
    let moved_mm = held.iter().map(|p| (p - held[0]).norm()).fold(0.0, f64::max);
    assert!(
        moved_mm <= config.lead_mm + config.sweep_speed_mm_s * DT_S,
        "the probe moved {moved_mm:.2} mm without contact"
    );
    assert!(
        rig.controller.status().progress > progress_at_regain,
        "the sweep goes on once the contact is back"
    );
    let recorded = rig.recorded();
    let without: Vec<_> = recorded
        .iter()
        .filter(|f| f.time_s >= lost_s - 1e-9 && f.time_s < regained_s - 1e-9)
        .collect();
    assert!(
        (12..=13).contains(&without.len()),
        "{} frames in the 0.5 s without contact",
        without.len()
    );
    for frame in &without {
        assert!(!frame.compounded);
        assert_eq!(frame.skip_reason, Some(SkipReason::NoContact));
        assert_eq!(frame.contact_force_n, Some(0.0));
    }
    let after: Vec<_> = recorded
        .iter()
        .filter(|f| f.time_s >= regained_s - 1e-9)
        .collect();
    assert!(
        after.len() >= 20,
        "{} frames after the contact came back",
        after.len()
    );
    assert!(
        after.iter().all(|f| f.compounded),
        "compounding resumes with the contact"
    );
}

#[test]
fn a_contact_that_does_not_come_back_is_approached_again_at_its_place_and_after_three_times_the_sweep_ends() {
    let config = ControllerConfig::default();
    let mut rig = Rig::sweeping(config.clone());
    rig.run_for(1.0);
    for attempt in 1..=MAX_CONTACT_REAPPROACHES {
        let lost_s = rig.now_s() + DT_S;
        let progress = rig.controller.status().progress;
        rig.arm.force_override = Some(0.0);
        let reapproach_s = rig
            .run_until(lost_s + 5.0, |r| matches!(r.phase(), Phase::Approach { .. }))
            .expect("approached again");
        let waited_s = reapproach_s - lost_s;
        assert!(
            (config.contact_regain_s..config.contact_regain_s + 2.0 * DT_S + 1e-9).contains(&waited_s),
            "attempt {attempt}: approached again {waited_s:.3} s after the loss"
        );
        // Lifted without force, along the probe axis.
        let first = robot_commands(rig.since(reapproach_s - 1e-9))
            .first()
            .map(|(_, c)| (*c).clone())
            .expect("a lift command");
        assert_eq!(first.contact_force_n, None);
        rig.arm.force_override = None;
        rig.run_until(reapproach_s + 30.0, |r| *r.phase() == Phase::Sweep)
            .expect("sweeping again");
        let again = rig.controller.status().progress;
        assert!(
            (again - progress).abs() < 0.02,
            "attempt {attempt}: resumed at progress {again:.3}, lost at {progress:.3}"
        );
        rig.run_for(0.5);
    }
    rig.arm.force_override = Some(0.0);
    rig.run_until(rig.now_s() + 5.0, |r| *r.phase() == Phase::Aborted)
        .expect("the sweep ends");
    let reason = rig.abort_reason();
    assert!(
        reason.starts_with("contact lost: the force stayed out of 5.0 +- 2.0 N for 2.0 s")
            && reason.ends_with("after 3 re-approaches"),
        "{reason}"
    );
}
