//! One trial: a fresh twin with the drawn motion, every marker set through the sweep controller's motion
//! monitor, and the re-registration scored the paper's way and against the twin's ground truth.

use marus_drivers::MarkerSource;
use marus_drivers::sim::{Scenario, Sim, SimOptions};
use marus_pipeline::monitor::{MarkerSample, Monitor, MonitorEvent, MonitorParams, Reregistration};
use marus_pipeline::registration::{Decision, RegistrationParams, register_markers};
use nalgebra::{Isometry3, Point3};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;

use super::draw::draw_motion;
use super::{
    ExperimentError, MethodErrors, PAPER_CHECK_MARKER, PATH_SPACING_MM, TRIGGER_AFTER_REFERENCE_S, Trial,
    TrialOutcome, TrialSpec,
};
use crate::controller::ControllerConfig;
use crate::controller::machine::sweep_monitor;

/// A labelled marker set.
#[derive(Debug, Clone)]
pub(super) struct LabelledSet {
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
pub(super) struct ReregisteredEnd {
    reregistration: Box<Reregistration>,
    after_frame: LabelledSet,
}

/// Matches the first full marker set to the scenario's markers by the truth (nearest, within the gate).
pub(super) fn scenario_indices(
    positions: &[Point3<f64>],
    truth: &[Point3<f64>],
    gate_mm: f64,
) -> Option<Vec<usize>> {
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
pub(super) struct TruthBefore {
    after_from_before: Isometry3<f64>,
    check_marker: Point3<f64>,
    path: Vec<Point3<f64>>,
    origin: Point3<f64>,
}

pub(super) fn score(
    estimate: &Isometry3<f64>,
    truth: &TruthBefore,
    e_mc_mm: f64,
    decision: Decision,
) -> MethodErrors {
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
pub(super) fn paper_method(
    before: &[Point3<f64>],
    after: &[Point3<f64>],
    truth: &TruthBefore,
) -> Option<MethodErrors> {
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
                let camera_from_object =
                    sim.handle.base_from_camera().inverse() * sim.handle.base_from_object(set.time_s);
                let path_camera_mm = line_object.iter().map(|p| camera_from_object * p).collect();
                monitor = Some(sweep_monitor(ids, end_ids, Some(path_camera_mm)));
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
