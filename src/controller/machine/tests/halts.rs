//! Halting the sweep (object motion, markers lost, a stale robot state), resuming it, and the aborts that
//! end a halt.

use marus_pipeline::registration::Decision;
use nalgebra::{Isometry3, Point3, Translation3, Vector3};

use super::super::{ApproachStage, Command, HaltCause, Phase};
use super::script::{DT_S, MARKER_RATE_HZ, Motion, Rig, distance_mm, robot_commands, stops, twin};
use crate::controller::ControllerConfig;

fn halted(cause: HaltCause) -> impl Fn(&Phase) -> bool {
    move |p| *p == Phase::Halted(cause)
}

/// A rig sweeping for `into_sweep_s`.
fn mid_sweep(config: ControllerConfig, into_sweep_s: f64) -> Rig {
    let mut rig = Rig::sweeping(config);
    rig.run_for(into_sweep_s);
    rig
}

/// The markers' centroid in the camera frame (what a motion turns about).
fn marker_centroid() -> Point3<f64> {
    let markers = &twin().markers_camera_mm;
    Point3::from(markers.iter().map(|p| p.coords).sum::<Vector3<f64>>() / markers.len() as f64)
}

/// Asserts the rig halted for `cause` in one step that stopped the robot, and that no motion command
/// left the controller from then until `until_s`.
fn assert_halted_still(rig: &Rig, halt_s: f64, until_s: f64) {
    let at_halt = rig.emitted.iter().filter(|e| (e.time_s - halt_s).abs() < 1e-9);
    assert!(stops(at_halt), "the halting step stops the robot");
    let moves = robot_commands(
        rig.emitted
            .iter()
            .filter(|e| e.time_s > halt_s - 1e-9 && e.time_s < until_s - 1e-9),
    )
    .into_iter()
    .filter(|(e, _)| matches!(e.after, Phase::Halted(_)))
    .count();
    assert_eq!(moves, 0, "no motion command while halted");
}

#[test]
fn a_motion_of_an_end_marker_halts_the_sweep_and_stops_the_robot() {
    let mut rig = mid_sweep(ControllerConfig::default(), 3.0);
    let start_s = rig.now_s();
    // 15 mm at 15 mm/s along the camera's x: both end markers move.
    rig.motions
        .push(Motion::shift(start_s, 1.0, Vector3::new(15.0, 0.0, 0.0)));
    let halt_s = rig
        .run_until(start_s + 2.0, |r| *r.phase() == Phase::Halted(HaltCause::Motion))
        .expect("halted within 2 s of the motion");
    // Detected once the 3-set mean of an end marker is 5 mm off: (5 mm / 15 mm/s) + one set interval.
    let latency = halt_s - start_s;
    assert!(
        (0.33..=0.45).contains(&latency),
        "detected {latency:.3} s after the motion began"
    );
    let record = rig.last_halt();
    assert_eq!(record.cause, HaltCause::Motion);
    // The onset is the last set whose mean was within 2 mm of the reference.
    let onset_late = record.onset_s - start_s;
    assert!(
        (0.0..=0.2).contains(&onset_late),
        "onset {onset_late:.3} s after the true start"
    );
    assert!((record.detected_s - halt_s).abs() < 1e-9);
    // The breakpoint is the progress at the onset, not at the detection.
    let at_onset = rig
        .controller
        .log()
        .executed
        .iter()
        .rev()
        .find(|s| s.time_s <= record.onset_s)
        .expect("a sample before the onset")
        .s_mm;
    assert!((record.breakpoint_mm - at_onset).abs() < 1e-9);
    let at_halt = rig.controller.log().executed.last().expect("samples").s_mm;
    assert!(
        at_halt - record.breakpoint_mm > 1.5,
        "the probe went on {:.1} mm",
        at_halt - record.breakpoint_mm
    );
    rig.run_for(1.0);
    assert_eq!(
        *rig.phase(),
        Phase::Halted(HaltCause::Motion),
        "still moving: halted"
    );
    assert_halted_still(&rig, halt_s, rig.now_s());
    let still_mm = distance_mm(
        &rig.states.last().expect("states").value.base_from_probe,
        &rig.states
            .iter()
            .find(|s| s.time_s > halt_s)
            .expect("a state after the halt")
            .value
            .base_from_probe,
    );
    assert!(still_mm < 1e-9, "the arm moved {still_mm} mm while halted");
}

