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

use nalgebra::{Matrix4, Vector4};

use crate::igtl::crc::{Crc64Digest, crc64};
use crate::igtl::error::IgtlError;
use crate::igtl::header::{
    self, ENCODING_US_ASCII, HEADER_BYTES, Header, HeaderVersion, IgtlTimestamp, MetadataEntry,
};

/// Size of the IMAGE content header.
pub const IMAGE_HEADER_BYTES: usize = 72;
/// Size of one TDATA element.
pub const TDATA_ELEMENT_BYTES: usize = 70;
/// Size of the STATUS content header (before the message text).
pub const STATUS_HEADER_BYTES: usize = 30;
/// Size of the `STT_TDATA` body.
pub const START_TDATA_BYTES: usize = 36;

/// The data types that have queries.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum DataType {
    /// IMAGE.
    Image,
    /// TRANSFORM (queries are spelled `GET_TRANS` etc. by the reference library).
    Transform,
    /// POSITION.
    Position,
    /// STATUS.
    Status,
    /// STRING.
    String,
    /// TDATA.
    TrackingData,
}

impl DataType {
    /// The message type name of the data itself.
    pub fn type_name(self) -> &'static str {
        match self {
            DataType::Image => "IMAGE",
            DataType::Transform => "TRANSFORM",
            DataType::Position => "POSITION",
            DataType::Status => "STATUS",
            DataType::String => "STRING",
            DataType::TrackingData => "TDATA",
        }
    }

    /// The suffix after `GET_`/`STT_`/`STP_`/`RTS_` that this implementation sends.
    fn query_suffix(self) -> &'static str {
        match self {
            DataType::Transform => "TRANS",
            other => other.type_name(),
        }
    }

    fn from_query_suffix(suffix: &str) -> Option<Self> {
        Some(match suffix {
            "IMAGE" => DataType::Image,
            // The reference library writes GET_TRANS; the protocol table truncates GET_TRANSFORM to 12.
            "TRANS" | "TRANSFOR" => DataType::Transform,
            "POSITION" => DataType::Position,
            "STATUS" => DataType::Status,
            "STRING" => DataType::String,
            "TDATA" => DataType::TrackingData,
            _ => return None,
        })
    }

    /// Whether the protocol defines STT_/STP_/RTS_ for this type (STATUS and STRING have only GET_).
    pub fn has_streaming_queries(self) -> bool {
        !matches!(self, DataType::Status | DataType::String)
    }
}

/// Which query.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum QueryKind {
    /// `GET_`: send one message of the type.
    Get,
    /// `STT_`: start streaming.
    Start,
    /// `STP_`: stop streaming.
    Stop,
}

impl QueryKind {
    fn prefix(self) -> &'static str {
        match self {
            QueryKind::Get => "GET_",
            QueryKind::Start => "STT_",
            QueryKind::Stop => "STP_",
        }
    }
}

/// Pixel scalar types.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum ScalarType {
    /// int8 (2).
    I8,
    /// uint8 (3).
    U8,
    /// int16 (4).
    I16,
    /// uint16 (5).
    U16,
    /// int32 (6).
    I32,
    /// uint32 (7).
    U32,
    /// float32 (10).
    F32,
    /// float64 (11).
    F64,
}

impl ScalarType {
    /// The wire code.
    pub fn code(self) -> u8 {
        match self {
            ScalarType::I8 => 2,
            ScalarType::U8 => 3,
            ScalarType::I16 => 4,
            ScalarType::U16 => 5,
            ScalarType::I32 => 6,
            ScalarType::U32 => 7,
            ScalarType::F32 => 10,
            ScalarType::F64 => 11,
        }
    }

    /// From the wire code.
    pub fn from_code(code: u8) -> Option<Self> {
        Some(match code {
            2 => ScalarType::I8,
            3 => ScalarType::U8,
            4 => ScalarType::I16,
            5 => ScalarType::U16,
            6 => ScalarType::I32,
            7 => ScalarType::U32,
            10 => ScalarType::F32,
            11 => ScalarType::F64,
            _ => return None,
        })
    }

    /// Bytes per scalar.
    pub fn bytes(self) -> usize {
        match self {
            ScalarType::I8 | ScalarType::U8 => 1,
            ScalarType::I16 | ScalarType::U16 => 2,
            ScalarType::I32 | ScalarType::U32 | ScalarType::F32 => 4,
            ScalarType::F64 => 8,
        }
    }
}

/// Byte order of the pixel data (the header numbers are always big-endian).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum Endian {
    /// 1.
    Big,
    /// 2.
    Little,
}

