//! `marus experiment motion`: the paper's movement-compensation experiment (Sec. III-B) on the digital
//! twin. Two sets, translations of 50/100/150/200 mm and rotations of 10/20/30/40 degrees, a number of
//! independent trials per magnitude (the paper: 10), each scored the paper's way (`e_mc`, Eq. 6) and
//! against the twin's ground truth.
//!
//! ```text
//!   Scenario (the README's example) + one [[motion]] --Sim::new--> markers at 30 Hz, no ids (camera frame)
//!        |                                                         |
//!        | robot at home, motion triggered by report_sweep_progress | Monitor::label -> Monitor::observe
//!        v                                                         v
//!   ground truth base_from_object(t)            MotionDetected ... Reregistered { after_from_before }
//!        \______________________ scored per trial _______________________/
//!          e_mc: paper (4 + 1 markers; single frames and window means), ours (robust LOO RMS)
//!          true: error at the paper's check marker, on the drawn line (RMS, max), rotation, translation
//! ```
//!
//! # Protocol (the choices the paper leaves open)
//! - **Scene**: the issue's example scenario ([`Scenario::default`]: flat 320 x 110 x 70 mm block at
//!   (600, 0, 150) mm, five markers, camera 650 mm above the top looking down), or any scenario given;
//!   its own `[[motion]]`s are replaced. The marker source is the twin's default: true centres plus
//!   Gaussian noise of `marker_sd` = 0.7 mm across / 1.5 mm along the optical axis per 30 Hz frame,
//!   sets without ids in image scan order (a camera-based detector).
//! - **One trial**: a fresh twin, noise seed and motion draw per trial (seeds derived from `--seed`, the
//!   set, the magnitude and the trial number). The robot stays at its home pose beside the block (no
//!   sweep: the motion is triggered with [`SimHandle::report_sweep_progress`] 0.5 s after the monitor
//!   took its reference). Every marker set goes through [`Monitor::label`] and [`Monitor::observe`]
//!   exactly as in the sweep controller (ids from the first full set's order, gate 15 mm, the
//!   controller's monitor settings); the trial ends at the monitor's re-registration (or abort, or a
//!   timeout).
//! - **Translation** of `d` mm along a random *horizontal* direction (uniform azimuth in the table
//!   plane, which is the camera's image plane here: "along a straight line ... randomly set in the
//!   camera view"), over `d / 50 mm/s` (at least 1 s), quintic smoothstep profile.
//! - **Rotation** of `a` degrees about a random axis within 30 degrees of the vertical (uniform on that
//!   spherical cap, either sense), through a random point of the top surface (uniform over the block's
//!   footprint), over `a / 10 °/s` (at least 1 s). Axes near the vertical keep the top surface facing
//!   the overhead camera (a 40° turn tilts it by at most 20°).
//! - **Staying in view**: a draw is kept only if, at 0, 25, 50, 75 and 100 % of the motion, every marker
//!   is seen by the twin's own visibility test (in the image, not hidden by the phantom or the arm at
//!   home) and every point of the drawn line projects at least 20 px inside the image, and the top stays
//!   in the robot's workspace (the scenario's validation); otherwise it is drawn again (the number of
//!   draws is recorded). In the default scene the camera sees about 1360 x 765 mm of the top's plane, so
//!   every draw of the paper's magnitudes is kept at once (the 80-trial run: 80 first draws); in a tighter
//!   scene the kept directions lean toward those that stay in view.
//! - **End markers**: the monitor watches the line's end markers (scenario markers 0 and 1); they are
//!   matched to the monitor's ids by the twin's truth at the first frame, where the controller uses the
//!   plan's end markers (no plan is made here).
//!
//! # What is scored
//! - `paper_single_frame`: the paper's method, faithfully: least squares on four markers (scenario
//!   markers 0-3), `e_mc` = Eq. 6 on the fifth (marker 4), from **one frame** before (the last set
//!   before the motion) and **one frame** after (the set that completed the monitor's still window).
//! - `paper_averaged`: the same method on the monitor's averaged positions (its reference and its
//!   still-window means).
//! - `ours`: the monitor's own re-registration (robust: all markers, covariance-weighted, slipped-marker
//!   test); its `e_mc` is the RMS of the leave-one-out residuals.
//! - For each, the **true** errors, from the twin's ground truth motion (camera frame): the error at the
//!   paper's check marker `|T_est b - T_true b|`, on the drawn line (the sweep path; RMS and max over
//!   points every 2 mm), the rotation error (angle of `T_est T_true⁻¹`) and the translation error at the
//!   object's origin (the centre of the top). The target: under 1.5 mm on the sweep path.
//! - A Welch t-test of the translation set against the rotation set (the paper: p = 0.67).

pub mod stats;

use std::fmt::Write as _;
use std::path::{Path, PathBuf};

use marus_drivers::MarkerSource;
use marus_drivers::sim::scenario::MotionSpec;
use marus_drivers::sim::{Scenario, Sim, SimError, SimHandle, SimOptions, Snapshot};
use marus_pipeline::monitor::{MarkerSample, Monitor, MonitorEvent, MonitorParams, Reregistration};
use marus_pipeline::registration::{Decision, RegistrationParams, register_markers};
use nalgebra::{Isometry3, Point2, Point3, Vector3};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};

use crate::controller::ControllerConfig;
pub use stats::{MeanSd, WelchTest, welch_t_test};

/// The paper's reported results (Sec. III-B), printed beside ours.
pub mod paper {
    /// Translation set: `e_mc` mean and SD, mm.
    pub const TRANSLATION_E_MC_MM: (f64, f64) = (3.1, 1.0);
    /// Rotation set: `e_mc` mean and SD, mm.
    pub const ROTATION_E_MC_MM: (f64, f64) = (2.9, 0.7);
    /// "most errors (> 75 %) less than 4.0 mm".
    pub const FRACTION_BELOW_4_MM: f64 = 0.75;
    /// The t-test of the two sets.
    pub const T_TEST_P: f64 = 0.67;
    /// The paper's magnitudes: translations, mm.
    pub const TRANSLATIONS_MM: [f64; 4] = [50.0, 100.0, 150.0, 200.0];
    /// Rotations, degrees.
    pub const ROTATIONS_DEG: [f64; 4] = [10.0, 20.0, 30.0, 40.0];
    /// Trials per magnitude.
    pub const TRIALS: usize = 10;
}

