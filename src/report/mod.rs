//! The sweep report: what a sweep did and how well, as `report.json` (a contract other tools read) and
//! `report.html` (pictures a person looks at). Measurements are in [`metrics`]; when the sweep ran on the
//! digital twin, a [`Truth`] gives the ground truth the errors are measured against.
//!
//! `report.json` (lengths mm, times s):
//! ```text
//! { outcome (done | aborted | interrupted), abort_reason, segments, frames, frames_compounded, frames_skipped{...},
//!   motions: [{cause, onset_s, detected_s, halted_s, stop_latency_ms, e_mc_mm, e_mc_paper_mm, decision,
//!              path_error_mm, expected_path_error_mm, excluded_markers}],
//!   trajectory_error_mm: {computed: {mean, sd, max, n}, executed: {mean, sd, max, n}},
//!   vessel_centerline_error_mm: {compensated, uncompensated, ...details},
//!   compounding: {backend, adapter, frames_per_s, spacing_mm, method, dims}, plan: {...}, calibration_rms_mm }
//! ```

pub mod html;
pub mod metrics;
pub mod surface_view;

use std::path::Path;

use marus_drivers::recording::SkipReason;
use marus_engine::Volume;
use nalgebra::{Isometry3, Point3};
use serde::Serialize;

use crate::controller::SweepController;
use crate::controller::machine::{HaltCause, Phase};
use crate::runner::{RunOptions, RunResult};
use metrics::{
    ErrorSummary, Imaged, VesselMeasurement, VesselSearch, measure_vessel, tangential_distance_to_polyline,
};

/// The ground truth of a simulated sweep.
pub trait Truth {
    /// The object's true pose at `t_s`.
    fn base_from_object(&self, t_s: f64) -> Isometry3<f64>;
    /// The drawn line's centre, object frame, finely sampled.
    fn line_object_mm(&self) -> Vec<Point3<f64>>;
    /// Vessel centre lines (object frame) with their radii, mm.
    fn vessels_object(&self) -> Vec<(Vec<Point3<f64>>, f64)>;
    /// When each scripted motion started (`None`: never triggered), s.
    fn motion_starts_s(&self) -> Vec<Option<f64>>;
}

/// One device fault (or a run of the same one) and what the controller did.
#[derive(Debug, Clone, Serialize)]
pub struct FaultReport {
    /// When it first happened, s.
    pub time_s: f64,
    /// When it last happened, s.
    pub last_s: f64,
    /// How many times in this run.
    pub count: usize,
    /// `robot`, `ultrasound`, `camera` or `markers`.
    pub role: &'static str,
    /// `late`, `disconnected`, `malformed`, `refused`, `device_stop` or `io`.
    pub kind: &'static str,
    /// The device's words.
    pub message: String,
    /// `halt_while_stale`, `halt_while_silent`, `skipped` or `aborted`.
    pub response: &'static str,
}

/// One halt (a motion, a marker loss, a silent robot or ultrasound stream) and how it was handled.
#[derive(Debug, Clone, Serialize)]
pub struct MotionReport {
    /// `motion`, `markers_lost`, `robot_silent` or `ultrasound_silent`.
    pub cause: &'static str,
    /// Estimated onset, s.
    pub onset_s: f64,
    /// True onset (digital twin), s.
    pub true_onset_s: Option<f64>,
    /// When the motion was detected, s.
    pub detected_s: f64,
    /// When the robot stood still, s.
    pub halted_s: Option<f64>,
    /// From the (true, else estimated) onset to the robot standing still, ms.
    pub stop_latency_ms: Option<f64>,
    /// From the (true, else estimated) onset to the detection, ms.
    pub detection_latency_ms: f64,
    /// RMS leave-one-out marker residual of the re-registration, mm.
    pub e_mc_mm: Option<f64>,
    /// The paper's Eq. 6 (fit on four markers, residual of the fifth), mm.
    pub e_mc_paper_mm: Option<f64>,
    /// `resume` or `abort` (absent if the sweep ended before a decision).
    pub decision: Option<&'static str>,
    /// Error of the re-registered remaining path against the truth (digital twin), else the expected
    /// error, mm (RMS over the remaining path).
    pub path_error_mm: Option<f64>,
    /// The registration's own estimate of its error on the remaining path, mm.
    pub expected_path_error_mm: Option<f64>,
    /// Markers excluded as slipped.
    pub excluded_markers: Vec<usize>,
    /// Where the sweep resumed from, mm along the path.
    pub breakpoint_mm: f64,
}

