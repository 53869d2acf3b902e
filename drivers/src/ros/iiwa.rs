//! The KUKA LBR iiwa through `iiwa_stack` (`ROSSmartServo` on the robot controller), as a [`RobotArm`].
//!
//! ```text
//!   marus (mm)                                     iiwa_stack (metres)
//!   command(base_from_probe, force, speed) --> setpoint stream --> /iiwa/command/CartesianPose (PoseStamped)
//!   force Some(f) / None                     --> /iiwa/configuration/ConfigureControlMode (DESIRED_FORCE / POSITION)
//!   latest_state() <-- /iiwa/state/CartesianPose (pose of the endpoint frame) + /iiwa/state/CartesianWrench
//! ```
//!
//! The robot's endpoint frame must be the probe (tool) frame, its force axis pointing into the tissue
//! (`force_mode.probe_axis`, tool z by default): the measured pose is then `base_from_probe` and the
//! wrench is in the probe frame, multiplied by `force_sign` so that pressing reads positive (the sign
//! `iiwa_stack` publishes is KUKA's and is checked by the controller during every descent).
//!
//! What bounds the probe's speed. `command/CartesianPose` is executed by `iiwa_stack` as a SmartServo
//! motion (joint space; `ROSSmartServo`'s Cartesian-pose callback hands it to `SmartServo`'s runtime).
//! Its `setSmartServoLinLimits` service only configures `SmartServoLIN` (`command/CartesianPoseLin`), so
//! the robot applies no Cartesian speed limit to marus's motion. The bounds are:
//! - **marus (the documented Cartesian bound):** the setpoint stream. Each setpoint is at most
//!   `speed x dt` (translation) and `max_rotation_speed_deg_s x dt` (rotation) from the previous one,
//!   where `speed = min(command speed, envelope max_speed_mm_s)` and `dt` is the time between the two
//!   setpoints' header stamps (at most two stream periods, so a stalled stream never leaps). The
//!   commanded tool speed, distance over stamp difference, therefore never exceeds the envelope. A
//!   setpoint nobody receives is lost, so the stream does not advance while `iiwa_stack`'s subscriber
//!   node holds no connection to the setpoint topic (asked of the ROS master and that node every
//!   100 ms, [`BusProbe`]; `connect` waits for it), and for the first five periods after the connection
//!   shows it repeats the setpoint in place: the messages a just-connected subscriber may still lose
//!   are holds, and the first one it receives is within a step of its pose.
//! - **the robot:** SmartServo's relative joint velocity and acceleration (`setSmartServoLimits`, sent
//!   by `connect`; `iiwa_stack`'s default 0.5 is lowered to `joint_relative_velocity`), a joint-space
//!   cap only; in `DESIRED_FORCE`, the impedance mode's `max_cartesian_velocity` and
//!   `max_control_force` (the envelope's numbers) and `max_path_deviation`.
//!
//! SmartServo follows the newest setpoint, so the probe moves at the setpoints' speed once it has caught
//! up; it can lag behind them, never run ahead. `iiwa_stack` restarts the SmartServo motion when the
//! control mode changes (`ControlModeHandler`: the new motion starts at the measured pose and the old
//! destination is dropped), so after every mode change the stream re-sends its current setpoint.
//!
//! Safety, on this side of the wire (the controller checks the same envelope):
//! - before the first motion, `connect` lowers SmartServo's joint speed limits and switches to
//!   `POSITION_CONTROL`; a failing call fails `connect`;
//! - a command outside the envelope (force, speed, workspace, NaN) is refused, nothing is published;
//! - the robot never gets a far target: the setpoint stream above walks toward it ([`step_toward`]);
//! - a watchdog on every tick of that stream: no pose or wrench for longer than `max_state_age_s`, or a
//!   measured force over `max_force_n`, halts the stream (the last setpoint is re-sent: the robot holds
//!   within one step), switches to `POSITION_CONTROL`, and is reported: `latest_state` answers
//!   [`DeviceError::Timeout`] while the state is stale, the next `command` is refused while the state is
//!   stale and otherwise answers [`DeviceError::SafetyStop`] once; the command after that resumes.
//!   Detection time is at most `max_state_age_s + 1 / setpoint_rate_hz`.
//!
//! [`step_toward`]: super::setpoint::step_toward

use std::sync::{Arc, Mutex, MutexGuard};
use std::time::Duration;

use nalgebra::{Isometry3, Quaternion, Translation3, UnitQuaternion, Vector3};
use roslibrust::ros1::{Publisher, Subscriber};

