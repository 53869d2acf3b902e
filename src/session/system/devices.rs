//! The devices a `SYSTEM.toml` names, opened on one clock: replay of a sweep folder, the real drivers
//! (ROS, OpenIGTLink), and the marker source that detects spheres in the Kinect's IR frames.

use std::path::{Path, PathBuf};
use std::sync::Arc;

use marus_drivers::igtl::IgtlUltrasoundSource;
use marus_drivers::replay::{
    Recording, ReplayCamera, ReplayClock, ReplayMarkers, ReplayRobot, ReplayTimeline, ReplayUltrasound,
};
use marus_drivers::ros::RosKinectConfig;
use marus_drivers::settings::InvalidSetting;
use marus_drivers::{
    Clock, DeviceError, MarkerObservation, MarkerSource, RgbdCamera, RobotArm, SafetyLimits, Stamped,
    SystemClock, UltrasoundSource,
};
use marus_pipeline::CameraIntrinsics;
use marus_pipeline::markers::{MarkerParams, detect_markers};

use super::{CameraDriver, MarkersDriver, RobotDriver, SystemConfig, SystemConfigError, UltrasoundDriver};
use crate::runner::Pacing;
use crate::session::common::{ErrorSource, SessionError};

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
    pub(super) pacing: Box<dyn Pacing>,
}

pub(super) fn device_error<E: Into<ErrorSource>>(role: &'static str) -> impl FnOnce(E) -> SessionError {
    move |source| SessionError::Device {
        role,
        source: source.into(),
    }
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
            let recording = Recording::read(&path).map_err(device_error("ultrasound"))?;
            self.recording = Some(recording);
        }
        self.recording
            .as_ref()
            .ok_or_else(|| device_error("ultrasound")("the recording could not be read"))
    }
}

impl SystemConfig {
    /// Opens (or connects to) every device the configuration names. `path` is the file (messages) and `dir`
    /// its folder (relative paths). Not for an all-`sim` configuration (see [`super::run_system`]).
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
        let limits = self.limits.clone().unwrap_or_default();

        let robot: Box<dyn RobotArm> = match self.robot.driver {
            RobotDriver::Replay => {
                let log = folder.dir.join("robot.jsonl");
                let robot = if log.is_file() {
                    ReplayRobot::from_state_log(&log, timeline, clock.clone())
                        .map_err(device_error("robot"))?
                } else {
                    ReplayRobot::from_recording(folder.recording()?, timeline, clock.clone())
                        .map_err(device_error("robot"))?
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
                self.ultrasound.igtl.clone().unwrap_or_default().stream_config(),
                clock.clone(),
            )),
            UltrasoundDriver::Sim => return Err(sim_mixed(path)),
        };
        let camera: Box<dyn RgbdCamera> = match self.camera.driver {
            CameraDriver::Replay => Box::new(
                ReplayCamera::open(&folder.dir.join("camera"), timeline, clock.clone())
                    .map_err(device_error("camera"))?,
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
                    .map_err(device_error("markers"))?,
            ),
            MarkersDriver::RosKinect => Box::new(CameraMarkers::new(
                self.ros_kinect(path, "markers", self.marker_kinect_config(), clock.clone())?,
                self.sphere_radius_mm(),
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
    SessionError::Config(SystemConfigError::invalid(
        path,
        InvalidSetting::new(
            "robot.driver",
            "and the other roles: `sim` plays every role or none",
        ),
    ))
}

impl SystemConfig {
    #[cfg(feature = "ros")]
    #[allow(clippy::unused_self)] // the same signature as the build without ROS
    pub(super) fn ros_iiwa(
        &self,
        _path: &Path,
        limits: SafetyLimits,
        clock: Arc<dyn Clock>,
    ) -> Result<Box<dyn RobotArm>, SessionError> {
        let config = self.robot.ros_iiwa.clone().unwrap_or_default();
        let robot =
            marus_drivers::ros::RosIiwa::connect(config, limits, clock).map_err(device_error("robot"))?;
        Ok(Box::new(robot))
    }

    #[cfg(not(feature = "ros"))]
    #[allow(clippy::unused_self, clippy::needless_pass_by_value)] // the same signature as the ROS build
    pub(super) fn ros_iiwa(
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
    pub(super) fn ros_kinect(
        &self,
        _path: &Path,
        role: &'static str,
        config: RosKinectConfig,
        clock: Arc<dyn Clock>,
    ) -> Result<Box<dyn RgbdCamera>, SessionError> {
        let camera = marus_drivers::ros::RosKinect::connect(config, clock).map_err(device_error(role))?;
        Ok(Box::new(camera))
    }

    #[cfg(not(feature = "ros"))]
    #[allow(clippy::unused_self, clippy::needless_pass_by_value)] // the same signature as the ROS build
    pub(super) fn ros_kinect(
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
