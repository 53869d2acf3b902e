//! What every sweep session shares, whatever its devices (the digital twin, replay, the real system):
//! the run itself with the devices wrapped in the replay loggers, and the files it leaves.
//!
//! ```text
//!   Devices --LoggingRobot/LoggingMarkers/LoggingCamera--> run_sweep --> recording.igs.mha (RecordingWriter)
//!      |            robot.jsonl, markers.jsonl, camera/                 volume.mha, volume_uncompensated.mha
//!      |                                                                vessel{,_uncompensated}{.mha,_label.mha,.vtk,.stl,.json}
//!      |                                                                report.json, report.html
//!      +--> replay.toml: a SYSTEM.toml with every role `replay` over this folder (`marus sweep --config`)
//! ```

use std::path::{Path, PathBuf};
use std::sync::Arc;

use marus_drivers::Clock;
use marus_drivers::recording::{RecordingError, RecordingWriter};
use marus_drivers::replay::{LoggingCamera, LoggingMarkers, LoggingRobot, MarkerLogWriter, RobotLogWriter};
use marus_drivers::settings::InvalidSetting;
use marus_engine::io::{VolumeWriteOptions, write_volume};
use marus_engine::surface::Mesh;
use nalgebra::Isometry3;

use crate::controller::{ControllerConfig, SweepController};
use crate::interrupt::StopRequest;
use crate::report::{self, SweepReport, Truth};
use crate::runner::{Devices, Pacing, RunOptions, RunResult, run_sweep, uncompensated_volume};

