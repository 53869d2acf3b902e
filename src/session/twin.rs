//! A sweep on the digital twin: builds the simulated devices of a scenario, calibrates the camera the way
//! the paper does (paired points), runs the controller, and writes the volumes, the recording and the
//! report into the output folder, with what a replay needs (`robot.jsonl`, `markers.jsonl`, `camera/`,
//! `replay.toml`; see [`super::common`]). Whatever happens, everything recorded is written.
//!
//! ```text
//!   Scenario --Sim::new--> robot, probe, camera, markers (+ ground truth)
//!        |                      |
//!        |      hand-eye calibration from 8 noisy point pairs (paper Sec. II-B) -> base_from_camera
//!        v                      v
//!   run_session(SweepController) --> volume.mha, volume_uncompensated.mha, recording.igs.mha, report.{json,html}
//!                                    robot.jsonl, markers.jsonl, camera/, replay.toml
//! ```

use std::path::Path;
use std::sync::Arc;

use marus_drivers::settings::InvalidSetting;
use marus_drivers::sim::{Scenario, Sim, SimClock, SimHandle, SimOptions};
use marus_drivers::{Clock, SafetyLimits};
use marus_pipeline::calibration::calibrate_hand_eye;
use marus_pipeline::calibration::robust::RobustParams;
use nalgebra::{Isometry3, Point3, Vector3};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, Normal};
use serde::Deserialize as _;

pub use super::common::{SessionError, SweepFiles};
use super::common::{SessionRun, run_session};
use crate::controller::{ControllerConfig, SweepController};
use crate::interrupt::StopRequest;
use crate::report::{SweepReport, Truth};
use crate::runner::{Devices, Pacing, RunOptions};

impl Truth for SimHandle {
    fn base_from_object(&self, t_s: f64) -> Isometry3<f64> {
        SimHandle::base_from_object(self, t_s)
    }
    fn line_object_mm(&self) -> Vec<Point3<f64>> {
        SimHandle::line_object_mm(self, 0.5)
    }
    fn vessels_object(&self) -> Vec<(Vec<Point3<f64>>, f64)> {
        SimHandle::vessels_object(self)
            .into_iter()
            .map(|v| (v.centerline_mm, v.radius_mm))
            .collect()
    }
    fn motion_starts_s(&self) -> Vec<Option<f64>> {
        SimHandle::motion_start_times_s(self)
    }
}

/// Settings of a twin sweep that are not in the scenario.
#[derive(Debug, Clone)]
pub struct TwinOptions {
    /// The loop and the volumes (`SYSTEM.toml`'s `[run]`, or the command line's).
    pub run: RunOptions,
    /// Noise of the calibration point pairs (camera and robot), mm; 0 uses the true `base_from_camera`.
    pub calibration_noise_mm: f64,
    /// The twin's own settings (robot, probe, camera, markers).
    pub sim: SimOptions,
    /// The operator's stop (signals).
    pub stop: StopRequest,
}

/// The paper's hand-eye calibration residuals are a few tenths of a millimetre; the twin's calibration
/// pairs get noise of that size.
pub const TWIN_CALIBRATION_NOISE_MM: f64 = 0.3;

impl Default for TwinOptions {
    fn default() -> Self {
        Self::with_run(RunOptions::default())
    }
}

impl TwinOptions {
    /// The twin's defaults with `run`.
    pub fn with_run(run: RunOptions) -> Self {
        Self {
            run,
            calibration_noise_mm: TWIN_CALIBRATION_NOISE_MM,
            sim: SimOptions::default(),
            stop: StopRequest::new(),
        }
    }
}

/// The controller settings of a twin sweep: the scenario's `[controller]` table over the defaults, its
/// `[sweep]` speed and force, and the patient-safe force and speed caps with the twin arm's workspace.
pub fn twin_controller_config(
    scenario: &Scenario,
    sim: &SimOptions,
) -> Result<ControllerConfig, InvalidSetting> {
    for (key, sweep_key) in [("sweep_speed_mm_s", "speed"), ("contact_force_n", "force")] {
        if scenario.controller.contains_key(key) {
            return Err(InvalidSetting::new(
                format!("controller.{key}"),
                format!("is the scenario's [sweep] {sweep_key}: set it there"),
            ));
        }
    }
    let table = toml::Value::Table(scenario.controller.clone());
    let config = ControllerConfig::deserialize(table)
        .map_err(|e| InvalidSetting::new("controller", e.to_string().trim_end().to_string()))?;
    let config = ControllerConfig {
        sweep_speed_mm_s: scenario.sweep.speed_mm_s,
        contact_force_n: scenario.sweep.force_n,
        // The controller keeps its own (patient-safe) force and speed caps; where the arm can reach is
        // the twin's.
        safety: SafetyLimits::default().with_workspace(&sim.robot.limits.workspace()),
        ..config
    };
    config.validate().map_err(|e| e.under("controller"))?;
    Ok(config)
}