/// The error bound the paper's "fraction below" counts against, mm.
pub const BELOW_MM: f64 = 4.0;
/// Mean speed of a translation, mm/s.
pub const TRANSLATION_SPEED_MM_S: f64 = 50.0;
/// Mean angular speed of a rotation, degrees/s.
pub const ROTATION_SPEED_DEG_S: f64 = 10.0;
/// Shortest motion, s.
pub const MIN_MOTION_DURATION_S: f64 = 1.0;
/// Rotation axes lie within this angle of the vertical, degrees.
pub const AXIS_CONE_DEG: f64 = 30.0;
/// The drawn line stays this far inside the image, pixels.
pub const IMAGE_MARGIN_PX: f64 = 20.0;
/// The motion starts this long after the monitor's reference, s.
pub const TRIGGER_AFTER_REFERENCE_S: f64 = 0.5;
/// Draws of a motion before the protocol gives up on a magnitude.
pub const MAX_DRAWS: usize = 2000;
/// The paper's check marker (scenario index): the last of five.
pub const PAPER_CHECK_MARKER: usize = 4;
/// Spacing of the drawn-line points the path error is evaluated on, mm.
pub const PATH_SPACING_MM: f64 = 2.0;

/// Translation or rotation.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum MotionKind {
    /// Along a straight line; magnitude in mm.
    Translation,
    /// About a fixed axis; magnitude in degrees.
    Rotation,
}

impl MotionKind {
    /// `mm` or `deg`.
    pub fn unit(self) -> &'static str {
        match self {
            Self::Translation => "mm",
            Self::Rotation => "deg",
        }
    }

    /// `translation` or `rotation`.
    pub fn name(self) -> &'static str {
        match self {
            Self::Translation => "translation",
            Self::Rotation => "rotation",
        }
    }
}

/// Settings of [`run_motion_experiment`].
#[derive(Debug, Clone)]
pub struct MotionExperimentOptions {
    /// Independent trials per magnitude (the paper: 10).
    pub trials: usize,
    /// Seed of every draw (motions and marker noise).
    pub seed: u64,
    /// Translation magnitudes, mm.
    pub translations_mm: Vec<f64>,
    /// Rotation magnitudes, degrees.
    pub rotations_deg: Vec<f64>,
    /// The scene (its `[[motion]]`s are replaced by each trial's motion).
    pub scenario: Scenario,
    /// The twin's settings.
    pub sim: SimOptions,
}

impl Default for MotionExperimentOptions {
    fn default() -> Self {
        Self {
            trials: paper::TRIALS,
            seed: 1,
            translations_mm: paper::TRANSLATIONS_MM.to_vec(),
            rotations_deg: paper::ROTATIONS_DEG.to_vec(),
            scenario: Scenario::default(),
            sim: SimOptions::default(),
        }
    }
}

/// Why the experiment could not run (a trial whose motion is missed or rejected is a result, not an error).
#[derive(Debug, thiserror::Error)]
pub enum ExperimentError {
    /// The twin could not be built.
    #[error("digital twin: {0}")]
    Sim(#[from] SimError),
    /// A setting is out of range.
    #[error("experiment setting `{field}`: {problem}")]
    Setting {
        /// The setting.
        field: &'static str,
        /// What is wrong.
        problem: String,
    },
    /// The scene does not allow the protocol.
    #[error("scenario: {0}")]
    Scene(String),
    /// No motion of this magnitude keeps the scene in view.
    #[error(
        "no {kind} of {magnitude} {unit} keeps the markers and the line in the camera's view and the object in \
         the workspace ({draws} draws)"
    )]
    NoMotionInView {
        /// The set.
        kind: &'static str,
        /// The magnitude.
        magnitude: f64,
        /// Its unit.
        unit: &'static str,
        /// Draws tried.
        draws: usize,
    },
    /// A device of the twin failed.
    #[error("marker source: {0}")]
    Device(#[from] marus_drivers::DeviceError),
    /// Writing an output failed.
    #[error("writing {path}: {source}")]
    Output {
        /// The file.
        path: PathBuf,
        /// The I/O error.
        #[source]
        source: std::io::Error,
    },
}

/// The drawn motion of one trial.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct DrawnMotion {
    /// Translation: the unit direction in the base frame; rotation: the unit axis (object frame, which
    /// starts aligned with the base frame in the default scene).
    pub direction: [f64; 3],
    /// Rotation centre, object frame, mm (rotations only).
    pub pivot_object_mm: Option<[f64; 3]>,
    /// Duration, s.
    pub duration_s: f64,
    /// Draws until one kept the scene in view.
    pub draws: usize,
}

/// How a trial ended.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum TrialOutcome {
    /// The monitor detected the motion and re-registered.
    Reregistered,
    /// The monitor aborted (registration rejected or failed, or the object never settled).
    Aborted,
    /// Nothing happened before the timeout (the motion was missed or the object never settled).
    TimedOut,
}

/// The errors of one registration method in one trial.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct MethodErrors {
    /// The method's own `e_mc`, mm (paper: Eq. 6 on the check marker; ours: RMS leave-one-out).
    pub e_mc_mm: f64,
    /// Its resume/abort decision (10 mm threshold).
    pub decision: Decision,
    /// True error at the paper's check marker, mm.
    pub true_check_marker_mm: f64,
    /// True error on the drawn line, RMS over its points, mm.
    pub true_path_rms_mm: f64,
    /// True error on the drawn line, largest, mm.
    pub true_path_max_mm: f64,
    /// Rotation error of the estimated motion, degrees.
    pub rotation_error_deg: f64,
    /// Translation error of the estimated motion at the object's origin, mm.
    pub translation_error_mm: f64,
}

/// One trial: its parameters and its numbers.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Trial {
    /// Translation or rotation.
    pub kind: MotionKind,
    /// mm or degrees.
    pub magnitude: f64,
    /// Trial number within its magnitude (0-based).
    pub trial: usize,
    /// The trial's seed (motion draw and `[noise] seed`).
    pub seed: u64,
    /// The motion.
    pub motion: DrawnMotion,
    /// When the motion started (twin time), s.
    pub motion_start_s: Option<f64>,
    /// When the monitor took its reference, s.
    pub reference_s: Option<f64>,
    /// When the monitor detected the motion, s.
    pub detected_s: Option<f64>,
    /// Detection minus true start, ms.
    pub detection_latency_ms: Option<f64>,
    /// The monitor's estimate of the motion's start, s.
    pub onset_s: Option<f64>,
    /// When the monitor re-registered (the end of its still window), s.
    pub reregistered_s: Option<f64>,
    /// How the trial ended.
    pub outcome: TrialOutcome,
    /// Motions the monitor reported before the scripted one started (false alarms).
    pub false_detections: usize,
    /// Times the monitor reported markers lost.
    pub markers_lost_events: usize,
    /// Markers the re-registration used.
    pub markers_used: usize,
    /// The monitor's predicted path error (covariance TRE on the drawn line), mm.
    pub expected_path_error_mm: Option<f64>,
    /// The paper's method on single frames.
    pub paper_single_frame: Option<MethodErrors>,
    /// The paper's method on the monitor's averaged positions.
    pub paper_averaged: Option<MethodErrors>,
    /// The monitor's robust re-registration.
    pub ours: Option<MethodErrors>,
}