/// Why a sweep session could not be run (a sweep that aborts is not an error: see the report).
#[derive(Debug, thiserror::Error)]
pub enum SessionError {
    /// The twin could not be built.
    #[error("digital twin: {0}")]
    Sim(#[from] marus_drivers::sim::SimError),
    /// The camera calibration failed.
    #[error("hand-eye calibration: {0}")]
    Calibration(#[source] ErrorSource),
    /// The configuration cannot be used.
    #[error(transparent)]
    Config(#[from] super::system::SystemConfigError),
    /// A scenario's sweep settings cannot be used (the key names the table: `controller.lead_mm`).
    #[error("scenario: {0}")]
    Scenario(#[source] InvalidSetting),
    /// The loop or volume settings cannot be used (keys of the `[run]` table).
    #[error("run options: {0}")]
    RunOptions(#[source] InvalidSetting),
    /// A device could not be opened or connected.
    #[error("{role}: {source}")]
    Device {
        /// The role (`robot`, `ultrasound`, `camera`, `markers`).
        role: &'static str,
        /// What failed.
        #[source]
        source: ErrorSource,
    },
    /// The run failed.
    #[error(transparent)]
    Run(#[from] crate::runner::RunError),
    /// Writing an output failed.
    #[error("writing {path}: {source}")]
    Output {
        /// The file.
        path: PathBuf,
        /// What failed.
        #[source]
        source: ErrorSource,
    },
}

/// The error a device, a writer or the calibration returned, kept whole (its own type and sources) for
/// the caller; only the command line turns it into words.
pub type ErrorSource = Box<dyn std::error::Error + Send + Sync>;

/// The files a sweep leaves.
#[derive(Debug, Clone)]
pub struct SweepFiles {
    /// `volume.mha` (absent when nothing was compounded).
    pub volume: Option<PathBuf>,
    /// `volume_uncompensated.mha`.
    pub volume_uncompensated: Option<PathBuf>,
    /// `recording.igs.mha`.
    pub recording: Option<PathBuf>,
    /// `report.json`.
    pub report_json: PathBuf,
    /// `report.html`.
    pub report_html: PathBuf,
    /// The replay inputs (`robot.jsonl`, `markers.jsonl`, `camera/`, `replay.toml`), when written.
    pub replay: Option<ReplayFiles>,
    /// The vessel's label volumes, surfaces and centre lines.
    pub vessel: VesselFiles,
}

/// What a later `marus sweep --config DIR/replay.toml` replays.
#[derive(Debug, Clone)]
pub struct ReplayFiles {
    /// Every robot state and command.
    pub robot_log: PathBuf,
    /// Every marker set.
    pub marker_log: PathBuf,
    /// The camera frames polled (the planning frame).
    pub camera_dir: PathBuf,
    /// The SYSTEM.toml replaying this folder.
    pub config: PathBuf,
}

/// Everything a session's run needs besides the devices and the controller.
pub struct SessionRun<'a> {
    /// Output folder.
    pub out_dir: &'a Path,
    /// Loop, compounding and volume settings.
    pub run_options: &'a RunOptions,
    /// The controller's settings (written into `replay.toml`).
    pub controller_config: &'a ControllerConfig,
    /// The calibration the controller plans with (written into `replay.toml`).
    pub base_from_camera: Isometry3<f64>,
    /// The volume's frame (object frame at the start) in the robot base frame's terms.
    pub object_from_base: Isometry3<f64>,
    /// Ground truth, on the digital twin.
    pub truth: Option<&'a dyn Truth>,
    /// RMS residual of the hand-eye calibration, when known, mm.
    pub calibration_rms_mm: Option<f64>,
    /// The clock the devices stamp with (times the logged commands).
    pub clock: Arc<dyn Clock>,
    /// Write `robot.jsonl`, `markers.jsonl`, `camera/` and `replay.toml`.
    pub save_replay_inputs: bool,
    /// The operator's stop (signals); a run nobody can interrupt gets a fresh one.
    pub stop: StopRequest,
}

/// A session's outcome.
#[derive(Debug)]
pub struct SessionOutcome {
    /// The report (also in `report.json`).
    pub report: SweepReport,
    /// The files written.
    pub files: SweepFiles,
}

fn output_error<E: Into<ErrorSource>>(path: &Path) -> impl FnOnce(E) -> SessionError + '_ {
    move |source| SessionError::Output {
        path: path.to_path_buf(),
        source: source.into(),
    }
}

/// Runs the sweep on `devices` (wrapped in the replay loggers when asked) and writes every output.
/// Whatever happens, everything recorded is written.
pub fn run_session(
    devices: &mut Devices<'_>,
    pacing: &mut dyn Pacing,
    controller: &mut SweepController,
    session: &SessionRun<'_>,
    observe: &mut dyn FnMut(&SweepController, f64),
) -> Result<SessionOutcome, SessionError> {
    let out_dir = session.out_dir;
    std::fs::create_dir_all(out_dir).map_err(|e| output_error(out_dir)(e))?;
    let recording_path = out_dir.join("recording.igs.mha");
    let mut recorder =
        RecordingWriter::create(&recording_path).map_err(|e| output_error(&recording_path)(e))?;
    let replay_files = ReplayFiles {
        robot_log: out_dir.join("robot.jsonl"),
        marker_log: out_dir.join("markers.jsonl"),
        camera_dir: out_dir.join("camera"),
        config: out_dir.join("replay.toml"),
    };
    let result = if session.save_replay_inputs {
        let robot_log = RobotLogWriter::create(&replay_files.robot_log)
            .map_err(|e| output_error(&replay_files.robot_log)(e))?;
        let marker_log = MarkerLogWriter::create(&replay_files.marker_log)
            .map_err(|e| output_error(&replay_files.marker_log)(e))?;
        let mut robot = LoggingRobot::new(&mut *devices.robot, robot_log, session.clock.clone());
        let mut markers = LoggingMarkers::new(&mut *devices.markers, marker_log);
        let mut camera = LoggingCamera::new(&mut *devices.camera, &replay_files.camera_dir);
        let mut logged = Devices {
            robot: &mut robot,
            ultrasound: &mut *devices.ultrasound,
            camera: &mut camera,
            markers: &mut markers,
        };
        run_sweep(
            &mut logged,
            pacing,
            controller,
            &mut recorder,
            session.run_options,
            &session.stop,
            observe,
        )
    } else {
        run_sweep(
            devices,
            pacing,
            controller,
            &mut recorder,
            session.run_options,
            &session.stop,
            observe,
        )
    };
    // The recording is finished whatever the run's outcome (the recorder also does it when dropped), and
    // `replay.toml` is written before a failed run returns, so what was logged can be replayed.
    let recorded = recorder.finish();
    let replay = if session.save_replay_inputs {
        let config = super::system::SystemConfig::replay_of(".", session);
        std::fs::write(&replay_files.config, config.to_toml_string())
            .map_err(|e| output_error(&replay_files.config)(e))?;
        Some(replay_files)
    } else {
        None
    };
    let result = result?;
    let recording = match recorded {
        Ok(_) => Some(recording_path),
        Err(RecordingError::Empty { .. }) => None,
        Err(e) => return Err(output_error(&recording_path)(e)),
    };
    let (report, mut files) = write_outputs(controller, &result, session)?;
    files.recording = recording;
    files.replay = replay;
    Ok(SessionOutcome { report, files })
}

/// Writes the volumes and the report of a finished run.
fn write_outputs(
    controller: &SweepController,
    result: &RunResult,
    session: &SessionRun<'_>,
) -> Result<(SweepReport, SweepFiles), SessionError> {
    let output = |name: &str| session.out_dir.join(name);
    let write = |name: &str, volume: &marus_engine::Volume| -> Result<PathBuf, SessionError> {
        let path = output(name);
        write_volume(&path, volume, VolumeWriteOptions::default()).map_err(|e| output_error(&path)(e))?;
        Ok(path)
    };
    let volume_path = result
        .volume
        .as_ref()
        .map(|v| write("volume.mha", v))
        .transpose()?;
    let uncompensated_name = output("volume_uncompensated.mha");
    let uncompensated = uncompensated_volume(&result.frames, &session.object_from_base, session.run_options)
        .map_err(|e| output_error(&uncompensated_name)(e))?;
    let uncompensated_path = uncompensated
        .as_ref()
        .map(|(v, _)| write("volume_uncompensated.mha", v))
        .transpose()?;
    let uncompensated_ref = uncompensated.as_ref().map(|(v, c)| (v, c.as_slice()));
    let (vessel_files, vessel_report, vessel_surfaces) = write_vessel(controller, result, session)?;
    let mut sweep_report = report::build(
        controller,
        result,
        uncompensated_ref,
        session.truth,
        session.run_options,
    );
    sweep_report.calibration_rms_mm = session.calibration_rms_mm;
    sweep_report.vessel_model = vessel_report;
    let report_json = output("report.json");
    let report_html = output("report.html");
    report::write_json(&report_json, &sweep_report).map_err(output_error(&report_json))?;
    report::html::write(
        &report_html,
        &sweep_report,
        controller,
        result.volume.as_ref(),
        uncompensated_ref.map(|(v, _)| v),
        [&vessel_surfaces[0], &vessel_surfaces[1]].map(Option::as_ref),
        session.truth,
    )
    .map_err(output_error(&report_html))?;
    Ok((
        sweep_report,
        SweepFiles {
            volume: volume_path,
            volume_uncompensated: uncompensated_path,
            recording: None,
            report_json,
            report_html,
            replay: None,
            vessel: vessel_files,
        },
    ))
}

/// The vessel's files, compensated and not: the label volumes, the surfaces and the centre lines.
#[derive(Debug, Clone, Default)]
pub struct VesselFiles {
    /// `vessel.mha` (probability 0-255), `vessel_label.mha` (0/1), `vessel.vtk`, `vessel.stl`,
    /// `vessel.json`, and the same with `_uncompensated`, for those written.
    pub written: Vec<PathBuf>,
}

/// What [`write_vessel`] wrote: the files, the report's figures of the vessel models, and the
/// surfaces (compensated, uncompensated) for the report's pictures.
type WrittenVessel = (VesselFiles, Option<report::VesselModelReport>, [Option<Mesh>; 2]);

/// Writes the vessel's files (see [`VesselFiles`]) and returns the report's figures of their models.
fn write_vessel(
    controller: &SweepController,
    result: &RunResult,
    session: &SessionRun<'_>,
) -> Result<WrittenVessel, SessionError> {
    let mut files = VesselFiles::default();
    let mut surfaces = [None, None];
    let Some(labels) = result.labels.as_ref() else {
        return Ok((files, None, surfaces));
    };
    let true_vessel = session.truth.and_then(|t| t.vessels_object().into_iter().next());
    let mut figures = [None, None];
    let output = |name: &str| session.out_dir.join(name);
    // The guide of the sections: the planned probe path in the object frame at the start.
    let guide: Vec<nalgebra::Point3<f64>> = controller
        .log()
        .initial_path
        .as_ref()
        .map(|path| {
            path.poses()
                .iter()
                .map(|pose| session.object_from_base * nalgebra::Point3::from(pose.translation.vector))
                .collect()
        })
        .unwrap_or_default();
    let uncompensated_frames: Vec<marus_engine::TrackedFrame> = result
        .frames
        .iter()
        .zip(&labels.masks)
        .map(|(frame, mask)| frame.with_image(mask.clone()))
        .collect();
    let uncompensated_labels = uncompensated_volume(
        &uncompensated_frames,
        &session.object_from_base,
        session.run_options,
    )
    .map_err(|e| output_error(&output("vessel_uncompensated.mha"))(e))?;
    let compensated = result.coverage.as_deref().map(|c| (&labels.volume, c));
    let uncompensated = uncompensated_labels.as_ref().map(|(v, c)| (v, c.as_slice()));
    for (k, (suffix, volume)) in [("", compensated), ("_uncompensated", uncompensated)]
        .into_iter()
        .enumerate()
    {
        let Some((volume, coverage)) = volume else {
            continue;
        };
        let mut write = |name: String, make: &dyn Fn(&std::path::Path) -> Result<(), ErrorSource>| {
            let path = output(&name);
            make(&path).map_err(|source| SessionError::Output {
                path: path.clone(),
                source,
            })?;
            files.written.push(path);
            Ok::<(), SessionError>(())
        };
        write(format!("vessel{suffix}.mha"), &|p| {
            write_volume(p, volume, VolumeWriteOptions::default()).map_err(Into::into)
        })?;
        write(format!("vessel{suffix}_label.mha"), &|p| {
            write_volume(
                p,
                &crate::vessel::thresholded(volume),
                VolumeWriteOptions::default(),
            )
            .map_err(Into::into)
        })?;
        let mesh = marus_engine::surface::isosurface(volume, 127.5);
        for extension in ["vtk", "stl"] {
            write(format!("vessel{suffix}.{extension}"), &|p| {
                marus_engine::io::write_mesh(p, &mesh, &format!("marus vessel surface{suffix}"))
                    .map_err(Into::into)
            })?;
        }
        let model = crate::vessel::vessel_model(volume, &guide, &crate::vessel::ModelSettings::default());
        write(format!("vessel{suffix}.json"), &|p| {
            let json = serde_json::to_string_pretty(&model).map_err(|e| Box::new(e) as ErrorSource)?;
            std::fs::write(p, json).map_err(Into::into)
        })?;
        surfaces[k] = Some(mesh);
        figures[k] = model.as_ref().map(|model| {
            let truth = true_vessel.as_ref().map(|(centerline, radius)| {
                crate::vessel::label_agreement(volume, coverage, model, centerline, *radius)
            });
            report::VesselModelFigures::of(model, truth)
        });
    }
    let [compensated, uncompensated] = figures;
    Ok((
        files,
        Some(report::VesselModelReport {
            segmentation: labels.summary,
            compensated,
            uncompensated,
        }),
        surfaces,
    ))
}
