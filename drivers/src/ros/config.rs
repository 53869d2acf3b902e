//! The `SYSTEM.toml` sections of the ROS devices: topic and service names, master URI, the robot-side
//! limits sent to `iiwa_stack`. Defaults are those of the real drivers (`iiwa_stack`'s `ROSSmartServo` with
//! robot name `iiwa`, the Azure Kinect ROS driver's `driver.launch`), so a section may name only what
//! differs. Unknown keys are errors (a misspelt limit must not silently fall back to a default).

use serde::{Deserialize, Serialize};

use crate::settings::{InvalidSetting, positive as check_positive};

fn invalid(key: &str, problem: impl Into<String>) -> InvalidSetting {
    InvalidSetting::new(key, problem)
}

fn check_master_uri(uri: &str) -> Result<(), InvalidSetting> {
    let rest = uri
        .strip_prefix("http://")
        .ok_or_else(|| invalid("master_uri", format!("must start with http:// (got {uri:?})")))?;
    let host_port = rest.trim_end_matches('/');
    match host_port.rsplit_once(':') {
        Some((host, port)) if !host.is_empty() && port.parse::<u16>().is_ok_and(|p| p > 0) => Ok(()),
        _ => Err(invalid(
            "master_uri",
            format!("must be http://HOST:PORT (got {uri:?})"),
        )),
    }
}

fn check_name(field: &str, name: &str) -> Result<(), InvalidSetting> {
    let valid = !name.is_empty()
        && name
            .chars()
            .all(|c| c.is_ascii_alphanumeric() || c == '_' || c == '/')
        && !name.contains("//");
    if valid {
        Ok(())
    } else {
        Err(invalid(
            field,
            format!("{name:?} is not a ROS name (letters, digits, '_' and single '/')"),
        ))
    }
}

/// Joins a namespace and a relative name the way ROS resolves them (`/iiwa` + `state/X` = `/iiwa/state/X`);
/// an absolute `name` is kept.
pub(crate) fn resolve_name(namespace: &str, name: &str) -> String {
    if name.starts_with('/') {
        return name.to_string();
    }
    let namespace = namespace.trim_end_matches('/');
    if namespace.is_empty() {
        format!("/{name}")
    } else if namespace.starts_with('/') {
        format!("{namespace}/{name}")
    } else {
        format!("/{namespace}/{name}")
    }
}

/// Which time a received message is stamped with.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "snake_case")]
pub enum TimeSource {
    /// The header stamp (acquisition time), mapped to the system clock; needs the device's clock to be
    /// synchronised with this host's (`iiwa_stack`'s `ntp` option; the Kinect driver does it itself).
    #[default]
    Header,
    /// The time the message arrived here (when the device's clock cannot be trusted).
    Receipt,
}

/// The probe axis in `iiwa_stack`'s endpoint (tool) frame, pointing into the tissue.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "snake_case")]
pub enum ProbeAxis {
    /// Tool x.
    X,
    /// Tool y.
    Y,
    /// Tool z (the usual tool convention).
    #[default]
    Z,
}

impl ProbeAxis {
    /// The `iiwa_msgs/DOF` value of this axis.
    pub fn dof(self) -> i32 {
        match self {
            ProbeAxis::X => 1,
            ProbeAxis::Y => 2,
            ProbeAxis::Z => 3,
        }
    }
}

/// The `DESIRED_FORCE` mode `iiwa_stack` is switched to while the probe holds a contact force, and its
/// `CartesianControlModeLimits`. The Cartesian velocity limit and the xyz control-force limit are not
/// here: they are the safety envelope's speed and force caps, so the robot enforces the same numbers.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct DesiredForceConfig {
    /// The force-controlled axis.
    pub probe_axis: ProbeAxis,
    /// Stiffness along the probe axis, N/m (`iiwa_stack`'s `desired_stiffness`).
    pub stiffness_n_per_m: f64,
    /// Largest deviation from the commanded path before the robot stops, x/y/z in mm.
    pub max_path_deviation_mm: [f64; 3],
    /// Largest rotational deviation before the robot stops, a/b/c in degrees (sent in radians).
    pub max_path_deviation_deg: [f64; 3],
    /// Largest control torque, a/b/c in Nm.
    pub max_control_torque_nm: [f64; 3],
    /// Whether exceeding the control force/torque limit stops the robot (`max_control_force_stop`).
    pub stop_on_max_control_force: bool,
}

