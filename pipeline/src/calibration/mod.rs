//! Hand-eye calibration (paper Sec. II-B, Eq. 1) and the `ArUco` route that keeps it valid when the
//! camera moves.
//!
//! ```text
//!   base <--base_from_camera-- camera --camera_from_aruco--> aruco (fixed to the robot base)
//!     \_____________________base_from_aruco_____________________/
//!
//!   once:               base_from_aruco  = base_from_camera * camera_from_aruco
//!   after a camera move: base_from_camera = base_from_aruco * aruco_from_camera
//! ```
//!
//! [`calibrate_hand_eye`] fits `base_from_camera` to paired points (a chessboard corner seen by the
//! camera and touched with a pointer on the flange) by least squares with outlier rejection
//! ([`robust`]); the pure-Rust parts need no system library. Chessboard and `ArUco` detection from
//! images live in `detect` behind the `opencv` cargo feature.

#[cfg(feature = "opencv")]
pub mod detect;
pub mod rigid;
pub mod robust;

pub use rigid::{RigidFitError, fit_rigid};
pub use robust::{RobustFit, RobustFitError, RobustParams, fit_rigid_robust};

use nalgebra::{Isometry3, Point3};
use serde::{Deserialize, Serialize};

/// `base_from_camera` and how well the pairs agree with it.
#[derive(Debug, Clone)]
pub struct HandEyeCalibration {
    /// The camera frame in the robot base frame.
    pub base_from_camera: Isometry3<f64>,
    /// `|base_from_camera * camera_i - base_i|` for every pair (outliers included), mm.
    pub residuals_mm: Vec<f64>,
    /// Indices of the pairs rejected as outliers.
    pub excluded: Vec<usize>,
    /// RMS residual of the inliers, mm.
    pub rms_mm: f64,
    /// Estimated noise per axis of the inliers, mm.
    pub noise_sd_mm: f64,
    /// The inlier threshold that was applied, mm.
    pub threshold_mm: f64,
}

/// Fits `base_from_camera` to `camera_mm[i] <-> base_mm[i]` (at least 4 pairs; see
/// [`rigid`] for the rejected configurations, [`robust`] for the outlier rule).
pub fn calibrate_hand_eye(
    camera_mm: &[Point3<f64>],
    base_mm: &[Point3<f64>],
    params: &RobustParams,
) -> Result<HandEyeCalibration, RobustFitError> {
    let fit = fit_rigid_robust(camera_mm, base_mm, params)?;
    let inlier_residuals: Vec<f64> = fit
        .residuals_mm
        .iter()
        .zip(&fit.inliers)
        .filter(|(_, k)| **k)
        .map(|(r, _)| *r)
        .collect();
    Ok(HandEyeCalibration {
        base_from_camera: fit.transform,
        rms_mm: rigid::rms(&inlier_residuals),
        excluded: fit
            .inliers
            .iter()
            .enumerate()
            .filter(|(_, k)| !**k)
            .map(|(i, _)| i)
            .collect(),
        residuals_mm: fit.residuals_mm,
        noise_sd_mm: fit.noise_sd_mm,
        threshold_mm: fit.threshold_mm,
    })
}

/// The `ArUco` route: `base_from_aruco` fixed once, `base_from_camera` recomputed from each new
/// `camera_from_aruco` (the marker's pose as an `ArUco` detector reports it).
#[derive(Debug, Clone, PartialEq)]
pub struct ArucoCalibration {
    /// The `ArUco` marker in the robot base frame (fixed to the base).
    pub base_from_aruco: Isometry3<f64>,
    /// The current camera pose in the base frame.
    pub base_from_camera: Isometry3<f64>,
    /// Camera motion (marker pose change) below which [`ArucoCalibration::update`] keeps the
    /// current `base_from_camera`, mm at the marker / degrees. Keeps the calibration from jittering
    /// with the marker-pose noise while the camera stands still.
    pub still_threshold_mm: f64,
    /// See `still_threshold_mm`.
    pub still_threshold_deg: f64,
}

