//! marus-python: the `marus` Python package (pyo3 + the `numpy` crate, built with maturin): the
//! compounding engine, PLUS sequence/volume I/O, volume comparison and the vision pipeline, numpy in
//! and numpy out.
//!
//! ```text
//!  python/marus/__init__.py  re-exports  marus._marus  (this crate, a cdylib)
//!    read_sequence -> Sweep ---- compound(frames, reference_from_image, ...) ----> Volume
//!    compound_plus(sequence, PLUS config) -----------------------------------> Volume  (= marus compound --config)
//!    Compounder(extent=...).add_frame / set_segment_correction / snapshot --> Volume
//!    read_volume / Volume.write (.mha, .nrrd)          compare(a, b) -> Comparison
//!    segment(frames) -> (masks, confidence)   isosurface(volume) -> (vertices, faces), a .vtk/.stl/.ply mesh
//!    plan(rgb, depth, ir, intrinsics) -> Plan   register_markers -> Registration   calibrate_points -> Calibration
//!    study_jobs / run_study_job / write_study_results: the jobs of a study for marus.study (local or Dask)
//! ```
//!
//! Rules at this boundary: errors are converted once (`errors`); arguments are checked and borrowed
//! (`arrays`, a `ValueError` naming the argument); the GIL is released (`Python::detach`) for every
//! file read/write, compounding, comparison and pipeline run; results move into numpy without copies.
//! The only crate of the workspace that depends on pyo3, and it holds no algorithm of its own: every
//! call goes to the engine or the pipeline (`compound` and `compound_plus` are
//! `marus_engine::compound::compound_job`, as `marus compound`). `python/Cargo.toml` declares only an
//! rlib (maturin builds the cdylib), so `cargo test --workspace` links nothing against libpython.

// The engine's error enums carry paths and messages (over 128 bytes); they are the rare path and are
// converted once, at this boundary, so their size does not matter here.
#![allow(clippy::result_large_err)]

mod arrays;
mod comparison;
mod compounding;
mod errors;
mod pipeline;
mod study;
mod sweep;
mod vessel;
mod volume;

use pyo3::prelude::*;

/// The native half of the `marus` package; import `marus`, not this.
#[pymodule]
fn _marus(m: &Bound<'_, PyModule>) -> PyResult<()> {
    errors::register(m)?;
    m.add_class::<volume::PyVolume>()?;
    m.add_class::<sweep::Sweep>()?;
    m.add_class::<compounding::PyCompounder>()?;
    m.add_class::<comparison::PyComparison>()?;
    m.add_class::<pipeline::Plan>()?;
    m.add_class::<pipeline::PyRegistration>()?;
    m.add_class::<pipeline::Calibration>()?;
    m.add_function(wrap_pyfunction!(volume::read_volume, m)?)?;
    m.add_function(wrap_pyfunction!(vessel::isosurface, m)?)?;
    m.add_function(wrap_pyfunction!(vessel::segment, m)?)?;
    m.add_function(wrap_pyfunction!(sweep::read_sequence, m)?)?;
    m.add_function(wrap_pyfunction!(compounding::compound, m)?)?;
    m.add_function(wrap_pyfunction!(compounding::compound_plus, m)?)?;
    m.add_function(wrap_pyfunction!(comparison::compare, m)?)?;
    m.add_function(wrap_pyfunction!(pipeline::plan, m)?)?;
    m.add_function(wrap_pyfunction!(pipeline::register_markers, m)?)?;
    m.add_function(wrap_pyfunction!(pipeline::calibrate_points, m)?)?;
    m.add_function(wrap_pyfunction!(pipeline::synthetic_frame, m)?)?;
    m.add_function(wrap_pyfunction!(study::study_jobs, m)?)?;
    m.add_function(wrap_pyfunction!(study::run_study_job, m)?)?;
    m.add_function(wrap_pyfunction!(study::write_study_results, m)?)?;
    m.add("__version__", env!("CARGO_PKG_VERSION"))?;
    Ok(())
}
