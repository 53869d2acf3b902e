//! The iiwa driver against a real ROS 1 master and a rospy robot (`tests/ros/iiwa_standin.py`) speaking
//! `iiwa_stack`'s topics, services and message definitions. Each test starts its own `roscore` on a free
//! port and tears everything down on exit, pass or fail.

#![cfg(feature = "ros")]
#![allow(clippy::unwrap_used, clippy::too_many_lines, clippy::float_cmp)]

#[path = "ros/harness.rs"]
mod harness;

use std::sync::Arc;
use std::time::{Duration, Instant};

use harness::{RosMaster, StandIn, wait_for, wall_s};
use marus_drivers::ros::{RosIiwa, RosIiwaConfig};
use marus_drivers::{DeviceError, RobotArm, RobotCommand, SafetyLimits, SafetyViolation, SystemClock};
use nalgebra::{Isometry3, Translation3, UnitQuaternion, Vector3};
use serde_json::Value;

const SETPOINT_RATE_HZ: f64 = 50.0;

fn limits() -> SafetyLimits {
    SafetyLimits {
        max_force_n: 15.0,
        max_speed_mm_s: 40.0,
        workspace_min_mm: [300.0, -300.0, 100.0],
        workspace_max_mm: [800.0, 300.0, 600.0],
        max_state_age_s: 0.1,
    }
}

/// The stand-in's start pose: (500, 0, 300) mm, probe pointing down (180 degrees about x).
fn probe_down() -> UnitQuaternion<f64> {
    UnitQuaternion::from_axis_angle(&Vector3::x_axis(), std::f64::consts::PI)
}

fn at(x: f64, y: f64, z: f64) -> Isometry3<f64> {
    Isometry3::from_parts(Translation3::new(x, y, z), probe_down())
}

fn start(master: &RosMaster) -> (StandIn, RosIiwa) {
    start_with(master, &[], 1.0)
}

/// The stand-in with extra arguments, and a driver reading its wrench with `force_sign`.
fn start_with(master: &RosMaster, standin_args: &[&str], force_sign: f64) -> (StandIn, RosIiwa) {
    let standin = spawn_standin(master, standin_args);
    let arm = connect_driver(master, force_sign);
    (standin, arm)
}

/// The stand-in at 100 Hz with extra arguments, its messages generated in the master's scratch folder.
fn spawn_standin(master: &RosMaster, standin_args: &[&str]) -> StandIn {
    let gen_dir = master.scratch().join("gen");
    let mut args: Vec<String> = vec![
        "--gen-dir".into(),
        gen_dir.display().to_string(),
        "--rate-hz".into(),
        "100".into(),
    ];
    args.extend(standin_args.iter().map(|a| (*a).to_string()));
    StandIn::spawn(master, "iiwa_standin.py", &args)
}

fn connect_driver(master: &RosMaster, force_sign: f64) -> RosIiwa {
    try_connect(master, force_sign, 20.0).expect("the driver connects")
}

fn try_connect(master: &RosMaster, force_sign: f64, timeout_s: f64) -> Result<RosIiwa, DeviceError> {
    let config = RosIiwaConfig {
        master_uri: master.uri.clone(),
        setpoint_rate_hz: SETPOINT_RATE_HZ,
        max_rotation_speed_deg_s: 10.0,
        connect_timeout_s: timeout_s,
        service_timeout_s: 5.0,
        force_sign,
        ..RosIiwaConfig::default()
    };
    RosIiwa::connect(config, limits(), Arc::new(SystemClock::new()))
}