#[test]
fn a_still_object_after_a_motion_is_re_registered_and_the_sweep_resumes_before_the_breakpoint_in_a_new_segment()
 {
    let config = ControllerConfig::default();
    let mut rig = mid_sweep(config.clone(), 3.0);
    let initial_path = rig.controller.path().expect("planned").clone();
    let start_s = rig.now_s();
    let motion = Motion {
        angle_rad: 3f64.to_radians(),
        centre_mm: marker_centroid(),
        ..Motion::shift(start_s, 0.5, Vector3::new(12.0, -6.0, 0.0))
    };
    rig.motions.push(motion.clone());
    let halt_s = rig
        .run_until(start_s + 1.0, |r| *r.phase() == Phase::Halted(HaltCause::Motion))
        .expect("halted");
    let resume_s = rig
        .run_until(start_s + 10.0, |r| matches!(r.phase(), Phase::Approach { .. }))
        .expect("resumed within 10 s");
    assert_halted_still(&rig, halt_s, resume_s);
    // A 1 s still window after the motion, then 0.5 s more of stillness before it is used.
    let waited = resume_s - (start_s + motion.duration_s);
    assert!(
        (1.3..=1.6).contains(&waited),
        "re-registered {waited:.2} s after the motion ended"
    );

    let record = rig.last_halt();
    assert_eq!(record.decision, Some(Decision::Resume));
    let e_mc = record.e_mc_mm.expect("an e_mc");
    assert!(e_mc < 0.5, "exact markers fit to {e_mc:.3} mm");
    assert_eq!(
        *rig.phase(),
        Phase::Approach {
            s_mm: record.breakpoint_mm - config.resume_overlap_mm,
            stage: ApproachStage::Lift
        }
    );
    // The path and the segment's correction follow the true motion (taken to the base frame).
    let b = twin().base_from_camera;
    let motion_base = b * motion.full() * b.inverse();
    let moved = rig.controller.path().expect("a path").clone();
    let path_err = initial_path
        .poses()
        .iter()
        .zip(moved.poses())
        .map(|(before, after)| distance_mm(&(motion_base * before), after))
        .fold(0.0, f64::max);
    assert!(
        path_err < 0.5,
        "re-registered path {path_err:.3} mm off the true one"
    );
    let corrections: Vec<_> = rig
        .since(resume_s)
        .filter_map(|e| match &e.command {
            Command::SetSegmentCorrection {
                segment,
                reference_from_segment,
            } => Some((*segment, *reference_from_segment)),
            _ => None,
        })
        .collect();
    assert_eq!(corrections.len(), 1, "one new segment");
    let (segment, correction) = corrections[0];
    assert_eq!(segment, 1);
    let expected: Isometry3<f64> = twin().object_from_base * motion_base.inverse();
    let probe = Point3::from(moved.pose_at(record.breakpoint_mm).translation.vector);
    let corr_err = (correction * probe - expected * probe).norm();
    assert!(
        corr_err < 0.5,
        "the correction maps the resumed path {corr_err:.3} mm off"
    );

    // Lift off along the probe axis first (free), then re-approach the moved path and sweep segment 1.
    let here = rig.states.last().expect("states").value.base_from_probe;
    let lift = robot_commands(rig.since(resume_s));
    let (_, first) = lift.first().expect("a lift command");
    assert_eq!(first.contact_force_n, None);
    let up = here * Translation3::new(0.0, 0.0, -config.approach_height_mm);
    assert!(distance_mm(&first.base_from_probe, &up) < 1e-6);
    let sweep_s = rig
        .run_until(resume_s + 20.0, |r| *r.phase() == Phase::Sweep)
        .expect("sweeping again within 20 s");
    let stages: Vec<_> = rig
        .phases
        .iter()
        .filter(|(t, _)| *t >= resume_s)
        .map(|(_, p)| p.clone())
        .collect();
    assert!(
        matches!(
            stages.as_slice(),
            [
                Phase::Approach {
                    stage: ApproachStage::Lift,
                    ..
                },
                Phase::Approach {
                    stage: ApproachStage::Transit,
                    ..
                },
                Phase::Approach {
                    stage: ApproachStage::Descend,
                    ..
                },
                Phase::Sweep
            ]
        ),
        "{stages:?}"
    );
    let s_resume = record.breakpoint_mm - config.resume_overlap_mm;
    let on_path = distance_mm(
        &rig.states.last().expect("states").value.base_from_probe,
        &moved.pose_at(s_resume),
    );
    assert!(
        on_path < 1.0,
        "sweep resumed {on_path:.2} mm from the moved path's resume point"
    );
    assert_eq!(rig.controller.status().segment, 1);
    assert!(sweep_s > resume_s);
}

