//! `SYSTEM.toml`: which device plays each role (robot, ultrasound, camera, markers) and how the sweep is
//! run, and a sweep on the devices it names (`marus sweep --config SYSTEM.toml --output DIR`).
//!
//! ```text
//!   [robot]       driver = sim | replay | ros_iiwa     ([robot.ros_iiwa]: RosIiwaConfig)
//!   [ultrasound]  driver = sim | replay | igtl         ([ultrasound.igtl]: IgtlSourceSettings)
//!   [camera]      driver = sim | replay | ros_kinect   ([camera.ros_kinect]: RosKinectConfig)
//!   [markers]     driver = sim | replay | ros_kinect   (spheres detected in the Kinect's IR image)
//!   [controller]  ControllerConfig    [limits]  SafetyLimits    [run]  RunOptions
//!   [calibration] base_from_camera, the volume's frame
//!   [replay]  folder = "."   (the sweep folder the `replay` roles play)     [sim]  scenario = "FILE.toml"
//! ```
//!
//! The file only composes: each table is the serde of the library type named above, which owns its keys,
//! defaults and checks ([`marus_drivers::settings`]). Rules: unknown keys and roles are errors naming the
//! key, and so is a table that the chosen drivers would not use; relative paths are relative to the config
//! file's folder; `sim` plays every role or none (the twin's devices share one simulated world, whose
//! scenario also gives the sweep settings); the real drivers over ROS need a build with `--features ros`.
//! Every role `replay` (and `realtime = false`) replays on a simulated clock as fast as the CPU allows;
//! any real device puts the run on the system clock, in real time.
//!
//! Every sweep leaves `replay.toml` in its output folder ([`SystemConfig::replay_of`]): every role
//! `replay` over that folder, with the controller, safety, calibration and run settings of the original,
//! so `marus sweep --config DIR/replay.toml --output OTHER` re-runs it offline through the controller.
//!
//! The devices a file names are opened by `devices`; the sweep is run by `run`.

mod devices;
mod run;
#[cfg(test)]
mod tests;

use std::path::{Path, PathBuf};

use marus_drivers::SafetyLimits;
use marus_drivers::igtl::IgtlSourceSettings;
use marus_drivers::ros::{RigidTransformConfig, RosIiwaConfig, RosKinectConfig};
use marus_drivers::settings::{InvalidSetting, positive};
use marus_pipeline::calibration::CalibrationFile;
use marus_pipeline::markers::MarkerParams;
use nalgebra::{Isometry3, Matrix4, Quaternion, Translation3, UnitQuaternion};
use serde::{Deserialize, Serialize};

pub use devices::{CameraMarkers, SystemDevices};
pub use run::{RunOverrides, run_system};

