//! The sweep controller: a pure, clock-driven state machine. `step(event, now)` takes one device
//! message (or a tick) and returns the commands to carry out; it does no I/O, so tests drive it on a
//! simulated clock, deterministically and faster than real time.
//!
//! ```text
//!  Planning --plan + marker reference--> Approach(lift? -> transit -> descend) --contact--> Sweep --end--> Finishing -> Done
//!                                            ^                                            |
//!                                            |  resume at the breakpoint (new segment)     | motion / markers lost / stale state
//!                                            +------------ Halted <------------------------+
//!                                                             | registration rejected, not still, safety
//!                                                             v
//!                                                          Aborted
//! ```
//!
//! Frames: each B-mode frame is placed with the robot pose at its own acquisition time
//! (`base_from_image = base_from_probe(t) * probe_from_image`) and held back for
//! [`ControllerConfig::holdback_s`] so that frames taken between the onset of an object motion and its
//! detection are withheld. Segment `k` (the part after the `k`-th re-registration) is compounded with
//! the correction `reference_from_segment_k = object_from_base * inverse(M_k)`, where `M_k` is the
//! object's motion (base frame) composed over the re-registrations: every part lands in the object frame
//! at the start of the sweep.

use std::collections::VecDeque;

use marus_drivers::recording::{RecordedFrame, SkipReason};
use marus_drivers::{
    ControlMode, MarkerObservation, RgbdFrame, RobotCommand, RobotState, SafetyViolation, Stamped,
    UltrasoundFrame,
};
use marus_engine::{SegmentId, TrackedFrame};
use marus_pipeline::CameraIntrinsics;
use marus_pipeline::monitor::{
    AbortReason, MarkerSample, Monitor, MonitorEvent, MonitorParams, MonitorState,
};
use marus_pipeline::planning::{SweepPlan, plan_sweep};
use marus_pipeline::registration::Decision;
use marus_pipeline::vision::{self, DetectedPath};
use nalgebra::{Isometry3, Matrix4, Point3, Translation3, Vector3};

use super::config::ControllerConfig;
use super::path::SweepPath;
use super::pose_history::PoseHistory;

/// Robot states in a row that must read a reversed contact force before the sweep is stopped for it.
pub const FORCE_SIGN_SAMPLES: u32 = 3;
/// How far the probe must have moved along its axis since the descent started before the sign of the
/// axial force is judged, mm (contact cannot build up before the probe moves into the tissue).
pub const FORCE_SIGN_MIN_ADVANCE_MM: f64 = 0.5;

/// What the controller reacts to.
#[derive(Debug, Clone)]
pub enum Event {
    /// Time passed (the runner ticks the controller even when no device spoke).
    Tick,
    /// A robot state.
    Robot(Stamped<RobotState>),
    /// A marker set from the marker source.
    Markers(Stamped<Vec<MarkerObservation>>),
    /// An RGB-D frame (used for planning).
    Camera(Box<Stamped<RgbdFrame>>),
    /// A B-mode frame.
    Ultrasound(Box<Stamped<UltrasoundFrame>>),
    /// A device failed in a way the runner could not recover from.
    DeviceFault {
        /// Which device, and what happened.
        message: String,
    },
}

/// What the runner must do.
#[derive(Debug, Clone)]
pub enum Command {
    /// Send a motion command to the robot (already checked against the safety envelope).
    Robot(RobotCommand),
    /// Halt the robot now.
    StopRobot,
    /// Add a frame (segment-local pose, `reference_from_image` = `base_from_image`) to the compounder.
    Compound(TrackedFrame),
    /// Set the correction of a segment in the compounder.
    SetSegmentCorrection {
        /// The segment.
        segment: SegmentId,
        /// Segment-local (base) coordinates -> the volume's reference (object frame at the start).
        reference_from_segment: Isometry3<f64>,
    },
    /// Write a frame to the recording (every frame, compounded or not).
    Record(Box<RecordedFrame>),
}

