//! Planning, the approach and the end of the sweep, undisturbed.

use marus_drivers::{ControlMode, Stamped};
use nalgebra::Translation3;

use super::super::{ApproachStage, Command, Event, Phase};
use super::script::{DT_S, Rig, distance_mm, robot_commands, stops, twin};
use crate::controller::ControllerConfig;

fn approach(stage: ApproachStage) -> impl Fn(&Phase) -> bool {
    move |p| matches!(p, Phase::Approach { stage: s, .. } if *s == stage)
}

/// The twin's frame with the red line painted over: markers and depth as before, no line to plan from.
fn frame_without_line() -> Stamped<marus_drivers::RgbdFrame> {
    let mut frame = twin().frame.clone();
    for pixel in frame.value.rgb.pixels_mut() {
        *pixel = image::Rgb([150, 150, 150]);
    }
    frame
}

#[test]
fn planning_waits_for_the_marker_reference_then_transits_to_above_the_path_start() {
    let mut rig = Rig::planned(ControllerConfig::default());
    assert_eq!(
        *rig.phase(),
        Phase::Planning,
        "a plan alone does not move the robot"
    );
    assert!(!rig.controller.wants_camera(), "planned: no more camera frames");
    assert!(rig.emitted.is_empty(), "{:?}", rig.emitted);

    let started = rig
        .run_until(5.0, |r| *r.phase() != Phase::Planning)
        .expect("the reference is set within 5 s");
    // The monitor took the marker source's ids and found the plan's end markers among them.
    let log = rig.controller.log();
    assert_eq!(log.marker_ids, vec![0, 1, 2, 3, 4]);
    let mut ends = log.end_marker_ids.clone();
    ends.sort_unstable();
    assert_eq!(
        ends,
        vec![0, 1],
        "the scenario's first two markers are the line's ends"
    );
    // The reference is a still window of at least 0.8 s holding 10 sets of every marker.
    assert!((0.8..=1.1).contains(&started), "reference after {started:.2} s");
    let path = rig.controller.path().expect("planned").clone();
    assert_eq!(
        *rig.phase(),
        Phase::Approach {
            s_mm: path.start_mm(),
            stage: ApproachStage::Transit
        }
    );
    let sent = robot_commands(rig.since(started));
    assert_eq!(sent.len(), 1, "one command in the step that set the reference");
    let (_, command) = sent[0];
    let above_start = path.pose_at(path.start_mm()) * Translation3::new(0.0, 0.0, -30.0);
    assert!(distance_mm(&command.base_from_probe, &above_start) < 1e-9);
    assert_eq!(command.contact_force_n, None, "a free move");
    assert!((command.max_speed_mm_s - 40.0).abs() < 1e-12);
}

#[test]
fn a_frame_without_a_line_is_retried_and_the_configured_count_of_failures_aborts() {
    let config = ControllerConfig::default();
    let attempts = config.planning_attempts;
    let mut rig = Rig::new(config.clone());
    for _ in 1..attempts {
        rig.feed(Event::Camera(Box::new(frame_without_line())));
    }
    assert_eq!(
        *rig.phase(),
        Phase::Planning,
        "{} failures are retried",
        attempts - 1
    );
    assert!(rig.controller.wants_camera());
    assert!(rig.emitted.is_empty());
    rig.feed(Event::Camera(Box::new(twin().frame.clone())));
    assert!(
        rig.controller.path().is_some(),
        "a good frame after the failures plans"
    );
    assert_eq!(*rig.phase(), Phase::Planning);

    let mut rig = Rig::new(config);
    for _ in 0..attempts {
        rig.feed(Event::Camera(Box::new(frame_without_line())));
    }
    assert_eq!(*rig.phase(), Phase::Aborted);
    assert!(stops(&rig.emitted), "the abort stops the robot");
    let reason = rig.abort_reason();
    assert!(
        reason.starts_with(&format!("planning failed {attempts} times")),
        "{reason}"
    );
}

