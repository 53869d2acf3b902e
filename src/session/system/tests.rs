//! `SYSTEM.toml` parsing and checking, and the round trip of a written `replay.toml`.

use std::path::Path;
use std::sync::Arc;

use marus_drivers::Clock;
use marus_drivers::replay::ReplayClock;
use nalgebra::{Isometry3, Translation3, UnitQuaternion};

use super::*;

fn parse(text: &str) -> Result<SystemConfig, SystemConfigError> {
    SystemConfig::from_toml_str(text, Path::new("SYSTEM.toml"))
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
    let message = parse(&REPLAY.replace("driver = \"replay\"\n[markers]", "driver = \"kinect\"\n[markers]"))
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
        stop: crate::interrupt::StopRequest::new(),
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
            marus_drivers::ros::RosKinectConfig::default(),
            Arc::new(ReplayClock::new()),
        )
        .err()
        .map(|e| e.to_string())
        .unwrap_or_default();
    assert!(
        camera_error.contains("`camera.driver = \"ros_kinect\"`") && camera_error.contains("--features ros"),
        "{camera_error}"
    );
}

#[test]
fn tables_the_drivers_would_not_read_are_refused() {
    let cases = [
        (
            format!("{REPLAY}[robot.ros_iiwa]\nnode_name = \"marus_iiwa\"\n"),
            "robot.ros_iiwa",
        ),
        (
            format!("{REPLAY}[ultrasound.igtl]\naddress = \"localhost:18944\"\n"),
            "ultrasound.igtl",
        ),
        (format!("{REPLAY}[camera.ros_kinect]\n"), "camera.ros_kinect"),
        (format!("{REPLAY}[markers.ros_kinect]\n"), "markers.ros_kinect"),
        (
            REPLAY.replace("driver = \"replay\"", "driver = \"sim\"") + "[replay]\nfolder = \"sweep\"\n",
            "calibration",
        ),
        (
            "[robot]\ndriver = \"sim\"\n[ultrasound]\ndriver = \"sim\"\n[camera]\ndriver = \"sim\"\n\
             [markers]\ndriver = \"sim\"\nsphere_radius_mm = 5.0\n"
                .to_string(),
            "markers.sphere_radius_mm",
        ),
        (
            "[robot]\ndriver = \"sim\"\n[ultrasound]\ndriver = \"sim\"\n[camera]\ndriver = \"sim\"\n\
             [markers]\ndriver = \"sim\"\n[replay]\nfolder = \"sweep\"\n"
                .to_string(),
            "replay",
        ),
    ];
    for (text, key) in cases {
        match parse(&text) {
            Err(SystemConfigError::Invalid { setting, .. }) => assert_eq!(setting.key, key, "{text}"),
            other => panic!("{key}: expected an unused-table error, got {other:?}"),
        }
    }
    // The markers may read the Kinect through the camera's table, and replay.toml files of earlier
    // versions carry the sphere radius.
    let markers_only = REPLAY.replace(
        "[markers]\ndriver = \"replay\"",
        "[markers]\ndriver = \"ros_kinect\"\nsphere_radius_mm = 5.0",
    ) + "[camera.ros_kinect]\n";
    assert!(parse(&markers_only).is_ok());
    let old_replay = REPLAY.replace(
        "[markers]\ndriver = \"replay\"",
        "[markers]\ndriver = \"replay\"\nsphere_radius_mm = 5.75",
    );
    assert!(parse(&old_replay).is_ok());
}

/// Every key the controller's settings type writes is read by `SYSTEM.toml`'s `[controller]` and by a
/// scenario's `[controller]`: a setting added to `ControllerConfig` needs nothing in either file's schema.
#[test]
fn every_controller_setting_is_a_key_of_both_files() {
    let toml::Value::Table(defaults) =
        toml::Value::try_from(ControllerConfig::default()).expect("the settings serialise")
    else {
        panic!("the controller's settings are a table");
    };
    assert!(defaults.len() >= 17, "{defaults:?}");
    for (key, value) in &defaults {
        let changed = match value {
            toml::Value::Float(v) => toml::Value::Float(v * 0.5),
            toml::Value::Integer(v) => toml::Value::Integer(v + 1),
            other => panic!("{key} = {other}: a new kind of setting; extend this test"),
        };
        let table = format!("[controller]\n{key} = {changed}\n");
        let system = parse(&format!("{REPLAY}{table}")).expect("SYSTEM.toml takes the key");
        let written = toml::Value::try_from(system.controller_config()).expect("serialises");
        assert_eq!(written.get(key), Some(&changed), "SYSTEM.toml [controller] {key}");

        let scenario = marus_drivers::sim::Scenario::from_toml_str(&table).expect("the scenario takes it");
        let twin = crate::session::twin::twin_controller_config(
            &scenario,
            &marus_drivers::sim::SimOptions::default(),
        );
        if matches!(key.as_str(), "sweep_speed_mm_s" | "contact_force_n") {
            let error = twin.expect_err("the sweep's speed and force are [sweep]'s in a scenario");
            assert_eq!(error.key, format!("controller.{key}"));
            continue;
        }
        let written = toml::Value::try_from(twin.expect("the twin takes the key")).expect("serialises");
        assert_eq!(written.get(key), Some(&changed), "scenario [controller] {key}");
    }
}

#[test]
fn a_scenario_controller_table_is_checked_like_the_system_file() {
    let read = |text: &str| {
        let scenario = marus_drivers::sim::Scenario::from_toml_str(text).expect("the world is valid");
        crate::session::twin::twin_controller_config(&scenario, &marus_drivers::sim::SimOptions::default())
    };
    let twin = read("[sweep]\nspeed = 12.0\nforce = 4.0\n[controller]\nlead_mm = 4.5\n").expect("valid");
    assert!((twin.lead_mm - 4.5).abs() < 1e-12);
    assert!((twin.sweep_speed_mm_s - 12.0).abs() < 1e-12);
    assert!((twin.contact_force_n - 4.0).abs() < 1e-12);
    assert_eq!(
        read("[controller]\nlead_mm = -1.0\n").expect_err("negative").key,
        "controller.lead_mm"
    );
    let unknown = read("[controller]\nleed_mm = 1.0\n").expect_err("misspelt");
    assert!(unknown.problem.contains("leed_mm"), "{unknown}");
    // The sweep force of a scenario is still held to the patient-safe cap.
    assert_eq!(
        read("[sweep]\nforce = 20.0\n").expect_err("over the cap").key,
        "controller.contact_force_n"
    );
}
