//! The loop around the pure [`SweepController`]: polls the devices (any implementation of the role
//! traits: the digital twin, replay or the real drivers), feeds the controller, carries out its
//! commands (robot, live compounding, recording) and lets time pass through a [`Pacing`].
//!
//! ```text
//!   devices --poll--> Event --SweepController::step--> Command --> robot | Compounder | RecordingWriter
//! ```
//!
//! The live [`Compounder`] is created when the first frame is to be compounded, on a box around the
//! planned sweep in the object frame (the frames' footprints plus a margin), so its geometry is known
//! before the frames arrive; segment corrections are applied to it as they are decided.

use std::path::{Path, PathBuf};
use std::time::Instant;

use marus_drivers::recording::{RecordingError, RecordingWriter};
use marus_drivers::settings::{InvalidSetting, at_least, positive};
use marus_drivers::{DeviceError, MarkerSource, RgbdCamera, RobotArm, SafetyViolation, UltrasoundSource};
use marus_engine::compound::{
    Accumulation, BackendChoice, CompoundConfig, CompoundError, Compounder, CompounderOptions, GeometrySpec,
    Method, compound,
};
use marus_engine::{BackendInfo, SegmentId, TrackedFrame, Volume, VolumeGeometry};
use nalgebra::{Isometry3, Matrix4, Point3, Vector3, Vector4};
use serde::{Deserialize, Serialize};

use crate::controller::machine::{DeviceRole, FaultKind, FaultResponse};
use crate::controller::{Command, Event, SweepController};
use crate::interrupt::StopRequest;
use crate::vessel::{FrameLabeller, LiveLabels, RunLabels, SegmenterChoice};

/// The devices of one sweep, one per role.
pub struct Devices<'a> {
    /// The arm.
    pub robot: &'a mut dyn RobotArm,
    /// The probe.
    pub ultrasound: &'a mut dyn UltrasoundSource,
    /// The RGB-D camera (polled while planning).
    pub camera: &'a mut dyn RgbdCamera,
    /// The marker source.
    pub markers: &'a mut dyn MarkerSource,
}

/// How time passes between two loop iterations: a simulated clock is advanced, a real one waited for.
pub trait Pacing {
    /// The system clock now, s.
    fn now_s(&self) -> f64;
    /// Lets `dt_s` pass.
    fn advance(&mut self, dt_s: f64);
}

/// Settings of [`run_sweep`]: the loop and the volumes (the `[run]` table of `SYSTEM.toml` and of a
/// scenario file). Compounding settings not named here are the engine's defaults.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct RunOptions {
    /// Controller loop period, s.
    pub tick_s: f64,
    /// The sweep is aborted after this long, s.
    pub max_duration_s: f64,
    /// Isotropic voxel spacing of the volumes, mm.
    pub spacing_mm: f64,
    /// Compounding method of the live volume and of the uncompensated one: `pnn`, `linear` or `vnn`.
    pub method: Method,
    /// Compounding backend: `auto`, `gpu` or `cpu`.
    pub backend: BackendChoice,
    /// How MEAN accumulates: `order-free` (the true weighted mean) or `plus` (PLUS's running mean,
    /// rounded at every step).
    pub accumulation: Accumulation,
    /// Margin around the planned sweep's footprint in the live volume, mm.
    pub volume_margin_mm: f64,
    /// The learned lumen segmenter's model, an ONNX file (a U-Net; needs marus built with the `onnx`
    /// feature); absent: the classical segmenter. Relative to the configuration file's folder.
    pub segmenter_model: Option<PathBuf>,
}

impl Default for RunOptions {
    /// The compounding choices are the engine's own defaults.
    fn default() -> Self {
        let compound = CompoundConfig::default();
        Self {
            tick_s: 0.005,
            max_duration_s: 900.0,
            spacing_mm: 0.5,
            method: compound.method,
            backend: CompounderOptions::default().backend,
            accumulation: compound.accumulation,
            volume_margin_mm: 10.0,
            segmenter_model: None,
        }
    }
}

