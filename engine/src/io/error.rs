//! The one error type of the file readers and writers: every variant names the file and the problem.

use std::path::PathBuf;

use crate::geometry::GeometryError;
use crate::io::transforms::TransformError;

/// Why a sequence, volume or configuration could not be read or written.
///
/// Every variant carries the path of the file (for byte-slice entry points, the name the caller
/// gave), so a message can be shown to a user as it is.
#[derive(Debug, thiserror::Error)]
pub enum IoError {
    /// The operating system refused to open, read or write the file.
    #[error("{}: {source}", path.display())]
    Io {
        /// The file.
        path: PathBuf,
        /// What the OS said.
        #[source]
        source: std::io::Error,
    },
    /// The file ends before the data the header announces.
    #[error("{}: truncated {what}: expected {expected} bytes, found {found}", path.display())]
    Truncated {
        /// The file.
        path: PathBuf,
        /// Which part is short (pixel data, header, ...).
        what: String,
        /// Bytes the header announces.
        expected: u64,
        /// Bytes actually there.
        found: u64,
    },
    /// The (decompressed) data does not have the size the dimensions announce.
    #[error("{}: {what} holds {found} bytes but the header's dimensions need {expected}", path.display())]
    DataSizeMismatch {
        /// The file.
        path: PathBuf,
        /// Which data.
        what: String,
        /// Bytes the dimensions need.
        expected: u64,
        /// Bytes found (a lower bound when the data holds more than expected).
        found: u64,
    },
    /// `CompressedDataSize` disagrees with the file.
    #[error("{}: CompressedDataSize = {claimed}, but {problem}", path.display())]
    BadCompressedSize {
        /// The file.
        path: PathBuf,
        /// The header's value.
        claimed: String,
        /// What is wrong with it.
        problem: String,
    },
    /// The compressed stream is corrupt.
    #[error("{}: cannot decompress {what}: {problem}", path.display())]
    Decompress {
        /// The file.
        path: PathBuf,
        /// Which data.
        what: String,
        /// What the decoder said.
        problem: String,
    },
    /// An element (pixel component) type the reader does not know.
    #[error("{}: unknown element type {field} = '{value}'", path.display())]
    UnknownElementType {
        /// The file.
        path: PathBuf,
        /// `ElementType` (MetaImage) or `type` (NRRD).
        field: String,
        /// The value found.
        value: String,
    },
    /// A field that must hold numbers does not.
    #[error("{}: {field} = '{value}' is not {expected}", path.display())]
    BadNumber {
        /// The file.
        path: PathBuf,
        /// The field (for per-frame fields: `frame N: <name>`).
        field: String,
        /// The text found.
        value: String,
        /// What was expected ("3 numbers", "a non-negative integer").
        expected: String,
    },
    /// A required header field is missing.
    #[error("{}: missing required field {key}", path.display())]
    MissingKey {
        /// The file.
        path: PathBuf,
        /// The field.
        key: String,
    },
    /// The header is malformed in another way.
    #[error("{}: {problem}", path.display())]
    BadHeader {
        /// The file.
        path: PathBuf,
        /// What is wrong.
        problem: String,
    },
    /// A per-frame transform that claims to be valid is not usable (NaN, infinite, singular, not affine).
    #[error("{}: frame {frame}: {field} {problem}", path.display())]
    BadTransform {
        /// The file.
        path: PathBuf,
        /// Frame index.
        frame: usize,
        /// The field, as written in the file (`ProbeToTrackerTransform`) or in the config.
        field: String,
        /// What is wrong.
        problem: String,
    },
    /// The data would need more memory than [`crate::io::ReadLimits`] allows.
    #[error(
        "{}: {what} would need {needed_bytes} bytes, over the cap of {cap_bytes} bytes (raise ReadLimits to read it)",
        path.display()
    )]
    TooLarge {
        /// The file.
        path: PathBuf,
        /// What would be allocated.
        what: String,
        /// Bytes it would take.
        needed_bytes: u128,
        /// The configured cap.
        cap_bytes: u128,
    },
    /// A valid file using a feature this reader does not implement.
    #[error("{}: unsupported: {what}", path.display())]
    Unsupported {
        /// The file.
        path: PathBuf,
        /// The feature.
        what: String,
    },
    /// An ultrasound image orientation that PLUS cannot convert either.
    #[error(
        "{}: cannot convert images from UltrasoundImageOrientation {from} to {to} (PLUS/IGSIO supports only reordering of rows, columns and slices between the orientations it lists)",
        path.display()
    )]
    UnsupportedOrientation {
        /// The file.
        path: PathBuf,
        /// Orientation on disk.
        from: String,
        /// Orientation wanted in memory.
        to: String,
    },
    /// The transform graph (sequence + config) cannot answer a query, or a transform conflicts.
    #[error("{}: {}{source}", path.display(), frame.map(|f| format!("frame {f}: ")).unwrap_or_default())]
    Transform {
        /// The sequence (or config) file.
        path: PathBuf,
        /// The frame, when the problem is per frame.
        frame: Option<usize>,
        /// The repository's error.
        #[source]
        source: TransformError,
    },
    /// The XML is not well formed.
    #[error("{}: XML error: {problem}", path.display())]
    Xml {
        /// The file.
        path: PathBuf,
        /// What the parser said (with the byte position).
        problem: String,
    },
    /// A configuration attribute has a value that cannot be used.
    #[error("{}: <{element} {attribute}=\"{value}\">: {problem}", path.display())]
    BadConfigValue {
        /// The file.
        path: PathBuf,
        /// The XML element.
        element: String,
        /// The attribute.
        attribute: String,
        /// Its value.
        value: String,
        /// What is wrong.
        problem: String,
    },
    /// The volume geometry in the file is unusable.
    #[error("{}: {source}", path.display())]
    Geometry {
        /// The file.
        path: PathBuf,
        /// Why.
        #[source]
        source: GeometryError,
    },
    /// A sequence cannot be written (or converted) as given.
    #[error("{}: {problem}", path.display())]
    BadSequence {
        /// The file.
        path: PathBuf,
        /// What is wrong.
        problem: String,
    },
}

impl IoError {
    /// The file the error is about.
    pub fn path(&self) -> &std::path::Path {
        match self {
            IoError::Io { path, .. }
            | IoError::Truncated { path, .. }
            | IoError::DataSizeMismatch { path, .. }
            | IoError::BadCompressedSize { path, .. }
            | IoError::Decompress { path, .. }
            | IoError::UnknownElementType { path, .. }
            | IoError::BadNumber { path, .. }
            | IoError::MissingKey { path, .. }
            | IoError::BadHeader { path, .. }
            | IoError::BadTransform { path, .. }
            | IoError::TooLarge { path, .. }
            | IoError::Unsupported { path, .. }
            | IoError::UnsupportedOrientation { path, .. }
            | IoError::Transform { path, .. }
            | IoError::Xml { path, .. }
            | IoError::BadConfigValue { path, .. }
            | IoError::Geometry { path, .. }
            | IoError::BadSequence { path, .. } => path,
        }
    }
}

/// Shorthand for `IoError::Io`.
pub(crate) fn os_error(path: &std::path::Path, source: std::io::Error) -> IoError {
    IoError::Io {
        path: path.to_path_buf(),
        source,
    }
}
