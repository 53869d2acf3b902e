//! The digital twin: a phantom on a table, a robot holding a linear probe, an RGB-D camera watching
//! passive markers, all simulated in one deterministic world on a simulated clock. It implements the
//! four device roles ([`RobotArm`](crate::RobotArm), [`UltrasoundSource`](crate::UltrasoundSource),
//! [`RgbdCamera`](crate::RgbdCamera), [`MarkerSource`](crate::MarkerSource)), so the sweep controller
//! runs against it exactly as against the real devices, faster than real time.
//!
//! ```text
//!                    camera  (base_from_camera: [camera] position, rpy)
//!                      |  colour + depth + IR rendered by pipeline::synthetic; markers at 30 Hz
//!                      v
//!     robot base --base_from_probe--> probe --probe_from_image--> B-mode image (50 fps)
//!          \                            | presses with the force setpoint (admittance, tissue spring)
//!           \--base_from_object(t)--> object (phantom: block, vessels, speckle, line, markers)
//!                                       moved by the [[motion]] script during the sweep
//! ```
//!
//! - [`scenario`]: the TOML scenario (the schema the README documents), defaults and validation.
//! - [`phantom`]: the phantom in its own frame (vessels, object-fixed speckle, line, markers).
//! - [`motion`]: the scripted object motion, the ground truth `base_from_object(t)`.
//! - [`robot`]: the kinematic arm with its admittance controller and safety envelope.
//! - [`ultrasound`]: B-mode generation and the probe calibration.
//! - [`arm`]: the probe and arm solids that hide the line and markers from the camera.
//! - [`world`]: the shared world, its stepping, the sweep progress and the ground-truth accessors.
//! - [`devices`]: the device handles and the clock.
//!
//! Use: [`SimDevices::new`] builds the world and hands out the device handles; the runner advances
//! [`SimClock`], polls the sources, commands the robot, and reports its sweep progress through
//! [`SimHandle`] (which also answers the ground truth).
//!
//! Determinism: no wall clock, no thread-order dependence. The noise streams are `ChaCha8` seeded from
//! `[noise] seed` (markers), the renderer's per-row seeds (camera) and the scenario's `speckle_seed`
//! (tissue), so the same scenario and command sequence give identical bytes:
//! `drivers/tests/sim_determinism.rs` checks the devices' data, and `tests/sweep_replay.rs`
//! (`the_twin_gives_the_same_files_for_the_same_seed`) a whole sweep's files.
//!
//! Cost: work happens on `poll`, not on ticks. A camera poll renders only the newest tick (1280x720:
//! seconds), so the controller pays for camera frames only when it asks for one; markers come from the
//! truth at 30 Hz unless `MarkerMode::IrDetection` is chosen.
//!
//! Safety on the device side: the arm checks every command against its own `SafetyLimits` (refusing
//! with `DeviceError::Refused`), halts itself when the measured force passes its cap, and decelerates
//! at 1500 mm/s^2 on `stop`.

pub mod arm;
pub mod devices;
pub mod motion;
pub mod phantom;
pub mod robot;
pub mod scenario;
pub mod ultrasound;
pub mod world;

use std::sync::{Arc, Mutex};

use nalgebra::{Isometry3, Matrix4, Point3, Vector3};

use marus_pipeline::CameraIntrinsics;
use marus_pipeline::synthetic::{Scene, SensorModel};

pub use arm::ArmGeometry;
pub use devices::{SimCamera, SimClock, SimMarkers, SimRobot, SimUltrasound};
pub use phantom::{SimPhantom, Vessel};
pub use robot::{RobotOptions, StateGap};
pub use scenario::{Scenario, ScenarioError};
pub use ultrasound::{BmodeGeometry, UltrasoundOptions};
pub use world::{STEP_RATE_HZ, SharedWorld, SimWorld, Snapshot};

/// How the marker source measures.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum MarkerMode {
    /// True centres plus the scenario's `marker_sd` noise (`across` on the camera's x and y, `along`
    /// on its optical axis z; independent Gaussian draws), hidden markers left out (fast; 30 Hz).
    #[default]
    Truth,
    /// Render the camera's IR and depth and run the pipeline's marker detection (slow; `ir_rate_hz`).
    /// The noise is then the renderer's (depth noise, holes); sets carry no ids.
    IrDetection,
}

