//! The robot for replay: its state replays what the recorded run measured, and it accepts (and keeps)
//! every command without acting on it. Also the robot log, `robot.jsonl`, that [`LoggingRobot`] writes
//! while a sweep runs.
//!
//! `robot.jsonl`, one record per line (poses: translation mm, unit quaternion `[x, y, z, w]`, base frame):
//! ```text
//! {"state":{"time_s":0.005,"translation_mm":[..],"rotation_xyzw":[..],"force_n":[..],"torque_nm":[..],"mode":"desired_force","halted":false}}
//! {"command":{"time_s":0.005,"translation_mm":[..],"rotation_xyzw":[..],"contact_force_n":5.0,"max_speed_mm_s":40.0}}
//! {"stop":{"time_s":12.3}}
//! ```
//! A state line is written for every new state the controller was handed (at the robot's own rate), so a
//! replay from the log hands the controller exactly the states the original run saw. Without a log,
//! [`ReplayRobot::from_recording`] replays the recording's `ProbeToBase` and `ContactForceN` at the frame
//! times (the frame rate, not the robot's); its control mode and halted flag then follow the commands it
//! is given (force setpoint -> desired-force mode; `stop` -> halted until the next command).

use std::path::Path;
use std::sync::Arc;

use nalgebra::{Isometry3, Quaternion, Translation3, UnitQuaternion, Vector3};
use serde::{Deserialize, Serialize};

use super::jsonl::{LineWriter, read_lines};
use super::{Recording, ReplayError, ReplayTimeline};
use crate::device::{
    Clock, ControlMode, DeviceError, RobotArm, RobotCommand, RobotState, SafetyLimits, Stamped, Wrench,
};

/// The control mode as written in the log.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum LoggedMode {
    /// [`ControlMode::Position`].
    Position,
    /// [`ControlMode::DesiredForce`].
    DesiredForce,
}

impl From<ControlMode> for LoggedMode {
    fn from(mode: ControlMode) -> Self {
        match mode {
            ControlMode::Position => Self::Position,
            ControlMode::DesiredForce => Self::DesiredForce,
        }
    }
}

impl From<LoggedMode> for ControlMode {
    fn from(mode: LoggedMode) -> Self {
        match mode {
            LoggedMode::Position => Self::Position,
            LoggedMode::DesiredForce => Self::DesiredForce,
        }
    }
}

/// A robot state line.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct StateRecord {
    /// Acquisition time, s (system clock of the run).
    pub time_s: f64,
    /// `base_from_probe` translation, mm.
    pub translation_mm: [f64; 3],
    /// `base_from_probe` rotation, unit quaternion `[x, y, z, w]`.
    pub rotation_xyzw: [f64; 4],
    /// Measured force at the probe, probe frame, N.
    pub force_n: [f64; 3],
    /// Measured torque, N m.
    pub torque_nm: [f64; 3],
    /// Control mode.
    pub mode: LoggedMode,
    /// Whether the arm was halted.
    pub halted: bool,
}

/// A command line.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CommandRecord {
    /// When it was sent, s.
    pub time_s: f64,
    /// Target `base_from_probe` translation, mm.
    pub translation_mm: [f64; 3],
    /// Target rotation, `[x, y, z, w]`.
    pub rotation_xyzw: [f64; 4],
    /// Force setpoint, N (`null`: position control).
    pub contact_force_n: Option<f64>,
    /// Speed limit, mm/s.
    pub max_speed_mm_s: f64,
}

/// One line of `robot.jsonl`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum RobotLogEntry {
    /// A state the controller was handed.
    State(StateRecord),
    /// A command the controller sent.
    Command(CommandRecord),
    /// A stop the controller requested.
    Stop {
        /// When, s.
        time_s: f64,
    },
}

fn pose_parts(pose: &Isometry3<f64>) -> ([f64; 3], [f64; 4]) {
    let t = pose.translation.vector;
    let q = pose.rotation.coords;
    ([t.x, t.y, t.z], [q.x, q.y, q.z, q.w])
}

