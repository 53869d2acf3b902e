//! `SYSTEM.toml`: which device plays each role (robot, ultrasound, camera, markers) and how the sweep is
//! run, and a sweep on the devices it names (`marus sweep --config SYSTEM.toml --output DIR`).
//!
//! ```text
//!   [robot]       driver = sim | replay | ros_iiwa     ([robot.ros_iiwa]: iiwa_stack over ROS 1)
//!   [ultrasound]  driver = sim | replay | igtl         ([ultrasound.igtl]: SUPRA / PLUS Server over OpenIGTLink)
//!   [camera]      driver = sim | replay | ros_kinect   ([camera.ros_kinect]: Azure Kinect ROS driver)
//!   [markers]     driver = sim | replay | ros_kinect   (spheres detected in the Kinect's IR image)
//!   [controller] [limits] [calibration] [run]          sweep settings, safety envelope, base_from_camera, volume
//!   [replay]  folder = "."   (the sweep folder the `replay` roles play)     [sim]  scenario = "FILE.toml"
//! ```
//!
//! Rules: unknown keys and roles are errors naming the key; relative paths are relative to the config
//! file's folder; `sim` plays every role or none (the twin's devices share one simulated world, whose
//! scenario also gives the sweep settings); the real drivers over ROS need a build with `--features ros`.
//! Every role `replay` (and `realtime = false`) replays on a simulated clock as fast as the CPU allows;
//! any real device puts the run on the system clock, in real time.
//!
//! Every sweep leaves `replay.toml` in its output folder ([`SystemConfig::replay_of`]): every role
//! `replay` over that folder, with the controller, safety, calibration and run settings of the original,
//! so `marus sweep --config DIR/replay.toml --output OTHER` re-runs it offline through the controller.

use std::path::{Path, PathBuf};
use std::sync::Arc;

use marus_drivers::igtl::{
    ClientOptions, DeviceClock, IgtlUltrasoundSource, PoseSource, ProbeCalibration, ReadOptions,
    UltrasoundStreamConfig, device_names,
};
use marus_drivers::replay::{
    Recording, ReplayCamera, ReplayClock, ReplayMarkers, ReplayRobot, ReplayTimeline, ReplayUltrasound,
};
use marus_drivers::ros::{RigidTransformConfig, RosIiwaConfig, RosKinectConfig};
use marus_drivers::sim::Scenario;
use marus_drivers::{
    Clock, DeviceError, MarkerObservation, MarkerSource, RgbdCamera, RobotArm, SafetyLimits, Stamped,
    SystemClock, UltrasoundSource, WorkspaceBox,
};
use marus_engine::compound::{
    Accumulation, BackendChoice, CompoundConfig, CompounderOptions, DEFAULT_ACCUMULATION, Method,
};
use marus_pipeline::CameraIntrinsics;
use marus_pipeline::markers::{MarkerParams, detect_markers};
use nalgebra::{Isometry3, Matrix4, Point3, Quaternion, Translation3, UnitQuaternion};
use serde::{Deserialize, Serialize};

use super::common::{SessionError, SessionOutcome, SessionRun, run_session};
use crate::controller::runner::{Devices, Pacing, RunOptions};
use crate::controller::{ControllerConfig, SweepController};

/// Why a `SYSTEM.toml` cannot be used.
#[derive(Debug, thiserror::Error)]
pub enum SystemConfigError {
    /// The file could not be read.
    #[error("{path}: {source}")]
    Read {
        /// The file.
        path: PathBuf,
        /// What failed.
        #[source]
        source: std::io::Error,
    },
    /// The TOML is malformed, or has an unknown key or role, or a value of the wrong type (the parser's
    /// message names the key and the line).
    #[error("{path}: {message}")]
    Parse {
        /// The file.
        path: PathBuf,
        /// The parser's message.
        message: String,
    },
    /// A key has a value that cannot work.
    #[error("{path}: `{key}` {problem}")]
    Invalid {
        /// The file.
        path: PathBuf,
        /// The dotted key.
        key: String,
        /// What is wrong.
        problem: String,
    },
    /// A real driver over ROS was asked for in a build without the ROS drivers.
    #[error(
        "{path}: `{role}.driver = \"{driver}\"` needs the ROS drivers, which this build of marus does not \
         include: rebuild with `cargo build --release --features ros` (or `cargo run --release --features \
         ros -- sweep --config ...`)"
    )]
    NeedsRos {
        /// The file.
        path: PathBuf,
        /// The role.
        role: &'static str,
        /// The driver asked for.
        driver: &'static str,
    },
}

// ---------------------------------------------------------------------------------------------------------
// The file's schema

/// A whole `SYSTEM.toml`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SystemConfig {
    /// `[robot]`.
    pub robot: RobotRole,
    /// `[ultrasound]`.
    pub ultrasound: UltrasoundRole,
    /// `[camera]`.
    pub camera: CameraRole,
    /// `[markers]`.
    pub markers: MarkersRole,
    /// `[controller]`: how the sweep is executed.
    #[serde(default)]
    pub controller: ControllerSection,
    /// `[limits]`: the safety envelope (the controller's, and the robot driver's own).
    #[serde(default)]
    pub limits: LimitsSection,
    /// `[calibration]`: `base_from_camera` and the volume's frame.
    #[serde(default)]
    pub calibration: CalibrationSection,
    /// `[run]`: loop period, time limit, volume.
    #[serde(default)]
    pub run: RunSection,
    /// `[replay]`: the sweep folder the `replay` roles play.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub replay: Option<ReplaySection>,
    /// `[sim]`: the digital twin's scenario.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub sim: Option<SimSection>,
}

/// The robot's driver.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum RobotDriver {
    /// The digital twin's arm.
    Sim,
    /// The states of a sweep folder's `robot.jsonl` (or its recording's `ProbeToBase`).
    Replay,
    /// KUKA LBR iiwa through `iiwa_stack` (ROS 1).
    RosIiwa,
}

/// `[robot]`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RobotRole {
    /// Which driver.
    pub driver: RobotDriver,
    /// `[robot.ros_iiwa]` (defaults: `iiwa_stack`'s names, robot `iiwa`, master on localhost).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub ros_iiwa: Option<RosIiwaConfig>,
}

/// The ultrasound source's driver.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum UltrasoundDriver {
    /// The digital twin's probe.
    Sim,
    /// The frames of a sweep folder's `recording.igs.mha`.
    Replay,
    /// An OpenIGTLink stream (SUPRA driving the Cephasonics Cicada, or PLUS Server).
    Igtl,
}

/// `[ultrasound]`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct UltrasoundRole {
    /// Which driver.
    pub driver: UltrasoundDriver,
    /// `[ultrasound.igtl]`.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub igtl: Option<IgtlSection>,
}

/// What the OpenIGTLink sender is.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "snake_case")]
pub enum IgtlStream {
    /// SUPRA's OpenIGTLink output: IMAGE device `IGTL`, no tracking (the pose is the robot's).
    #[default]
    Supra,
    /// PLUS Server's `Image_Reference` (the `ImageToReference` matrix embedded in each IMAGE).
    PlusImageReference,
    /// PLUS Server's image plus `ProbeToTracker` (and `ReferenceToTracker`) TRANSFORMs.
    PlusTransforms,
}

