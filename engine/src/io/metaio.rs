//! The MetaImage (ITK MetaIO) container: the `Key = Value` text header, where its binary data lives
//! (`ElementDataFile = LOCAL` or a file, `HeaderSize`), and a bounded reader for that data (raw or
//! zlib with `CompressedDataSize`).
//!
//! ```text
//!  ObjectType = Image            <- header lines, up to and including ElementDataFile
//!  NDims = 3
//!  ...
//!  Seq_Frame0000_Timestamp = 1   <- PLUS per-frame fields (kept apart from the others)
//!  ElementDataFile = LOCAL
//!  <binary data>                 <- LOCAL: right after the line; else in the named file
//! ```

use std::fs::File;
use std::io::{BufRead, BufReader, Cursor, Read, Seek, SeekFrom};
use std::path::{Path, PathBuf};

use flate2::read::ZlibDecoder;

use crate::io::element::ElementType;
use crate::io::error::{IoError, os_error};
use crate::io::text::{eq_ignore_case, trim_igsio};
use crate::io::{ReadLimits, checked_bytes};

/// deflate cannot expand data by more than about 1032:1; a header claiming more than this from the
/// compressed bytes is lying, and is rejected before anything is allocated.
pub(crate) const MAX_DEFLATE_RATIO: u64 = 1032;

/// One `Seq_FrameNNNN_<Name> = value` line.
#[derive(Debug, Clone, PartialEq)]
pub(crate) struct FrameField {
    pub frame: u64,
    pub name: String,
    pub value: String,
}

/// A parsed MetaImage header.
#[derive(Debug, Clone, PartialEq, Default)]
pub(crate) struct MetaHeader {
    /// Every non-frame field, in file order (duplicates kept).
    pub fields: Vec<(String, String)>,
    /// The PLUS per-frame fields, in file order.
    pub frame_fields: Vec<FrameField>,
    /// Byte offset just after the `ElementDataFile` line (the start of LOCAL data).
    pub data_offset: u64,
    /// The `ElementDataFile` value, if the header had one.
    pub element_data_file: Option<String>,
    /// Things PLUS would warn about.
    pub warnings: Vec<String>,
}

impl MetaHeader {
    /// The last value of `key` (keys compared case-insensitively), as a map would keep it.
    pub fn get(&self, key: &str) -> Option<&str> {
        self.fields
            .iter()
            .rev()
            .find(|(k, _)| eq_ignore_case(k, key))
            .map(|(_, v)| v.as_str())
    }

    /// The first of several synonyms that is present (`Offset`, `Position`, `Origin`).
    pub fn get_any<'k>(&self, keys: &[&'k str]) -> Option<(&'k str, &str)> {
        keys.iter().find_map(|k| self.get(k).map(|v| (*k, v)))
    }

    /// Whether `key` is `True` (case-insensitive).
    pub fn is_true(&self, key: &str) -> bool {
        self.get(key).is_some_and(|v| eq_ignore_case(v, "true"))
    }
}

/// Reads header lines up to and including `ElementDataFile` (or to the end of the input).
pub(crate) fn parse_meta_header<R: BufRead>(
    reader: &mut R,
    path: &Path,
    limits: &ReadLimits,
) -> Result<MetaHeader, IoError> {
    let mut header = MetaHeader::default();
    let mut consumed: u64 = 0;
    let mut line = Vec::new();
    let mut line_number = 0usize;
    loop {
        line.clear();
        let budget = limits.max_header_bytes.saturating_sub(consumed) + 1;
        let n = reader
            .by_ref()
            .take(budget)
            .read_until(b'\n', &mut line)
            .map_err(|e| os_error(path, e))? as u64;
        if n == 0 {
            break;
        }
        consumed += n;
        line_number += 1;
        if consumed > limits.max_header_bytes {
            return Err(IoError::TooLarge {
                path: path.to_path_buf(),
                what: "the MetaImage header".to_string(),
                needed_bytes: u128::from(consumed),
                cap_bytes: u128::from(limits.max_header_bytes),
            });
        }
        let text = String::from_utf8_lossy(&line);
        let trimmed = trim_igsio(&text);
        if trimmed.is_empty() {
            continue;
        }
        let Some(eq) = trimmed.find('=') else {
            return Err(IoError::BadHeader {
                path: path.to_path_buf(),
                problem: format!(
                    "header line {line_number} is not 'Key = Value': '{}'",
                    shorten(trimmed)
                ),
            });
        };
        let name = trim_igsio(&trimmed[..eq]).to_string();
        let value = trim_igsio(&trimmed[eq + 1..]).to_string();
        match frame_field_name(&name) {
            FrameFieldName::NotFrame => {}
            FrameFieldName::Frame(frame, field) => {
                header.frame_fields.push(FrameField {
                    frame,
                    name: field.to_string(),
                    value,
                });
                continue;
            }
            FrameFieldName::TooLarge => {
                return Err(IoError::BadHeader {
                    path: path.to_path_buf(),
                    problem: format!("frame number in '{name}' is too large"),
                });
            }
            FrameFieldName::Malformed => {
                header.warnings.push(format!(
                    "line {line_number}: cannot get the frame number from '{name}', line skipped (as PLUS does)"
                ));
                continue;
            }
        }
        let is_data_file = eq_ignore_case(&name, "ElementDataFile");
        header.fields.push((name, value.clone()));
        if is_data_file {
            header.element_data_file = Some(value);
            break;
        }
    }
    header.data_offset = consumed;
    if let Some(t) = header.get("ObjectType")
        && !eq_ignore_case(t, "Image")
    {
        return Err(IoError::Unsupported {
            path: path.to_path_buf(),
            what: format!("ObjectType = {t} (only Image is read)"),
        });
    }
    Ok(header)
}

