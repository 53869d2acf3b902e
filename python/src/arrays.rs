//! numpy at the boundary: checking what Python passes (a `ValueError` naming the argument, its
//! expected dtype/shape and what was given) and handing results back without copies where the data is
//! already ours.
//!
//! Copies made here, and only here: a non-C-contiguous array is made contiguous
//! (`numpy.ascontiguousarray`, one copy of that argument); float arguments of another dtype (float32,
//! ints, lists) are converted to float64 (matrices, points: small). uint8 images are never converted
//! from another dtype: a float image is an error, not a silent rounding.

use nalgebra::{Matrix3, Matrix4, Point3};
use numpy::ndarray::{Array, Dimension, IxDyn};
use numpy::{
    Element, PyArray, PyArrayDescrMethods, PyArrayDyn, PyArrayMethods, PyReadonlyArray, PyUntypedArray,
    PyUntypedArrayMethods,
};
use pyo3::exceptions::PyValueError;
use pyo3::prelude::*;
use pyo3::types::PyDict;

/// `(3, 4)` as numpy prints a shape.
pub fn shape_str(shape: &[usize]) -> String {
    match shape {
        [one] => format!("({one},)"),
        _ => format!(
            "({})",
            shape
                .iter()
                .map(ToString::to_string)
                .collect::<Vec<_>>()
                .join(", ")
        ),
    }
}

/// What an argument is, for messages: "a float64 array of shape (3, 4)", "a list".
pub fn describe(obj: &Bound<'_, PyAny>) -> String {
    if let Ok(array) = obj.cast::<PyUntypedArray>() {
        let dtype = array
            .dtype()
            .str()
            .map_or_else(|_| "?".to_string(), |s| s.to_string());
        return format!("a {dtype} array of shape {}", shape_str(array.shape()));
    }
    obj.get_type()
        .name()
        .map_or_else(|_| "an object".to_string(), |n| format!("a {n}"))
}

/// A `ValueError` for argument `name`.
pub fn bad_argument(name: &str, expected: &str, obj: &Bound<'_, PyAny>) -> PyErr {
    PyValueError::new_err(format!("{name}: expected {expected}, got {}", describe(obj)))
}

fn contiguous<'py>(array: &Bound<'py, PyUntypedArray>) -> PyResult<Bound<'py, PyAny>> {
    if array.is_c_contiguous() {
        Ok(array.clone().into_any())
    } else {
        array
            .py()
            .import("numpy")?
            .call_method1("ascontiguousarray", (array,))
    }
}

/// A C-contiguous, read-only view of an array of exactly dtype `T` and rank `D` (no copy unless it is
/// not contiguous); `expected` describes it for the error message.
pub fn exact<'py, T: Element, D: Dimension>(
    name: &str,
    obj: &Bound<'py, PyAny>,
    expected: &str,
) -> PyResult<PyReadonlyArray<'py, T, D>> {
    let py = obj.py();
    let array = obj
        .cast::<PyUntypedArray>()
        .map_err(|_| bad_argument(name, expected, obj))?;
    let rank_ok = D::NDIM.is_none_or(|n| n == array.ndim());
    if !rank_ok || !array.dtype().is_equiv_to(&numpy::dtype::<T>(py)) {
        return Err(bad_argument(name, expected, obj));
    }
    let array = contiguous(array)?;
    let typed = array
        .cast_into::<PyArray<T, D>>()
        .map_err(|_| bad_argument(name, expected, obj))?;
    typed
        .try_readonly()
        .map_err(|e| PyValueError::new_err(format!("{name}: {e}")))
}

/// Any real-number array-like (ndarray of ints/floats, nested lists) as a C-contiguous float64 array
/// of rank `rank`; `expected` describes the shape for the error message.
pub fn float64<'py>(
    name: &str,
    obj: &Bound<'py, PyAny>,
    rank: usize,
    expected: &str,
) -> PyResult<PyReadonlyArray<'py, f64, IxDyn>> {
    let py = obj.py();
    let np = py.import("numpy")?;
    let array = np
        .call_method1("asarray", (obj,))
        .map_err(|_| bad_argument(name, expected, obj))?;
    let untyped = array
        .cast::<PyUntypedArray>()
        .map_err(|_| bad_argument(name, expected, obj))?;
    let kind = untyped.dtype().kind();
    if !matches!(kind, b'i' | b'u' | b'f') || untyped.ndim() != rank {
        return Err(bad_argument(name, expected, obj));
    }
    let kwargs = PyDict::new(py);
    kwargs.set_item("dtype", numpy::dtype::<f64>(py))?;
    let converted = np.call_method("ascontiguousarray", (array,), Some(&kwargs))?;
    let typed = converted
        .cast_into::<PyArrayDyn<f64>>()
        .map_err(|_| bad_argument(name, expected, obj))?;
    typed
        .try_readonly()
        .map_err(|e| PyValueError::new_err(format!("{name}: {e}")))
}

/// The values of a float64 array checked above (C-contiguous by construction).
pub fn values<'a, T: Element, D: Dimension>(array: &'a PyReadonlyArray<'_, T, D>) -> &'a [T] {
    array
        .as_slice()
        .expect("arrays are made C-contiguous before they are borrowed")
}

/// A 4x4 matrix (row-major as numpy holds it, `m[row][column]`).
pub fn matrix4(name: &str, obj: &Bound<'_, PyAny>) -> PyResult<Matrix4<f64>> {
    let expected = "a 4x4 float array";
    let array = float64(name, obj, 2, expected)?;
    if array.shape() != [4, 4] {
        return Err(bad_argument(name, expected, obj));
    }
    check_finite(name, values(&array))?;
    Ok(Matrix4::from_row_slice(values(&array)))
}