use super::bus::{BusProbe, Reception};
use super::config::RosIiwaConfig;
use super::msgs::{geometry_msgs, iiwa_msgs, std_msgs};
use super::node::{RosNode, call_service_async, disconnected, protocol};
use super::setpoint::step_toward;
use super::time::{StampMapper, ros_time_s, to_ros_time, wall_clock_unix_s};
use crate::device::{
    Clock, ControlMode, DeviceError, RobotArm, RobotCommand, RobotState, SafetyLimits, SafetyViolation,
    Stamped, Wrench,
};

const MM_PER_M: f64 = 1000.0;
/// Stream periods after `iiwa_stack`'s connection first shows during which the setpoint is repeated in
/// place: rospy lists a connection just before its link is up, rosjava just before the TCPROS header
/// exchange.
const LISTENER_SETTLE_PERIODS: f64 = 5.0;
/// How often the driver asks whether `iiwa_stack` is connected to the setpoint topic ([`BusProbe`]).
const LISTENER_POLL: Duration = Duration::from_millis(100);

/// A measurement with the system-clock time it was taken (header) and received.
#[derive(Debug, Clone, Copy)]
struct Received<T> {
    value: T,
    time_s: f64,
    receipt_s: f64,
}

/// Why the stream sends its current setpoint again.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum PendingSend {
    /// After a halt: the robot holds there (within one step), and the force is released.
    Hold,
    /// `iiwa_stack` restarted SmartServo (a mode change, new joint limits) and dropped its destination.
    Resend,
}

#[derive(Debug, Default)]
struct IiwaShared {
    pose: Option<Received<Isometry3<f64>>>,
    wrench: Option<Received<Wrench>>,
    /// The contact force `iiwa_stack` is holding (`None` = position control).
    active_force_n: Option<f64>,
    /// The last published setpoint, mm.
    setpoint: Option<Isometry3<f64>>,
    /// Where the stream is heading, mm.
    target: Option<Isometry3<f64>>,
    speed_mm_s: f64,
    halted: bool,
    /// A setpoint the stream must send again on its next tick.
    pending: Option<PendingSend>,
    /// The wall-clock (Unix) time stamped on the last published setpoint, s.
    last_published_wall_s: Option<f64>,
    /// Whether `iiwa_stack`'s subscriber held a connection to the setpoint topic at the last check.
    robot_listening: bool,
    /// Why the last check found no connection, or could not tell (the master unreachable: the answer
    /// before it stands meanwhile), for `connect`'s error.
    listener_check_note: Option<String>,
    /// When `iiwa_stack` was last seen to connect to the setpoint topic (wall clock, s); `None` while
    /// nobody listens.
    listener_since_wall_s: Option<f64>,
    /// The watchdog saw stale state and has not been re-armed by a command.
    watchdog_fired: bool,
    /// A stop the controller has not been told about yet (answered once by `command`).
    unreported_stop: Option<String>,
    /// Messages that could not be used (non-finite poses, decode errors), newest last, at most 16.
    rejected: Vec<String>,
    seq: u32,
}

impl IiwaShared {
    fn note_rejected(&mut self, what: String) {
        if self.rejected.len() == 16 {
            self.rejected.remove(0);
        }
        self.rejected.push(what);
    }

    /// Age of the older of the two state streams at `now_s` (receipt times), or `None` before both.
    fn state_age_s(&self, now_s: f64) -> Option<f64> {
        let pose = self.pose.as_ref()?;
        let wrench = self.wrench.as_ref()?;
        Some(now_s - pose.receipt_s.min(wrench.receipt_s))
    }
}

/// The iiwa driver (see the module doc).
pub struct RosIiwa {
    name: String,
    config: RosIiwaConfig,
    limits: SafetyLimits,
    clock: Arc<dyn Clock>,
    shared: Arc<Mutex<IiwaShared>>,
    stamps: Arc<StampMapper>,
    tasks: Vec<tokio::task::JoinHandle<()>>,
    // Declared last: dropped after the tasks are aborted.
    node: RosNode,
}

fn lock(shared: &Mutex<IiwaShared>) -> MutexGuard<'_, IiwaShared> {
    // A panicking task cannot leave the plain-data state inconsistent; keep going with it.
    shared.lock().unwrap_or_else(std::sync::PoisonError::into_inner)
}