/// The phases of the sweep.
#[derive(Debug, Clone, PartialEq)]
pub enum Phase {
    /// Waiting for a camera frame to plan from, then for the marker reference.
    Planning,
    /// Moving onto the path at arc length `s_mm`.
    Approach {
        /// Where on the path, mm.
        s_mm: f64,
        /// Which part of the approach.
        stage: ApproachStage,
    },
    /// Imaging along the path.
    Sweep,
    /// The robot is halted and the controller waits for the monitor's verdict.
    Halted(HaltCause),
    /// The end of the path was reached; retracting.
    Finishing,
    /// Finished, probe retracted.
    Done,
    /// Ended early; the reason is in [`SweepLog::abort_reason`].
    Aborted,
}

/// The stages of moving onto the path.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ApproachStage {
    /// Lifting the probe off the surface along its axis.
    Lift,
    /// Moving in free space to above the target point.
    Transit,
    /// Descending in force mode until the contact force holds.
    Descend,
}

/// Why the robot was halted.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum HaltCause {
    /// An end marker moved beyond the threshold.
    Motion,
    /// Markers (or the whole camera) not seen.
    MarkersLost,
    /// The robot state is stale.
    StaleRobot,
}

/// One object motion and how the controller handled it.
#[derive(Debug, Clone, PartialEq)]
pub struct MotionRecord {
    /// What stopped the sweep.
    pub cause: HaltCause,
    /// Estimated start of the motion (or of the marker loss), s.
    pub onset_s: f64,
    /// When it was detected, s.
    pub detected_s: f64,
    /// When the robot reported standing still after the stop, s.
    pub halted_s: Option<f64>,
    /// When the object was found still and re-registered, s.
    pub reregistered_s: Option<f64>,
    /// The re-registration's `e_mc`, mm.
    pub e_mc_mm: Option<f64>,
    /// The paper's Eq. 6 on the last marker, mm.
    pub e_mc_paper_mm: Option<f64>,
    /// Expected registration error on the remaining path, mm.
    pub expected_path_error_mm: Option<f64>,
    /// Markers left out of the fit (slipped).
    pub excluded_markers: Vec<usize>,
    /// The estimated motion, base frame (`after_from_before`).
    pub after_from_before_base: Option<Isometry3<f64>>,
    /// Resume or abort (None while undecided or when the sweep ended otherwise).
    pub decision: Option<Decision>,
    /// Path position at the onset (the breakpoint), mm.
    pub breakpoint_mm: f64,
    /// Probe positions of the path still to sweep when the motion began (base frame, every 5 mm), for
    /// measuring how well the path was re-registered.
    pub remaining_path_base_mm: Vec<Point3<f64>>,
}

/// What happened during the sweep, for the report.
#[derive(Debug, Clone, Default)]
pub struct SweepLog {
    /// The vision result the sweep was planned from (camera frame).
    pub vision: Option<DetectedPath>,
    /// The planned sweep (camera frame).
    pub plan: Option<SweepPlan>,
    /// The camera frame the sweep was planned from.
    pub planning_frame: Option<RgbdFrame>,
    /// The planned path in the base frame at the start.
    pub initial_path: Option<SweepPath>,
    /// Marker-source ids of the markers, and of the two end markers.
    pub marker_ids: Vec<u32>,
    /// See `marker_ids`.
    pub end_marker_ids: Vec<u32>,
    /// Motions (and marker losses) in order.
    pub motions: Vec<MotionRecord>,
    /// Frames received, compounded, and skipped per reason.
    pub frames_received: usize,
    /// See `frames_received`.
    pub frames_compounded: usize,
    /// See `frames_received`.
    pub frames_skipped: Vec<(SkipReason, usize)>,
    /// Measured probe positions (base) while imaging, with the segment and path position.
    pub executed: Vec<ExecutedSample>,
    /// Why the sweep was aborted.
    pub abort_reason: Option<String>,
    /// Segments used (the last segment id + 1).
    pub segments: u32,
    /// Notable events (phase changes, monitor verdicts) with their times, for the report and debugging.
    pub timeline: Vec<(f64, String)>,
    /// Time the sweep started and ended (Done/Aborted), s.
    pub started_s: Option<f64>,
    /// See `started_s`.
    pub ended_s: Option<f64>,
}