/// The trajectory errors of the paper's Fig. 5.
#[derive(Debug, Clone, Serialize, Default)]
pub struct TrajectoryErrors {
    /// Planned path (camera -> base through the calibration) vs the true line, in the surface plane.
    pub computed: ErrorSummary,
    /// Measured probe positions while imaging vs the true line where it was at that time.
    pub executed: ErrorSummary,
}

/// How well the vessel shows in the volumes.
#[derive(Debug, Clone, Serialize, Default)]
pub struct VesselErrors {
    /// Mean centre-line error of the compensated volume, mm (a missing lumen counts as 12 mm).
    pub compensated: Option<f64>,
    /// The same for the uncompensated volume, mm.
    pub uncompensated: Option<f64>,
    /// Fraction of the imaged sections with the lumen within 1.5 mm (compensated).
    pub compensated_fraction_within_1_5_mm: Option<f64>,
    /// See `compensated_fraction_within_1_5_mm`.
    pub uncompensated_fraction_within_1_5_mm: Option<f64>,
    /// Largest jump of the lumen between consecutive 1 mm sections (a break), mm.
    pub compensated_max_jump_mm: Option<f64>,
    /// See `compensated_max_jump_mm`.
    pub uncompensated_max_jump_mm: Option<f64>,
    /// Imaged sections measured.
    pub compensated_sections: usize,
    /// See `compensated_sections`.
    pub uncompensated_sections: usize,
}

/// The compounding performance.
#[derive(Debug, Clone, Serialize, Default)]
pub struct CompoundingReport {
    /// `gpu` or `cpu`.
    pub backend: String,
    /// The adapter's name.
    pub adapter: String,
    /// Frames compounded per second of compounder time.
    pub frames_per_s: f64,
    /// Voxel spacing, mm.
    pub spacing_mm: f64,
    /// pnn | linear | vnn.
    pub method: String,
    /// Dimensions of the compensated volume.
    pub dims: Option<[u32; 3]>,
}

/// The planned sweep.
#[derive(Debug, Clone, Serialize, Default)]
pub struct PlanReport {
    /// Fraction of the line between the end markers that was seen.
    pub visible_fraction: f64,
    /// Planned path length, mm.
    pub length_mm: f64,
    /// Key points found.
    pub key_points: usize,
    /// Probe poses.
    pub poses: usize,
    /// Markers detected in the planning frame.
    pub markers: usize,
}

