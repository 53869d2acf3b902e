//! `marus.compound`, `marus.compound_plus` and the streaming `marus.Compounder`: numpy frames in, a
//! `Volume` out, through the engine's one `Compounder` (PLUS-exact, GPU or CPU).
//!
//! ```text
//!  frames uint8[N, H, W] + reference_from_image float[N, 4, 4] (+ valid, segments, corrections)
//!     | per frame, with the GIL released: GrayImage (one frame copied) -> Compounder::add_frame
//!     |   (the engine packs it into its frame pool: device memory on the GPU backend)
//!     v
//!  Compounder::snapshot -> engine Volume -> marus.Volume (the voxels move into numpy, no copy)
//! ```
//!
//! Python shapes of the PLUS-style options (keys are matched ignoring case and underscores, so PLUS's
//! attribute names work too):
//! - `fill_holes`: `False` (none), `True` (PLUS's default `STICK`, length 9, 1 stick: the same as
//!   `marus compound --fill-holes`), or a list of kernels tried in order, each a dict with `type`
//!   (`"STICK"`, `"NEAREST_NEIGHBOR"`, `"GAUSSIAN"`, `"GAUSSIAN_ACCUMULATION"`,
//!   `"DISTANCE_WEIGHT_INVERSE"`) and its PLUS parameters: `stick_length_limit` and
//!   `number_of_sticks_to_use` for STICK; `size` and `minimum_known_voxels_ratio` for the others, plus
//!   `stdev` for the two Gaussians. Missing parameters are errors, as in PLUS.
//! - `clip`: `None` (whole image), `((x0, y0), (width, height))` or `{"origin": (x0, y0), "size": (w, h)}`
//!   in pixels (PLUS `ClipRectangleOrigin`/`ClipRectangleSize`).
//! - `fan`: `None` or `{"angles_deg": (left, right), "origin_px": (x, y), "radius_start_px": 0,
//!   "radius_stop_px": 500}` (PLUS `FanAnglesDeg`, `FanOriginPixel`, `FanRadiusStartPixel`,
//!   `FanRadiusStopPixel`; `angles_deg` is required, the rest default as in PLUS).
//! - `extent`: `None` (PLUS's automatic box around the frames, with `spacing`), a `Volume` (its
//!   lattice: origin, spacing, direction, dims; `spacing` must then be omitted), or
//!   `{"origin": (x, y, z), "dims": (nx, ny, nz), "direction": 3x3 (optional)}` with `spacing`.

use std::sync::{Mutex, MutexGuard};

use marus_engine::backend::BackendInfo;
use marus_engine::compound::{
    Accumulation, BackendChoice, CompoundConfig, CompoundError, CompoundJob, CompoundResult, CompoundStats,
    Compounder as EngineCompounder, CompounderOptions, Compounding, DEFAULT_ACCUMULATION,
    DEFAULT_HOLE_FILLING, FanMask, FramePlacement, FrameSource, GeometrySpec, HoleFillingElement, Method,
    PixelMask, PlusFileReconstruction, ReconstructionOverrides, compound_job, reconstruction_from_file,
};
use marus_engine::io::{ReadLimits, frames_from_sequence, read_sequence};
use marus_engine::{GrayImage, TrackedFrame, VolumeGeometry};
use nalgebra::{Isometry3, Matrix3, Matrix4, Rotation3, Translation3, UnitQuaternion, Vector3};
use numpy::PyUntypedArrayMethods;
use numpy::ndarray::{Ix1, Ix2};
use pyo3::exceptions::PyValueError;
use pyo3::prelude::*;
use pyo3::types::{PyDict, PyList};

use crate::arrays::{self, bad_argument};
use crate::errors::{Error, config_err, py_err};
use crate::sweep::borrow_frames;
use crate::volume::PyVolume;

/// A dict key compared the PLUS way and the Python way at once: `FanAnglesDeg` == `fan_angles_deg`.
fn norm_key(key: &str) -> String {
    key.chars()
        .filter(|c| *c != '_' && *c != ' ')
        .flat_map(char::to_lowercase)
        .collect()
}

/// The entries of a dict, keyed by [`norm_key`]; unknown keys are errors naming them.
fn dict_entries<'py>(
    name: &str,
    obj: &Bound<'py, PyAny>,
    known: &[&[&str]],
) -> PyResult<Vec<(usize, Bound<'py, PyAny>)>> {
    let dict = obj
        .cast::<PyDict>()
        .map_err(|_| bad_argument(name, "a dict", obj))?;
    let mut out = Vec::new();
    for (key, value) in dict.iter() {
        let key: String = key
            .extract()
            .map_err(|_| PyValueError::new_err(format!("{name}: keys must be strings")))?;
        let k = norm_key(&key);
        let slot = known
            .iter()
            .position(|aliases| aliases.iter().any(|a| norm_key(a) == k))
            .ok_or_else(|| {
                let names: Vec<String> = known.iter().map(|a| format!("'{}'", a[0])).collect();
                config_err(format!(
                    "{name}: unknown key '{key}' (expected one of {})",
                    names.join(", ")
                ))
            })?;
        out.push((slot, value));
    }
    Ok(out)
}