#[test]
fn markers_hidden_for_the_monitors_timeout_halt_the_sweep_and_their_return_resumes_it() {
    let mut rig = mid_sweep(ControllerConfig::default(), 2.0);
    // Three of five hidden: the two in view cannot reveal every rigid motion.
    rig.hidden = vec![2, 3, 4];
    let hidden_s = rig.now_s();
    let halt_s = rig
        .run_until(hidden_s + 2.0, |r| {
            *r.phase() == Phase::Halted(HaltCause::MarkersLost)
        })
        .expect("halted");
    let record = rig.last_halt();
    let unseen = halt_s - record.onset_s;
    assert!(
        (0.5..=0.5 + 1.0 / MARKER_RATE_HZ + DT_S).contains(&unseen),
        "halted after {unseen:.3} s unseen"
    );
    assert!(record.onset_s <= hidden_s + 1e-9 && hidden_s - record.onset_s <= 1.0 / MARKER_RATE_HZ + DT_S);
    rig.run_for(1.0);
    rig.hidden.clear();
    let back_s = rig.now_s();
    let resume_s = rig
        .run_until(back_s + 5.0, |r| matches!(r.phase(), Phase::Approach { .. }))
        .expect("resumed");
    assert_halted_still(&rig, halt_s, resume_s);
    // 1 s of observations of the returned markers, then the 0.5 s settle.
    let waited = resume_s - back_s;
    assert!(
        (1.3..=1.45).contains(&waited),
        "resumed {waited:.2} s after the markers came back"
    );
    assert!(matches!(
        rig.phase(),
        Phase::Approach {
            stage: ApproachStage::Lift,
            ..
        }
    ));
    let correction = rig
        .since(resume_s)
        .find_map(|e| match &e.command {
            Command::SetSegmentCorrection {
                segment: 1,
                reference_from_segment,
            } => Some(*reference_from_segment),
            _ => None,
        })
        .expect("segment 1");
    // Nothing moved: segment 1 is corrected by the start's object frame alone.
    let p = Point3::from(rig.controller.path().expect("path").poses()[0].translation.vector);
    let err = (correction * p - twin().object_from_base * p).norm();
    assert!(err < 0.1, "{err:.3} mm");
}

#[test]
fn a_silent_camera_halts_the_sweep_once_every_marker_is_unseen_for_the_monitors_timeout() {
    let config = ControllerConfig::default();
    let mut rig = mid_sweep(config.clone(), 2.0);
    rig.markers_online = false;
    let silent_s = rig.now_s();
    let halt_s = rig
        .run_until(silent_s + 2.0, |r| {
            *r.phase() == Phase::Halted(HaltCause::MarkersLost)
        })
        .expect("halted");
    let record = rig.last_halt();
    // Past camera_timeout_s the controller tells the monitor of empty sets; it gives up on a marker
    // after 0.5 s.
    let unseen = halt_s - record.onset_s;
    assert!(unseen > config.camera_timeout_s);
    assert!(
        (0.5..=0.5 + DT_S + 1e-9).contains(&unseen),
        "halted after {unseen:.3} s"
    );
    assert_halted_still(&rig, halt_s, halt_s + DT_S);
}

#[test]
fn markers_out_of_view_for_the_blind_timeout_abort_the_halted_sweep() {
    let config = ControllerConfig::default();
    let mut rig = mid_sweep(config.clone(), 1.0);
    rig.hidden = vec![0, 2, 4];
    let hidden_s = rig.now_s();
    let halt_s = rig
        .run_until(hidden_s + 2.0, |r| {
            *r.phase() == Phase::Halted(HaltCause::MarkersLost)
        })
        .expect("halted");
    let aborted_s = rig
        .run_until(hidden_s + config.blind_abort_s + 2.0, |r| {
            *r.phase() == Phase::Aborted
        })
        .expect("aborted");
    let since = rig.last_halt().onset_s;
    let blind = aborted_s - since;
    assert!(
        (config.blind_abort_s..=config.blind_abort_s + DT_S + 1e-9).contains(&blind),
        "aborted after {blind:.3} s blind"
    );
    assert_halted_still(&rig, halt_s, aborted_s);
    assert!(stops(rig.since(aborted_s)));
    assert_eq!(rig.abort_reason(), "too few markers in view for 60 s");
}

