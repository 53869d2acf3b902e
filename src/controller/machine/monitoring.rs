//! Markers and the motion monitor: labelling each marker set, halting on motion or marker loss, re-registering and resuming at the breakpoint, aborting.

use marus_drivers::{MarkerObservation, Stamped};
use marus_pipeline::monitor::{AbortReason, MarkerSample, Monitor, MonitorEvent, MonitorParams};
use marus_pipeline::registration::Decision;
use nalgebra::{Isometry3, Point3};

use super::{
    ApproachStage, Command, DeviceRole, FaultKind, FaultRecord, FaultResponse, HaltCause, MotionRecord,
    Phase, SweepController, ViewClearing,
};
use crate::controller::path::SweepPath;

/// Markers a re-registration needs in view.
pub const REREGISTRATION_MARKERS: usize = 4;

/// The motion monitor of a sweep: watching `marker_ids` (the line's ends among them), re-registering on at
/// least four markers, and predicting each re-registration's error along the remaining sweep path (camera
/// frame) when there is one. The paper's experiments build their monitor with it too, so they measure the controller's own.
pub fn sweep_monitor(
    marker_ids: Vec<u32>,
    end_marker_ids: Vec<u32>,
    path_camera_mm: Option<Vec<Point3<f64>>>,
) -> Monitor {
    let mut params = MonitorParams::new(marker_ids, end_marker_ids);
    params.registration.min_markers = REREGISTRATION_MARKERS;
    let mut monitor = Monitor::new(params);
    if let Some(path) = path_camera_mm {
        monitor.set_path(path);
    }
    monitor
}

impl SweepController {
    pub(super) fn on_markers(&mut self, markers: &Stamped<Vec<MarkerObservation>>, out: &mut Vec<Command>) {
        let now_s = markers.time_s;
        self.last_marker_s = Some(now_s);
        if self.monitor.is_none() {
            let Some(seen) = &self.log.vision else {
                return;
            };
            // The reference takes every marker: start on a set that holds all the planned ones.
            if self.path.is_none() || markers.value.len() < seen.markers.markers.len() {
                return;
            }
            if let Err(message) = self.start_monitor(&markers.value) {
                self.abort(message, now_s, out);
                return;
            }
        }
        let Some(monitor) = self.monitor.as_mut() else {
            return;
        };
        let samples: Vec<MarkerSample> = if markers.value.iter().all(|m| m.id.is_some()) {
            markers
                .value
                .iter()
                .filter_map(|m| {
                    m.id.map(|id| MarkerSample {
                        id,
                        position_camera_mm: m.position_camera_mm,
                    })
                })
                .collect()
        } else {
            let positions: Vec<Point3<f64>> = markers.value.iter().map(|m| m.position_camera_mm).collect();
            monitor.label(&positions, now_s, self.config.marker_association_mm)
        };
        let state_before = std::mem::discriminant(monitor.state());
        let event = monitor.observe(&samples, now_s);
        if std::mem::discriminant(monitor.state()) != state_before {
            let state = format!("monitor state {:?}", monitor.state());
            self.log.timeline.push((now_s, state));
        }
        self.on_monitor_event(event, now_s, out);
    }

