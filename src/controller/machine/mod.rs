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
//!
//!  any phase --Interrupt (SIGINT/SIGTERM)--> Stopping (stop, retract) --> Aborted, interrupted
//! ```
//!
//! Halts: an object motion or markers out of view (the monitor), a stale robot state, and a silent
//! ultrasound stream (no B-mode frame for `ultrasound_timeout_s` while imaging: a stalled stream or a
//! dropped connection the source is re-making); each resumes at its breakpoint when the cause is gone,
//! and ends the sweep after its own budget (`blind_abort_s`, `robot_stale_abort_s`, `ultrasound_abort_s`).
//!
//! Frames: each B-mode frame is placed with the robot pose at its own acquisition time
//! (`base_from_image = base_from_probe(t) * probe_from_image`) and held back for
//! [`ControllerConfig::holdback_s`] so that frames taken between the onset of an object motion and its
//! detection are withheld. Segment `k` (the part after the `k`-th re-registration) is compounded with
//! the correction `reference_from_segment_k = object_from_base * inverse(M_k)`, where `M_k` is the
//! object's motion (base frame) composed over the re-registrations: every part lands in the object frame
//! at the start of the sweep.
//!
//! Resume: the breakpoint is the path position at the monitor's onset estimate; the rest of the path is
//! mapped through `after_from_before` (camera frame, taken to base by the calibration) and the robot
//! re-approaches it from above, `resume_overlap_mm` before the breakpoint. When the probe itself would
//! hide markers the re-registration needs, the controller lifts it first.
//!
//! Safety: every command passes the safety envelope (force cap, velocity cap, workspace box) before it
//! leaves the controller; the drivers check again on their side. A robot state over the force cap, or
//! with the probe outside the workspace box after it has been inside, ends the sweep.

use std::collections::VecDeque;

use marus_drivers::recording::{RecordedFrame, SkipReason};
use marus_drivers::{
    DeviceError, MarkerObservation, RgbdFrame, RobotCommand, RobotState, Stamped, UltrasoundFrame,
};
use marus_engine::{SegmentId, TrackedFrame};
use marus_pipeline::CameraIntrinsics;
use marus_pipeline::monitor::Monitor;
use marus_pipeline::planning::SweepPlan;
use marus_pipeline::registration::Decision;
use marus_pipeline::vision::DetectedPath;
use nalgebra::{Isometry3, Matrix4, Point3};

use super::config::ControllerConfig;
use super::path::SweepPath;
use super::pose_history::PoseHistory;

mod frames;
mod monitoring;
mod planning;
mod robot;
#[cfg(test)]
mod tests;

pub use monitoring::sweep_monitor;

/// Robot states in a row that must read a reversed contact force before the sweep is stopped for it.
pub const FORCE_SIGN_SAMPLES: u32 = 3;
/// How far the probe must have moved along its axis since the descent started before the sign of the
/// axial force is judged, mm (contact cannot build up before the probe moves into the tissue).
pub const FORCE_SIGN_MIN_ADVANCE_MM: f64 = 0.5;

/// How long an interrupted sweep may take to retract the probe before it ends anyway (the robot is
/// stopped from the first moment; the retract only lifts the probe off the patient), s.
pub const INTERRUPT_RETRACT_S: f64 = 10.0;

/// Times in one sweep the contact may be approached again after it did not come back within
/// [`ControllerConfig::contact_regain_s`]; once more ends the sweep (the skin or the setup needs a look).
pub const MAX_CONTACT_REAPPROACHES: u32 = 3;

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
    /// A device call failed: what kind of fault decides the response (see [`FaultKind`]).
    DeviceFault {
        /// The role of the device.
        role: DeviceRole,
        /// What kind of fault.
        kind: FaultKind,
        /// The device's own words, for the report.
        message: String,
    },
    /// A command could not be carried out (refused by the robot, or not delivered): the sweep ends with
    /// the robot stopped, whatever the kind, since the robot's state no longer follows the plan.
    CommandFailed {
        /// What kind of fault.
        kind: FaultKind,
        /// The device's own words, for the report.
        message: String,
    },
    /// The run's time limit passed before the sweep finished.
    TimeLimit {
        /// The limit, s.
        limit_s: f64,
    },
    /// The operator asked the run to stop (SIGINT, SIGTERM): the robot stops at once and the probe is
    /// retracted before the sweep ends as interrupted.
    Interrupt {
        /// What asked, in words (`SIGINT`), for the report.
        by: String,
    },
}

