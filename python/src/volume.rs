//! `marus.Volume` and `marus.read_volume`: a voxel array plus where it is, in SimpleITK's conventions.
//!
//! ```text
//!  array[z, y, x]  (C order, x fastest = the order of MetaImage/NRRD files and of the engine)
//!  p_reference_mm = origin + direction @ diag(spacing) @ (x, y, z)     direction columns = axes i, j, k
//! ```
//! SimpleITK's `GetArrayFromImage` gives the same `[z, y, x]` array, `GetOrigin`/`GetSpacing` the same
//! `(x, y, z)` tuples and `np.reshape(GetDirection(), (3, 3))` the same matrix.
//!
//! Copies: a volume the engine made (compounding, reading) becomes the numpy array without a copy; a
//! volume written to a file is copied once into the engine's owned buffer (`Volume::voxels`, or f64
//! values for float volumes).

use std::path::PathBuf;

use marus_engine::VolumeGeometry;
use marus_engine::compare::{VolumeView, VoxelValues};
use marus_engine::io::{
    ElementType, ReadLimits, ScalarVolume, VolumeWriteOptions, read_scalar_volume, write_scalar_volume,
    write_volume,
};
use nalgebra::{Matrix3, Vector3};
use numpy::ndarray::Ix3;
use numpy::{PyArrayDescrMethods, PyReadonlyArray, PyUntypedArray, PyUntypedArrayMethods};
use pyo3::prelude::*;
use pyo3::types::PyDict;

use crate::arrays::{self, bad_argument};
use crate::errors::py_err;

/// A volume's voxels copied into the engine's owned types for writing.
enum Owned {
    U8(marus_engine::Volume),
    Scalar(ScalarVolume, ElementType),
}

const ARRAY_EXPECTED: &str = "a 3-D uint8, float32 or float64 array indexed [z, y, x]";

/// A volume's voxels borrowed from its numpy array, in the dtype it has.
pub enum Borrowed<'py> {
    /// uint8.
    U8(PyReadonlyArray<'py, u8, Ix3>),
    /// float32.
    F32(PyReadonlyArray<'py, f32, Ix3>),
    /// float64.
    F64(PyReadonlyArray<'py, f64, Ix3>),
}

impl Borrowed<'_> {
    /// The values as the engine's comparison reads them (no copy).
    pub fn values(&self) -> VoxelValues<'_> {
        match self {
            Self::U8(a) => VoxelValues::U8(arrays::values(a)),
            Self::F32(a) => VoxelValues::F32(arrays::values(a)),
            Self::F64(a) => VoxelValues::F64(arrays::values(a)),
        }
    }
}

/// Borrows a `[z, y, x]` voxel array of one of the supported dtypes.
pub fn borrow_voxels<'py>(name: &str, obj: &Bound<'py, PyAny>) -> PyResult<Borrowed<'py>> {
    let array = obj
        .cast::<PyUntypedArray>()
        .map_err(|_| bad_argument(name, ARRAY_EXPECTED, obj))?;
    match array.dtype().kind() {
        b'u' if array.dtype().itemsize() == 1 => Ok(Borrowed::U8(arrays::exact(name, obj, ARRAY_EXPECTED)?)),
        b'f' if array.dtype().itemsize() == 4 => Ok(Borrowed::F32(arrays::exact(name, obj, ARRAY_EXPECTED)?)),
        b'f' if array.dtype().itemsize() == 8 => Ok(Borrowed::F64(arrays::exact(name, obj, ARRAY_EXPECTED)?)),
        _ => Err(bad_argument(name, ARRAY_EXPECTED, obj)),
    }
}

/// A voxel volume: `array[z, y, x]` plus its origin, spacing and direction (SimpleITK's conventions).
///
/// Build one from any uint8/float32/float64 array with `Volume(array, spacing=..., origin=...,
/// direction=...)`; volumes come from `read_volume`, `compound`, `compound_plus` and
/// `Compounder.snapshot`. `metadata` holds what made the volume (backend, frame counts).
#[pyclass(name = "Volume", module = "marus", frozen)]
pub struct PyVolume {
    array: Py<PyAny>,
    geometry: VolumeGeometry,
    metadata: Py<PyDict>,
}

impl PyVolume {
    /// Wraps an engine volume (the voxels move into numpy, no copy).
    pub fn from_engine(
        py: Python<'_>,
        volume: marus_engine::Volume,
        metadata: Bound<'_, PyDict>,
    ) -> PyResult<Self> {
        let [nx, ny, nz] = volume.geometry.dims.map(|d| d as usize);
        let array = arrays::vec_to_numpy(py, volume.voxels, &[nz, ny, nx])?;
        Ok(Self {
            array: array.unbind(),
            geometry: volume.geometry,
            metadata: metadata.unbind(),
        })
    }