#[test]
fn a_stale_robot_state_halts_the_sweep_and_a_fresh_one_lifts_the_probe_to_re_approach() {
    let config = ControllerConfig::default();
    let mut rig = mid_sweep(config.clone(), 2.0);
    rig.robot_online = false;
    let last_state_s = rig.states.last().expect("states").time_s;
    let halt_s = rig
        .run_until(last_state_s + 1.0, |r| {
            *r.phase() == Phase::Halted(HaltCause::StaleRobot)
        })
        .expect("halted");
    let age = halt_s - last_state_s;
    let limit = config.safety.max_state_age_s;
    assert!(
        (limit..=limit + DT_S + 1e-9).contains(&age),
        "halted on a {age:.3} s old state"
    );
    let s_at_halt = rig.controller.log().executed.last().expect("samples").s_mm;
    rig.run_for(0.5);
    assert_halted_still(&rig, halt_s, rig.now_s());
    let here = rig.arm.pose;
    rig.robot_online = true;
    rig.step();
    let back_s = rig.now_s();
    assert!(
        matches!(rig.phase(), Phase::Approach { stage: ApproachStage::Lift, s_mm } if (s_mm - s_at_halt).abs() < 1e-9)
    );
    let lift = robot_commands(rig.since(back_s));
    assert_eq!(lift.len(), 1);
    assert_eq!(lift[0].1.contact_force_n, None);
    let up = here * Translation3::new(0.0, 0.0, -config.approach_height_mm);
    assert!(distance_mm(&lift[0].1.base_from_probe, &up) < 1e-9);
    rig.run_until(back_s + 20.0, |r| *r.phase() == Phase::Sweep)
        .expect("sweeping again");
    assert_eq!(
        rig.controller.status().segment,
        0,
        "the object did not move: same segment"
    );
    assert!(rig.abort_reason().is_empty());
}

#[test]
fn a_robot_state_stale_for_longer_than_the_abort_time_ends_the_sweep() {
    let config = ControllerConfig::default();
    let mut rig = mid_sweep(config.clone(), 2.0);
    rig.robot_online = false;
    let last_state_s = rig.states.last().expect("states").time_s;
    let aborted_s = rig
        .run_until(last_state_s + 5.0, |r| *r.phase() == Phase::Aborted)
        .expect("aborted");
    // Stale from the first tick past max_state_age_s; aborted robot_stale_abort_s after that.
    let silent = aborted_s - last_state_s;
    let expected = config.safety.max_state_age_s + config.robot_stale_abort_s;
    assert!(
        (expected..=expected + 2.0 * DT_S + 1e-9).contains(&silent),
        "aborted after {silent:.3} s"
    );
    assert!(stops(rig.since(aborted_s)));
    assert!(
        rig.abort_reason().starts_with("no robot state for 2.0"),
        "{}",
        rig.abort_reason()
    );
}

#[test]
fn a_re_registration_that_finds_the_markers_deformed_aborts() {
    let mut rig = mid_sweep(ControllerConfig::default(), 2.0);
    let start_s = rig.now_s();
    // Two side markers slip 12 mm apart on top of the shift: no rigid motion explains it, and only one
    // marker of five may be left out.
    rig.motions.push(Motion {
        slips: vec![
            (2, Vector3::new(12.0, 0.0, 0.0)),
            (3, Vector3::new(0.0, -12.0, 0.0)),
        ],
        ..Motion::shift(start_s, 0.5, Vector3::new(10.0, 0.0, 0.0))
    });
    let aborted_s = rig
        .run_until(start_s + 10.0, |r| *r.phase() == Phase::Aborted)
        .expect("aborted");
    let record = rig.last_halt();
    assert_eq!(record.cause, HaltCause::Motion);
    assert_eq!(record.decision, Some(Decision::Abort));
    let reason = rig.abort_reason();
    assert!(reason.starts_with("re-registration rejected"), "{reason}");
    assert!(stops(rig.since(aborted_s)));
    assert!(
        rig.entered(0.0, halted(HaltCause::Motion))
            .is_some_and(|t| t < aborted_s)
    );
    assert!(
        !rig.emitted
            .iter()
            .any(|e| matches!(e.command, Command::SetSegmentCorrection { .. })),
        "no new segment"
    );
}