use super::common::SessionRun;
use crate::controller::ControllerConfig;
use crate::runner::RunOptions;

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
    #[error("{path}: {setting}")]
    Invalid {
        /// The file.
        path: PathBuf,
        /// The key (dotted from the file's top) and what is wrong.
        #[source]
        setting: InvalidSetting,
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

impl SystemConfigError {
    fn invalid(path: &Path, setting: InvalidSetting) -> Self {
        Self::Invalid {
            path: path.to_path_buf(),
            setting,
        }
    }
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
    /// `[controller]`: how the sweep is executed; absent: the defaults (with every role `sim`: the
    /// scenario's).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub controller: Option<ControllerConfig>,
    /// `[limits]`: the safety envelope (the controller's, and the robot driver's own); absent: the
    /// defaults.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub limits: Option<SafetyLimits>,
    /// `[calibration]`: `base_from_camera` and the volume's frame.
    #[serde(default)]
    pub calibration: CalibrationSection,
    /// `[run]`: loop period, time limit, volume.
    #[serde(default)]
    pub run: RunOptions,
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
    pub igtl: Option<IgtlSourceSettings>,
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
    /// `ros_kinect`: radius of the passive spheres found in the IR image, mm; absent: the detector's
    /// default. (Accepted and unused with `replay`: the `replay.toml` of earlier versions carries it.)
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub sphere_radius_mm: Option<f64>,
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

impl CalibrationSection {
    fn is_empty(&self) -> bool {
        *self == Self::default()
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

/// A table the chosen drivers would not read.
fn unused(key: &str, problem: &str) -> InvalidSetting {
    InvalidSetting::new(key, format!("is not used: {problem}; remove it"))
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
                sphere_radius_mm: None,
            },
            controller: Some(session.controller_config.clone()),
            limits: Some(session.controller_config.safety.clone()),
            calibration: CalibrationSection {
                base_from_camera: Some(config_of_rigid(&session.base_from_camera)),
                base_from_camera_file: None,
                object_from_base: Some(config_of_rigid(&session.object_from_base)),
            },
            run: session.run_options.clone(),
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

    /// Checks every value, and that every table given is used; the error names the first bad key.
    pub fn validate(&self, path: &Path) -> Result<(), SystemConfigError> {
        self.check()
            .map_err(|setting| SystemConfigError::invalid(path, setting))
    }

    fn check(&self) -> Result<(), InvalidSetting> {
        match self.all_sim() {
            None => {
                return Err(InvalidSetting::new(
                    "robot.driver",
                    "and the other roles: `sim` plays every role or none (the twin's devices share one \
                     simulated world)",
                ));
            }
            Some(true) => {
                if self.controller.is_some() || self.limits.is_some() {
                    return Err(InvalidSetting::new(
                        "controller",
                        "with every role `sim`, the sweep settings and limits come from the scenario \
                         ([sweep], [controller]) and the twin: remove [controller] and [limits]",
                    ));
                }
                if !self.calibration.is_empty() {
                    return Err(unused(
                        "calibration",
                        "with every role `sim`, the twin calibrates its camera itself",
                    ));
                }
            }
            Some(false) => {
                if self.sim.is_some() {
                    return Err(InvalidSetting::new(
                        "sim",
                        "is used only when every role is `sim`",
                    ));
                }
            }
        }
        if self.replay.is_some() && !self.any_replay() {
            return Err(unused("replay", "no role is `replay`"));
        }
        let limits = self.limits.clone().unwrap_or_default();
        limits.validate().map_err(|e| e.under("limits"))?;
        self.controller_config()
            .validate()
            .map_err(|e| e.under("controller"))?;
        self.check_calibration()?;
        self.run.validate().map_err(|e| e.under("run"))?;
        self.check_devices()
    }

    fn check_calibration(&self) -> Result<(), InvalidSetting> {
        let c = &self.calibration;
        for (key, t) in [
            ("calibration.base_from_camera", &c.base_from_camera),
            ("calibration.object_from_base", &c.object_from_base),
        ] {
            if let Some(t) = t
                && rigid_from_config(t).is_none()
            {
                return Err(InvalidSetting::new(
                    key,
                    "needs finite translation_mm and a non-zero rotation_xyzw",
                ));
            }
        }
        if c.base_from_camera.is_some() && c.base_from_camera_file.is_some() {
            return Err(InvalidSetting::new(
                "calibration.base_from_camera_file",
                "and calibration.base_from_camera are both given: keep one",
            ));
        }
        if self.all_sim() == Some(false) && c.base_from_camera.is_none() && c.base_from_camera_file.is_none()
        {
            return Err(InvalidSetting::new(
                "calibration.base_from_camera",
                "is required (or base_from_camera_file, the CALIB.json of `marus calibrate`)",
            ));
        }
        Ok(())
    }

    fn check_devices(&self) -> Result<(), InvalidSetting> {
        let kinect_camera = self.camera.driver == CameraDriver::RosKinect;
        let kinect_markers = self.markers.driver == MarkersDriver::RosKinect;
        if let Some(ros_iiwa) = &self.robot.ros_iiwa {
            if self.robot.driver != RobotDriver::RosIiwa {
                return Err(unused("robot.ros_iiwa", "robot.driver is not `ros_iiwa`"));
            }
            ros_iiwa.validate().map_err(|e| e.under("robot.ros_iiwa"))?;
        }
        if let Some(igtl) = &self.ultrasound.igtl {
            if self.ultrasound.driver != UltrasoundDriver::Igtl {
                return Err(unused("ultrasound.igtl", "ultrasound.driver is not `igtl`"));
            }
            igtl.validate().map_err(|e| e.under("ultrasound.igtl"))?;
        }
        if let Some(kinect) = &self.camera.ros_kinect {
            if !(kinect_camera || kinect_markers && self.markers.ros_kinect.is_none()) {
                return Err(unused(
                    "camera.ros_kinect",
                    "neither the camera nor the markers read the Kinect through it",
                ));
            }
            kinect.validate().map_err(|e| e.under("camera.ros_kinect"))?;
        }
        if self.markers.ros_kinect.is_some() && !kinect_markers {
            return Err(unused("markers.ros_kinect", "markers.driver is not `ros_kinect`"));
        }
        if kinect_markers {
            self.marker_kinect_config()
                .validate()
                .map_err(|e| e.under("markers.ros_kinect"))?;
        }
        if let Some(radius) = self.markers.sphere_radius_mm {
            if !matches!(
                self.markers.driver,
                MarkersDriver::RosKinect | MarkersDriver::Replay
            ) {
                return Err(unused(
                    "markers.sphere_radius_mm",
                    "only markers.driver = `ros_kinect` detects spheres",
                ));
            }
            positive("markers.sphere_radius_mm", radius)?;
        }
        Ok(())
    }

    /// The controller's settings, with the safety envelope of `[limits]`.
    pub fn controller_config(&self) -> ControllerConfig {
        ControllerConfig {
            safety: self.limits.clone().unwrap_or_default(),
            ..self.controller.clone().unwrap_or_default()
        }
    }

    /// The loop, compounding and volume settings.
    pub fn run_options(&self) -> RunOptions {
        self.run.clone()
    }

    /// The radius of the passive spheres the IR detection looks for, mm.
    fn sphere_radius_mm(&self) -> f64 {
        self.markers
            .sphere_radius_mm
            .unwrap_or_else(|| MarkerParams::default().sphere_radius_mm)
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
        let invalid =
            |key: &str, problem: String| SystemConfigError::invalid(path, InvalidSetting::new(key, problem));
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
                marus_drivers::recording::rigid_from_matrix(&Matrix4::from_row_slice(&calib.base_from_camera))
                    .ok_or_else(|| {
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
