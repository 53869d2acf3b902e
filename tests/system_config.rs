//! `SYSTEM.toml`: the documented example of the paper's setup parses and means what it says, and
//! `marus sweep --config` refuses a bad file with an error naming the key.

#![allow(clippy::unwrap_used, clippy::expect_used)]

mod support;

use std::path::Path;

use marus::session::system::{
    CameraDriver, CameraMarkers, MarkersDriver, RobotDriver, SystemConfig, UltrasoundDriver,
};
use marus_drivers::MarkerSource;
use marus_drivers::sim::{Scenario, Sim, SimOptions};
use marus_pipeline::markers::MarkerParams;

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
    assert_eq!(*iiwa, marus_drivers::ros::RosIiwaConfig::default());
    #[allow(clippy::float_cmp)] // the example writes the default as it is
    let default_radius = config.markers.sphere_radius_mm == Some(MarkerParams::default().sphere_radius_mm);
    assert!(
        default_radius,
        "markers.sphere_radius_mm = {:?}",
        config.markers.sphere_radius_mm
    );
}

fn sweep_with(text: &str) -> String {
    sweep_into(text, "out")
}

/// Runs `marus sweep --config` on `text` written to `DIR/SYSTEM.toml`, output `DIR/output`; returns stderr.
fn sweep_into(text: &str, output: &str) -> String {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("SYSTEM.toml");
    std::fs::write(&path, text).unwrap();
    let output = support::marus_command()
        .args(["sweep", "--quiet", "--config"])
        .arg(&path)
        .arg("--output")
        .arg(dir.path().join(output))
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

/// A replay into the folder it plays would overwrite its own inputs: refused, naming `replay.folder`.
#[test]
fn a_replay_into_its_own_folder_is_refused() {
    let replay = "[robot]\ndriver = \"replay\"\n[ultrasound]\ndriver = \"replay\"\n[camera]\ndriver = \"replay\"\n\
                  [markers]\ndriver = \"replay\"\n[replay]\nfolder = \".\"\n[calibration]\n\
                  base_from_camera = { translation_mm = [600.0, 0.0, 800.0], rotation_xyzw = [1.0, 0.0, 0.0, 0.0] }\n";
    let message = sweep_into(replay, ".");
    assert!(
        message.contains("`replay.folder`") && message.contains("--output"),
        "{message}"
    );
}

/// The real system's marker source: spheres detected in every camera frame (here the twin's rendered
/// Kinect frame), within 1 mm of their true centres.
#[test]
fn markers_are_detected_in_the_camera_frames() {
    let sim = Sim::new(Scenario::default(), SimOptions::default()).unwrap();
    sim.clock.advance_to(0.1);
    let truth = sim.handle.markers_camera_mm(0.0);
    let mut markers = CameraMarkers::new(
        Box::new(sim.camera.clone()),
        MarkerParams::default().sphere_radius_mm,
    );
    let sets = markers.poll().unwrap();
    assert_eq!(sets.len(), 1, "one set per new camera frame");
    let found = &sets[0].value;
    assert_eq!(found.len(), truth.len(), "{found:?}");
    for t in &truth {
        let nearest = found
            .iter()
            .map(|o| (o.position_camera_mm - t).norm())
            .fold(f64::INFINITY, f64::min);
        assert!(
            nearest < 1.0,
            "marker at {t:.1?}: nearest detection {nearest:.2} mm away"
        );
    }
    assert!(markers.poll().unwrap().is_empty(), "no new frame, no new set");
}