/// A measured probe position while imaging.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ExecutedSample {
    /// Time, s.
    pub time_s: f64,
    /// Probe tip in the base frame, mm.
    pub position_base_mm: Point3<f64>,
    /// Segment.
    pub segment: SegmentId,
    /// Path position, mm.
    pub s_mm: f64,
}

/// The controller's progress, for a progress display.
#[derive(Debug, Clone, PartialEq)]
pub struct Status {
    /// Phase name.
    pub phase: &'static str,
    /// Fraction of the path done.
    pub progress: f64,
    /// Current segment.
    pub segment: SegmentId,
    /// Frames compounded so far.
    pub frames_compounded: usize,
}

#[derive(Debug, Clone)]
struct PendingFrame {
    frame: Stamped<UltrasoundFrame>,
    imaging: bool,
    segment: SegmentId,
}

/// The motion monitor of a sweep: watching `marker_ids` (the line's ends among them), re-registering on at
/// least four markers, and predicting each re-registration's error along the remaining sweep path (camera
/// frame) when there is one. The paper's experiments build their monitor with it too, so they measure the controller's own.
pub fn sweep_monitor(
    marker_ids: Vec<u32>,
    end_marker_ids: Vec<u32>,
    path_camera_mm: Option<Vec<Point3<f64>>>,
) -> Monitor {
    let mut params = MonitorParams::new(marker_ids, end_marker_ids);
    params.registration.min_markers = 4;
    let mut monitor = Monitor::new(params);
    if let Some(path) = path_camera_mm {
        monitor.set_path(path);
    }
    monitor
}

/// The motion-aware sweep controller.
#[derive(Debug)]
pub struct SweepController {
    config: ControllerConfig,
    camera: CameraIntrinsics,
    base_from_camera: Isometry3<f64>,
    object_from_base: Isometry3<f64>,
    phase: Phase,
    path: Option<SweepPath>,
    monitor: Option<Monitor>,
    /// Motion of the object since the start, base frame: `base_from_object_now = motion * base_from_object_start`.
    motion_base: Isometry3<f64>,
    segment: SegmentId,
    /// Commanded and measured path positions while sweeping, mm.
    s_command_mm: f64,
    s_measured_mm: f64,
    last_command_s: Option<f64>,
    progress_history: VecDeque<(f64, f64)>,
    contact_since_s: Option<f64>,
    /// The probe pose where the current descent started (for the contact-force sign check).
    descent_start: Option<Isometry3<f64>>,
    /// Consecutive robot states of this descent whose axial force reads as a reaction (see
    /// [`FORCE_SIGN_SAMPLES`]).
    reversed_force_samples: u32,
    /// The contact force's sign was seen to be right during a descent (logged once).
    force_sign_confirmed: bool,
    /// Where the current lift/retract move goes (fixed when it starts).
    lift_target: Option<Isometry3<f64>>,
    /// The probe was lifted while halted so the camera sees the markers again.
    view_lifted: bool,
    stop_requested_s: Option<f64>,
    poses: PoseHistory,
    forces: VecDeque<(f64, f64)>,
    latest_state: Option<Stamped<RobotState>>,
    last_marker_s: Option<f64>,
    stale_since_s: Option<f64>,
    /// Acquisition times from which frames must not be compounded, until the next resume.
    withheld_from_s: Option<f64>,
    pending: VecDeque<PendingFrame>,
    probe_from_image: Option<Matrix4<f64>>,
    planning_failures: usize,
    log: SweepLog,
}

impl SweepController {
    /// A controller for a camera with `camera` intrinsics at `base_from_camera` (hand-eye calibration);
    /// the volume is compounded in the object frame given by `object_from_base` at the start.
    pub fn new(
        config: ControllerConfig,
        camera: CameraIntrinsics,
        base_from_camera: Isometry3<f64>,
        object_from_base: Isometry3<f64>,
    ) -> Self {
        Self {
            config,
            camera,
            base_from_camera,
            object_from_base,
            phase: Phase::Planning,
            path: None,
            monitor: None,
            motion_base: Isometry3::identity(),
            segment: 0,
            s_command_mm: 0.0,
            s_measured_mm: 0.0,
            last_command_s: None,
            progress_history: VecDeque::new(),
            contact_since_s: None,
            descent_start: None,
            reversed_force_samples: 0,
            force_sign_confirmed: false,
            lift_target: None,
            view_lifted: false,
            stop_requested_s: None,
            poses: PoseHistory::new(10.0),
            forces: VecDeque::new(),
            latest_state: None,
            last_marker_s: None,
            stale_since_s: None,
            withheld_from_s: None,
            pending: VecDeque::new(),
            probe_from_image: None,
            planning_failures: 0,
            log: SweepLog {
                segments: 1,
                ..SweepLog::default()
            },
        }
    }