/// Checks every setpoint the robot received against the speed bound the driver documents: consecutive
/// setpoints are no farther apart than `speed x (difference of their header stamps)` in translation and
/// `rotation speed x ...` in rotation (which also holds across a lost message), and the first one is at
/// most two stream periods' travel from `start` (the driver's cap on one step: the setpoint published
/// before it, from which its step was measured, may not have reached the robot, and a stream thread woken
/// late on a loaded machine takes up to that cap). Returns the highest commanded tool speed seen, mm/s.
fn assert_commanded_speed_within(
    poses: &[&Value],
    start: &Isometry3<f64>,
    speed_mm_s: f64,
    rotation_deg_s: f64,
) -> f64 {
    let pose_of = |p: &Value| {
        let t = floats(&p["position"]);
        let q = floats(&p["orientation"]);
        Isometry3::from_parts(
            Translation3::new(t[0] * 1000.0, t[1] * 1000.0, t[2] * 1000.0),
            UnitQuaternion::from_quaternion(nalgebra::Quaternion::new(q[3], q[0], q[1], q[2])),
        )
    };
    let first = pose_of(poses[0]);
    let first_step_mm = (first.translation.vector - start.translation.vector).norm();
    assert!(
        first_step_mm <= 2.0 * speed_mm_s / SETPOINT_RATE_HZ + 1e-6,
        "first setpoint {first_step_mm:.4} mm from the start pose"
    );
    let mut fastest_mm_s: f64 = 0.0;
    for pair in poses.windows(2) {
        let (a, b) = (pose_of(pair[0]), pose_of(pair[1]));
        let dt_s = pair[1]["stamp"].as_f64().unwrap() - pair[0]["stamp"].as_f64().unwrap();
        let step_mm = (b.translation.vector - a.translation.vector).norm();
        let step_deg = a.rotation.angle_to(&b.rotation).to_degrees();
        assert!(
            dt_s >= 0.0,
            "setpoint stamps go back: {} then {}",
            pair[0]["stamp"],
            pair[1]["stamp"]
        );
        // 1e-6 mm / deg: the poses cross the wire as f64 metres and quaternions.
        assert!(
            step_mm <= speed_mm_s * dt_s + 1e-6,
            "setpoint seq {}: {step_mm:.4} mm in {dt_s:.4} s exceeds {speed_mm_s} mm/s",
            pair[1]["seq"]
        );
        assert!(
            step_deg <= rotation_deg_s * dt_s + 1e-6,
            "setpoint seq {}: {step_deg:.4} deg in {dt_s:.4} s exceeds {rotation_deg_s} deg/s",
            pair[1]["seq"]
        );
        if dt_s > 0.0 {
            fastest_mm_s = fastest_mm_s.max(step_mm / dt_s);
        }
    }
    fastest_mm_s
}

fn events<'a>(dump: &'a Value, kind: &str) -> Vec<&'a Value> {
    dump["events"]
        .as_array()
        .unwrap()
        .iter()
        .filter(|e| e["event"] == kind)
        .collect()
}

fn index_of_first(dump: &Value, kind: &str) -> Option<usize> {
    dump["events"]
        .as_array()
        .unwrap()
        .iter()
        .position(|e| e["event"] == kind)
}

fn floats(v: &Value) -> Vec<f64> {
    v.as_array()
        .unwrap()
        .iter()
        .map(|x| x.as_f64().unwrap())
        .collect()
}

fn command(target: Isometry3<f64>, force: Option<f64>, speed: f64) -> RobotCommand {
    RobotCommand {
        base_from_probe: target,
        contact_force_n: force,
        max_speed_mm_s: speed,
    }
}

/// Waits until the measured pose is within 0.01 mm of `target`; returns the measured translation (mm).
fn wait_until_at(arm: &mut RosIiwa, target: &Isometry3<f64>, timeout: Duration) -> Vector3<f64> {
    wait_for("the robot to reach the target", timeout, || {
        let state = arm.latest_state().ok().flatten()?;
        let t = state.value.base_from_probe.translation.vector;
        ((t - target.translation.vector).norm() < 0.01).then_some(t)
    })
}

