//! The device roles of the system, as traits: sources (ultrasound, RGB-D camera, markers) and a sink
//! (the robot arm). The digital twin, replay and the real drivers implement the same traits, so a
//! configuration picks one per role.
//!
//! Time: every message carries its acquisition time on the **system clock** (seconds, [`Clock`]); a driver
//! converts its device's timestamps once, at its boundary. Decisions use these times, never the wall clock,
//! so the controller runs on a simulated clock in tests.
//!
//! ```text
//!   base --base_from_probe--> probe --probe_from_image--> image      (robot + calibration)
//!   camera: markers and surfaces in camera mm; base_from_camera from the hand-eye calibration
//! ```

use marus_engine::GrayImage;
use marus_pipeline::CameraIntrinsics;
use nalgebra::{Isometry3, Matrix4, Point3, Vector3};

/// A measurement with its acquisition time on the system clock.
#[derive(Debug, Clone, PartialEq)]
pub struct Stamped<T> {
    /// Acquisition time, seconds on the system clock.
    pub time_s: f64,
    /// The measurement.
    pub value: T,
}

impl<T> Stamped<T> {
    /// Wraps `value` taken at `time_s`.
    pub fn new(time_s: f64, value: T) -> Self {
        Self { time_s, value }
    }
}

/// The system clock: monotonic seconds. Real runs use [`SystemClock`]; the digital twin a simulated one.
pub trait Clock: Send + Sync {
    /// Seconds since the clock's epoch.
    fn now_s(&self) -> f64;
}

/// Monotonic wall time since the clock was made.
#[derive(Debug, Clone)]
pub struct SystemClock {
    start: std::time::Instant,
}

impl SystemClock {
    /// Starts the clock at 0.
    pub fn new() -> Self {
        Self {
            start: std::time::Instant::now(),
        }
    }
}

impl Default for SystemClock {
    fn default() -> Self {
        Self::new()
    }
}

impl Clock for SystemClock {
    fn now_s(&self) -> f64 {
        self.start.elapsed().as_secs_f64()
    }
}

/// Why a device call failed. Variants are what a caller can act on.
#[derive(Debug, thiserror::Error)]
pub enum DeviceError {
    /// The connection is gone; the device may come back (reconnect) or not.
    #[error("{device}: disconnected ({reason})")]
    Disconnected {
        /// Which device.
        device: String,
        /// What happened.
        reason: String,
    },
    /// Nothing arrived within the allowed time.
    #[error("{device}: no answer within {waited_s:.3} s")]
    Timeout {
        /// Which device.
        device: String,
        /// How long we waited.
        waited_s: f64,
    },
    /// The peer sent something we cannot accept.
    #[error("{device}: protocol error: {message}")]
    Protocol {
        /// Which device.
        device: String,
        /// What was wrong.
        message: String,
    },
    /// A command was refused because it would leave the safety envelope.
    #[error("{device}: command refused: {violation}")]
    Refused {
        /// Which device.
        device: String,
        /// The violated limit.
        #[source]
        violation: SafetyViolation,
    },
    /// A device-side stop (e.g. the robot's own force limit) happened.
    #[error("{device}: safety stop: {reason}")]
    SafetyStop {
        /// Which device.
        device: String,
        /// What the device reported.
        reason: String,
    },
    /// Local I/O failed.
    #[error("{device}: {source}")]
    Io {
        /// Which device.
        device: String,
        /// The underlying error.
        #[source]
        source: std::io::Error,
    },
}

// ---------------------------------------------------------------------------------------------------------
// Robot

/// Contact force and torque measured at the probe tip, in the probe frame (z = probe axis, into the tissue).
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct Wrench {
    /// Force, newtons.
    pub force_n: Vector3<f64>,
    /// Torque, newton-metres.
    pub torque_nm: Vector3<f64>,
}

/// How the arm is being controlled.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum ControlMode {
    /// Stiff Cartesian position control.
    #[default]
    Position,
    /// Compliant along the probe axis, holding a contact force (iiwa `DESIRED_FORCE`).
    DesiredForce,
}