/// Everything in `report.json`.
#[derive(Debug, Clone, Serialize, Default)]
pub struct SweepReport {
    /// `done` or `aborted`.
    pub outcome: String,
    /// Why the sweep was aborted.
    pub abort_reason: Option<String>,
    /// Parts of the sweep (one more than the resumed re-registrations).
    pub segments: u32,
    /// Frames recorded (every frame of `recording.igs.mha`).
    pub frames: usize,
    /// Frames compounded into `volume.mha`.
    pub frames_compounded: usize,
    /// Frames recorded but not compounded, by reason.
    pub frames_skipped: std::collections::BTreeMap<String, usize>,
    /// Sweep duration (simulated or real), s.
    pub duration_s: f64,
    /// Motions, marker losses and robot silences.
    pub motions: Vec<MotionReport>,
    /// Paper Fig. 5.
    pub trajectory_error_mm: TrajectoryErrors,
    /// Paper Fig. 7.
    pub vessel_centerline_error_mm: VesselErrors,
    /// The vessel segmented in every frame, compounded and modelled (`vessel*.mha`, `.vtk`, `.json`).
    pub vessel_model: Option<VesselModelReport>,
    /// Compounding backend and speed.
    pub compounding: CompoundingReport,
    /// The plan.
    pub plan: PlanReport,
    /// RMS residual of the hand-eye calibration, mm.
    pub calibration_rms_mm: Option<f64>,
    /// The device errors the sweep ended on, and the time limit when it ran out.
    pub device_errors: Vec<String>,
    /// Every device fault with its time and the controller's response.
    pub faults: Vec<FaultReport>,
    /// What a device received but could not use (IMAGEs from an unexpected device name, lost frames).
    pub device_warnings: Vec<String>,
    /// Phase changes and monitor verdicts, `[time_s, text]`.
    pub timeline: Vec<(f64, String)>,
}

/// The vessel model of one label volume, with its agreement with the twin's true vessel.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct VesselModelFigures {
    /// Length of the centre line, mm.
    pub length_mm: f64,
    /// Mean radius along it, mm.
    pub mean_radius_mm: f64,
    /// Largest step between the centre points of neighbouring sections, mm (continuity).
    pub max_jump_mm: f64,
    /// Stretches without lumen between two with it.
    pub gaps: usize,
    /// Centre points (1 mm apart).
    pub sections: usize,
    /// Against the true vessel (digital twin only).
    pub truth: Option<crate::vessel::LabelAgreement>,
    /// The centre points, for the report's plots (in `vessel.json`, not repeated in `report.json`).
    #[serde(skip)]
    pub centerline: Vec<crate::vessel::CenterlinePoint>,
}

impl VesselModelFigures {
    /// The figures of `model`, and its agreement when there is a truth.
    pub fn of(model: &crate::vessel::VesselModel, truth: Option<crate::vessel::LabelAgreement>) -> Self {
        Self {
            length_mm: model.length_mm,
            mean_radius_mm: model.mean_radius_mm,
            max_jump_mm: model.max_jump_mm,
            gaps: model.gaps,
            sections: model.centerline.len(),
            truth,
            centerline: model.centerline.clone(),
        }
    }
}

/// The vessel of the sweep (see [`crate::vessel`]).
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct VesselModelReport {
    /// The per-frame segmentation.
    pub segmentation: crate::vessel::SegmentationSummary,
    /// From `vessel.mha` (with the segment corrections).
    pub compensated: Option<VesselModelFigures>,
    /// From `vessel_uncompensated.mha`.
    pub uncompensated: Option<VesselModelFigures>,
}

fn cause_name(cause: HaltCause) -> &'static str {
    match cause {
        HaltCause::Motion => "motion",
        HaltCause::MarkersLost => "markers_lost",
        HaltCause::StaleRobot => "robot_silent",
        HaltCause::UltrasoundSilent => "ultrasound_silent",
    }
}

/// The report's key for a skip reason: its name in the recording, spelt in `snake_case` as report.json spells its keys.
fn skip_key(reason: SkipReason) -> String {
    let mut key = String::new();
    for c in reason.name().chars() {
        if c.is_ascii_uppercase() && !key.is_empty() {
            key.push('_');
        }
        key.push(c.to_ascii_lowercase());
    }
    key
}