    pub(super) fn on_monitor_event(&mut self, event: MonitorEvent, now_s: f64, out: &mut Vec<Command>) {
        let note = match &event {
            MonitorEvent::Nothing => None,
            MonitorEvent::ReferenceSet { .. } => Some("monitor: reference set".to_string()),
            MonitorEvent::MotionDetected {
                marker_id,
                displacement_mm,
                onset_s,
                ..
            } => Some(format!(
                "monitor: marker {marker_id} moved {displacement_mm:.1} mm (onset {onset_s:.2} s)"
            )),
            MonitorEvent::MarkersLost { ids, since_s } => {
                Some(format!("monitor: markers {ids:?} lost since {since_s:.2} s"))
            }
            MonitorEvent::MarkersRecovered { .. } => Some("monitor: markers back in view".to_string()),
            MonitorEvent::Reregistered(r) => Some(format!(
                "monitor: re-registered on markers {:?}: e_mc {:.2} mm, {:?}",
                r.used_markers, r.registration.e_mc_mm, r.registration.decision
            )),
            MonitorEvent::Aborted(reason) => Some(format!("monitor: aborted ({reason:?})")),
        };
        if let Some(note) = note {
            self.log.timeline.push((now_s, note));
        }
        // Interrupted: the sweep ends whatever the markers say.
        if self.phase == Phase::Stopping {
            return;
        }
        match event {
            MonitorEvent::Nothing | MonitorEvent::MarkersRecovered { .. } => {}
            MonitorEvent::ReferenceSet { .. } => {
                if self.phase == Phase::Planning
                    && let Some(path) = &self.path
                {
                    self.phase = Phase::Approach {
                        s_mm: path.start_mm(),
                        stage: ApproachStage::Transit,
                    };
                    self.drive(now_s, out);
                }
            }
            MonitorEvent::MotionDetected {
                onset_s, detected_s, ..
            } => {
                self.halt(HaltCause::Motion, onset_s, detected_s, out);
            }
            MonitorEvent::MarkersLost { since_s, .. } => {
                if matches!(self.phase, Phase::Planning) {
                    return; // nothing moves yet; the monitor re-references when they are back
                }
                self.halt(HaltCause::MarkersLost, since_s, now_s, out);
            }
            MonitorEvent::Reregistered(rereg) => {
                let registration = &rereg.registration;
                let camera_from_base = self.base_from_camera.inverse();
                let after_from_before =
                    self.base_from_camera * registration.after_from_before * camera_from_base;
                if let Some(record) = self.log.motions.last_mut() {
                    record.reregistered_s = Some(rereg.still_s);
                    record.e_mc_mm = Some(registration.e_mc_mm);
                    record.e_mc_paper_mm = registration.e_mc_paper_mm;
                    record.expected_path_error_mm = Some(registration.expected_path_error_mm);
                    record.excluded_markers.clone_from(&registration.excluded_markers);
                    record.after_from_before_base = Some(after_from_before);
                    record.decision = Some(registration.decision);
                }
                if registration.decision == Decision::Resume {
                    self.resume(after_from_before, now_s, out);
                } else {
                    let reason = format!(
                        "re-registration rejected: e_mc {:.1} mm (limit {:.1} mm){}",
                        registration.e_mc_mm,
                        10.0,
                        if registration.consistent {
                            ""
                        } else {
                            ", markers inconsistent with one rigid motion"
                        }
                    );
                    self.abort(reason, now_s, out);
                }
            }
            MonitorEvent::Aborted(reason) => {
                let in_view = self.monitor.as_ref().map_or(0, |m| m.markers_in_view(now_s));
                let markers = self.log.marker_ids.len();
                let reason = match reason {
                    AbortReason::RegistrationRejected => "re-registration rejected".to_string(),
                    // Too few markers for a re-registration is why no still window came, not motion.
                    AbortReason::NotStill if in_view < REREGISTRATION_MARKERS => format!(
                        "too few markers in view to re-register ({in_view} of {markers} seen, \
                         {REREGISTRATION_MARKERS} needed), even with the arm moved out of the way"
                    ),
                    AbortReason::NotStill => "the object did not come to rest".to_string(),
                    AbortReason::RegistrationFailed => {
                        "re-registration impossible (degenerate markers)".to_string()
                    }
                };
                self.abort(reason, now_s, out);
            }
        }
    }

    pub(super) fn halt(&mut self, cause: HaltCause, onset_s: f64, detected_s: f64, out: &mut Vec<Command>) {
        if matches!(
            self.phase,
            Phase::Done | Phase::Aborted | Phase::Halted(_) | Phase::Stopping
        ) {
            return;
        }
        out.push(Command::StopRobot);
        self.lift_target = None;
        self.stop_requested_s = Some(detected_s);
        // Frames from a motion's onset may show the object moving; a silent stream has none to withhold.
        if cause != HaltCause::UltrasoundSilent {
            self.withheld_from_s = Some(self.withheld_from_s.map_or(onset_s, |w| w.min(onset_s)));
        }
        let breakpoint_mm = self.progress_at(onset_s);
        let remaining_path_base_mm = self.path.as_ref().map_or_else(Vec::new, |path| {
            let mut points = Vec::new();
            let mut s = breakpoint_mm;
            while s <= path.end_mm() {
                points.push(Point3::from(path.pose_at(s).translation.vector));
                s += 5.0;
            }
            points
        });
        self.log.motions.push(MotionRecord {
            remaining_path_base_mm,
            cause,
            onset_s,
            detected_s,
            halted_s: None,
            reregistered_s: None,
            e_mc_mm: None,
            e_mc_paper_mm: None,
            expected_path_error_mm: None,
            excluded_markers: Vec::new(),
            after_from_before_base: None,
            decision: None,
            breakpoint_mm,
        });
        self.phase = Phase::Halted(cause);
    }