#[test]
fn poses_limits_and_force_mode_reach_the_robot_as_iiwa_stack_expects() {
    let master = RosMaster::start();
    let (mut standin, mut arm) = start(&master);

    // The state comes back in mm: the stand-in starts at (0.5, 0, 0.3) m.
    let state = arm.latest_state().unwrap().expect("a state after connect");
    let t = state.value.base_from_probe.translation.vector;
    assert!((t - Vector3::new(500.0, 0.0, 300.0)).norm() < 1e-9, "{t}");
    assert!(state.value.base_from_probe.rotation.angle_to(&probe_down()) < 1e-9);
    assert!(!state.value.halted);

    // Before any motion: SmartServo's limits lowered, position control selected, nothing commanded.
    let before = standin.dump();
    assert!(events(&before, "pose").is_empty());
    let joint = events(&before, "joint_limits");
    assert_eq!(joint.len(), 1);
    assert_eq!(joint[0]["joint_relative_velocity"], 0.1);
    assert_eq!(joint[0]["joint_relative_acceleration"], 0.1);
    assert_eq!(joint[0]["override_joint_acceleration"], -1.0);
    assert!(
        events(&before, "lin_limits").is_empty(),
        "setSmartServoLinLimits limits only SmartServoLIN, which marus does not command"
    );
    assert_eq!(before["joint_relative_velocity"], 0.1);
    let modes = events(&before, "control_mode");
    assert_eq!(modes.len(), 1);
    assert_eq!(modes[0]["control_mode"], 0);

    // A 24.5 mm move at 40 mm/s: streamed in steps of at most 40 / 50 = 0.8 mm, arriving in metres.
    let target = at(520.0, 10.0, 290.0);
    let started = Instant::now();
    arm.command(&command(target, None, 40.0)).unwrap();
    let reached = wait_until_at(&mut arm, &target, Duration::from_secs(10));
    let travel_s = started.elapsed().as_secs_f64();
    assert!((reached - Vector3::new(520.0, 10.0, 290.0)).norm() < 0.01);
    let moved = standin.dump();
    let poses = events(&moved, "pose");
    let last = poses.last().unwrap();
    let last_position = floats(&last["position"]);
    for (got, want) in last_position.iter().zip([0.52, 0.01, 0.29]) {
        assert!(
            (got - want).abs() < 1e-12,
            "setpoint in metres: {last_position:?}"
        );
    }
    let q = floats(&last["orientation"]);
    let sent = UnitQuaternion::from_quaternion(nalgebra::Quaternion::new(q[3], q[0], q[1], q[2]));
    assert!(sent.angle_to(&probe_down()) < 1e-9);
    assert_eq!(last["frame_id"], "iiwa_link_0");
    assert!(poses.iter().all(|p| p["motion"] == "smart_servo"));
    let mut previous_seq: i64 = -1;
    for pose in &poses {
        let seq = pose["seq"].as_i64().unwrap();
        assert!(seq > previous_seq, "seq increases: {seq} after {previous_seq}");
        previous_seq = seq;
    }
    // The bound marus enforces (iiwa_stack applies no Cartesian limit to SmartServo): per setpoint, the
    // commanded tool speed never exceeds the envelope's 40 mm/s or the 10 deg/s rotation cap.
    let fastest_mm_s = assert_commanded_speed_within(&poses, &at(500.0, 0.0, 300.0), 40.0, 10.0);
    let sent = previous_seq + 1;
    eprintln!(
        "measured: {sent} setpoints sent, {} received, fastest commanded tool speed {fastest_mm_s:.3} mm/s \
         (bound 40), reached after {travel_s:.3} s",
        poses.len()
    );
    assert!(
        fastest_mm_s > 30.0,
        "the stream runs near the commanded 40 mm/s: {fastest_mm_s:.3}"
    );
    assert!(sent >= 31, "{sent} setpoints for 24.5 mm at 0.8 mm each");
    assert!(
        poses.len() * 2 >= sent as usize,
        "most setpoints arrive: {} of {sent}",
        poses.len()
    );
    // Joint speed limits were lowered before the first setpoint.
    let first_pose = index_of_first(&moved, "pose").unwrap();
    assert!(index_of_first(&moved, "joint_limits").unwrap() < first_pose);
    // The trip took at least distance / speed.
    let stream_s = poses.last().unwrap()["t"].as_f64().unwrap() - poses[0]["t"].as_f64().unwrap();
    let seq_span = poses.last().unwrap()["seq"].as_f64().unwrap() - poses[0]["seq"].as_f64().unwrap();
    let minimum_stream_s = (seq_span - 2.0) / SETPOINT_RATE_HZ;
    let minimum_s = 24.49 / 40.0 - 2.0 / SETPOINT_RATE_HZ;
    assert!(
        stream_s >= minimum_stream_s && travel_s >= minimum_s,
        "streamed over {stream_s:.3} s (at least {minimum_stream_s:.3}), reached after {travel_s:.3} s"
    );

    // Contact: DESIRED_FORCE on the probe axis with the envelope's limits, then the force is held.
    let pressed = at(520.0, 10.0, 285.0);
    arm.command(&command(pressed, Some(5.0), 20.0)).unwrap();
    wait_until_at(&mut arm, &pressed, Duration::from_secs(10));
    let held = wait_for(
        "the wrench to show the contact force",
        Duration::from_secs(5),
        || {
            let s = arm.latest_state().ok().flatten()?;
            (s.value.wrench.force_n.z == 5.0).then_some(s)
        },
    );
    assert_eq!(held.value.mode, marus_drivers::ControlMode::DesiredForce);
    let contact = standin.dump();
    let modes = events(&contact, "control_mode");
    assert_eq!(modes.len(), 2);
    let force_mode = modes[1];
    assert_eq!(force_mode["control_mode"], 3);
    assert_eq!(force_mode["desired_force"]["cartesian_dof"], 3);
    assert_eq!(force_mode["desired_force"]["desired_force"], 5.0);
    assert_eq!(force_mode["desired_force"]["desired_stiffness"], 500.0);
    let l = &force_mode["limits"];
    let close = |got: Vec<f64>, want: [f64; 6]| {
        for (g, w) in got.iter().zip(want) {
            assert!((g - w).abs() <= 1e-6 * w.abs().max(1.0), "{got:?} vs {want:?}");
        }
    };
    let (r15, r10) = (15f64.to_radians(), 10f64.to_radians());
    close(
        floats(&l["max_path_deviation"]),
        [20.0, 20.0, 50.0, r15, r15, r15],
    );
    close(floats(&l["max_control_force"]), [15.0, 15.0, 15.0, 5.0, 5.0, 5.0]);
    assert_eq!(l["max_control_force_stop"], true);
    close(
        floats(&l["max_cartesian_velocity"]),
        [40.0, 40.0, 40.0, r10, r10, r10],
    );
    // The mode switch came before the setpoints toward the pressed pose.
    let switch_t = force_mode["t"].as_f64().unwrap();
    let pressing: Vec<_> = events(&contact, "pose")
        .into_iter()
        .filter(|p| floats(&p["position"])[2] < 0.29 - 1e-9)
        .collect();
    assert!(!pressing.is_empty() && pressing.iter().all(|p| p["t"].as_f64().unwrap() > switch_t));

    // Outside the envelope: refused, nothing published.
    let published_before = events(&contact, "pose").len();
    let refusals = [
        (command(at(900.0, 0.0, 300.0), None, 10.0), "workspace"),
        (command(at(520.0, 10.0, 285.0), None, 100.0), "speed"),
        (command(at(520.0, 10.0, 285.0), Some(20.0), 10.0), "force"),
        (command(at(f64::NAN, 10.0, 285.0), None, 10.0), "non-finite"),
    ];
    for (bad, why) in &refusals {
        match arm.command(bad) {
            Err(DeviceError::Refused { violation, .. }) => match (*why, violation) {
                ("workspace", SafetyViolation::Workspace { .. })
                | ("speed", SafetyViolation::Speed { .. })
                | ("force", SafetyViolation::Force { .. })
                | ("non-finite", SafetyViolation::NonFinite) => {}
                (why, other) => panic!("{why} refused as {other:?}"),
            },
            other => panic!("{why} command not refused: {other:?}"),
        }
    }
    std::thread::sleep(Duration::from_millis(300));
    let after = standin.dump();
    assert_eq!(
        events(&after, "pose").len(),
        published_before,
        "a refused command published a setpoint"
    );
    assert_eq!(
        events(&after, "control_mode").len(),
        2,
        "a refused command switched the mode"
    );

    // stop() releases the force: back to POSITION_CONTROL.
    arm.stop().unwrap();
    let stopped = standin.dump();
    let modes = events(&stopped, "control_mode");
    assert_eq!(modes.last().unwrap()["control_mode"], 0);
    assert!(arm.latest_state().unwrap().unwrap().value.halted);
    assert!(
        arm.rejected_messages().is_empty(),
        "{:?}",
        arm.rejected_messages()
    );
}

