//! The scripted world the controller tests run in: one RGB-D frame of the digital twin to plan from
//! (rendered once for all tests), marker sets and robot states made up by the test on a simulated
//! clock, and an arm that goes where it is told.
//!
//! The arm is kinematic: it moves its probe towards the last commanded pose at the command's speed,
//! holds still after `StopRobot`, and reports the commanded contact force once a force command's target
//! is reached (touch-down), nothing before; a test overrides the force or moves the probe directly. The
//! markers are the twin's true centres (camera frame, ids from the source), moved by scripted rigid
//! motions (plus optional slips of single markers) and hidden on request.

use std::sync::OnceLock;

use marus_drivers::recording::RecordedFrame;
use marus_drivers::sim::{Scenario, Sim, SimOptions};
use marus_drivers::{
    ControlMode, MarkerObservation, RgbdCamera, RgbdFrame, RobotCommand, RobotState, Stamped,
    UltrasoundFrame, Wrench,
};
use marus_engine::GrayImage;
use marus_pipeline::CameraIntrinsics;
use nalgebra::{Isometry3, Matrix4, Point3, Translation3, UnitQuaternion, Vector3};

use super::super::{Command, Event, MotionRecord, Phase, SweepController};
use crate::controller::ControllerConfig;

/// The script's step: a tick, a robot state (100 Hz), and marker sets and B-mode frames when due.
pub const DT_S: f64 = 0.01;
/// Marker sets per second (the twin's and the Kinect's rate).
pub const MARKER_RATE_HZ: f64 = 30.0;
/// B-mode frames per second.
pub const FRAME_RATE_HZ: f64 = 25.0;

/// What the twin gives the tests: a camera frame of the default scenario and the truth around it.
pub struct Twin {
    pub frame: Stamped<RgbdFrame>,
    pub intrinsics: CameraIntrinsics,
    pub base_from_camera: Isometry3<f64>,
    pub object_from_base: Isometry3<f64>,
    pub markers_camera_mm: Vec<Point3<f64>>,
    pub home: Isometry3<f64>,
    pub probe_from_image: Matrix4<f64>,
}

/// The twin, rendered on first use (a camera frame takes seconds; every test plans from the same one).
pub fn twin() -> &'static Twin {
    static TWIN: OnceLock<Twin> = OnceLock::new();
    TWIN.get_or_init(|| {
        let mut sim = Sim::new(Scenario::default(), SimOptions::default()).expect("the default twin builds");
        sim.clock.advance(0.1);
        let frame = sim
            .camera
            .poll()
            .expect("the twin's camera does not fail")
            .expect("a frame after 0.1 s");
        let handle = &sim.handle;
        Twin {
            intrinsics: handle.intrinsics(),
            base_from_camera: handle.base_from_camera(),
            object_from_base: handle.base_from_object(0.0).inverse(),
            markers_camera_mm: handle.markers_camera_mm(0.0),
            home: handle.base_from_probe(),
            probe_from_image: handle.probe_from_image(),
            frame,
        }
    })
}

/// One rigid object motion in the camera frame, ramped linearly over `duration_s` from `start_s`: a turn
/// by `angle_rad` about `axis` through `centre_mm`, then a shift by `shift_mm`; `slips` move single
/// markers on top of it (by marker index), ramped the same way.
#[derive(Debug, Clone)]
pub struct Motion {
    pub start_s: f64,
    pub duration_s: f64,
    pub shift_mm: Vector3<f64>,
    pub axis: Vector3<f64>,
    pub angle_rad: f64,
    pub centre_mm: Point3<f64>,
    pub slips: Vec<(usize, Vector3<f64>)>,
}

impl Motion {
    /// A shift without a turn.
    pub fn shift(start_s: f64, duration_s: f64, shift_mm: Vector3<f64>) -> Self {
        Self {
            start_s,
            duration_s,
            shift_mm,
            axis: Vector3::z(),
            angle_rad: 0.0,
            centre_mm: Point3::origin(),
            slips: Vec::new(),
        }
    }

    fn fraction(&self, t_s: f64) -> f64 {
        ((t_s - self.start_s) / self.duration_s).clamp(0.0, 1.0)
    }

