//! `marus.Sweep` and `marus.read_sequence`: a tracked ultrasound recording as numpy arrays.
//!
//! ```text
//!  SpinePhantomFreehand.igs.mha --read_sequence(config=PLUS.xml)--> Sweep
//!     frames               uint8[N, H, W]     MF orientation (x lateral, y depth downwards)
//!     reference_from_image float64[N, 4, 4]   pixel (column, row, 0, 1) -> reference mm (PLUS ImageToReference)
//!     timestamps float64[N] (s, NaN if absent), valid bool[N], segments uint32[N], image_ok bool[N]
//!     transforms {"ProbeToTracker": float64[N, 4, 4], ...}, transform_status {"ProbeToTracker": [str|None]}
//!     fields {"FrameNumber": [str|None], ...}, header {"Key": "value"}
//! ```
//! `Sweep.write` writes what the arrays hold at that moment, the way IGSIO writes sequences.
//!
//! Copies: reading copies each frame once into the one `frames` array; writing copies each frame once
//! into the engine's `GrayImage`.

use std::path::PathBuf;

use marus_engine::GrayImage;
use marus_engine::io::{
    IoError, NamedTransform, ReadLimits, Sequence, SequenceFrame, ToolStatus, TransformError, TransformName,
    frames_from_sequence, read_plus_config, read_sequence as engine_read_sequence, write_sequence,
};
use nalgebra::Matrix4;
use numpy::ndarray::{Ix1, Ix3};
use numpy::{PyReadonlyArray, PyUntypedArrayMethods};
use pyo3::exceptions::PyValueError;
use pyo3::prelude::*;
use pyo3::types::{PyDict, PyList};

use crate::arrays::{self, bad_argument};
use crate::errors::py_err;

/// One transform of every frame: its PLUS name, the matrices and the status strings.
type PerFrameTransform = (TransformName, Vec<Matrix4<f64>>, Vec<Option<String>>);

/// The PLUS name of the pose field a sweep built from arrays writes.
const IMAGE_TO_REFERENCE: &str = "ImageToReference";
/// The per-frame field holding the sweep segment.
const SEGMENT_FIELD: &str = "SegmentId";

/// A tracked ultrasound sweep: frames, poses, times, validity, segments, and every other per-frame
/// field of the file.
///
/// `Sweep(frames, reference_from_image, *, timestamps=None, valid=None, segments=None)` builds one
/// from arrays (for `write` or `compound`); `read_sequence` reads one.
#[pyclass(module = "marus", frozen)]
pub struct Sweep {
    frames: Py<PyAny>,
    reference_from_image: Py<PyAny>,
    timestamps: Py<PyAny>,
    valid: Py<PyAny>,
    segments: Py<PyAny>,
    image_ok: Py<PyAny>,
    transforms: Py<PyDict>,
    transform_status: Py<PyDict>,
    fields: Py<PyDict>,
    header: Py<PyDict>,
    warnings: Py<PyList>,
}

/// Borrows `uint8[N, H, W]` frames.
pub fn borrow_frames<'py>(name: &str, obj: &Bound<'py, PyAny>) -> PyResult<PyReadonlyArray<'py, u8, Ix3>> {
    let frames: PyReadonlyArray<'py, u8, Ix3> = arrays::exact(name, obj, "a uint8 array of shape (N, H, W)")?;
    let shape = frames.shape();
    if shape.contains(&0) {
        return Err(bad_argument(
            name,
            "a uint8 array of shape (N, H, W) with N, H, W >= 1",
            obj,
        ));
    }
    if u32::try_from(shape[1]).is_err() || u32::try_from(shape[2]).is_err() {
        return Err(PyValueError::new_err(format!(
            "{name}: frames of {}x{} pixels are too large",
            shape[2], shape[1]
        )));
    }
    Ok(frames)
}

