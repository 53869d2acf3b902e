//! The vision and planning pipeline from Python: `plan` (one RGB-D + IR frame -> sweep plan),
//! `register_markers` (object motion from markers), `calibrate_points` (hand-eye `base_from_camera`)
//! and `synthetic_frame` (the digital twin's camera, with ground truth, to try them without a camera).
//!
//! The results carry the same quantities as the JSON of `marus plan`, `marus register` and
//! `marus calibrate`, as numpy arrays (camera frame, mm; 4x4 transforms named `a_from_b`).
//!
//! Copies: the three images are copied once into the pipeline's image buffers.

use std::path::PathBuf;

use marus_pipeline::CameraIntrinsics;
use marus_pipeline::calibration::{RobustParams, calibrate_hand_eye};
use marus_pipeline::images::image::RgbImage;
use marus_pipeline::images::{DepthImage, IrImage, RgbdFrame};
use marus_pipeline::planning::{PlanningParams, plan_sweep};
use marus_pipeline::registration::{
    Decision, MarkerNoise, RegistrationMethod, RegistrationParams, register_markers as engine_register,
};
use marus_pipeline::synthetic::random::{SceneRanges, random_sweep_scene};
use marus_pipeline::synthetic::{Renderer, SensorModel};
use marus_pipeline::vision::{VisionParams, extract_sweep_path};
use nalgebra::{Isometry3, Vector3};
use numpy::PyUntypedArrayMethods;
use numpy::ndarray::{Ix2, Ix3};
use pyo3::exceptions::PyValueError;
use pyo3::prelude::*;
use pyo3::types::{PyDict, PyList};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;

use crate::arrays::{self, bad_argument};
use crate::errors::{config_err, pipeline_err};

fn intrinsics_from(obj: &Bound<'_, PyAny>) -> PyResult<CameraIntrinsics> {
    let py = obj.py();
    if obj.cast::<PyDict>().is_ok() {
        let text: String = py.import("json")?.call_method1("dumps", (obj,))?.extract()?;
        let camera: CameraIntrinsics = serde_json::from_str(&text)
            .map_err(|e| pipeline_err(&format!("intrinsics is not the CAMERA.json schema: {e}")))?;
        camera.validate().map_err(|e| pipeline_err(&e))?;
        return Ok(camera);
    }
    let path: PathBuf = obj.extract().map_err(|_| {
        bad_argument(
            "intrinsics",
            "a CAMERA.json dict or the path of a CAMERA.json file",
            obj,
        )
    })?;
    CameraIntrinsics::from_json_file(&path).map_err(|e| pipeline_err(&e))
}

fn intrinsics_to_dict<'py>(py: Python<'py>, camera: &CameraIntrinsics) -> PyResult<Bound<'py, PyAny>> {
    let text = serde_json::to_string(camera).map_err(|e| PyValueError::new_err(e.to_string()))?;
    py.import("json")?.call_method1("loads", (text,))
}

fn check_size(
    name: &str,
    obj: &Bound<'_, PyAny>,
    shape: &[usize],
    camera: &CameraIntrinsics,
    expected: &str,
) -> PyResult<()> {
    if shape[0] != camera.height as usize || shape[1] != camera.width as usize {
        return Err(PyValueError::new_err(format!(
            "{name}: expected {expected} of {}x{} pixels (the intrinsics' size), got {}",
            camera.width,
            camera.height,
            arrays::describe(obj)
        )));
    }
    Ok(())
}

fn frame_from_arrays(
    rgb: &Bound<'_, PyAny>,
    depth: &Bound<'_, PyAny>,
    ir: &Bound<'_, PyAny>,
    camera: &CameraIntrinsics,
) -> PyResult<RgbdFrame> {
    let (w, h) = (camera.width, camera.height);
    let rgb_array: numpy::PyReadonlyArray<'_, u8, Ix3> =
        arrays::exact("rgb", rgb, "a uint8 array of shape (H, W, 3)")?;
    if rgb_array.shape()[2] != 3 {
        return Err(bad_argument("rgb", "a uint8 array of shape (H, W, 3)", rgb));
    }
    check_size("rgb", rgb, rgb_array.shape(), camera, "a uint8 (H, W, 3) image")?;
    let depth_array: numpy::PyReadonlyArray<'_, u16, Ix2> =
        arrays::exact("depth", depth, "a uint16 array of shape (H, W), millimetres")?;
    check_size(
        "depth",
        depth,
        depth_array.shape(),
        camera,
        "a uint16 (H, W) image",
    )?;
    let ir_pixels: Vec<u16> =
        if let Ok(a) = arrays::exact::<u16, Ix2>("ir", ir, "a uint16 or uint8 array of shape (H, W)") {
            check_size("ir", ir, a.shape(), camera, "a (H, W) image")?;
            arrays::values(&a).to_vec()
        } else {
            let a: numpy::PyReadonlyArray<'_, u8, Ix2> =
                arrays::exact("ir", ir, "a uint16 or uint8 array of shape (H, W)")?;
            check_size("ir", ir, a.shape(), camera, "a (H, W) image")?;
            // As the PNG loader does: 8-bit infrared is scaled to the 16-bit range.
            arrays::values(&a).iter().map(|&v| u16::from(v) * 257).collect()
        };
    let rgb = RgbImage::from_raw(w, h, arrays::values(&rgb_array).to_vec()).expect("size checked above");
    let depth =
        DepthImage::from_raw(w, h, arrays::values(&depth_array).to_vec()).expect("size checked above");
    let ir = IrImage::from_raw(w, h, ir_pixels).expect("size checked above");
    Ok(RgbdFrame { rgb, depth, ir })
}