impl Trial {
    /// The errors of a method.
    pub fn method(&self, method: ScoredMethod) -> Option<&MethodErrors> {
        match method {
            ScoredMethod::PaperSingleFrame => self.paper_single_frame.as_ref(),
            ScoredMethod::PaperAveraged => self.paper_averaged.as_ref(),
            ScoredMethod::Ours => self.ours.as_ref(),
        }
    }
}

/// The three scored methods.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum ScoredMethod {
    /// The paper's Eq. 6 on one frame before and one after.
    PaperSingleFrame,
    /// The paper's Eq. 6 on window means.
    PaperAveraged,
    /// The monitor's robust re-registration.
    Ours,
}

impl ScoredMethod {
    /// All, in table order.
    pub const ALL: [Self; 3] = [Self::PaperSingleFrame, Self::PaperAveraged, Self::Ours];

    /// The table's name.
    pub fn label(self) -> &'static str {
        match self {
            Self::PaperSingleFrame => "paper method, 1 frame",
            Self::PaperAveraged => "paper method, averaged",
            Self::Ours => "ours (robust)",
        }
    }
}

/// Statistics of one method over a group of trials (the re-registered ones).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct MethodSummary {
    /// Trials scored.
    pub n: usize,
    /// `e_mc`, mm.
    pub e_mc_mm: MeanSd,
    /// Fraction of trials with `e_mc` below 4 mm.
    pub e_mc_below_4mm: f64,
    /// True RMS path error, mm.
    pub true_path_rms_mm: MeanSd,
    /// Largest true path error of any trial, mm.
    pub true_path_max_mm: f64,
    /// True error at the check marker, mm.
    pub true_check_marker_mm: MeanSd,
    /// Rotation error, degrees.
    pub rotation_error_deg: MeanSd,
    /// Translation error, mm.
    pub translation_error_mm: MeanSd,
    /// Trials the method would have resumed.
    pub resumed: usize,
}

impl MethodSummary {
    /// Of the method's errors in `trials` (`None` when no trial has them).
    pub fn of<'a>(errors: impl Iterator<Item = &'a MethodErrors>) -> Option<Self> {
        let errors: Vec<&MethodErrors> = errors.collect();
        let field = |f: fn(&MethodErrors) -> f64| errors.iter().map(|e| f(e)).collect::<Vec<f64>>();
        let e_mc = field(|e| e.e_mc_mm);
        Some(Self {
            n: errors.len(),
            e_mc_mm: MeanSd::of(&e_mc)?,
            e_mc_below_4mm: e_mc.iter().filter(|&&e| e < BELOW_MM).count() as f64 / e_mc.len() as f64,
            true_path_rms_mm: MeanSd::of(&field(|e| e.true_path_rms_mm))?,
            true_path_max_mm: field(|e| e.true_path_max_mm).into_iter().fold(0.0, f64::max),
            true_check_marker_mm: MeanSd::of(&field(|e| e.true_check_marker_mm))?,
            rotation_error_deg: MeanSd::of(&field(|e| e.rotation_error_deg))?,
            translation_error_mm: MeanSd::of(&field(|e| e.translation_error_mm))?,
            resumed: errors.iter().filter(|e| e.decision == Decision::Resume).count(),
        })
    }
}

/// One row of the table: a magnitude of a set, or the whole set (`magnitude: None`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct GroupSummary {
    /// The set.
    pub kind: MotionKind,
    /// The magnitude (mm or degrees), `None` for the whole set.
    pub magnitude: Option<f64>,
    /// Trials run.
    pub trials: usize,
    /// Trials whose motion the monitor detected.
    pub detected: usize,
    /// Trials the monitor re-registered with a resume decision.
    pub resumed: usize,
    /// Mean detection latency, ms.
    pub detection_latency_ms: Option<MeanSd>,
    /// The paper's method on single frames.
    pub paper_single_frame: Option<MethodSummary>,
    /// The paper's method on averaged positions.
    pub paper_averaged: Option<MethodSummary>,
    /// Ours.
    pub ours: Option<MethodSummary>,
}

impl GroupSummary {
    /// The summary of a method.
    pub fn method(&self, method: ScoredMethod) -> Option<&MethodSummary> {
        match method {
            ScoredMethod::PaperSingleFrame => self.paper_single_frame.as_ref(),
            ScoredMethod::PaperAveraged => self.paper_averaged.as_ref(),
            ScoredMethod::Ours => self.ours.as_ref(),
        }
    }
}

/// Translation set against rotation set, per method (`e_mc`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct SetComparison {
    /// The method.
    pub method: ScoredMethod,
    /// Welch's t-test of the translation set's `e_mc` against the rotation set's.
    pub welch: Option<WelchTest>,
}

/// The paper's reported values.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct PaperReported {
    /// `[mean, sd]` of the translation set, mm.
    pub translation_e_mc_mm: [f64; 2],
    /// `[mean, sd]` of the rotation set, mm.
    pub rotation_e_mc_mm: [f64; 2],
    /// "> 75 %" below 4 mm.
    pub fraction_below_4mm: f64,
    /// The t-test's p.
    pub t_test_p: f64,
}

/// Everything summarised.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Summary {
    /// Per magnitude and per set.
    pub groups: Vec<GroupSummary>,
    /// The t-tests.
    pub set_comparison: Vec<SetComparison>,
    /// The paper's numbers.
    pub paper: PaperReported,
    /// Largest true path error of ours over all trials, mm.
    pub ours_true_path_max_mm: Option<f64>,
}