/// The pose message of `base_from_probe` (mm) in metres.
pub(crate) fn pose_to_ros(base_from_probe: &Isometry3<f64>) -> geometry_msgs::Pose {
    let t = base_from_probe.translation.vector / MM_PER_M;
    let q = base_from_probe.rotation.quaternion();
    geometry_msgs::Pose {
        position: geometry_msgs::Point {
            x: t.x,
            y: t.y,
            z: t.z,
        },
        orientation: geometry_msgs::Quaternion {
            x: q.i,
            y: q.j,
            z: q.k,
            w: q.w,
        },
    }
}

/// A pose message (metres) as an isometry in mm; `None` for non-finite numbers or a degenerate quaternion.
pub(crate) fn pose_from_ros(pose: &geometry_msgs::Pose) -> Option<Isometry3<f64>> {
    let p = &pose.position;
    let o = &pose.orientation;
    let q = Quaternion::new(o.w, o.x, o.y, o.z);
    let finite = [p.x, p.y, p.z, o.x, o.y, o.z, o.w].iter().all(|v| v.is_finite());
    if !finite || (q.norm() - 1.0).abs() > 0.1 {
        return None;
    }
    Some(Isometry3::from_parts(
        Translation3::new(p.x * MM_PER_M, p.y * MM_PER_M, p.z * MM_PER_M),
        UnitQuaternion::from_quaternion(q),
    ))
}

fn cartesian_quantity(xyz: [f64; 3], abc: [f64; 3]) -> iiwa_msgs::CartesianQuantity {
    iiwa_msgs::CartesianQuantity {
        x: xyz[0] as f32,
        y: xyz[1] as f32,
        z: xyz[2] as f32,
        a: abc[0] as f32,
        b: abc[1] as f32,
        c: abc[2] as f32,
    }
}

/// The `ConfigureControlMode` request that holds `force_n` along the probe axis, with the limits of
/// `config.force_mode` and the envelope's speed (mm/s, rad/s) and force caps.
pub fn desired_force_request(
    force_n: f64,
    config: &RosIiwaConfig,
    limits: &SafetyLimits,
) -> iiwa_msgs::ConfigureControlModeRequest {
    let f = &config.force_mode;
    let rotation_speed_rad_s = config.max_rotation_speed_deg_s.to_radians();
    iiwa_msgs::ConfigureControlModeRequest {
        control_mode: iiwa_msgs::ControlMode::DESIRED_FORCE,
        desired_force: iiwa_msgs::DesiredForceControlMode {
            cartesian_dof: f.probe_axis.dof(),
            desired_force: force_n,
            desired_stiffness: f.stiffness_n_per_m,
        },
        limits: iiwa_msgs::CartesianControlModeLimits {
            max_path_deviation: cartesian_quantity(
                f.max_path_deviation_mm,
                f.max_path_deviation_deg.map(f64::to_radians),
            ),
            max_control_force: cartesian_quantity([limits.max_force_n; 3], f.max_control_torque_nm),
            max_control_force_stop: f.stop_on_max_control_force,
            max_cartesian_velocity: cartesian_quantity([limits.max_speed_mm_s; 3], [rotation_speed_rad_s; 3]),
        },
        ..Default::default()
    }
}

/// The `ConfigureControlMode` request back to stiff position control.
pub fn position_control_request() -> iiwa_msgs::ConfigureControlModeRequest {
    iiwa_msgs::ConfigureControlModeRequest {
        control_mode: iiwa_msgs::ControlMode::POSITION_CONTROL,
        ..Default::default()
    }
}

/// The wrench the probe exerts, from `iiwa_stack`'s reading and the configured `force_sign`: the reaction
/// on the robot is the exact opposite of the action on the tissue, force and torque alike, so a sign
/// convention flips the whole wrench.
fn wrench_from_ros(w: &geometry_msgs::Wrench, force_sign: f64) -> Option<Wrench> {
    let wrench = Wrench {
        force_n: Vector3::new(w.force.x, w.force.y, w.force.z) * force_sign,
        torque_nm: Vector3::new(w.torque.x, w.torque.y, w.torque.z) * force_sign,
    };
    (wrench
        .force_n
        .iter()
        .chain(wrench.torque_nm.iter())
        .all(|v| v.is_finite()))
    .then_some(wrench)
}