/// The world frame an IMAGE's matrix is expressed in.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum CoordinateSystem {
    /// 1: right, anterior, superior (3D Slicer's world).
    Ras,
    /// 2: left, posterior, superior (ITK/DICOM).
    Lps,
}

/// An IMAGE's geometry as on the wire: axis vectors (their length is the spacing in mm) and the
/// position of the image centre.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ImageMatrix {
    /// World displacement of one step along i (columns), mm.
    pub i_mm: [f32; 3],
    /// World displacement of one step along j (rows), mm.
    pub j_mm: [f32; 3],
    /// World displacement of one step along k (slices), mm.
    pub k_mm: [f32; 3],
    /// World position of the image centre, `world_from_ijk * ((size-1)/2)`, mm.
    pub centre_mm: [f32; 3],
}

impl ImageMatrix {
    /// The matrix of an unscaled image centred at the origin.
    pub fn identity() -> Self {
        Self {
            i_mm: [1.0, 0.0, 0.0],
            j_mm: [0.0, 1.0, 0.0],
            k_mm: [0.0, 0.0, 1.0],
            centre_mm: [0.0; 3],
        }
    }

    /// The wire matrix of an image of `size` voxels whose voxel centres are at `world_from_ijk * (i, j, k)`.
    pub fn from_world_from_ijk(world_from_ijk: &Matrix4<f64>, size: [u16; 3]) -> Self {
        let half = Vector4::new(
            (f64::from(size[0]) - 1.0) / 2.0,
            (f64::from(size[1]) - 1.0) / 2.0,
            (f64::from(size[2]) - 1.0) / 2.0,
            1.0,
        );
        let centre = world_from_ijk * half;
        let col = |c: usize| {
            [
                world_from_ijk[(0, c)] as f32,
                world_from_ijk[(1, c)] as f32,
                world_from_ijk[(2, c)] as f32,
            ]
        };
        Self {
            i_mm: col(0),
            j_mm: col(1),
            k_mm: col(2),
            centre_mm: [centre.x as f32, centre.y as f32, centre.z as f32],
        }
    }

    /// Voxel index -> world mm for an image of `size` voxels (index `(0,0,0)` = centre of the first voxel).
    pub fn world_from_ijk(&self, size: [u16; 3]) -> Matrix4<f64> {
        let mut m = Matrix4::identity();
        for (c, v) in [self.i_mm, self.j_mm, self.k_mm].iter().enumerate() {
            for r in 0..3 {
                m[(r, c)] = f64::from(v[r]);
            }
        }
        let half = [
            (f64::from(size[0]) - 1.0) / 2.0,
            (f64::from(size[1]) - 1.0) / 2.0,
            (f64::from(size[2]) - 1.0) / 2.0,
        ];
        for r in 0..3 {
            m[(r, 3)] = f64::from(self.centre_mm[r])
                - (m[(r, 0)] * half[0] + m[(r, 1)] * half[1] + m[(r, 2)] * half[2]);
        }
        m
    }

    /// The spacing, mm: the lengths of the axis vectors.
    pub fn spacing_mm(&self) -> [f64; 3] {
        let norm = |v: [f32; 3]| v.iter().map(|&x| f64::from(x) * f64::from(x)).sum::<f64>().sqrt();
        [norm(self.i_mm), norm(self.j_mm), norm(self.k_mm)]
    }
}

/// IMAGE content.
#[derive(Debug, Clone, PartialEq)]
pub struct ImageContent {
    /// The matrix's world frame.
    pub coordinate: CoordinateSystem,
    /// Pixel type.
    pub scalar_type: ScalarType,
    /// Components per pixel (interleaved).
    pub components: u8,
    /// Byte order of `data`.
    pub endian: Endian,
    /// Voxels along i, j, k.
    pub size: [u16; 3],
    /// Geometry.
    pub matrix: ImageMatrix,
    /// First voxel of the transferred block.
    pub subvolume_offset: [u16; 3],
    /// Voxels of the transferred block (`size` for a whole image).
    pub subvolume_size: [u16; 3],
    /// The block's voxels, x fastest, in `endian` order.
    pub data: Vec<u8>,
}

impl ImageContent {
    /// A whole single-component image (little-endian data, RAS).
    pub fn new(
        scalar_type: ScalarType,
        size: [u16; 3],
        world_from_ijk: &Matrix4<f64>,
        data: Vec<u8>,
    ) -> Self {
        Self {
            coordinate: CoordinateSystem::Ras,
            scalar_type,
            components: 1,
            endian: Endian::Little,
            size,
            matrix: ImageMatrix::from_world_from_ijk(world_from_ijk, size),
            subvolume_offset: [0; 3],
            subvolume_size: size,
            data,
        }
    }