impl Default for DesiredForceConfig {
    fn default() -> Self {
        Self {
            probe_axis: ProbeAxis::Z,
            stiffness_n_per_m: 500.0,
            max_path_deviation_mm: [20.0, 20.0, 50.0],
            max_path_deviation_deg: [15.0, 15.0, 15.0],
            max_control_torque_nm: [5.0, 5.0, 5.0],
            stop_on_max_control_force: true,
        }
    }
}

impl DesiredForceConfig {
    fn validate(&self) -> Result<(), InvalidSetting> {
        check_positive("force_mode.stiffness_n_per_m", self.stiffness_n_per_m)?;
        if self.stiffness_n_per_m > 5000.0 {
            return Err(invalid(
                "force_mode.stiffness_n_per_m",
                format!("{} N/m is over the iiwa's 5000 N/m", self.stiffness_n_per_m),
            ));
        }
        // iiwa_stack applies a limit only when all six values are > 0: a zero would silently drop it.
        for v in self.max_path_deviation_mm {
            check_positive("force_mode.max_path_deviation_mm", v)?;
        }
        for v in self.max_path_deviation_deg {
            check_positive("force_mode.max_path_deviation_deg", v)?;
        }
        for v in self.max_control_torque_nm {
            check_positive("force_mode.max_control_torque_nm", v)?;
        }
        Ok(())
    }
}

/// The KUKA LBR iiwa behind `iiwa_stack`'s `ROSSmartServo` application (`[robot.ros_iiwa]`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct RosIiwaConfig {
    /// The ROS master of the robot's network, `http://HOST:PORT`.
    pub master_uri: String,
    /// This node's name.
    pub node_name: String,
    /// `iiwa_stack`'s robot name: the namespace of its topics and services.
    pub namespace: String,
    /// Pose setpoints (`geometry_msgs/PoseStamped`, metres); `command/CartesianPoseLin` for `SmartServoLIN`.
    pub command_topic: String,
    /// The `iiwa_stack` node that subscribes to the setpoints (`ROSSmartServo` names it
    /// `<robot name>/iiwa_subscriber`), resolved in the namespace. `connect` waits, and the setpoint stream
    /// holds, until this node holds a connection from marus: another subscriber (a `rostopic echo`) is
    /// not the robot.
    pub subscriber_node: String,
    /// Measured endpoint pose (`iiwa_msgs/CartesianPose`).
    pub state_pose_topic: String,
    /// Measured external wrench (`iiwa_msgs/CartesianWrench`).
    pub state_wrench_topic: String,
    /// `iiwa_msgs/ConfigureControlMode`.
    pub control_mode_service: String,
    /// `iiwa_msgs/SetSmartServoJointSpeedLimits` (the Java side's name; `iiwa_ros`'s C++ helper calls it
    /// `setSmartServoJointSpeedLimits`, which the robot does not serve).
    pub joint_speed_limits_service: String,
    /// No longer accepted: `setSmartServoLinLimits` only limits `SmartServoLIN` motions
    /// (`command/CartesianPoseLin`), and marus commands SmartServo (`command/CartesianPose`), so the call
    /// changed nothing on the robot. Present in a file, it is an error that says so.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub lin_speed_limits_service: Option<String>,
    /// The sign of the measured wrench along the probe axis while the probe presses into the tissue:
    /// `1` when `state/CartesianWrench` reads the force the probe exerts (pressing gives +z), `-1` when it
    /// reads the reaction on the robot. `iiwa_stack` passes KUKA's `getExternalForceTorque` on unchanged
    /// and its sources do not settle which it is; the controller checks it during every descent and stops
    /// with a message naming this key when the reading contradicts it. The driver multiplies the whole
    /// wrench by it, so the rest of marus always sees the force the probe exerts.
    pub force_sign: f64,
    /// `header.frame_id` of the setpoints (the robot base frame's TF name).
    pub base_frame_id: String,
    /// How often the setpoint stream is advanced and published, Hz.
    pub setpoint_rate_hz: f64,
    /// Highest probe rotation speed of the setpoint stream, deg/s (the translation cap is the safety
    /// envelope's `max_speed_mm_s`).
    pub max_rotation_speed_deg_s: f64,
    /// SmartServo relative joint velocity sent before the first motion (`iiwa_stack`'s default is 0.5;
    /// SmartServo has no Cartesian limit, so this bounds the joint speeds), 0 < v <= 1.
    pub joint_relative_velocity: f64,
    /// SmartServo relative joint acceleration, 0 < a <= 1.
    pub joint_relative_acceleration: f64,
    /// `DESIRED_FORCE` parameters.
    pub force_mode: DesiredForceConfig,
    /// Which time states are stamped with.
    pub time_source: TimeSource,
    /// How long `connect` waits for the master, the first state and the robot's subscription, s.
    pub connect_timeout_s: f64,
    /// How long a service call may take, s.
    pub service_timeout_s: f64,
}