/// Parses `pnn`, `linear`, `vnn`.
pub fn parse_method(name: &str) -> PyResult<Method> {
    Method::parse(name)
        .ok_or_else(|| config_err(format!("method='{name}': expected 'pnn', 'linear' or 'vnn'")))
}

/// Parses `mean`, `max`, `latest`.
pub fn parse_compounding(name: &str) -> PyResult<Compounding> {
    Compounding::parse(name).ok_or_else(|| {
        config_err(format!(
            "compounding='{name}': expected 'mean', 'max' or 'latest'"
        ))
    })
}

/// Parses `plus`, `order-free`; `None` keeps the engine's default.
pub fn parse_accumulation(name: Option<&str>) -> PyResult<Option<Accumulation>> {
    name.map(|n| {
        Accumulation::parse(n)
            .ok_or_else(|| config_err(format!("accumulation='{n}': expected 'plus' or 'order-free'")))
    })
    .transpose()
}

/// Parses `auto`, `gpu`, `cpu`.
pub fn parse_backend(name: &str) -> PyResult<BackendChoice> {
    BackendChoice::parse(name)
        .ok_or_else(|| config_err(format!("backend='{name}': expected 'auto', 'gpu' or 'cpu'")))
}

fn hole_filling_element(index: usize, obj: &Bound<'_, PyAny>) -> PyResult<HoleFillingElement> {
    const KEYS: &[&[&str]] = &[
        &["type"],
        &["size"],
        &["stdev"],
        &["minimum_known_voxels_ratio", "min_known_ratio"],
        &["stick_length_limit", "length_limit"],
        &["number_of_sticks_to_use", "sticks_to_use"],
    ];
    let name = format!("fill_holes[{index}]");
    let mut values: [Option<Bound<'_, PyAny>>; 6] = Default::default();
    for (slot, value) in dict_entries(&name, obj, KEYS)? {
        values[slot] = Some(value);
    }
    let get = |slot: usize| -> PyResult<&Bound<'_, PyAny>> {
        values[slot]
            .as_ref()
            .ok_or_else(|| config_err(format!("{name}: {:?} is required for this type", KEYS[slot][0])))
    };
    let int = |slot: usize| -> PyResult<u32> {
        get(slot)?.extract::<u32>().map_err(|_| {
            config_err(format!(
                "{name}: {:?} must be a non-negative integer",
                KEYS[slot][0]
            ))
        })
    };
    let float = |slot: usize| -> PyResult<f32> {
        get(slot)?
            .extract::<f32>()
            .map_err(|_| config_err(format!("{name}: {:?} must be a number", KEYS[slot][0])))
    };
    let kind: String = get(0)?
        .extract()
        .map_err(|_| config_err(format!("{name}: \"type\" must be a string")))?;
    Ok(match kind.to_ascii_uppercase().as_str() {
        "STICK" => HoleFillingElement::Stick {
            length_limit: int(4)?,
            sticks_to_use: int(5)?,
        },
        "NEAREST_NEIGHBOR" => HoleFillingElement::NearestNeighbor {
            size: int(1)?,
            min_known_ratio: float(3)?,
        },
        "GAUSSIAN" => HoleFillingElement::Gaussian {
            size: int(1)?,
            stdev: float(2)?,
            min_known_ratio: float(3)?,
        },
        "GAUSSIAN_ACCUMULATION" => HoleFillingElement::GaussianAccumulation {
            size: int(1)?,
            stdev: float(2)?,
            min_known_ratio: float(3)?,
        },
        "DISTANCE_WEIGHT_INVERSE" => HoleFillingElement::DistanceWeightInverse {
            size: int(1)?,
            min_known_ratio: float(3)?,
        },
        other => {
            return Err(config_err(format!(
                "{name}: type {other:?} is not one of STICK, NEAREST_NEIGHBOR, GAUSSIAN, GAUSSIAN_ACCUMULATION, DISTANCE_WEIGHT_INVERSE"
            )));
        }
    })
}