/// Settings of the simulated camera.
#[derive(Debug, Clone, PartialEq)]
pub struct CameraOptions {
    /// Frame rate, Hz (Kinect: 30; must divide the world's step rate). Frames are rendered only when
    /// polled, and only the newest tick: a poll every few seconds costs one render.
    pub frame_rate_hz: u32,
    /// The sensor model; `None`: an Azure Kinect. The depth noise always comes from the scenario.
    pub sensor: Option<SensorModel>,
    /// Whether a table is under the phantom (depth and colour around the block).
    pub table: bool,
}

impl Default for CameraOptions {
    fn default() -> Self {
        Self {
            frame_rate_hz: 30,
            sensor: None,
            table: true,
        }
    }
}

/// Settings of the simulated marker source.
#[derive(Debug, Clone, PartialEq)]
pub struct MarkerOptions {
    /// How the positions are measured.
    pub mode: MarkerMode,
    /// Rate of [`MarkerMode::Truth`] sets, Hz (must divide the world's step rate).
    pub rate_hz: u32,
    /// Rate of [`MarkerMode::IrDetection`] sets, Hz (each costs one render on poll).
    pub ir_rate_hz: u32,
    /// Report each marker's scenario index as its id (an optical tracker); `false`: no ids, sets in
    /// image scan order (a camera-based detector, as on the real system).
    pub report_ids: bool,
    /// Sets waiting to be polled beyond this count are dropped (and counted).
    pub max_pending: usize,
    /// Scripted occlusions (a hand over the markers, something in front of the camera), on top of the
    /// probe and arm hiding markers by geometry.
    pub occlusions: Vec<MarkerOcclusion>,
}

/// Markers hidden from the camera during a time window.
#[derive(Debug, Clone, PartialEq)]
pub struct MarkerOcclusion {
    /// Scenario indices of the hidden markers.
    pub markers: Vec<usize>,
    /// Start of the window, s.
    pub from_s: f64,
    /// End of the window (exclusive), s.
    pub to_s: f64,
}

impl Default for MarkerOptions {
    fn default() -> Self {
        Self {
            mode: MarkerMode::Truth,
            rate_hz: 30,
            ir_rate_hz: 5,
            report_ids: false,
            max_pending: 1800,
            occlusions: Vec::new(),
        }
    }
}

/// Everything about the twin that is not in the scenario file.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct SimOptions {
    /// The arm.
    pub robot: RobotOptions,
    /// The probe.
    pub ultrasound: UltrasoundOptions,
    /// The camera.
    pub camera: CameraOptions,
    /// The marker source.
    pub markers: MarkerOptions,
    /// The solids of the arm and probe seen by the camera.
    pub arm: ArmGeometry,
}