/// A per-frame vector argument (`bool[N]`, `uint32[N]`, `float64[N]`), or its default.
fn per_frame<'py>(
    py: Python<'py>,
    name: &str,
    obj: Option<&Bound<'py, PyAny>>,
    n: usize,
    dtype: &str,
    default: impl FnOnce(Python<'py>) -> PyResult<Bound<'py, PyAny>>,
) -> PyResult<Bound<'py, PyAny>> {
    let Some(obj) = obj else { return default(py) };
    let np = py.import("numpy")?;
    let expected = format!("an array of shape ({n},) convertible to {dtype}");
    let array = np
        .call_method1("asarray", (obj,))
        .map_err(|_| bad_argument(name, &expected, obj))?;
    let shape: Vec<usize> = array.getattr("shape")?.extract()?;
    if shape != [n] {
        return Err(bad_argument(name, &expected, obj));
    }
    let kind: String = array.getattr("dtype")?.getattr("kind")?.extract()?;
    let kind_ok = match dtype {
        "bool" => kind == "b",
        "uint32" => kind == "u" || kind == "i",
        _ => matches!(kind.as_str(), "f" | "i" | "u"),
    };
    if !kind_ok {
        return Err(bad_argument(name, &expected, obj));
    }
    if dtype == "uint32" {
        let min: i64 = np.call_method1("min", (&array,))?.extract().unwrap_or(0);
        let max: u64 = np.call_method1("max", (&array,))?.extract().unwrap_or(0);
        if min < 0 || max > u64::from(u32::MAX) {
            return Err(PyValueError::new_err(format!(
                "{name}: segment ids must be within 0..{}",
                u32::MAX
            )));
        }
    }
    let kwargs = PyDict::new(py);
    kwargs.set_item("dtype", dtype)?;
    np.call_method("ascontiguousarray", (array,), Some(&kwargs))
}

fn full<'py>(py: Python<'py>, n: usize, value: f64, dtype: &str) -> PyResult<Bound<'py, PyAny>> {
    let kwargs = PyDict::new(py);
    kwargs.set_item("dtype", dtype)?;
    py.import("numpy")?.call_method("full", (n, value), Some(&kwargs))
}

impl Sweep {
    fn build(
        py: Python<'_>,
        frames: &Bound<'_, PyAny>,
        reference_from_image: &Bound<'_, PyAny>,
        timestamps: Option<&Bound<'_, PyAny>>,
        valid: Option<&Bound<'_, PyAny>>,
        segments: Option<&Bound<'_, PyAny>>,
    ) -> PyResult<Self> {
        let n = borrow_frames("frames", frames)?.shape()[0];
        let poses = arrays::float64(
            "reference_from_image",
            reference_from_image,
            3,
            &format!("a float array of shape ({n}, 4, 4)"),
        )?;
        if poses.shape() != [n, 4, 4] {
            return Err(bad_argument(
                "reference_from_image",
                &format!("a float array of shape ({n}, 4, 4)"),
                reference_from_image,
            ));
        }
        let frames = borrow_frames("frames", frames)?.as_any().clone();
        Ok(Self {
            frames: frames.unbind(),
            reference_from_image: poses.as_any().clone().unbind(),
            timestamps: per_frame(py, "timestamps", timestamps, n, "float64", |py| {
                py.import("numpy")?
                    .call_method1("arange", (n,))
                    .and_then(|a| a.call_method1("astype", ("float64",)))
            })?
            .unbind(),
            valid: per_frame(py, "valid", valid, n, "bool", |py| full(py, n, 1.0, "bool"))?.unbind(),
            segments: per_frame(py, "segments", segments, n, "uint32", |py| {
                full(py, n, 0.0, "uint32")
            })?
            .unbind(),
            image_ok: full(py, n, 1.0, "bool")?.unbind(),
            transforms: PyDict::new(py).unbind(),
            transform_status: PyDict::new(py).unbind(),
            fields: PyDict::new(py).unbind(),
            header: PyDict::new(py).unbind(),
            warnings: PyList::empty(py).unbind(),
        })
    }

