//! The ROS device sections of `SYSTEM.toml` parse into the config types, with the real drivers' defaults
//! for what a section leaves out, and bad values are named.

#![allow(clippy::unwrap_used)]

use marus_drivers::ros::{IrRegistration, ProbeAxis, RosIiwaConfig, RosKinectConfig, TimeSource};
use marus_drivers::settings::InvalidSetting;
use serde::Deserialize;

/// How the CLI embeds the sections (the lead's SYSTEM.toml puts them under its device roles).
#[derive(Debug, Deserialize)]
struct Devices {
    ros_iiwa: RosIiwaConfig,
    ros_kinect: RosKinectConfig,
}

/// The paper's setup: `iiwa_stack` on the robot's ROS master, the Azure Kinect driver on the camera PC.
const PAPER_SETUP: &str = r#"
[ros_iiwa]
master_uri = "http://robot-pc:11311"
namespace = "/iiwa"
setpoint_rate_hz = 50.0
max_rotation_speed_deg_s = 10.0
joint_relative_velocity = 0.1
joint_relative_acceleration = 0.1
time_source = "header"

[ros_iiwa.force_mode]
probe_axis = "z"
stiffness_n_per_m = 500.0
max_path_deviation_mm = [20.0, 20.0, 50.0]
max_path_deviation_deg = [15.0, 15.0, 15.0]
max_control_torque_nm = [5.0, 5.0, 5.0]
stop_on_max_control_force = true

[ros_kinect]
master_uri = "http://robot-pc:11311"
namespace = "/"
rgb_topic = "rgb/image_raw"
depth_topic = "depth_to_rgb/image_raw"
ir_topic = "ir/image_raw"
pairing_tolerance_s = 0.010
ir_registration = "auto"
"#;

#[test]
fn the_paper_setup_parses_and_validates() {
    let devices: Devices = toml::from_str(PAPER_SETUP).unwrap();
    devices.ros_iiwa.validate().unwrap();
    devices.ros_kinect.validate().unwrap();
    assert_eq!(devices.ros_iiwa.master_uri, "http://robot-pc:11311");
    assert_eq!(devices.ros_iiwa.force_mode.probe_axis, ProbeAxis::Z);
    assert_eq!(devices.ros_iiwa.time_source, TimeSource::Header);
    assert_eq!(
        devices.ros_iiwa.resolve(&devices.ros_iiwa.command_topic),
        "/iiwa/command/CartesianPose"
    );
    assert_eq!(
        devices
            .ros_iiwa
            .resolve(&devices.ros_iiwa.joint_speed_limits_service),
        "/iiwa/configuration/setSmartServoLimits"
    );
    assert_eq!(devices.ros_kinect.ir_registration, IrRegistration::Auto);
    assert_eq!(
        devices.ros_kinect.resolve(&devices.ros_kinect.depth_topic),
        "/depth_to_rgb/image_raw"
    );
}

#[test]
fn empty_sections_are_the_real_drivers_defaults() {
    let devices: Devices = toml::from_str("[ros_iiwa]\n[ros_kinect]\n").unwrap();
    assert_eq!(devices.ros_iiwa, RosIiwaConfig::default());
    assert_eq!(devices.ros_kinect, RosKinectConfig::default());
    assert_eq!(devices.ros_iiwa.namespace, "/iiwa");
    assert_eq!(devices.ros_iiwa.state_pose_topic, "state/CartesianPose");
    assert_eq!(devices.ros_kinect.rgb_info_topic, "rgb/camera_info");
}

#[test]
fn misspelt_keys_and_bad_values_are_named() {
    let typo = toml::from_str::<Devices>("[ros_iiwa]\nsetpoint_rate = 50.0\n[ros_kinect]\n").unwrap_err();
    assert!(typo.to_string().contains("setpoint_rate"), "{typo}");
    let devices: Devices =
        toml::from_str("[ros_iiwa]\njoint_relative_velocity = 2.0\n[ros_kinect]\n").unwrap();
    let error = devices.ros_iiwa.validate().unwrap_err();
    assert!(matches!(
        error,
        InvalidSetting { ref key, .. } if key == "joint_relative_velocity"
    ));
    assert!(error.to_string().contains("joint_relative_velocity"));
}

#[test]
fn the_force_sign_is_one_or_minus_one() {
    let devices: Devices = toml::from_str("[ros_iiwa]\nforce_sign = -1\n[ros_kinect]\n").unwrap();
    devices.ros_iiwa.validate().unwrap();
    assert!((devices.ros_iiwa.force_sign + 1.0).abs() < f64::EPSILON);
    let devices: Devices = toml::from_str("[ros_iiwa]\nforce_sign = 0.5\n[ros_kinect]\n").unwrap();
    let error = devices.ros_iiwa.validate().unwrap_err();
    assert!(
        matches!(
            error,
            InvalidSetting { ref key, .. } if key == "force_sign"
        ),
        "{error}"
    );
}

/// `setSmartServoLinLimits` limits only `SmartServoLIN` motions, which marus never commands: a file that
/// still names its service is told so instead of believing the robot caps marus's speed with it.
#[test]
fn the_lin_speed_limit_service_is_refused_with_the_reason() {
    let devices: Devices = toml::from_str(
        "[ros_iiwa]\nlin_speed_limits_service = \"configuration/setSmartServoLinLimits\"\n[ros_kinect]\n",
    )
    .unwrap();
    let error = devices.ros_iiwa.validate().unwrap_err().to_string();
    assert!(
        error.contains("lin_speed_limits_service") && error.contains("SmartServoLIN"),
        "{error}"
    );
}
