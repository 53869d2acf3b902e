//! `marus.compare`: the engine's overlap-aware comparison (`marus_engine::compare`) of two `Volume`s,
//! read straight from their numpy arrays (no copy), with the GIL released.

use marus_engine::compare::{CompareGrid, CompareOptions, Comparison as EngineComparison, Resampling};
use pyo3::prelude::*;
use pyo3::types::PyDict;

use crate::errors::{Error, config_err};
use crate::volume::PyVolume;

/// The result of `compare`: coverage of each volume on the common grid and, over the voxels both
/// cover, the error metrics (None where undefined: no overlap, or NCC of a constant volume).
#[pyclass(name = "Comparison", module = "marus", frozen)]
pub struct PyComparison {
    inner: EngineComparison,
    names: (String, String),
}

fn metric(c: &EngineComparison, f: impl Fn(&marus_engine::compare::OverlapMetrics) -> f64) -> Option<f64> {
    c.metrics.as_ref().map(f)
}

#[pymethods]
impl PyComparison {
    /// Mean absolute difference over the overlap (grey levels).
    #[getter]
    fn mae(&self) -> Option<f64> {
        metric(&self.inner, |m| m.mae)
    }

    /// Root mean square difference over the overlap.
    #[getter]
    fn rmse(&self) -> Option<f64> {
        metric(&self.inner, |m| m.rmse)
    }

    /// Mean of `a - b` over the overlap.
    #[getter]
    fn bias(&self) -> Option<f64> {
        metric(&self.inner, |m| m.bias)
    }

    /// Largest `|a - b|` over the overlap.
    #[getter]
    fn max_abs_difference(&self) -> Option<f64> {
        metric(&self.inner, |m| m.max_abs_difference)
    }

    /// Normalised cross-correlation (Pearson) over the overlap; None when either side is constant.
    #[getter]
    fn ncc(&self) -> Option<f64> {
        self.inner.metrics.as_ref().and_then(|m| m.ncc)
    }

    /// Fraction of the overlap with `|a - b| <= tolerance`.
    #[getter]
    fn within_tolerance(&self) -> Option<f64> {
        metric(&self.inner, |m| m.within_tolerance)
    }

    /// Fraction of the grid voxels inside both boxes (covered or not) with `|a - b| <= tolerance`
    /// (PLUS's regression check).
    #[getter]
    fn within_tolerance_all(&self) -> f64 {
        self.inner.within_tolerance_all
    }

    /// The tolerance, grey levels.
    #[getter]
    fn tolerance(&self) -> f64 {
        self.inner.tolerance
    }

    /// Fraction of the grid `a` covers.
    #[getter]
    fn coverage_a(&self) -> f64 {
        self.inner.coverage_first
    }

    /// Fraction of the grid `b` covers.
    #[getter]
    fn coverage_b(&self) -> f64 {
        self.inner.coverage_second
    }

    /// Grid voxels `a` covers.
    #[getter]
    fn covered_a(&self) -> u64 {
        self.inner.covered_first
    }

    /// Grid voxels `b` covers.
    #[getter]
    fn covered_b(&self) -> u64 {
        self.inner.covered_second
    }

    /// Grid voxels both cover.
    #[getter]
    fn overlap(&self) -> u64 {
        self.inner.overlap
    }

    /// Grid voxels either covers.
    #[getter]
    fn union(&self) -> u64 {
        self.inner.union
    }

    /// Grid voxels.
    #[getter]
    fn voxels(&self) -> u64 {
        self.inner.voxels
    }

    /// Grid voxels inside both volumes' boxes.
    #[getter]
    fn inside_both(&self) -> u64 {
        self.inner.inside_both
    }

    /// Dice coefficient of the two coverages.
    #[getter]
    fn dice(&self) -> f64 {
        self.inner.dice
    }

    /// Jaccard index (overlap / union) of the two coverages.
    #[getter]
    fn jaccard(&self) -> f64 {
        self.inner.jaccard
    }

    /// Mean of `a` over the overlap.
    #[getter]
    fn mean_a(&self) -> Option<f64> {
        metric(&self.inner, |m| m.mean_first)
    }

    /// Mean of `b` over the overlap.
    #[getter]
    fn mean_b(&self) -> Option<f64> {
        metric(&self.inner, |m| m.mean_second)
    }