impl Default for RosIiwaConfig {
    fn default() -> Self {
        Self {
            master_uri: "http://localhost:11311".to_string(),
            node_name: "marus_iiwa".to_string(),
            namespace: "/iiwa".to_string(),
            command_topic: "command/CartesianPose".to_string(),
            subscriber_node: "iiwa_subscriber".to_string(),
            state_pose_topic: "state/CartesianPose".to_string(),
            state_wrench_topic: "state/CartesianWrench".to_string(),
            control_mode_service: "configuration/ConfigureControlMode".to_string(),
            joint_speed_limits_service: "configuration/setSmartServoLimits".to_string(),
            lin_speed_limits_service: None,
            force_sign: 1.0,
            base_frame_id: "iiwa_link_0".to_string(),
            setpoint_rate_hz: 50.0,
            max_rotation_speed_deg_s: 10.0,
            joint_relative_velocity: 0.1,
            joint_relative_acceleration: 0.1,
            force_mode: DesiredForceConfig::default(),
            time_source: TimeSource::Header,
            connect_timeout_s: 10.0,
            service_timeout_s: 2.0,
        }
    }
}

impl RosIiwaConfig {
    /// Checks every field; the error names the first bad one.
    pub fn validate(&self) -> Result<(), InvalidSetting> {
        check_master_uri(&self.master_uri)?;
        check_name("node_name", &self.node_name)?;
        check_name("namespace", &self.namespace)?;
        for (field, name) in [
            ("command_topic", &self.command_topic),
            ("subscriber_node", &self.subscriber_node),
            ("state_pose_topic", &self.state_pose_topic),
            ("state_wrench_topic", &self.state_wrench_topic),
            ("control_mode_service", &self.control_mode_service),
            ("joint_speed_limits_service", &self.joint_speed_limits_service),
        ] {
            check_name(field, name)?;
        }
        if self.lin_speed_limits_service.is_some() {
            return Err(invalid(
                "lin_speed_limits_service",
                "is no longer used: setSmartServoLinLimits only limits SmartServoLIN motions, and marus \
                 commands SmartServo (command/CartesianPose), so it changed nothing on the robot; the \
                 Cartesian speed bound is marus's setpoint stepping (remove the key)",
            ));
        }
        if ![1.0, -1.0].contains(&self.force_sign) {
            return Err(invalid(
                "force_sign",
                format!("must be 1 or -1, got {}", self.force_sign),
            ));
        }
        check_positive("setpoint_rate_hz", self.setpoint_rate_hz)?;
        if self.setpoint_rate_hz > 1000.0 {
            return Err(invalid(
                "setpoint_rate_hz",
                "more than 1000 Hz floods the robot's control loop",
            ));
        }
        check_positive("max_rotation_speed_deg_s", self.max_rotation_speed_deg_s)?;
        for (field, v) in [
            ("joint_relative_velocity", self.joint_relative_velocity),
            ("joint_relative_acceleration", self.joint_relative_acceleration),
        ] {
            check_positive(field, v)?;
            if v > 1.0 {
                return Err(invalid(field, format!("is relative (0 < v <= 1), got {v}")));
            }
        }
        self.force_mode.validate()?;
        check_positive("connect_timeout_s", self.connect_timeout_s)?;
        check_positive("service_timeout_s", self.service_timeout_s)?;
        Ok(())
    }