    /// `after_from_before` at fraction `a` of the motion (camera frame).
    pub fn at_fraction(&self, a: f64) -> Isometry3<f64> {
        let turn = UnitQuaternion::from_scaled_axis(self.axis.normalize() * self.angle_rad * a);
        let c = self.centre_mm.coords;
        Translation3::from(self.shift_mm * a + c)
            * Isometry3::from_parts(Translation3::identity(), turn)
            * Translation3::from(-c)
    }

    /// The whole motion (camera frame).
    pub fn full(&self) -> Isometry3<f64> {
        self.at_fraction(1.0)
    }
}

/// The scripted arm.
#[derive(Debug, Clone)]
pub struct Arm {
    pub pose: Isometry3<f64>,
    pub target: Option<RobotCommand>,
    pub halted: bool,
    touched: bool,
    /// While set, the axial force the arm reports instead of its contact model, N.
    pub force_override: Option<f64>,
    /// The sign convention of the reported wrench (`-1`: the reaction, a misconfigured tool frame).
    pub wrench_sign: f64,
}

impl Arm {
    fn new(pose: Isometry3<f64>) -> Self {
        Self {
            pose,
            target: None,
            halted: false,
            touched: false,
            force_override: None,
            wrench_sign: 1.0,
        }
    }

    fn command(&mut self, command: &RobotCommand) {
        self.halted = false;
        if command.contact_force_n.is_none() {
            self.touched = false;
        }
        self.target = Some(command.clone());
    }

    fn stop(&mut self) {
        self.halted = true;
        self.touched = false;
        self.target = None;
    }

    fn advance(&mut self, dt_s: f64) {
        let Some(target) = &self.target else { return };
        let to = target.base_from_probe.translation.vector - self.pose.translation.vector;
        let step = (target.max_speed_mm_s * dt_s).min(to.norm());
        if to.norm() > 0.0 {
            self.pose.translation.vector += to.normalize() * step;
        }
        self.pose.rotation = target.base_from_probe.rotation;
        let left_mm = (target.base_from_probe.translation.vector - self.pose.translation.vector).norm();
        if target.contact_force_n.is_some() && left_mm <= 0.5 {
            self.touched = true;
        }
    }

    /// The axial force the arm reports, N.
    pub fn axial_force_n(&self) -> f64 {
        let model = match (&self.target, self.touched) {
            (
                Some(RobotCommand {
                    contact_force_n: Some(f),
                    ..
                }),
                true,
            ) => *f,
            _ => 0.0,
        };
        self.force_override.unwrap_or(model) * self.wrench_sign
    }

    fn state(&self, time_s: f64) -> Stamped<RobotState> {
        let force_mode = self.target.as_ref().is_some_and(|t| t.contact_force_n.is_some());
        Stamped::new(
            time_s,
            RobotState {
                base_from_probe: self.pose,
                wrench: Wrench {
                    force_n: Vector3::new(0.0, 0.0, self.axial_force_n()),
                    torque_nm: Vector3::zeros(),
                },
                mode: if force_mode {
                    ControlMode::DesiredForce
                } else {
                    ControlMode::Position
                },
                halted: self.halted,
            },
        )
    }
}

/// One command with when it left the controller and the phases around the step that made it.
#[derive(Debug, Clone)]
pub struct Emitted {
    pub time_s: f64,
    pub before: Phase,
    pub after: Phase,
    pub command: Command,
}

/// The controller in its scripted world.
pub struct Rig {
    pub controller: SweepController,
    pub config: ControllerConfig,
    pub arm: Arm,
    pub motions: Vec<Motion>,
    /// Marker indices the camera does not see.
    pub hidden: Vec<usize>,
    pub robot_online: bool,
    pub markers_online: bool,
    pub ultrasound_online: bool,
    /// Every command so far.
    pub emitted: Vec<Emitted>,
    /// Every phase entered, with the time (the first is `Planning` at 0).
    pub phases: Vec<(f64, Phase)>,
    /// Every robot state fed.
    pub states: Vec<Stamped<RobotState>>,
    /// Acquisition times of the B-mode frames fed.
    pub frames: Vec<f64>,
    steps: u64,
    next_marker_s: f64,
    next_frame_s: f64,
}