/// How the sender's timestamps relate to this host's clock.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "snake_case")]
pub enum IgtlClock {
    /// Decided on the first message (unset -> arrival, near our Unix time -> unix, else relative).
    #[default]
    Auto,
    /// The sender stamps with Unix time on a synchronised clock (SUPRA, PLUS Server).
    Unix,
    /// Only the sender's rate is trusted; the offset is measured at the first message.
    Relative,
    /// The arrival time is used.
    Arrival,
}

/// `[ultrasound.igtl]`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct IgtlSection {
    /// `host:port` of the sender's OpenIGTLink server (SUPRA and PLUS Server listen on 18944).
    pub address: String,
    /// What the sender is.
    pub stream: IgtlStream,
    /// IMAGE device name; absent: the name the sender really uses for that stream (`IGTL` for SUPRA,
    /// `Image_Reference` / `Image_Image` for PLUS Server, which names IMAGEs
    /// `<Name>_<EmbeddedTransformToFrame>`).
    pub image_device: Option<String>,
    /// `plus_transforms`: device name of `ProbeToTracker`.
    pub probe_to_tracker: String,
    /// `plus_transforms`: device name of `ReferenceToTracker`; empty = compound in the tracker frame.
    pub reference_to_tracker: String,
    /// `plus_transforms`: largest time between an image and the transform used for it, s.
    pub pairing_tolerance_s: f64,
    /// The probe calibration `ImageToProbe` (PLUS name; marus `probe_from_image`), row-major 4x4, mm per
    /// pixel inside; absent: the IMAGE's spacing with the probe origin at the middle of the top row.
    pub image_to_probe: Option<Vec<f64>>,
    /// How to convert the sender's timestamps.
    pub clock: IgtlClock,
    /// Largest message body accepted, MiB (larger ones are refused before any allocation).
    pub max_body_mib: u64,
    /// Timeout of one connection attempt, s.
    pub connect_timeout_s: f64,
    /// Most messages buffered for the controller.
    pub queue_messages: usize,
}

impl Default for IgtlSection {
    fn default() -> Self {
        Self {
            address: "localhost:18944".into(),
            stream: IgtlStream::Supra,
            image_device: None,
            probe_to_tracker: device_names::PLUS_PROBE_TO_TRACKER.into(),
            reference_to_tracker: device_names::PLUS_REFERENCE_TO_TRACKER.into(),
            pairing_tolerance_s: 0.05,
            image_to_probe: None,
            clock: IgtlClock::Auto,
            max_body_mib: 64,
            connect_timeout_s: 2.0,
            queue_messages: 512,
        }
    }
}

/// The RGB-D camera's driver.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum CameraDriver {
    /// The digital twin's camera.
    Sim,
    /// The frames of a sweep folder's `camera/`.
    Replay,
    /// Azure Kinect through its ROS driver.
    RosKinect,
}

/// `[camera]`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CameraRole {
    /// Which driver.
    pub driver: CameraDriver,
    /// `[camera.ros_kinect]` (defaults: the Azure Kinect ROS driver's `driver.launch` topics).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub ros_kinect: Option<RosKinectConfig>,
}

/// The marker source's driver.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum MarkersDriver {
    /// The digital twin's marker source.
    Sim,
    /// The sets of a sweep folder's `markers.jsonl`.
    Replay,
    /// Spheres detected in every IR frame of the Azure Kinect (its own subscription to the driver).
    RosKinect,
}

/// `[markers]`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct MarkersRole {
    /// Which driver.
    pub driver: MarkersDriver,
    /// `[markers.ros_kinect]`; absent: `[camera.ros_kinect]` with the node name suffixed `_markers`.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub ros_kinect: Option<RosKinectConfig>,
    /// Radius of the passive spheres, mm (detection in IR).
    #[serde(default = "default_sphere_radius_mm")]
    pub sphere_radius_mm: f64,
}

fn default_sphere_radius_mm() -> f64 {
    MarkerParams::default().sphere_radius_mm
}

/// `[controller]`: the sweep controller's settings (see `ControllerConfig` for each).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
#[allow(missing_docs)] // each field is the `ControllerConfig` field of the same name
pub struct ControllerSection {
    pub sweep_speed_mm_s: f64,
    pub contact_force_n: f64,
    pub contact_band_n: f64,
    pub contact_settle_s: f64,
    pub approach_height_mm: f64,
    pub transit_speed_mm_s: f64,
    pub descent_speed_mm_s: f64,
    pub position_tolerance_mm: f64,
    pub lead_mm: f64,
    pub holdback_s: f64,
    pub resume_overlap_mm: f64,
    pub max_pose_extrapolation_s: f64,
    pub camera_timeout_s: f64,
    pub robot_stale_abort_s: f64,
    pub blind_abort_s: f64,
    pub planning_attempts: usize,
    pub marker_association_mm: f64,
}

impl Default for ControllerSection {
    fn default() -> Self {
        Self::of(&ControllerConfig::default())
    }
}

impl ControllerSection {
    /// The section of a controller configuration (its vision and planning parameters are not in the file).
    pub fn of(c: &ControllerConfig) -> Self {
        Self {
            sweep_speed_mm_s: c.sweep_speed_mm_s,
            contact_force_n: c.contact_force_n,
            contact_band_n: c.contact_band_n,
            contact_settle_s: c.contact_settle_s,
            approach_height_mm: c.approach_height_mm,
            transit_speed_mm_s: c.transit_speed_mm_s,
            descent_speed_mm_s: c.descent_speed_mm_s,
            position_tolerance_mm: c.position_tolerance_mm,
            lead_mm: c.lead_mm,
            holdback_s: c.holdback_s,
            resume_overlap_mm: c.resume_overlap_mm,
            max_pose_extrapolation_s: c.max_pose_extrapolation_s,
            camera_timeout_s: c.camera_timeout_s,
            robot_stale_abort_s: c.robot_stale_abort_s,
            blind_abort_s: c.blind_abort_s,
            planning_attempts: c.planning_attempts,
            marker_association_mm: c.marker_association_mm,
        }
    }

    fn positive_fields(&self) -> [(&'static str, f64); 16] {
        [
            ("sweep_speed_mm_s", self.sweep_speed_mm_s),
            ("contact_force_n", self.contact_force_n),
            ("contact_band_n", self.contact_band_n),
            ("contact_settle_s", self.contact_settle_s),
            ("approach_height_mm", self.approach_height_mm),
            ("transit_speed_mm_s", self.transit_speed_mm_s),
            ("descent_speed_mm_s", self.descent_speed_mm_s),
            ("position_tolerance_mm", self.position_tolerance_mm),
            ("lead_mm", self.lead_mm),
            ("holdback_s", self.holdback_s),
            ("resume_overlap_mm", self.resume_overlap_mm),
            ("max_pose_extrapolation_s", self.max_pose_extrapolation_s),
            ("camera_timeout_s", self.camera_timeout_s),
            ("robot_stale_abort_s", self.robot_stale_abort_s),
            ("blind_abort_s", self.blind_abort_s),
            ("marker_association_mm", self.marker_association_mm),
        ]
    }
}

/// `[limits]`: the safety envelope, enforced by the controller on every command and by the robot driver.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct LimitsSection {
    /// Highest force setpoint and measured force, N.
    pub max_force_n: f64,
    /// Highest Cartesian probe speed, mm/s.
    pub max_speed_mm_s: f64,
    /// Workspace box of the probe, minimum corner, robot base frame, mm.
    pub workspace_min_mm: [f64; 3],
    /// Maximum corner, mm.
    pub workspace_max_mm: [f64; 3],
    /// A robot state older than this stops the sweep, s.
    pub max_state_age_s: f64,
}