impl RosIiwa {
    /// Connects to `iiwa_stack`: registers with the master, subscribes to the state, advertises the
    /// setpoint topic, waits for the first pose and wrench and for the robot to subscribe, lowers
    /// SmartServo's joint speed limits and selects `POSITION_CONTROL`. Fails on anything missing.
    pub fn connect(
        config: RosIiwaConfig,
        limits: SafetyLimits,
        clock: Arc<dyn Clock>,
    ) -> Result<Self, DeviceError> {
        let name = format!("iiwa ({})", config.namespace);
        config.validate().map_err(|e| protocol(&name, e.to_string()))?;
        let node = RosNode::connect(
            &name,
            &config.master_uri,
            &config.node_name,
            config.connect_timeout_s,
        )?;
        let shared = Arc::new(Mutex::new(IiwaShared::default()));
        let stamps = Arc::new(StampMapper::new(config.time_source));

        let pose_sub: Subscriber<iiwa_msgs::CartesianPose> =
            node.subscribe(&config.resolve(&config.state_pose_topic), 4)?;
        let wrench_sub: Subscriber<iiwa_msgs::CartesianWrench> =
            node.subscribe(&config.resolve(&config.state_wrench_topic), 4)?;
        let publisher: Publisher<geometry_msgs::PoseStamped> =
            node.advertise(&config.resolve(&config.command_topic), 8)?;
        let mut driver = Self {
            name,
            config,
            limits,
            clock,
            shared,
            stamps,
            tasks: Vec::new(),
            node,
        };
        driver.spawn_state_listeners(pose_sub, wrench_sub);
        driver.spawn_listener_watch()?;
        driver.wait_until_ready()?;
        driver.lower_joint_speed_limits()?;
        driver.configure_mode(None)?;
        {
            let mut s = lock(&driver.shared);
            s.setpoint = s.pose.map(|p| p.value);
            s.speed_mm_s = driver.limits.max_speed_mm_s;
        }
        driver.spawn_setpoint_stream(publisher);
        Ok(driver)
    }

    fn spawn_state_listeners(
        &mut self,
        mut pose_sub: Subscriber<iiwa_msgs::CartesianPose>,
        mut wrench_sub: Subscriber<iiwa_msgs::CartesianWrench>,
    ) {
        let (shared, clock, stamps) = (self.shared.clone(), self.clock.clone(), self.stamps.clone());
        self.tasks.push(self.node.spawn(async move {
            while let Some(received) = pose_sub.next().await {
                let receipt_s = clock.now_s();
                let wall_s = wall_clock_unix_s();
                let mut s = lock(&shared);
                match received {
                    Ok(msg) => {
                        let stamp = &msg.poseStamped.header.stamp;
                        let time_s =
                            stamps.to_system_s(ros_time_s(stamp.secs, stamp.nsecs), receipt_s, wall_s);
                        match pose_from_ros(&msg.poseStamped.pose) {
                            Some(value) => {
                                s.pose = Some(Received {
                                    value,
                                    time_s,
                                    receipt_s,
                                });
                            }
                            None => s.note_rejected(format!(
                                "state pose with bad numbers: {:?}",
                                msg.poseStamped.pose
                            )),
                        }
                    }
                    Err(e) => s.note_rejected(format!("state pose: {e}")),
                }
            }
        }));
        let (shared, clock, stamps) = (self.shared.clone(), self.clock.clone(), self.stamps.clone());
        let force_sign = self.config.force_sign;
        self.tasks.push(self.node.spawn(async move {
            while let Some(received) = wrench_sub.next().await {
                let receipt_s = clock.now_s();
                let wall_s = wall_clock_unix_s();
                let mut s = lock(&shared);
                match received {
                    Ok(msg) => {
                        let stamp = &msg.header.stamp;
                        let time_s =
                            stamps.to_system_s(ros_time_s(stamp.secs, stamp.nsecs), receipt_s, wall_s);
                        match wrench_from_ros(&msg.wrench, force_sign) {
                            Some(value) => {
                                s.wrench = Some(Received {
                                    value,
                                    time_s,
                                    receipt_s,
                                });
                            }
                            None => s.note_rejected(format!("wrench with bad numbers: {:?}", msg.wrench)),
                        }
                    }
                    Err(e) => s.note_rejected(format!("wrench: {e}")),
                }
            }
        }));
    }