    /// Whether the message carries the whole image (not a subvolume).
    pub fn is_whole(&self) -> bool {
        self.subvolume_offset == [0; 3] && self.subvolume_size == self.size
    }

    /// Bytes the pixel data must have.
    pub fn expected_data_bytes(&self) -> u64 {
        self.subvolume_size.iter().map(|&s| u64::from(s)).product::<u64>()
            * u64::from(self.components)
            * self.scalar_type.bytes() as u64
    }

    /// Voxel index -> world mm (see [`ImageMatrix::world_from_ijk`]).
    pub fn world_from_ijk(&self) -> Matrix4<f64> {
        self.matrix.world_from_ijk(self.size)
    }
}

/// POSITION content.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PositionContent {
    /// Position, mm.
    pub position_mm: [f32; 3],
    /// Orientation quaternion (x, y, z, w).
    pub quaternion: [f32; 4],
}

/// STATUS content.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct StatusContent {
    /// Status code (1 = OK, 2 = unknown error, ... 19 = shutting down).
    pub code: u16,
    /// Device-specific sub-code.
    pub subcode: i64,
    /// Short error name (at most 20 bytes).
    pub error_name: String,
    /// Free text.
    pub message: String,
}

/// STRING content.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct StringContent {
    /// IANA `MIBenum` (3 = US-ASCII, 106 = UTF-8).
    pub encoding: u16,
    /// The text.
    pub text: String,
}

impl StringContent {
    /// US-ASCII when possible, else UTF-8.
    pub fn new(text: &str) -> Self {
        Self {
            encoding: if text.is_ascii() {
                ENCODING_US_ASCII
            } else {
                header::ENCODING_UTF8
            },
            text: text.to_owned(),
        }
    }
}

/// Kinds of TDATA elements.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum TrackingKind {
    /// 1: the tracker itself.
    Tracker,
    /// 2: a 6-DOF instrument.
    SixDof,
    /// 3: a 3-DOF (tip only) instrument.
    ThreeDof,
    /// 4: a 5-DOF (tip and axis) instrument.
    FiveDof,
}

impl TrackingKind {
    fn code(self) -> u8 {
        match self {
            TrackingKind::Tracker => 1,
            TrackingKind::SixDof => 2,
            TrackingKind::ThreeDof => 3,
            TrackingKind::FiveDof => 4,
        }
    }

    fn from_code(code: u8) -> Option<Self> {
        Some(match code {
            1 => TrackingKind::Tracker,
            2 => TrackingKind::SixDof,
            3 => TrackingKind::ThreeDof,
            4 => TrackingKind::FiveDof,
            _ => return None,
        })
    }
}

/// One tool of a TDATA message.
#[derive(Debug, Clone, PartialEq)]
pub struct TrackingElement {
    /// Tool name (at most 20 bytes).
    pub name: String,
    /// Tool kind.
    pub kind: TrackingKind,
    /// The tool's pose (affine, last row 0 0 0 1), mm.
    pub matrix: Matrix4<f64>,
}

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

fn put_f32s(out: &mut Vec<u8>, values: &[f32]) {
    for v in values {
        out.extend_from_slice(&v.to_be_bytes());
    }
}

fn put_fixed_name(out: &mut Vec<u8>, field: &str, name: &str, width: usize) -> Result<(), IgtlError> {
    if name.len() > width || name.as_bytes().contains(&0) {
        return Err(IgtlError::InvalidContent {
            reason: format!("{field} {name:?} must be at most {width} bytes without NUL"),
        });
    }
    out.extend_from_slice(name.as_bytes());
    out.resize(out.len() + (width - name.len()), 0);
    Ok(())
}

/// The 12 floats of a TRANSFORM / TDATA matrix, column by column.
fn matrix_floats(m: &Matrix4<f64>) -> Result<[f32; 12], IgtlError> {
    let last_row_ok = (m[(3, 0)], m[(3, 1)], m[(3, 2)], m[(3, 3)]) == (0.0, 0.0, 0.0, 1.0);
    if !last_row_ok || m.iter().any(|v| !v.is_finite()) {
        return Err(IgtlError::InvalidContent {
            reason: "a TRANSFORM matrix must be finite and affine (last row 0 0 0 1)".into(),
        });
    }
    let mut f = [0f32; 12];
    for c in 0..4 {
        for r in 0..3 {
            f[c * 3 + r] = m[(r, c)] as f32;
        }
    }
    Ok(f)
}

