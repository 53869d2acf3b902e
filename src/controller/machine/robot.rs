//! The robot: each tick's command (approach, descent in force mode, the sweep along the path, retract), the checks of every robot state (staleness, the force sign) and the safety envelope.

use marus_drivers::{ControlMode, RobotCommand, RobotState, SafetyViolation, Stamped};
use marus_pipeline::monitor::{Monitor, MonitorState};
use nalgebra::{Isometry3, Point3, Translation3, Vector3};

use super::{
    ApproachStage, Command, ExecutedSample, FORCE_SIGN_MIN_ADVANCE_MM, FORCE_SIGN_SAMPLES, HaltCause,
    MAX_CONTACT_REAPPROACHES, Phase, SweepController, ViewClearing,
};
use crate::controller::path::SweepPath;

impl SweepController {
    pub(super) fn on_tick(&mut self, now_s: f64, out: &mut Vec<Command>) {
        if self.phase == Phase::Stopping {
            if self
                .interrupted_s
                .is_some_and(|t| now_s - t > super::INTERRUPT_RETRACT_S)
            {
                let why = format!("not done within {:.0} s", super::INTERRUPT_RETRACT_S);
                self.end_interrupted(Some(&why), now_s, out);
            }
            return;
        }
        // Halted for whatever cause (a motion that carried the markers out of view included): markers
        // out of sight for too long end the sweep instead of waiting for ever.
        if matches!(self.phase, Phase::Halted(_))
            && let Some(&MonitorState::Lost { since_s, .. }) = self.monitor.as_ref().map(Monitor::state)
            && now_s - since_s > self.config.blind_abort_s
        {
            let reason = format!("too few markers in view for {:.0} s", self.config.blind_abort_s);
            self.abort(reason, now_s, out);
            return;
        }
        self.watch_frames(now_s, out);
        if let Some(last) = self.last_marker_s
            && now_s - last > self.config.camera_timeout_s
            && let Some(monitor) = self.monitor.as_mut()
        {
            let event = monitor.observe(&[], now_s);
            self.on_monitor_event(event, now_s, out);
        }
        let moving = matches!(
            self.phase,
            Phase::Approach { .. } | Phase::Sweep | Phase::Finishing
        );
        let stale = match &self.latest_state {
            Some(state) => self
                .config
                .safety
                .check_state(state, now_s)
                .is_err_and(|e| matches!(e, SafetyViolation::StaleState { .. })),
            None => moving,
        };
        if stale {
            let since = *self.stale_since_s.get_or_insert(now_s);
            if moving {
                let onset = self.latest_state.as_ref().map_or(now_s, |s| s.time_s);
                self.halt(HaltCause::StaleRobot, onset, now_s, out);
            } else if self.phase == Phase::Halted(HaltCause::StaleRobot)
                && now_s - since > self.config.robot_stale_abort_s
            {
                self.abort(format!("no robot state for {:.1} s", now_s - since), now_s, out);
            }
        }
    }

