//! The 58-byte OpenIGTLink header, its 32.32 fixed-point timestamp, and the header-version-2 extended
//! header and metadata.
//!
//! ```text
//!  offset  size  field          (all numbers big-endian)
//!   0       2    V               header version: 1 (protocol 1, 2) or 2 (protocol 3)
//!   2      12    TYPE            ASCII, NUL-padded ("IMAGE", "TRANSFORM", "GET_TRANS", ...)
//!  14      20    DEVICE_NAME     NUL-padded
//!  34       8    TIME_STAMP      seconds since 1970 (high 32 bits) + fraction of a second / 2^32 (low 32 bits)
//!  42       8    BODY_SIZE       bytes after the header
//!  50       8    CRC             CRC-64 ECMA-182 of the whole body
//!
//!  header version 2 body = extended header | content | metadata header | metadata
//!    extended header: EXT_HEADER_SIZE u16 (12), META_HEADER_SIZE u16, META_SIZE u32, MSG_ID u32
//!    metadata header: INDEX_COUNT u16, then per entry KEY_SIZE u16, VALUE_ENCODING u16, VALUE_SIZE u32
//!    metadata:        per entry KEY bytes then VALUE bytes
//! ```

use crate::igtl::error::IgtlError;

/// Size of the fixed header.
pub const HEADER_BYTES: usize = 58;
/// Size of the extended header this implementation writes (the protocol allows larger ones).
pub const EXTENDED_HEADER_BYTES: usize = 12;
/// Longest type name.
pub const TYPE_NAME_BYTES: usize = 12;
/// Longest device name.
pub const DEVICE_NAME_BYTES: usize = 20;

/// IANA `MIBenum` of US-ASCII, the default text encoding.
pub const ENCODING_US_ASCII: u16 = 3;
/// IANA `MIBenum` of ISO-8859-1.
pub const ENCODING_LATIN1: u16 = 4;
/// IANA `MIBenum` of UTF-8.
pub const ENCODING_UTF8: u16 = 106;

/// The header layout version (not the protocol version).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Default)]
pub enum HeaderVersion {
    /// Protocol versions 1 and 2: the body is the content.
    #[default]
    V1,
    /// Protocol version 3: extended header, content, metadata.
    V2,
}

impl HeaderVersion {
    /// The number on the wire.
    pub fn number(self) -> u16 {
        match self {
            HeaderVersion::V1 => 1,
            HeaderVersion::V2 => 2,
        }
    }
}

/// The header's timestamp: 32.32 fixed-point seconds since the Unix epoch, on the sender's clock
/// (0 = "not set").
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Default, PartialOrd, Ord)]
pub struct IgtlTimestamp(pub u64);

impl IgtlTimestamp {
    /// The "no timestamp" value.
    pub const UNSET: Self = Self(0);

    /// From whole seconds and nanoseconds (what `igtl::TimeStamp::SetTime(sec, nanosec)` takes).
    pub fn from_parts(seconds: u32, nanoseconds: u32) -> Self {
        let nanoseconds = u64::from(nanoseconds.min(999_999_999));
        // Round to the nearest 2^-32 s; 999_999_999 ns rounds to at most 2^32 - 1.
        let fraction = ((nanoseconds << 32) + 500_000_000) / 1_000_000_000;
        Self((u64::from(seconds) << 32) | fraction.min(u64::from(u32::MAX)))
    }

    /// From seconds (clamped to the representable range 0 .. 2^32 s).
    pub fn from_secs_f64(seconds: f64) -> Self {
        if !seconds.is_finite() || seconds <= 0.0 {
            return Self::UNSET;
        }
        let max = f64::from(u32::MAX) + 1.0 - 1.0 / 4_294_967_296.0;
        Self((seconds.min(max) * 4_294_967_296.0).round() as u64)
    }

    /// Seconds.
    pub fn as_secs_f64(self) -> f64 {
        (self.0 >> 32) as f64 + (self.0 & 0xFFFF_FFFF) as f64 / 4_294_967_296.0
    }