impl Default for LimitsSection {
    fn default() -> Self {
        Self::of(&ControllerConfig::default().safety)
    }
}

impl LimitsSection {
    /// The section of a safety envelope.
    pub fn of(l: &SafetyLimits) -> Self {
        let (lo, hi) = (l.workspace.min_mm, l.workspace.max_mm);
        Self {
            max_force_n: l.max_force_n,
            max_speed_mm_s: l.max_speed_mm_s,
            workspace_min_mm: [lo.x, lo.y, lo.z],
            workspace_max_mm: [hi.x, hi.y, hi.z],
            max_state_age_s: l.max_state_age_s,
        }
    }

    /// The envelope.
    pub fn limits(&self) -> SafetyLimits {
        SafetyLimits {
            max_force_n: self.max_force_n,
            max_speed_mm_s: self.max_speed_mm_s,
            workspace: WorkspaceBox {
                min_mm: Point3::from(self.workspace_min_mm),
                max_mm: Point3::from(self.workspace_max_mm),
            },
            max_state_age_s: self.max_state_age_s,
        }
    }
}

/// `[calibration]`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, Default)]
#[serde(default, deny_unknown_fields)]
pub struct CalibrationSection {
    /// `base_from_camera` (hand-eye calibration): translation mm, quaternion `[x, y, z, w]`.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub base_from_camera: Option<RigidTransformConfig>,
    /// Or the `CALIB.json` written by `marus calibrate` (its row-major `base_from_camera`).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub base_from_camera_file: Option<PathBuf>,
    /// The volume's frame: `object_from_base`; absent = the robot base frame.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub object_from_base: Option<RigidTransformConfig>,
}

/// `[run]`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct RunSection {
    /// Controller loop period, s.
    pub tick_s: f64,
    /// The sweep is aborted after this long, s.
    pub max_duration_s: f64,
    /// Isotropic voxel spacing of the volumes, mm.
    pub spacing_mm: f64,
    /// Compounding method: `pnn`, `linear` or `vnn` (the other compounding settings are the defaults).
    pub method: String,
    /// Compounding backend: `auto`, `gpu` or `cpu`.
    pub backend: String,
    /// How MEAN accumulates: `order-free` (the true weighted mean, the default) or `plus` (PLUS's
    /// running mean, rounded at every step).
    pub accumulation: String,
    /// Margin around the planned sweep in the live volume, mm.
    pub volume_margin_mm: f64,
}

impl Default for RunSection {
    fn default() -> Self {
        let run = RunOptions::default();
        Self {
            tick_s: run.tick_s,
            max_duration_s: run.max_duration_s,
            spacing_mm: run.spacing_mm,
            method: run.compound.method.name().into(),
            backend: backend_name(run.compounder.backend).into(),
            accumulation: run.compound.accumulation.name().into(),
            volume_margin_mm: run.volume_margin_mm,
        }
    }
}

fn backend_name(backend: BackendChoice) -> &'static str {
    match backend {
        BackendChoice::Auto => "auto",
        BackendChoice::Gpu => "gpu",
        BackendChoice::Cpu => "cpu",
    }
}

/// `[replay]`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct ReplaySection {
    /// The sweep folder (`recording.igs.mha`, `robot.jsonl`, `markers.jsonl`, `camera/`).
    pub folder: PathBuf,
    /// Replay in real time on the system clock (always so when a real device takes part).
    pub realtime: bool,
}

impl Default for ReplaySection {
    fn default() -> Self {
        Self {
            folder: PathBuf::from("."),
            realtime: false,
        }
    }
}

/// `[sim]`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, Default)]
#[serde(default, deny_unknown_fields)]
pub struct SimSection {
    /// The scenario file; absent: the built-in demo.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub scenario: Option<PathBuf>,
}

// ---------------------------------------------------------------------------------------------------------
// Reading, checking, writing

/// A rigid transform of the file (the quaternion is used as written when it is unit length, so a written
/// pose reads back bit for bit).
fn rigid_from_config(t: &RigidTransformConfig) -> Option<Isometry3<f64>> {
    let [x, y, z, w] = t.rotation_xyzw;
    let q = Quaternion::new(w, x, y, z);
    let finite = t
        .translation_mm
        .iter()
        .chain(t.rotation_xyzw.iter())
        .all(|v| v.is_finite());
    let norm = q.norm();
    if !finite || norm < 1e-6 {
        return None;
    }
    let rotation = if (norm - 1.0).abs() <= 1e-6 {
        UnitQuaternion::new_unchecked(q)
    } else {
        UnitQuaternion::from_quaternion(q)
    };
    let [tx, ty, tz] = t.translation_mm;
    Some(Isometry3::from_parts(Translation3::new(tx, ty, tz), rotation))
}

fn config_of_rigid(pose: &Isometry3<f64>) -> RigidTransformConfig {
    let t = pose.translation.vector;
    let q = pose.rotation.coords;
    RigidTransformConfig {
        translation_mm: [t.x, t.y, t.z],
        rotation_xyzw: [q.x, q.y, q.z, q.w],
    }
}

/// `CALIB.json` of `marus calibrate`.
#[derive(Deserialize)]
struct CalibrationFile {
    base_from_camera: Vec<f64>,
}

fn rigid_from_row_major(values: &[f64]) -> Option<Isometry3<f64>> {
    (values.len() == 16)
        .then(|| Matrix4::from_row_slice(values))
        .and_then(|m| marus_drivers::replay::recording::rigid_from_matrix(&m))
}

/// The parser's message (line, column, the offending key), prefixed with the table it is in.
fn parse_message(error: &toml::de::Error, text: &str) -> String {
    let message = error.to_string().trim_end().to_string();
    let table = error.span().and_then(|span| {
        text.get(..span.start)?
            .lines()
            .rev()
            .map(str::trim)
            .find(|line| line.starts_with('['))
            .map(|header| header.split('#').next().unwrap_or(header).trim().to_string())
    });
    match table {
        Some(table) => format!("in {table}: {message}"),
        None => message,
    }
}

impl SystemConfig {
    /// Reads and checks `path`.
    pub fn from_file(path: &Path) -> Result<Self, SystemConfigError> {
        let text = std::fs::read_to_string(path).map_err(|source| SystemConfigError::Read {
            path: path.to_path_buf(),
            source,
        })?;
        Self::from_toml_str(&text, path)
    }

    /// Parses and checks `text` (`path` is used in messages).
    pub fn from_toml_str(text: &str, path: &Path) -> Result<Self, SystemConfigError> {
        let config: Self = toml::from_str(text).map_err(|e| SystemConfigError::Parse {
            path: path.to_path_buf(),
            message: parse_message(&e, text),
        })?;
        config.validate(path)?;
        Ok(config)
    }

    /// The file's text.
    pub fn to_toml_string(&self) -> String {
        let body = toml::to_string(self).unwrap_or_else(|e| format!("# could not serialise: {e}\n"));
        format!(
            "# marus SYSTEM.toml (see docs/SYSTEM.example.toml for every key)\n\
             # `marus sweep --config THIS_FILE --output DIR` re-runs the sweep of this folder offline.\n\n{body}"
        )
    }