    /// Watches, for as long as the driver lives, whether `iiwa_stack`'s subscriber node
    /// (`subscriber_node`) is connected to the setpoint topic ([`BusProbe`]): a setpoint published while
    /// it is not is lost.
    fn spawn_listener_watch(&mut self) -> Result<(), DeviceError> {
        let own_uri = self
            .node
            .block_on(self.node.handle.get_client_uri())
            .map_err(|e| disconnected(&self.name, format!("this node's own URI: {e}")))?;
        let caller_id = format!("/{}", self.config.node_name.trim_start_matches('/'));
        let probe = BusProbe::new(&self.config.master_uri, &caller_id, &own_uri)
            .map_err(|e| disconnected(&self.name, e))?;
        let topic = self.config.resolve(&self.config.command_topic);
        let subscriber = self.config.resolve(&self.config.subscriber_node);
        let shared = self.shared.clone();
        self.tasks.push(self.node.spawn(async move {
            loop {
                let answer = probe.receives(&subscriber, &topic).await;
                {
                    let mut s = lock(&shared);
                    // An answer the master could not give (unreachable for a moment) says nothing about
                    // the robot's link, which does not go through the master: the last answer stands.
                    match answer {
                        Reception::Connected => {
                            s.robot_listening = true;
                            s.listener_check_note = None;
                        }
                        Reception::NotConnected(why) => {
                            s.robot_listening = false;
                            s.listener_check_note = Some(why);
                        }
                        Reception::Unknown(why) => s.listener_check_note = Some(why),
                    }
                }
                tokio::time::sleep(LISTENER_POLL).await;
            }
        }));
        Ok(())
    }

    fn wait_until_ready(&self) -> Result<(), DeviceError> {
        let deadline = std::time::Instant::now() + Duration::from_secs_f64(self.config.connect_timeout_s);
        loop {
            let (has_pose, has_wrench, subscribed, note) = {
                let s = lock(&self.shared);
                (
                    s.pose.is_some(),
                    s.wrench.is_some(),
                    s.robot_listening,
                    s.listener_check_note.clone(),
                )
            };
            if has_pose && has_wrench && subscribed {
                return Ok(());
            }
            if std::time::Instant::now() >= deadline {
                let mut missing = Vec::new();
                if !has_pose {
                    missing.push(self.config.resolve(&self.config.state_pose_topic));
                }
                if !has_wrench {
                    missing.push(self.config.resolve(&self.config.state_wrench_topic));
                }
                if !subscribed {
                    let why = note.map(|e| format!(" ({e})")).unwrap_or_default();
                    missing.push(format!(
                        "a connection of {} (subscriber_node) to {}{why}",
                        self.config.resolve(&self.config.subscriber_node),
                        self.config.resolve(&self.config.command_topic)
                    ));
                }
                return Err(disconnected(
                    &self.name,
                    format!(
                        "nothing from the robot within {:.1} s (missing: {})",
                        self.config.connect_timeout_s,
                        missing.join(", ")
                    ),
                ));
            }
            std::thread::sleep(Duration::from_millis(10));
        }
    }

    /// SmartServo's relative joint velocity and acceleration: the robot's own (joint-space) speed cap for
    /// the motion marus commands.
    fn lower_joint_speed_limits(&self) -> Result<(), DeviceError> {
        let joint = iiwa_msgs::SetSmartServoJointSpeedLimitsRequest {
            joint_relative_velocity: self.config.joint_relative_velocity,
            joint_relative_acceleration: self.config.joint_relative_acceleration,
            // iiwa_stack applies only values > 0: -1 leaves KUKA's default joint acceleration override.
            override_joint_acceleration: -1.0,
        };
        let service = self.config.resolve(&self.config.joint_speed_limits_service);
        let answer = self
            .node
            .call_service::<iiwa_msgs::SetSmartServoJointSpeedLimits>(
                &service,
                &joint,
                self.config.service_timeout_s,
            )?;
        if !answer.success {
            return Err(protocol(
                &self.name,
                format!("{service} refused: {}", answer.error),
            ));
        }
        // The call restarts the SmartServo motion on the robot (its destination is dropped).
        lock(&self.shared).pending = Some(PendingSend::Resend);
        Ok(())
    }

    /// Switches `iiwa_stack` to `DESIRED_FORCE` with `force_n`, or to `POSITION_CONTROL` for `None`.
    fn configure_mode(&self, force_n: Option<f64>) -> Result<(), DeviceError> {
        let request = match force_n {
            Some(f) => desired_force_request(f, &self.config, &self.limits),
            None => position_control_request(),
        };
        let service = self.config.resolve(&self.config.control_mode_service);
        let answer = self.node.call_service::<iiwa_msgs::ConfigureControlMode>(
            &service,
            &request,
            self.config.service_timeout_s,
        )?;
        if !answer.success {
            return Err(protocol(
                &self.name,
                format!("{service} refused: {}", answer.error),
            ));
        }
        let mut s = lock(&self.shared);
        if s.active_force_n.is_some() != force_n.is_some() {
            // A change of control-mode class restarts iiwa_stack's SmartServo motion from the measured
            // pose and drops its destination; a new force in the same mode only changes its settings.
            s.pending = Some(PendingSend::Resend);
        }
        s.active_force_n = force_n;
        Ok(())
    }

