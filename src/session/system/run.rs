//! A sweep on the devices a `SYSTEM.toml` names, with the command line's overrides of its `[run]`; every
//! role `sim` runs the twin session on the file's scenario instead.

use std::path::{Path, PathBuf};

use marus_drivers::settings::InvalidSetting;
use marus_drivers::sim::Scenario;
use marus_engine::compound::{BackendChoice, Method};

use super::devices::device_error;
use super::{SystemConfig, SystemConfigError};
use crate::controller::SweepController;
use crate::interrupt::StopRequest;
use crate::runner::{Devices, RunOptions};
use crate::session::common::{SessionError, SessionOutcome, SessionRun, run_session};
use crate::session::twin::{TwinOptions, run_twin_sweep};

/// Settings given on the command line that override the file's `[run]`.
#[derive(Debug, Clone, Default)]
pub struct RunOverrides {
    /// Voxel spacing, mm.
    pub spacing_mm: Option<f64>,
    /// Compounding method.
    pub method: Option<Method>,
    /// Compounding backend.
    pub backend: Option<BackendChoice>,
    /// The learned lumen segmenter's ONNX model (made absolute from the working folder).
    pub segmenter_model: Option<PathBuf>,
    /// The operator's stop (signals), not a `[run]` setting: it comes with the command line's run.
    pub stop: StopRequest,
}

impl RunOverrides {
    /// `run` with the given settings replaced.
    pub fn apply(&self, run: &mut RunOptions) {
        if let Some(spacing_mm) = self.spacing_mm {
            run.spacing_mm = spacing_mm;
        }
        if let Some(method) = self.method {
            run.method = method;
        }
        if let Some(backend) = self.backend {
            run.backend = backend;
        }
        if let Some(model) = &self.segmenter_model {
            run.segmenter_model = Some(std::path::absolute(model).unwrap_or_else(|_| model.clone()));
        }
    }
}

/// Runs the sweep `config_path` describes and writes everything (the replay inputs included) into
/// `out_dir`. `progress` sees the controller after every loop iteration.
pub fn run_system(
    config_path: &Path,
    overrides: &RunOverrides,
    out_dir: &Path,
    progress: &mut dyn FnMut(&SweepController, f64),
) -> Result<SessionOutcome, SessionError> {
    let mut config = SystemConfig::from_file(config_path)?;
    let dir = config_path.parent().unwrap_or_else(|| Path::new("."));
    config.run.resolve_paths(dir);
    overrides.apply(&mut config.run);
    config.validate(config_path)?;
    if config.all_sim() == Some(true) {
        return run_sim(&config, dir, &overrides.stop, out_dir, progress);
    }
    std::fs::create_dir_all(out_dir).map_err(|e| SessionError::Output {
        path: out_dir.to_path_buf(),
        source: e.into(),
    })?;
    if config.any_replay() {
        let folder = dir.join(config.replay.clone().unwrap_or_default().folder);
        let same = match (folder.canonicalize(), out_dir.canonicalize()) {
            (Ok(a), Ok(b)) => a == b,
            _ => false,
        };
        if same {
            return Err(SessionError::Config(SystemConfigError::invalid(
                config_path,
                InvalidSetting::new(
                    "replay.folder",
                    format!(
                        "is the output folder {}: the replay would overwrite what it plays; choose another \
                         --output",
                        out_dir.display()
                    ),
                ),
            )));
        }
    }
    let (base_from_camera, object_from_base) = config.calibration(config_path, dir)?;
    let mut devices = config.open_devices(config_path, dir)?;
    let intrinsics = devices.camera.intrinsics().map_err(device_error("camera"))?;
    let controller_config = config.controller_config();
    let run_options = config.run_options();
    let mut controller = SweepController::new(
        controller_config.clone(),
        intrinsics,
        base_from_camera,
        object_from_base,
    );
    let session = SessionRun {
        out_dir,
        run_options: &run_options,
        controller_config: &controller_config,
        base_from_camera,
        object_from_base,
        truth: None,
        calibration_rms_mm: None,
        clock: devices.clock.clone(),
        save_replay_inputs: true,
        stop: overrides.stop.clone(),
    };
    let mut role_devices = Devices {
        robot: devices.robot.as_mut(),
        ultrasound: devices.ultrasound.as_mut(),
        camera: devices.camera.as_mut(),
        markers: devices.markers.as_mut(),
    };
    run_session(
        &mut role_devices,
        devices.pacing.as_mut(),
        &mut controller,
        &session,
        progress,
    )
}

/// Every role `sim`: the twin session with the file's scenario (or the built-in demo).
fn run_sim(
    config: &SystemConfig,
    dir: &Path,
    stop: &StopRequest,
    out_dir: &Path,
    progress: &mut dyn FnMut(&SweepController, f64),
) -> Result<SessionOutcome, SessionError> {
    let scenario = match config.sim.as_ref().and_then(|s| s.scenario.as_ref()) {
        Some(file) => Scenario::from_file(&dir.join(file)).map_err(|e| SessionError::Sim(e.into()))?,
        None => Scenario::builtin_demo(),
    };
    let mut options = TwinOptions::with_run(config.run_options());
    options.stop = stop.clone();
    let sweep = run_twin_sweep(scenario, &options, out_dir, progress)?;
    Ok(SessionOutcome {
        report: sweep.report,
        files: sweep.files,
    })
}