/// A planned sweep (the content of `marus plan`'s PLAN.json), camera frame, mm.
#[pyclass(module = "marus", frozen, get_all)]
pub struct Plan {
    /// float64[N, 3]: the visible line, ordered start -> end marker, every 1 mm.
    trajectory_camera_mm: Py<PyAny>,
    /// float64[N, 3]: outward unit surface normals there (the probe Z is their opposite).
    normals_camera: Py<PyAny>,
    /// float64[M, 3]: marker centres.
    markers_camera_mm: Py<PyAny>,
    /// float64[M, 2]: marker centres in the image, pixels.
    marker_pixels: Py<PyAny>,
    /// (start, end): indices into the markers of the two the line joins.
    end_markers: (usize, usize),
    /// float64[K, 3]: key points (interval borders).
    key_points_camera_mm: Py<PyAny>,
    /// int64[K]: their indices into the trajectory.
    key_point_indices: Py<PyAny>,
    /// float64[P, 4, 4]: `camera_from_probe` every `step_mm` along the path.
    poses: Py<PyAny>,
    /// bool[P]: whether each pose bridges a part of the line that was hidden.
    pose_in_gap: Py<PyAny>,
    /// Fraction of the line between the end markers that was seen.
    visible_fraction: f64,
    /// Path length, mm.
    length_mm: f64,
    /// Distance between poses, mm.
    step_mm: f64,
    /// list of float64[n, 2]: the visible 2D pieces of the line, pixels.
    line_pixels: Py<PyAny>,
}

#[pymethods]
impl Plan {
    fn __repr__(&self, py: Python<'_>) -> String {
        let count = |o: &Py<PyAny>| o.bind(py).len().unwrap_or(0);
        format!(
            "Plan({} trajectory points, {} markers, {} poses every {} mm, {:.1} mm long, {:.0}% visible)",
            count(&self.trajectory_camera_mm),
            count(&self.markers_camera_mm),
            count(&self.poses),
            self.step_mm,
            self.length_mm,
            self.visible_fraction * 100.0
        )
    }
}