impl Rig {
    /// A controller with `config`, the twin's intrinsics and (exact) calibration, the arm at the twin's
    /// home, and nothing fed yet.
    pub fn new(config: ControllerConfig) -> Self {
        let twin = twin();
        Self {
            controller: SweepController::new(
                config.clone(),
                twin.intrinsics.clone(),
                twin.base_from_camera,
                twin.object_from_base,
            ),
            config,
            arm: Arm::new(twin.home),
            motions: Vec::new(),
            hidden: Vec::new(),
            robot_online: true,
            markers_online: true,
            ultrasound_online: false,
            emitted: Vec::new(),
            phases: vec![(0.0, Phase::Planning)],
            states: Vec::new(),
            frames: Vec::new(),
            steps: 0,
            next_marker_s: 0.0,
            next_frame_s: 0.0,
        }
    }

    /// Planned from the twin's frame at t = 0.
    pub fn planned(config: ControllerConfig) -> Self {
        let mut rig = Self::new(config);
        rig.feed(Event::Camera(Box::new(twin().frame.clone())));
        assert!(
            rig.controller.path().is_some(),
            "the twin's frame plans: {:?}",
            rig.controller.log().timeline
        );
        rig
    }

    /// Planned and run until the sweep has started; B-mode frames come from then on (the controller
    /// halts a sweep they stop coming to).
    pub fn sweeping(config: ControllerConfig) -> Self {
        let mut rig = Self::planned(config);
        rig.run_until(30.0, |r| *r.phase() == Phase::Sweep)
            .expect("the sweep starts within 30 s");
        rig.ultrasound_online = true;
        rig
    }

    pub fn now_s(&self) -> f64 {
        self.steps as f64 * DT_S
    }

    pub fn phase(&self) -> &Phase {
        self.controller.phase()
    }

    /// Steps the controller with `event` now, checks every command against the envelope, carries the
    /// commands out on the arm and logs them.
    pub fn feed(&mut self, event: Event) -> Vec<Command> {
        let now_s = self.now_s();
        let before = self.phase().clone();
        let commands = self.controller.step(event, now_s);
        for command in &commands {
            assert_within_envelope(command, &self.config, now_s);
            match command {
                Command::Robot(c) => self.arm.command(c),
                Command::StopRobot => self.arm.stop(),
                _ => {}
            }
            self.emitted.push(Emitted {
                time_s: now_s,
                before: before.clone(),
                after: self.phase().clone(),
                command: command.clone(),
            });
        }
        if *self.phase() != before {
            self.phases.push((now_s, self.phase().clone()));
        }
        commands
    }

    /// The markers' camera positions at `t_s`, hidden ones left out.
    pub fn marker_set(&self, t_s: f64) -> Vec<MarkerObservation> {
        (0u32..)
            .zip(&twin().markers_camera_mm)
            .enumerate()
            .filter(|(k, _)| !self.hidden.contains(k))
            .map(|(k, (id, p))| {
                let mut p = *p;
                for motion in &self.motions {
                    let a = motion.fraction(t_s);
                    p = motion.at_fraction(a) * p;
                    for (_, slip) in motion.slips.iter().filter(|(m, _)| *m == k) {
                        p += slip * a;
                    }
                }
                MarkerObservation {
                    id: Some(id),
                    position_camera_mm: p,
                }
            })
            .collect()
    }

    /// One script step.
    pub fn step(&mut self) {
        self.steps += 1;
        let now_s = self.now_s();
        self.feed(Event::Tick);
        if self.robot_online {
            self.arm.advance(DT_S);
            let state = self.arm.state(now_s);
            self.states.push(state.clone());
            self.feed(Event::Robot(state));
        }
        if self.markers_online && now_s + 1e-9 >= self.next_marker_s {
            self.next_marker_s = next_due(self.next_marker_s, now_s, MARKER_RATE_HZ);
            let set = self.marker_set(now_s);
            self.feed(Event::Markers(Stamped::new(now_s, set)));
        }
        if self.ultrasound_online && now_s + 1e-9 >= self.next_frame_s {
            self.next_frame_s = next_due(self.next_frame_s, now_s, FRAME_RATE_HZ);
            self.frames.push(now_s);
            let frame = UltrasoundFrame {
                image: GrayImage::filled(4, 4, 128).expect("a 4x4 image"),
                probe_from_image: twin().probe_from_image,
                reference_from_image: None,
            };
            self.feed(Event::Ultrasound(Box::new(Stamped::new(now_s, frame))));
        }
    }