    /// A topic or service name resolved in [`Self::namespace`].
    pub fn resolve(&self, name: &str) -> String {
        resolve_name(&self.namespace, name)
    }
}

/// How the infrared image is brought into the colour camera's geometry.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "snake_case")]
pub enum IrRegistration {
    /// Pass through when the IR image already has the colour size, else re-project.
    #[default]
    Auto,
    /// Always re-project through the registered depth (the Kinect driver's `ir/image_raw` is in the
    /// depth camera).
    Reproject,
    /// The IR topic is already registered to colour; a size mismatch is an error.
    Registered,
}

/// A rigid transform given in the configuration: translation in mm, rotation as a unit quaternion.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RigidTransformConfig {
    /// Translation, mm.
    pub translation_mm: [f64; 3],
    /// Rotation quaternion `[x, y, z, w]` (normalised on use).
    pub rotation_xyzw: [f64; 4],
}

/// The Azure Kinect behind the Azure Kinect ROS driver (`[camera.ros_kinect]`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct RosKinectConfig {
    /// The ROS master, `http://HOST:PORT`.
    pub master_uri: String,
    /// This node's name.
    pub node_name: String,
    /// The driver node's namespace (`driver.launch` publishes at the root).
    pub namespace: String,
    /// Colour image (`bgra8`).
    pub rgb_topic: String,
    /// Depth registered to colour (`16UC1` mm, or `32FC1` m with `depth_unit:=32FC1`).
    pub depth_topic: String,
    /// Infrared (`mono16`, in the depth camera unless already registered).
    pub ir_topic: String,
    /// Colour intrinsics (`rational_polynomial`).
    pub rgb_info_topic: String,
    /// IR (= depth camera) intrinsics, used to re-project IR.
    pub ir_info_topic: String,
    /// Static transforms (`depth_camera_link` -> `rgb_camera_link`).
    pub tf_static_topic: String,
    /// The driver's `tf_prefix`.
    pub tf_prefix: String,
    /// TF frame of the colour camera.
    pub rgb_frame: String,
    /// TF frame of the depth/IR camera.
    pub depth_frame: String,
    /// Largest stamp difference between the colour image and depth/IR of one frame, s. The driver stamps
    /// colour and depth with their own exposure times, which differ by well under 10 ms when the two
    /// cameras run synchronised (the default), while frames are at least 33 ms apart (30 fps).
    pub pairing_tolerance_s: f64,
    /// How IR is brought into the colour geometry.
    pub ir_registration: IrRegistration,
    /// `depth_from_rgb` (pose of the colour camera in the depth camera) when TF is not to be used.
    pub depth_from_rgb: Option<RigidTransformConfig>,
    /// Colour pixels without a depth reading (markers, edges) borrow the depth of valid pixels within
    /// this radius for the IR re-projection, px.
    pub hole_fill_radius_px: u32,
    /// Images kept per stream while waiting for their partners.
    pub queue_frames: usize,
    /// Which time frames are stamped with.
    pub time_source: TimeSource,
    /// How long `connect`/`intrinsics` wait for the master and the calibration, s.
    pub connect_timeout_s: f64,
}

impl Default for RosKinectConfig {
    fn default() -> Self {
        Self {
            master_uri: "http://localhost:11311".to_string(),
            node_name: "marus_kinect".to_string(),
            namespace: "/".to_string(),
            rgb_topic: "rgb/image_raw".to_string(),
            depth_topic: "depth_to_rgb/image_raw".to_string(),
            ir_topic: "ir/image_raw".to_string(),
            rgb_info_topic: "rgb/camera_info".to_string(),
            ir_info_topic: "ir/camera_info".to_string(),
            tf_static_topic: "/tf_static".to_string(),
            tf_prefix: String::new(),
            rgb_frame: "rgb_camera_link".to_string(),
            depth_frame: "depth_camera_link".to_string(),
            pairing_tolerance_s: 0.010,
            ir_registration: IrRegistration::Auto,
            depth_from_rgb: None,
            hole_fill_radius_px: 32,
            queue_frames: 4,
            time_source: TimeSource::Header,
            connect_timeout_s: 10.0,
        }
    }
}