/// `fill_holes`: a bool or a list of kernel dicts (see the module documentation).
pub fn parse_fill_holes(obj: &Bound<'_, PyAny>) -> PyResult<Vec<HoleFillingElement>> {
    if let Ok(on) = obj.extract::<bool>() {
        return Ok(if on {
            vec![DEFAULT_HOLE_FILLING]
        } else {
            Vec::new()
        });
    }
    let list = obj
        .cast::<PyList>()
        .map(|l| l.iter().collect::<Vec<_>>())
        .or_else(|_| obj.extract::<Vec<Bound<'_, PyAny>>>())
        .map_err(|_| bad_argument("fill_holes", "True, False or a list of hole-filling dicts", obj))?;
    list.iter()
        .enumerate()
        .map(|(i, e)| hole_filling_element(i, e))
        .collect()
}

fn int_pair(name: &str, obj: &Bound<'_, PyAny>) -> PyResult<[i32; 2]> {
    obj.extract::<[i32; 2]>()
        .map_err(|_| bad_argument(name, "2 integers (pixels)", obj))
}

/// `clip`: `((x0, y0), (w, h))` or `{"origin": ..., "size": ...}`.
pub fn parse_clip(obj: Option<&Bound<'_, PyAny>>) -> PyResult<Option<([i32; 2], [i32; 2])>> {
    let Some(obj) = obj.filter(|o| !o.is_none()) else {
        return Ok(None);
    };
    if obj.cast::<PyDict>().is_ok() {
        let mut origin = [0, 0];
        let mut size = None;
        for (slot, value) in dict_entries(
            "clip",
            obj,
            &[&["origin", "ClipRectangleOrigin"], &["size", "ClipRectangleSize"]],
        )? {
            match slot {
                0 => origin = int_pair("clip['origin']", &value)?,
                _ => size = Some(int_pair("clip['size']", &value)?),
            }
        }
        let size = size.ok_or_else(|| config_err("clip: \"size\" is required"))?;
        return Ok(Some((origin, size)));
    }
    let (origin, size): (Bound<'_, PyAny>, Bound<'_, PyAny>) = obj.extract().map_err(|_| {
        bad_argument(
            "clip",
            "((x0, y0), (width, height)) or {'origin': ..., 'size': ...}",
            obj,
        )
    })?;
    Ok(Some((
        int_pair("clip origin", &origin)?,
        int_pair("clip size", &size)?,
    )))
}

/// `fan`: `{"angles_deg": ..., "origin_px": ..., "radius_start_px": ..., "radius_stop_px": ...}`.
pub fn parse_fan(obj: Option<&Bound<'_, PyAny>>) -> PyResult<Option<FanMask>> {
    const KEYS: &[&[&str]] = &[
        &["angles_deg", "FanAnglesDeg"],
        &["origin_px", "FanOriginPixel"],
        &["radius_start_px", "FanRadiusStartPixel"],
        &["radius_stop_px", "FanRadiusStopPixel"],
    ];
    let Some(obj) = obj.filter(|o| !o.is_none()) else {
        return Ok(None);
    };
    let mut angles = None;
    let mut fan = FanMask {
        angles_deg: [0.0, 0.0],
        origin_px: [0.0, 0.0],
        radius_start_px: 0.0,
        radius_stop_px: 500.0,
    };
    for (slot, value) in dict_entries("fan", obj, KEYS)? {
        let number = |what: &str| {
            value
                .extract::<f64>()
                .map_err(|_| bad_argument(&format!("fan[{what:?}]"), "a number (pixels)", &value))
        };
        match slot {
            0 => angles = Some(arrays::pair("fan['angles_deg']", &value)?),
            1 => fan.origin_px = arrays::pair("fan['origin_px']", &value)?,
            2 => fan.radius_start_px = number("radius_start_px")?,
            _ => fan.radius_stop_px = number("radius_stop_px")?,
        }
    }
    fan.angles_deg = angles.ok_or_else(|| config_err("fan: \"angles_deg\" is required"))?;
    Ok(Some(fan))
}

/// The keyword arguments shared by `compound` and `Compounder` that decide the voxels.
pub struct ConfigArgs<'a, 'py> {
    pub method: &'a str,
    pub compounding: &'a str,
    pub fill_holes: &'a Bound<'py, PyAny>,
    pub clip: Option<&'a Bound<'py, PyAny>>,
    pub fan: Option<&'a Bound<'py, PyAny>>,
    pub pixel_rejection_threshold: Option<f64>,
    pub vnn_max_distance_mm: f64,
    pub accumulation: Option<&'a str>,
}

impl ConfigArgs<'_, '_> {
    fn config(&self) -> PyResult<CompoundConfig> {
        let config = CompoundConfig {
            method: parse_method(self.method)?,
            compounding: parse_compounding(self.compounding)?,
            mask: PixelMask {
                clip_rectangle: parse_clip(self.clip)?,
                fan: parse_fan(self.fan)?,
                pixel_rejection_threshold: self.pixel_rejection_threshold,
            },
            hole_filling: parse_fill_holes(self.fill_holes)?,
            vnn_max_distance_mm: self.vnn_max_distance_mm,
            accumulation: parse_accumulation(self.accumulation)?.unwrap_or(DEFAULT_ACCUMULATION),
            ..CompoundConfig::default()
        };
        config.validate().map_err(py_err)?;
        Ok(config)
    }
}

/// Where the volume goes.
enum Extent {
    /// PLUS's automatic box with this spacing.
    Auto([f64; 3]),
    /// A fixed lattice.
    Fixed(VolumeGeometry),
}

fn parse_extent(extent: Option<&Bound<'_, PyAny>>, spacing: Option<&Bound<'_, PyAny>>) -> PyResult<Extent> {
    let spacing = spacing.filter(|s| !s.is_none());
    let extent = extent.filter(|e| !e.is_none());
    if let Some(e) = extent
        && let Ok(volume) = e.cast::<PyVolume>()
    {
        if spacing.is_some() {
            return Err(config_err(
                "give either spacing or a Volume as extent (whose spacing is used), not both",
            ));
        }
        return Ok(Extent::Fixed(volume.get().geometry().clone()));
    }
    let spacing = spacing.ok_or_else(|| {
        config_err("spacing is required (mm, a number or 3 numbers) unless extent is a Volume")
    })?;
    let spacing = arrays::triple("spacing", spacing)?;
    let Some(e) = extent else {
        if spacing.iter().any(|s| !(s.is_finite() && *s > 0.0)) {
            return Err(config_err(format!(
                "spacing must be finite and positive, got {spacing:?} mm"
            )));
        }
        return Ok(Extent::Auto(spacing));
    };
    let mut origin = None;
    let mut dims = None;
    let mut direction = Matrix3::identity();
    for (slot, value) in dict_entries("extent", e, &[&["origin"], &["dims"], &["direction"]])? {
        match slot {
            0 => origin = Some(arrays::triple("extent['origin']", &value)?),
            1 => {
                dims = Some(value.extract::<[u32; 3]>().map_err(|_| {
                    bad_argument("extent['dims']", "3 positive integers (nx, ny, nz)", &value)
                })?);
            }
            _ => direction = arrays::matrix3("extent['direction']", &value)?,
        }
    }
    let origin = origin.ok_or_else(|| config_err("extent: \"origin\" is required"))?;
    let dims = dims.ok_or_else(|| config_err("extent: \"dims\" is required"))?;
    let geometry =
        VolumeGeometry::with_direction(Vector3::from(origin), Vector3::from(spacing), dims, direction)
            .map_err(py_err)?;
    Ok(Extent::Fixed(geometry))
}

/// A rigid 4x4 (`reference_from_segment`) as an isometry; anything else is a `ValueError`.
fn rigid(name: &str, m: &Matrix4<f64>) -> PyResult<Isometry3<f64>> {
    let r: Matrix3<f64> = m.fixed_view::<3, 3>(0, 0).into_owned();
    let last_row_ok = (m.fixed_view::<1, 4>(3, 0) - nalgebra::RowVector4::new(0.0, 0.0, 0.0, 1.0))
        .abs()
        .max()
        < 1e-9;
    let orthonormal = (r.transpose() * r - Matrix3::identity()).abs().max() < 1e-6;
    if !(last_row_ok && orthonormal && r.determinant() > 0.0) {
        return Err(PyValueError::new_err(format!(
            "{name}: expected a rigid 4x4 transform (rotation + translation, last row 0 0 0 1), got {m}"
        )));
    }
    let rotation = UnitQuaternion::from_rotation_matrix(&Rotation3::from_matrix_unchecked(r));
    Ok(Isometry3::from_parts(
        Translation3::new(m[(0, 3)], m[(1, 3)], m[(2, 3)]),
        rotation,
    ))
}

fn parse_corrections(obj: Option<&Bound<'_, PyAny>>) -> PyResult<Vec<(u32, Isometry3<f64>)>> {
    let Some(obj) = obj.filter(|o| !o.is_none()) else {
        return Ok(Vec::new());
    };
    let dict = obj
        .cast::<PyDict>()
        .map_err(|_| bad_argument("corrections", "a dict {segment: 4x4 reference_from_segment}", obj))?;
    let mut out = Vec::new();
    for (key, value) in dict.iter() {
        let segment: u32 = key
            .extract()
            .map_err(|_| bad_argument("corrections", "segment ids (non-negative int keys)", &key))?;
        let name = format!("corrections[{segment}]");
        out.push((segment, rigid(&name, &arrays::matrix4(&name, &value)?)?));
    }
    Ok(out)
}

/// The stats dict of a live compounder.
fn compounder_stats<'py>(py: Python<'py>, compounder: &EngineCompounder) -> PyResult<Bound<'py, PyDict>> {
    stats_dict(
        py,
        compounder.stats(),
        compounder.config(),
        compounder.backend_info(),
        0,
    )
}

