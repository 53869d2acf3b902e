//! The engine's file formats: PLUS sequence metafiles, 3D volumes (MetaImage, NRRD), PLUS XML
//! configurations, PLUS's transform repository, and surface meshes (VTK, STL, PLY).
//!
//! ```text
//!  SpinePhantomFreehand.igs.mha --read_sequence--> Sequence (frames: u8 MF images + named transforms)
//!  PlusDeviceSet_*.xml ---------read_plus_config--> PlusConfig (CoordinateDefinitions + VolumeReconstruction)
//!  Sequence + PlusConfig --frames_from_sequence("ImageToReference")--> Vec<TrackedFrame> (reference_from_image)
//!  Volume <--read_volume / write_volume--> .mha | .mhd+.raw/.zraw | .nrrd | .nhdr   (ITK's LPS geometry)
//! ```
//!
//! The public API:
//! - [`read_sequence`] (`.mha`, `.mhd`, and PLUS's `.igs.nrrd`) / [`parse_sequence_from_bytes`] /
//!   [`parse_nrrd_sequence_from_bytes`] -> [`Sequence`] of [`SequenceFrame`]s, each with
//!   an optional [`GrayImage`](crate::GrayImage) (converted to PLUS's in-memory orientation and to u8,
//!   see [`Sequence::conversion`]), [`NamedTransform`]s with their [`ToolStatus`], timestamp,
//!   `ImageStatus` and every other per-frame field. [`write_sequence`] writes a sequence the way
//!   IGSIO writes it (readable by PLUS, 3D Slicer's Sequences module).
//! - [`read_volume`], [`read_volume_with_info`] (u8, with what was converted), [`read_scalar_volume`]
//!   (f64 voxels, e.g. PLUS float reference volumes), [`write_volume`], [`write_scalar_volume`]:
//!   the format follows the extension.
//! - [`read_plus_config`] / [`parse_plus_config_from_bytes`] -> [`PlusConfig`] with
//!   [`ConfigTransform`]s and [`PlusReconstructionConfig`] (all of `vtkIGSIOVolumeReconstructor`'s keys).
//! - [`TransformRepository`], [`TransformName`]: PLUS's transform graph (`AToB` is marus `b_from_a`).
//! - [`frames_from_sequence`] -> [`TrackedFrame`](crate::TrackedFrame)s for the compounding engine.
//! - [`write_mesh`]: a [`Mesh`](crate::surface::Mesh) as `.vtk`, `.stl` or `.ply`.
//! - Errors: one [`IoError`] naming the file and the problem; [`ReadLimits`] caps every allocation
//!   that a header could ask for, and every length is checked against the file before allocating.
//!
//! Conventions at this boundary: PLUS matrices are row-major in files and map points of `From` to
//! `To`, so `ProbeToTracker` is marus `tracker_from_probe`; image pixel `(column, row)` maps through
//! `ImageToReference` to millimetres in the reference space.
//!
//! Where these readers decide something PLUS does not, or differ from it on purpose:
//! - a sequence without `UltrasoundImageOrientation` is taken as MF with a warning (IGSIO's NRRD
//!   reader does the same; its MetaImage reader fails); an unknown value, or a pair IGSIO has no
//!   flip rule for (e.g. `MNA` -> MF, `FM` B-mode -> MF), is an error, as in PLUS;
//! - a per-frame transform without a `...TransformStatus` counts as OK (files from before PLUS 2.0);
//! - a transform whose status is OK but whose matrix is NaN, not affine or singular is an error naming
//!   the frame and field; with any other status it only makes the frame invalid;
//! - numbers that do not parse are errors (PLUS would read a prefix or keep a default);
//! - `AnatomicalOrientation` and `CenterOfRotation` are kept in the header but do not change the
//!   geometry (ITK also takes the direction from `TransformMatrix`);
//! - not read: `ElementDataFile = LIST` or slice-file patterns, `BinaryData = False`, NRRD `bzip2`
//!   and `hex` encodings, 3D frames in sequences, 4D volumes (all give [`IoError::Unsupported`]).

mod deflate;
mod element;
mod error;
mod frames;
mod mesh_files;
mod metaio;
mod nrrd;
mod orientation;
mod plus_config;
mod sequence;
mod text;
mod transforms;
mod volume_files;

pub use element::{ElementType, PixelConversion};
pub use error::IoError;
pub use frames::{frames_from_sequence, repository_from_config};
pub use mesh_files::{MeshFormat, write_mesh};
pub use nrrd::parse_nrrd_sequence_from_bytes;
pub use orientation::{UsImageOrientation, UsImageType};
pub use plus_config::{
    CompoundingMode, CompoundingModeSource, ConfigTransform, HoleFillingType, Interpolation, Optimization,
    PlusConfig, PlusHoleFillingElement, PlusReconstructionConfig, UnrecognizedValue,
    parse_plus_config_from_bytes, read_plus_config, read_plus_config_with_limits,
};
pub use sequence::{
    NamedTransform, Sequence, SequenceFrame, parse_sequence_from_bytes, read_sequence, write_sequence,
};
pub use transforms::{
    ChainLink, ComposedTransform, StoredTransform, ToolStatus, TransformError, TransformName,
    TransformOrigin, TransformRepository,
};
pub use volume_files::{
    ScalarVolume, VolumeInfo, VolumeWriteOptions, parse_metaimage_volume_from_bytes,
    parse_nrrd_volume_from_bytes, read_scalar_volume, read_volume, read_volume_with_info,
    write_scalar_volume, write_volume,
};

use std::path::Path;

/// Caps on what a file may make the readers allocate. Every size a header announces is checked
/// against these (and against the bytes actually in the file) before any allocation.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct ReadLimits {
    /// Decoded pixel/voxel data of one file, bytes (default 4 GiB).
    pub max_bytes: u64,
    /// Text header of a MetaImage/NRRD file, bytes (default 1 GiB: a one-hour 50 fps recording
    /// has a header of about 200 MB).
    pub max_header_bytes: u64,
    /// Frames of a sequence (default 5 million).
    pub max_frames: u64,
    /// A PLUS XML configuration, bytes (default 64 MiB).
    pub max_config_bytes: u64,
    /// XML nesting depth (default 256).
    pub max_xml_depth: usize,
}

impl Default for ReadLimits {
    fn default() -> Self {
        Self {
            max_bytes: 4 << 30,
            max_header_bytes: 1 << 30,
            max_frames: 5_000_000,
            max_config_bytes: 64 << 20,
            max_xml_depth: 256,
        }
    }
}

/// Checks a byte count announced by a header against `limits.max_bytes`.
pub(crate) fn checked_bytes(
    path: &Path,
    what: &str,
    bytes: u128,
    limits: &ReadLimits,
) -> Result<u64, IoError> {
    if bytes > u128::from(limits.max_bytes) {
        return Err(IoError::TooLarge {
            path: path.to_path_buf(),
            what: what.to_string(),
            needed_bytes: bytes,
            cap_bytes: u128::from(limits.max_bytes),
        });
    }
    // max_bytes is a u64, so this cannot fail after the check above.
    Ok(u64::try_from(bytes).unwrap_or(u64::MAX))
}