/// What a field name says about frames (`Seq_FrameNNNN_<Name>`).
pub(crate) enum FrameFieldName<'a> {
    /// Not a per-frame field.
    NotFrame,
    /// Frame number and field name.
    Frame(u64, &'a str),
    /// A frame number beyond 64 bits.
    TooLarge,
    /// `Seq_Frame` without a usable number.
    Malformed,
}

/// Splits `Seq_Frame0007_Timestamp` into 7 and `Timestamp` (prefix case-insensitive, as IGSIO).
pub(crate) fn frame_field_name(name: &str) -> FrameFieldName<'_> {
    if !(name.len() >= 9 && name.is_char_boundary(9) && eq_ignore_case(&name[..9], "Seq_Frame")) {
        return FrameFieldName::NotFrame;
    }
    match name[9..].split_once('_') {
        Some((number, field)) if !number.is_empty() && number.bytes().all(|b| b.is_ascii_digit()) => {
            number.parse::<u64>().map_or(FrameFieldName::TooLarge, |frame| {
                FrameFieldName::Frame(frame, field)
            })
        }
        _ => FrameFieldName::Malformed,
    }
}

fn shorten(s: &str) -> String {
    let mut out: String = s.chars().take(60).collect();
    if out.len() < s.len() {
        out.push_str("...");
    }
    out
}

/// Parses `key`'s value as whitespace-separated non-negative integers.
pub(crate) fn parse_dims(path: &Path, key: &str, value: &str) -> Result<Vec<u64>, IoError> {
    value
        .split_ascii_whitespace()
        .map(|t| t.parse::<u64>().ok())
        .collect::<Option<Vec<_>>>()
        .ok_or_else(|| IoError::BadNumber {
            path: path.to_path_buf(),
            field: key.to_string(),
            value: value.to_string(),
            expected: "non-negative integers".to_string(),
        })
}

/// The `ElementType` (required when there is pixel data).
pub(crate) fn element_type(header: &MetaHeader, path: &Path) -> Result<ElementType, IoError> {
    let value = header.get("ElementType").ok_or_else(|| IoError::MissingKey {
        path: path.to_path_buf(),
        key: "ElementType".to_string(),
    })?;
    ElementType::from_meta(value).ok_or_else(|| IoError::UnknownElementType {
        path: path.to_path_buf(),
        field: "ElementType".to_string(),
        value: value.to_string(),
    })
}

/// `ElementNumberOfChannels` (default 1).
pub(crate) fn channels(header: &MetaHeader, path: &Path) -> Result<u32, IoError> {
    match header.get("ElementNumberOfChannels") {
        None => Ok(1),
        Some(v) => v
            .parse::<u32>()
            .ok()
            .filter(|c| *c >= 1)
            .ok_or_else(|| IoError::BadNumber {
                path: path.to_path_buf(),
                field: "ElementNumberOfChannels".to_string(),
                value: v.to_string(),
                expected: "a positive integer".to_string(),
            }),
    }
}