    /// The current phase.
    pub fn phase(&self) -> &Phase {
        &self.phase
    }

    /// Whether the sweep has ended (done or aborted).
    pub fn finished(&self) -> bool {
        matches!(self.phase, Phase::Done | Phase::Aborted)
    }

    /// What happened so far.
    pub fn log(&self) -> &SweepLog {
        &self.log
    }

    /// The current (possibly re-registered) path in the base frame.
    pub fn path(&self) -> Option<&SweepPath> {
        self.path.as_ref()
    }

    /// The correction of the current segment: segment-local base coordinates -> object frame at the start.
    pub fn segment_correction(&self) -> Isometry3<f64> {
        self.object_from_base * self.motion_base.inverse()
    }

    /// The camera intrinsics the controller plans with.
    pub fn camera(&self) -> &CameraIntrinsics {
        &self.camera
    }

    /// Whether the controller needs a camera frame (planning); the runner polls the camera only then,
    /// since rendering or transferring RGB-D frames is expensive.
    pub fn wants_camera(&self) -> bool {
        self.phase == Phase::Planning && self.path.is_none()
    }

    /// The probe calibration of the newest B-mode frame.
    pub fn probe_from_image(&self) -> Option<Matrix4<f64>> {
        self.probe_from_image
    }

    /// Progress for a display.
    pub fn status(&self) -> Status {
        let progress = self.path.as_ref().map_or(0.0, |p| {
            ((self.s_measured_mm - p.start_mm()) / (p.end_mm() - p.start_mm())).clamp(0.0, 1.0)
        });
        Status {
            phase: match self.phase {
                Phase::Planning => "planning",
                Phase::Approach { .. } => "approach",
                Phase::Sweep => "sweep",
                Phase::Halted(HaltCause::Motion) => "halted: object moved",
                Phase::Halted(HaltCause::MarkersLost) => "halted: markers lost",
                Phase::Halted(HaltCause::StaleRobot) => "halted: robot silent",
                Phase::Finishing => "retract",
                Phase::Done => "done",
                Phase::Aborted => "aborted",
            },
            progress,
            segment: self.segment,
            frames_compounded: self.log.frames_compounded,
        }
    }

    /// Takes one event at time `now_s` (system clock) and returns the commands to carry out.
    pub fn step(&mut self, event: Event, now_s: f64) -> Vec<Command> {
        let mut out = Vec::new();
        self.log.started_s.get_or_insert(now_s);
        let phase_before = self.phase.clone();
        match event {
            Event::Tick => self.on_tick(now_s, &mut out),
            Event::Robot(state) => self.on_robot(state, now_s, &mut out),
            Event::Markers(markers) => self.on_markers(&markers, &mut out),
            Event::Camera(frame) => self.on_camera(*frame, now_s, &mut out),
            Event::Ultrasound(frame) => self.on_ultrasound(*frame),
            Event::DeviceFault { message } => self.abort(format!("device fault: {message}"), now_s, &mut out),
        }
        self.release_frames(now_s, &mut out);
        if self.phase != phase_before {
            self.log
                .timeline
                .push((now_s, format!("phase {:?} -> {:?}", phase_before, self.phase)));
        }
        out
    }

    // ----------------------------------------------------------------------------------------------
    // Planning

    fn on_camera(&mut self, frame: Stamped<RgbdFrame>, now_s: f64, out: &mut Vec<Command>) {
        if self.phase != Phase::Planning || self.path.is_some() {
            return;
        }
        match self.plan_from(&frame.value) {
            Ok(()) => self.log.planning_frame = Some(frame.value),
            Err(message) => {
                self.planning_failures += 1;
                if self.planning_failures >= self.config.planning_attempts {
                    self.abort(
                        format!("planning failed {} times: {message}", self.planning_failures),
                        now_s,
                        out,
                    );
                }
            }
        }
    }