    fn from_sequence(
        py: Python<'_>,
        seq: &Sequence,
        frames: &[marus_engine::TrackedFrame],
    ) -> PyResult<Self> {
        let n = seq.frames.len();
        let [w, h] = seq.image_size.map(|v| v as usize);
        let mut pixels = vec![0u8; n * w * h];
        for (i, f) in seq.frames.iter().enumerate() {
            if let Some(image) = &f.image {
                pixels[i * w * h..(i + 1) * w * h].copy_from_slice(image.pixels());
            }
        }
        let mut poses = Vec::with_capacity(n * 16);
        for f in frames {
            poses.extend((0..4).flat_map(|r| (0..4).map(move |c| f.reference_from_image[(r, c)])));
        }
        let timestamps: Vec<f64> = seq
            .frames
            .iter()
            .map(|f| f.timestamp_s.unwrap_or(f64::NAN))
            .collect();
        let valid: Vec<bool> = frames.iter().map(|f| f.valid).collect();
        let segments: Vec<u32> = frames.iter().map(|f| f.segment).collect();
        let image_ok: Vec<bool> = seq
            .frames
            .iter()
            .map(|f| f.image.is_some() && f.image_status_ok)
            .collect();

        // Every transform any frame has, in first-seen order; NaN and None where a frame lacks it.
        let mut names: Vec<TransformName> = Vec::new();
        let mut field_names: Vec<String> = Vec::new();
        for f in &seq.frames {
            for t in &f.transforms {
                if !names.contains(&t.name) {
                    names.push(t.name.clone());
                }
            }
            for (k, _) in &f.fields {
                if !field_names.contains(k) {
                    field_names.push(k.clone());
                }
            }
        }
        let transforms = PyDict::new(py);
        let transform_status = PyDict::new(py);
        for name in &names {
            let mut matrices = Vec::with_capacity(n * 16);
            let statuses = PyList::empty(py);
            for f in &seq.frames {
                if let Some(t) = f.transforms.iter().find(|t| &t.name == name) {
                    matrices.extend((0..4).flat_map(|r| (0..4).map(move |c| t.matrix[(r, c)])));
                    statuses.append(t.status.map(ToolStatus::as_str))?;
                } else {
                    matrices.extend([f64::NAN; 16]);
                    statuses.append(py.None())?;
                }
            }
            transforms.set_item(name.to_string(), arrays::vec_to_numpy(py, matrices, &[n, 4, 4])?)?;
            transform_status.set_item(name.to_string(), statuses)?;
        }
        let fields = PyDict::new(py);
        for key in &field_names {
            let values = PyList::empty(py);
            for f in &seq.frames {
                values.append(
                    f.fields
                        .iter()
                        .rev()
                        .find(|(k, _)| k == key)
                        .map(|(_, v)| v.as_str()),
                )?;
            }
            fields.set_item(key, values)?;
        }
        let header = PyDict::new(py);
        for (k, v) in &seq.header {
            header.set_item(k, v)?;
        }
        Ok(Self {
            frames: arrays::vec_to_numpy(py, pixels, &[n, h, w])?.unbind(),
            reference_from_image: arrays::vec_to_numpy(py, poses, &[n, 4, 4])?.unbind(),
            timestamps: arrays::vec_to_numpy(py, timestamps, &[n])?.unbind(),
            valid: arrays::vec_to_numpy(py, valid, &[n])?.unbind(),
            segments: arrays::vec_to_numpy(py, segments, &[n])?.unbind(),
            image_ok: arrays::vec_to_numpy(py, image_ok, &[n])?.unbind(),
            transforms: transforms.unbind(),
            transform_status: transform_status.unbind(),
            fields: fields.unbind(),
            header: header.unbind(),
            warnings: PyList::new(py, &seq.warnings)?.unbind(),
        })
    }

