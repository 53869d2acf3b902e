//! The RGB-D camera model: pinhole intrinsics plus Brown-Conrady / rational distortion, as the Azure
//! Kinect ROS driver publishes them (`rational_polynomial`, D = `[k1 k2 p1 p2 k3 k4 k5 k6]`).
//!
//! ```text
//!   camera (mm, x right, y down, z ahead) --project--> pixel (u right, v down)
//!   pixel + depth (mm, z along the optical axis) --deproject--> camera (mm)
//! ```
//!
//! Pixel coordinates follow OpenCV: the centre of pixel `(col, row)` is at `(u, v) = (col, row)`.
//! A depth reading is the z coordinate of the surface point in the camera frame (what the Kinect's
//! `depth_to_rgb` registration produces), not the distance along the ray.
//!
//! Distortion maps *normalised* coordinates `(x, y) = (X/Z, Y/Z)` to distorted ones:
//! ```text
//!   r2 = x² + y²,   radial = (1 + k1 r2 + k2 r2² + k3 r2³) / (1 + k4 r2 + k5 r2² + k6 r2³)
//!   x_d = x radial + 2 p1 x y + p2 (r2 + 2 x²)
//!   y_d = y radial + p1 (r2 + 2 y²) + 2 p2 x y
//!   u = fx x_d + cx,   v = fy y_d + cy
//! ```
//! Undistortion has no closed form: [`CameraIntrinsics::undistort_normalized`] runs Newton's method on
//! the analytic Jacobian and reports non-convergence instead of returning a wrong ray.

use std::path::{Path, PathBuf};

use nalgebra::{Matrix2, Point2, Point3, Vector2, Vector3};
use serde::{Deserialize, Serialize};

/// Largest image side accepted from a CAMERA.json (pixels); larger is certainly a corrupt file.
pub const MAX_IMAGE_SIDE_PX: u32 = 16_384;

/// Residual (normalised units) below which undistortion has converged: about 1e-7 pixel at f = 1000.
const UNDISTORT_TOLERANCE: f64 = 1e-10;
/// Newton iterations before undistortion gives up.
const UNDISTORT_MAX_ITERATIONS: usize = 30;

/// How the distortion coefficients are to be read.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "snake_case")]
pub enum DistortionModel {
    /// OpenCV's rational model, `[k1 k2 p1 p2 k3 k4 k5 k6]` (`plumb_bob` is its special case k4 = k5 = k6 = 0).
    #[default]
    RationalPolynomial,
    /// `[k1 k2 p1 p2 k3]`, missing coefficients are zero.
    PlumbBob,
}

/// Why intrinsics are unusable, or a pixel cannot be mapped.
#[derive(Debug, thiserror::Error)]
pub enum CameraError {
    /// The intrinsics file could not be read.
    #[error("cannot read camera intrinsics {path}: {source}")]
    Io {
        /// The file.
        path: PathBuf,
        /// What the OS said.
        source: std::io::Error,
    },
    /// The intrinsics file is not the CAMERA.json schema.
    #[error("camera intrinsics {path} is not valid CAMERA.json: {source}")]
    Json {
        /// The file.
        path: PathBuf,
        /// What the parser said (it names the field and line).
        source: serde_json::Error,
    },
    /// A field has an impossible value.
    #[error("camera intrinsics field `{field}` is invalid: {reason}")]
    InvalidField {
        /// The JSON field name.
        field: &'static str,
        /// Why.
        reason: String,
    },
}

/// Intrinsics of the colour camera, the JSON of `marus plan --intrinsics CAMERA.json`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct CameraIntrinsics {
    /// Image width, pixels.
    pub width: u32,
    /// Image height, pixels.
    pub height: u32,
    /// Focal length along u, pixels.
    pub fx: f64,
    /// Focal length along v, pixels.
    pub fy: f64,
    /// Principal point u, pixels.
    pub cx: f64,
    /// Principal point v, pixels.
    pub cy: f64,
    /// Distortion model.
    #[serde(default)]
    pub distortion_model: DistortionModel,
    /// Distortion coefficients in OpenCV order; fewer than 8 are padded with zeros.
    #[serde(default)]
    pub distortion: Vec<f64>,
}