    fn plan_from(&mut self, frame: &RgbdFrame) -> Result<(), String> {
        let seen = vision::extract_sweep_path(frame, &self.camera, &self.config.vision)
            .map_err(|e| e.to_string())?;
        let normals: Vec<_> = seen.normals_camera.iter().map(|n| n.into_inner()).collect();
        let plan = plan_sweep(&seen.trajectory_camera_mm, &normals, &self.config.planning)
            .map_err(|e| e.to_string())?;
        let poses: Vec<Isometry3<f64>> = plan.poses.iter().map(|p| self.base_from_camera * p).collect();
        let path = SweepPath::new(poses, plan.pose_arc_mm.clone()).map_err(|e| e.to_string())?;
        self.s_measured_mm = path.start_mm();
        self.s_command_mm = path.start_mm();
        self.log.initial_path = Some(path.clone());
        self.path = Some(path);
        self.log.vision = Some(seen);
        self.log.plan = Some(plan);
        Ok(())
    }

    /// Associates the planned markers with the marker source's observations and starts the monitor. Ids
    /// are the source's, or, from a source without identities, the observations' order in this set.
    fn start_monitor(&mut self, markers: &[MarkerObservation]) -> Result<(), String> {
        let Some(seen) = &self.log.vision else {
            return Ok(());
        };
        let labelled: Vec<(u32, Point3<f64>)> = if markers.iter().all(|m| m.id.is_some()) {
            markers
                .iter()
                .filter_map(|m| m.id.map(|id| (id, m.position_camera_mm)))
                .collect()
        } else {
            (0u32..)
                .zip(markers.iter().map(|m| m.position_camera_mm))
                .collect()
        };
        let nearest_id = |p: &Point3<f64>| {
            labelled
                .iter()
                .map(|(id, q)| (*id, (q - p).norm()))
                .filter(|(_, d)| *d <= self.config.marker_association_mm)
                .min_by(|a, b| a.1.total_cmp(&b.1))
                .map(|(id, _)| id)
        };
        let mut ids: Vec<u32> = labelled.iter().map(|(id, _)| *id).collect();
        ids.sort_unstable();
        ids.dedup();
        let mut end_ids = Vec::new();
        for &k in &seen.end_markers {
            let centre = seen.markers.markers[k].centre();
            let id = nearest_id(&centre).ok_or_else(|| {
                format!("end marker {k} of the plan matches no marker of the marker source")
            })?;
            end_ids.push(id);
        }
        let camera_from_base = self.base_from_camera.inverse();
        let path_camera_mm = self.path.as_ref().map(|path| {
            path.poses()
                .iter()
                .map(|p| camera_from_base * Point3::from(p.translation.vector))
                .collect()
        });
        let monitor = sweep_monitor(ids.clone(), end_ids.clone(), path_camera_mm);
        self.log.marker_ids = ids;
        self.log.end_marker_ids = end_ids;
        self.monitor = Some(monitor);
        Ok(())
    }

    // ----------------------------------------------------------------------------------------------
    // Markers and the motion monitor