#[test]
fn an_object_that_does_not_come_to_rest_within_the_settle_timeout_aborts() {
    let mut rig = mid_sweep(ControllerConfig::default(), 1.0);
    let start_s = rig.now_s();
    // 20 mm back and forth every second: no 1 s window is ever still.
    for k in 0..40 {
        let sign = if k % 2 == 0 { 1.0 } else { -1.0 };
        rig.motions.push(Motion::shift(
            start_s + f64::from(k),
            0.5,
            Vector3::new(20.0 * sign, 0.0, 0.0),
        ));
    }
    let halt_s = rig
        .run_until(start_s + 2.0, |r| *r.phase() == Phase::Halted(HaltCause::Motion))
        .expect("halted");
    let aborted_s = rig
        .run_until(start_s + 40.0, |r| *r.phase() == Phase::Aborted)
        .expect("aborted");
    let waited = aborted_s - halt_s;
    assert!(
        (30.0..=30.0 + 1.0 / MARKER_RATE_HZ + DT_S).contains(&waited),
        "aborted {waited:.2} s after the halt"
    );
    assert_eq!(rig.abort_reason(), "the object did not come to rest");
    assert_halted_still(&rig, halt_s, aborted_s);
    assert_eq!(
        rig.controller.log().motions.len(),
        1,
        "one halt, not a new one per swing"
    );
}

#[test]
fn a_silent_ultrasound_stream_halts_the_sweep_and_its_return_re_approaches_in_the_same_segment() {
    let config = ControllerConfig::default();
    let mut rig = mid_sweep(config.clone(), 2.0);
    rig.ultrasound_online = false;
    let silent_from = *rig.frames.last().expect("frames while sweeping");
    let halted_s = rig
        .run_until(silent_from + 2.0, |r| {
            *r.phase() == Phase::Halted(HaltCause::UltrasoundSilent)
        })
        .expect("halted within 2 s");
    let waited = halted_s - silent_from;
    assert!(
        (config.ultrasound_timeout_s..config.ultrasound_timeout_s + 0.06).contains(&waited),
        "halted {waited:.2} s after the last frame"
    );
    assert_halted_still(&rig, halted_s, halted_s + 1.0);
    rig.run_for(1.0);
    assert_eq!(*rig.phase(), Phase::Halted(HaltCause::UltrasoundSilent));
    let breakpoint = rig.last_halt().breakpoint_mm;
    rig.ultrasound_online = true;
    let back_s = rig.now_s();
    let resumed_s = rig
        .run_until(back_s + 1.0, |r| matches!(r.phase(), Phase::Approach { .. }))
        .expect("re-approaching within 1 s of the frames' return");
    assert!(resumed_s - back_s < 0.1, "{:.2} s", resumed_s - back_s);
    let Phase::Approach { s_mm, stage } = rig.phase().clone() else {
        unreachable!()
    };
    assert_eq!(stage, ApproachStage::Lift);
    assert!(
        (s_mm - (breakpoint - config.resume_overlap_mm).max(0.0)).abs() < 1e-9,
        "{s_mm} vs {breakpoint}"
    );
    assert!(
        rig.emitted
            .iter()
            .all(|e| !matches!(e.command, Command::SetSegmentCorrection { .. })),
        "no new segment: the object did not move"
    );
}

#[test]
fn an_ultrasound_stream_silent_for_the_abort_time_ends_the_sweep() {
    let config = ControllerConfig::default();
    let mut rig = mid_sweep(config.clone(), 2.0);
    rig.ultrasound_online = false;
    let silent_from = *rig.frames.last().expect("frames while sweeping");
    let budget = config.ultrasound_timeout_s + config.ultrasound_abort_s;
    let aborted_s = rig
        .run_until(silent_from + budget + 1.0, |r| *r.phase() == Phase::Aborted)
        .expect("aborted");
    let waited = aborted_s - silent_from;
    assert!(
        (budget..budget + 0.06).contains(&waited),
        "aborted {waited:.2} s after the last frame"
    );
    assert!(
        rig.abort_reason().starts_with("no ultrasound frame for 10.5 s"),
        "{}",
        rig.abort_reason()
    );
    assert!(stops(rig.since(aborted_s - 1e-9)));
}