    /// The engine sequence the arrays describe now.
    fn to_sequence(&self, py: Python<'_>) -> PyResult<Sequence> {
        let frames = borrow_frames("Sweep.frames", self.frames.bind(py))?;
        let [n, h, w] = [frames.shape()[0], frames.shape()[1], frames.shape()[2]];
        let poses = arrays::matrices4(
            "Sweep.reference_from_image",
            self.reference_from_image.bind(py),
            Some(n),
        )?;
        let timestamps: PyReadonlyArray<'_, f64, Ix1> = arrays::exact(
            "Sweep.timestamps",
            self.timestamps.bind(py),
            "a float64 array of shape (N,)",
        )?;
        let valid: PyReadonlyArray<'_, bool, Ix1> =
            arrays::exact("Sweep.valid", self.valid.bind(py), "a bool array of shape (N,)")?;
        let segments: PyReadonlyArray<'_, u32, Ix1> = arrays::exact(
            "Sweep.segments",
            self.segments.bind(py),
            "a uint32 array of shape (N,)",
        )?;
        let image_ok: PyReadonlyArray<'_, bool, Ix1> = arrays::exact(
            "Sweep.image_ok",
            self.image_ok.bind(py),
            "a bool array of shape (N,)",
        )?;
        for (name, len) in [
            ("Sweep.timestamps", timestamps.len()),
            ("Sweep.valid", valid.len()),
            ("Sweep.segments", segments.len()),
            ("Sweep.image_ok", image_ok.len()),
        ] {
            if len != n {
                return Err(PyValueError::new_err(format!(
                    "{name}: {len} values for {n} frames"
                )));
            }
        }
        let (timestamps, valid, segments, image_ok) = (
            arrays::values(&timestamps),
            arrays::values(&valid),
            arrays::values(&segments),
            arrays::values(&image_ok),
        );

        let mut transforms: Vec<PerFrameTransform> = Vec::new();
        for (key, value) in self.transforms.bind(py).iter() {
            let key: String = key.extract()?;
            let name = TransformName::parse(&key)
                .map_err(|e| PyValueError::new_err(format!("Sweep.transforms[{key:?}]: {e}")))?;
            let matrices = arrays::matrices4(&format!("Sweep.transforms[{key:?}]"), &value, Some(n))?;
            let statuses: Vec<Option<String>> = match self.transform_status.bind(py).get_item(&key)? {
                Some(s) => s.extract()?,
                None => vec![None; n],
            };
            if statuses.len() != n {
                return Err(PyValueError::new_err(format!(
                    "Sweep.transform_status[{key:?}]: {} values for {n} frames",
                    statuses.len()
                )));
            }
            transforms.push((name, matrices, statuses));
        }
        let pose_name = TransformName::parse(IMAGE_TO_REFERENCE).map_err(|e| py_err_transform(&e))?;
        // Only a sweep without transforms of its own (built from arrays) writes its poses: next to a read
        // sweep's chain (ProbeToTracker, ...) a second ImageToReference would make PLUS's repository
        // ambiguous.
        let write_pose = transforms.is_empty();
        let mut fields: Vec<(String, Vec<Option<String>>)> = Vec::new();
        let mut had_segment_field = false;
        for (key, value) in self.fields.bind(py).iter() {
            let key: String = key.extract()?;
            let values: Vec<Option<String>> = value.extract()?;
            if values.len() != n {
                return Err(PyValueError::new_err(format!(
                    "Sweep.fields[{key:?}]: {} values for {n} frames",
                    values.len()
                )));
            }
            if key.eq_ignore_ascii_case(SEGMENT_FIELD) {
                had_segment_field = true;
                continue;
            }
            fields.push((key, values));
        }
        let write_segments = had_segment_field || segments.iter().any(|&s| s != 0);

        let mut seq = Sequence::new([w as u32, h as u32]);
        seq.header = self
            .header
            .bind(py)
            .iter()
            .map(|(k, v)| Ok((k.extract::<String>()?, v.str()?.to_string())))
            .collect::<PyResult<_>>()?;
        let pixels = arrays::values(&frames);
        for i in 0..n {
            let image = if image_ok[i] {
                Some(
                    GrayImage::new(w as u32, h as u32, &pixels[i * w * h..(i + 1) * w * h])
                        .map_err(|e| PyValueError::new_err(e.to_string()))?,
                )
            } else {
                None
            };
            let timestamp = timestamps[i].is_finite().then_some(timestamps[i]);
            let mut frame = SequenceFrame::new(image, timestamp);
            for (name, matrices, statuses) in &transforms {
                let matrix = matrices[i];
                if statuses[i].is_none() && matrix.iter().any(|v| v.is_nan()) {
                    continue; // the frame does not have this transform
                }
                frame.transforms.push(NamedTransform {
                    name: name.clone(),
                    matrix,
                    status: statuses[i].as_deref().map(ToolStatus::parse),
                });
            }
            if write_pose {
                let status = if valid[i] {
                    ToolStatus::Ok
                } else {
                    ToolStatus::Invalid
                };
                frame.transforms.push(NamedTransform {
                    name: pose_name.clone(),
                    matrix: poses[i],
                    status: Some(status),
                });
            }
            for (key, values) in &fields {
                if let Some(v) = &values[i] {
                    frame.fields.push((key.clone(), v.clone()));
                }
            }
            if write_segments {
                frame
                    .fields
                    .push((SEGMENT_FIELD.to_string(), segments[i].to_string()));
            }
            seq.frames.push(frame);
        }
        Ok(seq)
    }
}