/// The robot application subscribes to the setpoints 1.5 s after its state is up (started after
/// marus, or slow to connect), while another node listens to them from the start (a `rostopic echo`):
/// `connect` waits for the robot's own connection, and none of the first move's setpoints is lost, so
/// the first one the robot receives is within a step of its pose.
#[test]
fn connect_waits_for_the_robot_to_receive_setpoints_and_the_first_is_within_a_step() {
    let master = RosMaster::start();
    let mut eavesdropper = StandIn::spawn(
        &master,
        "eavesdropper.py",
        &["/iiwa/command/CartesianPose".to_string()],
    );
    let mut standin = spawn_standin(&master, &["--subscribe-after-s", "1.5"]);
    let started = Instant::now();
    let mut arm = connect_driver(&master, 1.0);
    let connect_s = started.elapsed().as_secs_f64();
    // The stand-in subscribes 1.5 s after printing READY, which `spawn` waited for (less the time the
    // line took to arrive); without the wait, `connect` returns within a few tenths of a second.
    assert!(
        connect_s >= 1.0,
        "connect returned after {connect_s:.3} s, before the robot subscribed"
    );
    let target = at(520.0, 10.0, 290.0);
    arm.command(&command(target, None, 40.0)).unwrap();
    wait_until_at(&mut arm, &target, Duration::from_secs(10));
    let moved = standin.dump();
    let poses = events(&moved, "pose");
    assert!(!poses.is_empty(), "no setpoint reached the robot");
    let fastest_mm_s = assert_commanded_speed_within(&poses, &at(500.0, 0.0, 300.0), 40.0, 10.0);
    eavesdropper.send("count");
    let overheard: usize = eavesdropper
        .expect_line("COUNT ", Duration::from_secs(5))
        .parse()
        .unwrap();
    assert!(overheard > 0, "the other listener was connected too");
    eprintln!(
        "measured: connect {connect_s:.3} s, {} setpoints received ({overheard} by the other listener), \
         first {:.4} mm from the start, fastest {fastest_mm_s:.3} mm/s",
        poses.len(),
        (Vector3::from_iterator(floats(&poses[0]["position"]).into_iter().map(|m| m * 1000.0))
            - Vector3::new(500.0, 0.0, 300.0))
        .norm()
    );
}

