//! OpenIGTLink messages: the content types marus speaks (IMAGE, TRANSFORM, POSITION, STATUS, STRING,
//! TDATA, and the GET_/STT_/STP_/RTS_ queries for them), their encoding and their checked decoding.
//!
//! ```text
//!  IMAGE content (72-byte image header, then the pixels):
//!    V u16 (1) | T u8 components | S u8 scalar type | E u8 endian (1 big, 2 little) | O u8 (1 RAS, 2 LPS)
//!    RI RJ RK u16[3] size | TX TY TZ, SX SY SZ, NX NY NZ f32[9] axis vectors (length = spacing, mm)
//!    PX PY PZ f32[3] position of the image CENTRE | DI DJ DK u16[3] subvolume offset | DRI DRJ DRK u16[3] size
//!  TRANSFORM: R11 R21 R31 R12 R22 R32 R13 R23 R33 TX TY TZ (f32, column by column)
//!  POSITION:  X Y Z [OX OY OZ [W]] (12, 24 or 28 bytes)
//!  STATUS:    code u16 | subcode i64 | error name char[20] | message, NUL-terminated
//!  STRING:    encoding u16 | length u16 | bytes
//!  TDATA:     per tool: name char[20] | type u8 | reserved u8 | matrix f32[12] (as TRANSFORM)
//!  GET_x, STT_x, STP_x: no body, except STT_TDATA: resolution u32 (ms) | coordinate name char[32]
//!  RTS_x:     status u8 (0 success, 1 error)
//! ```
//!
//! The image matrix is converted to and from `world_from_ijk` (index `(0,0,0)` = centre of the first
//! pixel, the convention of PLUS's `ImageToReference`, VTK and Slicer) by [`ImageMatrix`]: the wire's
//! position is `world_from_ijk * ((RI-1)/2, (RJ-1)/2, (RK-1)/2)`, exactly as the reference library's
//! users (`OpenIGTLinkIO`, PLUS, pyigtl) compute it.
//!
//! Parts: `query` (the data types and their GET_/STT_/STP_/RTS_ queries), `image` (IMAGE: pixel types,
//! the matrix conversion, its encoding and checked decoding), `content` (POSITION, STATUS, STRING and
//! TDATA's tools), `codec` (every other content's body on the wire, and the big-endian field helpers).

mod codec;
mod content;
mod image;
mod query;
#[cfg(test)]
mod tests;

pub use content::{PositionContent, StatusContent, StringContent, TrackingElement, TrackingKind};
pub use image::{CoordinateSystem, Endian, ImageContent, ImageMatrix, ScalarType};
pub use query::{DataType, QueryKind};

use nalgebra::Matrix4;

use crate::igtl::crc::{Crc64Digest, crc64};
use crate::igtl::error::IgtlError;
use crate::igtl::header::{self, HEADER_BYTES, Header, HeaderVersion, IgtlTimestamp, MetadataEntry};
use codec::{decode_content, encode_content};

/// Size of the IMAGE content header.
pub const IMAGE_HEADER_BYTES: usize = 72;
/// Size of one TDATA element.
pub const TDATA_ELEMENT_BYTES: usize = 70;
/// Size of the STATUS content header (before the message text).
pub const STATUS_HEADER_BYTES: usize = 30;
/// Size of the `STT_TDATA` body.
pub const START_TDATA_BYTES: usize = 36;

/// What a message carries.
#[derive(Debug, Clone, PartialEq)]
pub enum Content {
    /// IMAGE.
    Image(ImageContent),
    /// TRANSFORM: an affine 4x4 (last row 0 0 0 1), mm.
    Transform(Matrix4<f64>),
    /// POSITION.
    Position(PositionContent),
    /// STATUS.
    Status(StatusContent),
    /// STRING.
    String(StringContent),
    /// TDATA.
    TrackingData(Vec<TrackingElement>),
    /// `GET_`, `STT_` or `STP_` of a data type (bodiless, except `STT_TDATA`: see [`Content::StartTrackingData`]).
    Query(QueryKind, DataType),
    /// `STT_TDATA` with its parameters.
    StartTrackingData {
        /// Minimum time between two messages, ms (0 = as fast as possible).
        resolution_ms: u32,
        /// Coordinate system name (at most 32 bytes; empty = default).
        coordinate_name: String,
    },
    /// `RTS_` of a data type: 0 = success, 1 = error.
    Rts(DataType, u8),
    /// A data message without body: the answer to a `GET_` when no data is available. (An empty TDATA is
    /// decoded as `TrackingData` with no tools.)
    Empty(DataType),
    /// A message type this implementation does not interpret (its CRC was checked).
    Other {
        /// The type name.
        type_name: String,
        /// The content bytes.
        body: Vec<u8>,
    },
}