impl RunOptions {
    /// Checks every value; keys are relative to the `[run]` table.
    pub fn validate(&self) -> Result<(), InvalidSetting> {
        positive("tick_s", self.tick_s)?;
        positive("max_duration_s", self.max_duration_s)?;
        positive("volume_margin_mm", self.volume_margin_mm)?;
        at_least("spacing_mm", self.spacing_mm, 0.1, "mm")?;
        if let Some(path) = &self.segmenter_model {
            // Loaded here, before any device moves, so that a wrong model file stops the run at once
            // instead of leaving a sweep without its vessel.
            FrameLabeller::new(&SegmenterChoice::Model(path.clone()))
                .map_err(|e| InvalidSetting::new("segmenter_model", e.to_string()))?;
        }
        Ok(())
    }

    /// A relative `segmenter_model` made absolute from `dir` (the configuration file's folder), so
    /// that the run, and the replay configuration it writes, find the file from anywhere.
    pub fn resolve_paths(&mut self, dir: &Path) {
        if let Some(path) = self.segmenter_model.as_mut()
            && path.is_relative()
        {
            let joined = dir.join(&*path);
            *path = std::path::absolute(&joined).unwrap_or(joined);
        }
    }

    /// The compounding settings of the volumes.
    pub fn compound_config(&self) -> CompoundConfig {
        CompoundConfig {
            method: self.method,
            accumulation: self.accumulation,
            ..CompoundConfig::default()
        }
    }

    /// The compounder's backend and limits.
    pub fn compounder_options(&self) -> CompounderOptions {
        CompounderOptions {
            backend: self.backend,
            ..CompounderOptions::default()
        }
    }
}

