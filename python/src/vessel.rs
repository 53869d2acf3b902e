//! The vessel from Python: `marus.segment` finds the lumen in B-mode frames (the classical segmenter of
//! `marus_pipeline::vessel`, with its temporal consistency over the frames in order), and
//! `marus.isosurface` gives the closed surface of a volume (a vessel's label or probability volume) as
//! numpy vertices and faces, optionally written as a mesh file 3D Slicer and `ParaView` open.
//!
//! ```text
//!  frames uint8[n, h, w] --LumenSegmenter::segment, frame by frame--> masks uint8[n, h, w] (255 = lumen),
//!                                                                     confidence float64[n]
//!  Volume (uint8) --marus_engine::surface::isosurface(level)--> vertices float64[n, 3] (reference mm)
//!                                                              faces    uint32[m, 3]  (outward, counter-clockwise)
//!                  --path=...vtk|.stl|.ply--> marus_engine::io::write_mesh
//! ```

use std::path::PathBuf;

use marus_engine::GrayImage;
use marus_engine::io::write_mesh;
use marus_engine::surface::isosurface as engine_isosurface;
use marus_pipeline::vessel::{LumenSegmenter, SegmenterParams};
use numpy::PyUntypedArrayMethods;
use numpy::ndarray::Ix3;
use pyo3::prelude::*;

use crate::arrays::{self, bad_argument};
use crate::errors::{config_err, pipeline_err, py_err};
use crate::volume::{Borrowed, PyVolume};

/// The lumen in each of `frames` (`uint8[n, h, w]`, B-mode, rows = depth; in order, as the temporal
/// consistency assumes one sweep), with `pixel_mm` = (column, row) pixel size in mm: `(masks, confidence)`,
/// `uint8[n, h, w]` with 255 in the lumen and `float64[n]` in 0-1 (0: no lumen found).
#[pyfunction]
#[pyo3(signature = (frames, *, pixel_mm))]
pub fn segment<'py>(
    py: Python<'py>,
    frames: &Bound<'py, PyAny>,
    pixel_mm: &Bound<'py, PyAny>,
) -> PyResult<(Bound<'py, PyAny>, Bound<'py, PyAny>)> {
    const EXPECTED: &str = "a uint8 array of shape (n, h, w)";
    let pixel_mm = arrays::pair("pixel_mm", pixel_mm)?;
    let array: numpy::PyReadonlyArray<'_, u8, Ix3> = arrays::exact("frames", frames, EXPECTED)?;
    let [n, h, w] = [array.shape()[0], array.shape()[1], array.shape()[2]];
    let (Ok(width), Ok(height)) = (u32::try_from(w), u32::try_from(h)) else {
        return Err(bad_argument("frames", "frames whose sides fit 32 bits", frames));
    };
    let pixels = arrays::values(&array).to_vec();
    drop(array);
    let mut segmenter =
        LumenSegmenter::new(SegmenterParams::default(), pixel_mm).map_err(|e| pipeline_err(&e))?;
    let (masks, confidence) = py
        .detach(move || {
            let mut masks = Vec::with_capacity(pixels.len());
            let mut confidence = Vec::with_capacity(n);
            for frame in pixels.chunks_exact((w * h).max(1)).take(n) {
                let image = GrayImage::new(width, height, frame.to_vec()).map_err(|e| e.to_string())?;
                let found = segmenter.segment(&image);
                masks.extend_from_slice(found.mask.pixels());
                confidence.push(found.confidence);
            }
            Ok::<_, String>((masks, confidence))
        })
        .map_err(|e| config_err(format!("frames: {e}")))?;
    Ok((
        arrays::vec_to_numpy(py, masks, &[n, h, w])?,
        arrays::vec_to_numpy(py, confidence, &[n])?,
    ))
}

/// The surface where `volume` crosses `level` (inside: above it; beyond the border counts as 0, so the
/// surface is closed), as `(vertices, faces)`: `float64[n, 3]` reference mm and `uint32[m, 3]` vertex
/// indices wound counter-clockwise seen from outside. With `path` (`.vtk`, `.stl` or `.ply`), also
/// writes it there.
#[pyfunction]
#[pyo3(signature = (volume, *, level = 127.5, path = None))]
pub fn isosurface<'py>(
    py: Python<'py>,
    volume: &PyVolume,
    level: f64,
    path: Option<PathBuf>,
) -> PyResult<(Bound<'py, PyAny>, Bound<'py, PyAny>)> {
    if !level.is_finite() {
        return Err(config_err(format!("level {level}: must be a finite grey value")));
    }
    let borrowed = volume.borrow(py)?;
    let Borrowed::U8(array) = &borrowed else {
        return Err(config_err(
            "isosurface needs a uint8 volume (a label or probability volume, 0-255)",
        ));
    };
    let owned = marus_engine::Volume {
        geometry: volume.geometry().clone(),
        voxels: arrays::values(array).to_vec(),
    };
    drop(borrowed);
    let mesh = py
        .detach(move || {
            let mesh = engine_isosurface(&owned, level);
            match &path {
                Some(path) => write_mesh(path, &mesh, "marus isosurface").map(|()| mesh),
                None => Ok(mesh),
            }
        })
        .map_err(py_err)?;
    let n = mesh.vertices_mm.len();
    let m = mesh.triangles.len();
    let vertices = arrays::vec_to_numpy(
        py,
        mesh.vertices_mm.into_iter().flatten().collect::<Vec<f64>>(),
        &[n, 3],
    )?;
    let faces = arrays::vec_to_numpy(
        py,
        mesh.triangles.into_iter().flatten().collect::<Vec<u32>>(),
        &[m, 3],
    )?;
    Ok((vertices, faces))
}