    pub(super) fn on_robot(&mut self, state: Stamped<RobotState>, now_s: f64, out: &mut Vec<Command>) {
        self.start_pose.get_or_insert(state.value.base_from_probe);
        self.poses.push(state.time_s, state.value.base_from_probe);
        self.forces
            .push_back((state.time_s, state.value.wrench.force_n.z));
        while self.forces.front().is_some_and(|(t, _)| *t < state.time_s - 10.0) {
            self.forces.pop_front();
        }
        let fresh = self.config.safety.check_state(&state, now_s);
        let position = Point3::from(state.value.base_from_probe.translation.vector);
        self.latest_state = Some(state);
        match fresh {
            Err(SafetyViolation::StaleState { .. }) => return,
            Err(violation) => {
                self.abort(format!("safety: {violation}"), now_s, out);
                return;
            }
            Ok(()) => {}
        }
        // The envelope's age and force checks do not look at where the probe is. The arm may start
        // anywhere (parked high above the box, say) and the first moves bring it in; once it has been in
        // the box, the probe outside it means it is somewhere no command sent it (pushed, a wrong tool
        // frame), and driving it back along the path would move it near the patient from a pose nobody
        // checked.
        let inside = self.config.safety.workspace().contains(&position);
        if inside && self.phase != Phase::Planning {
            self.probe_was_inside = true;
        }
        if self.probe_was_inside
            && !inside
            && !matches!(self.phase, Phase::Planning | Phase::Done | Phase::Aborted)
        {
            self.abort(
                format!(
                    "safety: probe at ({:.1}, {:.1}, {:.1}) mm is outside the workspace box",
                    position.x, position.y, position.z
                ),
                now_s,
                out,
            );
            return;
        }
        if self.stale_since_s.take().is_some() && self.phase == Phase::Halted(HaltCause::StaleRobot) {
            self.phase = Phase::Approach {
                s_mm: self.s_measured_mm,
                stage: ApproachStage::Lift,
            };
        }
        self.note_halted();
        self.drive(now_s, out);
    }

    /// Records when the robot stood still after a stop request.
    pub(super) fn note_halted(&mut self) {
        let Some(requested) = self.stop_requested_s else {
            return;
        };
        let Some(state) = &self.latest_state else { return };
        let still = state.value.halted || self.speed_mm_s().is_some_and(|v| v < 1.0);
        if still && state.time_s >= requested {
            if let Some(record) = self.log.motions.last_mut() {
                record.halted_s.get_or_insert(state.time_s);
            }
            self.stop_requested_s = None;
        }
    }

    pub(super) fn speed_mm_s(&self) -> Option<f64> {
        let (t1, p1) = self.poses.latest()?;
        let p0 = self.poses.at(t1 - 0.02, 0.0)?;
        Some((p1.translation.vector - p0.translation.vector).norm() / 0.02)
    }

