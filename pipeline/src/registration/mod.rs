//! Re-registration of the object after a motion (paper Sec. II-E, Eq. 6): `after_from_before`
//! from the marker positions before and after, a resume/abort decision, and the remaining sweep
//! mapped into the new object pose.
//!
//! ```text
//!   camera: marker_i before (b_i) ---after_from_before---> marker_i after (a_i)
//!   remaining poses:  camera_from_probe_after = after_from_before * camera_from_probe_before
//! ```
//!
//! Two methods ([`RegistrationMethod`]):
//! - **Paper**: least squares on the first `n - 1` markers, `e_mc = |a_m - T b_m|` on the last one
//!   (Eq. 6); resume when `e_mc < 10 mm`.
//! - **Robust** (default), better in four ways:
//!   1. every marker is used, with a covariance-weighted fit (depth cameras are about twice as
//!      noisy along the ray as across it, [`MarkerNoise`]);
//!   2. a marker that slipped on the skin is detected and excluded: the fit's chi-square is tested
//!      against its 99.9 % quantile under the marker noise model; if it fails, the marker whose
//!      removal leaves the most consistent set is removed when its own leave-one-out residual is
//!      also beyond the 99.9 % bound (normalised by its predicted covariance), while at least 4
//!      markers remain. A set that stays inconsistent is an abort (the object deformed, or several
//!      markers moved);
//!   3. the positions can be averaged over many frames ([`MarkerNoise::frames_averaged`], done by
//!      the [`crate::monitor`] while the object is still);
//!   4. it reports the expected error *on the sweep path* (the covariance-based target registration
//!      error propagated from the fit to every remaining path point), not only at one marker.
//!
//! `e_mc_mm` of the robust method is the **RMS of the leave-one-out residuals** of the retained
//! markers: each marker predicted by a fit of the other retained markers, `|a_i - T_(-i) b_i|`. It is
//! the paper's Eq. 6 applied to every marker in turn, so it is comparable with the paper's number
//! (which is the same quantity for one marker, `e_mc_paper_mm`), and less noisy. The decision is
//! `resume` when the retained set is consistent and `e_mc_mm < resume_threshold_mm` (10 mm, the
//! paper's 1 cm).
//!
//! `expected_path_error_mm` is the RMS over the given path points of the target registration error
//! `sqrt(trace(J Cov J^T))` (see [`fit`]), with the covariance scaled up by
//! `max(1, sqrt(chi2 / dof))` when the residuals are larger than the noise model says. Without a
//! path it is evaluated at the retained markers' before-positions (the corners of their convex hull;
//! inside the hull the error is smaller, so this bounds a path that runs between the markers).
//!
//! Frames: the fit is frame-agnostic, `after_from_before` is in the frame of the marker positions. In
//! practice that is the camera frame, where the noise model's ray direction `p / |p|` holds; the
//! controller takes the result to the base frame through the calibration.

pub mod fit;

pub use fit::{MarkerNoise, WeightedFit, chi_square_quantile, fit_weighted};

use nalgebra::{Isometry3, Matrix3, Point3};
use serde::{Deserialize, Serialize};

use crate::calibration::rigid::{RigidFitError, check_geometry, fit_rigid, rms};

/// Which re-registration to run.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum RegistrationMethod {
    /// Paper Eq. 6: fit on the first n-1 markers, check on the last.
    Paper,
    /// All markers, weighted, slipped-marker detection, path error.
    #[default]
    Robust,
}

/// Resume the sweep or end it.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Decision {
    /// The registration is good enough to continue from the breakpoint.
    Resume,
    /// It is not: end the sweep.
    Abort,
}

/// Settings of [`register_markers`].
#[derive(Debug, Clone, PartialEq)]
pub struct RegistrationParams {
    /// Paper or robust.
    pub method: RegistrationMethod,
    /// Resume only when `e_mc_mm` is below this, mm (the paper's 1 cm).
    pub resume_threshold_mm: f64,
    /// Noise of the before positions (the reference).
    pub noise_before: MarkerNoise,
    /// Noise of the after positions.
    pub noise_after: MarkerNoise,
    /// Standard normal quantile of the consistency tests (3.09 = 99.9 %).
    pub consistency_z: f64,
    /// Fewest markers that must remain after excluding slipped ones (>= 4).
    pub min_markers: usize,
}