/// A robot application that never subscribes to the setpoints: `connect` gives up after its timeout
/// and names what is missing, instead of streaming setpoints nobody receives.
#[test]
fn connect_without_a_setpoint_subscriber_fails_naming_it() {
    let master = RosMaster::start();
    let _standin = spawn_standin(&master, &["--subscribe-after-s", "600"]);
    let started = Instant::now();
    let error = match try_connect(&master, 1.0, 2.0) {
        Ok(_) => panic!("connected although nobody subscribes to the setpoints"),
        Err(e) => e.to_string(),
    };
    let waited_s = started.elapsed().as_secs_f64();
    assert!(
        error.contains(
            "a connection of /iiwa/iiwa_subscriber (subscriber_node) to /iiwa/command/CartesianPose"
        ),
        "{error}"
    );
    assert!(!error.contains("/iiwa/state/"), "the state did arrive: {error}");
    assert!(error.contains("has no connection"), "{error}");
    eprintln!("measured: gave up after {waited_s:.3} s: {error}");
    assert!((2.0..6.0).contains(&waited_s), "gave up after {waited_s:.3} s");
}

#[test]
fn stale_state_trips_the_watchdog_within_the_stated_time() {
    let master = RosMaster::start();
    let (mut standin, mut arm) = start(&master);
    let far = at(500.0, 0.0, 250.0);
    // Pressing with 3 N, moving slowly (50 mm at 10 mm/s): the stream is busy when the state stops.
    arm.command(&command(far, Some(3.0), 10.0)).unwrap();
    std::thread::sleep(Duration::from_millis(500));
    standin.send("stop_state");
    let detected_wall_s = wait_for("the watchdog", Duration::from_secs(5), || {
        match arm.latest_state() {
            Err(DeviceError::Timeout { waited_s, .. }) => Some((wall_s(), waited_s)),
            _ => None,
        }
    });
    std::thread::sleep(Duration::from_millis(400));
    let dump = standin.dump();
    let last_state_sent = dump["last_state_sent"].as_f64().unwrap();
    let latency_s = detected_wall_s.0 - last_state_sent;
    let limit_s = limits().max_state_age_s;
    let stated_s = limit_s + 1.0 / SETPOINT_RATE_HZ;
    eprintln!(
        "measured: watchdog latency {latency_s:.3} s after the last state (stated bound {stated_s:.3} s)"
    );
    // The bound of the module doc, plus 50 ms for transport and scheduling on a loaded 2-core machine.
    assert!(
        latency_s >= limit_s && latency_s <= stated_s + 0.05,
        "detected {latency_s:.3} s after the last state (limit {limit_s} s, stated {stated_s:.3} s)"
    );
    assert!(detected_wall_s.1 > limit_s);
    // The stream stopped: the last setpoint was re-sent once as the hold, nothing after it.
    let poses = events(&dump, "pose");
    let after_halt: Vec<_> = poses
        .iter()
        .filter(|p| p["t"].as_f64().unwrap() > detected_wall_s.0 + 0.05)
        .collect();
    assert!(
        after_halt.is_empty(),
        "{} setpoints after the halt",
        after_halt.len()
    );
    let n = poses.len();
    assert!(n >= 2);
    assert_eq!(
        floats(&poses[n - 1]["position"]),
        floats(&poses[n - 2]["position"]),
        "the hold re-sends the setpoint"
    );
    let z_mm = floats(&poses[n - 1]["position"])[2] * 1000.0;
    assert!(
        z_mm > 250.0 + 1.0,
        "halted short of the target, at z = {z_mm:.2} mm"
    );
    // ...and the force was released.
    let modes = events(&dump, "control_mode");
    let release = modes.last().unwrap();
    assert_eq!(release["control_mode"], 0);
    assert!(release["t"].as_f64().unwrap() > last_state_sent);

    // While the state is stale, commands are refused and nothing is published.
    match arm.command(&command(far, Some(3.0), 10.0)) {
        Err(DeviceError::Refused {
            violation: SafetyViolation::StaleState { .. },
            ..
        }) => {}
        other => panic!("a command on stale state: {other:?}"),
    }
    // State back: the next command reports the stop once, the one after resumes.
    standin.send("resume_state");
    wait_for("fresh state", Duration::from_secs(5), || {
        arm.latest_state().ok().flatten()
    });
    match arm.command(&command(far, None, 10.0)) {
        Err(DeviceError::SafetyStop { reason, .. }) => assert!(reason.contains("old"), "{reason}"),
        other => panic!("the stop was not reported: {other:?}"),
    }
    let published = events(&standin.dump(), "pose").len();
    assert_eq!(published, n);
    arm.command(&command(far, None, 10.0)).unwrap();
    wait_for("the stream to resume", Duration::from_secs(5), || {
        (events(&standin.dump(), "pose").len() > n).then_some(())
    });
    assert!(!arm.latest_state().unwrap().unwrap().value.halted);
}