/// Why the twin could not be built.
#[derive(Debug, thiserror::Error)]
pub enum SimError {
    /// The scenario is impossible.
    #[error(transparent)]
    Scenario(#[from] ScenarioError),
    /// An option is out of range.
    #[error("sim option `{field}`: {problem}")]
    Options {
        /// The option, e.g. `ultrasound.frame_rate_hz`.
        field: &'static str,
        /// What is wrong.
        problem: String,
    },
}

impl SimOptions {
    /// Checks the rates (each must divide [`STEP_RATE_HZ`]) and the physical settings.
    pub fn validate(&self) -> Result<(), SimError> {
        let rates = [
            ("robot.state_rate_hz", self.robot.state_rate_hz),
            ("ultrasound.frame_rate_hz", self.ultrasound.frame_rate_hz),
            ("camera.frame_rate_hz", self.camera.frame_rate_hz),
            ("markers.rate_hz", self.markers.rate_hz),
            ("markers.ir_rate_hz", self.markers.ir_rate_hz),
        ];
        for (field, rate) in rates {
            if rate == 0 || !STEP_RATE_HZ.is_multiple_of(rate) {
                return Err(SimError::Options {
                    field,
                    problem: format!("{rate} Hz does not divide the world's {STEP_RATE_HZ} Hz step rate"),
                });
            }
        }
        let r = &self.robot;
        if ![1.0, -1.0].contains(&r.wrench_sign) {
            return Err(SimError::Options {
                field: "robot.wrench_sign",
                problem: format!("must be 1 or -1, got {}", r.wrench_sign),
            });
        }
        let positive = [
            ("robot.max_accel_mm_s2", r.max_accel_mm_s2),
            ("robot.max_angular_speed_rad_s", r.max_angular_speed_rad_s),
            ("robot.max_angular_accel_rad_s2", r.max_angular_accel_rad_s2),
            ("robot.stop_decel_mm_s2", r.stop_decel_mm_s2),
            ("robot.admittance_mass_n_s2_per_mm", r.admittance_mass_n_s2_per_mm),
            (
                "robot.admittance_damping_n_s_per_mm",
                r.admittance_damping_n_s_per_mm,
            ),
            ("robot.tissue_stiffness_n_per_mm", r.tissue_stiffness_n_per_mm),
            ("robot.limits.max_force_n", r.limits.max_force_n),
            ("robot.limits.max_speed_mm_s", r.limits.max_speed_mm_s),
            ("ultrasound.pixel_mm", self.ultrasound.pixel_mm),
            ("ultrasound.width_mm", self.ultrasound.width_mm),
            ("ultrasound.dynamic_range_db", self.ultrasound.dynamic_range_db),
        ];
        for (field, value) in positive {
            if !(value.is_finite() && value > 0.0) {
                return Err(SimError::Options {
                    field,
                    problem: format!("must be finite and positive, got {value}"),
                });
            }
        }
        if self.ultrasound.pixel_mm < 0.05 {
            return Err(SimError::Options {
                field: "ultrasound.pixel_mm",
                problem: format!(
                    "{} mm is below the 0.05 mm floor (frames would be huge)",
                    self.ultrasound.pixel_mm
                ),
            });
        }
        if let Some(gap) = r
            .state_gaps
            .iter()
            .find(|gap| !(gap.from_s.is_finite() && gap.to_s.is_finite() && gap.from_s < gap.to_s))
        {
            return Err(SimError::Options {
                field: "robot.state_gaps",
                problem: format!(
                    "a gap must end after it starts, got {} .. {} s",
                    gap.from_s, gap.to_s
                ),
            });
        }
        if let Some(home) = &self.robot.home
            && !self
                .robot
                .limits
                .workspace()
                .contains(&Point3::from(home.translation.vector))
        {
            return Err(SimError::Options {
                field: "robot.home",
                problem: "the home pose is outside the robot's workspace".into(),
            });
        }
        Ok(())
    }
}

/// The handles of one twin.
#[derive(Debug, Clone)]
pub struct SimDevices {
    /// The simulated clock (advance it to let time pass).
    pub clock: SimClock,
    /// The arm.
    pub robot: SimRobot,
    /// The probe.
    pub ultrasound: SimUltrasound,
    /// The RGB-D camera.
    pub camera: SimCamera,
    /// The marker source.
    pub markers: SimMarkers,
    /// Progress reporting and ground truth.
    pub handle: SimHandle,
}

/// The twin by its short name: `Sim::new(scenario, options)` builds one and returns its handles.
pub type Sim = SimDevices;

impl SimDevices {
    /// A twin of `scenario` (validated here against the robot's workspace) at t = 0.
    pub fn new(scenario: Scenario, options: SimOptions) -> Result<Self, SimError> {
        options.validate()?;
        scenario.validate(&options.robot.limits.workspace())?;
        let world: SharedWorld = Arc::new(Mutex::new(SimWorld::new(scenario, options)));
        Ok(Self {
            clock: SimClock::new(world.clone()),
            robot: SimRobot::new(world.clone()),
            ultrasound: SimUltrasound::new(world.clone()),
            camera: SimCamera::new(world.clone()),
            markers: SimMarkers::new(world.clone()),
            handle: SimHandle { world },
        })
    }
}

/// The runner's and the tests' window on the world: sweep progress in, ground truth out.
#[derive(Debug, Clone)]
pub struct SimHandle {
    world: SharedWorld,
}

impl SimHandle {
    /// Runs `f` on the locked world (for anything the methods below do not cover).
    pub fn with_world<T>(&self, f: impl FnOnce(&mut SimWorld) -> T) -> T {
        f(&mut world::lock(&self.world))
    }

    /// Current simulated time, s.
    pub fn time_s(&self) -> f64 {
        self.with_world(|w| w.time_s())
    }

    /// Reports the fraction of the planned path swept (triggers `[[motion]]`; see [`world`]).
    pub fn report_sweep_progress(&self, fraction: f64) {
        self.with_world(|w| w.report_sweep_progress(fraction));
    }