/// The eight coefficients of the rational model, unpacked once (OpenCV order is `k1 k2 p1 p2 k3 k4 k5 k6`).
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct DistortionCoefficients {
    /// Radial numerator, r², r⁴, r⁶.
    pub k1: f64,
    /// See `k1`.
    pub k2: f64,
    /// See `k1`.
    pub k3: f64,
    /// Radial denominator, r², r⁴, r⁶ (zero for `plumb_bob`).
    pub k4: f64,
    /// See `k4`.
    pub k5: f64,
    /// See `k4`.
    pub k6: f64,
    /// Tangential.
    pub p1: f64,
    /// Tangential.
    pub p2: f64,
}

impl DistortionCoefficients {
    /// Distorted normalised coordinates and the 2x2 Jacobian d(distorted)/d(undistorted);
    /// `None` where the rational denominator vanishes (outside the model's valid field).
    pub fn distort_with_jacobian(&self, p: Vector2<f64>) -> Option<(Vector2<f64>, Matrix2<f64>)> {
        let (x, y) = (p.x, p.y);
        let r2 = x * x + y * y;
        let numerator = 1.0 + r2 * (self.k1 + r2 * (self.k2 + r2 * self.k3));
        let denominator = 1.0 + r2 * (self.k4 + r2 * (self.k5 + r2 * self.k6));
        if denominator.abs() < 1e-12 || !denominator.is_finite() {
            return None;
        }
        let radial = numerator / denominator;
        let d_numerator = self.k1 + r2 * (2.0 * self.k2 + 3.0 * r2 * self.k3);
        let d_denominator = self.k4 + r2 * (2.0 * self.k5 + 3.0 * r2 * self.k6);
        // d(radial)/d(r2)
        let d_radial = (d_numerator * denominator - numerator * d_denominator) / (denominator * denominator);
        let (p1, p2) = (self.p1, self.p2);
        let distorted = Vector2::new(
            x * radial + 2.0 * p1 * x * y + p2 * (r2 + 2.0 * x * x),
            y * radial + p1 * (r2 + 2.0 * y * y) + 2.0 * p2 * x * y,
        );
        let jacobian = Matrix2::new(
            radial + 2.0 * x * x * d_radial + 2.0 * p1 * y + 6.0 * p2 * x,
            2.0 * x * y * d_radial + 2.0 * p1 * x + 2.0 * p2 * y,
            2.0 * x * y * d_radial + 2.0 * p1 * x + 2.0 * p2 * y,
            radial + 2.0 * y * y * d_radial + 6.0 * p1 * y + 2.0 * p2 * x,
        );
        Some((distorted, jacobian))
    }

    /// True when every coefficient is zero (a pure pinhole).
    pub fn is_zero(&self) -> bool {
        [
            self.k1, self.k2, self.k3, self.k4, self.k5, self.k6, self.p1, self.p2,
        ]
        .iter()
        .all(|c| *c == 0.0)
    }
}

impl CameraIntrinsics {
    /// A distortion-free pinhole camera.
    pub fn pinhole(width: u32, height: u32, fx: f64, fy: f64, cx: f64, cy: f64) -> Self {
        Self {
            width,
            height,
            fx,
            fy,
            cx,
            cy,
            distortion_model: DistortionModel::RationalPolynomial,
            distortion: vec![0.0; 8],
        }
    }

    /// Typical values of an Azure Kinect colour camera at 1280x720 (the rational model nearly cancels
    /// itself over the image, as on the real device). A realistic example for tests and the digital
    /// twin, not a calibration of any one device.
    pub fn azure_kinect_720p() -> Self {
        Self {
            width: 1280,
            height: 720,
            fx: 607.0,
            fy: 606.6,
            cx: 638.3,
            cy: 367.4,
            distortion_model: DistortionModel::RationalPolynomial,
            distortion: vec![0.46, -2.6, 0.0007, -0.0003, 1.5, 0.34, -2.43, 1.43],
        }
    }

    /// Reads and validates a CAMERA.json file.
    pub fn from_json_file(path: &Path) -> Result<Self, CameraError> {
        let text = std::fs::read_to_string(path).map_err(|source| CameraError::Io {
            path: path.to_path_buf(),
            source,
        })?;
        Self::from_json_str(&text, path)
    }