    /// Sends the next motion command for the current phase (called on every fresh robot state).
    pub(super) fn drive(&mut self, now_s: f64, out: &mut Vec<Command>) {
        let Some(state) = self.latest_state.clone() else {
            return;
        };
        let Some(path) = self.path.clone() else { return };
        let here = state.value.base_from_probe;
        let tolerance_mm = self.config.position_tolerance_mm;
        let height_mm = self.config.approach_height_mm;
        let lifted = |pose: &Isometry3<f64>| pose * Translation3::new(0.0, 0.0, -height_mm);
        let reached = |target: &Isometry3<f64>| {
            (target.translation.vector - here.translation.vector).norm() <= tolerance_mm
        };
        let force = state.value.wrench.force_n.z;
        let command = match self.phase.clone() {
            Phase::Approach {
                s_mm,
                stage: ApproachStage::Lift,
            } => {
                let target = *self.lift_target.get_or_insert_with(|| lifted(&here));
                if reached(&target) {
                    self.lift_target = None;
                    self.phase = Phase::Approach {
                        s_mm,
                        stage: ApproachStage::Transit,
                    };
                    return self.drive(now_s, out);
                }
                Some(self.free_move(target))
            }
            Phase::Approach {
                s_mm,
                stage: ApproachStage::Transit,
            } => {
                let target = lifted(&path.pose_at(s_mm));
                if reached(&target) {
                    self.phase = Phase::Approach {
                        s_mm,
                        stage: ApproachStage::Descend,
                    };
                    self.contact_since_s = None;
                    self.descent_start = Some(here);
                    self.reversed_force_samples = 0;
                    return self.drive(now_s, out);
                }
                Some(self.free_move(target))
            }
            Phase::Approach {
                s_mm,
                stage: ApproachStage::Descend,
            } => {
                if let Err(reason) = self.check_force_sign(&here, force, state.time_s) {
                    self.abort(reason, now_s, out);
                    return;
                }
                let in_band = (force - self.config.contact_force_n).abs() <= self.config.contact_band_n;
                if in_band && state.value.mode == ControlMode::DesiredForce {
                    let since = *self.contact_since_s.get_or_insert(state.time_s);
                    if state.time_s - since >= self.config.contact_settle_s {
                        self.phase = Phase::Sweep;
                        self.imaging_since_s = Some(now_s);
                        self.withheld_from_s = None;
                        self.s_command_mm = s_mm;
                        self.s_measured_mm = s_mm;
                        self.last_command_s = Some(now_s);
                    }
                } else {
                    self.contact_since_s = None;
                }
                Some(RobotCommand {
                    base_from_probe: path.pose_at(s_mm),
                    contact_force_n: Some(self.config.contact_force_n),
                    max_speed_mm_s: self.config.descent_speed_mm_s,
                })
            }
            Phase::Sweep => self.sweep_command(&path, &state, now_s, out),
            Phase::Finishing => {
                let target = *self.lift_target.get_or_insert_with(|| lifted(&here));
                if reached(&target) {
                    self.lift_target = None;
                    self.phase = Phase::Done;
                    self.log.ended_s = Some(now_s);
                    self.flush_frames(out);
                    None
                } else {
                    Some(self.free_move(target))
                }
            }
            Phase::Stopping => {
                let target = *self.lift_target.get_or_insert_with(|| lifted(&here));
                if reached(&target) {
                    self.lift_target = None;
                    self.end_interrupted(None, now_s, out);
                    None
                } else {
                    Some(self.free_move(target))
                }
            }
            Phase::Halted(_) => self.view_lift(&here, &lifted, now_s),
            Phase::Planning | Phase::Done | Phase::Aborted => None,
        };
        if let Some(command) = command {
            match self.config.safety.check_command(&command) {
                Ok(()) => out.push(Command::Robot(command)),
                // The robot is already stopped: an interrupted sweep ends where it stands.
                Err(violation) if self.phase == Phase::Stopping => {
                    self.end_interrupted(
                        Some(&format!("the retract would leave the envelope: {violation}")),
                        now_s,
                        out,
                    );
                }
                Err(violation) => self.abort(format!("safety: {violation}"), now_s, out),
            }
        }
    }

    /// The frame watchdog: imaging with no B-mode frame for `ultrasound_timeout_s` halts the sweep (the
    /// breakpoint is where the last frame was taken), and a halt for that lasting `ultrasound_abort_s`
    /// ends it.
    fn watch_frames(&mut self, now_s: f64, out: &mut Vec<Command>) {
        let quiet_since = match (self.last_frame_s, self.imaging_since_s) {
            (Some(a), Some(b)) => a.max(b),
            (a, b) => a.or(b).unwrap_or(now_s),
        };
        let silent_s = now_s - quiet_since;
        if self.phase == Phase::Sweep && silent_s > self.config.ultrasound_timeout_s {
            self.log
                .timeline
                .push((now_s, format!("no ultrasound frame for {silent_s:.2} s")));
            let onset = self.pending.back().map_or(quiet_since, |p| p.frame.time_s);
            self.halt(HaltCause::UltrasoundSilent, onset, now_s, out);
        } else if self.phase == Phase::Halted(HaltCause::UltrasoundSilent)
            && silent_s > self.config.ultrasound_timeout_s + self.config.ultrasound_abort_s
        {
            self.abort(format!("no ultrasound frame for {silent_s:.1} s"), now_s, out);
        }
    }