impl RosKinectConfig {
    /// Checks every field; the error names the first bad one.
    pub fn validate(&self) -> Result<(), InvalidSetting> {
        check_master_uri(&self.master_uri)?;
        check_name("node_name", &self.node_name)?;
        check_name("namespace", &self.namespace)?;
        for (field, name) in [
            ("rgb_topic", &self.rgb_topic),
            ("depth_topic", &self.depth_topic),
            ("ir_topic", &self.ir_topic),
            ("rgb_info_topic", &self.rgb_info_topic),
            ("ir_info_topic", &self.ir_info_topic),
            ("tf_static_topic", &self.tf_static_topic),
            ("rgb_frame", &self.rgb_frame),
            ("depth_frame", &self.depth_frame),
        ] {
            check_name(field, name)?;
        }
        check_positive("pairing_tolerance_s", self.pairing_tolerance_s)?;
        if self.pairing_tolerance_s >= 0.1 {
            return Err(invalid(
                "pairing_tolerance_s",
                "must be under 0.1 s (half a frame at 5 fps), or frames of different captures pair up",
            ));
        }
        if let Some(t) = &self.depth_from_rgb {
            let norm = t.rotation_xyzw.iter().map(|v| v * v).sum::<f64>().sqrt();
            if !t.translation_mm.iter().all(|v| v.is_finite()) || !norm.is_finite() || norm <= 1e-6 {
                return Err(invalid(
                    "depth_from_rgb",
                    "needs a finite translation_mm and a non-zero rotation_xyzw",
                ));
            }
        }
        if self.hole_fill_radius_px > 256 {
            return Err(invalid("hole_fill_radius_px", "at most 256 px"));
        }
        if !(1..=64).contains(&self.queue_frames) {
            return Err(invalid("queue_frames", "must be 1..=64"));
        }
        check_positive("connect_timeout_s", self.connect_timeout_s)?;
        Ok(())
    }

    /// A topic name resolved in [`Self::namespace`].
    pub fn resolve(&self, name: &str) -> String {
        resolve_name(&self.namespace, name)
    }

    /// A TF frame name with the driver's prefix.
    pub fn frame(&self, name: &str) -> String {
        format!("{}{name}", self.tf_prefix)
    }
}

#[cfg(test)]
#[allow(clippy::float_cmp)] // values pass through unchanged: exact equality is the claim
mod tests {
    use super::*;

    #[test]
    fn names_resolve_like_ros() {
        assert_eq!(
            resolve_name("/iiwa", "state/CartesianPose"),
            "/iiwa/state/CartesianPose"
        );
        assert_eq!(resolve_name("iiwa/", "state/X"), "/iiwa/state/X");
        assert_eq!(resolve_name("/", "rgb/image_raw"), "/rgb/image_raw");
        assert_eq!(resolve_name("/cam", "/tf_static"), "/tf_static");
    }

    #[test]
    fn defaults_validate_and_bad_values_name_their_field() {
        assert_eq!(RosIiwaConfig::default().validate(), Ok(()));
        assert_eq!(RosKinectConfig::default().validate(), Ok(()));
        let bad_uri = RosIiwaConfig {
            master_uri: "localhost:11311".into(),
            ..RosIiwaConfig::default()
        };
        assert!(matches!(
            bad_uri.validate(),
            Err(InvalidSetting { key, .. }) if key == "master_uri"
        ));
        let mut zero_deviation = RosIiwaConfig::default();
        zero_deviation.force_mode.max_path_deviation_mm[2] = 0.0;
        assert!(matches!(
            zero_deviation.validate(),
            Err(InvalidSetting { key, .. }) if key == "force_mode.max_path_deviation_mm"
        ));
        let fast = RosIiwaConfig {
            joint_relative_velocity: 1.5,
            ..RosIiwaConfig::default()
        };
        assert!(matches!(
            fast.validate(),
            Err(InvalidSetting { key, .. }) if key == "joint_relative_velocity"
        ));
        let loose = RosKinectConfig {
            pairing_tolerance_s: 0.2,
            ..RosKinectConfig::default()
        };
        assert!(matches!(
            loose.validate(),
            Err(InvalidSetting { key, .. }) if key == "pairing_tolerance_s"
        ));
    }
}