    /// The configuration replaying the sweep folder `folder` (relative to where the file is written):
    /// every role `replay`, with the controller, safety, calibration and run settings of `session`.
    pub fn replay_of(folder: &str, session: &SessionRun<'_>) -> Self {
        let run = session.run_options;
        Self {
            robot: RobotRole {
                driver: RobotDriver::Replay,
                ros_iiwa: None,
            },
            ultrasound: UltrasoundRole {
                driver: UltrasoundDriver::Replay,
                igtl: None,
            },
            camera: CameraRole {
                driver: CameraDriver::Replay,
                ros_kinect: None,
            },
            markers: MarkersRole {
                driver: MarkersDriver::Replay,
                ros_kinect: None,
                sphere_radius_mm: default_sphere_radius_mm(),
            },
            controller: ControllerSection::of(session.controller_config),
            limits: LimitsSection::of(&session.controller_config.safety),
            calibration: CalibrationSection {
                base_from_camera: Some(config_of_rigid(&session.base_from_camera)),
                base_from_camera_file: None,
                object_from_base: Some(config_of_rigid(&session.object_from_base)),
            },
            run: RunSection {
                tick_s: run.tick_s,
                max_duration_s: run.max_duration_s,
                spacing_mm: run.spacing_mm,
                method: run.compound.method.name().into(),
                backend: backend_name(run.compounder.backend).into(),
                accumulation: run.compound.accumulation.name().into(),
                volume_margin_mm: run.volume_margin_mm,
            },
            replay: Some(ReplaySection {
                folder: PathBuf::from(folder),
                realtime: false,
            }),
            sim: None,
        }
    }

    /// Which roles are played by the twin: `Some(true)` all, `Some(false)` none, `None` some.
    fn all_sim(&self) -> Option<bool> {
        let sims = [
            self.robot.driver == RobotDriver::Sim,
            self.ultrasound.driver == UltrasoundDriver::Sim,
            self.camera.driver == CameraDriver::Sim,
            self.markers.driver == MarkersDriver::Sim,
        ];
        match sims.iter().filter(|s| **s).count() {
            0 => Some(false),
            4 => Some(true),
            _ => None,
        }
    }

    /// Whether any role is played by a real device.
    pub fn any_real(&self) -> bool {
        self.robot.driver == RobotDriver::RosIiwa
            || self.ultrasound.driver == UltrasoundDriver::Igtl
            || self.camera.driver == CameraDriver::RosKinect
            || self.markers.driver == MarkersDriver::RosKinect
    }

    /// Whether any role replays a sweep folder.
    pub fn any_replay(&self) -> bool {
        self.robot.driver == RobotDriver::Replay
            || self.ultrasound.driver == UltrasoundDriver::Replay
            || self.camera.driver == CameraDriver::Replay
            || self.markers.driver == MarkersDriver::Replay
    }

    /// Checks every value; the error names the first bad key.
    pub fn validate(&self, path: &Path) -> Result<(), SystemConfigError> {
        let invalid = |key: String, problem: String| SystemConfigError::Invalid {
            path: path.to_path_buf(),
            key,
            problem,
        };
        let positive = |key: String, v: f64| {
            if v.is_finite() && v > 0.0 {
                Ok(())
            } else {
                Err(invalid(key, format!("must be a finite number > 0, got {v}")))
            }
        };
        if self.all_sim().is_none() {
            return Err(invalid(
                "robot.driver".into(),
                "and the other roles: `sim` plays every role or none (the twin's devices share one \
                 simulated world)"
                    .into(),
            ));
        }
        if self.all_sim() == Some(true) {
            if self.controller != ControllerSection::default() || self.limits != LimitsSection::default() {
                return Err(invalid(
                    "controller".into(),
                    "with every role `sim`, the sweep settings and limits come from the scenario ([sweep]) \
                     and the twin: remove [controller] and [limits]"
                        .into(),
                ));
            }
        } else if self.sim.is_some() {
            return Err(invalid(
                "sim".into(),
                "is used only when every role is `sim`".into(),
            ));
        }
        for (key, v) in self.controller.positive_fields() {
            positive(format!("controller.{key}"), v)?;
        }
        if self.controller.planning_attempts == 0 {
            return Err(invalid(
                "controller.planning_attempts".into(),
                "must be at least 1".into(),
            ));
        }
        let l = &self.limits;
        positive("limits.max_force_n".into(), l.max_force_n)?;
        positive("limits.max_speed_mm_s".into(), l.max_speed_mm_s)?;
        positive("limits.max_state_age_s".into(), l.max_state_age_s)?;
        for i in 0..3 {
            let (lo, hi) = (l.workspace_min_mm[i], l.workspace_max_mm[i]);
            if !(lo.is_finite() && hi.is_finite() && lo < hi) {
                return Err(invalid(
                    "limits.workspace_max_mm".into(),
                    format!("must exceed workspace_min_mm on every axis (axis {i}: {lo} .. {hi})"),
                ));
            }
        }
        if self.controller.contact_force_n > l.max_force_n {
            return Err(invalid(
                "controller.contact_force_n".into(),
                format!(
                    "{} N is over limits.max_force_n = {} N",
                    self.controller.contact_force_n, l.max_force_n
                ),
            ));
        }
        for (key, speed) in [
            ("controller.sweep_speed_mm_s", self.controller.sweep_speed_mm_s),
            (
                "controller.transit_speed_mm_s",
                self.controller.transit_speed_mm_s,
            ),
            (
                "controller.descent_speed_mm_s",
                self.controller.descent_speed_mm_s,
            ),
        ] {
            if speed > l.max_speed_mm_s {
                return Err(invalid(
                    key.into(),
                    format!(
                        "{speed} mm/s is over limits.max_speed_mm_s = {} mm/s",
                        l.max_speed_mm_s
                    ),
                ));
            }
        }
        let c = &self.calibration;
        for (key, t) in [
            ("calibration.base_from_camera", &c.base_from_camera),
            ("calibration.object_from_base", &c.object_from_base),
        ] {
            if let Some(t) = t
                && rigid_from_config(t).is_none()
            {
                return Err(invalid(
                    key.into(),
                    "needs finite translation_mm and a non-zero rotation_xyzw".into(),
                ));
            }
        }
        if c.base_from_camera.is_some() && c.base_from_camera_file.is_some() {
            return Err(invalid(
                "calibration.base_from_camera_file".into(),
                "and calibration.base_from_camera are both given: keep one".into(),
            ));
        }
        if self.all_sim() == Some(false) && c.base_from_camera.is_none() && c.base_from_camera_file.is_none()
        {
            return Err(invalid(
                "calibration.base_from_camera".into(),
                "is required (or base_from_camera_file, the CALIB.json of `marus calibrate`)".into(),
            ));
        }
        let r = &self.run;
        positive("run.tick_s".into(), r.tick_s)?;
        positive("run.max_duration_s".into(), r.max_duration_s)?;
        positive("run.volume_margin_mm".into(), r.volume_margin_mm)?;
        if !(r.spacing_mm.is_finite() && r.spacing_mm >= 0.1) {
            return Err(invalid(
                "run.spacing_mm".into(),
                format!("must be at least 0.1 mm, got {}", r.spacing_mm),
            ));
        }
        if Method::parse(&r.method).is_none() {
            return Err(invalid(
                "run.method".into(),
                format!("{:?} is not pnn, linear or vnn", r.method),
            ));
        }
        if Accumulation::parse(&r.accumulation).is_none() {
            return Err(invalid(
                "run.accumulation".into(),
                format!("{:?} is not order-free or plus", r.accumulation),
            ));
        }
        if BackendChoice::parse(&r.backend).is_none() {
            return Err(invalid(
                "run.backend".into(),
                format!("{:?} is not auto, gpu or cpu", r.backend),
            ));
        }
        self.validate_devices(path)
    }