/// Largest deviation from unit length of a logged quaternion. The rotations a run hands around are unit
/// quaternions up to the rounding of the arithmetic that made them (interpolated setpoints drift by more
/// than 1e-9), and are used as they are, so a replay must take them as written too.
const UNIT_QUATERNION_TOLERANCE: f64 = 1e-6;

/// The pose of a log line; the quaternion is used bit for bit (as written), so a replay hands out
/// exactly the logged poses.
fn pose_from_parts(translation_mm: [f64; 3], xyzw: [f64; 4]) -> Option<Isometry3<f64>> {
    let q = Quaternion::new(xyzw[3], xyzw[0], xyzw[1], xyzw[2]);
    let all_finite = translation_mm.iter().chain(xyzw.iter()).all(|v| v.is_finite());
    if !all_finite || (q.norm() - 1.0).abs() > UNIT_QUATERNION_TOLERANCE {
        return None;
    }
    Some(Isometry3::from_parts(
        Translation3::new(translation_mm[0], translation_mm[1], translation_mm[2]),
        UnitQuaternion::new_unchecked(q),
    ))
}

impl StateRecord {
    /// The line of a state.
    pub fn of(state: &Stamped<RobotState>) -> Self {
        let (translation_mm, rotation_xyzw) = pose_parts(&state.value.base_from_probe);
        let f = state.value.wrench.force_n;
        let m = state.value.wrench.torque_nm;
        Self {
            time_s: state.time_s,
            translation_mm,
            rotation_xyzw,
            force_n: [f.x, f.y, f.z],
            torque_nm: [m.x, m.y, m.z],
            mode: state.value.mode.into(),
            halted: state.value.halted,
        }
    }

    /// The state of a line (`None` for a pose that is not finite or not a unit quaternion).
    pub fn state(&self) -> Option<Stamped<RobotState>> {
        let base_from_probe = pose_from_parts(self.translation_mm, self.rotation_xyzw)?;
        Some(Stamped::new(
            self.time_s,
            RobotState {
                base_from_probe,
                wrench: Wrench {
                    force_n: Vector3::from(self.force_n),
                    torque_nm: Vector3::from(self.torque_nm),
                },
                mode: self.mode.into(),
                halted: self.halted,
            },
        ))
    }
}

impl CommandRecord {
    /// The line of a command sent at `time_s`.
    pub fn of(time_s: f64, command: &RobotCommand) -> Self {
        let (translation_mm, rotation_xyzw) = pose_parts(&command.base_from_probe);
        Self {
            time_s,
            translation_mm,
            rotation_xyzw,
            contact_force_n: command.contact_force_n,
            max_speed_mm_s: command.max_speed_mm_s,
        }
    }

    /// The command of a line.
    pub fn command(&self) -> Option<Stamped<RobotCommand>> {
        Some(Stamped::new(
            self.time_s,
            RobotCommand {
                base_from_probe: pose_from_parts(self.translation_mm, self.rotation_xyzw)?,
                contact_force_n: self.contact_force_n,
                max_speed_mm_s: self.max_speed_mm_s,
            },
        ))
    }
}

/// Reads `robot.jsonl`.
pub fn read_robot_log(path: &Path) -> Result<Vec<RobotLogEntry>, ReplayError> {
    read_lines(path)
}

/// Writes `robot.jsonl` (flushed per line).
#[derive(Debug)]
pub struct RobotLogWriter {
    out: LineWriter,
}

impl RobotLogWriter {
    /// Creates (truncates) the log.
    pub fn create(path: &Path) -> Result<Self, ReplayError> {
        Ok(Self {
            out: LineWriter::create(path)?,
        })
    }

    /// The file written.
    pub fn path(&self) -> &Path {
        self.out.path()
    }

    /// Writes one record.
    pub fn write(&mut self, entry: &RobotLogEntry) -> Result<(), ReplayError> {
        self.out.write(entry)
    }
}