/// Whether multi-byte data is big-endian (`BinaryDataByteOrderMSB` or `ElementByteOrderMSB`).
pub(crate) fn big_endian(header: &MetaHeader) -> bool {
    header.is_true("BinaryDataByteOrderMSB") || header.is_true("ElementByteOrderMSB")
}

/// Where the bytes of a MetaImage come from: a file on disk, or a slice (fuzzing, tests).
#[derive(Debug, Clone, Copy)]
pub(crate) enum Source<'a> {
    /// The header file on disk.
    File(&'a Path),
    /// In-memory bytes (LOCAL data only), with the name used in messages.
    Bytes { name: &'a Path, bytes: &'a [u8] },
}

impl Source<'_> {
    pub fn name(&self) -> &Path {
        match self {
            Source::File(p) => p,
            Source::Bytes { name, .. } => name,
        }
    }
}

/// How the data is encoded.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(crate) enum Encoding {
    /// Raw bytes.
    Raw,
    /// A zlib stream of the given size (bytes), or up to the end of the data when unknown.
    Zlib { compressed_size: Option<u64> },
    /// A gzip stream (NRRD `gzip`), up to the end of the data.
    Gzip,
}

/// Where the data starts.
#[derive(Debug, Clone, PartialEq, Eq)]
pub(crate) enum DataLocation {
    /// In the header's own file (or slice), at this offset.
    Local { offset: u64 },
    /// In another file (relative names resolved against the header's directory); `skip` bytes
    /// skipped at its start, or `None` to read the last bytes of the file (MetaIO `HeaderSize = -1`).
    Detached { file: String, skip: Option<u64> },
}

/// A bounded reader over decoded data: hands out exactly `expected` bytes, in chunks.
pub(crate) struct DataStream<'a> {
    inner: Box<dyn Read + 'a>,
    path: PathBuf,
    what: String,
    expected: u64,
    delivered: u64,
    decoded: bool,
}

/// Opens the data described by `location`/`encoding`, after checking that `expected` decoded bytes
/// are within `limits` and can be there at all given the size of the file.
pub(crate) fn open_data<'a>(
    source: Source<'a>,
    location: &DataLocation,
    encoding: Encoding,
    expected: u64,
    what: &str,
    limits: &ReadLimits,
) -> Result<DataStream<'a>, IoError> {
    checked_bytes(source.name(), what, u128::from(expected), limits)?;
    let (mut reader, total_len, data_path): (Box<dyn ReadSeek + 'a>, u64, PathBuf) = match (source, location)
    {
        (Source::Bytes { bytes, .. }, DataLocation::Local { .. }) => (
            Box::new(Cursor::new(bytes)),
            bytes.len() as u64,
            source.name().to_path_buf(),
        ),
        (Source::Bytes { name, .. }, DataLocation::Detached { file, .. }) => {
            return Err(IoError::Unsupported {
                path: name.to_path_buf(),
                what: format!("detached data file '{file}' when reading from memory"),
            });
        }
        (Source::File(header_path), loc) => {
            let data_path = match loc {
                DataLocation::Local { .. } => header_path.to_path_buf(),
                DataLocation::Detached { file, .. } => resolve_detached(header_path, file),
            };
            let f = File::open(&data_path).map_err(|e| os_error(&data_path, e))?;
            let len = f.metadata().map_err(|e| os_error(&data_path, e))?.len();
            (Box::new(BufReader::new(f)), len, data_path)
        }
    };
    let start = match location {
        DataLocation::Local { offset } => *offset,
        DataLocation::Detached { skip: Some(s), .. } => *s,
        DataLocation::Detached { skip: None, .. } => {
            if encoding != Encoding::Raw {
                return Err(IoError::Unsupported {
                    path: data_path,
                    what: "HeaderSize = -1 (data at the end of the file) with compressed data".to_string(),
                });
            }
            total_len
                .checked_sub(expected)
                .ok_or_else(|| IoError::Truncated {
                    path: data_path.clone(),
                    what: what.to_string(),
                    expected,
                    found: total_len,
                })?
        }
    };
    let available = total_len.saturating_sub(start);
    if start > total_len {
        return Err(IoError::Truncated {
            path: data_path,
            what: format!("{what} (data starts after the end of the file)"),
            expected: start,
            found: total_len,
        });
    }
    reader
        .seek(SeekFrom::Start(start))
        .map_err(|e| os_error(&data_path, e))?;
    let (inner, decoded): (Box<dyn Read + 'a>, bool) = match encoding {
        Encoding::Raw => {
            if available < expected {
                return Err(IoError::Truncated {
                    path: data_path,
                    what: what.to_string(),
                    expected,
                    found: available,
                });
            }
            (Box::new(reader.take(expected)), false)
        }
        Encoding::Zlib { compressed_size } => {
            let size = match compressed_size {
                Some(claimed) if claimed > available => {
                    return Err(IoError::BadCompressedSize {
                        path: data_path,
                        claimed: claimed.to_string(),
                        problem: format!("only {available} bytes follow the header"),
                    });
                }
                Some(claimed) => claimed,
                None => available,
            };
            check_ratio(&data_path, what, expected, size, compressed_size)?;
            (Box::new(ZlibDecoder::new(reader.take(size))), true)
        }
        Encoding::Gzip => {
            check_ratio(&data_path, what, expected, available, None)?;
            (
                Box::new(flate2::read::MultiGzDecoder::new(BufReader::new(
                    reader.take(available),
                ))),
                true,
            )
        }
    };
    Ok(DataStream {
        inner,
        path: data_path,
        what: what.to_string(),
        expected,
        delivered: 0,
        decoded,
    })
}