/// One command to the arm: where the probe should go, and how hard to press.
#[derive(Debug, Clone, PartialEq)]
pub struct RobotCommand {
    /// Target pose of the probe in the robot base frame (mm).
    pub base_from_probe: Isometry3<f64>,
    /// Contact-force setpoint along the probe axis (N); `None` = position control.
    pub contact_force_n: Option<f64>,
    /// Cartesian speed limit for reaching the target, mm/s.
    pub max_speed_mm_s: f64,
}

/// What the arm reports.
#[derive(Debug, Clone, PartialEq)]
pub struct RobotState {
    /// Measured pose of the probe in the base frame (mm).
    pub base_from_probe: Isometry3<f64>,
    /// Measured wrench at the probe, probe frame.
    pub wrench: Wrench,
    /// Current control mode.
    pub mode: ControlMode,
    /// True while the arm is halted (after `stop` or a device-side safety stop).
    pub halted: bool,
}

/// The robot arm (a sink for commands, a source of its state).
pub trait RobotArm: Send {
    /// A short name for messages.
    fn name(&self) -> &str;
    /// Sends a motion command. Implementations check it against their own safety envelope too.
    fn command(&mut self, command: &RobotCommand) -> Result<(), DeviceError>;
    /// The newest state received, if any.
    fn latest_state(&mut self) -> Result<Option<Stamped<RobotState>>, DeviceError>;
    /// Halts the arm where it is (holds position, releases the force setpoint).
    fn stop(&mut self) -> Result<(), DeviceError>;
}

// ---------------------------------------------------------------------------------------------------------
// Ultrasound

/// One B-mode frame from the scanner.
#[derive(Debug, Clone, PartialEq)]
pub struct UltrasoundFrame {
    /// The image, MF orientation (x lateral, y depth downwards).
    pub image: GrayImage,
    /// Pixel -> probe mm (the probe calibration with the pixel spacing).
    pub probe_from_image: Matrix4<f64>,
    /// When the source tracks the probe itself (PLUS Server's `Image_Reference`), its pose; else `None` and
    /// the pose comes from the robot state at the frame's time.
    pub reference_from_image: Option<Matrix4<f64>>,
}

/// An ultrasound image source.
pub trait UltrasoundSource: Send {
    /// A short name for messages.
    fn name(&self) -> &str;
    /// Every frame that arrived since the last poll, oldest first (never silently dropped).
    fn poll(&mut self) -> Result<Vec<Stamped<UltrasoundFrame>>, DeviceError>;
    /// Frames the source itself had to discard (e.g. a full receive buffer), counted since start.
    fn dropped_frames(&self) -> u64 {
        0
    }
    /// What arrived but could not be used, in words, one line per kind (for the sweep report and the
    /// CLI): for example IMAGE messages from an unexpected device name.
    fn warnings(&self) -> Vec<String> {
        Vec::new()
    }
}

// ---------------------------------------------------------------------------------------------------------
// RGB-D camera

// The frame type is the pipeline's (`marus_pipeline::images::RgbdFrame`: `rgb`, `depth` in mm registered to
// colour with 0 = no reading, `ir`), so camera drivers hand the planner exactly what it consumes.
pub use marus_pipeline::images::{DepthImage, IrImage, RgbdFrame};

/// An RGB-D camera (Azure Kinect).
pub trait RgbdCamera: Send {
    /// A short name for messages.
    fn name(&self) -> &str;
    /// The colour camera's intrinsics.
    fn intrinsics(&mut self) -> Result<CameraIntrinsics, DeviceError>;
    /// The newest frame since the last poll, if any.
    fn poll(&mut self) -> Result<Option<Stamped<RgbdFrame>>, DeviceError>;
}

// ---------------------------------------------------------------------------------------------------------
// Markers

/// One passive marker seen by the camera.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct MarkerObservation {
    /// A stable id when the source tracks identities, else `None`.
    pub id: Option<u32>,
    /// Sphere centre in the camera frame, mm.
    pub position_camera_mm: Point3<f64>,
}

/// A source of passive-marker positions (camera-based detection, or an optical tracker).
pub trait MarkerSource: Send {
    /// A short name for messages.
    fn name(&self) -> &str;
    /// Every marker set measured since the last poll, oldest first. A set may lack occluded markers.
    fn poll(&mut self) -> Result<Vec<Stamped<Vec<MarkerObservation>>>, DeviceError>;
}

pub use crate::safety::{SafetyLimits, SafetyViolation, WorkspaceBox};