    /// Whole seconds.
    pub fn seconds(self) -> u32 {
        (self.0 >> 32) as u32
    }

    /// The fraction of a second in nanoseconds (rounded).
    pub fn nanoseconds(self) -> u32 {
        (((self.0 & 0xFFFF_FFFF) * 1_000_000_000 + (1 << 31)) >> 32) as u32
    }

    /// Whether the sender left the field at 0.
    pub fn is_unset(self) -> bool {
        self.0 == 0
    }
}

/// The fixed header as read from or written to the wire.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Header {
    /// The layout version number (1 or 2 are understood).
    pub version: u16,
    /// Type name ("IMAGE", ...).
    pub type_name: String,
    /// Device name.
    pub device_name: String,
    /// Sender timestamp.
    pub timestamp: IgtlTimestamp,
    /// Bytes of body.
    pub body_size: u64,
    /// CRC-64 of the body.
    pub crc: u64,
}

impl Header {
    /// Serializes the header.
    pub fn encode(&self) -> Result<[u8; HEADER_BYTES], IgtlError> {
        let mut out = [0u8; HEADER_BYTES];
        out[0..2].copy_from_slice(&self.version.to_be_bytes());
        put_name(&mut out[2..14], "type name", &self.type_name, true)?;
        put_name(&mut out[14..34], "device name", &self.device_name, false)?;
        out[34..42].copy_from_slice(&self.timestamp.0.to_be_bytes());
        out[42..50].copy_from_slice(&self.body_size.to_be_bytes());
        out[50..58].copy_from_slice(&self.crc.to_be_bytes());
        Ok(out)
    }

    /// Parses a header. Checks the version and the names; the body size is checked by the caller
    /// against its cap before anything is allocated.
    pub fn decode(bytes: &[u8; HEADER_BYTES]) -> Result<Self, IgtlError> {
        let version = u16::from_be_bytes([bytes[0], bytes[1]]);
        let type_name = get_name(&bytes[2..14], "type name", true)?;
        let device_name = get_name(&bytes[14..34], "device name", false)?;
        if version != 1 && version != 2 {
            return Err(IgtlError::UnsupportedHeaderVersion {
                version,
                type_name,
                device_name,
            });
        }
        let u64_at = |at: usize| {
            let mut b = [0u8; 8];
            b.copy_from_slice(&bytes[at..at + 8]);
            u64::from_be_bytes(b)
        };
        Ok(Self {
            version,
            type_name,
            device_name,
            timestamp: IgtlTimestamp(u64_at(34)),
            body_size: u64_at(42),
            crc: u64_at(50),
        })
    }
}

/// Writes a NUL-padded name; the type name must be ASCII (it selects the parser), device names may
/// be any UTF-8 that fits.
fn put_name(out: &mut [u8], field: &'static str, name: &str, ascii_only: bool) -> Result<(), IgtlError> {
    let bytes = name.as_bytes();
    if bytes.len() > out.len() {
        return Err(IgtlError::InvalidName {
            field,
            name: name.to_owned(),
            reason: format!("longer than {} bytes", out.len()),
        });
    }
    if bytes.contains(&0) || (ascii_only && !name.is_ascii()) {
        return Err(IgtlError::InvalidName {
            field,
            name: name.to_owned(),
            reason: if ascii_only {
                "must be ASCII without NUL".to_owned()
            } else {
                "contains NUL".to_owned()
            },
        });
    }
    out[..bytes.len()].copy_from_slice(bytes);
    Ok(())
}

/// Reads a NUL-padded name (everything after the first NUL is padding).
fn get_name(bytes: &[u8], field: &'static str, ascii_only: bool) -> Result<String, IgtlError> {
    let end = bytes.iter().position(|&b| b == 0).unwrap_or(bytes.len());
    let raw = &bytes[..end];
    match std::str::from_utf8(raw) {
        Ok(s) if !ascii_only || s.is_ascii() => Ok(s.to_owned()),
        _ => Err(IgtlError::InvalidName {
            field,
            name: String::from_utf8_lossy(raw).into_owned(),
            reason: if ascii_only {
                "is not ASCII".to_owned()
            } else {
                "is not UTF-8".to_owned()
            },
        }),
    }
}