/// A 3x3 matrix (row-major).
pub fn matrix3(name: &str, obj: &Bound<'_, PyAny>) -> PyResult<Matrix3<f64>> {
    let expected = "a 3x3 float array";
    let array = float64(name, obj, 2, expected)?;
    if array.shape() != [3, 3] {
        return Err(bad_argument(name, expected, obj));
    }
    check_finite(name, values(&array))?;
    Ok(Matrix3::from_row_slice(values(&array)))
}

/// `N` 4x4 matrices, `float[N, 4, 4]`; `n` is the count the other arguments fix, if any.
pub fn matrices4(name: &str, obj: &Bound<'_, PyAny>, n: Option<usize>) -> PyResult<Vec<Matrix4<f64>>> {
    let expected = match n {
        Some(n) => format!("a float array of shape ({n}, 4, 4)"),
        None => "a float array of shape (N, 4, 4)".to_string(),
    };
    let array = float64(name, obj, 3, &expected)?;
    let shape = array.shape();
    if shape[1..] != [4, 4] || n.is_some_and(|n| n != shape[0]) {
        return Err(bad_argument(name, &expected, obj));
    }
    Ok(values(&array)
        .chunks_exact(16)
        .map(Matrix4::from_row_slice)
        .collect())
}

/// `float[N, 3]` points (mm); every coordinate must be finite.
pub fn points3(name: &str, obj: &Bound<'_, PyAny>) -> PyResult<Vec<Point3<f64>>> {
    let expected = "a float array of shape (N, 3)";
    let array = float64(name, obj, 2, expected)?;
    if array.shape()[1] != 3 {
        return Err(bad_argument(name, expected, obj));
    }
    check_finite(name, values(&array))?;
    Ok(values(&array)
        .chunks_exact(3)
        .map(|p| Point3::new(p[0], p[1], p[2]))
        .collect())
}

/// A number or three numbers (spacing, origin), as `[x, y, z]`.
pub fn triple(name: &str, obj: &Bound<'_, PyAny>) -> PyResult<[f64; 3]> {
    if let Ok(v) = obj.extract::<f64>() {
        return Ok([v; 3]);
    }
    let expected = "a number or 3 numbers";
    let array = float64(name, obj, 1, expected)?;
    match values(&array) {
        &[x, y, z] => Ok([x, y, z]),
        _ => Err(bad_argument(name, expected, obj)),
    }
}

/// Exactly two numbers (pixel coordinates, angle pairs).
pub fn pair(name: &str, obj: &Bound<'_, PyAny>) -> PyResult<[f64; 2]> {
    let expected = "2 numbers";
    let array = float64(name, obj, 1, expected)?;
    match values(&array) {
        &[x, y] => Ok([x, y]),
        _ => Err(bad_argument(name, expected, obj)),
    }
}

fn check_finite(name: &str, v: &[f64]) -> PyResult<()> {
    if let Some(i) = v.iter().position(|x| !x.is_finite()) {
        return Err(PyValueError::new_err(format!(
            "{name}: element {i} is {} (every value must be finite)",
            v[i]
        )));
    }
    Ok(())
}

/// An owned ndarray handed to numpy without a copy.
pub fn to_numpy<T: Element, D: Dimension>(py: Python<'_>, array: Array<T, D>) -> Bound<'_, PyAny> {
    PyArray::from_owned_array(py, array).into_any()
}

/// A `Vec` reshaped to `shape` and handed to numpy without a copy.
pub fn vec_to_numpy<'py, T: Element>(
    py: Python<'py>,
    data: Vec<T>,
    shape: &[usize],
) -> PyResult<Bound<'py, PyAny>> {
    let array = Array::from_shape_vec(IxDyn(shape), data)
        .map_err(|e| PyValueError::new_err(format!("internal shape error: {e}")))?;
    Ok(to_numpy(py, array))
}

/// A 4x4 matrix as a `float64[4, 4]` array.
pub fn matrix4_to_numpy<'py>(py: Python<'py>, m: &Matrix4<f64>) -> Bound<'py, PyAny> {
    let rows: Vec<f64> = (0..4).flat_map(|r| (0..4).map(move |c| m[(r, c)])).collect();
    vec_to_numpy(py, rows, &[4, 4]).expect("16 values make a 4x4 array")
}

/// A 3x3 matrix as a `float64[3, 3]` array.
pub fn matrix3_to_numpy<'py>(py: Python<'py>, m: &Matrix3<f64>) -> Bound<'py, PyAny> {
    let rows: Vec<f64> = (0..3).flat_map(|r| (0..3).map(move |c| m[(r, c)])).collect();
    vec_to_numpy(py, rows, &[3, 3]).expect("9 values make a 3x3 array")
}

/// Points as a `float64[N, 3]` array.
pub fn points_to_numpy(py: Python<'_>, points: impl IntoIterator<Item = [f64; 3]>) -> Bound<'_, PyAny> {
    let flat: Vec<f64> = points.into_iter().flatten().collect();
    let n = flat.len() / 3;
    vec_to_numpy(py, flat, &[n, 3]).expect("3 values per point")
}

/// Three numbers as a `float64[3]` array.
pub fn triple_to_numpy(py: Python<'_>, v: [f64; 3]) -> Bound<'_, PyAny> {
    vec_to_numpy(py, v.to_vec(), &[3]).expect("3 values")
}