/// Builds the report of a finished run.
pub fn build(
    controller: &SweepController,
    result: &RunResult,
    uncompensated: Option<(&Volume, &[u16])>,
    truth: Option<&dyn Truth>,
    options: &RunOptions,
) -> SweepReport {
    let log = controller.log();
    let outcome = if *controller.phase() == Phase::Done {
        "done"
    } else if log.interrupted_by.is_some() {
        "interrupted"
    } else {
        "aborted"
    };
    let motion_starts: Vec<f64> = truth
        .map(|t| t.motion_starts_s().into_iter().flatten().collect())
        .unwrap_or_default();
    let motions = log
        .motions
        .iter()
        .map(|m| {
            let true_onset_s = motion_starts
                .iter()
                .copied()
                .filter(|t| *t <= m.detected_s)
                .fold(None, |acc: Option<f64>, t| Some(acc.map_or(t, |a| a.max(t))));
            let onset = true_onset_s.unwrap_or(m.onset_s);
            let path_error_mm = match (truth, m.after_from_before_base) {
                (Some(truth), Some(estimate)) => {
                    let after_s = m.reregistered_s.unwrap_or(m.detected_s);
                    let true_motion =
                        truth.base_from_object(after_s) * truth.base_from_object(onset - 1e-3).inverse();
                    let errors: Vec<f64> = m
                        .remaining_path_base_mm
                        .iter()
                        .map(|p| (estimate * p - true_motion * p).norm())
                        .collect();
                    (!errors.is_empty())
                        .then(|| (errors.iter().map(|e| e * e).sum::<f64>() / errors.len() as f64).sqrt())
                }
                _ => m.expected_path_error_mm,
            };
            MotionReport {
                cause: cause_name(m.cause),
                onset_s: m.onset_s,
                true_onset_s,
                detected_s: m.detected_s,
                halted_s: m.halted_s,
                stop_latency_ms: m.halted_s.map(|h| (h - onset) * 1e3),
                detection_latency_ms: (m.detected_s - onset) * 1e3,
                e_mc_mm: m.e_mc_mm,
                e_mc_paper_mm: m.e_mc_paper_mm,
                decision: m.decision.map(|d| match d {
                    marus_pipeline::registration::Decision::Resume => "resume",
                    marus_pipeline::registration::Decision::Abort => "abort",
                }),
                path_error_mm,
                expected_path_error_mm: m.expected_path_error_mm,
                excluded_markers: m.excluded_markers.clone(),
                breakpoint_mm: m.breakpoint_mm,
            }
        })
        .collect();

    let mut trajectory = TrajectoryErrors::default();
    if let Some(truth) = truth {
        let line_object = truth.line_object_mm();
        if let Some(path) = &log.initial_path {
            let line_base: Vec<Point3<f64>> = line_object
                .iter()
                .map(|p| truth.base_from_object(0.0) * p)
                .collect();
            let computed: Vec<f64> = path
                .poses()
                .iter()
                .map(|pose| {
                    let normal = pose.rotation * nalgebra::Vector3::z();
                    tangential_distance_to_polyline(
                        &Point3::from(pose.translation.vector),
                        &line_base,
                        &normal,
                    )
                })
                .collect();
            trajectory.computed = ErrorSummary::of(&computed);
        }
        let executed: Vec<f64> = log
            .executed
            .iter()
            .step_by(5)
            .map(|sample| {
                let object_from_base = truth.base_from_object(sample.time_s).inverse();
                let p = object_from_base * sample.position_base_mm;
                tangential_distance_to_polyline(&p, &line_object, &nalgebra::Vector3::z())
            })
            .collect();
        trajectory.executed = ErrorSummary::of(&executed);
    }

    let mut vessel = VesselErrors::default();
    if let Some(truth) = truth {
        let measure = |imaged: Imaged<'_>, at: Option<&[f64]>| -> Option<VesselMeasurement> {
            let vessels = truth.vessels_object();
            let (centerline, radius) = vessels.first()?;
            Some(measure_vessel(
                &imaged,
                centerline,
                *radius,
                &VesselSearch::default(),
                at,
            ))
        };
        let compensated = result.volume.as_ref().and_then(|volume| {
            measure(
                Imaged {
                    volume,
                    coverage: result.coverage.as_deref(),
                },
                None,
            )
        });
        // The uncompensated volume is measured on the sections the sweep imaged (those of the
        // compensated volume): where its parts landed elsewhere, the vessel is missing there.
        let imaged_arcs: Option<Vec<f64>> = compensated
            .as_ref()
            .map(|m| m.sections.iter().map(|s| s.s_mm).collect());
        if let Some(m) = compensated {
            vessel.compensated = Some(m.mean_error_mm);
            vessel.compensated_fraction_within_1_5_mm = Some(m.fraction_within_tolerance);
            vessel.compensated_max_jump_mm = Some(m.max_jump_mm);
            vessel.compensated_sections = m.sections.len();
        }
        if let Some(m) = uncompensated.and_then(|(volume, coverage)| {
            measure(
                Imaged {
                    volume,
                    coverage: Some(coverage),
                },
                imaged_arcs.as_deref(),
            )
        }) {
            vessel.uncompensated = Some(m.mean_error_mm);
            vessel.uncompensated_fraction_within_1_5_mm = Some(m.fraction_within_tolerance);
            vessel.uncompensated_max_jump_mm = Some(m.max_jump_mm);
            vessel.uncompensated_sections = m.sections.len();
        }
    }

    let plan = match (&log.vision, &log.plan) {
        (Some(vision), Some(plan)) => PlanReport {
            visible_fraction: vision.line.visible_fraction,
            length_mm: plan.length_mm,
            key_points: plan.key_point_indices.len(),
            poses: plan.poses.len(),
            markers: vision.markers.markers.len(),
        },
        _ => PlanReport::default(),
    };
    SweepReport {
        outcome: outcome.to_string(),
        abort_reason: log.abort_reason.clone(),
        segments: log.segments,
        frames: result.recorded_frames,
        frames_compounded: log.frames_compounded,
        frames_skipped: log
            .frames_skipped
            .iter()
            .map(|(r, n)| (skip_key(*r), *n))
            .collect(),
        duration_s: match (log.started_s, log.ended_s) {
            (Some(a), Some(b)) => b - a,
            _ => 0.0,
        },
        motions,
        trajectory_error_mm: trajectory,
        vessel_centerline_error_mm: vessel,
        vessel_model: None,
        compounding: CompoundingReport {
            backend: result.backend.as_ref().map_or_else(
                || "none".to_string(),
                |b| {
                    if b.kind == marus_engine::BackendKind::Gpu {
                        "gpu"
                    } else {
                        "cpu"
                    }
                    .to_string()
                },
            ),
            adapter: result
                .backend
                .as_ref()
                .map_or_else(String::new, |b| b.adapter.clone()),
            frames_per_s: result.frames_per_s(),
            spacing_mm: options.spacing_mm,
            method: options.method.name().to_string(),
            dims: result.volume.as_ref().map(|v| v.geometry.dims),
        },
        plan,
        calibration_rms_mm: None,
        device_errors: result.device_errors.clone(),
        faults: log
            .faults
            .iter()
            .map(|f| FaultReport {
                time_s: f.time_s,
                last_s: f.last_s,
                count: f.count,
                role: f.role.name(),
                kind: f.kind.name(),
                message: f.message.clone(),
                response: f.response.name(),
            })
            .collect(),
        device_warnings: result.device_warnings.clone(),
        timeline: log.timeline.clone(),
    }
}

/// Writes `report.json`.
pub fn write_json(path: &Path, report: &SweepReport) -> Result<(), String> {
    let text = serde_json::to_string_pretty(report).map_err(|e| e.to_string())?;
    std::fs::write(path, text).map_err(|e| e.to_string())
}

#[cfg(test)]
mod tests {
    use super::{SkipReason, skip_key};

    #[test]
    fn skip_reasons_keep_their_report_json_keys() {
        let keys: Vec<String> = SkipReason::ALL.into_iter().map(skip_key).collect();
        assert_eq!(keys, ["not_sweeping", "object_moving", "no_pose", "no_contact"]);
    }
}