#[test]
fn the_approach_transits_in_free_space_descends_in_force_mode_and_sweeps_once_the_contact_settles() {
    let config = ControllerConfig::default();
    let mut rig = Rig::planned(config.clone());
    let sweep_s = rig
        .run_until(30.0, |r| *r.phase() == Phase::Sweep)
        .expect("the sweep starts within 30 s");
    let path = rig.controller.path().expect("planned").clone();
    let start = path.pose_at(path.start_mm());
    let above_start = start * Translation3::new(0.0, 0.0, -config.approach_height_mm);

    let transit_s = rig
        .entered(0.0, approach(ApproachStage::Transit))
        .expect("transit");
    let descend_s = rig
        .entered(0.0, approach(ApproachStage::Descend))
        .expect("descent");
    assert!(transit_s < descend_s && descend_s < sweep_s);
    assert_eq!(
        rig.phases.len(),
        4,
        "Planning, Transit, Descend, Sweep: {:?}",
        rig.phases
    );

    // Transit: free moves to above the path's start, ended within the position tolerance.
    for (e, c) in robot_commands(rig.emitted.iter().filter(|e| e.time_s < descend_s)) {
        assert_eq!(c.contact_force_n, None, "{:.2} s: free move", e.time_s);
        assert!(distance_mm(&c.base_from_probe, &above_start) < 1e-9);
    }
    let at_descent = rig
        .states
        .iter()
        .find(|s| s.time_s >= descend_s - 1e-9)
        .expect("a state at the descent");
    let off_mm = distance_mm(&at_descent.value.base_from_probe, &above_start);
    assert!(
        off_mm <= config.position_tolerance_mm,
        "descent began {off_mm:.2} mm off"
    );

    // Descent: force commands onto the path's start at the descent speed.
    let descent = robot_commands(rig.since(descend_s));
    assert!(!descent.is_empty());
    for (e, c) in &descent {
        if e.after == Phase::Sweep {
            continue;
        }
        assert_eq!(
            c.contact_force_n,
            Some(config.contact_force_n),
            "{:.2} s",
            e.time_s
        );
        assert!(distance_mm(&c.base_from_probe, &start) < 1e-9);
        assert!((c.max_speed_mm_s - config.descent_speed_mm_s).abs() < 1e-12);
    }
    // The sweep starts contact_settle_s after the first in-band force reading in force mode.
    let touch = rig
        .states
        .iter()
        .find(|s| {
            s.time_s >= descend_s
                && s.value.mode == ControlMode::DesiredForce
                && (s.value.wrench.force_n.z - config.contact_force_n).abs() <= config.contact_band_n
        })
        .expect("a touch-down")
        .time_s;
    let settled_s = sweep_s - touch;
    assert!(
        (config.contact_settle_s - 1e-9..=config.contact_settle_s + DT_S + 1e-9).contains(&settled_s),
        "sweep {settled_s:.3} s after touch-down"
    );
    // 30 mm at 8 mm/s, less what the transit's tolerance left.
    let descent_s = touch - descend_s;
    assert!((3.4..=4.0).contains(&descent_s), "descent took {descent_s:.2} s");
    assert!(
        rig.controller
            .log()
            .timeline
            .iter()
            .any(|(_, note)| note.starts_with("contact force sign confirmed")),
        "the descent confirms the force sign"
    );
    assert!(!stops(&rig.emitted));
}

#[test]
fn a_contact_force_that_leaves_the_band_while_settling_restarts_the_settle_time() {
    let config = ControllerConfig::default();
    let mut rig = Rig::planned(config.clone());
    let touch = rig
        .run_until(30.0, |r| {
            matches!(
                r.phase(),
                Phase::Approach {
                    stage: ApproachStage::Descend,
                    ..
                }
            ) && r.arm.axial_force_n() > 0.0
        })
        .expect("a touch-down within 30 s");
    rig.run_for(0.2);
    // 2.5 N off the setpoint: outside the 2 N band, still the right sign.
    rig.arm.force_override = Some(config.contact_force_n - config.contact_band_n - 0.5);
    rig.run_for(DT_S);
    let back_s = rig.now_s();
    rig.arm.force_override = None;
    let sweep_s = rig
        .run_until(back_s + 2.0, |r| *r.phase() == Phase::Sweep)
        .expect("the sweep starts after the dip");
    let after_dip = sweep_s - back_s;
    assert!(sweep_s - touch > config.contact_settle_s + 0.2);
    assert!(
        (config.contact_settle_s..=config.contact_settle_s + 2.0 * DT_S + 1e-9).contains(&after_dip),
        "sweep {after_dip:.3} s after the force came back"
    );
}