/// Plans a sweep from one camera frame, as `marus plan` does: markers from `ir` + `depth`, the drawn
/// line between the two end markers from `rgb`, its 3D trajectory and normals from `depth`, then the
/// probe poses. `rgb`: uint8[H, W, 3]; `depth`: uint16[H, W] millimetres registered to colour (0 = no
/// reading); `ir`: uint16 or uint8 [H, W] registered to colour; `intrinsics`: a CAMERA.json dict or
/// path. `method`: `"blended"` (default, smooth orientations) or `"paper"` (Eq. 4 + Algorithm 2).
#[pyfunction]
#[pyo3(signature = (rgb, depth, ir, intrinsics, *, step_mm = 1.0, method = "blended"))]
pub fn plan(
    py: Python<'_>,
    rgb: &Bound<'_, PyAny>,
    depth: &Bound<'_, PyAny>,
    ir: &Bound<'_, PyAny>,
    intrinsics: &Bound<'_, PyAny>,
    step_mm: f64,
    method: &str,
) -> PyResult<Plan> {
    let camera = intrinsics_from(intrinsics)?;
    let mut planning = match method {
        "blended" => PlanningParams::default(),
        "paper" => PlanningParams::paper(),
        other => {
            return Err(config_err(format!(
                "method='{other}': expected 'blended' or 'paper'"
            )));
        }
    };
    if !(step_mm.is_finite() && step_mm > 0.0 && step_mm <= 100.0) {
        return Err(config_err(format!(
            "step_mm must be within (0, 100] mm, got {step_mm}"
        )));
    }
    planning.step_mm = step_mm;
    let frame = frame_from_arrays(rgb, depth, ir, &camera)?;
    let (path, plan) = py
        .detach(|| -> Result<_, String> {
            let path =
                extract_sweep_path(&frame, &camera, &VisionParams::default()).map_err(|e| e.to_string())?;
            let normals: Vec<Vector3<f64>> = path.normals_camera.iter().map(|n| n.into_inner()).collect();
            let plan = plan_sweep(&path.trajectory_camera_mm, &normals, &planning)
                .map_err(|e| format!("no sweep can be planned along the line found: {e}"))?;
            Ok((path, plan))
        })
        .map_err(|e| pipeline_err(&e))?;
    let point = |p: &nalgebra::Point3<f64>| [p.x, p.y, p.z];
    let poses: Vec<f64> = plan
        .poses
        .iter()
        .flat_map(|pose| {
            let m = pose.to_homogeneous();
            (0..4)
                .flat_map(move |r| (0..4).map(move |c| m[(r, c)]))
                .collect::<Vec<_>>()
        })
        .collect();
    let pieces = PyList::empty(py);
    for piece in &path.line.pieces {
        let flat: Vec<f64> = piece.iter().flatten().copied().collect();
        pieces.append(arrays::vec_to_numpy(py, flat, &[piece.len(), 2])?)?;
    }
    let marker_pixels: Vec<f64> = path.markers.markers.iter().flat_map(|m| m.pixel).collect();
    Ok(Plan {
        trajectory_camera_mm: arrays::points_to_numpy(py, path.trajectory_camera_mm.iter().map(point))
            .unbind(),
        normals_camera: arrays::points_to_numpy(py, path.normals_camera.iter().map(|n| [n.x, n.y, n.z]))
            .unbind(),
        markers_camera_mm: arrays::points_to_numpy(
            py,
            path.markers.markers.iter().map(|m| m.centre_camera_mm),
        )
        .unbind(),
        marker_pixels: arrays::vec_to_numpy(py, marker_pixels, &[path.markers.markers.len(), 2])?.unbind(),
        end_markers: (path.end_markers[0], path.end_markers[1]),
        key_points_camera_mm: arrays::points_to_numpy(py, plan.key_points_mm.iter().map(point)).unbind(),
        key_point_indices: arrays::vec_to_numpy(
            py,
            plan.key_point_indices.iter().map(|&i| i as i64).collect(),
            &[plan.key_point_indices.len()],
        )?
        .unbind(),
        poses: arrays::vec_to_numpy(py, poses, &[plan.poses.len(), 4, 4])?.unbind(),
        pose_in_gap: arrays::vec_to_numpy(py, plan.pose_in_gap.clone(), &[plan.pose_in_gap.len()])?.unbind(),
        visible_fraction: path.line.visible_fraction,
        length_mm: plan.length_mm,
        step_mm,
        line_pixels: pieces.into_any().unbind(),
    })
}

fn isometry_to_numpy<'py>(py: Python<'py>, t: &Isometry3<f64>) -> Bound<'py, PyAny> {
    arrays::matrix4_to_numpy(py, &t.to_homogeneous())
}

/// A re-registration (the content of `marus register`'s RESULT.json).
#[pyclass(name = "Registration", module = "marus", frozen, get_all)]
pub struct PyRegistration {
    /// float64[4, 4]: the object motion, in the frame of the marker positions.
    after_from_before: Py<PyAny>,
    /// Robust: RMS leave-one-out residual of the retained markers; paper: Eq. 6 on the last marker, mm.
    e_mc_mm: f64,
    /// The paper's Eq. 6 for comparison, mm (None when the first n-1 markers are collinear).
    e_mc_paper_mm: Option<f64>,
    /// Largest leave-one-out residual of the retained markers, mm.
    e_mc_max_mm: f64,
    /// float64[M]: per-marker errors, mm.
    marker_errors_mm: Py<PyAny>,
    /// Markers judged to have slipped and left out.
    excluded_markers: Vec<usize>,
    /// Whether the retained markers agree with one rigid motion under the noise model.
    consistent: bool,
    /// `"resume"` or `"abort"`.
    decision: String,
    /// RMS expected error over the path (or the markers), mm.
    expected_path_error_mm: f64,
    /// Largest expected error over the same points, mm.
    expected_path_error_max_mm: f64,
    /// Chi-square of the final fit.
    chi_square: f64,
    /// Its 99.9 % bound.
    chi_square_bound: f64,
    /// `"robust"` or `"paper"`.
    method: String,
}