impl Default for RegistrationParams {
    fn default() -> Self {
        Self {
            method: RegistrationMethod::Robust,
            resume_threshold_mm: 10.0,
            noise_before: MarkerNoise::default(),
            noise_after: MarkerNoise::default(),
            consistency_z: fit::Z_999,
            min_markers: 4,
        }
    }
}

impl RegistrationParams {
    /// The paper's method with its 10 mm threshold.
    pub fn paper() -> Self {
        Self {
            method: RegistrationMethod::Paper,
            ..Self::default()
        }
    }
}

/// The re-registration result.
#[derive(Debug, Clone)]
pub struct Registration {
    /// The method used.
    pub method: RegistrationMethod,
    /// The object motion, in the frame of the marker positions.
    pub after_from_before: Isometry3<f64>,
    /// Robust: RMS leave-one-out residual of the retained markers; paper: Eq. 6 on the last marker, mm.
    pub e_mc_mm: f64,
    /// The paper's Eq. 6 (fit on markers `0..n-1`, residual of marker `n-1`), for comparison, mm;
    /// `None` when the first `n - 1` markers are collinear.
    pub e_mc_paper_mm: Option<f64>,
    /// Largest leave-one-out residual of the retained markers, mm.
    pub e_mc_max_mm: f64,
    /// Per marker: retained ones their leave-one-out residual, excluded (and unchecked) ones their
    /// residual under the final fit, mm. (Paper: the plain residual under its fit.)
    pub marker_errors_mm: Vec<f64>,
    /// Markers judged to have slipped and left out of the fit.
    pub excluded_markers: Vec<usize>,
    /// Retained markers without a leave-one-out check because the others are collinear without
    /// them (their entry in `marker_errors_mm` is the residual under the final fit).
    pub unchecked_markers: Vec<usize>,
    /// Whether the retained markers agree with one rigid motion under the noise model.
    pub consistent: bool,
    /// Chi-square of the final fit and its 99.9 % bound (robust method).
    pub chi_square: f64,
    /// See `chi_square`.
    pub chi_square_bound: f64,
    /// Resume or abort.
    pub decision: Decision,
    /// RMS expected error over the path (or the markers), mm; see the module documentation.
    pub expected_path_error_mm: f64,
    /// Largest expected error over the same points, mm.
    pub expected_path_error_max_mm: f64,
    /// The fit with its covariance (retained markers).
    pub fit: WeightedFit,
}

/// What makes a re-registration impossible.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum RegistrationError {
    /// The marker sets are unusable (count, NaN, degenerate geometry).
    #[error("markers: {0}")]
    Markers(#[from] RigidFitError),
    /// A path point is NaN or infinite.
    #[error("path point {index} is not finite")]
    NonFinitePath {
        /// Index of the path point.
        index: usize,
    },
    /// Leaving any one marker out leaves a degenerate set, so the fit cannot be cross-checked.
    #[error(
        "without any one marker (e.g. {marker}) the others are collinear: the registration cannot be cross-checked; add markers off that line"
    )]
    LeaveOneOutDegenerate {
        /// The marker whose removal leaves a degenerate set.
        marker: usize,
    },
    /// The covariance-weighted normal equations are singular.
    #[error("the markers do not determine a rigid motion (singular normal equations)")]
    Singular,
}

/// Re-registers from paired marker positions (same markers, same order; at least 4) and evaluates
/// the expected error on `path_before_mm` (the remaining sweep path in the before frame) if given.
pub fn register_markers(
    before_mm: &[Point3<f64>],
    after_mm: &[Point3<f64>],
    path_before_mm: Option<&[Point3<f64>]>,
    params: &RegistrationParams,
) -> Result<Registration, RegistrationError> {
    let min_markers = params.min_markers.max(4);
    // Validates count, pairing, finiteness and geometry of the whole set.
    fit_rigid(before_mm, after_mm, min_markers)?;
    if let Some(path) = path_before_mm
        && let Some(index) = path.iter().position(|p| !p.coords.iter().all(|c| c.is_finite()))
    {
        return Err(RegistrationError::NonFinitePath { index });
    }
    match params.method {
        RegistrationMethod::Paper => register_paper(before_mm, after_mm, path_before_mm, params),
        RegistrationMethod::Robust => {
            register_robust(before_mm, after_mm, path_before_mm, params, min_markers)
        }
    }
}