/// One metadata entry of a header-version-2 message.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct MetadataEntry {
    /// The key (ASCII/UTF-8).
    pub key: String,
    /// IANA `MIBenum` of the value's encoding (3 = US-ASCII, 106 = UTF-8).
    pub encoding: u16,
    /// The value.
    pub value: String,
}

impl MetadataEntry {
    /// A US-ASCII (or UTF-8 when not ASCII) entry.
    pub fn new(key: &str, value: &str) -> Self {
        Self {
            key: key.to_owned(),
            encoding: if value.is_ascii() {
                ENCODING_US_ASCII
            } else {
                ENCODING_UTF8
            },
            value: value.to_owned(),
        }
    }
}

/// Decodes text in one of the encodings senders use (US-ASCII, ISO-8859-1, UTF-8).
pub(crate) fn decode_text(bytes: &[u8], encoding: u16, what: &str) -> Result<String, String> {
    match encoding {
        ENCODING_LATIN1 => Ok(bytes.iter().map(|&b| char::from(b)).collect()),
        ENCODING_US_ASCII | ENCODING_UTF8 => std::str::from_utf8(bytes)
            .map(str::to_owned)
            .map_err(|_| format!("{what} is not valid text in encoding {encoding}")),
        other => Err(format!(
            "{what} uses character encoding {other} (only US-ASCII 3, ISO-8859-1 4 and UTF-8 106 are supported)"
        )),
    }
}

/// The parts of a header-version-2 body.
#[derive(Debug)]
pub(crate) struct Version2Body<'a> {
    pub message_id: u32,
    pub content: &'a [u8],
    pub metadata: Vec<MetadataEntry>,
}

/// Splits a header-version-2 body into its parts, checking every size against the body.
pub(crate) fn split_version2_body(body: &[u8]) -> Result<Version2Body<'_>, String> {
    if body.len() < EXTENDED_HEADER_BYTES {
        return Err(format!(
            "header version 2 needs a {EXTENDED_HEADER_BYTES}-byte extended header, the body has {} bytes",
            body.len()
        ));
    }
    let ext_size = usize::from(u16::from_be_bytes([body[0], body[1]]));
    let meta_header_size = usize::from(u16::from_be_bytes([body[2], body[3]]));
    let meta_size = u32::from_be_bytes([body[4], body[5], body[6], body[7]]) as usize;
    let message_id = u32::from_be_bytes([body[8], body[9], body[10], body[11]]);
    if ext_size < EXTENDED_HEADER_BYTES {
        return Err(format!(
            "extended header size {ext_size} is below the minimum of 12"
        ));
    }
    let trailer = meta_header_size
        .checked_add(meta_size)
        .and_then(|t| t.checked_add(ext_size))
        .filter(|&need| need <= body.len())
        .ok_or_else(|| {
            format!(
                "extended header ({ext_size} bytes) + metadata header ({meta_header_size}) + metadata \
                 ({meta_size}) exceed the body of {} bytes",
                body.len()
            )
        })?;
    let content_end = body.len() - (trailer - ext_size);
    let content = &body[ext_size..content_end];
    let meta_header = &body[content_end..content_end + meta_header_size];
    let meta_data = &body[content_end + meta_header_size..];
    let metadata = parse_metadata(meta_header, meta_data)?;
    Ok(Version2Body {
        message_id,
        content,
        metadata,
    })
}