fn py_err_transform(e: &marus_engine::io::TransformError) -> PyErr {
    PyValueError::new_err(e.to_string())
}

#[pymethods]
impl Sweep {
    /// `frames`: uint8[N, H, W] in MF orientation; `reference_from_image`: float[N, 4, 4] mapping pixel
    /// `(column, row, 0, 1)` to reference mm; `timestamps` (s, default 0, 1, 2, ...), `valid` (bool,
    /// default all True), `segments` (non-negative ints, default 0). The arrays are kept, not copied
    /// (other dtypes are converted once).
    #[new]
    #[pyo3(signature = (frames, reference_from_image, *, timestamps = None, valid = None, segments = None))]
    fn new(
        py: Python<'_>,
        frames: &Bound<'_, PyAny>,
        reference_from_image: &Bound<'_, PyAny>,
        timestamps: Option<&Bound<'_, PyAny>>,
        valid: Option<&Bound<'_, PyAny>>,
        segments: Option<&Bound<'_, PyAny>>,
    ) -> PyResult<Self> {
        Self::build(py, frames, reference_from_image, timestamps, valid, segments)
    }

    /// uint8[N, H, W]: the B-mode frames in MF orientation (zeros where `image_ok` is False).
    #[getter]
    fn frames(&self, py: Python<'_>) -> Py<PyAny> {
        self.frames.clone_ref(py)
    }

    /// float64[N, 4, 4]: pixel `(column, row, 0, 1)` -> reference mm (PLUS `ImageToReference`).
    #[getter]
    fn reference_from_image(&self, py: Python<'_>) -> Py<PyAny> {
        self.reference_from_image.clone_ref(py)
    }

    /// float64[N]: acquisition times, s (NaN where the file has none).
    #[getter]
    fn timestamps(&self, py: Python<'_>) -> Py<PyAny> {
        self.timestamps.clone_ref(py)
    }

    /// bool[N]: whether each frame can be compounded (image OK and every transform of its pose chain OK).
    #[getter]
    fn valid(&self, py: Python<'_>) -> Py<PyAny> {
        self.valid.clone_ref(py)
    }

    /// uint32[N]: the sweep segment of each frame (the `SegmentId` field; 0 without one).
    #[getter]
    fn segments(&self, py: Python<'_>) -> Py<PyAny> {
        self.segments.clone_ref(py)
    }

    /// bool[N]: whether each frame's `ImageStatus` was OK.
    #[getter]
    fn image_ok(&self, py: Python<'_>) -> Py<PyAny> {
        self.image_ok.clone_ref(py)
    }

    /// dict PLUS name (`"ProbeToTracker"`) -> float64[N, 4, 4]: every per-frame transform of the file,
    /// as written (PLUS `AToB` maps points of A to B); NaN where a frame lacks it.
    #[getter]
    fn transforms(&self, py: Python<'_>) -> Py<PyDict> {
        self.transforms.clone_ref(py)
    }

    /// dict PLUS name -> list of status strings (`"OK"`, `"INVALID"`, ...; None where absent).
    #[getter]
    fn transform_status(&self, py: Python<'_>) -> Py<PyDict> {
        self.transform_status.clone_ref(py)
    }

    /// dict field name -> list of per-frame values (str, None where a frame lacks the field).
    #[getter]
    fn fields(&self, py: Python<'_>) -> Py<PyDict> {
        self.fields.clone_ref(py)
    }

    /// dict of the file's header fields (`"ElementSpacing"`, custom keys, ...).
    #[getter]
    fn header(&self, py: Python<'_>) -> Py<PyDict> {
        self.header.clone_ref(py)
    }

    /// What PLUS would have warned about while reading.
    #[getter]
    fn warnings(&self, py: Python<'_>) -> Py<PyList> {
        self.warnings.clone_ref(py)
    }