/// The protocol as run.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Protocol {
    /// Trials per magnitude.
    pub trials_per_magnitude: usize,
    /// The seed.
    pub seed: u64,
    /// Translation magnitudes, mm.
    pub translations_mm: Vec<f64>,
    /// Rotation magnitudes, degrees.
    pub rotations_deg: Vec<f64>,
    /// Mean translation speed, mm/s.
    pub translation_speed_mm_s: f64,
    /// Mean rotation speed, degrees/s.
    pub rotation_speed_deg_s: f64,
    /// Rotation axes within this angle of vertical, degrees.
    pub axis_cone_deg: f64,
    /// Image margin of the drawn line, px.
    pub image_margin_px: f64,
    /// Marker noise per frame `[across, along]` the optical axis, mm.
    pub marker_sd_mm: [f64; 2],
    /// Marker frame rate, Hz.
    pub marker_rate_hz: u32,
    /// The paper's check marker (scenario index).
    pub paper_check_marker: usize,
    /// In words.
    pub description: String,
}

/// `experiment.json`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct MotionExperiment {
    /// How it was run.
    pub protocol: Protocol,
    /// Every trial.
    pub trials: Vec<Trial>,
    /// The summary.
    pub summary: Summary,
}

/// One trial to run.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TrialSpec {
    /// The set.
    pub kind: MotionKind,
    /// mm or degrees.
    pub magnitude: f64,
    /// Index of the magnitude in its set.
    pub level: usize,
    /// Trial number.
    pub trial: usize,
}

impl TrialSpec {
    /// The trial's seed, a mix of the experiment's seed and the trial's place in the protocol.
    pub fn seed(&self, experiment_seed: u64) -> u64 {
        let kind = match self.kind {
            MotionKind::Translation => 1u64,
            MotionKind::Rotation => 2,
        };
        let mut z = experiment_seed
            .wrapping_add(kind.wrapping_mul(0x9E37_79B9_7F4A_7C15))
            .wrapping_add((self.level as u64).wrapping_mul(0xBF58_476D_1CE4_E5B9))
            .wrapping_add((self.trial as u64).wrapping_mul(0x94D0_49BB_1331_11EB));
        // splitmix64 finaliser
        z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
        z ^ (z >> 31)
    }
}

impl MotionExperimentOptions {
    /// Checks the settings.
    pub fn validate(&self) -> Result<(), ExperimentError> {
        if self.trials == 0 || self.trials > 10_000 {
            return Err(ExperimentError::Setting {
                field: "trials",
                problem: format!("must be in 1..=10000, got {}", self.trials),
            });
        }
        if self.translations_mm.is_empty() && self.rotations_deg.is_empty() {
            return Err(ExperimentError::Setting {
                field: "translations_mm / rotations_deg",
                problem: "no magnitude to run".into(),
            });
        }
        for (field, values, max) in [
            ("translations_mm", &self.translations_mm, 1000.0),
            ("rotations_deg", &self.rotations_deg, 180.0),
        ] {
            if let Some(v) = values
                .iter()
                .find(|v| !(v.is_finite() && **v > 0.0 && **v <= max))
            {
                return Err(ExperimentError::Setting {
                    field,
                    problem: format!("every magnitude must be in (0, {max}], got {v}"),
                });
            }
        }
        let markers = self.scenario.markers.points_xy_mm.len();
        if markers <= PAPER_CHECK_MARKER {
            return Err(ExperimentError::Scene(format!(
                "the paper's protocol needs five markers (four to fit, one to check), the scenario has {markers}"
            )));
        }
        Ok(())
    }

    /// The trials in protocol order: the translation set, then the rotation set, each magnitude's trials
    /// together.
    pub fn trial_specs(&self) -> Vec<TrialSpec> {
        let sets = [
            (MotionKind::Translation, &self.translations_mm),
            (MotionKind::Rotation, &self.rotations_deg),
        ];
        let mut specs = Vec::new();
        for (kind, magnitudes) in sets {
            for (level, &magnitude) in magnitudes.iter().enumerate() {
                for trial in 0..self.trials {
                    specs.push(TrialSpec {
                        kind,
                        magnitude,
                        level,
                        trial,
                    });
                }
            }
        }
        specs
    }

    fn protocol(&self) -> Protocol {
        Protocol {
            trials_per_magnitude: self.trials,
            seed: self.seed,
            translations_mm: self.translations_mm.clone(),
            rotations_deg: self.rotations_deg.clone(),
            translation_speed_mm_s: TRANSLATION_SPEED_MM_S,
            rotation_speed_deg_s: ROTATION_SPEED_DEG_S,
            axis_cone_deg: AXIS_CONE_DEG,
            image_margin_px: IMAGE_MARGIN_PX,
            marker_sd_mm: self.scenario.noise.marker_sd_mm,
            marker_rate_hz: self.sim.markers.rate_hz,
            paper_check_marker: PAPER_CHECK_MARKER,
            description: format!(
                "digital twin, robot at home; translations along a random horizontal direction at \
                 {TRANSLATION_SPEED_MM_S} mm/s mean; rotations about a random axis within {AXIS_CONE_DEG} deg \
                 of vertical through a random point of the top, at {ROTATION_SPEED_DEG_S} deg/s mean; draws \
                 kept when all markers and the line stay in view; every marker set through Monitor::label \
                 and Monitor::observe; paper method: fit on markers 0-3, Eq. 6 on marker {PAPER_CHECK_MARKER}"
            ),
        }
    }
}

/// Runs every trial of the protocol; `progress` sees each finished trial and the count done.
pub fn run_motion_experiment(
    options: &MotionExperimentOptions,
    progress: &mut dyn FnMut(&Trial, usize, usize),
) -> Result<MotionExperiment, ExperimentError> {
    options.validate()?;
    let mut scene = options.scenario.clone();
    scene.motions.clear();
    scene
        .validate(&options.sim.robot.limits.workspace())
        .map_err(SimError::from)?;
    let specs = options.trial_specs();
    let mut trials = Vec::with_capacity(specs.len());
    for (done, spec) in specs.iter().enumerate() {
        let trial = run_trial(&scene, &options.sim, spec, spec.seed(options.seed))?;
        progress(&trial, done + 1, specs.len());
        trials.push(trial);
    }
    let summary = summarise(&trials, options);
    Ok(MotionExperiment {
        protocol: options.protocol(),
        trials,
        summary,
    })
}

// -------------------------------------------------------------------------------------------------
// Drawing a motion