/// The robot application crashes (SIGKILL, nothing unregistered) and is started again, as a new node
/// on new ports: the driver's state goes stale (the watchdog's `Timeout`, which the controller answers by
/// holding), the driver finds the new node through the master by itself (roslibrust re-subscribes on the
/// master's publisher update, retrying with backoff) within 10 s, reports the interruption once on the
/// next command, and the command after it reaches the new robot.
#[test]
fn a_crashed_and_restarted_robot_application_is_found_again_and_commanded() {
    let master = RosMaster::start();
    let (standin, mut arm) = start(&master);
    wait_for("the first state", Duration::from_secs(5), || {
        arm.latest_state().ok().flatten()
    });
    standin.crash();
    wait_for("the watchdog", Duration::from_secs(5), || {
        matches!(arm.latest_state(), Err(DeviceError::Timeout { .. })).then_some(())
    });
    let restarted_at = Instant::now();
    let gen_dir = master.scratch().join("gen");
    let args: Vec<String> = vec![
        "--gen-dir".into(),
        gen_dir.display().to_string(),
        "--rate-hz".into(),
        "100".into(),
    ];
    let mut standin = StandIn::spawn(&master, "iiwa_standin.py", &args);
    let state = wait_for("state from the restarted robot", Duration::from_secs(10), || {
        arm.latest_state().ok().flatten()
    });
    eprintln!(
        "measured: state again {:.2} s after the restarted robot application started",
        restarted_at.elapsed().as_secs_f64()
    );
    let start_mm = state.value.base_from_probe.translation.vector;
    assert!(
        (start_mm - Vector3::new(500.0, 0.0, 300.0)).norm() < 0.5,
        "{start_mm:?}"
    );
    let target = at(500.0, 0.0, 290.0);
    match arm.command(&command(target, None, 20.0)) {
        Err(DeviceError::SafetyStop { reason, .. }) => assert!(reason.contains("old"), "{reason}"),
        other => panic!("the interruption was not reported: {other:?}"),
    }
    arm.command(&command(target, None, 20.0)).unwrap();
    wait_until_at(&mut arm, &target, Duration::from_secs(10));
    assert!(
        !events(&standin.dump(), "pose").is_empty(),
        "the restarted robot received no setpoint"
    );
}

