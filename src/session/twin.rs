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

use marus_drivers::Clock;
use marus_drivers::sim::{Scenario, Sim, SimClock, SimHandle, SimOptions};
use marus_engine::compound::{BackendChoice, CompoundConfig, CompounderOptions, Method};
use marus_pipeline::calibration::calibrate_hand_eye;
use marus_pipeline::calibration::robust::RobustParams;
use nalgebra::{Isometry3, Point3, Vector3};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, Normal};

pub use super::common::{SessionError, SweepFiles};
use super::common::{SessionRun, run_session};
use crate::controller::runner::{Devices, Pacing, RunOptions};
use crate::controller::{ControllerConfig, SweepController};
use crate::report::{SweepReport, Truth};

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
    /// Voxel spacing of the volumes, mm.
    pub spacing_mm: f64,
    /// Compounding method.
    pub method: Method,
    /// Compounding backend.
    pub backend: BackendChoice,
    /// Noise of the calibration point pairs (camera and robot), mm; 0 uses the true `base_from_camera`.
    pub calibration_noise_mm: f64,
    /// Sweeps longer than this (simulated time) are aborted, s.
    pub max_duration_s: f64,
    /// The twin's own settings (robot, probe, camera, markers).
    pub sim: SimOptions,
}

impl Default for TwinOptions {
    fn default() -> Self {
        Self {
            spacing_mm: 0.5,
            method: Method::Nearest,
            backend: BackendChoice::Auto,
            calibration_noise_mm: 0.3,
            max_duration_s: 600.0,
            sim: SimOptions::default(),
        }
    }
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
    let noise = Normal::new(0.0, noise_mm).map_err(|e| SessionError::Calibration(e.to_string()))?;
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
        .map_err(|e| SessionError::Calibration(e.to_string()))?;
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
    let seed = scenario.noise.seed;
    let sweep_speed = scenario.sweep.speed_mm_s;
    let sweep_force = scenario.sweep.force_n;
    let mut sim = Sim::new(scenario, options.sim.clone())?;
    let handle: SimHandle = sim.handle.clone();
    let truth_base_from_object = handle.base_from_object(0.0);
    let (base_from_camera, calibration_rms_mm) = simulated_calibration(
        &handle.base_from_camera(),
        &Point3::from(truth_base_from_object.translation.vector),
        options.calibration_noise_mm,
        seed,
    )?;
    let config = ControllerConfig {
        sweep_speed_mm_s: sweep_speed,
        contact_force_n: sweep_force,
        // The controller keeps its own (patient-safe) force and speed caps; where the arm can reach is
        // the twin's.
        safety: marus_drivers::SafetyLimits {
            workspace: options.sim.robot.limits.workspace,
            ..ControllerConfig::default().safety
        },
        ..ControllerConfig::default()
    };
    let object_from_base = truth_base_from_object.inverse();
    let mut controller = SweepController::new(
        config.clone(),
        handle.intrinsics(),
        base_from_camera,
        object_from_base,
    );
    let run_options = RunOptions {
        compound: CompoundConfig {
            method: options.method,
            ..CompoundConfig::default()
        },
        compounder: CompounderOptions {
            backend: options.backend,
            ..CompounderOptions::default()
        },
        spacing_mm: options.spacing_mm,
        max_duration_s: options.max_duration_s,
        ..RunOptions::default()
    };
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
        run_options: &run_options,
        controller_config: &config,
        base_from_camera,
        object_from_base,
        truth: Some(&handle as &dyn Truth),
        calibration_rms_mm: Some(calibration_rms_mm),
        clock: Arc::new(sim.clock.clone()),
        save_replay_inputs: true,
    };
    let outcome = run_session(&mut devices, &mut pacing, &mut controller, &session, &mut observe)?;
    Ok(TwinSweep {
        report: outcome.report,
        files: outcome.files,
        truth: handle,
    })
}