#[test]
fn the_end_of_the_path_retracts_the_probe_in_free_space_and_then_the_sweep_is_done() {
    let config = ControllerConfig::default();
    let mut rig = Rig::sweeping(config.clone());
    rig.ultrasound_online = true;
    let sweep_s = rig.now_s();
    let path = rig.controller.path().expect("planned").clone();
    let finishing_s = rig
        .run_until(sweep_s + 60.0, |r| *r.phase() == Phase::Finishing)
        .expect("the path's end within 60 s");
    let done_s = rig
        .run_until(finishing_s + 5.0, |r| *r.phase() == Phase::Done)
        .expect("done within 5 s of the end");

    // Along the path in force mode at the sweep speed (the lead lets it keep pace).
    let length_mm = path.end_mm() - path.start_mm();
    let speed = length_mm / (finishing_s - sweep_s);
    assert!(
        (9.0..=10.5).contains(&speed),
        "{speed:.2} mm/s over {length_mm:.0} mm"
    );
    for (e, c) in robot_commands(
        rig.emitted
            .iter()
            .filter(|e| e.before == Phase::Sweep && e.after == Phase::Sweep),
    ) {
        assert_eq!(
            c.contact_force_n,
            Some(config.contact_force_n),
            "{:.2} s",
            e.time_s
        );
        assert!((c.max_speed_mm_s - config.sweep_speed_mm_s).abs() < 1e-12);
    }
    let at_end = rig
        .states
        .iter()
        .find(|s| s.time_s >= finishing_s - 1e-9)
        .expect("a state at the end")
        .value
        .base_from_probe;
    let end_off = distance_mm(&at_end, &path.pose_at(path.end_mm()));
    assert!(end_off <= 1.0, "finishing {end_off:.2} mm from the path's end");

    // Retract: free moves 30 mm back along the probe axis, done once there.
    let up = at_end * Translation3::new(0.0, 0.0, -config.approach_height_mm);
    let retract = robot_commands(rig.since(finishing_s));
    assert!(!retract.is_empty());
    for (e, c) in &retract {
        assert_eq!(c.contact_force_n, None, "{:.2} s: free move", e.time_s);
        assert!(distance_mm(&c.base_from_probe, &up) < 1e-9);
    }
    let last = rig.states.last().expect("states").value.base_from_probe;
    assert!(distance_mm(&last, &up) <= config.position_tolerance_mm);
    let retract_s = done_s - finishing_s;
    assert!(
        (0.7..=0.85).contains(&retract_s),
        "30 mm at 40 mm/s took {retract_s:.2} s"
    );

    assert!(rig.controller.finished());
    assert!((rig.controller.status().progress - 1.0).abs() < 0.01);
    assert_eq!(rig.controller.log().ended_s, Some(done_s));
    assert!(!stops(&rig.emitted), "no stop in an undisturbed sweep");
    // Done hands on every frame still held back (a frame of the Done step itself comes after it).
    let before_done = rig.frames.iter().filter(|t| **t < done_s - 1e-9).count();
    assert!(before_done > 500, "{before_done} frames");
    assert_eq!(
        rig.recorded().len(),
        before_done,
        "every frame recorded by the end"
    );
    rig.run_for(0.5);
    assert!(
        rig.since(done_s + DT_S / 2.0)
            .all(|e| !matches!(e.command, Command::Robot(_))),
        "nothing moves once done"
    );
}