/// Whether every marker and the line stay in view, and the top in the workspace, along `motion`.
fn keeps_scene_in_view(
    probe: &SimHandle,
    scenario: &Scenario,
    workspace: &marus_drivers::WorkspaceBox,
) -> bool {
    if scenario.validate(workspace).is_err() {
        return false;
    }
    let Some(motion) = scenario.object_motions().into_iter().next() else {
        return true;
    };
    let initial = scenario.base_from_object_initial();
    let line = probe.line_object_mm(10.0);
    probe.with_world(|world| {
        let camera = world.intrinsics().clone();
        let camera_from_base = world.base_from_camera().inverse();
        let (width, height) = (f64::from(camera.width), f64::from(camera.height));
        let inside = |px: Point2<f64>| {
            px.x >= IMAGE_MARGIN_PX
                && px.y >= IMAGE_MARGIN_PX
                && px.x <= width - 1.0 - IMAGE_MARGIN_PX
                && px.y <= height - 1.0 - IMAGE_MARGIN_PX
        };
        [0.0, 0.25, 0.5, 0.75, 1.0].iter().all(|&s| {
            let base_from_object = motion.apply(&initial, s);
            let snapshot = Snapshot {
                index: 0,
                time_s: world.time_s(),
                base_from_probe: world.base_from_probe(),
                base_from_object,
            };
            let camera_from_object = camera_from_base * base_from_object;
            world.markers_visible(&snapshot).iter().all(|&seen| seen)
                && line
                    .iter()
                    .all(|p| camera.project(&(camera_from_object * p)).is_some_and(inside))
        })
    })
}

/// A uniform unit vector within `cone_deg` of +z, either sense.
fn axis_in_cone(rng: &mut ChaCha8Rng, cone_deg: f64) -> Vector3<f64> {
    let cos_min = cone_deg.to_radians().cos();
    let cos_polar: f64 = rng.random_range(cos_min..=1.0);
    let sin_polar = (1.0 - cos_polar * cos_polar).max(0.0).sqrt();
    let azimuth: f64 = rng.random_range(0.0..std::f64::consts::TAU);
    let axis = Vector3::new(sin_polar * azimuth.cos(), sin_polar * azimuth.sin(), cos_polar);
    if rng.random_bool(0.5) { axis } else { -axis }
}

/// Draws the trial's motion until one keeps the scene in view.
fn draw_motion(
    rng: &mut ChaCha8Rng,
    probe: &SimHandle,
    scene: &Scenario,
    workspace: &marus_drivers::WorkspaceBox,
    spec: &TrialSpec,
) -> Result<(MotionSpec, DrawnMotion), ExperimentError> {
    let phantom = scene.phantom_shape();
    let [length, width, _] = scene.phantom.size_mm;
    for draws in 1..=MAX_DRAWS {
        let (motion, drawn) = match spec.kind {
            MotionKind::Translation => {
                let azimuth: f64 = rng.random_range(0.0..std::f64::consts::TAU);
                let direction = Vector3::new(azimuth.cos(), azimuth.sin(), 0.0);
                let duration_s = (spec.magnitude / TRANSLATION_SPEED_MM_S).max(MIN_MOTION_DURATION_S);
                let motion = MotionSpec {
                    at_progress: 0.5,
                    translate_mm: (direction * spec.magnitude).into(),
                    rotate_axis: [0.0, 0.0, 1.0],
                    rotate_deg: 0.0,
                    about_mm: [0.0, 0.0, 0.0],
                    duration_s,
                };
                let drawn = DrawnMotion {
                    direction: direction.into(),
                    pivot_object_mm: None,
                    duration_s,
                    draws,
                };
                (motion, drawn)
            }
            MotionKind::Rotation => {
                let axis = axis_in_cone(rng, AXIS_CONE_DEG);
                let xy = Point2::new(
                    rng.random_range(-0.5 * length..=0.5 * length),
                    rng.random_range(-0.5 * width..=0.5 * width),
                );
                let pivot = phantom.top_point(xy);
                let duration_s = (spec.magnitude / ROTATION_SPEED_DEG_S).max(MIN_MOTION_DURATION_S);
                let motion = MotionSpec {
                    at_progress: 0.5,
                    translate_mm: [0.0, 0.0, 0.0],
                    rotate_axis: axis.into(),
                    rotate_deg: spec.magnitude,
                    about_mm: pivot.coords.into(),
                    duration_s,
                };
                let drawn = DrawnMotion {
                    direction: axis.into(),
                    pivot_object_mm: Some(pivot.coords.into()),
                    duration_s,
                    draws,
                };
                (motion, drawn)
            }
        };
        let mut candidate = scene.clone();
        candidate.motions = vec![motion.clone()];
        if keeps_scene_in_view(probe, &candidate, workspace) {
            return Ok((motion, drawn));
        }
    }
    Err(ExperimentError::NoMotionInView {
        kind: spec.kind.name(),
        magnitude: spec.magnitude,
        unit: spec.kind.unit(),
        draws: MAX_DRAWS,
    })
}

// -------------------------------------------------------------------------------------------------
// One trial

/// A labelled marker set.
#[derive(Debug, Clone)]
struct LabelledSet {
    samples: Vec<MarkerSample>,
}

impl LabelledSet {
    /// Positions in scenario order (all markers needed).
    fn in_scenario_order(&self, scenario_of_id: &[usize]) -> Option<Vec<Point3<f64>>> {
        let mut positions = vec![None; scenario_of_id.len()];
        for sample in &self.samples {
            let index = *scenario_of_id.get(sample.id as usize)?;
            positions[index] = Some(sample.position_camera_mm);
        }
        positions.into_iter().collect()
    }
}

/// The monitor's re-registration and the marker set that completed its still window.
struct ReregisteredEnd {
    reregistration: Box<Reregistration>,
    after_frame: LabelledSet,
}

/// Matches the first full marker set to the scenario's markers by the truth (nearest, within the gate).
fn scenario_indices(positions: &[Point3<f64>], truth: &[Point3<f64>], gate_mm: f64) -> Option<Vec<usize>> {
    let mut taken = vec![false; truth.len()];
    let mut indices = Vec::with_capacity(positions.len());
    for p in positions {
        let (nearest, distance) = truth
            .iter()
            .enumerate()
            .map(|(j, q)| (j, (p - q).norm()))
            .min_by(|a, b| a.1.total_cmp(&b.1))?;
        if distance > gate_mm || taken[nearest] {
            return None;
        }
        taken[nearest] = true;
        indices.push(nearest);
    }
    Some(indices)
}

/// What the scoring needs of the ground truth (camera frame, before the motion).
struct TruthBefore {
    after_from_before: Isometry3<f64>,
    check_marker: Point3<f64>,
    path: Vec<Point3<f64>>,
    origin: Point3<f64>,
}