    fn validate_devices(&self, path: &Path) -> Result<(), SystemConfigError> {
        let invalid = |key: String, problem: String| SystemConfigError::Invalid {
            path: path.to_path_buf(),
            key,
            problem,
        };
        let ros_error = |section: &str, e: marus_drivers::ros::RosConfigError| {
            let marus_drivers::ros::RosConfigError::Invalid { field, reason } = e;
            invalid(format!("{section}.{field}"), reason)
        };
        if self.robot.driver == RobotDriver::RosIiwa {
            self.robot
                .ros_iiwa
                .clone()
                .unwrap_or_default()
                .validate()
                .map_err(|e| ros_error("robot.ros_iiwa", e))?;
        }
        if self.camera.driver == CameraDriver::RosKinect {
            self.camera
                .ros_kinect
                .clone()
                .unwrap_or_default()
                .validate()
                .map_err(|e| ros_error("camera.ros_kinect", e))?;
        }
        if self.markers.driver == MarkersDriver::RosKinect {
            self.marker_kinect_config()
                .validate()
                .map_err(|e| ros_error("markers.ros_kinect", e))?;
        }
        if !(self.markers.sphere_radius_mm.is_finite() && self.markers.sphere_radius_mm > 0.0) {
            return Err(invalid(
                "markers.sphere_radius_mm".into(),
                format!(
                    "must be a finite number > 0, got {}",
                    self.markers.sphere_radius_mm
                ),
            ));
        }
        if self.ultrasound.driver == UltrasoundDriver::Igtl {
            let igtl = self.ultrasound.igtl.clone().unwrap_or_default();
            let valid_address = igtl
                .address
                .rsplit_once(':')
                .is_some_and(|(host, port)| !host.is_empty() && port.parse::<u16>().is_ok_and(|p| p > 0));
            if !valid_address {
                return Err(invalid(
                    "ultrasound.igtl.address".into(),
                    format!("must be HOST:PORT (got {:?})", igtl.address),
                ));
            }
            if let Some(values) = &igtl.image_to_probe {
                let affine = values.len() == 16
                    && values.iter().all(|v| v.is_finite())
                    && values[12..16] == [0.0, 0.0, 0.0, 1.0];
                if !affine {
                    return Err(invalid(
                        "ultrasound.igtl.image_to_probe".into(),
                        "must be 16 finite numbers, a row-major affine 4x4 (last row 0 0 0 1)".into(),
                    ));
                }
            }
            if igtl.stream == IgtlStream::PlusTransforms {
                if igtl.image_to_probe.is_none() {
                    return Err(invalid(
                        "ultrasound.igtl.image_to_probe".into(),
                        "is required with stream = \"plus_transforms\" (PLUS's ImageToProbe)".into(),
                    ));
                }
                if igtl.probe_to_tracker.is_empty() {
                    return Err(invalid(
                        "ultrasound.igtl.probe_to_tracker".into(),
                        "must not be empty".into(),
                    ));
                }
                if !(igtl.pairing_tolerance_s.is_finite() && igtl.pairing_tolerance_s > 0.0) {
                    return Err(invalid(
                        "ultrasound.igtl.pairing_tolerance_s".into(),
                        format!("must be a finite number > 0, got {}", igtl.pairing_tolerance_s),
                    ));
                }
            }
            if igtl.max_body_mib == 0 || igtl.max_body_mib > 1024 {
                return Err(invalid(
                    "ultrasound.igtl.max_body_mib".into(),
                    "must be 1..=1024".into(),
                ));
            }
            if !(igtl.connect_timeout_s.is_finite() && igtl.connect_timeout_s > 0.0) {
                return Err(invalid(
                    "ultrasound.igtl.connect_timeout_s".into(),
                    format!("must be a finite number > 0, got {}", igtl.connect_timeout_s),
                ));
            }
            if !(1..=65_536).contains(&igtl.queue_messages) {
                return Err(invalid(
                    "ultrasound.igtl.queue_messages".into(),
                    "must be 1..=65536".into(),
                ));
            }
        }
        Ok(())
    }

    /// The controller's settings.
    pub fn controller_config(&self) -> ControllerConfig {
        let c = &self.controller;
        ControllerConfig {
            sweep_speed_mm_s: c.sweep_speed_mm_s,
            contact_force_n: c.contact_force_n,
            contact_band_n: c.contact_band_n,
            contact_settle_s: c.contact_settle_s,
            approach_height_mm: c.approach_height_mm,
            transit_speed_mm_s: c.transit_speed_mm_s,
            descent_speed_mm_s: c.descent_speed_mm_s,
            position_tolerance_mm: c.position_tolerance_mm,
            lead_mm: c.lead_mm,
            holdback_s: c.holdback_s,
            resume_overlap_mm: c.resume_overlap_mm,
            max_pose_extrapolation_s: c.max_pose_extrapolation_s,
            camera_timeout_s: c.camera_timeout_s,
            robot_stale_abort_s: c.robot_stale_abort_s,
            blind_abort_s: c.blind_abort_s,
            planning_attempts: c.planning_attempts,
            marker_association_mm: c.marker_association_mm,
            safety: self.limits.limits(),
            ..ControllerConfig::default()
        }
    }

    /// The loop, compounding and volume settings.
    pub fn run_options(&self) -> RunOptions {
        let r = &self.run;
        RunOptions {
            tick_s: r.tick_s,
            max_duration_s: r.max_duration_s,
            compound: CompoundConfig {
                method: Method::parse(&r.method).unwrap_or(Method::Nearest),
                accumulation: Accumulation::parse(&r.accumulation).unwrap_or(DEFAULT_ACCUMULATION),
                ..CompoundConfig::default()
            },
            compounder: CompounderOptions {
                backend: BackendChoice::parse(&r.backend).unwrap_or_default(),
                ..CompounderOptions::default()
            },
            spacing_mm: r.spacing_mm,
            volume_margin_mm: r.volume_margin_mm,
        }
    }

    /// The Kinect subscription of the marker source.
    fn marker_kinect_config(&self) -> RosKinectConfig {
        self.markers.ros_kinect.clone().unwrap_or_else(|| {
            let camera = self.camera.ros_kinect.clone().unwrap_or_default();
            RosKinectConfig {
                node_name: format!("{}_markers", camera.node_name),
                ..camera
            }
        })
    }

    /// `base_from_camera` and `object_from_base`; `dir` resolves `base_from_camera_file`.
    fn calibration(
        &self,
        path: &Path,
        dir: &Path,
    ) -> Result<(Isometry3<f64>, Isometry3<f64>), SystemConfigError> {
        let c = &self.calibration;
        let invalid = |key: &str, problem: String| SystemConfigError::Invalid {
            path: path.to_path_buf(),
            key: key.into(),
            problem,
        };
        let object_from_base = c
            .object_from_base
            .as_ref()
            .and_then(rigid_from_config)
            .unwrap_or_else(Isometry3::identity);
        let base_from_camera = match (&c.base_from_camera, &c.base_from_camera_file) {
            (Some(t), _) => rigid_from_config(t)
                .ok_or_else(|| invalid("calibration.base_from_camera", "is not a rigid transform".into()))?,
            (None, Some(file)) => {
                let file = dir.join(file);
                let key = "calibration.base_from_camera_file";
                let text = std::fs::read_to_string(&file)
                    .map_err(|e| invalid(key, format!("{}: {e}", file.display())))?;
                let calib: CalibrationFile = serde_json::from_str(&text)
                    .map_err(|e| invalid(key, format!("{} is not a CALIB.json: {e}", file.display())))?;
                rigid_from_row_major(&calib.base_from_camera).ok_or_else(|| {
                    invalid(
                        key,
                        format!(
                            "{}: `base_from_camera` is not a row-major rigid 4x4",
                            file.display()
                        ),
                    )
                })?
            }
            (None, None) => {
                return Err(invalid("calibration.base_from_camera", "is required".into()));
            }
        };
        Ok((base_from_camera, object_from_base))
    }
}

