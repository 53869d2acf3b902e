//! `SYSTEM.toml` (issue 5): the documented example of the paper's setup parses and means what it says, and
//! `marus sweep --config` refuses a bad file with an error naming the key.

#![allow(clippy::unwrap_used, clippy::expect_used)]

use std::path::Path;
use std::process::Command;

use marus::session::system::{CameraDriver, MarkersDriver, RobotDriver, SystemConfig, UltrasoundDriver};

fn example_path() -> std::path::PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("docs/SYSTEM.example.toml")
}

#[test]
fn the_documented_example_parses_as_the_papers_setup() {
    let config = SystemConfig::from_file(&example_path()).expect("docs/SYSTEM.example.toml is valid");
    assert_eq!(config.robot.driver, RobotDriver::RosIiwa);
    assert_eq!(config.ultrasound.driver, UltrasoundDriver::Igtl);
    assert_eq!(config.camera.driver, CameraDriver::RosKinect);
    assert_eq!(config.markers.driver, MarkersDriver::RosKinect);
    let iiwa = config.robot.ros_iiwa.as_ref().unwrap();
    assert_eq!(iiwa.resolve(&iiwa.command_topic), "/iiwa/command/CartesianPose");
    let igtl = config.ultrasound.igtl.as_ref().unwrap();
    assert_eq!(igtl.address, "localhost:18944");
    assert_eq!(igtl.image_device.as_deref(), Some("IGTL"));
    // Every key the example writes is the default, except the example values it marks.
    let controller = config.controller_config();
    assert_eq!(controller, marus::controller::ControllerConfig::default());
    let kinect = config.camera.ros_kinect.as_ref().unwrap();
    assert_eq!(*kinect, marus_drivers::ros::RosKinectConfig::default());
    assert_eq!(iiwa.force_mode, marus_drivers::ros::DesiredForceConfig::default());
}

fn sweep_with(text: &str) -> String {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("SYSTEM.toml");
    std::fs::write(&path, text).unwrap();
    let output = Command::new(env!("CARGO_BIN_EXE_marus"))
        .args(["sweep", "--quiet", "--config"])
        .arg(&path)
        .arg("--output")
        .arg(dir.path().join("out"))
        .output()
        .unwrap();
    assert!(!output.status.success(), "a bad SYSTEM.toml was accepted");
    String::from_utf8_lossy(&output.stderr).into_owned()
}

#[test]
fn bad_files_are_refused_naming_the_key() {
    let example = std::fs::read_to_string(example_path()).unwrap();
    let misspelt = example.replace("address = \"localhost:18944\"", "adress = \"localhost:18944\"");
    let message = sweep_with(&misspelt);
    assert!(
        message.contains("adress") && message.contains("igtl"),
        "{message}"
    );
    let unknown_role = format!("{example}\n[lidar]\ndriver = \"sim\"\n");
    let message = sweep_with(&unknown_role);
    assert!(message.contains("lidar"), "{message}");
    let too_fast = example.replace("sweep_speed_mm_s = 10.0", "sweep_speed_mm_s = 80.0");
    let message = sweep_with(&too_fast);
    assert!(
        message.contains("`controller.sweep_speed_mm_s`") && message.contains("max_speed_mm_s"),
        "{message}"
    );
    let bad_force_axis = example.replace("probe_axis = \"z\"", "probe_axis = \"w\"");
    let message = sweep_with(&bad_force_axis);
    assert!(
        message.contains("probe_axis") || message.contains("`w`"),
        "{message}"
    );
}

/// Without the `ros` feature the real drivers cannot be opened: the error says how to enable them.
#[cfg(not(feature = "ros"))]
#[test]
fn real_drivers_need_the_ros_feature() {
    let example = std::fs::read_to_string(example_path()).unwrap();
    let message = sweep_with(&example);
    assert!(
        message.contains("robot.driver = \"ros_iiwa\"") && message.contains("--features ros"),
        "{message}"
    );
}