/// The role of the device a fault came from.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum DeviceRole {
    /// The robot arm.
    Robot,
    /// The ultrasound source.
    Ultrasound,
    /// The RGB-D camera.
    Camera,
    /// The marker source.
    Markers,
}

impl DeviceRole {
    /// The role's name in reports (`robot`, `ultrasound`, `camera`, `markers`).
    pub fn name(self) -> &'static str {
        match self {
            Self::Robot => "robot",
            Self::Ultrasound => "ultrasound",
            Self::Camera => "camera",
            Self::Markers => "markers",
        }
    }
}

/// What kind of device fault; the controller's response depends on it, never on the message.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum FaultKind {
    /// Nothing (fresh) arrived in time: for the robot, its state is stale.
    Late,
    /// The connection is gone.
    Disconnected,
    /// The peer sent something that cannot be used (a malformed or unexpected message).
    Malformed,
    /// A command was refused because it would leave the safety envelope.
    Refused,
    /// The device stopped itself (for example the robot's own force limit).
    DeviceStop,
    /// Local I/O failed (a replay file, a socket).
    Io,
}

impl FaultKind {
    /// The kind of a device error.
    pub fn of(error: &DeviceError) -> Self {
        match error {
            DeviceError::Timeout { .. } => Self::Late,
            DeviceError::Disconnected { .. } => Self::Disconnected,
            DeviceError::Protocol { .. } => Self::Malformed,
            DeviceError::Refused { .. } => Self::Refused,
            DeviceError::SafetyStop { .. } => Self::DeviceStop,
            DeviceError::Io { .. } => Self::Io,
        }
    }

    /// The kind's name in reports.
    pub fn name(self) -> &'static str {
        match self {
            Self::Late => "late",
            Self::Disconnected => "disconnected",
            Self::Malformed => "malformed",
            Self::Refused => "refused",
            Self::DeviceStop => "device_stop",
            Self::Io => "io",
        }
    }
}

/// How the controller answered a device fault.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum FaultResponse {
    /// A late robot state: the sweep halts while the state is stale and resumes when it is fresh again
    /// (aborting only after [`ControllerConfig::robot_stale_abort_s`]), as for a silent robot.
    HaltWhileStale,
    /// The source's connection dropped and it reconnects by itself: while no B-mode frame arrives the
    /// sweep halts (the frame watchdog, [`ControllerConfig::ultrasound_timeout_s`]) and resumes when
    /// frames come again, aborting only after [`ControllerConfig::ultrasound_abort_s`].
    HaltWhileSilent,
    /// The message was dropped and the sweep went on; the controller's own timeouts (camera, markers,
    /// frames) still watch the device.
    Skipped,
    /// The sweep was aborted (the robot stopped and held).
    Aborted,
}

impl FaultResponse {
    /// The response's name in reports.
    pub fn name(self) -> &'static str {
        match self {
            Self::HaltWhileStale => "halt_while_stale",
            Self::HaltWhileSilent => "halt_while_silent",
            Self::Skipped => "skipped",
            Self::Aborted => "aborted",
        }
    }
}