// ---------------------------------------------------------------------------------------------------------
// Devices

/// Passive markers detected in every IR frame of an RGB-D camera (the real system's marker source: a
/// second subscription to the Azure Kinect, polled on every loop iteration).
pub struct CameraMarkers {
    camera: Box<dyn RgbdCamera>,
    intrinsics: Option<CameraIntrinsics>,
    params: MarkerParams,
    name: String,
}

impl CameraMarkers {
    /// Detects spheres of `sphere_radius_mm` in `camera`'s frames.
    pub fn new(camera: Box<dyn RgbdCamera>, sphere_radius_mm: f64) -> Self {
        let name = format!("markers in {}", camera.name());
        Self {
            camera,
            intrinsics: None,
            params: MarkerParams {
                sphere_radius_mm,
                ..MarkerParams::default()
            },
            name,
        }
    }
}

impl MarkerSource for CameraMarkers {
    fn name(&self) -> &str {
        &self.name
    }

    fn poll(&mut self) -> Result<Vec<Stamped<Vec<MarkerObservation>>>, DeviceError> {
        let Some(frame) = self.camera.poll()? else {
            return Ok(Vec::new());
        };
        let intrinsics = match &self.intrinsics {
            Some(intrinsics) => intrinsics,
            None => self.intrinsics.insert(self.camera.intrinsics()?),
        };
        let detected = detect_markers(&frame.value.ir, &frame.value.depth, intrinsics, &self.params);
        let set = detected
            .markers
            .iter()
            .map(|d| MarkerObservation {
                id: None,
                position_camera_mm: d.centre(),
            })
            .collect();
        Ok(vec![Stamped::new(frame.time_s, set)])
    }
}

/// A simulated clock advanced by the loop: replay as fast as the CPU allows.
struct ReplayPacing {
    clock: ReplayClock,
}

impl Pacing for ReplayPacing {
    fn now_s(&self) -> f64 {
        self.clock.now_s()
    }
    fn advance(&mut self, dt_s: f64) {
        self.clock.advance(dt_s);
    }
}

/// The system clock, waited for: one loop iteration per `tick_s` (an iteration that ran late is not
/// made up for by a burst of short ones).
struct RealtimePacing {
    clock: Arc<SystemClock>,
    next_s: f64,
}

impl Pacing for RealtimePacing {
    fn now_s(&self) -> f64 {
        self.clock.now_s()
    }
    fn advance(&mut self, dt_s: f64) {
        let now_s = self.clock.now_s();
        self.next_s = (self.next_s + dt_s).max(now_s);
        let wait_s = self.next_s - now_s;
        if wait_s > 0.0 {
            std::thread::sleep(std::time::Duration::from_secs_f64(wait_s));
        }
    }
}

/// The devices of one configured sweep, on one clock.
pub struct SystemDevices {
    /// The arm.
    pub robot: Box<dyn RobotArm>,
    /// The probe.
    pub ultrasound: Box<dyn UltrasoundSource>,
    /// The RGB-D camera.
    pub camera: Box<dyn RgbdCamera>,
    /// The marker source.
    pub markers: Box<dyn MarkerSource>,
    /// The clock every device stamps with.
    pub clock: Arc<dyn Clock>,
    pacing: Box<dyn Pacing>,
}

fn device_error(role: &'static str) -> impl FnOnce(String) -> SessionError {
    move |message| SessionError::Device { role, message }
}

/// The replay inputs of a sweep folder, read once.
struct ReplayFolder {
    dir: PathBuf,
    recording: Option<Recording>,
}

impl ReplayFolder {
    fn recording(&mut self) -> Result<&Recording, SessionError> {
        if self.recording.is_none() {
            let path = self.dir.join("recording.igs.mha");
            let recording = Recording::read(&path).map_err(|e| device_error("ultrasound")(e.to_string()))?;
            self.recording = Some(recording);
        }
        self.recording
            .as_ref()
            .ok_or_else(|| device_error("ultrasound")("the recording could not be read".into()))
    }
}

impl SystemConfig {
    /// Opens (or connects to) every device the configuration names. `path` is the file (messages) and `dir`
    /// its folder (relative paths). Not for an all-`sim` configuration (see [`run_system`]).
    pub fn open_devices(&self, path: &Path, dir: &Path) -> Result<SystemDevices, SessionError> {
        let fast_replay = !self.any_real() && !self.replay.as_ref().is_some_and(|r| r.realtime);
        let (clock, pacing): (Arc<dyn Clock>, Box<dyn Pacing>) = if fast_replay {
            let clock = ReplayClock::new();
            (Arc::new(clock.clone()), Box::new(ReplayPacing { clock }))
        } else {
            let clock = Arc::new(SystemClock::new());
            (clock.clone(), Box::new(RealtimePacing { clock, next_s: 0.0 }))
        };
        let timeline = ReplayTimeline::as_recorded();
        let mut folder = ReplayFolder {
            dir: dir.join(self.replay.clone().unwrap_or_default().folder),
            recording: None,
        };
        let limits = self.limits.limits();

        let robot: Box<dyn RobotArm> = match self.robot.driver {
            RobotDriver::Replay => {
                let log = folder.dir.join("robot.jsonl");
                let robot = if log.is_file() {
                    ReplayRobot::from_state_log(&log, timeline, clock.clone())
                        .map_err(|e| device_error("robot")(e.to_string()))?
                } else {
                    ReplayRobot::from_recording(folder.recording()?, timeline, clock.clone())
                        .map_err(|e| device_error("robot")(e.to_string()))?
                };
                Box::new(robot.with_limits(limits.clone()))
            }
            RobotDriver::RosIiwa => self.ros_iiwa(path, limits, clock.clone())?,
            RobotDriver::Sim => return Err(sim_mixed(path)),
        };
        let ultrasound: Box<dyn UltrasoundSource> = match self.ultrasound.driver {
            UltrasoundDriver::Replay => Box::new(ReplayUltrasound::new(
                folder.recording()?,
                timeline,
                clock.clone(),
            )),
            UltrasoundDriver::Igtl => Box::new(IgtlUltrasoundSource::connect(
                igtl_stream_config(&self.ultrasound.igtl.clone().unwrap_or_default()),
                clock.clone(),
            )),
            UltrasoundDriver::Sim => return Err(sim_mixed(path)),
        };
        let camera: Box<dyn RgbdCamera> = match self.camera.driver {
            CameraDriver::Replay => Box::new(
                ReplayCamera::open(&folder.dir.join("camera"), timeline, clock.clone())
                    .map_err(|e| device_error("camera")(e.to_string()))?,
            ),
            CameraDriver::RosKinect => self.ros_kinect(
                path,
                "camera",
                self.camera.ros_kinect.clone().unwrap_or_default(),
                clock.clone(),
            )?,
            CameraDriver::Sim => return Err(sim_mixed(path)),
        };
        let markers: Box<dyn MarkerSource> = match self.markers.driver {
            MarkersDriver::Replay => Box::new(
                ReplayMarkers::open(&folder.dir.join("markers.jsonl"), timeline, clock.clone())
                    .map_err(|e| device_error("markers")(e.to_string()))?,
            ),
            MarkersDriver::RosKinect => Box::new(CameraMarkers::new(
                self.ros_kinect(path, "markers", self.marker_kinect_config(), clock.clone())?,
                self.markers.sphere_radius_mm,
            )),
            MarkersDriver::Sim => return Err(sim_mixed(path)),
        };
        Ok(SystemDevices {
            robot,
            ultrasound,
            camera,
            markers,
            clock,
            pacing,
        })
    }
}