fn log_failure(device: &str, e: &ReplayError) -> DeviceError {
    DeviceError::Io {
        device: device.to_string(),
        source: std::io::Error::other(e.to_string()),
    }
}

/// A [`RobotArm`] that passes everything to the arm it wraps and writes `robot.jsonl`: each new state the
/// arm reports, each command and each stop (timed on `clock`). A log that cannot be written is a device
/// error (the sweep stops rather than run unrecorded).
pub struct LoggingRobot<'a> {
    inner: &'a mut dyn RobotArm,
    log: RobotLogWriter,
    clock: Arc<dyn Clock>,
    last_state_s: f64,
}

impl<'a> LoggingRobot<'a> {
    /// Wraps `inner`, writing to `log`.
    pub fn new(inner: &'a mut dyn RobotArm, log: RobotLogWriter, clock: Arc<dyn Clock>) -> Self {
        Self {
            inner,
            log,
            clock,
            last_state_s: f64::NEG_INFINITY,
        }
    }

    fn write(&mut self, entry: &RobotLogEntry) -> Result<(), DeviceError> {
        self.log
            .write(entry)
            .map_err(|e| log_failure(self.inner.name(), &e))
    }
}

impl RobotArm for LoggingRobot<'_> {
    fn name(&self) -> &str {
        self.inner.name()
    }

    fn command(&mut self, command: &RobotCommand) -> Result<(), DeviceError> {
        let entry = RobotLogEntry::Command(CommandRecord::of(self.clock.now_s(), command));
        self.write(&entry)?;
        self.inner.command(command)
    }

    fn latest_state(&mut self) -> Result<Option<Stamped<RobotState>>, DeviceError> {
        let state = self.inner.latest_state()?;
        if let Some(state) = &state
            && state.time_s > self.last_state_s
        {
            self.last_state_s = state.time_s;
            self.write(&RobotLogEntry::State(StateRecord::of(state)))?;
        }
        Ok(state)
    }

    fn stop(&mut self) -> Result<(), DeviceError> {
        let entry = RobotLogEntry::Stop {
            time_s: self.clock.now_s(),
        };
        self.write(&entry)?;
        self.inner.stop()
    }
}

/// A [`RobotArm`] replaying recorded states (see the module documentation).
pub struct ReplayRobot {
    name: String,
    states: Vec<Stamped<RobotState>>,
    clock: Arc<dyn Clock>,
    limits: Option<SafetyLimits>,
    follow_commands: bool,
    force_mode: bool,
    halted: bool,
    commands: Vec<Stamped<RobotCommand>>,
    stops: Vec<f64>,
    logged_commands: Vec<Stamped<RobotCommand>>,
    logged_stops: Vec<f64>,
}

impl ReplayRobot {
    fn with_states(name: String, mut states: Vec<Stamped<RobotState>>, clock: Arc<dyn Clock>) -> Self {
        states.sort_by(|a, b| a.time_s.total_cmp(&b.time_s));
        Self {
            name,
            states,
            clock,
            limits: None,
            follow_commands: false,
            force_mode: false,
            halted: false,
            commands: Vec::new(),
            stops: Vec::new(),
            logged_commands: Vec::new(),
            logged_stops: Vec::new(),
        }
    }