fn check_ratio(
    path: &Path,
    what: &str,
    expected: u64,
    compressed: u64,
    claimed: Option<u64>,
) -> Result<(), IoError> {
    if expected > compressed.saturating_mul(MAX_DEFLATE_RATIO).saturating_add(1024) {
        let problem = format!(
            "{compressed} compressed bytes cannot hold the {expected} bytes of {what} the dimensions announce"
        );
        return Err(match claimed {
            Some(c) => IoError::BadCompressedSize {
                path: path.to_path_buf(),
                claimed: c.to_string(),
                problem,
            },
            None => IoError::DataSizeMismatch {
                path: path.to_path_buf(),
                what: format!("the compressed {what}"),
                expected,
                found: compressed,
            },
        });
    }
    Ok(())
}

/// `name` relative to the directory of the header (absolute names as they are).
pub(crate) fn resolve_detached(header_path: &Path, name: &str) -> PathBuf {
    let p = Path::new(name);
    if p.is_absolute() {
        p.to_path_buf()
    } else {
        header_path
            .parent()
            .map_or_else(|| p.to_path_buf(), |d| d.join(p))
    }
}

trait ReadSeek: Read + Seek {}
impl<T: Read + Seek> ReadSeek for T {}

impl DataStream<'_> {
    /// Fills `buf` completely with the next bytes of data.
    pub fn read_chunk(&mut self, buf: &mut [u8]) -> Result<(), IoError> {
        let mut filled = 0;
        while filled < buf.len() {
            match self.inner.read(&mut buf[filled..]) {
                Ok(0) => {
                    return Err(IoError::DataSizeMismatch {
                        path: self.path.clone(),
                        what: if self.decoded {
                            format!("the decompressed {}", self.what)
                        } else {
                            self.what.clone()
                        },
                        expected: self.expected,
                        found: self.delivered + filled as u64,
                    });
                }
                Ok(n) => filled += n,
                Err(e) if e.kind() == std::io::ErrorKind::Interrupted => {}
                Err(e) if self.decoded => {
                    return Err(IoError::Decompress {
                        path: self.path.clone(),
                        what: self.what.clone(),
                        problem: e.to_string(),
                    });
                }
                Err(e) => return Err(os_error(&self.path, e)),
            }
        }
        self.delivered += filled as u64;
        Ok(())
    }

    /// Skips the next `n` bytes.
    pub fn skip(&mut self, n: u64) -> Result<(), IoError> {
        let mut buf = vec![0u8; 64 * 1024];
        let mut left = n;
        while left > 0 {
            let k = left.min(buf.len() as u64) as usize;
            self.read_chunk(&mut buf[..k])?;
            left -= k as u64;
        }
        Ok(())
    }

    /// For compressed data, checks that the stream holds nothing more than expected (a `DimSize` that
    /// is too small is as wrong as one that is too large).
    pub fn finish(mut self) -> Result<(), IoError> {
        if !self.decoded {
            return Ok(());
        }
        let mut extra: u64 = 0;
        let mut buf = vec![0u8; 64 * 1024];
        loop {
            match self.inner.read(&mut buf) {
                Ok(0) => break,
                Ok(n) => {
                    extra += n as u64;
                    // Counting stops at 1 GiB: enough to say the size is wrong.
                    if extra > 1 << 30 {
                        break;
                    }
                }
                Err(e) if e.kind() == std::io::ErrorKind::Interrupted => {}
                Err(e) => {
                    return Err(IoError::Decompress {
                        path: self.path,
                        what: self.what,
                        problem: e.to_string(),
                    });
                }
            }
        }
        if extra > 0 {
            return Err(IoError::DataSizeMismatch {
                path: self.path,
                what: format!("the decompressed {}", self.what),
                expected: self.expected,
                found: self.expected + extra,
            });
        }
        Ok(())
    }
}