#[pymethods]
impl PyRegistration {
    fn __repr__(&self) -> String {
        format!(
            "Registration({}, e_mc_mm={:.3}, excluded_markers={:?}, expected_path_error_mm={:.3})",
            self.decision, self.e_mc_mm, self.excluded_markers, self.expected_path_error_mm
        )
    }
}

/// Re-registers the object from marker positions before and after a motion (float[M, 3], same markers
/// in the same order, at least 4; camera frame, mm), as `marus register` does. `path`: the remaining
/// sweep path in the before frame (float[K, 3]), over which the expected error is reported.
/// `marker_sd_mm`: marker noise (across, along the viewing ray).
#[pyfunction]
#[pyo3(signature = (
    before, after, *, path = None, method = "robust", marker_sd_mm = (0.7, 1.5), frames_averaged = 1,
    resume_threshold_mm = 10.0
))]
pub fn register_markers(
    py: Python<'_>,
    before: &Bound<'_, PyAny>,
    after: &Bound<'_, PyAny>,
    path: Option<&Bound<'_, PyAny>>,
    method: &str,
    marker_sd_mm: (f64, f64),
    frames_averaged: usize,
    resume_threshold_mm: f64,
) -> PyResult<PyRegistration> {
    let before = arrays::points3("before", before)?;
    let after_points = arrays::points3("after", after)?;
    if before.len() != after_points.len() {
        return Err(PyValueError::new_err(format!(
            "after: {} markers for the {} of before; the same markers in the same order are needed",
            after_points.len(),
            before.len()
        )));
    }
    let path = path
        .filter(|p| !p.is_none())
        .map(|p| arrays::points3("path", p))
        .transpose()?;
    let method = match method {
        "robust" => RegistrationMethod::Robust,
        "paper" => RegistrationMethod::Paper,
        other => {
            return Err(config_err(format!(
                "method='{other}': expected 'robust' or 'paper'"
            )));
        }
    };
    let (across, along) = marker_sd_mm;
    if !(across.is_finite() && along.is_finite() && across > 0.0 && along > 0.0) {
        return Err(config_err(format!(
            "marker_sd_mm must be two positive numbers, got ({across}, {along})"
        )));
    }
    if frames_averaged == 0 {
        return Err(config_err("frames_averaged must be at least 1"));
    }
    let noise = MarkerNoise {
        across_sd_mm: across,
        along_sd_mm: along,
        frames_averaged,
    };
    let params = RegistrationParams {
        method,
        resume_threshold_mm,
        noise_before: noise,
        noise_after: noise,
        ..RegistrationParams::default()
    };
    let r = py
        .detach(|| engine_register(&before, &after_points, path.as_deref(), &params))
        .map_err(|e| pipeline_err(&e))?;
    Ok(PyRegistration {
        after_from_before: isometry_to_numpy(py, &r.after_from_before).unbind(),
        e_mc_mm: r.e_mc_mm,
        e_mc_paper_mm: r.e_mc_paper_mm,
        e_mc_max_mm: r.e_mc_max_mm,
        marker_errors_mm: arrays::vec_to_numpy(py, r.marker_errors_mm.clone(), &[r.marker_errors_mm.len()])?
            .unbind(),
        excluded_markers: r.excluded_markers.clone(),
        consistent: r.consistent,
        decision: match r.decision {
            Decision::Resume => "resume",
            Decision::Abort => "abort",
        }
        .to_string(),
        expected_path_error_mm: r.expected_path_error_mm,
        expected_path_error_max_mm: r.expected_path_error_max_mm,
        chi_square: r.chi_square,
        chi_square_bound: r.chi_square_bound,
        method: match r.method {
            RegistrationMethod::Robust => "robust",
            RegistrationMethod::Paper => "paper",
        }
        .to_string(),
    })
}

/// A hand-eye calibration (the content of `marus calibrate`'s CALIB.json).
#[pyclass(module = "marus", frozen, get_all)]
pub struct Calibration {
    /// float64[4, 4]: the camera frame in the robot base frame.
    base_from_camera: Py<PyAny>,
    /// float64[N]: `|base_from_camera @ camera_i - base_i|` for every pair, mm.
    residuals_mm: Py<PyAny>,
    /// Pairs rejected as outliers.
    excluded: Vec<usize>,
    /// RMS residual of the inliers, mm.
    rms_mm: f64,
    /// Estimated noise per axis of the inliers, mm.
    noise_sd_mm: f64,
    /// The inlier threshold applied, mm.
    threshold_mm: f64,
}