fn sim_mixed(path: &Path) -> SessionError {
    SessionError::Config(SystemConfigError::Invalid {
        path: path.to_path_buf(),
        key: "robot.driver".into(),
        problem: "and the other roles: `sim` plays every role or none".into(),
    })
}

impl SystemConfig {
    #[cfg(feature = "ros")]
    #[allow(clippy::unused_self)] // the same signature as the build without ROS
    fn ros_iiwa(
        &self,
        _path: &Path,
        limits: SafetyLimits,
        clock: Arc<dyn Clock>,
    ) -> Result<Box<dyn RobotArm>, SessionError> {
        let config = self.robot.ros_iiwa.clone().unwrap_or_default();
        let robot = marus_drivers::ros::RosIiwa::connect(config, limits, clock)
            .map_err(|e| device_error("robot")(e.to_string()))?;
        Ok(Box::new(robot))
    }

    #[cfg(not(feature = "ros"))]
    #[allow(clippy::unused_self, clippy::needless_pass_by_value)] // the same signature as the ROS build
    fn ros_iiwa(
        &self,
        path: &Path,
        _limits: SafetyLimits,
        _clock: Arc<dyn Clock>,
    ) -> Result<Box<dyn RobotArm>, SessionError> {
        Err(SessionError::Config(SystemConfigError::NeedsRos {
            path: path.to_path_buf(),
            role: "robot",
            driver: "ros_iiwa",
        }))
    }

    #[cfg(feature = "ros")]
    #[allow(clippy::unused_self)] // the same signature as the build without ROS
    fn ros_kinect(
        &self,
        _path: &Path,
        role: &'static str,
        config: RosKinectConfig,
        clock: Arc<dyn Clock>,
    ) -> Result<Box<dyn RgbdCamera>, SessionError> {
        let camera = marus_drivers::ros::RosKinect::connect(config, clock)
            .map_err(|e| device_error(role)(e.to_string()))?;
        Ok(Box::new(camera))
    }

    #[cfg(not(feature = "ros"))]
    #[allow(clippy::unused_self, clippy::needless_pass_by_value)] // the same signature as the ROS build
    fn ros_kinect(
        &self,
        path: &Path,
        role: &'static str,
        _config: RosKinectConfig,
        _clock: Arc<dyn Clock>,
    ) -> Result<Box<dyn RgbdCamera>, SessionError> {
        Err(SessionError::Config(SystemConfigError::NeedsRos {
            path: path.to_path_buf(),
            role,
            driver: "ros_kinect",
        }))
    }
}

/// The OpenIGTLink source's settings from `[ultrasound.igtl]` (validated).
fn igtl_stream_config(section: &IgtlSection) -> UltrasoundStreamConfig {
    let calibration = section
        .image_to_probe
        .as_deref()
        .map_or(ProbeCalibration::FromImageSpacing, |v| {
            ProbeCalibration::Matrix(Matrix4::from_row_slice(v))
        });
    let (default_device, pose) = match section.stream {
        IgtlStream::Supra => (device_names::SUPRA_IMAGE, PoseSource::Robot),
        IgtlStream::PlusImageReference => (device_names::PLUS_IMAGE_REFERENCE, PoseSource::EmbeddedInImage),
        IgtlStream::PlusTransforms => (
            device_names::PLUS_IMAGE_IMAGE,
            PoseSource::Transforms {
                probe_to_tracker: section.probe_to_tracker.clone(),
                reference_to_tracker: (!section.reference_to_tracker.is_empty())
                    .then(|| section.reference_to_tracker.clone()),
                tolerance_s: section.pairing_tolerance_s,
            },
        ),
    };
    UltrasoundStreamConfig {
        address: section.address.clone(),
        image_device: Some(
            section
                .image_device
                .clone()
                .unwrap_or_else(|| default_device.into()),
        ),
        pose,
        calibration,
        clock: match section.clock {
            IgtlClock::Auto => DeviceClock::Auto,
            IgtlClock::Unix => DeviceClock::Unix,
            IgtlClock::Relative => DeviceClock::Relative,
            IgtlClock::Arrival => DeviceClock::Arrival,
        },
        client: ClientOptions {
            read: ReadOptions {
                max_body_bytes: section.max_body_mib << 20,
                ..ReadOptions::default()
            },
            connect_timeout: std::time::Duration::from_secs_f64(section.connect_timeout_s),
            queue_capacity: section.queue_messages,
            ..ClientOptions::default()
        },
    }
}

// ---------------------------------------------------------------------------------------------------------
// The run

/// Settings given on the command line that override the file's `[run]`.
#[derive(Debug, Clone, Default)]
pub struct RunOverrides {
    /// Voxel spacing, mm.
    pub spacing_mm: Option<f64>,
    /// Compounding method.
    pub method: Option<Method>,
    /// Compounding backend.
    pub backend: Option<BackendChoice>,
}

/// Runs the sweep `config_path` describes and writes everything (the replay inputs included) into
/// `out_dir`. `progress` sees the controller after every loop iteration.
pub fn run_system(
    config_path: &Path,
    overrides: &RunOverrides,
    out_dir: &Path,
    progress: &mut dyn FnMut(&SweepController, f64),
) -> Result<SessionOutcome, SessionError> {
    let mut config = SystemConfig::from_file(config_path)?;
    if let Some(spacing_mm) = overrides.spacing_mm {
        config.run.spacing_mm = spacing_mm;
    }
    if let Some(method) = overrides.method {
        config.run.method = method.name().into();
    }
    if let Some(backend) = overrides.backend {
        config.run.backend = backend_name(backend).into();
    }
    config.validate(config_path)?;
    let dir = config_path.parent().unwrap_or_else(|| Path::new("."));
    if config.all_sim() == Some(true) {
        return run_sim(&config, dir, out_dir, progress);
    }
    std::fs::create_dir_all(out_dir).map_err(|e| SessionError::Output {
        path: out_dir.to_path_buf(),
        message: e.to_string(),
    })?;
    if config.any_replay() {
        let folder = dir.join(config.replay.clone().unwrap_or_default().folder);
        let same = match (folder.canonicalize(), out_dir.canonicalize()) {
            (Ok(a), Ok(b)) => a == b,
            _ => false,
        };
        if same {
            return Err(SessionError::Config(SystemConfigError::Invalid {
                path: config_path.to_path_buf(),
                key: "replay.folder".into(),
                problem: format!(
                    "is the output folder {}: the replay would overwrite what it plays; choose another --output",
                    out_dir.display()
                ),
            }));
        }
    }
    let (base_from_camera, object_from_base) = config.calibration(config_path, dir)?;
    let mut devices = config.open_devices(config_path, dir)?;
    let intrinsics = devices
        .camera
        .intrinsics()
        .map_err(|e| device_error("camera")(e.to_string()))?;
    let controller_config = config.controller_config();
    let run_options = config.run_options();
    let mut controller = SweepController::new(
        controller_config.clone(),
        intrinsics,
        base_from_camera,
        object_from_base,
    );
    let session = SessionRun {
        out_dir,
        run_options: &run_options,
        controller_config: &controller_config,
        base_from_camera,
        object_from_base,
        truth: None,
        calibration_rms_mm: None,
        clock: devices.clock.clone(),
        save_replay_inputs: true,
    };
    let mut role_devices = Devices {
        robot: devices.robot.as_mut(),
        ultrasound: devices.ultrasound.as_mut(),
        camera: devices.camera.as_mut(),
        markers: devices.markers.as_mut(),
    };
    run_session(
        &mut role_devices,
        devices.pacing.as_mut(),
        &mut controller,
        &session,
        progress,
    )
}