    /// Parses and validates the text of a CAMERA.json file (`path` names it in errors).
    pub fn from_json_str(text: &str, path: &Path) -> Result<Self, CameraError> {
        let intrinsics: Self = serde_json::from_str(text).map_err(|source| CameraError::Json {
            path: path.to_path_buf(),
            source,
        })?;
        intrinsics.validate()?;
        Ok(intrinsics)
    }

    /// Checks that every field is usable: positive finite focal lengths, a principal point near the
    /// image, a sane image size, finite coefficients of a count the model allows.
    pub fn validate(&self) -> Result<(), CameraError> {
        let invalid = |field: &'static str, reason: String| Err(CameraError::InvalidField { field, reason });
        if self.width == 0 || self.width > MAX_IMAGE_SIDE_PX {
            return invalid(
                "width",
                format!("{} is not in 1..={MAX_IMAGE_SIDE_PX}", self.width),
            );
        }
        if self.height == 0 || self.height > MAX_IMAGE_SIDE_PX {
            return invalid(
                "height",
                format!("{} is not in 1..={MAX_IMAGE_SIDE_PX}", self.height),
            );
        }
        for (field, value) in [("fx", self.fx), ("fy", self.fy)] {
            if !value.is_finite() || value <= 0.0 {
                return invalid(
                    field,
                    format!("focal length must be finite and positive, got {value}"),
                );
            }
        }
        for (field, value, side) in [("cx", self.cx, self.width), ("cy", self.cy, self.height)] {
            let side = f64::from(side);
            if !value.is_finite() || value < -side || value > 2.0 * side {
                return invalid(
                    field,
                    format!("principal point must be finite and near the image, got {value}"),
                );
            }
        }
        let max_coefficients = match self.distortion_model {
            DistortionModel::RationalPolynomial => 8,
            DistortionModel::PlumbBob => 5,
        };
        if self.distortion.len() > max_coefficients {
            return invalid(
                "distortion",
                format!(
                    "{:?} takes at most {max_coefficients} coefficients, got {}",
                    self.distortion_model,
                    self.distortion.len()
                ),
            );
        }
        if let Some((index, value)) = self.distortion.iter().enumerate().find(|(_, c)| !c.is_finite()) {
            return invalid("distortion", format!("coefficient {index} is {value}"));
        }
        Ok(())
    }

    /// The coefficients unpacked from OpenCV order, zero-padded.
    pub fn coefficients(&self) -> DistortionCoefficients {
        let c = |i: usize| self.distortion.get(i).copied().unwrap_or(0.0);
        let rational = self.distortion_model == DistortionModel::RationalPolynomial;
        DistortionCoefficients {
            k1: c(0),
            k2: c(1),
            p1: c(2),
            p2: c(3),
            k3: c(4),
            k4: if rational { c(5) } else { 0.0 },
            k5: if rational { c(6) } else { 0.0 },
            k6: if rational { c(7) } else { 0.0 },
        }
    }

    /// Distorted normalised coordinates of undistorted ones; `None` outside the model's valid field.
    pub fn distort_normalized(&self, undistorted: Vector2<f64>) -> Option<Vector2<f64>> {
        self.coefficients()
            .distort_with_jacobian(undistorted)
            .map(|(distorted, _)| distorted)
    }

    /// Inverts the distortion by Newton's method; `None` when it does not converge (a pixel outside the
    /// region where the model is invertible). Starts from the distorted point itself, which is within a
    /// few per cent for real lenses.
    pub fn undistort_normalized(&self, distorted: Vector2<f64>) -> Option<Vector2<f64>> {
        self.undistort_normalized_from(distorted, distorted)
    }

