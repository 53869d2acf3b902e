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
//! - [`io`]: PLUS sequences and configs, MetaImage/NRRD volumes, the PLUS transform repository.

pub mod backend;
pub mod compound;
pub mod cpu;
pub mod frame;
pub mod geometry;
pub mod gpu;
pub mod image;
pub mod io;
pub mod layout;
pub mod spaces;
pub mod volume;

pub use frame::{SegmentId, TrackedFrame};
pub use geometry::{GeometryError, VolumeGeometry};
pub use image::{GrayImage, ImageError};
pub use volume::Volume;

pub use backend::{BackendInfo, BackendKind};
pub use compound::{
    BackendChoice, CompoundConfig, CompoundError, CompoundResult, CompoundStats, Compounder, CompounderOptions,
    Compounding, FrameOutcome, GeometrySpec, HoleFillingElement, Method, PixelMask, compound,
};