fn matrix_from_floats(bytes: &[u8]) -> Matrix4<f64> {
    let mut m = Matrix4::identity();
    for c in 0..4 {
        for r in 0..3 {
            let at = (c * 3 + r) * 4;
            m[(r, c)] = f64::from(f32_at(bytes, at));
        }
    }
    m
}

fn f32_at(bytes: &[u8], at: usize) -> f32 {
    f32::from_be_bytes([bytes[at], bytes[at + 1], bytes[at + 2], bytes[at + 3]])
}

fn u16_at(bytes: &[u8], at: usize) -> u16 {
    u16::from_be_bytes([bytes[at], bytes[at + 1]])
}

fn encode_content(content: &Content, out: &mut Vec<u8>) -> Result<(), IgtlError> {
    match content {
        Content::Image(image) => encode_image(image, out),
        Content::Transform(m) => {
            put_f32s(out, &matrix_floats(m)?);
            Ok(())
        }
        Content::Position(p) => {
            put_f32s(out, &p.position_mm);
            put_f32s(out, &p.quaternion);
            Ok(())
        }
        Content::Status(s) => {
            out.extend_from_slice(&s.code.to_be_bytes());
            out.extend_from_slice(&s.subcode.to_be_bytes());
            put_fixed_name(out, "status error name", &s.error_name, 20)?;
            if s.message.as_bytes().contains(&0) {
                return Err(IgtlError::InvalidContent {
                    reason: "a STATUS message text cannot contain NUL".into(),
                });
            }
            out.extend_from_slice(s.message.as_bytes());
            out.push(0);
            Ok(())
        }
        Content::String(s) => {
            let bytes = header::encode_text(&s.text, s.encoding)
                .map_err(|reason| IgtlError::InvalidContent { reason })?;
            let length = u16::try_from(bytes.len()).map_err(|_| IgtlError::TooLarge {
                what: "STRING text".into(),
                size: bytes.len() as u64,
                limit: u64::from(u16::MAX),
            })?;
            out.extend_from_slice(&s.encoding.to_be_bytes());
            out.extend_from_slice(&length.to_be_bytes());
            out.extend_from_slice(&bytes);
            Ok(())
        }
        Content::TrackingData(elements) => {
            for e in elements {
                put_fixed_name(out, "TDATA tool name", &e.name, 20)?;
                out.push(e.kind.code());
                out.push(0);
                put_f32s(out, &matrix_floats(&e.matrix)?);
            }
            Ok(())
        }
        Content::Query(kind, data) => {
            if *kind != QueryKind::Get && !data.has_streaming_queries() {
                return Err(IgtlError::InvalidContent {
                    reason: format!("the protocol defines no {}{}", kind.prefix(), data.type_name()),
                });
            }
            Ok(())
        }
        Content::StartTrackingData {
            resolution_ms,
            coordinate_name,
        } => {
            out.extend_from_slice(&resolution_ms.to_be_bytes());
            put_fixed_name(out, "STT_TDATA coordinate name", coordinate_name, 32)
        }
        Content::Rts(data, status) => {
            if !data.has_streaming_queries() {
                return Err(IgtlError::InvalidContent {
                    reason: format!("the protocol defines no RTS_{}", data.type_name()),
                });
            }
            out.push(*status);
            Ok(())
        }
        Content::Other { body, .. } => {
            out.extend_from_slice(body);
            Ok(())
        }
        Content::Empty(_) => Ok(()),
    }
}