    /// Undistortion started from `guess` (a neighbouring pixel's solution converges in one or two steps).
    pub fn undistort_normalized_from(
        &self,
        distorted: Vector2<f64>,
        guess: Vector2<f64>,
    ) -> Option<Vector2<f64>> {
        let coefficients = self.coefficients();
        if coefficients.is_zero() {
            return Some(distorted);
        }
        let mut estimate = guess;
        for _ in 0..UNDISTORT_MAX_ITERATIONS {
            let (value, jacobian) = coefficients.distort_with_jacobian(estimate)?;
            let residual = value - distorted;
            if residual.norm() < UNDISTORT_TOLERANCE {
                return Some(estimate);
            }
            let step = jacobian.try_inverse()? * residual;
            // Damp huge steps: far outside the lens's field Newton can jump to another branch.
            let limit = 0.5 * (1.0 + estimate.norm());
            estimate -= if step.norm() > limit {
                step * (limit / step.norm())
            } else {
                step
            };
        }
        let (value, _) = coefficients.distort_with_jacobian(estimate)?;
        ((value - distorted).norm() < UNDISTORT_TOLERANCE).then_some(estimate)
    }

    /// Pixel of a distorted normalised point.
    pub fn normalized_to_pixel(&self, distorted: Vector2<f64>) -> Point2<f64> {
        Point2::new(self.fx * distorted.x + self.cx, self.fy * distorted.y + self.cy)
    }

    /// Distorted normalised coordinates of a pixel.
    pub fn pixel_to_distorted(&self, pixel: Point2<f64>) -> Vector2<f64> {
        Vector2::new((pixel.x - self.cx) / self.fx, (pixel.y - self.cy) / self.fy)
    }

    /// Projects a camera-frame point (mm) to a pixel; `None` behind the camera or where the
    /// distortion model is undefined.
    pub fn project(&self, p_in_camera_mm: &Point3<f64>) -> Option<Point2<f64>> {
        if p_in_camera_mm.z <= 0.0 || !p_in_camera_mm.coords.iter().all(|c| c.is_finite()) {
            return None;
        }
        let normalized = Vector2::new(
            p_in_camera_mm.x / p_in_camera_mm.z,
            p_in_camera_mm.y / p_in_camera_mm.z,
        );
        self.distort_normalized(normalized)
            .map(|distorted| self.normalized_to_pixel(distorted))
    }

    /// Undistorted normalised ray `(x, y, 1)` through a pixel; `None` where undistortion fails.
    pub fn ray(&self, pixel: Point2<f64>) -> Option<Vector3<f64>> {
        self.undistort_normalized(self.pixel_to_distorted(pixel))
            .map(|n| Vector3::new(n.x, n.y, 1.0))
    }

    /// The camera-frame point (mm) seen at `pixel` with depth `depth_mm` (z along the optical axis).
    /// `None` for a non-positive or non-finite depth or a pixel that cannot be undistorted.
    pub fn deproject(&self, pixel: Point2<f64>, depth_mm: f64) -> Option<Point3<f64>> {
        if !depth_mm.is_finite() || depth_mm <= 0.0 {
            return None;
        }
        self.ray(pixel).map(|ray| Point3::from(ray * depth_mm))
    }

    /// Whether a pixel position lies inside the image (pixel centres at integers, edges at -0.5).
    pub fn contains(&self, pixel: Point2<f64>) -> bool {
        pixel.x >= -0.5
            && pixel.y >= -0.5
            && pixel.x < f64::from(self.width) - 0.5
            && pixel.y < f64::from(self.height) - 0.5
    }

    /// Mean focal length, pixels: converts a size in mm at depth z into pixels (`f * size / z`).
    pub fn mean_focal_px(&self) -> f64 {
        0.5 * (self.fx + self.fy)
    }

    /// The undistorted rays of every pixel centre, row-major; computed once per camera and reused by
    /// everything that deprojects many pixels (the renderer).
    pub fn ray_table(&self) -> RayTable {
        let patch = self.ray_patch(0, 0, i64::from(self.width) - 1, i64::from(self.height) - 1);
        RayTable {
            width: patch.width,
            height: patch.height,
            rays: patch.rays.iter().map(|r| [r[0] as f32, r[1] as f32]).collect(),
        }
    }