#[test]
fn a_measured_overload_halts_and_is_reported() {
    let master = RosMaster::start();
    let (mut standin, mut arm) = start(&master);
    arm.command(&command(at(500.0, 0.0, 280.0), Some(4.0), 10.0))
        .unwrap();
    std::thread::sleep(Duration::from_millis(300));
    standin.send("force 40");
    let halted = wait_for("the overload halt", Duration::from_secs(5), || {
        let s = arm.latest_state().ok().flatten()?;
        s.value.halted.then_some(s)
    });
    assert!(halted.value.wrench.force_n.norm() > limits().max_force_n);
    match arm.command(&command(at(500.0, 0.0, 300.0), None, 10.0)) {
        Err(DeviceError::SafetyStop { reason, .. }) => assert!(reason.contains("40.0 N"), "{reason}"),
        other => panic!("the overload was not reported: {other:?}"),
    }
    std::thread::sleep(Duration::from_millis(300));
    let dump = standin.dump();
    assert_eq!(
        events(&dump, "control_mode").last().unwrap()["control_mode"],
        0,
        "force released"
    );
    // Retract in position control once the overload is gone.
    standin.send("clear_force");
    std::thread::sleep(Duration::from_millis(100));
    let retract = at(500.0, 0.0, 300.0);
    arm.command(&command(retract, None, 40.0)).unwrap();
    wait_until_at(&mut arm, &retract, Duration::from_secs(10));
}

