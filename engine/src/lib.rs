//! marus-engine: turns tracked 2D B-mode frames into a 3D voxel volume.
//!
//! ```text
//!  image (px) --reference_from_image (affine, mm/px inside)--> reference (mm) --volume_from_reference--> volume (voxel index)
//! ```
//!
//! The engine is used three ways: embedded in the sweep controller (frames arrive live), by the offline
//! `marus compound` CLI, and from Python. The layers:
//! - [`spaces`]: the coordinate spaces and the `a_from_b` naming rule;
//! - [`image`], [`frame`]: the input (a u8 B-mode image plus its pose and bookkeeping);
//! - [`geometry`], [`volume`]: the output lattice and the voxels on it;
//! - [`io`]: PLUS sequences and configs, MetaImage/NRRD volumes, the PLUS transform repository;
//! - [`compare`]: overlap-aware agreement of two volumes on a common grid (MAE, RMSE, NCC, coverage);
//! - [`surface`]: the closed isosurface mesh of a volume (a vessel's label volume), and its topology checks;
//! - [`compound`]: the compounding engine ([`Compounder`], [`compound()`]), PLUS-exact, on the GPU
//!   ([`gpu`], WGSL kernels of `marus-shaders`) or the CPU ([`cpu`], the kernels' rayon mirrors), with the
//!   shared kernel structs in [`layout`] and the backend switch in [`backend`].
//!
//! # Compounding API, for its three users
//!
//! **Offline (the `marus compound` CLI)**: read frames, then one call:
//! ```no_run
//! # use marus_engine::compound::*;
//! # fn demo(frames: &[marus_engine::TrackedFrame]) -> Result<(), CompoundError> {
//! let config = CompoundConfig { method: Method::Linear, ..CompoundConfig::default() };
//! let spec = GeometrySpec::Auto { spacing_mm: [0.5; 3], recompute_spacing_z: false };
//! let result = compound(frames, &spec, &config, &CompounderOptions::default(), |done, total| {
//!     eprintln!("{done}/{total}");
//! })?;
//! println!("{} on {}", result.volume.geometry.dims[0], result.backend);
//! # Ok(()) }
//! ```
//! A PLUS `VolumeReconstruction` element converts with `CompoundConfig::from_plus` and
//! `compound::plus_geometry`.
//!
//! **Live (the sweep controller, 50 fps)**: a [`Compounder`] on a fixed box; `add_frame` as frames
//! arrive (each image is uploaded once and kept), `snapshot()` for the live view (hole-filled if
//! configured), and after a re-registration `set_segment_correction(segment, reference_from_segment)`:
//! the next snapshot re-compounds every kept frame with the corrected poses, without re-uploading.
//! ```no_run
//! # use marus_engine::compound::*;
//! # fn demo(geometry: marus_engine::VolumeGeometry, frame: &marus_engine::TrackedFrame) -> Result<(), CompoundError> {
//! let mut live = Compounder::new(geometry, CompoundConfig::default(), CompounderOptions::default())?;
//! live.add_frame(frame)?;
//! let view = live.snapshot()?;
//! live.set_segment_correction(1, nalgebra::Isometry3::identity());
//! # Ok(()) }
//! ```
//!
//! **Python**: the binding wraps the same [`Compounder`]: a frame is `(numpy u8 HxW, 4x4 float64
//! reference_from_image, segment)` -> [`TrackedFrame`]; `snapshot()` returns `Volume::voxels` as a
//! `(nz, ny, nx)` u8 array plus origin/spacing; errors map from [`CompoundError`] once at the boundary.
//!
//! [`compound`]: mod@compound

pub mod backend;
pub mod compare;
pub mod compound;
pub mod cpu;
pub mod frame;
pub mod geometry;
pub mod gpu;
pub mod image;
pub mod io;
pub mod layout;
pub mod spaces;
pub mod surface;
pub mod volume;

pub use frame::{SegmentId, TrackedFrame};
pub use geometry::{GeometryError, VolumeGeometry};
pub use image::{GrayImage, ImageError};
pub use volume::Volume;

pub use backend::{BackendInfo, BackendKind};
pub use compound::{
    Accumulation, BackendChoice, CompoundConfig, CompoundError, CompoundResult, CompoundStats, Compounder,
    CompounderOptions, Compounding, FrameOutcome, GeometrySpec, HoleFillingElement, Method, PixelMask,
    compound,
};