/// Why a run could not be carried out (the sweep's own aborts are not errors: see the log).
#[derive(Debug, thiserror::Error)]
pub enum RunError {
    /// Compounding failed (bad geometry, GPU error).
    #[error("compounding: {0}")]
    Compound(#[from] CompoundError),
    /// Recording failed.
    #[error("recording: {0}")]
    Record(#[from] RecordingError),
}

/// What a run produced.
#[derive(Debug)]
pub struct RunResult {
    /// The compensated volume (object frame at the start), if any frame was compounded.
    pub volume: Option<Volume>,
    /// Its accumulation buffer (non-zero where a frame reached the voxel).
    pub coverage: Option<Vec<u16>>,
    /// Every compounded frame with its segment-local (base) pose, in order.
    pub frames: Vec<TrackedFrame>,
    /// The segment corrections applied (`reference_from_segment`).
    pub corrections: Vec<(SegmentId, Isometry3<f64>)>,
    /// The compounder's backend, when one was created.
    pub backend: Option<BackendInfo>,
    /// Seconds spent in the compounder (adding frames, corrections, the final snapshot).
    pub compound_seconds: f64,
    /// Frames written to the recording.
    pub recorded_frames: usize,
    /// The device errors the sweep ended on, and the time limit when it ran out (every fault, with the
    /// controller's response, is in the controller's log).
    pub device_errors: Vec<String>,
    /// What the ultrasound source received but could not use, in words (for example IMAGEs from an
    /// unexpected device name), as it said at the end of the run; and a label volume given up.
    pub device_warnings: Vec<String>,
    /// The vessel's label volume on the live volume's grid, with each frame's mask (see
    /// [`crate::vessel`]); `None` when nothing was compounded.
    pub labels: Option<RunLabels>,
}

impl RunResult {
    /// Frames compounded per second of compounder time.
    pub fn frames_per_s(&self) -> f64 {
        if self.compound_seconds > 0.0 {
            self.frames.len() as f64 / self.compound_seconds
        } else {
            0.0
        }
    }
}

/// Runs one sweep to its end (done, aborted or interrupted through `stop`). `observe` is called after
/// every loop iteration with the controller (for progress displays and the digital twin's
/// progress-triggered motions).
pub fn run_sweep(
    devices: &mut Devices<'_>,
    pacing: &mut dyn Pacing,
    controller: &mut SweepController,
    recorder: &mut RecordingWriter,
    options: &RunOptions,
    stop: &StopRequest,
    observe: &mut dyn FnMut(&SweepController, f64),
) -> Result<RunResult, RunError> {
    let mut interrupted = false;
    let mut live = LiveVolume::new(options);
    let mut time_limit_error = None;
    let mut last_robot_time = f64::NEG_INFINITY;
    let started = pacing.now_s();
    let fault = |controller: &mut SweepController, role: DeviceRole, error: &DeviceError, now_s: f64| {
        let (kind, message) = (FaultKind::of(error), error.to_string());
        controller.step(Event::DeviceFault { role, kind, message }, now_s)
    };
    loop {
        let now_s = pacing.now_s();
        let mut commands = Vec::new();
        match devices.robot.latest_state() {
            Ok(Some(state)) if state.time_s > last_robot_time => {
                last_robot_time = state.time_s;
                commands.extend(controller.step(Event::Robot(state), now_s));
            }
            Ok(_) => {}
            Err(e) => commands.extend(fault(controller, DeviceRole::Robot, &e, now_s)),
        }
        match devices.markers.poll() {
            Ok(sets) => {
                for set in sets {
                    commands.extend(controller.step(Event::Markers(set), now_s));
                }
            }
            Err(e) => commands.extend(fault(controller, DeviceRole::Markers, &e, now_s)),
        }
        if controller.wants_camera() {
            match devices.camera.poll() {
                Ok(Some(frame)) => commands.extend(controller.step(Event::Camera(Box::new(frame)), now_s)),
                Ok(None) => {}
                Err(e) => commands.extend(fault(controller, DeviceRole::Camera, &e, now_s)),
            }
        }
        match devices.ultrasound.poll() {
            Ok(frames) => {
                for frame in frames {
                    commands.extend(controller.step(Event::Ultrasound(Box::new(frame)), now_s));
                }
            }
            Err(e) => commands.extend(fault(controller, DeviceRole::Ultrasound, &e, now_s)),
        }
        if !interrupted && let Some(by) = stop.requested_by() {
            interrupted = true;
            commands.extend(controller.step(Event::Interrupt { by }, now_s));
        }
        commands.extend(controller.step(Event::Tick, now_s));
        if now_s - started > options.max_duration_s && !controller.finished() {
            let limit_s = options.max_duration_s;
            time_limit_error = Some(format!("the sweep did not finish within {limit_s:.0} s"));
            commands.extend(controller.step(Event::TimeLimit { limit_s }, now_s));
        }
        for command in commands {
            let follow_up = match command {
                Command::Robot(command) => devices.robot.command(&command).err(),
                Command::StopRobot => {
                    let stopped = devices.robot.stop();
                    if interrupted && stopped.is_ok() {
                        stop.note_stop_sent();
                    }
                    stopped.err()
                }
                Command::Compound(frame) => {
                    live.add(&frame, controller)?;
                    None
                }
                Command::SetSegmentCorrection {
                    segment,
                    reference_from_segment,
                } => {
                    live.correct(segment, reference_from_segment);
                    None
                }
                Command::Record(frame) => {
                    recorder.record(&frame)?;
                    None
                }
            };
            if let Some(error) = follow_up {
                // A failed command ends the sweep (its own commands, a stop, are carried out), except a
                // refusal on a stale state.
                let message = error.to_string();
                // A driver refuses to move on a stale state (the iiwa's does): the robot holds, and that
                // is the same fault as the late state itself, answered by halting while it lasts.
                let stale = matches!(
                    error,
                    DeviceError::Refused {
                        violation: SafetyViolation::StaleState { .. },
                        ..
                    }
                );
                let failed = if stale {
                    Event::DeviceFault {
                        role: DeviceRole::Robot,
                        kind: FaultKind::Late,
                        message,
                    }
                } else {
                    Event::CommandFailed {
                        kind: FaultKind::of(&error),
                        message,
                    }
                };
                for command in controller.step(failed, now_s) {
                    if let Command::StopRobot = command {
                        let _ = devices.robot.stop();
                    }
                }
            }
        }
        observe(controller, now_s);
        if controller.finished() {
            break;
        }
        pacing.advance(options.tick_s);
    }
    let recorded_frames = recorder.frames();
    // The faults the sweep ended on: skipped and halted-while-stale ones are in the log's faults.
    let device_errors = controller
        .log()
        .faults
        .iter()
        .filter(|f| f.response == FaultResponse::Aborted)
        .map(|f| f.message.clone())
        .chain(time_limit_error)
        .collect();
    let mut result = live.finish(recorded_frames, device_errors)?;
    result.device_warnings.extend(
        devices
            .ultrasound
            .warnings()
            .into_iter()
            .map(|w| format!("{}: {w}", devices.ultrasound.name())),
    );
    Ok(result)
}

/// The live compounder and what is needed to redo its work, and the vessel's label volume beside it.
struct LiveVolume<'a> {
    options: &'a RunOptions,
    compounder: Option<Compounder>,
    labels: Option<LiveLabels>,
    /// Why the label volume was given up (the grey volume and the recording go on without it).
    labels_failed: Option<String>,
    frames: Vec<TrackedFrame>,
    corrections: Vec<(SegmentId, Isometry3<f64>)>,
    seconds: f64,
}

impl<'a> LiveVolume<'a> {
    fn new(options: &'a RunOptions) -> Self {
        Self {
            options,
            compounder: None,
            labels: None,
            labels_failed: None,
            frames: Vec::new(),
            corrections: Vec::new(),
            seconds: 0.0,
        }
    }