/// The stats dict of a finished job.
fn stats_of<'py>(
    py: Python<'py>,
    result: &CompoundResult,
    config: &CompoundConfig,
) -> PyResult<Bound<'py, PyDict>> {
    stats_dict(
        py,
        &result.stats,
        config,
        &result.backend,
        result.frames_skipped_by_interval,
    )
}

fn stats_dict<'py>(
    py: Python<'py>,
    stats: &CompoundStats,
    config: &CompoundConfig,
    backend: &BackendInfo,
    skipped_by_interval: u64,
) -> PyResult<Bound<'py, PyDict>> {
    let d = PyDict::new(py);
    d.set_item("backend", backend.to_string())?;
    d.set_item("frames_accepted", stats.frames_accepted)?;
    d.set_item("frames_skipped", stats.frames_skipped)?;
    d.set_item("frames_outside", stats.frames_outside)?;
    d.set_item("frames_skipped_by_interval", skipped_by_interval)?;
    d.set_item("replays", stats.replays)?;
    d.set_item("method", config.method.name())?;
    d.set_item("compounding", config.compounding.name())?;
    d.set_item("accumulation", config.accumulation.name())?;
    d.set_item("frames_resummed", stats.frames_resummed)?;
    d.set_item("gathered_splats", stats.gathered_splats)?;
    d.set_item(
        "hole_filling",
        if config.hole_filling.is_empty() {
            "off".to_string()
        } else {
            format!("{:?}", config.hole_filling)
        },
    )?;
    Ok(d)
}