    fn spawn_setpoint_stream(&mut self, publisher: Publisher<geometry_msgs::PoseStamped>) {
        let shared = self.shared.clone();
        let clock = self.clock.clone();
        let limits = self.limits.clone();
        let period_s = 1.0 / self.config.setpoint_rate_hz;
        let max_rotation_rad_s = self.config.max_rotation_speed_deg_s.to_radians();
        let frame_id = self.config.base_frame_id.clone();
        let node_handle = self.node.handle.clone();
        let device = self.name.clone();
        let service = self.config.resolve(&self.config.control_mode_service);
        let service_timeout_s = self.config.service_timeout_s;
        let runtime = self.node.runtime_handle();
        self.tasks.push(self.node.spawn(async move {
            let mut ticks = tokio::time::interval(Duration::from_secs_f64(period_s));
            ticks.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Delay);
            loop {
                ticks.tick().await;
                let now_s = clock.now_s();
                // The setpoint's header stamp, and the time its step is computed from: the step over the
                // stamp difference is the commanded speed, capped below.
                let wall_s = wall_clock_unix_s();
                // A setpoint published while iiwa_stack's subscriber node is not (yet) connected is
                // lost, and the first one it then receives would be several steps from its pose: the
                // stream holds still (the setpoint does not advance) until that node is connected.
                let (to_publish, release_force) = {
                    let mut s = lock(&shared);
                    watchdog(&mut s, &limits, now_s);
                    if !s.robot_listening {
                        s.listener_since_wall_s = None;
                        continue;
                    }
                    // A subscriber whose connection shows may still lose the first messages (its link
                    // or header exchange is not quite done): for the first periods the stream repeats the
                    // setpoint in place, so whatever is lost is a hold, never a step.
                    let since = *s.listener_since_wall_s.get_or_insert(wall_s);
                    let settling = wall_s - since < LISTENER_SETTLE_PERIODS * period_s;
                    let mut release_force = false;
                    let to_publish = if s.halted {
                        if s.pending == Some(PendingSend::Hold) {
                            s.pending = None;
                            release_force = s.active_force_n.is_some();
                            s.setpoint
                        } else {
                            None
                        }
                    } else {
                        // Never more than two periods' worth at once: after a stall the stream resumes
                        // at its speed instead of leaping to where it would have been.
                        let dt_s = s
                            .last_published_wall_s
                            .map_or(period_s, |t| (wall_s - t).clamp(0.0, 2.0 * period_s));
                        match (s.setpoint, s.target) {
                            (Some(setpoint), _) if settling => Some(setpoint),
                            (Some(setpoint), Some(target)) if setpoint != target => {
                                let max_step_mm = s.speed_mm_s.max(0.0) * dt_s;
                                let max_step_rad = max_rotation_rad_s * dt_s;
                                let next = step_toward(&setpoint, &target, max_step_mm, max_step_rad);
                                s.setpoint = Some(next);
                                Some(next)
                            }
                            (Some(setpoint), _) if s.pending == Some(PendingSend::Resend) => Some(setpoint),
                            _ => None,
                        }
                    };
                    let seq = s.seq;
                    if to_publish.is_some() {
                        s.seq = s.seq.wrapping_add(1);
                        if s.pending == Some(PendingSend::Resend) {
                            s.pending = None;
                        }
                        s.last_published_wall_s = Some(wall_s);
                    }
                    (to_publish.map(|pose| (pose, seq)), release_force)
                };
                if let Some((pose, seq)) = to_publish {
                    let (secs, nsecs) = to_ros_time(wall_s);
                    let message = geometry_msgs::PoseStamped {
                        header: std_msgs::Header {
                            seq,
                            stamp: roslibrust::codegen::integral_types::Time { secs, nsecs },
                            frame_id: frame_id.clone(),
                        },
                        pose: pose_to_ros(&pose),
                    };
                    if let Err(e) = publisher.publish(&message).await {
                        lock(&shared).note_rejected(format!("cannot publish a setpoint: {e}"));
                    }
                }
                if release_force {
                    let (shared, handle, device, service) = (
                        shared.clone(),
                        node_handle.clone(),
                        device.clone(),
                        service.clone(),
                    );
                    runtime.spawn(async move {
                        let answer = call_service_async::<iiwa_msgs::ConfigureControlMode>(
                            handle,
                            device,
                            service,
                            position_control_request(),
                            service_timeout_s,
                        )
                        .await;
                        let mut s = lock(&shared);
                        match answer {
                            Ok(a) if a.success => s.active_force_n = None,
                            Ok(a) => {
                                s.note_rejected(format!(
                                    "POSITION_CONTROL after a halt refused: {}",
                                    a.error
                                ));
                            }
                            Err(e) => s.note_rejected(format!("POSITION_CONTROL after a halt failed: {e}")),
                        }
                    });
                }
            }
        }));
    }

    /// Messages from the robot that were rejected (bad numbers, decode errors), newest last.
    pub fn rejected_messages(&self) -> Vec<String> {
        lock(&self.shared).rejected.clone()
    }

    /// How many state stamps were replaced by their receipt time (device clock not synchronised).
    pub fn unsynchronised_stamps(&self) -> u64 {
        self.stamps.fallbacks()
    }
}