    /// The operator's stop: the robot stops now and the probe is retracted along its axis, as at the end
    /// of the path, before the sweep ends; with nothing to retract (still planning, no robot state) it
    /// ends at once. Frames received from now on are recorded, not compounded (not sweeping).
    pub(super) fn interrupt(&mut self, by: String, now_s: f64, out: &mut Vec<Command>) {
        if matches!(self.phase, Phase::Done | Phase::Aborted | Phase::Stopping) {
            return;
        }
        self.log.timeline.push((now_s, format!("interrupted by {by}")));
        self.log.interrupted_by = Some(by);
        out.push(Command::StopRobot);
        if self.phase == Phase::Planning || self.latest_state.is_none() {
            self.end_interrupted(None, now_s, out);
            return;
        }
        self.lift_target = None;
        self.interrupted_s = Some(now_s);
        self.phase = Phase::Stopping;
        self.drive(now_s, out);
    }

    /// Ends an interrupted sweep; `unfinished` says why the probe was not retracted, if it was not.
    pub(super) fn end_interrupted(&mut self, unfinished: Option<&str>, now_s: f64, out: &mut Vec<Command>) {
        let by = self
            .log
            .interrupted_by
            .clone()
            .unwrap_or_else(|| "the operator".to_string());
        let reason = match unfinished {
            None => format!("interrupted by {by}"),
            Some(why) => format!("interrupted by {by}; the probe was not retracted: {why}"),
        };
        self.abort(reason, now_s, out);
    }

    /// The sign of the contact force, found during the descent instead of assumed: while the probe moves
    /// along its own axis into the tissue, the axial force grows in magnitude, and its sign is the sign
    /// convention of the robot's wrench. A reading of at least half the contact force that points the
    /// other way, [`FORCE_SIGN_SAMPLES`] states in a row after [`FORCE_SIGN_MIN_ADVANCE_MM`] of descent, is
    /// an inconsistent configuration: the robot holds the force it was asked for (its own force control is
    /// unaffected) but every reading would say "no contact", so the sweep stops with what to change.
    pub(super) fn check_force_sign(
        &mut self,
        here: &Isometry3<f64>,
        axial_force_n: f64,
        time_s: f64,
    ) -> Result<(), String> {
        let Some(start) = self.descent_start else {
            return Ok(());
        };
        let probe_axis = here.rotation * Vector3::z();
        let advanced_mm = (here.translation.vector - start.translation.vector).dot(&probe_axis);
        let threshold_n = 0.5 * self.config.contact_force_n;
        if advanced_mm < FORCE_SIGN_MIN_ADVANCE_MM || axial_force_n.abs() < threshold_n {
            self.reversed_force_samples = 0;
            return Ok(());
        }
        if axial_force_n > 0.0 {
            self.reversed_force_samples = 0;
            if !self.force_sign_confirmed {
                self.force_sign_confirmed = true;
                self.log.timeline.push((
                    time_s,
                    format!(
                        "contact force sign confirmed: {axial_force_n:+.1} N along the probe axis after \
                         {advanced_mm:.1} mm of descent"
                    ),
                ));
            }
            return Ok(());
        }
        self.reversed_force_samples += 1;
        if self.reversed_force_samples < FORCE_SIGN_SAMPLES {
            return Ok(());
        }
        Err(format!(
            "contact force reads negative along the probe axis: set `force_sign = -1` or check the tool \
             frame ({axial_force_n:+.1} N after {advanced_mm:.1} mm of descent, pressing with {:.1} N)",
            self.config.contact_force_n
        ))
    }