    /// Every value above as a dict (for pandas: `pd.DataFrame([c.as_dict() for c in comparisons])`).
    fn as_dict<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyDict>> {
        let d = PyDict::new(py);
        d.set_item("mae", self.mae())?;
        d.set_item("rmse", self.rmse())?;
        d.set_item("bias", self.bias())?;
        d.set_item("max_abs_difference", self.max_abs_difference())?;
        d.set_item("ncc", self.ncc())?;
        d.set_item("within_tolerance", self.within_tolerance())?;
        d.set_item("within_tolerance_all", self.within_tolerance_all())?;
        d.set_item("tolerance", self.tolerance())?;
        d.set_item("coverage_a", self.coverage_a())?;
        d.set_item("coverage_b", self.coverage_b())?;
        d.set_item("covered_a", self.covered_a())?;
        d.set_item("covered_b", self.covered_b())?;
        d.set_item("overlap", self.overlap())?;
        d.set_item("union", self.union())?;
        d.set_item("voxels", self.voxels())?;
        d.set_item("inside_both", self.inside_both())?;
        d.set_item("dice", self.dice())?;
        d.set_item("jaccard", self.jaccard())?;
        d.set_item("mean_a", self.mean_a())?;
        d.set_item("mean_b", self.mean_b())?;
        Ok(d)
    }

    /// The metrics as an aligned plain-text table (also what `str(comparison)` gives).
    fn table(&self) -> String {
        self.inner.table(&self.names.0, &self.names.1)
    }

    fn __str__(&self) -> String {
        self.table()
    }

    fn __repr__(&self) -> String {
        let f = |v: Option<f64>| v.map_or_else(|| "None".to_string(), |v| format!("{v:.4}"));
        format!(
            "Comparison(mae={}, rmse={}, ncc={}, within_tolerance={}, overlap={}, coverage_a={:.4}, coverage_b={:.4})",
            f(self.mae()),
            f(self.rmse()),
            f(self.ncc()),
            f(self.within_tolerance()),
            self.inner.overlap,
            self.inner.coverage_first,
            self.inner.coverage_second
        )
    }
}

/// Resamples both volumes onto one grid (`"a"`: a's lattice, `"b"`: b's, or any `Volume` whose lattice
/// is used) and measures their agreement where both have data (values > `background`): MAE, RMSE,
/// bias, max difference, normalised cross-correlation, fraction within `tolerance` grey levels, and
/// the coverage of each. `resampling` `"linear"` (trilinear, never blending data with background) or
/// `"nearest"`; a volume already on the grid is read without interpolation. `names` label the table.
#[pyfunction]
#[pyo3(signature = (a, b, *, grid = None, resampling = "linear", tolerance = 2.0, background = 0.0, names = None))]
pub fn compare(
    py: Python<'_>,
    a: &Bound<'_, PyVolume>,
    b: &Bound<'_, PyVolume>,
    grid: Option<&Bound<'_, PyAny>>,
    resampling: &str,
    tolerance: f64,
    background: f64,
    names: Option<(String, String)>,
) -> PyResult<PyComparison> {
    let grid = match grid.filter(|g| !g.is_none()) {
        None => CompareGrid::First,
        Some(g) => {
            if let Ok(volume) = g.cast::<PyVolume>() {
                CompareGrid::Explicit(volume.get().geometry().clone())
            } else {
                match g.extract::<String>().as_deref() {
                    Ok("a") => CompareGrid::First,
                    Ok("b") => CompareGrid::Second,
                    _ => {
                        return Err(config_err(
                            "grid: expected \"a\", \"b\" or a Volume whose lattice to use",
                        ));
                    }
                }
            }
        }
    };
    let resampling = Resampling::parse(resampling).ok_or_else(|| {
        config_err(format!(
            "resampling='{resampling}': expected 'linear' or 'nearest'"
        ))
    })?;
    let options = CompareOptions {
        grid,
        resampling,
        tolerance,
        background,
    };
    let (a, b) = (a.get(), b.get());
    let (borrowed_a, borrowed_b) = (a.borrow(py)?, b.borrow(py)?);
    let (view_a, view_b) = (a.view(&borrowed_a), b.view(&borrowed_b));
    let inner = py
        .detach(|| marus_engine::compare::compare(view_a, view_b, &options))
        .map_err(|e| PyErr::from(Error::from(e)))?;
    Ok(PyComparison {
        inner,
        names: names.unwrap_or_else(|| ("a".into(), "b".into())),
    })
}