/// `iiwa_stack` publishes KUKA's external wrench unchanged, and whether pressing reads + or - along the
/// probe axis is KUKA's convention, not settled by the sources: with a robot that publishes the reaction
/// (`--wrench-sign -1`), `force_sign = 1` passes the negative reading on (for the controller's check to
/// catch), and `force_sign = -1` turns it into the force the probe exerts, torques included.
#[test]
fn the_force_sign_turns_a_reaction_reading_into_the_pressing_force() {
    let master = RosMaster::start();
    let pressed = at(500.0, 0.0, 295.0);
    let contact_force_z = |arm: &mut RosIiwa| {
        arm.command(&command(pressed, Some(5.0), 20.0)).unwrap();
        wait_until_at(arm, &pressed, Duration::from_secs(10));
        wait_for("the contact force", Duration::from_secs(5), || {
            let s = arm.latest_state().ok().flatten()?;
            let z = s.value.wrench.force_n.z;
            (z.abs() > 4.0).then_some(z)
        })
    };
    let (standin, mut as_published) = start_with(&master, &["--wrench-sign", "-1"], 1.0);
    let raw = contact_force_z(&mut as_published);
    assert!(
        (raw + 5.0).abs() < 1e-9,
        "force_sign = 1 keeps the robot's -5 N: {raw}"
    );
    as_published.stop().unwrap();
    drop(as_published);
    let mut corrected = connect_driver(&master, -1.0);
    let z = contact_force_z(&mut corrected);
    assert!(
        (z - 5.0).abs() < 1e-9,
        "force_sign = -1 reads the pressing +5 N: {z}"
    );
    drop(standin);
}

/// `iiwa_stack` restarts SmartServo when the control mode changes: the new motion starts where the robot
/// is and drops the destination it had. A robot that lags behind the setpoints (here SmartServo at
/// 0.1 x 0.2 m/s = 20 mm/s against a 40 mm/s stream) would stop short when the force mode is switched on
/// after the last setpoint was sent, unless the driver re-sends it; it does, so the target is reached.
#[test]
fn a_mode_change_restart_does_not_leave_a_lagging_robot_short_of_its_target() {
    let master = RosMaster::start();
    let (mut standin, mut arm) = start_with(&master, &["--full-speed-m-s", "0.2", "--switch-ms", "50"], 1.0);
    let target = at(500.0, 0.0, 240.0);
    arm.command(&command(target, None, 40.0)).unwrap();
    // 60 mm at 40 mm/s: the stream has sent its last setpoint after 1.5 s, the robot is ~30 mm behind.
    let last_sent = wait_for("the stream to reach the target", Duration::from_secs(5), || {
        let dump = standin.dump();
        let poses = events(&dump, "pose");
        let last = poses.last()?;
        ((floats(&last["position"])[2] - 0.24).abs() < 1e-9).then(|| last["t"].as_f64().unwrap())
    });
    let lagging = arm.latest_state().unwrap().unwrap().value.base_from_probe;
    let behind_mm = lagging.translation.z - 240.0;
    assert!(
        behind_mm > 3.0,
        "the robot lags the stream: {behind_mm:.2} mm behind"
    );
    arm.command(&command(target, Some(3.0), 40.0)).unwrap();
    let reached = wait_until_at(&mut arm, &target, Duration::from_secs(10));
    assert!((reached.z - 240.0).abs() < 0.01);
    let dump = standin.dump();
    let restart = events(&dump, "restart")
        .into_iter()
        .find(|e| e["reason"].as_str().is_some_and(|r| r.contains("-> 3")))
        .expect("the stand-in restarted its motion on the switch to DESIRED_FORCE");
    let restart_t = restart["t"].as_f64().unwrap();
    assert!(restart_t > last_sent);
    let resent = events(&dump, "pose")
        .into_iter()
        .filter(|p| p["t"].as_f64().unwrap() > restart_t)
        .count();
    assert!(resent >= 1, "the driver re-sent its setpoint after the restart");
}