    /// Advances the commanded point along the path at the sweep speed, never more than `lead_mm` ahead of
    /// the measured progress, so the probe cannot be dragged ahead of where it is.
    pub(super) fn sweep_command(
        &mut self,
        path: &SweepPath,
        state: &Stamped<RobotState>,
        now_s: f64,
        out: &mut Vec<Command>,
    ) -> Option<RobotCommand> {
        let position = Point3::from(state.value.base_from_probe.translation.vector);

        let window = (
            self.s_measured_mm - 5.0,
            self.s_measured_mm + 5.0 + self.config.lead_mm,
        );
        self.s_measured_mm = path
            .nearest_arc_mm(&position, window.0, window.1)
            .max(self.s_measured_mm);
        self.progress_history
            .push_back((state.time_s, self.s_measured_mm));
        while self
            .progress_history
            .front()
            .is_some_and(|(t, _)| *t < state.time_s - 30.0)
        {
            self.progress_history.pop_front();
        }
        self.log.executed.push(ExecutedSample {
            time_s: state.time_s,
            position_base_mm: position,
            segment: self.segment,
            s_mm: self.s_measured_mm,
        });
        if self.s_measured_mm >= path.end_mm() - 0.5 {
            self.phase = Phase::Finishing;
            self.withheld_from_s = Some(state.time_s);
            self.drive(now_s, out);
            return None;
        }
        let force = state.value.wrench.force_n.z;
        if (force - self.config.contact_force_n).abs() > self.config.contact_band_n {
            return self.hold_for_contact(path, state.time_s, force, now_s, out);
        }
        if let Some(since) = self.contact_lost_since_s.take() {
            self.log.timeline.push((
                now_s,
                format!(
                    "contact force back in its band after {:.0} ms: sweeping on",
                    (state.time_s - since) * 1e3
                ),
            ));
            // The hold is not progress time: the path advances from here, not by the time held.
            self.last_command_s = Some(now_s);
        }
        let dt = self.last_command_s.map_or(0.0, |t| (now_s - t).max(0.0));
        self.last_command_s = Some(now_s);
        self.s_command_mm = (self.s_command_mm + self.config.sweep_speed_mm_s * dt)
            .min(self.s_measured_mm + self.config.lead_mm)
            .min(path.end_mm());
        Some(RobotCommand {
            base_from_probe: path.pose_at(self.s_command_mm),
            contact_force_n: Some(self.config.contact_force_n),
            max_speed_mm_s: self.config.sweep_speed_mm_s,
        })
    }

    /// Imaging with the contact force out of its band: the frames are not compounded (`no_contact`), so
    /// the path must not move on without them. The probe is held at its measured place along the path,
    /// pressing with the contact force, until the force is back; after
    /// [`ControllerConfig::contact_regain_s`] the probe is lifted and the contact approached again there,
    /// at most [`MAX_CONTACT_REAPPROACHES`] times.
    fn hold_for_contact(
        &mut self,
        path: &SweepPath,
        state_time_s: f64,
        force: f64,
        now_s: f64,
        out: &mut Vec<Command>,
    ) -> Option<RobotCommand> {
        let since = if let Some(since) = self.contact_lost_since_s {
            since
        } else {
            self.contact_lost_since_s = Some(state_time_s);
            self.s_command_mm = self.s_measured_mm;
            self.log.timeline.push((
                now_s,
                format!(
                    "contact force {force:.1} N out of {:.1} +- {:.1} N at {:.1} mm: holding the probe there",
                    self.config.contact_force_n, self.config.contact_band_n, self.s_measured_mm
                ),
            ));
            state_time_s
        };
        if state_time_s - since >= self.config.contact_regain_s {
            self.contact_lost_since_s = None;
            if self.contact_reapproaches >= MAX_CONTACT_REAPPROACHES {
                self.abort(
                    format!(
                        "contact lost: the force stayed out of {:.1} +- {:.1} N for {:.1} s at {:.1} mm after \
                         {MAX_CONTACT_REAPPROACHES} re-approaches",
                        self.config.contact_force_n,
                        self.config.contact_band_n,
                        self.config.contact_regain_s,
                        self.s_measured_mm
                    ),
                    now_s,
                    out,
                );
                return None;
            }
            self.contact_reapproaches += 1;
            self.log.timeline.push((
                now_s,
                format!(
                    "contact not back within {:.1} s: lifting and approaching again at {:.1} mm",
                    self.config.contact_regain_s, self.s_measured_mm
                ),
            ));
            self.lift_target = None;
            self.phase = Phase::Approach {
                s_mm: self.s_measured_mm,
                stage: ApproachStage::Lift,
            };
            self.drive(now_s, out);
            return None;
        }
        self.last_command_s = Some(now_s);
        Some(RobotCommand {
            base_from_probe: path.pose_at(self.s_command_mm),
            contact_force_n: Some(self.config.contact_force_n),
            max_speed_mm_s: self.config.sweep_speed_mm_s,
        })
    }