fn encode_image(image: &ImageContent, out: &mut Vec<u8>) -> Result<(), IgtlError> {
    let bad = |reason: String| Err(IgtlError::InvalidContent { reason });
    if image.components == 0 {
        return bad("an IMAGE needs at least one component".into());
    }
    for axis in 0..3 {
        let end = u32::from(image.subvolume_offset[axis]) + u32::from(image.subvolume_size[axis]);
        if image.size[axis] == 0 || end > u32::from(image.size[axis]) {
            return bad(format!(
                "IMAGE size {:?} with subvolume offset {:?} and size {:?} is inconsistent",
                image.size, image.subvolume_offset, image.subvolume_size
            ));
        }
    }
    if image.data.len() as u64 != image.expected_data_bytes() {
        return bad(format!(
            "IMAGE data has {} bytes, its subvolume {:?} x {} component(s) of {:?} needs {}",
            image.data.len(),
            image.subvolume_size,
            image.components,
            image.scalar_type,
            image.expected_data_bytes()
        ));
    }
    let m = &image.matrix;
    if [m.i_mm, m.j_mm, m.k_mm, m.centre_mm]
        .iter()
        .flatten()
        .any(|v| !v.is_finite())
    {
        return bad("IMAGE matrix has NaN or infinite values".into());
    }
    out.reserve(IMAGE_HEADER_BYTES + image.data.len());
    out.extend_from_slice(&1u16.to_be_bytes());
    out.push(image.components);
    out.push(image.scalar_type.code());
    out.push(match image.endian {
        Endian::Big => 1,
        Endian::Little => 2,
    });
    out.push(match image.coordinate {
        CoordinateSystem::Ras => 1,
        CoordinateSystem::Lps => 2,
    });
    for s in image.size {
        out.extend_from_slice(&s.to_be_bytes());
    }
    put_f32s(out, &m.i_mm);
    put_f32s(out, &m.j_mm);
    put_f32s(out, &m.k_mm);
    put_f32s(out, &m.centre_mm);
    for v in image.subvolume_offset.iter().chain(&image.subvolume_size) {
        out.extend_from_slice(&v.to_be_bytes());
    }
    out.extend_from_slice(&image.data);
    Ok(())
}

fn exact_len(bytes: &[u8], expected: usize, what: &str) -> Result<(), String> {
    if bytes.len() == expected {
        Ok(())
    } else {
        Err(format!(
            "{what} content must be {expected} bytes, got {}",
            bytes.len()
        ))
    }
}

fn fixed_name(bytes: &[u8], what: &str) -> Result<String, String> {
    let end = bytes.iter().position(|&b| b == 0).unwrap_or(bytes.len());
    std::str::from_utf8(&bytes[..end])
        .map(str::to_owned)
        .map_err(|_| format!("{what} is not UTF-8"))
}

fn decode_content(type_name: &str, bytes: &[u8]) -> Result<Content, String> {
    if bytes.is_empty() {
        let empty = match type_name {
            "IMAGE" => Some(DataType::Image),
            "TRANSFORM" => Some(DataType::Transform),
            "POSITION" => Some(DataType::Position),
            "STATUS" => Some(DataType::Status),
            "STRING" => Some(DataType::String),
            _ => None,
        };
        if let Some(data) = empty {
            return Ok(Content::Empty(data));
        }
    }
    Ok(match type_name {
        "IMAGE" => Content::Image(decode_image(bytes)?),
        "TRANSFORM" => {
            exact_len(bytes, 48, "TRANSFORM")?;
            Content::Transform(matrix_from_floats(bytes))
        }
        "POSITION" => {
            let f = |i: usize| f32_at(bytes, i * 4);
            let position_mm = match bytes.len() {
                12 | 24 | 28 => [f(0), f(1), f(2)],
                n => return Err(format!("POSITION content must be 12, 24 or 28 bytes, got {n}")),
            };
            let quaternion = match bytes.len() {
                12 => [0.0, 0.0, 0.0, 1.0],
                // Three components: w is implied (non-negative), as the reference library computes it.
                24 => {
                    let (x, y, z) = (f(3), f(4), f(5));
                    [x, y, z, (1.0 - (x * x + y * y + z * z)).max(0.0).sqrt()]
                }
                _ => [f(3), f(4), f(5), f(6)],
            };
            Content::Position(PositionContent {
                position_mm,
                quaternion,
            })
        }
        "STATUS" => {
            if bytes.len() < STATUS_HEADER_BYTES {
                return Err(format!(
                    "STATUS content must be at least {STATUS_HEADER_BYTES} bytes, got {}",
                    bytes.len()
                ));
            }
            let mut sub = [0u8; 8];
            sub.copy_from_slice(&bytes[2..10]);
            let text = &bytes[STATUS_HEADER_BYTES..];
            let end = text.iter().position(|&b| b == 0).unwrap_or(text.len());
            Content::Status(StatusContent {
                code: u16_at(bytes, 0),
                subcode: i64::from_be_bytes(sub),
                error_name: fixed_name(&bytes[10..30], "STATUS error name")?,
                message: std::str::from_utf8(&text[..end])
                    .map_err(|_| "STATUS message is not UTF-8".to_owned())?
                    .to_owned(),
            })
        }
        "STRING" => {
            if bytes.len() < 4 {
                return Err(format!(
                    "STRING content must be at least 4 bytes, got {}",
                    bytes.len()
                ));
            }
            let encoding = u16_at(bytes, 0);
            let length = usize::from(u16_at(bytes, 2));
            exact_len(bytes, 4 + length, &format!("STRING of {length} bytes:"))?;
            Content::String(StringContent {
                encoding,
                text: header::decode_text(&bytes[4..], encoding, "STRING text")?,
            })
        }
        "TDATA" => {
            if !bytes.len().is_multiple_of(TDATA_ELEMENT_BYTES) {
                return Err(format!(
                    "TDATA content of {} bytes is not a whole number of {TDATA_ELEMENT_BYTES}-byte elements",
                    bytes.len()
                ));
            }
            let elements = bytes
                .chunks_exact(TDATA_ELEMENT_BYTES)
                .enumerate()
                .map(|(i, e)| {
                    Ok(TrackingElement {
                        name: fixed_name(&e[0..20], "TDATA tool name")?,
                        kind: TrackingKind::from_code(e[20])
                            .ok_or_else(|| format!("TDATA element {i} has unknown tool type {}", e[20]))?,
                        matrix: matrix_from_floats(&e[22..70]),
                    })
                })
                .collect::<Result<Vec<_>, String>>()?;
            Content::TrackingData(elements)
        }
        "STT_TDATA" => {
            // The STT_TDATA body is optional in practice; an empty one means "defaults".
            if bytes.is_empty() {
                Content::StartTrackingData {
                    resolution_ms: 0,
                    coordinate_name: String::new(),
                }
            } else {
                exact_len(bytes, START_TDATA_BYTES, "STT_TDATA")?;
                Content::StartTrackingData {
                    resolution_ms: u32::from_be_bytes([bytes[0], bytes[1], bytes[2], bytes[3]]),
                    coordinate_name: fixed_name(&bytes[4..36], "STT_TDATA coordinate name")?,
                }
            }
        }
        other => match decode_query(other) {
            Some(QueryOrRts::Query(kind, data)) => {
                exact_len(bytes, 0, other)?;
                Content::Query(kind, data)
            }
            Some(QueryOrRts::Rts(data)) => {
                exact_len(bytes, 1, other)?;
                Content::Rts(data, bytes[0])
            }
            None => Content::Other {
                type_name: other.to_owned(),
                body: bytes.to_vec(),
            },
        },
    })
}