/// Where MetaImage data lives, from `ElementDataFile` and `HeaderSize`.
pub(crate) fn data_location(header: &MetaHeader, path: &Path) -> Result<DataLocation, IoError> {
    let header_size = match header.get("HeaderSize") {
        None => Some(0),
        Some(v) => match v.parse::<i64>() {
            Ok(-1) => None,
            Ok(n) if n >= 0 => Some(n as u64),
            _ => {
                return Err(IoError::BadNumber {
                    path: path.to_path_buf(),
                    field: "HeaderSize".to_string(),
                    value: v.to_string(),
                    expected: "a byte count or -1".to_string(),
                });
            }
        },
    };
    let Some(file) = header.element_data_file.as_deref() else {
        return Err(IoError::MissingKey {
            path: path.to_path_buf(),
            key: "ElementDataFile".to_string(),
        });
    };
    if eq_ignore_case(file, "LOCAL") {
        return match header_size {
            Some(skip) => Ok(DataLocation::Local {
                offset: header.data_offset + skip,
            }),
            None => Err(IoError::Unsupported {
                path: path.to_path_buf(),
                what: "HeaderSize = -1 with ElementDataFile = LOCAL".to_string(),
            }),
        };
    }
    if eq_ignore_case(file, "LIST") || file.contains('%') || file.split_ascii_whitespace().count() > 1 {
        return Err(IoError::Unsupported {
            path: path.to_path_buf(),
            what: format!("ElementDataFile = {file} (a list or pattern of slice files)"),
        });
    }
    Ok(DataLocation::Detached {
        file: file.to_string(),
        skip: header_size,
    })
}

/// The encoding of MetaImage data, from `CompressedData` and `CompressedDataSize`.
pub(crate) fn encoding(header: &MetaHeader, path: &Path) -> Result<Encoding, IoError> {
    if !header.is_true("CompressedData") {
        return Ok(Encoding::Raw);
    }
    let compressed_size = match header.get("CompressedDataSize") {
        None => None,
        Some(v) => Some(v.parse::<u64>().map_err(|_| IoError::BadCompressedSize {
            path: path.to_path_buf(),
            claimed: v.to_string(),
            problem: "it is not a byte count".to_string(),
        })?),
    };
    if compressed_size == Some(0) {
        return Err(IoError::BadCompressedSize {
            path: path.to_path_buf(),
            claimed: "0".to_string(),
            problem: "compressed data cannot be empty".to_string(),
        });
    }
    Ok(Encoding::Zlib { compressed_size })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn header_keeps_order_and_splits_frame_fields() {
        let text = b"ObjectType = Image\nNDims = 3\nSeq_Frame0001_Timestamp = 2.5\nKinds = a\nKinds = b\nSeq_Framex_Y = 1\nElementDataFile = LOCAL\nBINARY";
        let h = parse_meta_header(&mut &text[..], Path::new("t.mha"), &ReadLimits::default()).unwrap();
        assert_eq!(h.fields.len(), 5);
        assert_eq!(h.get("kinds"), Some("b"));
        assert_eq!(h.frame_fields.len(), 1);
        assert_eq!(h.frame_fields[0].frame, 1);
        assert_eq!(h.frame_fields[0].name, "Timestamp");
        assert_eq!(h.warnings.len(), 1);
        assert_eq!(h.data_offset as usize, text.len() - 6);
    }

    #[test]
    fn header_cap_is_enforced() {
        let text = b"ObjectType = Image\nNDims = 3\nElementDataFile = LOCAL\n";
        let limits = ReadLimits {
            max_header_bytes: 20,
            ..ReadLimits::default()
        };
        let err = parse_meta_header(&mut &text[..], Path::new("t.mha"), &limits).unwrap_err();
        assert!(matches!(err, IoError::TooLarge { .. }), "{err}");
    }
}