    /// Writes a PLUS sequence metafile (`.mha`, or `.mhd` + `.raw`/`.zraw`) as IGSIO writes it: the
    /// frames, timestamps, `ImageStatus`, every entry of `transforms` with its status, `fields`,
    /// `SegmentId` (from `segments`, when any is non-zero or the file had it). A sweep built from arrays
    /// (empty `transforms`) writes `reference_from_image` as `ImageToReferenceTransform` (status OK where
    /// `valid`), which `marus compound --input` reads; a sweep read from a file writes its own transforms
    /// back, so its poses come from them (and the config) as when it was read.
    #[pyo3(signature = (path, *, compress = true))]
    fn write(&self, py: Python<'_>, path: PathBuf, compress: bool) -> PyResult<()> {
        let seq = self.to_sequence(py)?;
        py.detach(move || write_sequence(&path, &seq, compress))
            .map_err(py_err)
    }

    fn __len__(&self, py: Python<'_>) -> PyResult<usize> {
        self.frames.bind(py).len()
    }

    fn __repr__(&self, py: Python<'_>) -> PyResult<String> {
        let shape: Vec<usize> = self.frames.bind(py).getattr("shape")?.extract()?;
        let names: Vec<String> = self.transforms.bind(py).keys().extract()?;
        Ok(format!(
            "Sweep({} frames of {}x{} px, transforms {names:?})",
            shape.first().copied().unwrap_or(0),
            shape.get(2).copied().unwrap_or(0),
            shape.get(1).copied().unwrap_or(0)
        ))
    }
}

/// Reads a PLUS sequence (`.igs.mha`, `.mha`, `.mhd`, `.igs.nrrd`): every frame, timestamp, named
/// transform and field. `reference_from_image` is the transform `image_to_reference` resolved per frame
/// through the frame's own transforms and, when `config` (a PLUS XML file) is given, its
/// `CoordinateDefinitions` (e.g. `ImageToProbe`), exactly as `marus compound` does; frames whose chain
/// is not OK are `valid == False`. Without `config`, a sequence whose transforms do not reach
/// `image_to_reference` (PLUS's own recordings need the config's `ImageToProbe`) is still read: its
/// `reference_from_image` is NaN, every frame is `valid == False`, and `warnings` says why. With
/// `config` the poses were asked for, so that is an error.
#[pyfunction]
#[pyo3(signature = (path, *, config = None, image_to_reference = "ImageToReference"))]
pub fn read_sequence(
    py: Python<'_>,
    path: PathBuf,
    config: Option<PathBuf>,
    image_to_reference: &str,
) -> PyResult<Sweep> {
    let (seq, frames, unresolved) = py
        .detach(move || -> Result<_, crate::errors::Error> {
            let seq = engine_read_sequence(&path, &ReadLimits::default())?;
            let plus = config.as_deref().map(read_plus_config).transpose()?;
            match frames_from_sequence(&seq, plus.as_ref(), image_to_reference) {
                Ok(frames) => Ok((seq, frames, None)),
                Err(
                    e @ IoError::Transform {
                        source: TransformError::NoPath { .. },
                        ..
                    },
                ) if plus.is_none() => {
                    let frames = unplaced_frames(&seq);
                    Ok((seq, frames, Some(e.to_string())))
                }
                Err(e) => Err(e.into()),
            }
        })
        .map_err(PyErr::from)?;
    let sweep = Sweep::from_sequence(py, &seq, &frames)?;
    if let Some(reason) = unresolved {
        sweep.warnings.bind(py).append(format!(
            "reference_from_image is not resolved (NaN, every frame invalid): {reason}; pass config= (a PLUS XML with CoordinateDefinitions) or image_to_reference= to resolve it"
        ))?;
    }
    Ok(sweep)
}

/// Frames whose pose is unknown: NaN, not valid (the images stay in the sequence; `from_sequence`
/// copies them from there).
fn unplaced_frames(seq: &Sequence) -> Vec<marus_engine::TrackedFrame> {
    let [w, h] = seq.image_size;
    let Ok(blank) = GrayImage::filled(w.max(1), h.max(1), 0) else {
        return Vec::new();
    };
    seq.frames
        .iter()
        .map(|f| marus_engine::TrackedFrame {
            image: blank.clone(),
            reference_from_image: Matrix4::from_element(f64::NAN),
            timestamp_s: f.timestamp_s.unwrap_or(f64::NAN),
            valid: false,
            segment: 0,
        })
        .collect()
}
