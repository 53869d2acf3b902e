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
//! - **Scene**: the default scenario ([`Scenario::default`]: flat 320 x 110 x 70 mm block at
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
//!
//! [`SimHandle::report_sweep_progress`]: marus_drivers::sim::SimHandle::report_sweep_progress
//! [`Monitor::label`]: marus_pipeline::monitor::Monitor::label
//! [`Monitor::observe`]: marus_pipeline::monitor::Monitor::observe

mod draw;
pub mod stats;
mod summary;
mod trial;

use std::path::PathBuf;

use marus_drivers::sim::{Scenario, SimError, SimOptions};
use marus_pipeline::registration::Decision;
use serde::{Deserialize, Serialize};

pub use stats::{MeanSd, WelchTest, welch_t_test};
pub use summary::{ExperimentFiles, markdown_tables, summarise, write_outputs};
pub use trial::run_trial;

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