    fn add(&mut self, frame: &TrackedFrame, controller: &SweepController) -> Result<(), CompoundError> {
        let started = Instant::now();
        if self.compounder.is_none() {
            let geometry = planned_geometry(controller, frame, self.options)?;
            let mut compounder = Compounder::new(
                geometry,
                self.options.compound_config(),
                self.options.compounder_options(),
            )?;
            compounder.set_segment_correction(0, controller.segment_correction_of(0));
            for (segment, correction) in &self.corrections {
                compounder.set_segment_correction(*segment, *correction);
            }
            match LiveLabels::new(
                compounder.geometry().clone(),
                &self.options.compound_config(),
                self.options.compounder_options(),
                &SegmenterChoice::from_model(self.options.segmenter_model.as_deref()),
            ) {
                Ok(mut labels) => {
                    labels.correct(0, controller.segment_correction_of(0));
                    for (segment, correction) in &self.corrections {
                        labels.correct(*segment, *correction);
                    }
                    self.labels = Some(labels);
                }
                Err(e) => self.labels_failed = Some(e.to_string()),
            }
            self.compounder = Some(compounder);
        }
        if let Some(compounder) = self.compounder.as_mut() {
            compounder.add_frame(frame)?;
        }
        if let Some(labels) = self.labels.as_mut()
            && let Err(e) = labels.add(frame)
        {
            self.labels = None;
            self.labels_failed = Some(e.to_string());
        }
        self.frames.push(frame.clone());
        self.seconds += started.elapsed().as_secs_f64();
        Ok(())
    }

    fn correct(&mut self, segment: SegmentId, reference_from_segment: Isometry3<f64>) {
        self.corrections.push((segment, reference_from_segment));
        if let Some(compounder) = self.compounder.as_mut() {
            compounder.set_segment_correction(segment, reference_from_segment);
        }
        if let Some(labels) = self.labels.as_mut() {
            labels.correct(segment, reference_from_segment);
        }
    }