fn subset(points: &[Point3<f64>], indices: &[usize]) -> Vec<Point3<f64>> {
    indices.iter().map(|&i| points[i]).collect()
}

/// Eq. 6 with marker `check` held out: the residual of `check` under a least-squares fit of the others.
fn held_out_residual(
    before: &[Point3<f64>],
    after: &[Point3<f64>],
    fit_on: &[usize],
    check: usize,
) -> Option<f64> {
    let (b, a) = (subset(before, fit_on), subset(after, fit_on));
    if check_geometry(&b, "before").is_err() || check_geometry(&a, "after").is_err() {
        return None;
    }
    let t = crate::calibration::rigid::fit_rigid_unchecked(&b, &a);
    Some((t * before[check] - after[check]).norm())
}

fn register_paper(
    before: &[Point3<f64>],
    after: &[Point3<f64>],
    path: Option<&[Point3<f64>]>,
    params: &RegistrationParams,
) -> Result<Registration, RegistrationError> {
    let n = before.len();
    let fit_on: Vec<usize> = (0..n - 1).collect();
    let (b, a) = (subset(before, &fit_on), subset(after, &fit_on));
    // The paper's ICP on paired points is plain least squares, whatever the geometry of its four
    // markers (a near-collinear four is its weakness, not an error: the whole set passed the
    // check); the weighted fit below only supplies the covariance for the expected path error, at
    // the least-squares transform.
    let transform = crate::calibration::rigid::fit_rigid_unchecked(&b, &a);
    let e_mc = (transform * before[n - 1] - after[n - 1]).norm();
    let mut fit =
        fit_weighted(&b, &a, &params.noise_before, &params.noise_after).ok_or(RegistrationError::Singular)?;
    fit.transform = transform;
    let marker_errors_mm: Vec<f64> = before
        .iter()
        .zip(after)
        .map(|(p, q)| (transform * p - q).norm())
        .collect();
    let (expected_rms, expected_max) = expected_error(&fit, path, &b, 1.0);
    Ok(Registration {
        method: RegistrationMethod::Paper,
        after_from_before: transform,
        e_mc_mm: e_mc,
        e_mc_paper_mm: Some(e_mc),
        e_mc_max_mm: e_mc,
        marker_errors_mm,
        excluded_markers: Vec::new(),
        unchecked_markers: Vec::new(),
        consistent: e_mc < params.resume_threshold_mm,
        chi_square: fit.chi_square,
        chi_square_bound: chi_square_quantile(fit.dof, params.consistency_z),
        decision: if e_mc < params.resume_threshold_mm {
            Decision::Resume
        } else {
            Decision::Abort
        },
        expected_path_error_mm: expected_rms,
        expected_path_error_max_mm: expected_max,
        fit,
    })
}

/// Normalised squared distance `r^T S^-1 r` (infinite when `S` is singular).
fn mahalanobis_sq(r: &nalgebra::Vector3<f64>, s: &Matrix3<f64>) -> f64 {
    s.try_inverse()
        .map_or(f64::INFINITY, |w| (r.transpose() * w * r)[(0, 0)])
}

/// Leave-one-out of `i` within `retained`: its residual vector and the residual's covariance.
fn leave_one_out(
    before: &[Point3<f64>],
    after: &[Point3<f64>],
    retained: &[usize],
    i: usize,
    params: &RegistrationParams,
) -> Option<(WeightedFit, nalgebra::Vector3<f64>, Matrix3<f64>)> {
    let others: Vec<usize> = retained.iter().copied().filter(|&k| k != i).collect();
    let (b, a) = (subset(before, &others), subset(after, &others));
    if check_geometry(&b, "before").is_err() || check_geometry(&a, "after").is_err() {
        return None;
    }
    let fit = fit_weighted(&b, &a, &params.noise_before, &params.noise_after)?;
    let residual = after[i] - fit.transform * before[i];
    let own = fit::residual_covariances(
        &fit.transform,
        &before[i..=i],
        &after[i..=i],
        &params.noise_before,
        &params.noise_after,
    )[0];
    let covariance = own + fit.prediction_covariance(&before[i]);
    Some((fit, residual, covariance))
}