    fn from_scalar(py: Python<'_>, volume: ScalarVolume) -> PyResult<Self> {
        let [nx, ny, nz] = volume.geometry.dims.map(|d| d as usize);
        let array = arrays::vec_to_numpy(py, volume.voxels, &[nz, ny, nx])?;
        let metadata = PyDict::new(py);
        metadata.set_item("element_type", format!("{:?}", volume.element_type))?;
        Ok(Self {
            array: array.unbind(),
            geometry: volume.geometry,
            metadata: metadata.unbind(),
        })
    }

    /// The lattice.
    pub fn geometry(&self) -> &VolumeGeometry {
        &self.geometry
    }

    /// The voxel array (a numpy array, shape `(nz, ny, nx)`).
    pub fn array_bound<'py>(&self, py: Python<'py>) -> &Bound<'py, PyAny> {
        self.array.bind(py)
    }

    /// Borrows the voxels for the engine.
    pub fn borrow<'py>(&self, py: Python<'py>) -> PyResult<Borrowed<'py>> {
        borrow_voxels("array", self.array.bind(py))
    }

    /// The voxels as an engine view, valid while `borrowed` lives.
    pub fn view<'a>(&'a self, borrowed: &'a Borrowed<'_>) -> VolumeView<'a> {
        VolumeView {
            geometry: &self.geometry,
            values: borrowed.values(),
        }
    }
}

/// The lattice of a `[z, y, x]` array with the given origin, spacing and direction.
pub fn geometry_for(
    shape: &[usize],
    origin: [f64; 3],
    spacing: [f64; 3],
    direction: Matrix3<f64>,
) -> PyResult<VolumeGeometry> {
    let dim = |n: usize| {
        u32::try_from(n).map_err(|_| crate::errors::config_err(format!("dimension {n} is too large")))
    };
    let dims = [dim(shape[2])?, dim(shape[1])?, dim(shape[0])?];
    VolumeGeometry::with_direction(Vector3::from(origin), Vector3::from(spacing), dims, direction)
        .map_err(py_err)
}

#[pymethods]
impl PyVolume {
    /// `array`: uint8, float32 or float64, shape `(nz, ny, nx)` (indexed `[z, y, x]`, as SimpleITK's
    /// `GetArrayFromImage`); kept as it is, without a copy when it is C-contiguous. `spacing` (mm, one
    /// number or `(sx, sy, sz)`), `origin` (mm, centre of voxel (0, 0, 0)), `direction` (3x3 rotation whose
    /// columns are the x, y, z axes; identity by default).
    #[new]
    #[pyo3(signature = (array, *, spacing = None, origin = None, direction = None))]
    fn new(
        py: Python<'_>,
        array: &Bound<'_, PyAny>,
        spacing: Option<&Bound<'_, PyAny>>,
        origin: Option<&Bound<'_, PyAny>>,
        direction: Option<&Bound<'_, PyAny>>,
    ) -> PyResult<Self> {
        let borrowed = borrow_voxels("array", array)?;
        let shape = match &borrowed {
            Borrowed::U8(a) => a.shape().to_vec(),
            Borrowed::F32(a) => a.shape().to_vec(),
            Borrowed::F64(a) => a.shape().to_vec(),
        };
        let array_obj = match &borrowed {
            Borrowed::U8(a) => a.as_any().clone(),
            Borrowed::F32(a) => a.as_any().clone(),
            Borrowed::F64(a) => a.as_any().clone(),
        };
        drop(borrowed);
        let spacing = spacing.map_or(Ok([1.0; 3]), |s| arrays::triple("spacing", s))?;
        let origin = origin.map_or(Ok([0.0; 3]), |o| arrays::triple("origin", o))?;
        let direction = direction.map_or(Ok(Matrix3::identity()), |d| arrays::matrix3("direction", d))?;
        let geometry = geometry_for(&shape, origin, spacing, direction)?;
        Ok(Self {
            array: array_obj.unbind(),
            geometry,
            metadata: PyDict::new(py).unbind(),
        })
    }

    /// The voxels, `[z, y, x]` (the array itself, not a copy).
    #[getter]
    fn array(&self, py: Python<'_>) -> Py<PyAny> {
        self.array.clone_ref(py)
    }