/// Compounds tracked frames into a volume, PLUS-exact (the same engine and the same result as
/// `marus compound`). `frames`: uint8[N, H, W] (MF orientation); `reference_from_image`: float[N, 4, 4]
/// mapping pixel `(column, row, 0, 1)` to reference mm; `spacing` mm (a number or 3); `method`
/// `"pnn"` | `"linear"` | `"vnn"`; `compounding` `"mean"` | `"max"` | `"latest"`; `fill_holes`, `clip`,
/// `fan`, `extent` as described in the module documentation; `segments` (int[N]) with `corrections`
/// `{segment: 4x4 rigid reference_from_segment}`; `valid` (bool[N], invalid frames are skipped);
/// `pixel_rejection_threshold` (pixels darker are not used); `vnn_max_distance_mm` (vnn only);
/// `accumulation` `"plus"` (PLUS's running mean) | `"order-free"` (the true weighted mean; the default
/// without a PLUS config); `backend` `"auto"` | `"gpu"` | `"cpu"`. The GIL is released while
/// compounding.
#[pyfunction]
#[pyo3(signature = (
    frames, reference_from_image, *, spacing = None, method = "pnn", compounding = "mean",
    fill_holes = None, clip = None, fan = None, extent = None, segments = None, corrections = None,
    valid = None, pixel_rejection_threshold = None, vnn_max_distance_mm = 2.0, accumulation = None,
    backend = "auto"
))]
pub fn compound(
    py: Python<'_>,
    frames: &Bound<'_, PyAny>,
    reference_from_image: &Bound<'_, PyAny>,
    spacing: Option<&Bound<'_, PyAny>>,
    method: &str,
    compounding: &str,
    fill_holes: Option<&Bound<'_, PyAny>>,
    clip: Option<&Bound<'_, PyAny>>,
    fan: Option<&Bound<'_, PyAny>>,
    extent: Option<&Bound<'_, PyAny>>,
    segments: Option<&Bound<'_, PyAny>>,
    corrections: Option<&Bound<'_, PyAny>>,
    valid: Option<&Bound<'_, PyAny>>,
    pixel_rejection_threshold: Option<f64>,
    vnn_max_distance_mm: f64,
    accumulation: Option<&str>,
    backend: &str,
) -> PyResult<PyVolume> {
    let no_fill = pyo3::types::PyBool::new(py, false).to_owned().into_any();
    let config = ConfigArgs {
        method,
        compounding,
        fill_holes: fill_holes.unwrap_or(&no_fill),
        clip,
        fan,
        pixel_rejection_threshold,
        vnn_max_distance_mm,
        accumulation,
    }
    .config()?;
    let backend = parse_backend(backend)?;
    let pixels = borrow_frames("frames", frames)?;
    let [n, h, w] = [pixels.shape()[0], pixels.shape()[1], pixels.shape()[2]];
    let poses = arrays::matrices4("reference_from_image", reference_from_image, Some(n))?;
    let segments: Vec<u32> = match segments.filter(|s| !s.is_none()) {
        None => vec![0; n],
        Some(s) => per_frame_u32("segments", s, n)?,
    };
    let valid: Vec<bool> = match valid.filter(|v| !v.is_none()) {
        None => vec![true; n],
        Some(v) => per_frame_bool("valid", v, n)?,
    };
    let corrections = parse_corrections(corrections)?;
    let extent = parse_extent(extent, spacing)?;
    let pixel_slice = arrays::values(&pixels);
    let (Ok(width), Ok(height)) = (u32::try_from(w), u32::try_from(h)) else {
        return Err(bad_argument(
            "frames",
            "a uint8 array of shape (N, H, W) whose H and W fit 32 bits",
            frames,
        ));
    };

    let geometry = match extent {
        Extent::Fixed(g) => GeometrySpec::Explicit(g),
        Extent::Auto(spacing_mm) => GeometrySpec::Auto {
            spacing_mm,
            recompute_spacing_z: false,
        },
    };
    let options = CompounderOptions {
        backend,
        ..CompounderOptions::default()
    };
    let source = NumpyFrames {
        pixels: pixel_slice,
        width,
        height,
        poses: &poses,
        valid: &valid,
        segments: &segments,
    };
    let job = CompoundJob {
        config: &config,
        geometry: &geometry,
        options: &options,
        corrections: &corrections,
        accumulation: false,
    };
    let result = py
        .detach(|| compound_job(&source, &job, |_, _| {}))
        .map_err(py_err)?;
    drop(pixels);
    let metadata = stats_of(py, &result, &config)?;
    PyVolume::from_engine(py, result.volume, metadata)
}