enum QueryOrRts {
    Query(QueryKind, DataType),
    Rts(DataType),
}

fn decode_query(type_name: &str) -> Option<QueryOrRts> {
    let (prefix, suffix) = type_name.split_at_checked(4)?;
    let data = DataType::from_query_suffix(suffix)?;
    let kind = match prefix {
        "GET_" => QueryKind::Get,
        "STT_" if data.has_streaming_queries() => QueryKind::Start,
        "STP_" if data.has_streaming_queries() => QueryKind::Stop,
        "RTS_" if data.has_streaming_queries() => return Some(QueryOrRts::Rts(data)),
        _ => return None,
    };
    Some(QueryOrRts::Query(kind, data))
}

fn decode_image(bytes: &[u8]) -> Result<ImageContent, String> {
    if bytes.len() < IMAGE_HEADER_BYTES {
        return Err(format!(
            "IMAGE content must start with a {IMAGE_HEADER_BYTES}-byte image header, got {} bytes",
            bytes.len()
        ));
    }
    let version = u16_at(bytes, 0);
    if version != 1 {
        return Err(format!(
            "IMAGE header version {version} is unknown (1 is defined)"
        ));
    }
    let components = bytes[2];
    if components == 0 {
        return Err("IMAGE has 0 components".into());
    }
    let scalar_type = ScalarType::from_code(bytes[3])
        .ok_or_else(|| format!("IMAGE scalar type {} is unknown", bytes[3]))?;
    let endian = match bytes[4] {
        1 => Endian::Big,
        2 => Endian::Little,
        // One-byte scalars have no byte order; some senders leave the field at 0.
        0 if scalar_type.bytes() == 1 => Endian::Little,
        e => return Err(format!("IMAGE endian {e} is unknown (1 big, 2 little)")),
    };
    let coordinate = match bytes[5] {
        1 => CoordinateSystem::Ras,
        2 => CoordinateSystem::Lps,
        c => return Err(format!("IMAGE coordinate system {c} is unknown (1 RAS, 2 LPS)")),
    };
    let u16s = |at: usize| [u16_at(bytes, at), u16_at(bytes, at + 2), u16_at(bytes, at + 4)];
    let f32s = |at: usize| [f32_at(bytes, at), f32_at(bytes, at + 4), f32_at(bytes, at + 8)];
    let size = u16s(6);
    let matrix = ImageMatrix {
        i_mm: f32s(12),
        j_mm: f32s(24),
        k_mm: f32s(36),
        centre_mm: f32s(48),
    };
    if [matrix.i_mm, matrix.j_mm, matrix.k_mm, matrix.centre_mm]
        .iter()
        .flatten()
        .any(|v| !v.is_finite())
    {
        return Err("IMAGE matrix has NaN or infinite values".into());
    }
    let subvolume_offset = u16s(60);
    let subvolume_size = u16s(66);
    for axis in 0..3 {
        let end = u32::from(subvolume_offset[axis]) + u32::from(subvolume_size[axis]);
        if size[axis] == 0 || end > u32::from(size[axis]) {
            return Err(format!(
                "IMAGE size {size:?} with subvolume offset {subvolume_offset:?} and size {subvolume_size:?} is inconsistent"
            ));
        }
    }
    let image = ImageContent {
        coordinate,
        scalar_type,
        components,
        endian,
        size,
        matrix,
        subvolume_offset,
        subvolume_size,
        data: Vec::new(),
    };
    let pixels = &bytes[IMAGE_HEADER_BYTES..];
    if pixels.len() as u64 != image.expected_data_bytes() {
        return Err(format!(
            "IMAGE pixel data is {} bytes, subvolume {subvolume_size:?} x {components} component(s) of {scalar_type:?} needs {}",
            pixels.len(),
            image.expected_data_bytes()
        ));
    }
    Ok(ImageContent {
        data: pixels.to_vec(),
        ..image
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::{Rotation3, Vector3};

    fn round_trip(msg: &Message) -> Message {
        let bytes = msg.encode().unwrap();
        let header = Header::decode(bytes[..HEADER_BYTES].try_into().unwrap()).unwrap();
        assert_eq!(header.body_size as usize, bytes.len() - HEADER_BYTES);
        Message::decode(&header, &bytes[HEADER_BYTES..], true).unwrap()
    }

    fn pose() -> Matrix4<f64> {
        let r = Rotation3::from_euler_angles(0.3, -0.2, 1.1);
        let mut m = r.to_homogeneous();
        m.fixed_view_mut::<3, 1>(0, 3)
            .copy_from(&Vector3::new(12.5, -40.25, 300.0));
        m
    }

    #[test]
    fn every_content_type_round_trips_in_both_header_versions() {
        let image = {
            let mut scaled = pose();
            for c in 0..3 {
                for r in 0..3 {
                    scaled[(r, c)] *= [0.2, 0.3, 1.0][c];
                }
            }
            ImageContent::new(ScalarType::U16, [3, 2, 1], &scaled, (0u8..12).collect())
        };
        let contents = vec![
            Content::Image(image),
            Content::Transform(pose()),
            Content::Position(PositionContent {
                position_mm: [1.0, 2.0, 3.0],
                quaternion: [0.0, 0.6, 0.0, 0.8],
            }),
            Content::Status(StatusContent {
                code: 4,
                subcode: -7,
                error_name: "NotFound".into(),
                message: "no probe".into(),
            }),
            Content::String(StringContent::new("Grüße")),
            Content::TrackingData(vec![TrackingElement {
                name: "Stylus".into(),
                kind: TrackingKind::SixDof,
                matrix: pose(),
            }]),
            Content::Query(QueryKind::Get, DataType::Transform),
            Content::Query(QueryKind::Start, DataType::Image),
            Content::Query(QueryKind::Stop, DataType::Position),
            Content::StartTrackingData {
                resolution_ms: 50,
                coordinate_name: "Reference".into(),
            },
            Content::Rts(DataType::TrackingData, 1),
            Content::Empty(DataType::Image),
            Content::TrackingData(Vec::new()),
        ];
        for content in contents {
            for v2 in [false, true] {
                let mut msg = Message::new("Dev", IgtlTimestamp::from_parts(100, 5), content.clone());
                if v2 {
                    msg = msg.with_metadata(42, vec![MetadataEntry::new("k", "v")]);
                }
                let back = round_trip(&msg);
                assert_eq!(back.device_name, "Dev");
                assert_eq!(back.header_version, msg.header_version);
                assert_eq!(back.metadata, msg.metadata);
                match (&back.content, &content) {
                    (Content::Transform(a), Content::Transform(b)) => {
                        assert!((a - b).abs().max() < 1e-4, "f32 precision");
                    }
                    (Content::TrackingData(a), Content::TrackingData(b)) => {
                        assert_eq!(a.len(), b.len());
                        for (x, y) in a.iter().zip(b) {
                            assert_eq!(x.name, y.name);
                            assert!((x.matrix - y.matrix).abs().max() < 1e-4);
                        }
                    }
                    (Content::Image(a), Content::Image(b)) => {
                        assert_eq!(a.data, b.data);
                        assert!((a.world_from_ijk() - b.world_from_ijk()).abs().max() < 1e-4);
                    }
                    (a, b) => assert_eq!(a, b),
                }
            }
        }
    }

    #[test]
    fn image_centre_is_the_transform_of_the_middle_index() {
        // A 4x3 image, 0.5 mm pixels, first pixel centre at (10, 20, 30): the centre is at index (1.5, 1).
        let mut world_from_ijk = Matrix4::identity();
        world_from_ijk[(0, 0)] = 0.5;
        world_from_ijk[(1, 1)] = 0.5;
        world_from_ijk
            .fixed_view_mut::<3, 1>(0, 3)
            .copy_from(&Vector3::new(10.0, 20.0, 30.0));
        let m = ImageMatrix::from_world_from_ijk(&world_from_ijk, [4, 3, 1]);
        // Every value here is exact in binary floating point.
        assert!(
            m.centre_mm
                .iter()
                .zip([10.75, 20.5, 30.0])
                .all(|(a, b)| (a - b).abs() < 1e-12)
        );
        assert!((m.world_from_ijk([4, 3, 1]) - world_from_ijk).abs().max() < 1e-12);
        assert!(
            m.spacing_mm()
                .iter()
                .zip([0.5, 0.5, 1.0])
                .all(|(a, b)| (a - b).abs() < 1e-12)
        );
    }

    #[test]
    fn malformed_bodies_are_rejected_with_the_reason() {
        let decode = |type_name: &str, body: &[u8]| {
            let header = Header {
                version: 1,
                type_name: type_name.into(),
                device_name: "d".into(),
                timestamp: IgtlTimestamp::UNSET,
                body_size: body.len() as u64,
                crc: crc64(body),
            };
            Message::decode(&header, body, true)
        };
        let err = decode("TRANSFORM", &[0; 47]).unwrap_err();
        assert!(err.to_string().contains("48 bytes"), "{err}");
        assert!(err.connection_survives());
        // An IMAGE whose size claims more pixels than the body holds.
        let mut image = Message::new(
            "d",
            IgtlTimestamp::UNSET,
            Content::Image(ImageContent::new(
                ScalarType::U8,
                [2, 2, 1],
                &Matrix4::identity(),
                vec![0; 4],
            )),
        )
        .encode()
        .unwrap();
        image[HEADER_BYTES + 6..HEADER_BYTES + 8].copy_from_slice(&300u16.to_be_bytes());
        image[HEADER_BYTES + 66..HEADER_BYTES + 68].copy_from_slice(&300u16.to_be_bytes());
        let err = decode("IMAGE", &image[HEADER_BYTES..]).unwrap_err();
        assert!(err.to_string().contains("needs 600"), "{err}");
        // A subvolume reaching outside the image.
        image[HEADER_BYTES + 6..HEADER_BYTES + 8].copy_from_slice(&2u16.to_be_bytes());
        let err = decode("IMAGE", &image[HEADER_BYTES..]).unwrap_err();
        assert!(err.to_string().contains("inconsistent"), "{err}");
        assert!(decode("STRING", &[0, 3, 0, 9, b'a']).is_err());
        assert!(decode("TDATA", &[0; 71]).is_err());
        assert!(decode("RTS_IMAGE", &[]).is_err());
        assert!(decode("STATUS", &[0; 29]).is_err());
        // A flipped bit fails the CRC check before anything else.
        let header = Header {
            version: 1,
            type_name: "TRANSFORM".into(),
            device_name: "d".into(),
            timestamp: IgtlTimestamp::UNSET,
            body_size: 48,
            crc: crc64(&[0; 48]) ^ 1,
        };
        assert!(matches!(
            Message::decode(&header, &[0; 48], true),
            Err(IgtlError::CrcMismatch { .. })
        ));
        // Unknown types are kept raw, queries without a streaming form are not invented.
        assert!(matches!(
            decode("POINT", &[1, 2]).unwrap().content,
            Content::Other { .. }
        ));
        assert!(matches!(
            decode("STT_STATUS", &[]).unwrap().content,
            Content::Other { .. }
        ));
        assert!(matches!(
            decode("GET_TRANSFOR", &[]).unwrap().content,
            Content::Query(QueryKind::Get, DataType::Transform)
        ));
    }
}