    /// Steps until `done` holds (returns the time) or `limit_s` passes (None).
    pub fn run_until(&mut self, limit_s: f64, mut done: impl FnMut(&Self) -> bool) -> Option<f64> {
        while self.now_s() < limit_s {
            self.step();
            if done(self) {
                return Some(self.now_s());
            }
        }
        None
    }

    /// Steps for `duration_s`.
    pub fn run_for(&mut self, duration_s: f64) {
        let end = self.now_s() + duration_s;
        while self.now_s() < end - 1e-9 {
            self.step();
        }
    }

    /// The commands emitted from `from_s` on.
    pub fn since(&self, from_s: f64) -> impl Iterator<Item = &Emitted> {
        self.emitted.iter().filter(move |e| e.time_s >= from_s)
    }

    /// When the controller entered a phase matching `matches` (the first time at or after `from_s`).
    pub fn entered(&self, from_s: f64, matches: impl Fn(&Phase) -> bool) -> Option<f64> {
        self.phases
            .iter()
            .find(|(t, p)| *t >= from_s && matches(p))
            .map(|(t, _)| *t)
    }

    /// Every recorded frame so far.
    pub fn recorded(&self) -> Vec<&RecordedFrame> {
        self.emitted
            .iter()
            .filter_map(|e| match &e.command {
                Command::Record(frame) => Some(&**frame),
                _ => None,
            })
            .collect()
    }

    /// The newest halt the controller recorded (a motion, markers lost, a silent robot or stream).
    pub fn last_halt(&self) -> MotionRecord {
        self.controller
            .log()
            .motions
            .last()
            .expect("a halt record")
            .clone()
    }

    /// The reason the sweep was aborted (empty when it was not).
    pub fn abort_reason(&self) -> String {
        self.controller.log().abort_reason.clone().unwrap_or_default()
    }
}

/// When a source at `rate_hz` that sent at `now_s` sends next: on its schedule, or one period from now
/// after a silence (no burst of the sets it did not send).
fn next_due(due_s: f64, now_s: f64, rate_hz: f64) -> f64 {
    let period = 1.0 / rate_hz;
    if due_s < now_s - period {
        now_s + period
    } else {
        due_s + period
    }
}

/// Every robot command inside the workspace box, its force and speed within the caps.
pub fn assert_within_envelope(command: &Command, config: &ControllerConfig, time_s: f64) {
    let Command::Robot(c) = command else { return };
    let p = Point3::from(c.base_from_probe.translation.vector);
    let limits = &config.safety;
    assert!(
        limits.workspace().contains(&p),
        "{time_s:.2} s: a command to {p:?} outside the workspace box {:?}",
        limits.workspace()
    );
    if let Some(f) = c.contact_force_n {
        assert!(
            f.abs() <= limits.max_force_n,
            "{time_s:.2} s: a {f} N force setpoint"
        );
    }
    assert!(
        c.max_speed_mm_s > 0.0 && c.max_speed_mm_s <= limits.max_speed_mm_s,
        "{time_s:.2} s: a {} mm/s speed",
        c.max_speed_mm_s
    );
}

/// The robot commands in `emitted`.
pub fn robot_commands<'a>(
    emitted: impl IntoIterator<Item = &'a Emitted>,
) -> Vec<(&'a Emitted, &'a RobotCommand)> {
    emitted
        .into_iter()
        .filter_map(|e| match &e.command {
            Command::Robot(c) => Some((e, c)),
            _ => None,
        })
        .collect()
}

/// Whether a `StopRobot` is among `emitted`.
pub fn stops<'a>(emitted: impl IntoIterator<Item = &'a Emitted>) -> bool {
    emitted
        .into_iter()
        .any(|e| matches!(e.command, Command::StopRobot))
}

/// Translation distance between two poses, mm.
pub fn distance_mm(a: &Isometry3<f64>, b: &Isometry3<f64>) -> f64 {
    (a.translation.vector - b.translation.vector).norm()
}