    /// Replays the states of `robot.jsonl` (and keeps its commands, see [`Self::logged_commands`]).
    pub fn from_state_log(
        path: &Path,
        timeline: ReplayTimeline,
        clock: Arc<dyn Clock>,
    ) -> Result<Self, ReplayError> {
        let entries = read_robot_log(path)?;
        let mut states = Vec::new();
        let mut logged_commands = Vec::new();
        let mut logged_stops = Vec::new();
        for (index, entry) in entries.iter().enumerate() {
            let bad_pose = || ReplayError::Line {
                path: path.to_path_buf(),
                line: index + 1,
                problem: "the pose is not finite or its quaternion is not unit length".into(),
            };
            match entry {
                RobotLogEntry::State(record) => {
                    let mut state = record.state().ok_or_else(bad_pose)?;
                    state.time_s = timeline.to_clock_s(state.time_s);
                    states.push(state);
                }
                RobotLogEntry::Command(record) => {
                    let mut command = record.command().ok_or_else(bad_pose)?;
                    command.time_s = timeline.to_clock_s(command.time_s);
                    logged_commands.push(command);
                }
                RobotLogEntry::Stop { time_s } => logged_stops.push(timeline.to_clock_s(*time_s)),
            }
        }
        if states.is_empty() {
            return Err(ReplayError::Empty {
                path: path.to_path_buf(),
                what: "the robot log has no states".into(),
            });
        }
        let mut robot = Self::with_states(format!("replay robot {}", path.display()), states, clock);
        robot.logged_commands = logged_commands;
        robot.logged_stops = logged_stops;
        Ok(robot)
    }

    /// Replays the recording's `ProbeToBase` (and `ContactForceN` along the probe axis) at the frame times;
    /// frames without a valid pose are skipped.
    pub fn from_recording(
        recording: &Recording,
        timeline: ReplayTimeline,
        clock: Arc<dyn Clock>,
    ) -> Result<Self, ReplayError> {
        let states: Vec<Stamped<RobotState>> = recording
            .frames
            .iter()
            .filter_map(|f| {
                let base_from_probe = f.base_from_probe?;
                Some(Stamped::new(
                    timeline.to_clock_s(f.time_s),
                    RobotState {
                        base_from_probe,
                        wrench: Wrench {
                            force_n: Vector3::new(0.0, 0.0, f.contact_force_n.unwrap_or(0.0)),
                            torque_nm: Vector3::zeros(),
                        },
                        mode: ControlMode::Position,
                        halted: false,
                    },
                ))
            })
            .collect();
        if states.is_empty() {
            return Err(ReplayError::Empty {
                path: recording.path.clone(),
                what: "no frame of the recording has a valid ProbeToBase pose".into(),
            });
        }
        let mut robot = Self::with_states(
            format!("replay robot {}", recording.path.display()),
            states,
            clock,
        );
        robot.follow_commands = true;
        Ok(robot)
    }

    /// Refuses commands outside `limits`, as a real driver does.
    #[must_use]
    pub fn with_limits(mut self, limits: SafetyLimits) -> Self {
        self.limits = Some(limits);
        self
    }

    /// The commands this robot was given, with the clock time they came at.
    pub fn commands(&self) -> &[Stamped<RobotCommand>] {
        &self.commands
    }

    /// The times `stop` was called.
    pub fn stops(&self) -> &[f64] {
        &self.stops
    }

    /// The commands the recorded run sent (from the log; empty for [`Self::from_recording`]).
    pub fn logged_commands(&self) -> &[Stamped<RobotCommand>] {
        &self.logged_commands
    }

    /// The stops of the recorded run (from the log).
    pub fn logged_stops(&self) -> &[f64] {
        &self.logged_stops
    }

    /// The time of the last recorded state on the replay clock, s.
    pub fn last_state_s(&self) -> f64 {
        self.states.last().map_or(f64::NEG_INFINITY, |s| s.time_s)
    }
}

impl RobotArm for ReplayRobot {
    fn name(&self) -> &str {
        &self.name
    }

    fn command(&mut self, command: &RobotCommand) -> Result<(), DeviceError> {
        if let Some(limits) = &self.limits {
            limits
                .check_command(command)
                .map_err(|violation| DeviceError::Refused {
                    device: self.name.clone(),
                    violation,
                })?;
        }
        self.commands
            .push(Stamped::new(self.clock.now_s(), command.clone()));
        self.force_mode = command.contact_force_n.is_some();
        self.halted = false;
        Ok(())
    }