/// One device fault, or a run of the same fault (same role and kind, each within a second of the last).
#[derive(Debug, Clone, PartialEq)]
pub struct FaultRecord {
    /// When it first happened, s.
    pub time_s: f64,
    /// When it last happened, s.
    pub last_s: f64,
    /// How many times in this run.
    pub count: usize,
    /// The role of the device.
    pub role: DeviceRole,
    /// What kind of fault.
    pub kind: FaultKind,
    /// The device's words (the first of the run).
    pub message: String,
    /// What the controller did.
    pub response: FaultResponse,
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
    /// Interrupted by the operator: the robot was stopped and the probe is retracted along its axis;
    /// then the sweep ends (as aborted, with [`SweepLog::interrupted_by`] set).
    Stopping,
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
    /// No B-mode frame arrives while imaging (the stream stalled or its connection dropped).
    UltrasoundSilent,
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
    /// Device faults in order, repeats of one fault collapsed into one record.
    pub faults: Vec<FaultRecord>,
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
    /// Who interrupted the sweep (`SIGINT`), when the operator did.
    pub interrupted_by: Option<String>,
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

/// What a halt did to let the camera see the markers the arm hides.
#[derive(Debug, Clone, Copy, PartialEq)]
enum ViewClearing {
    /// Nothing yet.
    Untouched,
    /// The probe was lifted along its axis; `reached_s` once it got there.
    Lifted {
        /// When the lift was reached.
        reached_s: Option<f64>,
    },
    /// The lift did not uncover them: the probe was sent to its start pose.
    Parked,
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
    /// While imaging: since when (robot state time) the contact force has been out of its band.
    contact_lost_since_s: Option<f64>,
    /// Re-approaches made because the contact did not come back (see [`MAX_CONTACT_REAPPROACHES`]).
    contact_reapproaches: u32,
    /// The probe pose where the current descent started (for the contact-force sign check).
    descent_start: Option<Isometry3<f64>>,
    /// Consecutive robot states of this descent whose axial force reads as a reaction (see
    /// [`FORCE_SIGN_SAMPLES`]).
    reversed_force_samples: u32,
    /// The contact force's sign was seen to be right during a descent (logged once).
    force_sign_confirmed: bool,
    /// Where the current lift/retract move goes (fixed when it starts).
    lift_target: Option<Isometry3<f64>>,
    /// How far the controller went, in this halt, to clear the camera's view of the markers.
    view_clearing: ViewClearing,
    /// The probe's pose in the first robot state: where the arm stood while the camera saw every marker
    /// for the reference.
    start_pose: Option<Isometry3<f64>>,
    stop_requested_s: Option<f64>,
    /// The probe was measured inside the workspace box since the robot was first commanded (from then on,
    /// outside it ends the sweep).
    probe_was_inside: bool,
    /// When the newest B-mode frame arrived (system clock), and when the sweep last entered imaging: the
    /// frame watchdog's start.
    last_frame_s: Option<f64>,
    imaging_since_s: Option<f64>,
    /// When the operator's interrupt came (the retract has [`INTERRUPT_RETRACT_S`] from then).
    interrupted_s: Option<f64>,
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
            contact_lost_since_s: None,
            contact_reapproaches: 0,
            descent_start: None,
            reversed_force_samples: 0,
            force_sign_confirmed: false,
            lift_target: None,
            view_clearing: ViewClearing::Untouched,
            start_pose: None,
            stop_requested_s: None,
            interrupted_s: None,
            last_frame_s: None,
            imaging_since_s: None,
            probe_was_inside: false,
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
                Phase::Halted(HaltCause::UltrasoundSilent) => "halted: ultrasound silent",
                Phase::Finishing => "retract",
                Phase::Stopping => "interrupted: retract",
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
            Event::Ultrasound(frame) => self.on_ultrasound(*frame, now_s, &mut out),
            Event::DeviceFault { role, kind, message } => {
                let response = match (role, kind) {
                    (DeviceRole::Robot, FaultKind::Late) => FaultResponse::HaltWhileStale,
                    (_, FaultKind::Late | FaultKind::Malformed) => FaultResponse::Skipped,
                    // The OpenIGTLink client reconnects by itself; while no frame comes the sweep is
                    // halted by the frame watchdog, and ends after `ultrasound_abort_s`.
                    (DeviceRole::Ultrasound, FaultKind::Disconnected) => FaultResponse::HaltWhileSilent,
                    _ => FaultResponse::Aborted,
                };
                self.on_device_fault(role, kind, &message, response, now_s, &mut out);
            }
            Event::CommandFailed { kind, message } => {
                self.on_device_fault(
                    DeviceRole::Robot,
                    kind,
                    &message,
                    FaultResponse::Aborted,
                    now_s,
                    &mut out,
                );
            }
            Event::TimeLimit { limit_s } => self.abort(
                format!("the sweep did not finish within {limit_s:.0} s"),
                now_s,
                &mut out,
            ),
            Event::Interrupt { by } => self.interrupt(by, now_s, &mut out),
        }
        self.release_frames(now_s, &mut out);
        if self.phase != phase_before {
            self.log
                .timeline
                .push((now_s, format!("phase {:?} -> {:?}", phase_before, self.phase)));
        }
        out
    }
}