/// Every role `sim`: the twin session with the file's scenario (or the built-in demo).
fn run_sim(
    config: &SystemConfig,
    dir: &Path,
    out_dir: &Path,
    progress: &mut dyn FnMut(&SweepController, f64),
) -> Result<SessionOutcome, SessionError> {
    let scenario = match config.sim.as_ref().and_then(|s| s.scenario.as_ref()) {
        Some(file) => Scenario::from_file(&dir.join(file)).map_err(|e| SessionError::Sim(e.into()))?,
        None => Scenario::builtin_demo(),
    };
    let run = config.run_options();
    let options = super::twin::TwinOptions {
        spacing_mm: run.spacing_mm,
        method: run.compound.method,
        backend: run.compounder.backend,
        max_duration_s: run.max_duration_s,
        ..super::twin::TwinOptions::default()
    };
    let sweep = super::twin::run_twin_sweep(scenario, &options, out_dir, progress)?;
    Ok(SessionOutcome {
        report: sweep.report,
        files: sweep.files,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    fn parse(text: &str) -> Result<SystemConfig, SystemConfigError> {
        SystemConfig::from_toml_str(text, Path::new("SYSTEM.toml"))
    }

    /// Without `image_device`, each stream listens for the IMAGE name its sender really sends: SUPRA's
    /// `IGTL`, and PLUS Server's `<Name>_<EmbeddedTransformToFrame>` (never a bare `Image`).
    #[test]
    fn default_image_devices_are_the_senders_own_names() {
        let device = |stream| {
            igtl_stream_config(&IgtlSection {
                stream,
                image_to_probe: Some(Matrix4::<f64>::identity().as_slice().to_vec()),
                ..IgtlSection::default()
            })
            .image_device
        };
        assert_eq!(device(IgtlStream::Supra).as_deref(), Some("IGTL"));
        assert_eq!(
            device(IgtlStream::PlusImageReference).as_deref(),
            Some("Image_Reference")
        );
        assert_eq!(device(IgtlStream::PlusTransforms).as_deref(), Some("Image_Image"));
        assert_eq!(device_names::plus_image("Image", "Image"), "Image_Image");
    }

    const REPLAY: &str = "[robot]\ndriver = \"replay\"\n[ultrasound]\ndriver = \"replay\"\n\
                          [camera]\ndriver = \"replay\"\n[markers]\ndriver = \"replay\"\n\
                          [calibration]\nbase_from_camera = { translation_mm = [600.0, 0.0, 800.0], \
                          rotation_xyzw = [1.0, 0.0, 0.0, 0.0] }\n";

    #[test]
    fn unknown_keys_and_roles_are_named() {
        assert!(parse(REPLAY).is_ok());
        let message = parse(&format!("{REPLAY}[lidar]\ndriver = \"sim\"\n"))
            .expect_err("unknown role")
            .to_string();
        assert!(message.contains("lidar"), "{message}");
        let message = parse(&REPLAY.replace("[markers]\n", "[markers]\nsphere_radius = 5.0\n"))
            .expect_err("unknown key")
            .to_string();
        assert!(
            message.contains("sphere_radius") && message.contains("SYSTEM.toml"),
            "{message}"
        );
        let message =
            parse(&REPLAY.replace("driver = \"replay\"\n[markers]", "driver = \"kinect\"\n[markers]"))
                .expect_err("unknown driver")
                .to_string();
        assert!(
            message.contains("kinect") && message.contains("ros_kinect"),
            "{message}"
        );
        let message = parse(&format!("{REPLAY}[limits]\nmax_force_n = -1.0\n"))
            .expect_err("bad limit")
            .to_string();
        assert!(message.contains("`limits.max_force_n`"), "{message}");
        let message = parse(&REPLAY.replace("[robot]\ndriver = \"replay\"", "[robot]\ndriver = \"sim\""))
            .expect_err("sim mixed")
            .to_string();
        assert!(
            message.contains("`robot.driver`") && message.contains("every role"),
            "{message}"
        );
        let message = parse(&format!(
            "{}[robot.ros_iiwa]\nmaster_uri = \"localhost:11311\"\n",
            REPLAY.replace("[robot]\ndriver = \"replay\"", "[robot]\ndriver = \"ros_iiwa\"")
        ))
        .expect_err("bad master uri")
        .to_string();
        assert!(message.contains("`robot.ros_iiwa.master_uri`"), "{message}");
    }

    #[test]
    #[allow(clippy::float_cmp)] // the claim is a bit-exact round trip
    fn a_written_replay_config_reads_back_exactly() {
        let controller_config = ControllerConfig {
            sweep_speed_mm_s: 1.0 / 3.0,
            ..ControllerConfig::default()
        };
        let run_options = RunOptions::default();
        let base_from_camera = Isometry3::from_parts(
            Translation3::new(600.1, -0.3, 799.9),
            UnitQuaternion::from_euler_angles(3.1, 0.01, 1.57),
        );
        let object_from_base = Isometry3::from_parts(
            Translation3::new(-600.0, 0.2, -150.0),
            UnitQuaternion::from_euler_angles(0.0, 0.0, 0.123),
        );
        let clock: Arc<dyn Clock> = Arc::new(ReplayClock::new());
        let session = SessionRun {
            out_dir: Path::new("."),
            run_options: &run_options,
            controller_config: &controller_config,
            base_from_camera,
            object_from_base,
            truth: None,
            calibration_rms_mm: None,
            clock,
            save_replay_inputs: true,
        };
        let text = SystemConfig::replay_of(".", &session).to_toml_string();
        let config = parse(&text).expect("the written replay.toml parses");
        assert_eq!(config.controller_config(), controller_config);
        let (camera, object) = config
            .calibration(Path::new("replay.toml"), Path::new("."))
            .expect("calibration");
        assert_eq!(camera, base_from_camera);
        assert_eq!(object, object_from_base);
        assert_eq!(config.run_options().tick_s, run_options.tick_s);
    }

    #[cfg(not(feature = "ros"))]
    #[test]
    fn real_drivers_without_ros_say_how_to_enable_them() {
        let config = parse(&REPLAY.replace(
            "[camera]\ndriver = \"replay\"",
            "[camera]\ndriver = \"ros_kinect\"",
        ))
        .expect("parses: the ROS configuration types are always built");
        let camera_error = config
            .ros_kinect(
                Path::new("SYSTEM.toml"),
                "camera",
                RosKinectConfig::default(),
                Arc::new(ReplayClock::new()),
            )
            .err()
            .map(|e| e.to_string())
            .unwrap_or_default();
        assert!(
            camera_error.contains("`camera.driver = \"ros_kinect\"`")
                && camera_error.contains("--features ros"),
            "{camera_error}"
        );
    }
}