fn register_robust(
    before: &[Point3<f64>],
    after: &[Point3<f64>],
    path: Option<&[Point3<f64>]>,
    params: &RegistrationParams,
    min_markers: usize,
) -> Result<Registration, RegistrationError> {
    let n = before.len();
    let mut retained: Vec<usize> = (0..n).collect();
    let mut excluded: Vec<usize> = Vec::new();
    let single_bound = chi_square_quantile(3, params.consistency_z);
    let fit_of = |set: &[usize]| {
        fit_weighted(
            &subset(before, set),
            &subset(after, set),
            &params.noise_before,
            &params.noise_after,
        )
    };
    let mut fit = fit_of(&retained).ok_or(RegistrationError::Singular)?;
    let mut consistent = fit.chi_square <= chi_square_quantile(fit.dof, params.consistency_z);
    while !consistent && retained.len() > min_markers {
        // The marker whose removal leaves the most consistent set (lowest chi-square per dof).
        let mut best: Option<(usize, f64, f64)> = None;
        for &i in &retained {
            if let Some((rest, residual, covariance)) = leave_one_out(before, after, &retained, i, params) {
                let per_dof = rest.chi_square / rest.dof.max(1) as f64;
                if best.is_none_or(|(_, b, _)| per_dof < b) {
                    best = Some((i, per_dof, mahalanobis_sq(&residual, &covariance)));
                }
            }
        }
        let Some((worst, _, own_sq)) = best else { break };
        if own_sq <= single_bound {
            // No single marker stands out: the set as a whole disagrees (deformation).
            break;
        }
        retained.retain(|&k| k != worst);
        excluded.push(worst);
        fit = fit_of(&retained).ok_or(RegistrationError::Singular)?;
        consistent = fit.chi_square <= chi_square_quantile(fit.dof, params.consistency_z);
    }
    excluded.sort_unstable();

    let mut marker_errors_mm = vec![0.0; n];
    let mut loo: Vec<f64> = Vec::with_capacity(retained.len());
    let mut unchecked_markers = Vec::new();
    for &i in &retained {
        if let Some((_, residual, _)) = leave_one_out(before, after, &retained, i, params) {
            marker_errors_mm[i] = residual.norm();
            loo.push(residual.norm());
        } else {
            unchecked_markers.push(i);
        }
    }
    if loo.is_empty() {
        return Err(RegistrationError::LeaveOneOutDegenerate { marker: retained[0] });
    }
    for &i in excluded.iter().chain(&unchecked_markers) {
        marker_errors_mm[i] = (fit.transform * before[i] - after[i]).norm();
    }
    let e_mc_mm = rms(&loo);
    let e_mc_max_mm = loo.iter().copied().fold(0.0, f64::max);
    let paper_fit_on: Vec<usize> = (0..n - 1).collect();
    let e_mc_paper_mm = held_out_residual(before, after, &paper_fit_on, n - 1);
    let chi_square_bound = chi_square_quantile(fit.dof, params.consistency_z);
    let scale = (fit.chi_square / fit.dof.max(1) as f64).sqrt().max(1.0);
    let (expected_rms, expected_max) = expected_error(&fit, path, &subset(before, &retained), scale);
    let decision = if consistent && e_mc_mm < params.resume_threshold_mm {
        Decision::Resume
    } else {
        Decision::Abort
    };
    Ok(Registration {
        method: RegistrationMethod::Robust,
        after_from_before: fit.transform,
        e_mc_mm,
        e_mc_paper_mm,
        e_mc_max_mm,
        marker_errors_mm,
        excluded_markers: excluded,
        unchecked_markers,
        consistent,
        chi_square: fit.chi_square,
        chi_square_bound,
        decision,
        expected_path_error_mm: expected_rms,
        expected_path_error_max_mm: expected_max,
        fit,
    })
}

/// RMS and max target error over `path` (or `markers` without a path).
fn expected_error(
    fit: &WeightedFit,
    path: Option<&[Point3<f64>]>,
    markers: &[Point3<f64>],
    scale: f64,
) -> (f64, f64) {
    let points = match path {
        Some(p) if !p.is_empty() => p,
        _ => markers,
    };
    let errors: Vec<f64> = points.iter().map(|p| fit.target_error_mm(p, scale)).collect();
    (rms(&errors), errors.iter().copied().fold(0.0, f64::max))
}