/// What a twin sweep produced.
#[derive(Debug)]
pub struct TwinSweep {
    /// The report (also written as `report.json`).
    pub report: SweepReport,
    /// The files written.
    pub files: SweepFiles,
    /// The twin's ground truth, for checks after the run.
    pub truth: SimHandle,
}

struct SimPacing {
    clock: SimClock,
}

impl Pacing for SimPacing {
    fn now_s(&self) -> f64 {
        self.clock.now_s()
    }
    fn advance(&mut self, dt_s: f64) {
        self.clock.advance(dt_s);
    }
}

/// The paper's calibration (Sec. II-B) on the twin: eight chessboard intersections on two boards at
/// different heights, measured by the camera and touched with the robot, with noise; `base_from_camera`
/// by the pipeline's robust fit. Returns the estimate and its RMS residual.
pub fn simulated_calibration(
    truth_base_from_camera: &Isometry3<f64>,
    workspace_centre: &Point3<f64>,
    noise_mm: f64,
    seed: u64,
) -> Result<(Isometry3<f64>, f64), SessionError> {
    if noise_mm <= 0.0 {
        return Ok((*truth_base_from_camera, 0.0));
    }
    let mut rng = ChaCha8Rng::seed_from_u64(seed ^ 0xca11_b4a7);
    let noise = Normal::new(0.0, noise_mm).map_err(|e| SessionError::Calibration(e.into()))?;
    let mut camera = Vec::new();
    let mut base = Vec::new();
    for board in 0..2 {
        let height = if board == 0 { 0.0 } else { 80.0 };
        for corner in 0..4 {
            let x = if corner % 2 == 0 { -60.0 } else { 60.0 } + rng.random_range(-10.0..10.0);
            let y = if corner / 2 == 0 { -40.0 } else { 40.0 } + rng.random_range(-10.0..10.0);
            let p_base = workspace_centre + Vector3::new(x + f64::from(board) * 30.0, y, height);
            let jitter =
                |rng: &mut ChaCha8Rng| Vector3::new(noise.sample(rng), noise.sample(rng), noise.sample(rng));
            base.push(p_base + jitter(&mut rng));
            camera.push(truth_base_from_camera.inverse() * p_base + jitter(&mut rng));
        }
    }
    let calibration = calibrate_hand_eye(&camera, &base, &RobustParams::default())
        .map_err(|e| SessionError::Calibration(e.into()))?;
    Ok((calibration.base_from_camera, calibration.rms_mm))
}

/// Runs `scenario` on the twin and writes everything into `out_dir`. `progress` sees the controller
/// after every loop iteration.
pub fn run_twin_sweep(
    scenario: Scenario,
    options: &TwinOptions,
    out_dir: &Path,
    progress: &mut dyn FnMut(&SweepController, f64),
) -> Result<TwinSweep, SessionError> {
    options.run.validate().map_err(SessionError::RunOptions)?;
    let config = twin_controller_config(&scenario, &options.sim).map_err(SessionError::Scenario)?;
    let seed = scenario.noise.seed;
    let mut sim = Sim::new(scenario, options.sim.clone())?;
    let handle: SimHandle = sim.handle.clone();
    let truth_base_from_object = handle.base_from_object(0.0);
    let (base_from_camera, calibration_rms_mm) = simulated_calibration(
        &handle.base_from_camera(),
        &Point3::from(truth_base_from_object.translation.vector),
        options.calibration_noise_mm,
        seed,
    )?;
    let object_from_base = truth_base_from_object.inverse();
    let mut controller = SweepController::new(
        config.clone(),
        handle.intrinsics(),
        base_from_camera,
        object_from_base,
    );
    let mut pacing = SimPacing {
        clock: sim.clock.clone(),
    };
    let mut path_reported = false;
    let mut observe = |controller: &SweepController, now_s: f64| {
        if let Some(path) = controller.path() {
            if !path_reported {
                let points: Vec<Point3<f64>> = path
                    .poses()
                    .iter()
                    .map(|p| Point3::from(p.translation.vector))
                    .collect();
                handle.set_planned_path(&points);
                path_reported = true;
            }
            handle.report_sweep_progress(controller.status().progress);
        }
        progress(controller, now_s);
    };
    let mut devices = Devices {
        robot: &mut sim.robot,
        ultrasound: &mut sim.ultrasound,
        camera: &mut sim.camera,
        markers: &mut sim.markers,
    };
    let session = SessionRun {
        out_dir,
        run_options: &options.run,
        controller_config: &config,
        base_from_camera,
        object_from_base,
        truth: Some(&handle as &dyn Truth),
        calibration_rms_mm: Some(calibration_rms_mm),
        clock: Arc::new(sim.clock.clone()),
        save_replay_inputs: true,
        stop: options.stop.clone(),
    };
    let outcome = run_session(&mut devices, &mut pacing, &mut controller, &session, &mut observe)?;
    Ok(TwinSweep {
        report: outcome.report,
        files: outcome.files,
        truth: handle,
    })
}