    /// Centre of voxel (0, 0, 0), mm, `(x, y, z)` as a float64[3] array.
    #[getter]
    fn origin<'py>(&self, py: Python<'py>) -> Bound<'py, PyAny> {
        arrays::triple_to_numpy(py, self.geometry.origin_mm.into())
    }

    /// Distance between voxel centres along x, y, z, mm (float64[3]).
    #[getter]
    fn spacing<'py>(&self, py: Python<'py>) -> Bound<'py, PyAny> {
        arrays::triple_to_numpy(py, self.geometry.spacing_mm.into())
    }

    /// 3x3 rotation whose columns are the directions of the x, y, z axes
    /// (`np.reshape(image.GetDirection(), (3, 3))` in SimpleITK).
    #[getter]
    fn direction<'py>(&self, py: Python<'py>) -> Bound<'py, PyAny> {
        arrays::matrix3_to_numpy(py, &self.geometry.direction)
    }

    /// Voxels along x, y, z: `(nx, ny, nz)` (the array's shape reversed).
    #[getter]
    fn dims(&self) -> (u32, u32, u32) {
        let [x, y, z] = self.geometry.dims;
        (x, y, z)
    }

    /// The array's shape, `(nz, ny, nx)`.
    #[getter]
    fn shape(&self) -> (usize, usize, usize) {
        let [x, y, z] = self.geometry.dims.map(|d| d as usize);
        (z, y, x)
    }

    /// 4x4 matrix mapping voxel indices `(x, y, z, 1)` to reference millimetres.
    #[getter]
    fn reference_from_volume<'py>(&self, py: Python<'py>) -> Bound<'py, PyAny> {
        arrays::matrix4_to_numpy(py, &self.geometry.reference_from_volume())
    }

    /// What made the volume: backend, frames used/skipped/outside (compounding), element type (files).
    #[getter]
    fn metadata(&self, py: Python<'_>) -> Py<PyDict> {
        self.metadata.clone_ref(py)
    }

    /// Writes `.mha`, `.mhd` (+ `.raw`/`.zraw`), `.nrrd` or `.nhdr` (the extension decides) with ITK's
    /// geometry, readable by SimpleITK, pynrrd, 3D Slicer and PLUS. uint8 volumes are written as
    /// `MET_UCHAR`/`uint8`, float32/float64 as `MET_FLOAT`/`MET_DOUBLE`. `compress` uses zlib (MetaImage) or
    /// gzip (NRRD), as `marus compound` does.
    #[pyo3(signature = (path, *, compress = true))]
    fn write(&self, py: Python<'_>, path: PathBuf, compress: bool) -> PyResult<()> {
        let options = VolumeWriteOptions { compress };
        let borrowed = self.borrow(py)?;
        let scalar = |voxels: Vec<f64>, element_type: ElementType| {
            Owned::Scalar(
                ScalarVolume {
                    geometry: self.geometry.clone(),
                    voxels,
                    element_type,
                },
                element_type,
            )
        };
        let owned = match &borrowed {
            Borrowed::U8(a) => Owned::U8(marus_engine::Volume {
                geometry: self.geometry.clone(),
                voxels: arrays::values(a).to_vec(),
            }),
            Borrowed::F32(a) => scalar(
                arrays::values(a).iter().map(|&v| f64::from(v)).collect(),
                ElementType::F32,
            ),
            Borrowed::F64(a) => scalar(arrays::values(a).to_vec(), ElementType::F64),
        };
        drop(borrowed);
        py.detach(move || match &owned {
            Owned::U8(volume) => write_volume(&path, volume, options),
            Owned::Scalar(volume, element_type) => write_scalar_volume(&path, volume, *element_type, options),
        })
        .map_err(py_err)
    }

    fn __repr__(&self, py: Python<'_>) -> String {
        let g = &self.geometry;
        let dtype = self
            .array
            .bind(py)
            .getattr("dtype")
            .and_then(|d| d.str().map(|s| s.to_string()))
            .unwrap_or_else(|_| "?".into());
        format!(
            "Volume({}x{}x{} {dtype} voxels of {:.4}x{:.4}x{:.4} mm, origin ({:.4}, {:.4}, {:.4}) mm)",
            g.dims[0],
            g.dims[1],
            g.dims[2],
            g.spacing_mm[0],
            g.spacing_mm[1],
            g.spacing_mm[2],
            g.origin_mm[0],
            g.origin_mm[1],
            g.origin_mm[2]
        )
    }
}

/// Reads `.mha`, `.mhd`, `.nrrd` or `.nhdr`. By default the voxels become uint8 as the engine uses
/// them (other types rounded and clamped to 0..255, `metadata["conversion"]` says so); with
/// `as_float=True` they are kept as float64 (PLUS float references, ImFusion exports).
#[pyfunction]
#[pyo3(signature = (path, *, as_float = false))]
pub fn read_volume(py: Python<'_>, path: PathBuf, as_float: bool) -> PyResult<PyVolume> {
    let limits = ReadLimits::default();
    if as_float {
        let volume = py
            .detach(move || read_scalar_volume(&path, &limits))
            .map_err(py_err)?;
        return PyVolume::from_scalar(py, volume);
    }
    let (volume, info) = py
        .detach(move || marus_engine::io::read_volume_with_info(&path, &limits))
        .map_err(py_err)?;
    let metadata = PyDict::new(py);
    metadata.set_item("element_type", format!("{:?}", info.element_type))?;
    if let Some(conversion) = &info.conversion {
        metadata.set_item("conversion", format!("{conversion:?}"))?;
    }
    PyVolume::from_engine(py, volume, metadata)
}