/// The watchdog of one stream tick: stale state or an over-cap measured force halts the stream.
fn watchdog(s: &mut IiwaShared, limits: &SafetyLimits, now_s: f64) {
    if s.halted {
        return;
    }
    let Some(age_s) = s.state_age_s(now_s) else {
        return;
    };
    let reason = if age_s > limits.max_state_age_s {
        s.watchdog_fired = true;
        Some(
            SafetyViolation::StaleState {
                age_s,
                limit_s: limits.max_state_age_s,
            }
            .to_string(),
        )
    } else {
        let force_n = s.wrench.map_or(0.0, |w| w.value.force_n.norm());
        (force_n > limits.max_force_n).then(|| {
            SafetyViolation::Force {
                force_n,
                limit_n: limits.max_force_n,
            }
            .to_string()
        })
    };
    if let Some(reason) = reason {
        s.halted = true;
        s.pending = Some(PendingSend::Hold);
        s.target = None;
        s.unreported_stop = Some(reason);
    }
}

impl RobotArm for RosIiwa {
    fn name(&self) -> &str {
        &self.name
    }

    fn command(&mut self, command: &RobotCommand) -> Result<(), DeviceError> {
        self.limits
            .check_command(command)
            .map_err(|violation| DeviceError::Refused {
                device: self.name.clone(),
                violation,
            })?;
        let now_s = self.clock.now_s();
        let mode_change = {
            let mut s = lock(&self.shared);
            let age_s = s.state_age_s(now_s).unwrap_or(f64::INFINITY);
            if age_s > self.limits.max_state_age_s {
                return Err(DeviceError::Refused {
                    device: self.name.clone(),
                    violation: SafetyViolation::StaleState {
                        age_s,
                        limit_s: self.limits.max_state_age_s,
                    },
                });
            }
            if let Some(reason) = s.unreported_stop.take() {
                return Err(DeviceError::SafetyStop {
                    device: self.name.clone(),
                    reason,
                });
            }
            (s.active_force_n != command.contact_force_n).then_some(command.contact_force_n)
        };
        if let Some(force_n) = mode_change {
            self.configure_mode(force_n)?;
        }
        let mut s = lock(&self.shared);
        s.target = Some(command.base_from_probe);
        s.speed_mm_s = command.max_speed_mm_s.min(self.limits.max_speed_mm_s);
        s.halted = false;
        if s.pending == Some(PendingSend::Hold) {
            s.pending = None;
        }
        s.watchdog_fired = false;
        Ok(())
    }

    fn latest_state(&mut self) -> Result<Option<Stamped<RobotState>>, DeviceError> {
        let now_s = self.clock.now_s();
        let s = lock(&self.shared);
        let (Some(pose), Some(wrench)) = (s.pose, s.wrench) else {
            return Ok(None);
        };
        if s.watchdog_fired
            && let Some(age_s) = s.state_age_s(now_s)
            && age_s > self.limits.max_state_age_s
        {
            return Err(DeviceError::Timeout {
                device: self.name.clone(),
                waited_s: age_s,
            });
        }
        Ok(Some(Stamped::new(
            pose.time_s,
            RobotState {
                base_from_probe: pose.value,
                wrench: wrench.value,
                mode: if s.active_force_n.is_some() {
                    ControlMode::DesiredForce
                } else {
                    ControlMode::Position
                },
                halted: s.halted,
            },
        )))
    }