/// The frames of one uint8[N, H, W] array with their poses, built one at a time as the job asks for
/// them (the array is borrowed, not copied as a whole).
struct NumpyFrames<'a> {
    pixels: &'a [u8],
    width: u32,
    height: u32,
    poses: &'a [Matrix4<f64>],
    valid: &'a [bool],
    segments: &'a [u32],
}

impl FrameSource for NumpyFrames<'_> {
    fn len(&self) -> usize {
        self.poses.len()
    }

    fn placement(&self, index: usize) -> FramePlacement {
        FramePlacement {
            width: self.width,
            height: self.height,
            reference_from_image: self.poses[index],
            valid: self.valid[index],
        }
    }

    fn frame(&self, index: usize) -> Result<TrackedFrame, CompoundError> {
        let frame_len = self.width as usize * self.height as usize;
        let pixels = &self.pixels[index * frame_len..(index + 1) * frame_len];
        let image = GrayImage::new(self.width, self.height, pixels)
            .map_err(|source| CompoundError::BadFrame { index, source })?;
        Ok(TrackedFrame {
            image,
            reference_from_image: self.poses[index],
            timestamp_s: 0.0,
            valid: self.valid[index],
            segment: self.segments[index],
        })
    }
}

fn per_frame_u32(name: &str, obj: &Bound<'_, PyAny>, n: usize) -> PyResult<Vec<u32>> {
    let expected = format!("non-negative integers, shape ({n},)");
    let values: Vec<i64> = obj
        .py()
        .import("numpy")?
        .call_method1("asarray", (obj,))
        .and_then(|a| {
            let kind: String = a.getattr("dtype")?.getattr("kind")?.extract()?;
            if !matches!(kind.as_str(), "i" | "u") {
                return Err(PyValueError::new_err("not integers"));
            }
            let shape: Vec<usize> = a.getattr("shape")?.extract()?;
            if shape != [n] {
                return Err(PyValueError::new_err("wrong shape"));
            }
            a.call_method1("astype", ("int64",))?
                .call_method0("tolist")?
                .extract()
        })
        .map_err(|_| bad_argument(name, &expected, obj))?;
    values
        .into_iter()
        .map(|v| {
            u32::try_from(v).map_err(|_| {
                PyValueError::new_err(format!("{name}: segment id {v} is not within 0..{}", u32::MAX))
            })
        })
        .collect()
}

fn per_frame_bool(name: &str, obj: &Bound<'_, PyAny>, n: usize) -> PyResult<Vec<bool>> {
    let expected = format!("a bool array of shape ({n},)");
    let array: numpy::PyReadonlyArray<'_, bool, Ix1> = arrays::exact(name, obj, &expected)?;
    if array.len() != n {
        return Err(bad_argument(name, &expected, obj));
    }
    Ok(arrays::values(&array).to_vec())
}