    fn latest_state(&mut self) -> Result<Option<Stamped<RobotState>>, DeviceError> {
        let now_s = self.clock.now_s();
        let due = self.states.partition_point(|s| s.time_s <= now_s);
        let Some(state) = due.checked_sub(1).and_then(|i| self.states.get(i)) else {
            return Ok(None);
        };
        let mut state = state.clone();
        if self.follow_commands {
            state.value.mode = if self.force_mode {
                ControlMode::DesiredForce
            } else {
                ControlMode::Position
            };
            state.value.halted = self.halted;
        }
        Ok(Some(state))
    }

    fn stop(&mut self) -> Result<(), DeviceError> {
        self.stops.push(self.clock.now_s());
        self.force_mode = false;
        self.halted = true;
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::replay::ReplayClock;
    use marus_engine::GrayImage;
    use marus_engine::io::{NamedTransform, Sequence, SequenceFrame, ToolStatus};

    /// An arm whose state is set by the test.
    struct ScriptedArm {
        state: Arc<std::sync::Mutex<Option<Stamped<RobotState>>>>,
    }

    impl RobotArm for ScriptedArm {
        fn name(&self) -> &'static str {
            "scripted arm"
        }
        fn command(&mut self, _command: &RobotCommand) -> Result<(), DeviceError> {
            Ok(())
        }
        fn latest_state(&mut self) -> Result<Option<Stamped<RobotState>>, DeviceError> {
            Ok(self.state.lock().expect("not poisoned").clone())
        }
        fn stop(&mut self) -> Result<(), DeviceError> {
            Ok(())
        }
    }

    fn state_at(time_s: f64, x_mm: f64, angle_rad: f64) -> Stamped<RobotState> {
        Stamped::new(
            time_s,
            RobotState {
                base_from_probe: Isometry3::from_parts(
                    Translation3::new(x_mm, -0.1 + 0.2, 150.0 / 7.0),
                    UnitQuaternion::from_euler_angles(3.0, 0.1 * angle_rad, angle_rad),
                ),
                wrench: Wrench {
                    force_n: Vector3::new(0.01, -0.02, 5.0 + angle_rad),
                    torque_nm: Vector3::new(1e-7, 0.0, -3.3e-5),
                },
                mode: ControlMode::DesiredForce,
                halted: false,
            },
        )
    }

    fn command_to(x_mm: f64) -> RobotCommand {
        RobotCommand {
            base_from_probe: Isometry3::translation(x_mm, 0.0, 200.0),
            contact_force_n: Some(5.0),
            max_speed_mm_s: 10.0,
        }
    }

    #[test]
    fn the_log_replays_every_state_seen_bit_for_bit() {
        let dir = tempfile::tempdir().expect("tempdir");
        let path = dir.path().join("robot.jsonl");
        let clock = ReplayClock::new();
        let script = Arc::new(std::sync::Mutex::new(None));
        let mut arm = ScriptedArm {
            state: script.clone(),
        };
        let states: Vec<_> = (0..5)
            .map(|i| {
                state_at(
                    f64::from(i) / 200.0,
                    600.0 + f64::from(i) / 3.0,
                    0.1 * f64::from(i),
                )
            })
            .collect();
        {
            let log = RobotLogWriter::create(&path).expect("create");
            let mut logged = LoggingRobot::new(&mut arm, log, Arc::new(clock.clone()));
            for state in &states {
                *script.lock().expect("not poisoned") = Some(state.clone());
                // Polled twice: the second sees the same state, which is not logged again.
                assert_eq!(logged.latest_state().expect("state"), Some(state.clone()));
                assert_eq!(logged.latest_state().expect("state"), Some(state.clone()));
                logged
                    .command(&command_to(state.value.base_from_probe.translation.x))
                    .expect("command");
                clock.advance(0.005);
            }
            logged.stop().expect("stop");
        }
        let replay_clock = ReplayClock::new();
        let mut replay = ReplayRobot::from_state_log(
            &path,
            ReplayTimeline::as_recorded(),
            Arc::new(replay_clock.clone()),
        )
        .expect("replay");
        assert_eq!(replay.logged_commands().len(), states.len());
        assert_eq!(replay.logged_stops().len(), 1);
        for state in &states {
            assert_eq!(replay.latest_state().expect("state"), Some(state.clone()));
            replay_clock.advance(0.005);
        }
        // Past the last state, the last one stays (its age is the controller's to judge).
        replay_clock.advance(1.0);
        assert_eq!(replay.latest_state().expect("state"), states.last().cloned());
    }