/// What [`ArucoCalibration::update`] did.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct CameraUpdate {
    /// Whether the camera was found to have moved (and `base_from_camera` was replaced).
    pub moved: bool,
    /// Translation of the marker in the camera frame since the current estimate, mm.
    pub shift_mm: f64,
    /// Rotation of the marker in the camera frame since the current estimate, degrees.
    pub shift_deg: f64,
}

impl ArucoCalibration {
    /// From the first hand-eye calibration and the marker pose seen at that time:
    /// `base_from_aruco = base_from_camera * camera_from_aruco`.
    pub fn from_first_calibration(
        base_from_camera: Isometry3<f64>,
        camera_from_aruco: &Isometry3<f64>,
    ) -> Self {
        Self {
            base_from_aruco: base_from_camera * camera_from_aruco,
            base_from_camera,
            still_threshold_mm: 2.0,
            still_threshold_deg: 0.5,
        }
    }

    /// `base_from_aruco * aruco_from_camera` for a marker pose `camera_from_aruco`.
    pub fn base_from_camera_for(&self, camera_from_aruco: &Isometry3<f64>) -> Isometry3<f64> {
        self.base_from_aruco * camera_from_aruco.inverse()
    }

    /// Takes a new marker pose; replaces `base_from_camera` when the marker moved in the camera
    /// image by more than the still thresholds (i.e. the camera moved).
    pub fn update(&mut self, camera_from_aruco: &Isometry3<f64>) -> CameraUpdate {
        let expected = self.base_from_camera.inverse() * self.base_from_aruco;
        let change = expected.inverse() * camera_from_aruco;
        let shift_mm = (camera_from_aruco.translation.vector - expected.translation.vector).norm();
        let shift_deg = change.rotation.angle().to_degrees();
        let moved = shift_mm > self.still_threshold_mm || shift_deg > self.still_threshold_deg;
        if moved {
            self.base_from_camera = self.base_from_camera_for(camera_from_aruco);
        }
        CameraUpdate {
            moved,
            shift_mm,
            shift_deg,
        }
    }
}

/// `PAIRS.json` of `marus calibrate --pairs`: the same points in the camera and the robot base
/// frame, in the same order, mm.
#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct PairsFile {
    /// Points in the camera frame, mm.
    pub camera_mm: Vec<[f64; 3]>,
    /// The same points in the robot base frame, mm.
    pub base_mm: Vec<[f64; 3]>,
}

/// `CALIB.json` written by `marus calibrate`.
#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
pub struct CalibrationFile {
    /// `base_from_camera`, 4x4 row-major, mm.
    pub base_from_camera: [f64; 16],
    /// Residual of every pair, mm (outliers included).
    pub residuals_mm: Vec<f64>,
    /// Indices of the pairs rejected as outliers.
    pub excluded: Vec<usize>,
    /// RMS residual of the inliers, mm.
    pub rms_mm: f64,
    /// Estimated noise per axis, mm.
    pub noise_sd_mm: f64,
    /// Outlier threshold applied, mm.
    pub threshold_mm: f64,
    /// Pairs used.
    pub pair_count: usize,
}

impl CalibrationFile {
    /// The file form of a calibration.
    pub fn from_calibration(calibration: &HandEyeCalibration) -> Self {
        Self {
            base_from_camera: row_major(&calibration.base_from_camera),
            residuals_mm: calibration.residuals_mm.clone(),
            excluded: calibration.excluded.clone(),
            rms_mm: calibration.rms_mm,
            noise_sd_mm: calibration.noise_sd_mm,
            threshold_mm: calibration.threshold_mm,
            pair_count: calibration.residuals_mm.len(),
        }
    }
}

/// A rigid transform as 16 numbers, row-major 4x4.
pub fn row_major(transform: &Isometry3<f64>) -> [f64; 16] {
    let m = transform.to_homogeneous();
    let mut out = [0.0; 16];
    for r in 0..4 {
        for c in 0..4 {
            out[4 * r + c] = m[(r, c)];
        }
    }
    out
}

/// `[x, y, z]` triples as points.
pub fn to_points(values: &[[f64; 3]]) -> Vec<Point3<f64>> {
    values.iter().map(|v| Point3::new(v[0], v[1], v[2])).collect()
}

#[cfg(test)]
pub(crate) mod tests;