fn score(estimate: &Isometry3<f64>, truth: &TruthBefore, e_mc_mm: f64, decision: Decision) -> MethodErrors {
    let error_at = |p: &Point3<f64>| (estimate * p - truth.after_from_before * p).norm();
    let path: Vec<f64> = truth.path.iter().map(error_at).collect();
    let rms = (path.iter().map(|e| e * e).sum::<f64>() / path.len().max(1) as f64).sqrt();
    MethodErrors {
        e_mc_mm,
        decision,
        true_check_marker_mm: error_at(&truth.check_marker),
        true_path_rms_mm: rms,
        true_path_max_mm: path.iter().copied().fold(0.0, f64::max),
        rotation_error_deg: (estimate.rotation * truth.after_from_before.rotation.inverse())
            .angle()
            .to_degrees(),
        translation_error_mm: error_at(&truth.origin),
    }
}

/// The paper's method (fit on markers `0..4`, Eq. 6 on marker 4) on positions in scenario order.
fn paper_method(before: &[Point3<f64>], after: &[Point3<f64>], truth: &TruthBefore) -> Option<MethodErrors> {
    let count = PAPER_CHECK_MARKER + 1;
    if before.len() < count || after.len() < count {
        return None;
    }
    let registration = register_markers(
        &before[..count],
        &after[..count],
        None,
        &RegistrationParams::paper(),
    )
    .ok()?;
    Some(score(
        &registration.after_from_before,
        truth,
        registration.e_mc_mm,
        registration.decision,
    ))
}

/// Runs one trial.
pub fn run_trial(
    scene: &Scenario,
    sim_options: &SimOptions,
    spec: &TrialSpec,
    seed: u64,
) -> Result<Trial, ExperimentError> {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let workspace = sim_options.robot.limits.workspace();
    let probe = Sim::new(scene.clone(), sim_options.clone())?.handle;
    let (motion_spec, drawn) = draw_motion(&mut rng, &probe, scene, &workspace, spec)?;
    let mut scenario = scene.clone();
    scenario.noise.seed = seed;
    scenario.motions = vec![motion_spec];
    let marker_count = scenario.markers.points_xy_mm.len();
    let mut sim = Sim::new(scenario, sim_options.clone())?;
    let line_object = sim.handle.line_object_mm(PATH_SPACING_MM);

    let gate_mm = ControllerConfig::default().marker_association_mm;
    let frame_dt_s = 1.0 / f64::from(sim_options.markers.rate_hz);
    let settle_timeout_s = MonitorParams::new(Vec::new(), Vec::new()).settle_timeout_s;
    let reference_deadline_s = 10.0;

    let mut monitor: Option<Monitor> = None;
    let mut scenario_of_id: Vec<usize> = Vec::new();
    let mut reference_s = None;
    let mut triggered_s: Option<f64> = None;
    let mut before_frame: Option<(f64, LabelledSet)> = None;
    let mut detection: Option<(f64, f64)> = None;
    let mut false_detections = 0;
    let mut markers_lost_events = 0;
    let mut finished: Option<(TrialOutcome, Option<ReregisteredEnd>)> = None;

    while finished.is_none() {
        sim.clock.advance(frame_dt_s);
        let now_s = sim.handle.time_s();
        for set in sim.markers.poll()? {
            let positions: Vec<Point3<f64>> = set.value.iter().map(|o| o.position_camera_mm).collect();
            if monitor.is_none() {
                // Like the controller: start on a set that holds every marker; ids in its order.
                if positions.len() < marker_count {
                    continue;
                }
                let truth = sim.handle.markers_camera_mm(set.time_s);
                scenario_of_id = scenario_indices(&positions, &truth, gate_mm).ok_or_else(|| {
                    ExperimentError::Scene(
                        "the first marker set does not match the scenario's markers".into(),
                    )
                })?;
                let ids: Vec<u32> = (0..marker_count as u32).collect();
                let end_ids: Vec<u32> = ids
                    .iter()
                    .copied()
                    .filter(|&id| scenario_of_id[id as usize] < 2)
                    .collect();
                let mut params = MonitorParams::new(ids, end_ids);
                params.registration.min_markers = 4;
                let mut new_monitor = Monitor::new(params);
                let camera_from_object =
                    sim.handle.base_from_camera().inverse() * sim.handle.base_from_object(set.time_s);
                new_monitor.set_path(line_object.iter().map(|p| camera_from_object * p).collect());
                monitor = Some(new_monitor);
            }
            let Some(monitor) = monitor.as_mut() else {
                continue;
            };
            let samples = monitor.label(&positions, set.time_s, gate_mm);
            let labelled = LabelledSet {
                samples: samples.clone(),
            };
            match monitor.observe(&samples, set.time_s) {
                MonitorEvent::ReferenceSet { time_s } => {
                    reference_s.get_or_insert(time_s);
                }
                MonitorEvent::MotionDetected {
                    onset_s, detected_s, ..
                } => {
                    if triggered_s.is_some() {
                        detection.get_or_insert((detected_s, onset_s));
                    } else {
                        false_detections += 1;
                    }
                }
                MonitorEvent::MarkersLost { .. } => markers_lost_events += 1,
                MonitorEvent::Reregistered(rereg) if triggered_s.is_some() => {
                    finished = Some((
                        TrialOutcome::Reregistered,
                        Some(ReregisteredEnd {
                            reregistration: rereg,
                            after_frame: labelled,
                        }),
                    ));
                    break;
                }
                MonitorEvent::Aborted(_) if triggered_s.is_some() => {
                    finished = Some((TrialOutcome::Aborted, None));
                    break;
                }
                _ => {}
            }
            if triggered_s.is_none() {
                before_frame = Some((set.time_s, labelled));
            }
        }
        if finished.is_some() {
            break;
        }
        match (reference_s, triggered_s) {
            (Some(reference), None) if now_s >= reference + TRIGGER_AFTER_REFERENCE_S => {
                sim.handle.report_sweep_progress(1.0);
                triggered_s = Some(now_s);
            }
            (None, _) if now_s > reference_deadline_s => {
                return Err(ExperimentError::Scene(format!(
                    "the monitor took no reference within {reference_deadline_s} s (markers not all in view \
                     or not still)"
                )));
            }
            (_, Some(t)) if now_s > t + drawn.duration_s + settle_timeout_s + 5.0 => {
                finished = Some((TrialOutcome::TimedOut, None));
            }
            _ => {}
        }
    }

    let motion_start_s = sim.handle.motion_start_times_s().first().copied().flatten();
    let (outcome, rereg) = finished.unwrap_or((TrialOutcome::TimedOut, None));
    let mut trial = Trial {
        kind: spec.kind,
        magnitude: spec.magnitude,
        trial: spec.trial,
        seed,
        motion: drawn,
        motion_start_s,
        reference_s,
        detected_s: detection.map(|d| d.0),
        detection_latency_ms: detection
            .zip(motion_start_s)
            .map(|((detected, _), start)| 1000.0 * (detected - start)),
        onset_s: detection.map(|d| d.1),
        reregistered_s: None,
        outcome,
        false_detections,
        markers_lost_events,
        markers_used: 0,
        expected_path_error_mm: None,
        paper_single_frame: None,
        paper_averaged: None,
        ours: None,
    };
    let (
        Some(ReregisteredEnd {
            reregistration: rereg,
            after_frame,
        }),
        Some((before_s, before_set)),
    ) = (rereg, before_frame)
    else {
        return Ok(trial);
    };
    trial.reregistered_s = Some(rereg.still_s);
    trial.markers_used = rereg.used_markers.len();
    trial.expected_path_error_mm = Some(rereg.registration.expected_path_error_mm);

    // Ground truth, camera frame: the motion between the before frame and the re-registration.
    let camera_from_base = sim.handle.base_from_camera().inverse();
    let camera_from_object_before = camera_from_base * sim.handle.base_from_object(before_s);
    let camera_from_object_after = camera_from_base * sim.handle.base_from_object(rereg.still_s);
    let truth = TruthBefore {
        after_from_before: camera_from_object_after * camera_from_object_before.inverse(),
        check_marker: sim.handle.markers_camera_mm(before_s)[PAPER_CHECK_MARKER],
        path: line_object
            .iter()
            .map(|p| camera_from_object_before * p)
            .collect(),
        origin: camera_from_object_before * Point3::origin(),
    };

    trial.ours = Some(score(
        &rereg.registration.after_from_before,
        &truth,
        rereg.registration.e_mc_mm,
        rereg.registration.decision,
    ));
    if let (Some(before), Some(after)) = (
        before_set.in_scenario_order(&scenario_of_id),
        after_frame.in_scenario_order(&scenario_of_id),
    ) {
        trial.paper_single_frame = paper_method(&before, &after, &truth);
    }
    // The monitor's averaged positions, back in scenario order (its ids are 0..n, used_markers index them).
    let mut before_mean = vec![None; marker_count];
    let mut after_mean = vec![None; marker_count];
    for ((&id, b), a) in rereg
        .used_markers
        .iter()
        .zip(&rereg.before_mm)
        .zip(&rereg.after_mm)
    {
        if let Some(&index) = scenario_of_id.get(id) {
            before_mean[index] = Some(*b);
            after_mean[index] = Some(*a);
        }
    }
    if let (Some(before), Some(after)) = (
        before_mean.into_iter().collect::<Option<Vec<_>>>(),
        after_mean.into_iter().collect::<Option<Vec<_>>>(),
    ) {
        trial.paper_averaged = paper_method(&before, &after, &truth);
    }
    Ok(trial)
}