    fn on_markers(&mut self, markers: &Stamped<Vec<MarkerObservation>>, out: &mut Vec<Command>) {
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

    fn on_monitor_event(&mut self, event: MonitorEvent, now_s: f64, out: &mut Vec<Command>) {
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
                let reason = match reason {
                    AbortReason::RegistrationRejected => "re-registration rejected",
                    AbortReason::NotStill => "the object did not come to rest",
                    AbortReason::RegistrationFailed => "re-registration impossible (degenerate markers)",
                };
                self.abort(reason.to_string(), now_s, out);
            }
        }
    }

    fn halt(&mut self, cause: HaltCause, onset_s: f64, detected_s: f64, out: &mut Vec<Command>) {
        if matches!(self.phase, Phase::Done | Phase::Aborted | Phase::Halted(_)) {
            return;
        }
        out.push(Command::StopRobot);
        self.lift_target = None;
        self.stop_requested_s = Some(detected_s);
        self.withheld_from_s = Some(self.withheld_from_s.map_or(onset_s, |w| w.min(onset_s)));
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
    fn progress_at(&self, time_s: f64) -> f64 {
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

    fn resume(&mut self, after_from_before: Isometry3<f64>, now_s: f64, out: &mut Vec<Command>) {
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
        let stage = if self.view_lifted {
            ApproachStage::Transit
        } else {
            ApproachStage::Lift
        };
        self.view_lifted = false;
        self.lift_target = None;
        self.phase = Phase::Approach {
            s_mm: s_resume,
            stage,
        };
        self.drive(now_s, out);
    }

    fn abort(&mut self, reason: String, now_s: f64, out: &mut Vec<Command>) {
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

    // ----------------------------------------------------------------------------------------------
    // Robot

    fn on_tick(&mut self, now_s: f64, out: &mut Vec<Command>) {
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

    fn on_robot(&mut self, state: Stamped<RobotState>, now_s: f64, out: &mut Vec<Command>) {
        self.poses.push(state.time_s, state.value.base_from_probe);
        self.forces
            .push_back((state.time_s, state.value.wrench.force_n.z));
        while self.forces.front().is_some_and(|(t, _)| *t < state.time_s - 10.0) {
            self.forces.pop_front();
        }
        let fresh = self.config.safety.check_state(&state, now_s);
        self.latest_state = Some(state);
        match fresh {
            Err(SafetyViolation::StaleState { .. }) => return,
            Err(violation) => {
                self.abort(format!("safety: {violation}"), now_s, out);
                return;
            }
            Ok(()) => {}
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
    fn note_halted(&mut self) {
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

    fn speed_mm_s(&self) -> Option<f64> {
        let (t1, p1) = self.poses.latest()?;
        let p0 = self.poses.at(t1 - 0.02, 0.0)?;
        Some((p1.translation.vector - p0.translation.vector).norm() / 0.02)
    }

    /// Sends the next motion command for the current phase (called on every fresh robot state).
    fn drive(&mut self, now_s: f64, out: &mut Vec<Command>) {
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
            Phase::Halted(_) => self.view_lift(&here, &lifted, now_s),
            Phase::Planning | Phase::Done | Phase::Aborted => None,
        };
        if let Some(command) = command {
            match self.config.safety.check_command(&command) {
                Ok(()) => out.push(Command::Robot(command)),
                Err(violation) => self.abort(format!("safety: {violation}"), now_s, out),
            }
        }
    }

    /// The sign of the contact force, found during the descent instead of assumed: while the probe moves
    /// along its own axis into the tissue, the axial force grows in magnitude, and its sign is the sign
    /// convention of the robot's wrench. A reading of at least half the contact force that points the
    /// other way, [`FORCE_SIGN_SAMPLES`] states in a row after [`FORCE_SIGN_MIN_ADVANCE_MM`] of descent, is
    /// an inconsistent configuration: the robot holds the force it was asked for (its own force control is
    /// unaffected) but every reading would say "no contact", so the sweep stops with what to change.
    fn check_force_sign(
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
    fn sweep_command(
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

    /// While halted after a motion with three markers in view (the object is watched) but fewer than the
    /// four a re-registration needs, the probe and arm are most likely hiding the others: lift the probe
    /// along its axis, away from the patient, once, so the camera sees them again. Never while blind.
    fn view_lift(
        &mut self,
        here: &Isometry3<f64>,
        lifted: &dyn Fn(&Isometry3<f64>) -> Isometry3<f64>,
        now_s: f64,
    ) -> Option<RobotCommand> {
        let monitor = self.monitor.as_ref()?;
        let waiting = matches!(monitor.state(), MonitorState::WaitingForStill { .. });
        let in_view = monitor.markers_in_view(now_s);
        if let Some(target) = self.lift_target {
            return Some(self.free_move(target));
        }
        if self.view_lifted || !waiting || !(3..4).contains(&in_view) {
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
        self.view_lifted = true;
        let target = lifted(here);
        self.lift_target = Some(target);
        self.log.timeline.push((
            now_s,
            format!("lifting the probe: only {in_view} markers in view"),
        ));
        Some(self.free_move(target))
    }

    fn free_move(&self, target: Isometry3<f64>) -> RobotCommand {
        RobotCommand {
            base_from_probe: target,
            contact_force_n: None,
            max_speed_mm_s: self.config.transit_speed_mm_s,
        }
    }

    // ----------------------------------------------------------------------------------------------
    // Ultrasound frames

    fn on_ultrasound(&mut self, frame: Stamped<UltrasoundFrame>) {
        self.log.frames_received += 1;
        self.probe_from_image = Some(frame.value.probe_from_image);
        let imaging = self.phase == Phase::Sweep;
        self.pending.push_back(PendingFrame {
            frame,
            imaging,
            segment: self.segment,
        });
    }

    fn release_frames(&mut self, now_s: f64, out: &mut Vec<Command>) {
        while self
            .pending
            .front()
            .is_some_and(|p| now_s - p.frame.time_s >= self.config.holdback_s)
        {
            if let Some(pending) = self.pending.pop_front() {
                self.place_frame(pending, out);
            }
        }
    }

    fn flush_frames(&mut self, out: &mut Vec<Command>) {
        while let Some(pending) = self.pending.pop_front() {
            self.place_frame(pending, out);
        }
    }

    fn force_at(&self, time_s: f64) -> Option<f64> {
        self.forces
            .iter()
            .min_by(|a, b| (a.0 - time_s).abs().total_cmp(&(b.0 - time_s).abs()))
            .filter(|(t, _)| (t - time_s).abs() <= self.config.max_pose_extrapolation_s.max(0.05))
            .map(|(_, f)| *f)
    }

    fn place_frame(&mut self, pending: PendingFrame, out: &mut Vec<Command>) {
        let PendingFrame {
            frame,
            imaging,
            segment,
        } = pending;
        let t = frame.time_s;
        let base_from_probe = self.poses.at(t, self.config.max_pose_extrapolation_s);
        let contact_force_n = self.force_at(t);
        let withheld = self.withheld_from_s.is_some_and(|w| t >= w);
        let skipped_because = if !imaging {
            Some(SkipReason::NotSweeping)
        } else if withheld {
            Some(SkipReason::ObjectMoving)
        } else if base_from_probe.is_none() {
            Some(SkipReason::NoPose)
        } else if contact_force_n
            .is_none_or(|f| (f - self.config.contact_force_n).abs() > self.config.contact_band_n)
        {
            Some(SkipReason::NoContact)
        } else {
            None
        };
        let base_from_image = base_from_probe.map(|p| p.to_homogeneous() * frame.value.probe_from_image);
        let correction = self.segment_correction_of(segment);
        let reference_from_image = base_from_image.map(|m| correction.to_homogeneous() * m);
        let compounded = skipped_because.is_none();
        if let (true, Some(base_from_image)) = (compounded, base_from_image) {
            self.log.frames_compounded += 1;
            out.push(Command::Compound(TrackedFrame {
                image: frame.value.image.clone(),
                reference_from_image: base_from_image,
                timestamp_s: t,
                valid: true,
                segment,
            }));
        }
        if let Some(reason) = skipped_because {
            match self.log.frames_skipped.iter_mut().find(|(r, _)| *r == reason) {
                Some(entry) => entry.1 += 1,
                None => self.log.frames_skipped.push((reason, 1)),
            }
        }
        out.push(Command::Record(Box::new(RecordedFrame {
            time_s: t,
            image: frame.value.image,
            probe_from_image: frame.value.probe_from_image,
            base_from_probe,
            reference_from_image,
            segment,
            compounded,
            skip_reason: skipped_because,
            contact_force_n,
        })));
    }

    /// The correction of an earlier or the current segment (corrections never change once set).
    pub fn segment_correction_of(&self, segment: SegmentId) -> Isometry3<f64> {
        let mut motion = Isometry3::identity();
        for record in self
            .log
            .motions
            .iter()
            .filter(|m| m.decision == Some(Decision::Resume))
            .take(segment as usize)
        {
            if let Some(m) = record.after_from_before_base {
                motion = m * motion;
            }
        }
        self.object_from_base * motion.inverse()
    }
}