    /// Hands over the planned path (base frame) so the world measures the progress itself.
    pub fn set_planned_path(&self, path_base_mm: &[Point3<f64>]) {
        self.with_world(|w| w.set_planned_path(path_base_mm));
    }

    /// The progress motions are triggered by.
    pub fn sweep_progress(&self) -> f64 {
        self.with_world(|w| w.sweep_progress())
    }

    /// True `base_from_object` at `t_s`.
    pub fn base_from_object(&self, t_s: f64) -> Isometry3<f64> {
        self.with_world(|w| w.base_from_object(t_s))
    }

    /// When each scripted motion started.
    pub fn motion_start_times_s(&self) -> Vec<Option<f64>> {
        self.with_world(|w| w.motion_start_times_s())
    }

    /// When each scripted `[[fault]]` started (`None`: its progress never came), in the scenario's order.
    pub fn fault_start_times_s(&self) -> Vec<Option<f64>> {
        self.with_world(|w| w.fault_start_times_s().to_vec())
    }

    /// Whether the object moves at `t_s`.
    pub fn object_moving_at(&self, t_s: f64) -> bool {
        self.with_world(|w| w.object_moving_at(t_s))
    }

    /// True vessel centre lines, object frame (the object at the start of the sweep).
    pub fn vessels_object(&self) -> Vec<Vessel> {
        self.with_world(|w| w.vessels_object().to_vec())
    }

    /// True drawn line on the surface, object frame, every `spacing_mm`.
    pub fn line_object_mm(&self, spacing_mm: f64) -> Vec<Point3<f64>> {
        self.with_world(|w| w.line_object_mm(spacing_mm))
    }

    /// True drawn line in the base frame at `t_s`.
    pub fn line_base_mm(&self, t_s: f64, spacing_mm: f64) -> Vec<Point3<f64>> {
        self.with_world(|w| w.line_base_mm(t_s, spacing_mm))
    }

    /// True marker centres, object frame.
    pub fn markers_object_mm(&self) -> Vec<Point3<f64>> {
        self.with_world(|w| w.markers_object_mm())
    }

    /// True marker centres, camera frame, at `t_s`.
    pub fn markers_camera_mm(&self, t_s: f64) -> Vec<Point3<f64>> {
        self.with_world(|w| w.markers_camera_mm(t_s))
    }

    /// Which markers the camera sees now.
    pub fn markers_visible_now(&self) -> Vec<bool> {
        self.with_world(|w| {
            let now = w.time_s();
            w.markers_visible(&Snapshot {
                index: 0,
                time_s: now,
                base_from_probe: w.base_from_probe(),
                base_from_object: w.base_from_object(now),
            })
        })
    }

    /// True probe pose now.
    pub fn base_from_probe(&self) -> Isometry3<f64> {
        self.with_world(|w| w.base_from_probe())
    }

    /// True probe pose at a past time (interpolated between 200 Hz states).
    pub fn base_from_probe_at(&self, t_s: f64) -> Isometry3<f64> {
        self.with_world(|w| w.base_from_probe_at(t_s))
    }

    /// True probe velocity now, mm/s.
    pub fn probe_velocity_mm_s(&self) -> Vector3<f64> {
        self.with_world(|w| w.probe_velocity_mm_s())
    }

    /// True contact force now, N.
    pub fn contact_force_n(&self) -> f64 {
        self.with_world(|w| w.contact_force_n())
    }

    /// Probe indentation now, mm.
    pub fn indentation_mm(&self) -> f64 {
        self.with_world(|w| w.indentation_mm())
    }

    /// Times the arm's own force cap tripped.
    pub fn force_trips(&self) -> u32 {
        self.with_world(|w| w.force_trips())
    }

    /// True camera pose.
    pub fn base_from_camera(&self) -> Isometry3<f64> {
        self.with_world(|w| w.base_from_camera())
    }

    /// True camera intrinsics.
    pub fn intrinsics(&self) -> CameraIntrinsics {
        self.with_world(|w| w.intrinsics().clone())
    }

    /// The probe calibration (pixel to probe mm).
    pub fn probe_from_image(&self) -> Matrix4<f64> {
        self.with_world(|w| w.probe_from_image())
    }

    /// The scene in front of the camera now (for ad-hoc renders and truth queries).
    pub fn scene_now(&self) -> Scene {
        self.with_world(|w| w.scene_now())
    }

    /// The scenario.
    pub fn scenario(&self) -> Scenario {
        self.with_world(|w| w.scenario().clone())
    }
}