    /// Path position the probe had reached at `time_s` (the breakpoint after a motion starting then).
    pub(super) fn progress_at(&self, time_s: f64) -> f64 {
        let start = self.path.as_ref().map_or(0.0, SweepPath::start_mm);
        self.progress_history
            .iter()
            .rev()
            .find(|(t, _)| *t <= time_s)
            .map_or_else(
                || self.progress_history.front().map_or(start, |(_, s)| *s),
                |(_, s)| *s,
            )
    }

    pub(super) fn resume(&mut self, after_from_before: Isometry3<f64>, now_s: f64, out: &mut Vec<Command>) {
        let Some(path) = self.path.take() else { return };
        let moved = path.transformed(&after_from_before);
        self.motion_base = after_from_before * self.motion_base;
        self.segment += 1;
        self.log.segments = self.segment + 1;
        out.push(Command::SetSegmentCorrection {
            segment: self.segment,
            reference_from_segment: self.segment_correction(),
        });
        let breakpoint = self
            .log
            .motions
            .last()
            .map_or(self.s_measured_mm, |m| m.breakpoint_mm);
        let s_resume = (breakpoint - self.config.resume_overlap_mm).max(moved.start_mm());
        self.path = Some(moved);
        self.s_measured_mm = s_resume;
        self.s_command_mm = s_resume;
        self.progress_history.clear();
        // Already lifted for the camera's view: go straight to the breakpoint.
        let stage = if self.view_clearing == ViewClearing::Untouched {
            ApproachStage::Lift
        } else {
            ApproachStage::Transit
        };
        self.view_clearing = ViewClearing::Untouched;
        self.lift_target = None;
        self.phase = Phase::Approach {
            s_mm: s_resume,
            stage,
        };
        self.drive(now_s, out);
    }

    pub(super) fn abort(&mut self, reason: String, now_s: f64, out: &mut Vec<Command>) {
        if matches!(self.phase, Phase::Done | Phase::Aborted) {
            return;
        }
        self.log.timeline.push((now_s, format!("abort: {reason}")));
        out.push(Command::StopRobot);
        self.log.abort_reason = Some(reason);
        self.log.ended_s = Some(now_s);
        self.phase = Phase::Aborted;
        self.flush_frames(out);
    }

    /// Logs a device fault (repeats of one collapsed) and carries out `response`. `HaltWhileStale` needs
    /// nothing more here: the tick's staleness check halts, resumes and, after `robot_stale_abort_s`,
    /// aborts; `Skipped` leaves the source to the controller's own timeouts (camera, markers, frames).
    pub(super) fn on_device_fault(
        &mut self,
        role: DeviceRole,
        kind: FaultKind,
        message: &str,
        response: FaultResponse,
        now_s: f64,
        out: &mut Vec<Command>,
    ) {
        let repeat = self.log.faults.last_mut().filter(|last| {
            last.role == role && last.kind == kind && last.response == response && now_s - last.last_s <= 1.0
        });
        if let Some(last) = repeat {
            last.count += 1;
            last.last_s = now_s;
        } else {
            self.log.timeline.push((
                now_s,
                format!(
                    "{} fault ({}): {message}: {}",
                    role.name(),
                    kind.name(),
                    response.name()
                ),
            ));
            self.log.faults.push(FaultRecord {
                time_s: now_s,
                last_s: now_s,
                count: 1,
                role,
                kind,
                message: message.to_string(),
                response,
            });
        }
        if response == FaultResponse::Aborted {
            self.abort(format!("{} fault: {message}", role.name()), now_s, out);
        }
    }
}