/// Compounds a PLUS sequence with a PLUS XML config, with the semantics of `marus compound --input
/// SEQUENCE --config CONFIG`: the config's `CoordinateDefinitions` complete each frame's transform
/// chain to `image_to_reference`, its `VolumeReconstruction` element sets every parameter
/// (`OutputSpacing`, clip, fan, interpolation, compounding, hole filling, `SkipInterval`, ...), the
/// extent is PLUS's automatic one, and each keyword overrides its PLUS counterpart as the CLI's flags
/// do (`fill_holes=True` adds PLUS's default STICK kernel when the config lists none; `spacing` is
/// isotropic mm). The GIL is released while reading and compounding.
#[pyfunction]
#[pyo3(signature = (
    sequence_path, config_path, *, image_to_reference = "ImageToReference", method = None,
    compounding = None, fill_holes = false, spacing = None, accumulation = None, backend = "auto"
))]
pub fn compound_plus(
    py: Python<'_>,
    sequence_path: std::path::PathBuf,
    config_path: std::path::PathBuf,
    image_to_reference: &str,
    method: Option<&str>,
    compounding: Option<&str>,
    fill_holes: bool,
    spacing: Option<f64>,
    accumulation: Option<&str>,
    backend: &str,
) -> PyResult<PyVolume> {
    let overrides = ReconstructionOverrides {
        method: method.map(parse_method).transpose()?,
        compounding: compounding.map(parse_compounding).transpose()?,
        fill_holes,
        spacing_mm: spacing,
        accumulation: parse_accumulation(accumulation)?,
    };
    let backend = parse_backend(backend)?;
    let (result, config) = py
        .detach(move || -> Result<_, Error> {
            let PlusFileReconstruction { plus, config, spec } =
                reconstruction_from_file(Some(&config_path), &overrides)?;
            let sequence = read_sequence(&sequence_path, &ReadLimits::default())?;
            let frames = frames_from_sequence(&sequence, plus.as_ref(), image_to_reference)?;
            drop(sequence);
            let options = CompounderOptions {
                backend,
                ..CompounderOptions::default()
            };
            let job = CompoundJob::new(&config, &spec, &options);
            let result = compound_job(&frames[..], &job, |_, _| {})?;
            Ok((result, config))
        })
        .map_err(PyErr::from)?;
    let metadata = stats_of(py, &result, &config)?;
    PyVolume::from_engine(py, result.volume, metadata)
}

/// A volume compounded frame by frame, for live use: `add_frame` as frames arrive, `snapshot` for
/// the current (hole-filled if configured) volume, `set_segment_correction` after a re-registration
/// (the next snapshot re-compounds the kept frames with the corrected poses, without uploading them
/// again).
///
/// `Compounder(*, extent, spacing=None, method="pnn", compounding="mean", fill_holes=False, clip=None,
/// fan=None, pixel_rejection_threshold=None, vnn_max_distance_mm=2.0, backend="auto")`: `extent` is a
/// `Volume` (its lattice) or `{"origin", "dims", "direction"}` with `spacing` (a live volume needs a
/// fixed box). The other keywords are those of `compound`. Calls release the GIL; the compounder may
/// be shared between threads (calls are serialised).
#[pyclass(name = "Compounder", module = "marus", frozen)]
pub struct PyCompounder {
    inner: Mutex<EngineCompounder>,
}

impl PyCompounder {
    fn lock(&self) -> Result<MutexGuard<'_, EngineCompounder>, Error> {
        self.inner.lock().map_err(|_| {
            Error::Config("the compounder is unusable: an earlier call failed inside the engine".into())
        })
    }
}