#[pymethods]
impl Calibration {
    fn __repr__(&self) -> String {
        format!(
            "Calibration(rms_mm={:.3}, excluded={:?}, threshold_mm={:.3})",
            self.rms_mm, self.excluded, self.threshold_mm
        )
    }
}

/// Fits `base_from_camera` to paired points (float[N, 3] each, mm, N >= 4: the same physical points
/// in the camera frame and in the robot base frame) by least squares with outlier rejection, as
/// `marus calibrate --pairs` does.
#[pyfunction]
pub fn calibrate_points(
    py: Python<'_>,
    camera_pts: &Bound<'_, PyAny>,
    base_pts: &Bound<'_, PyAny>,
) -> PyResult<Calibration> {
    let camera = arrays::points3("camera_pts", camera_pts)?;
    let base = arrays::points3("base_pts", base_pts)?;
    if camera.len() != base.len() {
        return Err(PyValueError::new_err(format!(
            "base_pts: {} points for the {} of camera_pts; the points must be paired one to one",
            base.len(),
            camera.len()
        )));
    }
    let c = py
        .detach(|| calibrate_hand_eye(&camera, &base, &RobustParams::default()))
        .map_err(|e| pipeline_err(&e))?;
    Ok(Calibration {
        base_from_camera: isometry_to_numpy(py, &c.base_from_camera).unbind(),
        residuals_mm: arrays::vec_to_numpy(py, c.residuals_mm.clone(), &[c.residuals_mm.len()])?.unbind(),
        excluded: c.excluded.clone(),
        rms_mm: c.rms_mm,
        noise_sd_mm: c.noise_sd_mm,
        threshold_mm: c.threshold_mm,
    })
}

/// Renders one Azure Kinect frame of a random phantom with a drawn line and markers (the digital
/// twin's camera: depth noise, holes, flying pixels, IR falloff), for trying `plan` without a camera.
/// Returns `{"rgb": uint8[720, 1280, 3], "depth": uint16[720, 1280], "ir": uint16[720, 1280],
/// "intrinsics": dict, "truth": {"line_camera_mm": float64[N, 3], "line_normals_camera": float64[N, 3],
/// "markers_camera_mm": float64[M, 3], "end_markers": (i, j), "visible_fraction": float}}`. `occluded`
/// puts the probe and arm over part of the line. The same seed gives the same frame.
#[pyfunction]
#[pyo3(signature = (seed, *, occluded = false))]
pub fn synthetic_frame(py: Python<'_>, seed: u64, occluded: bool) -> PyResult<Bound<'_, PyDict>> {
    let camera = CameraIntrinsics::azure_kinect_720p();
    let ranges = SceneRanges {
        occluder_probability: if occluded { 1.0 } else { 0.0 },
        ..SceneRanges::default()
    };
    let (sweep, rendered) = py.detach(|| {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let sweep = random_sweep_scene(&mut rng, &ranges, &camera);
        let rendered = Renderer::new(camera.clone()).render(&sweep.scene, &SensorModel::azure_kinect(), seed);
        (sweep, rendered)
    });
    let (w, h) = (camera.width as usize, camera.height as usize);
    let frame = rendered.frame;
    let out = PyDict::new(py);
    out.set_item("rgb", arrays::vec_to_numpy(py, frame.rgb.into_raw(), &[h, w, 3])?)?;
    out.set_item(
        "depth",
        arrays::vec_to_numpy(py, frame.depth.into_raw(), &[h, w])?,
    )?;
    out.set_item("ir", arrays::vec_to_numpy(py, frame.ir.into_raw(), &[h, w])?)?;
    out.set_item("intrinsics", intrinsics_to_dict(py, &camera)?)?;
    let truth = PyDict::new(py);
    let t = &rendered.truth;
    truth.set_item(
        "line_camera_mm",
        arrays::points_to_numpy(py, t.line_camera_mm.iter().map(|p| [p.x, p.y, p.z])),
    )?;
    truth.set_item(
        "line_normals_camera",
        arrays::points_to_numpy(py, t.line_normals_camera.iter().map(|n| [n.x, n.y, n.z])),
    )?;
    truth.set_item(
        "markers_camera_mm",
        arrays::points_to_numpy(py, t.markers_camera_mm.iter().map(|p| [p.x, p.y, p.z])),
    )?;
    truth.set_item("end_markers", (sweep.end_markers[0], sweep.end_markers[1]))?;
    truth.set_item("visible_fraction", t.visible_fraction)?;
    out.set_item("truth", truth)?;
    Ok(out)
}