    /// The undistorted rays of the pixels `col0..=col1`, `row0..=row1` (clamped to the image), for the
    /// fits that deproject the same neighbourhoods many times.
    pub fn ray_patch(&self, col0: i64, row0: i64, col1: i64, row1: i64) -> RayPatch {
        let (w, h) = (i64::from(self.width), i64::from(self.height));
        let (col0, row0) = (col0.clamp(0, w - 1), row0.clamp(0, h - 1));
        let (col1, row1) = (col1.clamp(col0, w - 1), row1.clamp(row0, h - 1));
        let width = (col1 - col0 + 1) as usize;
        let height = (row1 - row0 + 1) as usize;
        let mut rays = Vec::with_capacity(width * height);
        for row in row0..=row1 {
            // Newton from the previous pixel's solution converges in one or two steps.
            let mut guess: Option<Vector2<f64>> = None;
            for col in col0..=col1 {
                let distorted = self.pixel_to_distorted(Point2::new(col as f64, row as f64));
                let solution = self.undistort_normalized_from(distorted, guess.unwrap_or(distorted));
                guess = solution;
                rays.push(solution.map_or([f64::NAN, f64::NAN], |r| [r.x, r.y]));
            }
        }
        RayPatch {
            col0,
            row0,
            width,
            height,
            rays,
        }
    }
}

/// Undistorted normalised rays of a rectangle of pixel centres; `NaN` where undistortion failed.
#[derive(Debug, Clone)]
pub struct RayPatch {
    col0: i64,
    row0: i64,
    width: usize,
    height: usize,
    rays: Vec<[f64; 2]>,
}

impl RayPatch {
    /// The ray `(x, y, 1)` through pixel `(col, row)`: `None` outside the patch, `Some(None)` where
    /// undistortion failed.
    pub fn ray(&self, col: i64, row: i64) -> Option<Option<Vector3<f64>>> {
        let (c, r) = (col - self.col0, row - self.row0);
        if c < 0 || r < 0 || c as usize >= self.width || r as usize >= self.height {
            return None;
        }
        let [x, y] = self.rays[r as usize * self.width + c as usize];
        Some((x.is_finite() && y.is_finite()).then(|| Vector3::new(x, y, 1.0)))
    }
}

/// Undistorted normalised rays of all pixel centres; `NaN` where undistortion failed.
#[derive(Debug, Clone)]
pub struct RayTable {
    width: usize,
    height: usize,
    rays: Vec<[f32; 2]>,
}

impl RayTable {
    /// Image width, pixels.
    pub fn width(&self) -> usize {
        self.width
    }

    /// Image height, pixels.
    pub fn height(&self) -> usize {
        self.height
    }

    /// The ray `(x, y, 1)` through the centre of pixel `(col, row)`; `None` outside the image or where
    /// undistortion failed.
    pub fn ray(&self, col: usize, row: usize) -> Option<Vector3<f64>> {
        if col >= self.width || row >= self.height {
            return None;
        }
        let [x, y] = self.rays[row * self.width + col];
        (x.is_finite() && y.is_finite()).then(|| Vector3::new(f64::from(x), f64::from(y), 1.0))
    }