    /// While halted after a motion with three markers in view (the object is watched) but fewer than the
    /// four a re-registration needs, the probe and arm are most likely hiding the others: lift the probe
    /// along its axis, away from the patient, once, so the camera sees them again. Never while blind.
    pub(super) fn view_lift(
        &mut self,
        here: &Isometry3<f64>,
        lifted: &dyn Fn(&Isometry3<f64>) -> Isometry3<f64>,
        now_s: f64,
    ) -> Option<RobotCommand> {
        let monitor = self.monitor.as_ref()?;
        let waiting = matches!(monitor.state(), MonitorState::WaitingForStill { .. });
        let in_view = monitor.markers_in_view(now_s);
        if let Some(target) = self.lift_target {
            if (target.translation.vector - here.translation.vector).norm()
                <= self.config.position_tolerance_mm
            {
                self.lift_target = None;
                if let ViewClearing::Lifted { reached_s } = &mut self.view_clearing {
                    reached_s.get_or_insert(now_s);
                }
                return None;
            }
            return Some(self.free_move(target));
        }
        if self.view_clearing != ViewClearing::Untouched {
            return self.view_park(here, in_view, now_s);
        }
        if !waiting || !(3..4).contains(&in_view) {
            return None;
        }
        let halted_long_enough = self
            .log
            .motions
            .last()
            .and_then(|m| m.halted_s)
            .is_some_and(|t| now_s - t >= 0.5);
        if !halted_long_enough {
            return None;
        }
        self.view_clearing = ViewClearing::Lifted { reached_s: None };
        let target = lifted(here);
        self.lift_target = Some(target);
        self.log.timeline.push((
            now_s,
            format!("lifting the probe: only {in_view} markers in view"),
        ));
        Some(self.free_move(target))
    }

    /// The lift did not uncover the markers (the arm itself hides them, say after a large motion carried
    /// them under it): after a second, send the probe to where it stood at the start, from where the
    /// camera saw every marker for the reference. Only when that is higher than here (the move leaves
    /// the patient) and inside the workspace; the resume then approaches the path from there as at the
    /// start.
    fn view_park(&mut self, here: &Isometry3<f64>, in_view: usize, now_s: f64) -> Option<RobotCommand> {
        let ViewClearing::Lifted {
            reached_s: Some(lifted_at),
        } = self.view_clearing
        else {
            return None;
        };
        let start = self.start_pose?;
        let waiting = self.monitor.as_ref().is_some_and(|m| {
            matches!(
                m.state(),
                MonitorState::WaitingForStill { .. } | MonitorState::Lost { .. }
            )
        });
        let clear = start.translation.z > here.translation.z
            && self
                .config
                .safety
                .workspace()
                .contains(&Point3::from(start.translation.vector));
        if !waiting
            || in_view >= super::monitoring::REREGISTRATION_MARKERS
            || now_s - lifted_at < 1.0
            || !clear
        {
            return None;
        }
        self.view_clearing = ViewClearing::Parked;
        self.lift_target = Some(start);
        self.log.timeline.push((
            now_s,
            format!("moving the probe to its start pose: still only {in_view} markers in view"),
        ));
        Some(self.free_move(start))
    }

    pub(super) fn free_move(&self, target: Isometry3<f64>) -> RobotCommand {
        RobotCommand {
            base_from_probe: target,
            contact_force_n: None,
            max_speed_mm_s: self.config.transit_speed_mm_s,
        }
    }
}