impl Content {
    /// The type name on the wire.
    pub fn type_name(&self) -> String {
        match self {
            Content::Image(_) => "IMAGE".into(),
            Content::Transform(_) => "TRANSFORM".into(),
            Content::Position(_) => "POSITION".into(),
            Content::Status(_) => "STATUS".into(),
            Content::String(_) => "STRING".into(),
            Content::TrackingData(_) => "TDATA".into(),
            Content::Query(kind, data) => format!("{}{}", kind.prefix(), data.query_suffix()),
            Content::StartTrackingData { .. } => "STT_TDATA".into(),
            Content::Rts(data, _) => format!("RTS_{}", data.query_suffix()),
            Content::Empty(data) => data.type_name().into(),
            Content::Other { type_name, .. } => type_name.clone(),
        }
    }
}

/// A whole message: header fields, content and (header version 2) metadata.
#[derive(Debug, Clone, PartialEq)]
pub struct Message {
    /// Header layout to use (V2 carries `message_id` and `metadata`).
    pub header_version: HeaderVersion,
    /// Device name (at most 20 bytes).
    pub device_name: String,
    /// Sender timestamp.
    pub timestamp: IgtlTimestamp,
    /// Message id (header version 2 only).
    pub message_id: u32,
    /// Key/value metadata (header version 2 only).
    pub metadata: Vec<MetadataEntry>,
    /// The content.
    pub content: Content,
}

impl Message {
    /// A header-version-1 message.
    pub fn new(device_name: &str, timestamp: IgtlTimestamp, content: Content) -> Self {
        Self {
            header_version: HeaderVersion::V1,
            device_name: device_name.to_owned(),
            timestamp,
            message_id: 0,
            metadata: Vec::new(),
            content,
        }
    }

    /// The same message with header version 2 and this metadata.
    #[must_use]
    pub fn with_metadata(mut self, message_id: u32, metadata: Vec<MetadataEntry>) -> Self {
        self.header_version = HeaderVersion::V2;
        self.message_id = message_id;
        self.metadata = metadata;
        self
    }

    /// The metadata value for `key`.
    pub fn metadata_value(&self, key: &str) -> Option<&str> {
        self.metadata
            .iter()
            .find(|e| e.key == key)
            .map(|e| e.value.as_str())
    }

    /// Serializes the whole message (header + body).
    pub fn encode(&self) -> Result<Vec<u8>, IgtlError> {
        let mut out = Vec::new();
        self.encode_into(&mut out)?;
        Ok(out)
    }

    /// Serializes the whole message, replacing the contents of `out` (reuses its allocation).
    pub fn encode_into(&self, out: &mut Vec<u8>) -> Result<(), IgtlError> {
        out.clear();
        out.resize(HEADER_BYTES, 0);
        let mut digest = Crc64Digest::new();
        let body_start = HEADER_BYTES;
        let trailer = match self.header_version {
            HeaderVersion::V1 => {
                if !self.metadata.is_empty() {
                    return Err(IgtlError::InvalidContent {
                        reason: "metadata needs header version 2".into(),
                    });
                }
                encode_content(&self.content, out)?;
                None
            }
            HeaderVersion::V2 => {
                let (ext, trailer) = header::encode_version2_parts(self.message_id, &self.metadata)?;
                out.extend_from_slice(&ext);
                encode_content(&self.content, out)?;
                Some(trailer)
            }
        };
        if let Some(trailer) = trailer {
            out.extend_from_slice(&trailer);
        }
        digest.update(&out[body_start..]);
        let header = Header {
            version: self.header_version.number(),
            type_name: self.content.type_name(),
            device_name: self.device_name.clone(),
            timestamp: self.timestamp,
            body_size: (out.len() - body_start) as u64,
            crc: digest.finish(),
        };
        out[..HEADER_BYTES].copy_from_slice(&header.encode()?);
        Ok(())
    }

    /// Parses a message from its header and body; checks the CRC first (unless `check_crc` is false) and
    /// every size in the body against the body.
    pub fn decode(header: &Header, body: &[u8], check_crc: bool) -> Result<Self, IgtlError> {
        if body.len() as u64 != header.body_size {
            return Err(IgtlError::Truncated {
                what: format!("body of {}", header.type_name),
                expected: header.body_size,
                received: body.len() as u64,
            });
        }
        if check_crc {
            let computed = crc64(body);
            if computed != header.crc {
                return Err(IgtlError::CrcMismatch {
                    type_name: header.type_name.clone(),
                    device_name: header.device_name.clone(),
                    expected: header.crc,
                    computed,
                });
            }
        }
        let malformed = |reason: String| IgtlError::Malformed {
            type_name: header.type_name.clone(),
            device_name: header.device_name.clone(),
            reason,
        };
        let (header_version, message_id, metadata, content_bytes) = if header.version == 1 {
            (HeaderVersion::V1, 0, Vec::new(), body)
        } else {
            let parts = header::split_version2_body(body).map_err(malformed)?;
            (HeaderVersion::V2, parts.message_id, parts.metadata, parts.content)
        };
        let content = decode_content(&header.type_name, content_bytes).map_err(malformed)?;
        Ok(Self {
            header_version,
            device_name: header.device_name.clone(),
            timestamp: header.timestamp,
            message_id,
            metadata,
            content,
        })
    }
}