    #[test]
    fn without_a_log_the_recordings_poses_are_replayed_and_the_mode_follows_the_commands() {
        use crate::recording::names;
        let mut sequence = Sequence::new([4, 3]);
        let image = GrayImage::filled(4, 3, 7).expect("image");
        for i in 0..3 {
            let pose = Isometry3::translation(600.0 + f64::from(i), 0.0, 150.0);
            let frame = SequenceFrame::new(Some(image.clone()), Some(0.02 * f64::from(i)))
                .with_transform(
                    NamedTransform::new(
                        names::IMAGE_TO_PROBE,
                        nalgebra::Matrix4::identity(),
                        ToolStatus::Ok,
                    )
                    .expect("name"),
                )
                .with_transform(
                    NamedTransform::new(names::PROBE_TO_BASE, pose.to_homogeneous(), ToolStatus::Ok)
                        .expect("name"),
                )
                .with_field(names::CONTACT_FORCE_N, "4.500");
            sequence.frames.push(frame);
        }
        let recording =
            Recording::from_sequence(&sequence, Path::new("recording.igs.mha")).expect("recording");
        let clock = ReplayClock::new();
        let mut robot =
            ReplayRobot::from_recording(&recording, ReplayTimeline::as_recorded(), Arc::new(clock.clone()))
                .expect("robot");
        let first = robot.latest_state().expect("state").expect("a state at t = 0");
        assert_eq!(first.value.mode, ControlMode::Position);
        assert!((first.value.wrench.force_n.z - 4.5).abs() < 1e-12);
        robot.command(&command_to(601.0)).expect("command");
        clock.advance(0.021);
        let second = robot.latest_state().expect("state").expect("state");
        assert!((second.value.base_from_probe.translation.x - 601.0).abs() < 1e-9);
        assert_eq!(second.value.mode, ControlMode::DesiredForce);
        robot.stop().expect("stop");
        assert!(robot.latest_state().expect("state").expect("state").value.halted);
        assert_eq!(robot.commands().len(), 1);
    }

    #[test]
    fn bad_log_lines_name_where() {
        let dir = tempfile::tempdir().expect("tempdir");
        let path = dir.path().join("robot.jsonl");
        let line = |q: &str| {
            format!(
                "{{\"state\":{{\"time_s\":0.0,\"translation_mm\":[1,2,3],\"rotation_xyzw\":{q},\
                 \"force_n\":[0,0,5],\"torque_nm\":[0,0,0],\"mode\":\"position\",\"halted\":false}}}}\n"
            )
        };
        std::fs::write(&path, line("[0,0,0,1]") + &line("[0,0,0,2]")).expect("write");
        let clock: Arc<dyn Clock> = Arc::new(ReplayClock::new());
        let message = ReplayRobot::from_state_log(&path, ReplayTimeline::as_recorded(), clock.clone())
            .err()
            .expect("a quaternion of length 2")
            .to_string();
        assert!(
            message.contains("robot.jsonl, line 2") && message.contains("quaternion"),
            "{message}"
        );
        std::fs::write(&path, line("[0,0,0,1]").replace("\"halted\"", "\"stopped\"")).expect("write");
        let message = ReplayRobot::from_state_log(&path, ReplayTimeline::as_recorded(), clock)
            .err()
            .expect("an unknown key")
            .to_string();
        assert!(
            message.contains("line 1") && message.contains("stopped"),
            "{message}"
        );
    }
}