// -------------------------------------------------------------------------------------------------
// Summary, table, files

fn group_summary(kind: MotionKind, magnitude: Option<f64>, trials: &[&Trial]) -> GroupSummary {
    let scored = |method: ScoredMethod| MethodSummary::of(trials.iter().filter_map(|t| t.method(method)));
    let latencies: Vec<f64> = trials.iter().filter_map(|t| t.detection_latency_ms).collect();
    GroupSummary {
        kind,
        magnitude,
        trials: trials.len(),
        detected: trials.iter().filter(|t| t.detected_s.is_some()).count(),
        resumed: trials
            .iter()
            .filter(|t| t.ours.is_some_and(|o| o.decision == Decision::Resume))
            .count(),
        detection_latency_ms: MeanSd::of(&latencies),
        paper_single_frame: scored(ScoredMethod::PaperSingleFrame),
        paper_averaged: scored(ScoredMethod::PaperAveraged),
        ours: scored(ScoredMethod::Ours),
    }
}

/// The summary of `trials` (per magnitude, per set, the set comparison).
#[allow(clippy::float_cmp)] // a trial's magnitude is copied from the options, never computed
pub fn summarise(trials: &[Trial], options: &MotionExperimentOptions) -> Summary {
    let mut groups = Vec::new();
    for (kind, magnitudes) in [
        (MotionKind::Translation, &options.translations_mm),
        (MotionKind::Rotation, &options.rotations_deg),
    ] {
        if magnitudes.is_empty() {
            continue;
        }
        let set: Vec<&Trial> = trials.iter().filter(|t| t.kind == kind).collect();
        for &magnitude in magnitudes {
            let level: Vec<&Trial> = set.iter().copied().filter(|t| t.magnitude == magnitude).collect();
            groups.push(group_summary(kind, Some(magnitude), &level));
        }
        groups.push(group_summary(kind, None, &set));
    }
    let e_mc_of = |kind: MotionKind, method: ScoredMethod| -> Vec<f64> {
        trials
            .iter()
            .filter(|t| t.kind == kind)
            .filter_map(|t| t.method(method).map(|m| m.e_mc_mm))
            .collect()
    };
    let set_comparison = ScoredMethod::ALL
        .iter()
        .map(|&method| SetComparison {
            method,
            welch: welch_t_test(
                &e_mc_of(MotionKind::Translation, method),
                &e_mc_of(MotionKind::Rotation, method),
            ),
        })
        .collect();
    let ours_true_path_max_mm = trials
        .iter()
        .filter_map(|t| t.ours.map(|o| o.true_path_max_mm))
        .reduce(f64::max);
    Summary {
        groups,
        set_comparison,
        paper: PaperReported {
            translation_e_mc_mm: [paper::TRANSLATION_E_MC_MM.0, paper::TRANSLATION_E_MC_MM.1],
            rotation_e_mc_mm: [paper::ROTATION_E_MC_MM.0, paper::ROTATION_E_MC_MM.1],
            fraction_below_4mm: paper::FRACTION_BELOW_4_MM,
            t_test_p: paper::T_TEST_P,
        },
        ours_true_path_max_mm,
    }
}

fn mean_sd_cell(value: Option<MeanSd>) -> String {
    value.map_or_else(|| "–".to_owned(), |v| format!("{:.2} ± {:.2}", v.mean, v.sd))
}