    fn stop(&mut self) -> Result<(), DeviceError> {
        let release_force = {
            let mut s = lock(&self.shared);
            s.halted = true;
            s.pending = Some(PendingSend::Hold);
            s.target = None;
            s.active_force_n.is_some()
        };
        if release_force {
            self.configure_mode(None)?;
        }
        Ok(())
    }
}

impl Drop for RosIiwa {
    fn drop(&mut self) {
        for task in &self.tasks {
            task.abort();
        }
    }
}

#[cfg(test)]
#[allow(clippy::float_cmp)] // values pass through unchanged: exact equality is the claim
mod tests {
    use super::*;

    fn limits() -> SafetyLimits {
        SafetyLimits {
            max_force_n: 12.0,
            max_speed_mm_s: 30.0,
            workspace_min_mm: [300.0, -300.0, 0.0],
            workspace_max_mm: [800.0, 300.0, 600.0],
            max_state_age_s: 0.1,
        }
    }

    #[test]
    fn poses_cross_the_boundary_in_metres_and_come_back_in_mm() {
        let pose = Isometry3::from_parts(
            Translation3::new(512.5, -20.25, 301.0),
            UnitQuaternion::from_euler_angles(3.1, 0.2, -0.4),
        );
        let ros = pose_to_ros(&pose);
        assert!((ros.position.x - 0.5125).abs() < 1e-12);
        assert!((ros.position.y + 0.020_25).abs() < 1e-12);
        assert!((ros.position.z - 0.301).abs() < 1e-12);
        let back = pose_from_ros(&ros).expect("a valid pose");
        assert!((back.translation.vector - pose.translation.vector).norm() < 1e-9);
        assert!(back.rotation.angle_to(&pose.rotation) < 1e-12);
        let mut broken = ros;
        broken.orientation.w = f64::NAN;
        assert!(pose_from_ros(&broken).is_none());
    }

    #[test]
    fn the_force_request_carries_the_envelope_and_the_configured_limits() {
        let config = RosIiwaConfig::default();
        let r = desired_force_request(6.5, &config, &limits());
        assert_eq!(r.control_mode, 3);
        assert_eq!(r.desired_force.cartesian_dof, 3);
        assert_eq!(r.desired_force.desired_force, 6.5);
        assert_eq!(r.desired_force.desired_stiffness, 500.0);
        let l = &r.limits;
        assert_eq!(
            [
                l.max_path_deviation.x,
                l.max_path_deviation.y,
                l.max_path_deviation.z
            ],
            [20.0, 20.0, 50.0]
        );
        assert!((f64::from(l.max_path_deviation.a) - 15f64.to_radians()).abs() < 1e-6);
        assert_eq!(
            [
                l.max_control_force.x,
                l.max_control_force.y,
                l.max_control_force.z
            ],
            [12.0; 3]
        );
        assert!(l.max_control_force_stop);
        assert_eq!(l.max_cartesian_velocity.x, 30.0);
        assert!((f64::from(l.max_cartesian_velocity.c) - 10f64.to_radians()).abs() < 1e-6);
        assert_eq!(position_control_request().control_mode, 0);
    }

    #[test]
    fn the_watchdog_halts_on_stale_state_and_on_overload() {
        let fresh = |t| Received {
            value: Wrench::default(),
            time_s: t,
            receipt_s: t,
        };
        let mut s = IiwaShared {
            pose: Some(Received {
                value: Isometry3::identity(),
                time_s: 1.0,
                receipt_s: 1.0,
            }),
            wrench: Some(fresh(1.0)),
            ..IiwaShared::default()
        };
        watchdog(&mut s, &limits(), 1.09);
        assert!(!s.halted);
        watchdog(&mut s, &limits(), 1.11);
        assert!(s.halted && s.pending == Some(PendingSend::Hold) && s.watchdog_fired);
        assert!(s.unreported_stop.as_deref().is_some_and(|r| r.contains("old")));

        let mut s = IiwaShared {
            pose: Some(Received {
                value: Isometry3::identity(),
                time_s: 1.0,
                receipt_s: 1.0,
            }),
            wrench: Some(Received {
                value: Wrench {
                    force_n: Vector3::new(0.0, 0.0, 12.5),
                    torque_nm: Vector3::zeros(),
                },
                time_s: 1.0,
                receipt_s: 1.0,
            }),
            ..IiwaShared::default()
        };
        watchdog(&mut s, &limits(), 1.01);
        assert!(s.halted && !s.watchdog_fired);
        assert!(s.unreported_stop.as_deref().is_some_and(|r| r.contains("12.5 N")));
    }
}