/// Where and how to resume: the remaining poses mapped into the new object pose.
#[derive(Debug, Clone)]
pub struct ResumePlan {
    /// Index (into the original poses) of the first pose to sweep again.
    pub resume_index: usize,
    /// Arc length of that pose along the original path, mm.
    pub resume_arc_mm: f64,
    /// `after_from_before * pose` for the poses from `resume_index` on.
    pub poses: Vec<Isometry3<f64>>,
}

/// Maps the poses from the breakpoint on into the new object pose. `stopped_at_arc_mm` is where
/// the last frame known to be good was taken (the arc length at the motion *onset*, not at its
/// detection); the sweep resumes at the last pose at or before it, so nothing between is skipped.
pub fn resume_plan(
    poses: &[Isometry3<f64>],
    pose_arc_mm: &[f64],
    stopped_at_arc_mm: f64,
    after_from_before: &Isometry3<f64>,
) -> ResumePlan {
    let count = poses.len().min(pose_arc_mm.len());
    let resume_index = pose_arc_mm[..count]
        .partition_point(|&s| s <= stopped_at_arc_mm)
        .saturating_sub(1);
    ResumePlan {
        resume_index,
        resume_arc_mm: pose_arc_mm.get(resume_index).copied().unwrap_or(0.0),
        poses: poses[resume_index.min(count)..count]
            .iter()
            .map(|p| after_from_before * p)
            .collect(),
    }
}

/// `MARKERS.json` of `marus register`.
#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct MarkersFile {
    /// Marker positions before the motion, mm.
    pub before_mm: Vec<[f64; 3]>,
    /// The same markers after the motion, same order, mm.
    pub after_mm: Vec<[f64; 3]>,
    /// Optional: the remaining sweep path in the before frame, mm.
    #[serde(default)]
    pub path_mm: Option<Vec<[f64; 3]>>,
    /// Optional: marker noise `[across, along]` the viewing ray, mm (default `[0.7, 1.5]`).
    #[serde(default)]
    pub marker_sd_mm: Option<[f64; 2]>,
    /// Optional: frames averaged into each position (default 1).
    #[serde(default)]
    pub frames_averaged: Option<usize>,
    /// Optional: `"robust"` (default) or `"paper"`.
    #[serde(default)]
    pub method: Option<RegistrationMethod>,
}

/// `RESULT.json` of `marus register`.
#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
pub struct RegistrationFile {
    /// `after_from_before`, 4x4 row-major.
    pub after_from_before: [f64; 16],
    /// See [`Registration::e_mc_mm`].
    pub e_mc_mm: f64,
    /// `"resume"` or `"abort"`.
    pub decision: Decision,
    /// Indices of the markers excluded as slipped.
    pub excluded_markers: Vec<usize>,
    /// See [`Registration::expected_path_error_mm`].
    pub expected_path_error_mm: f64,
    /// The paper's Eq. 6 on the last marker, mm (`null` when the other markers are collinear).
    pub e_mc_paper_mm: Option<f64>,
    /// Largest leave-one-out residual, mm.
    pub e_mc_max_mm: f64,
    /// Per-marker errors, mm (see [`Registration::marker_errors_mm`]).
    pub marker_errors_mm: Vec<f64>,
    /// Largest expected error on the path, mm.
    pub expected_path_error_max_mm: f64,
    /// Whether the retained markers agree with one rigid motion.
    pub consistent: bool,
    /// What `expected_path_error_mm` was evaluated on: `"path"` or `"markers"`.
    pub expected_error_over: String,
    /// `"robust"` or `"paper"`.
    pub method: RegistrationMethod,
}

impl RegistrationFile {
    /// The file form of a registration.
    pub fn from_registration(registration: &Registration, over_path: bool) -> Self {
        Self {
            after_from_before: crate::calibration::row_major(&registration.after_from_before),
            e_mc_mm: registration.e_mc_mm,
            decision: registration.decision,
            excluded_markers: registration.excluded_markers.clone(),
            expected_path_error_mm: registration.expected_path_error_mm,
            e_mc_paper_mm: registration.e_mc_paper_mm,
            e_mc_max_mm: registration.e_mc_max_mm,
            marker_errors_mm: registration.marker_errors_mm.clone(),
            expected_path_error_max_mm: registration.expected_path_error_max_mm,
            consistent: registration.consistent,
            expected_error_over: if over_path { "path" } else { "markers" }.to_owned(),
            method: registration.method,
        }
    }
}

#[cfg(test)]
pub(crate) mod tests;