fn group_label(group: &GroupSummary) -> String {
    match group.magnitude {
        Some(m) => format!("{} {m} {}", group.kind.name(), group.kind.unit()),
        None => format!("**{} set**", group.kind.name()),
    }
}

/// The tables of `experiment.md` (Markdown; also what the CLI prints).
#[allow(clippy::float_cmp)] // a trial's magnitude is copied from the options, never computed
pub fn markdown_tables(experiment: &MotionExperiment) -> String {
    let summary = &experiment.summary;
    let mut out = String::new();
    let p = &experiment.protocol;
    let _ = writeln!(
        out,
        "Motion-compensation experiment (paper Sec. III-B) on the digital twin: {} trials per magnitude, seed {}, \
         marker noise {:?} mm (across / along the optical axis) per {} Hz frame.\n",
        p.trials_per_magnitude, p.seed, p.marker_sd_mm, p.marker_rate_hz
    );
    let _ = writeln!(
        out,
        "### e_mc (the paper's measure, Eq. 6), mm: mean ± sd and the fraction below 4 mm\n"
    );
    let _ = write!(out, "| set | paper (reported) | trials | detected | resumed |");
    for method in ScoredMethod::ALL {
        let _ = write!(out, " {} | < 4 mm |", method.label());
    }
    let _ = writeln!(out);
    let _ = writeln!(out, "|---|---|---|---|---|---|---|---|---|---|---|");
    for group in &summary.groups {
        let reported = match (group.kind, group.magnitude) {
            (MotionKind::Translation, None) => format!(
                "{:.1} ± {:.1} (> 75 % < 4 mm)",
                summary.paper.translation_e_mc_mm[0], summary.paper.translation_e_mc_mm[1]
            ),
            (MotionKind::Rotation, None) => format!(
                "{:.1} ± {:.1} (> 75 % < 4 mm)",
                summary.paper.rotation_e_mc_mm[0], summary.paper.rotation_e_mc_mm[1]
            ),
            _ => String::new(),
        };
        let _ = write!(
            out,
            "| {} | {reported} | {} | {} | {} |",
            group_label(group),
            group.trials,
            group.detected,
            group.resumed
        );
        for method in ScoredMethod::ALL {
            match group.method(method) {
                Some(m) => {
                    let _ = write!(
                        out,
                        " {} | {:.0} % |",
                        mean_sd_cell(Some(m.e_mc_mm)),
                        100.0 * m.e_mc_below_4mm
                    );
                }
                None => {
                    let _ = write!(out, " – | – |");
                }
            }
        }
        let _ = writeln!(out);
    }
    let _ = writeln!(
        out,
        "\nTranslation set vs rotation set (Welch's t-test on e_mc; the paper: p = {}):\n",
        summary.paper.t_test_p
    );
    for comparison in &summary.set_comparison {
        match &comparison.welch {
            Some(w) => {
                let _ = writeln!(
                    out,
                    "- {}: t = {:.2}, df = {:.1}, p = {:.2}",
                    comparison.method.label(),
                    w.t,
                    w.df,
                    w.p_two_sided
                );
            }
            None => {
                let _ = writeln!(out, "- {}: not enough trials", comparison.method.label());
            }
        }
    }
    let _ = writeln!(
        out,
        "\n### True errors (the twin's ground truth): on the drawn sweep path (RMS per trial: mean ± sd; \
         largest point error of any trial), at the paper's check marker, and of the estimated motion\n"
    );
    let _ = write!(out, "| set |");
    for method in ScoredMethod::ALL {
        let _ = write!(out, " {}: path RMS | path max |", method.label());
    }
    let _ = writeln!(
        out,
        " ours: check marker | ours: rotation, deg | ours: translation | ours: predicted path error |"
    );
    let _ = writeln!(out, "|---|---|---|---|---|---|---|---|---|---|---|");
    for group in &summary.groups {
        let _ = write!(out, "| {} |", group_label(group));
        for method in ScoredMethod::ALL {
            match group.method(method) {
                Some(m) => {
                    let _ = write!(
                        out,
                        " {} | {:.2} |",
                        mean_sd_cell(Some(m.true_path_rms_mm)),
                        m.true_path_max_mm
                    );
                }
                None => {
                    let _ = write!(out, " – | – |");
                }
            }
        }
        let expected: Vec<f64> = experiment
            .trials
            .iter()
            .filter(|t| t.kind == group.kind && group.magnitude.is_none_or(|m| t.magnitude == m))
            .filter_map(|t| t.expected_path_error_mm)
            .collect();
        match group.ours {
            Some(m) => {
                let _ = writeln!(
                    out,
                    " {} | {} | {} | {} |",
                    mean_sd_cell(Some(m.true_check_marker_mm)),
                    mean_sd_cell(Some(m.rotation_error_deg)),
                    mean_sd_cell(Some(m.translation_error_mm)),
                    mean_sd_cell(MeanSd::of(&expected))
                );
            }
            None => {
                let _ = writeln!(out, " – | – | – | – |");
            }
        }
    }
    if let Some(max) = summary.ours_true_path_max_mm {
        let _ = writeln!(
            out,
            "\nOurs: largest true error anywhere on the sweep path over all trials: {max:.2} mm (target: < 1.5 mm)."
        );
    }
    out
}

/// The files written by [`write_outputs`].
#[derive(Debug, Clone)]
pub struct ExperimentFiles {
    /// `experiment.json`.
    pub json: PathBuf,
    /// `experiment.md`.
    pub markdown: PathBuf,
}

/// Writes `experiment.json` and `experiment.md` into `dir` (created if missing).
pub fn write_outputs(experiment: &MotionExperiment, dir: &Path) -> Result<ExperimentFiles, ExperimentError> {
    let output = |path: &Path| {
        let path = path.to_path_buf();
        move |source| ExperimentError::Output { path, source }
    };
    std::fs::create_dir_all(dir).map_err(output(dir))?;
    let json = dir.join("experiment.json");
    let text = serde_json::to_string_pretty(experiment).map_err(|e| ExperimentError::Output {
        path: json.clone(),
        source: std::io::Error::other(e),
    })?;
    std::fs::write(&json, text).map_err(output(&json))?;
    let markdown = dir.join("experiment.md");
    let text = format!(
        "# Motion-compensation experiment on the digital twin\n\n{}\n## Protocol\n\n{}\n",
        markdown_tables(experiment),
        experiment.protocol.description
    );
    std::fs::write(&markdown, text).map_err(output(&markdown))?;
    Ok(ExperimentFiles { json, markdown })
}