    fn finish(mut self, recorded_frames: usize, device_errors: Vec<String>) -> Result<RunResult, RunError> {
        let started = Instant::now();
        let (volume, coverage) = match self.compounder.as_mut() {
            Some(compounder) => (Some(compounder.snapshot()?), Some(compounder.accumulation()?)),
            None => (None, None),
        };
        let labels = match self.labels.take().map(LiveLabels::finish) {
            Some(Ok(labels)) => Some(labels),
            Some(Err(e)) => {
                self.labels_failed = Some(e.to_string());
                None
            }
            None => None,
        };
        self.seconds += started.elapsed().as_secs_f64();
        Ok(RunResult {
            volume,
            coverage,
            backend: self.compounder.as_ref().map(|c| c.backend_info().clone()),
            frames: self.frames,
            corrections: self.corrections,
            compound_seconds: self.seconds,
            recorded_frames,
            device_errors,
            device_warnings: self
                .labels_failed
                .map(|e| format!("the vessel's label volume was given up: {e}"))
                .into_iter()
                .collect(),
            labels,
        })
    }
}

/// The live volume's box: the footprint of every planned pose's image in the object frame at the start,
/// plus a margin (re-registered segments land inside it up to the registration error).
fn planned_geometry(
    controller: &SweepController,
    frame: &TrackedFrame,
    options: &RunOptions,
) -> Result<VolumeGeometry, CompoundError> {
    let path = controller
        .log()
        .initial_path
        .as_ref()
        .ok_or(CompoundError::NoValidFrames)?;
    let object_from_base = controller.segment_correction_of(0).to_homogeneous();
    let (w, h) = (f64::from(frame.image.width()), f64::from(frame.image.height()));
    let corners = [
        Vector4::new(0.0, 0.0, 0.0, 1.0),
        Vector4::new(w, 0.0, 0.0, 1.0),
        Vector4::new(0.0, h, 0.0, 1.0),
        Vector4::new(w, h, 0.0, 1.0),
    ];
    let probe_from_image = controller.probe_from_image().unwrap_or_else(Matrix4::identity);
    let mut lo = Vector3::repeat(f64::INFINITY);
    let mut hi = Vector3::repeat(f64::NEG_INFINITY);
    for pose in path.poses() {
        let object_from_image = object_from_base * pose.to_homogeneous() * probe_from_image;
        for c in &corners {
            let p = (object_from_image * c).xyz();
            lo = lo.inf(&p);
            hi = hi.sup(&p);
        }
    }
    let margin = Vector3::repeat(options.volume_margin_mm);
    let (lo, hi) = (lo - margin, hi + margin);
    let spacing = options.spacing_mm;
    let dims = [0, 1, 2].map(|i| (((hi[i] - lo[i]) / spacing).ceil() as u32).max(1) + 1);
    Ok(VolumeGeometry::new(
        Point3::from(lo).coords,
        Vector3::repeat(spacing),
        dims,
    )?)
}

/// A run's frames (segment-local poses, as [`RunResult::frames`]) compounded without motion compensation
/// (what a conventional robotic system would give): every segment mapped with the first segment's
/// correction, on PLUS's automatic extent. Returns the volume and its accumulation buffer.
pub fn uncompensated_volume(
    frames: &[TrackedFrame],
    object_from_base: &Isometry3<f64>,
    options: &RunOptions,
) -> Result<Option<(Volume, Vec<u16>)>, CompoundError> {
    if frames.is_empty() {
        return Ok(None);
    }
    let frames: Vec<TrackedFrame> = frames
        .iter()
        .map(|f| TrackedFrame {
            reference_from_image: object_from_base.to_homogeneous() * f.reference_from_image,
            segment: 0,
            ..f.clone()
        })
        .collect();
    let spec = GeometrySpec::Auto {
        spacing_mm: [options.spacing_mm; 3],
        recompute_spacing_z: false,
    };
    let compounded = compound(
        &frames,
        &spec,
        &options.compound_config(),
        &options.compounder_options(),
        |_, _| {},
    )?;
    // `compound` always reads the accumulation back.
    let accumulation = compounded.accumulation.unwrap_or_default();
    Ok(Some((compounded.volume, accumulation)))
}