    /// The camera-frame point (mm) at pixel `(col, row)` with z = `depth_mm`.
    pub fn deproject(&self, col: usize, row: usize, depth_mm: f64) -> Option<Point3<f64>> {
        self.ray(col, row).map(|r| Point3::from(r * depth_mm))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn kinect() -> CameraIntrinsics {
        CameraIntrinsics::azure_kinect_720p()
    }

    #[test]
    fn project_deproject_round_trip_is_sub_micro_pixel_over_the_image() {
        let camera = kinect();
        let mut worst_px: f64 = 0.0;
        let mut worst_mm: f64 = 0.0;
        for row in (0..720).step_by(37) {
            for col in (0..1280).step_by(41) {
                let pixel = Point2::new(f64::from(col) + 0.25, f64::from(row) + 0.75);
                let depth_mm = 400.0 + f64::from(col + row);
                let p = camera.deproject(pixel, depth_mm).expect("inside the valid field");
                assert!((p.z - depth_mm).abs() < 1e-9, "depth is z along the optical axis");
                let back = camera.project(&p).expect("in front of the camera");
                worst_px = worst_px.max((back - pixel).norm());
                let again = camera.deproject(back, depth_mm).expect("inside");
                worst_mm = worst_mm.max((again - p).norm());
            }
        }
        assert!(worst_px < 1e-6, "round trip error {worst_px} px");
        assert!(worst_mm < 1e-6, "round trip error {worst_mm} mm");
    }

    #[test]
    fn undistortion_of_strong_plumb_bob_distortion_converges() {
        let mut camera = CameraIntrinsics::pinhole(1280, 720, 600.0, 600.0, 640.0, 360.0);
        camera.distortion_model = DistortionModel::PlumbBob;
        camera.distortion = vec![-0.3, 0.12, 0.001, -0.002, -0.02];
        let mut worst: f64 = 0.0;
        for (x, y) in [(0.0, 0.0), (0.5, 0.3), (-0.9, 0.5), (0.8, -0.55), (-0.2, -0.1)] {
            let undistorted = Vector2::new(x, y);
            let distorted = camera.distort_normalized(undistorted).expect("valid field");
            assert!(
                (distorted - undistorted).norm() > 1e-3 || x == 0.0,
                "distortion is not trivial"
            );
            let back = camera.undistort_normalized(distorted).expect("converges");
            worst = worst.max((back - undistorted).norm() * camera.fx);
        }
        assert!(worst < 1e-6, "undistortion error {worst} px");
    }

    #[test]
    fn rational_jacobian_matches_finite_differences() {
        let coefficients = kinect().coefficients();
        let p = Vector2::new(0.41, -0.27);
        let (_, jacobian) = coefficients.distort_with_jacobian(p).expect("valid");
        let h = 1e-7;
        for axis in 0..2 {
            let mut step = Vector2::zeros();
            step[axis] = h;
            let (plus, _) = coefficients.distort_with_jacobian(p + step).expect("valid");
            let (minus, _) = coefficients.distort_with_jacobian(p - step).expect("valid");
            let numeric = (plus - minus) / (2.0 * h);
            assert!((numeric - jacobian.column(axis)).norm() < 1e-6, "column {axis}");
        }
    }

    #[test]
    fn ray_table_agrees_with_per_pixel_deprojection() {
        let camera = CameraIntrinsics {
            width: 64,
            height: 40,
            ..kinect()
        };
        let table = camera.ray_table();
        for (col, row) in [(0, 0), (63, 39), (20, 17)] {
            let direct = camera
                .deproject(Point2::new(col as f64, row as f64), 800.0)
                .expect("valid");
            let tabled = table.deproject(col, row, 800.0).expect("valid");
            assert!((direct - tabled).norm() < 1e-3, "f32 table within a micrometre");
        }
        assert!(table.ray(64, 0).is_none());
    }

    #[test]
    fn invalid_intrinsics_name_the_field() {
        let text = r#"{"width":1280,"height":720,"fx":600,"fy":600,"cx":640,"cy":360,
            "distortion_model":"rational_polynomial","distortion":[0,0,0,0,0,0,0,0]}"#;
        let good: CameraIntrinsics = serde_json::from_str(text).expect("valid json");
        good.validate().expect("valid");
        let cases: [(&str, CameraIntrinsics); 5] = [
            (
                "fx",
                CameraIntrinsics {
                    fx: f64::NAN,
                    ..good.clone()
                },
            ),
            (
                "fy",
                CameraIntrinsics {
                    fy: -1.0,
                    ..good.clone()
                },
            ),
            (
                "width",
                CameraIntrinsics {
                    width: 0,
                    ..good.clone()
                },
            ),
            (
                "cy",
                CameraIntrinsics {
                    cy: 1e9,
                    ..good.clone()
                },
            ),
            (
                "distortion",
                CameraIntrinsics {
                    distortion: vec![0.0; 9],
                    ..good.clone()
                },
            ),
        ];
        for (field, bad) in cases {
            let message = bad.validate().expect_err(field).to_string();
            assert!(message.contains(field), "{message}");
        }
        let unknown_model = text.replace("rational_polynomial", "fisheye");
        assert!(serde_json::from_str::<CameraIntrinsics>(&unknown_model).is_err());
    }

    #[test]
    fn behind_camera_does_not_project_and_bad_depth_does_not_deproject() {
        let camera = kinect();
        assert!(camera.project(&Point3::new(0.0, 0.0, -5.0)).is_none());
        assert!(camera.project(&Point3::new(f64::NAN, 0.0, 5.0)).is_none());
        assert!(camera.deproject(Point2::new(10.0, 10.0), 0.0).is_none());
        assert!(camera.deproject(Point2::new(10.0, 10.0), f64::NAN).is_none());
    }
}