#[pymethods]
impl PyCompounder {
    #[new]
    #[pyo3(signature = (
        *, extent, spacing = None, method = "pnn", compounding = "mean", fill_holes = None, clip = None,
        fan = None, pixel_rejection_threshold = None, vnn_max_distance_mm = 2.0, accumulation = None,
        backend = "auto"
    ))]
    fn new(
        py: Python<'_>,
        extent: &Bound<'_, PyAny>,
        spacing: Option<&Bound<'_, PyAny>>,
        method: &str,
        compounding: &str,
        fill_holes: Option<&Bound<'_, PyAny>>,
        clip: Option<&Bound<'_, PyAny>>,
        fan: Option<&Bound<'_, PyAny>>,
        pixel_rejection_threshold: Option<f64>,
        vnn_max_distance_mm: f64,
        accumulation: Option<&str>,
        backend: &str,
    ) -> PyResult<Self> {
        let no_fill = pyo3::types::PyBool::new(py, false).to_owned().into_any();
        let config = ConfigArgs {
            method,
            compounding,
            fill_holes: fill_holes.unwrap_or(&no_fill),
            clip,
            fan,
            pixel_rejection_threshold,
            vnn_max_distance_mm,
            accumulation,
        }
        .config()?;
        let backend = parse_backend(backend)?;
        let Extent::Fixed(geometry) = parse_extent(Some(extent), spacing)? else {
            return Err(config_err(
                "Compounder needs a fixed extent (a Volume or a dict with origin and dims)",
            ));
        };
        let options = CompounderOptions {
            backend,
            ..CompounderOptions::default()
        };
        let compounder = py
            .detach(|| EngineCompounder::new(geometry, config, options))
            .map_err(py_err)?;
        Ok(Self {
            inner: Mutex::new(compounder),
        })
    }

    /// Keeps one frame (uint8[H, W], MF orientation) with its pose (float[4, 4], pixel -> reference mm);
    /// returns False when it is skipped (not valid, or a pose that is not finite/affine/invertible).
    /// The image is copied once into the engine's frame pool; compounding runs in batches of 64
    /// frames and at `snapshot`.
    #[pyo3(signature = (image, reference_from_image, *, segment = 0, timestamp = 0.0, valid = true))]
    fn add_frame(
        &self,
        py: Python<'_>,
        image: &Bound<'_, PyAny>,
        reference_from_image: &Bound<'_, PyAny>,
        segment: u32,
        timestamp: f64,
        valid: bool,
    ) -> PyResult<bool> {
        let pixels: numpy::PyReadonlyArray<'_, u8, Ix2> =
            arrays::exact("image", image, "a uint8 array of shape (H, W)")?;
        let [h, w] = [pixels.shape()[0], pixels.shape()[1]];
        let (Ok(width), Ok(height)) = (u32::try_from(w), u32::try_from(h)) else {
            return Err(bad_argument(
                "image",
                "a uint8 array of shape (H, W) that fits 32 bits",
                image,
            ));
        };
        let pose = arrays::matrix4("reference_from_image", reference_from_image)?;
        let slice = arrays::values(&pixels);
        let outcome = py
            .detach(|| -> Result<_, Error> {
                let image =
                    GrayImage::new(width, height, slice).map_err(|e| Error::Config(format!("image: {e}")))?;
                let frame = TrackedFrame {
                    image,
                    reference_from_image: pose,
                    timestamp_s: timestamp,
                    valid,
                    segment,
                };
                Ok(self.lock()?.add_frame(&frame)?)
            })
            .map_err(PyErr::from)?;
        Ok(matches!(outcome, marus_engine::FrameOutcome::Accepted))
    }

    /// Sets the rigid correction (float[4, 4], rotation + translation) of every frame of `segment`:
    /// `p_reference = reference_from_segment @ p_segment`. Frames already compounded are re-compounded
    /// at the next `snapshot`.
    fn set_segment_correction(
        &self,
        py: Python<'_>,
        segment: u32,
        reference_from_segment: &Bound<'_, PyAny>,
    ) -> PyResult<()> {
        let correction = rigid(
            "reference_from_segment",
            &arrays::matrix4("reference_from_segment", reference_from_segment)?,
        )?;
        py.detach(|| -> Result<(), Error> {
            self.lock()?.set_segment_correction(segment, correction);
            Ok(())
        })
        .map_err(PyErr::from)
    }

    /// Every kept frame compounded (hole-filled if configured), as a `Volume`. The GIL is released
    /// while the engine works.
    fn snapshot(&self, py: Python<'_>) -> PyResult<PyVolume> {
        let volume = py
            .detach(|| -> Result<_, Error> { Ok(self.lock()?.snapshot()?) })
            .map_err(PyErr::from)?;
        let guard = self.lock().map_err(PyErr::from)?;
        let metadata = compounder_stats(py, &guard)?;
        drop(guard);
        PyVolume::from_engine(py, volume, metadata)
    }

    /// Compounds the frames added since the last flush (`snapshot` does this itself).
    fn flush(&self, py: Python<'_>) -> PyResult<()> {
        py.detach(|| -> Result<(), Error> { Ok(self.lock()?.flush()?) })
            .map_err(PyErr::from)
    }

    /// The backend and adapter, e.g. `"gpu: llvmpipe (LLVM 15.0.6, 256 bits) (Vulkan, Cpu)"` or
    /// `"cpu: rayon (2 threads)"`.
    #[getter]
    fn backend(&self) -> PyResult<String> {
        Ok(self.lock().map_err(PyErr::from)?.backend_info().to_string())
    }

    /// Counters: frames accepted/skipped/outside, replays, method, compounding, hole filling, backend.
    #[getter]
    fn stats<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyDict>> {
        let guard = self.lock().map_err(PyErr::from)?;
        compounder_stats(py, &guard)
    }

    /// Voxels along x, y, z.
    #[getter]
    fn dims(&self) -> PyResult<(u32, u32, u32)> {
        let [x, y, z] = self.lock().map_err(PyErr::from)?.geometry().dims;
        Ok((x, y, z))
    }
}
