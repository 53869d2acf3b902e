//! PLUS tracked-frame sequences in MetaImage files (`.igs.mha`, `.mha`, `.mhd` + `.raw`/`.zraw`):
//! reading (with the conversion to PLUS's in-memory orientation and to u8) and writing the way
//! IGSIO's `vtkIGSIOMetaImageSequenceIO` writes them.
//!
//! ```text
//!  DimSize = W H N, Kinds = domain domain list    N frames of W x H pixels, frame 0 first
//!  Seq_Frame0007_ProbeToTrackerTransform = 16 numbers, row-major   (PLUS ProbeToTracker = marus tracker_from_probe)
//!  Seq_Frame0007_ProbeToTrackerTransformStatus = OK | INVALID | ...
//!  Seq_Frame0007_Timestamp = 215.19   Seq_Frame0007_ImageStatus = OK   Seq_Frame0007_<Custom> = text
//! ```
//!
//! Parts: `read` (the layout and per-frame fields with IGSIO's rules, pixel conversion; also the
//! builder behind PLUS's NRRD sequences) and `write` (IGSIO's key order, padding and compression).

mod read;
mod write;

pub(crate) use read::{DataSpec, build_sequence};
pub use read::{parse_sequence_from_bytes, read_sequence};
pub use write::write_sequence;

use std::path::PathBuf;

use nalgebra::Matrix4;

use crate::image::GrayImage;
use crate::io::element::PixelConversion;
use crate::io::orientation::{UsImageOrientation, UsImageType};
use crate::io::text::eq_ignore_case;
use crate::io::transforms::{ToolStatus, TransformError, TransformName};

/// A per-frame transform of a sequence (`Seq_FrameNNNN_<From>To<To>Transform`).
#[derive(Debug, Clone, PartialEq)]
pub struct NamedTransform {
    /// `From`/`To` as PLUS names them.
    pub name: TransformName,
    /// The 4x4 matrix as written (row-major in the file). PLUS `FromToTo` = marus `to_from_from`.
    pub matrix: Matrix4<f64>,
    /// The `...TransformStatus` field; `None` when the file has none (files from before PLUS 2.0).
    pub status: Option<ToolStatus>,
}

impl NamedTransform {
    /// A transform from a PLUS name such as `"ProbeToTracker"` (a trailing `Transform` is allowed).
    pub fn new(name: &str, matrix: Matrix4<f64>, status: ToolStatus) -> Result<Self, TransformError> {
        Ok(Self {
            name: TransformName::parse(name)?,
            matrix,
            status: Some(status),
        })
    }

    /// Valid unless the file gives a status other than OK. A missing status counts as OK, as in
    /// the files written before PLUS had per-transform statuses (PLUS 2.x itself would skip the frame).
    pub fn is_valid(&self) -> bool {
        self.status.is_none_or(ToolStatus::is_ok)
    }

    /// The field name in the file: `<From>To<To>Transform`.
    pub fn field_name(&self) -> String {
        format!("{}Transform", self.name)
    }
}

/// One frame of a sequence.
#[derive(Debug, Clone, PartialEq)]
pub struct SequenceFrame {
    /// The image in PLUS's in-memory orientation ([`Sequence::orientation`]); `None` when the frame's
    /// `ImageStatus` is not OK or the sequence holds no image data (tracking only).
    pub image: Option<GrayImage>,
    /// `Timestamp`, seconds.
    pub timestamp_s: Option<f64>,
    /// Whether `ImageStatus` was OK (or absent).
    pub image_status_ok: bool,
    /// The `...Transform` fields with their statuses, in file order.
    pub transforms: Vec<NamedTransform>,
    /// Every other per-frame field (e.g. `SegmentId`, `FrameNumber`), in file order.
    pub fields: Vec<(String, String)>,
}

impl SequenceFrame {
    /// A frame with an image (or none) and a timestamp.
    pub fn new(image: Option<GrayImage>, timestamp_s: Option<f64>) -> Self {
        Self {
            image_status_ok: image.is_some(),
            image,
            timestamp_s,
            transforms: Vec::new(),
            fields: Vec::new(),
        }
    }

    /// Adds a transform (builder style).
    #[must_use]
    pub fn with_transform(mut self, transform: NamedTransform) -> Self {
        self.transforms.push(transform);
        self
    }

    /// Adds a custom field (builder style).
    #[must_use]
    pub fn with_field(mut self, name: &str, value: &str) -> Self {
        self.fields.push((name.to_string(), value.to_string()));
        self
    }

    /// The custom field `name` (case-insensitive).
    pub fn field(&self, name: &str) -> Option<&str> {
        self.fields
            .iter()
            .rev()
            .find(|(k, _)| eq_ignore_case(k, name))
            .map(|(_, v)| v.as_str())
    }

    /// The transform with this PLUS name (`"ProbeToTracker"`).
    pub fn transform(&self, name: &str) -> Option<&NamedTransform> {
        let name = TransformName::parse(name).ok()?;
        self.transforms.iter().find(|t| t.name == name)
    }
}

/// A tracked-frame sequence.
#[derive(Debug, Clone, PartialEq)]
pub struct Sequence {
    /// The frames, in file order.
    pub frames: Vec<SequenceFrame>,
    /// Width and height of every image; `[0, 0]` for a tracking-only sequence.
    pub image_size: [u32; 2],
    /// `UltrasoundImageOrientation` in the file.
    pub orientation_on_disk: UsImageOrientation,
    /// The orientation of [`SequenceFrame::image`]: MF for B-mode (what the engine expects), FM for RF
    /// data, as PLUS keeps them in memory.
    pub orientation: UsImageOrientation,
    /// `UltrasoundImageType` (B-mode when absent).
    pub image_type: UsImageType,
    /// Set when the file's pixels were not single-channel u8 and were converted.
    pub conversion: Option<PixelConversion>,
    /// The non-frame header fields in file order (`ObjectType`, `DimSize`, ..., custom fields).
    pub header: Vec<(String, String)>,
    /// The file it was read from (empty for sequences built in memory).
    pub source: PathBuf,
    /// What PLUS would have warned about while reading.
    pub warnings: Vec<String>,
}

impl Sequence {
    /// An empty B-mode sequence of `image_size` frames, in MF orientation, to be filled by a recorder.
    pub fn new(image_size: [u32; 2]) -> Self {
        Self {
            frames: Vec::new(),
            image_size,
            orientation_on_disk: UsImageOrientation::Mf,
            orientation: UsImageOrientation::Mf,
            image_type: UsImageType::Brightness,
            conversion: None,
            header: Vec::new(),
            source: PathBuf::new(),
            warnings: Vec::new(),
        }
    }

    /// The header field `key` (case-insensitive, last occurrence).
    pub fn header_field(&self, key: &str) -> Option<&str> {
        self.header
            .iter()
            .rev()
            .find(|(k, _)| eq_ignore_case(k, key))
            .map(|(_, v)| v.as_str())
    }
}

fn ends_with_ignore_case(s: &str, suffix: &str) -> bool {
    s.len() > suffix.len()
        && s.is_char_boundary(s.len() - suffix.len())
        && eq_ignore_case(&s[s.len() - suffix.len()..], suffix)
}