fn parse_metadata(header: &[u8], data: &[u8]) -> Result<Vec<MetadataEntry>, String> {
    if header.is_empty() {
        if data.is_empty() {
            return Ok(Vec::new());
        }
        return Err(format!(
            "{} bytes of metadata without a metadata header",
            data.len()
        ));
    }
    if header.len() < 2 {
        return Err("metadata header shorter than its 2-byte index count".to_owned());
    }
    let count = usize::from(u16::from_be_bytes([header[0], header[1]]));
    if header.len() != 2 + 8 * count {
        return Err(format!(
            "metadata header of {} bytes does not hold {count} entries of 8 bytes",
            header.len()
        ));
    }
    let mut entries = Vec::with_capacity(count);
    let mut at = 0usize;
    for i in 0..count {
        let e = &header[2 + 8 * i..10 + 8 * i];
        let key_size = usize::from(u16::from_be_bytes([e[0], e[1]]));
        let encoding = u16::from_be_bytes([e[2], e[3]]);
        let value_size = u32::from_be_bytes([e[4], e[5], e[6], e[7]]) as usize;
        let end = at
            .checked_add(key_size)
            .and_then(|v| v.checked_add(value_size))
            .filter(|&end| end <= data.len())
            .ok_or_else(|| {
                format!(
                    "metadata entry {i} runs past the {} bytes of metadata",
                    data.len()
                )
            })?;
        let key = std::str::from_utf8(&data[at..at + key_size])
            .map_err(|_| format!("metadata key {i} is not UTF-8"))?
            .to_owned();
        let value = decode_text(
            &data[at + key_size..end],
            encoding,
            &format!("metadata value of {key:?}"),
        )?;
        entries.push(MetadataEntry { key, encoding, value });
        at = end;
    }
    if at != data.len() {
        return Err(format!(
            "{} bytes of metadata left over after {count} entries",
            data.len() - at
        ));
    }
    Ok(entries)
}

/// Appends the extended header for `content_len` bytes of content and `metadata`, and returns the
/// metadata header and data to append after the content.
pub(crate) fn encode_version2_parts(
    message_id: u32,
    metadata: &[MetadataEntry],
) -> Result<([u8; EXTENDED_HEADER_BYTES], Vec<u8>), IgtlError> {
    let count = u16::try_from(metadata.len()).map_err(|_| IgtlError::TooLarge {
        what: "metadata entry count".to_owned(),
        size: metadata.len() as u64,
        limit: u64::from(u16::MAX),
    })?;
    let mut meta_header = Vec::with_capacity(2 + 8 * metadata.len());
    meta_header.extend_from_slice(&count.to_be_bytes());
    let mut meta_data = Vec::new();
    for entry in metadata {
        let key_size = u16::try_from(entry.key.len()).map_err(|_| IgtlError::TooLarge {
            what: format!("metadata key {:?}", entry.key),
            size: entry.key.len() as u64,
            limit: u64::from(u16::MAX),
        })?;
        let value = encode_text(&entry.value, entry.encoding)
            .map_err(|reason| IgtlError::InvalidContent { reason })?;
        let value_size = u32::try_from(value.len()).map_err(|_| IgtlError::TooLarge {
            what: format!("metadata value of {:?}", entry.key),
            size: value.len() as u64,
            limit: u64::from(u32::MAX),
        })?;
        meta_header.extend_from_slice(&key_size.to_be_bytes());
        meta_header.extend_from_slice(&entry.encoding.to_be_bytes());
        meta_header.extend_from_slice(&value_size.to_be_bytes());
        meta_data.extend_from_slice(entry.key.as_bytes());
        meta_data.extend_from_slice(&value);
    }
    let meta_header_size = u16::try_from(meta_header.len()).map_err(|_| IgtlError::TooLarge {
        what: "metadata header".to_owned(),
        size: meta_header.len() as u64,
        limit: u64::from(u16::MAX),
    })?;
    let meta_size = u32::try_from(meta_data.len()).map_err(|_| IgtlError::TooLarge {
        what: "metadata".to_owned(),
        size: meta_data.len() as u64,
        limit: u64::from(u32::MAX),
    })?;
    let mut ext = [0u8; EXTENDED_HEADER_BYTES];
    ext[0..2].copy_from_slice(&(EXTENDED_HEADER_BYTES as u16).to_be_bytes());
    ext[2..4].copy_from_slice(&meta_header_size.to_be_bytes());
    ext[4..8].copy_from_slice(&meta_size.to_be_bytes());
    ext[8..12].copy_from_slice(&message_id.to_be_bytes());
    meta_header.extend_from_slice(&meta_data);
    Ok((ext, meta_header))
}

/// Encodes text for the wire in `encoding`.
pub(crate) fn encode_text(text: &str, encoding: u16) -> Result<Vec<u8>, String> {
    match encoding {
        ENCODING_UTF8 => Ok(text.as_bytes().to_vec()),
        ENCODING_US_ASCII if text.is_ascii() => Ok(text.as_bytes().to_vec()),
        ENCODING_LATIN1 => text
            .chars()
            .map(|c| u8::try_from(u32::from(c)).map_err(|_| format!("{c:?} is not ISO-8859-1")))
            .collect(),
        ENCODING_US_ASCII => Err(format!("{text:?} is not US-ASCII (use encoding 106, UTF-8)")),
        other => Err(format!("character encoding {other} is not supported for sending")),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn timestamps_round_trip_at_nanosecond_resolution() {
        let t = IgtlTimestamp::from_parts(1_700_000_000, 123_456_789);
        assert_eq!(t.seconds(), 1_700_000_000);
        assert_eq!(t.nanoseconds(), 123_456_789);
        assert!((t.as_secs_f64() - 1_700_000_000.123_456_8).abs() < 1e-6);
        let u = IgtlTimestamp::from_secs_f64(t.as_secs_f64());
        assert!(u.0.abs_diff(t.0) < 2_000, "within 0.5 us");
        assert_eq!(IgtlTimestamp::from_parts(5, 500_000_000).0, (5 << 32) | (1 << 31));
        assert_eq!(
            IgtlTimestamp::from_parts(0, 999_999_999).nanoseconds(),
            999_999_999
        );
        assert!(IgtlTimestamp::from_secs_f64(-3.0).is_unset());
    }

    #[test]
    fn header_round_trips_and_rejects_bad_fields() {
        let h = Header {
            version: 2,
            type_name: "TRANSFORM".into(),
            device_name: "ProbeToTracker".into(),
            timestamp: IgtlTimestamp(0x0102_0304_0506_0708),
            body_size: 48,
            crc: 0xDEAD_BEEF,
        };
        let bytes = h.encode().unwrap();
        assert_eq!(&bytes[0..2], &[0, 2]);
        assert_eq!(&bytes[2..11], b"TRANSFORM");
        assert_eq!(bytes[11], 0);
        assert_eq!(Header::decode(&bytes).unwrap(), h);

        let mut bad = bytes;
        bad[1] = 7;
        assert!(matches!(
            Header::decode(&bad),
            Err(IgtlError::UnsupportedHeaderVersion { version: 7, .. })
        ));
        let mut bad = bytes;
        bad[3] = 0xC3;
        assert!(matches!(Header::decode(&bad), Err(IgtlError::InvalidName { .. })));
        let long = Header {
            device_name: "a device name of over twenty bytes".into(),
            ..h
        };
        assert!(matches!(long.encode(), Err(IgtlError::InvalidName { .. })));
    }

    #[test]
    fn version2_body_sizes_are_checked_before_slicing() {
        let meta = vec![
            MetadataEntry::new("Status", "OK"),
            MetadataEntry::new("Größe", "groß"),
        ];
        let (ext, trailer) = encode_version2_parts(9, &meta).unwrap();
        let mut body = ext.to_vec();
        body.extend_from_slice(b"content");
        body.extend_from_slice(&trailer);
        let parts = split_version2_body(&body).unwrap();
        assert_eq!(parts.message_id, 9);
        assert_eq!(parts.content, b"content");
        assert_eq!(parts.metadata, meta);

        // A metadata size that runs past the body (what made openigtlink-rust panic).
        let mut lying = body.clone();
        lying[4..8].copy_from_slice(&0x7FFF_FFFFu32.to_be_bytes());
        assert!(
            split_version2_body(&lying)
                .unwrap_err()
                .contains("exceed the body")
        );
        let mut lying = body;
        lying[0..2].copy_from_slice(&4u16.to_be_bytes());
        assert!(split_version2_body(&lying).is_err());
        assert!(split_version2_body(&[0; 5]).is_err());
    }
}
