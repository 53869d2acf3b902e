//! NRRD (`.nrrd` with attached data, `.nhdr` with a detached data file): the header, the geometry
//! fields (`space`, `space directions`, `space origin`, `spacings`), raw/gzip/ascii encodings, and
//! the header ITK writes.
//!
//! ```text
//!  NRRD0004
//!  type: unsigned char            dimension: 3          sizes: 147 106 105
//!  space: left-posterior-superior space directions: (0.5,0,0) (0,0.5,0) (0,0,0.5)
//!  space origin: (-74.5,165.6,29.1)  kinds: domain domain domain  encoding: gzip
//!  <blank line, then the data>
//! ```
//! `space directions` are the axis directions scaled by the spacing; a `right-anterior-superior`
//! (RAS) file is converted to LPS by negating x and y, as ITK does.

use std::fmt::Write as _;
use std::fs::File;
use std::io::{BufRead, BufReader, Read, Seek, SeekFrom};
use std::path::Path;

use nalgebra::{Matrix3, Vector3};

use crate::geometry::VolumeGeometry;
use crate::io::ReadLimits;
use crate::io::element::ElementType;
use crate::io::error::{IoError, os_error};
use crate::io::metaio::{self, DataLocation, Encoding, FrameField, FrameFieldName, MetaHeader, Source};
use crate::io::sequence::{DataSpec, Sequence, build_sequence};
use crate::io::text::eq_ignore_case;
use crate::io::volume_files::{VolumeLayout, nrrd_vector};

/// A parsed NRRD header.
#[derive(Debug, Clone, PartialEq, Default)]
pub(crate) struct NrrdHeader {
    /// `field: value` lines, in order (field names as written).
    pub fields: Vec<(String, String)>,
    /// `key:=value` lines, in order.
    pub key_values: Vec<(String, String)>,
    /// Byte offset of attached data (just after the blank line).
    pub data_offset: u64,
    /// Whether a blank line ended the header (attached data follows).
    pub has_attached_data: bool,
}

impl NrrdHeader {
    /// A field by name (case-insensitive; `alias` accepted too, e.g. `data file`/`datafile`).
    pub fn get(&self, name: &str) -> Option<&str> {
        let squash = |s: &str| s.replace(' ', "").to_ascii_lowercase();
        let wanted = squash(name);
        self.fields
            .iter()
            .rev()
            .find(|(k, _)| squash(k) == wanted)
            .map(|(_, v)| v.as_str())
    }
}

/// Reads the header up to the blank line that precedes attached data (or to the end of a `.nhdr`).
pub(crate) fn parse_nrrd_header<R: BufRead>(
    reader: &mut R,
    path: &Path,
    limits: &ReadLimits,
) -> Result<NrrdHeader, IoError> {
    let mut header = NrrdHeader::default();
    let mut consumed: u64 = 0;
    let mut line = Vec::new();
    let mut first = true;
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
        if consumed > limits.max_header_bytes {
            return Err(IoError::TooLarge {
                path: path.to_path_buf(),
                what: "the NRRD header".to_string(),
                needed_bytes: u128::from(consumed),
                cap_bytes: u128::from(limits.max_header_bytes),
            });
        }
        let text = String::from_utf8_lossy(&line);
        let text = text.trim_end_matches(['\n', '\r']);
        if first {
            first = false;
            if !(text.starts_with("NRRD000") && text.len() == 8) {
                return Err(IoError::BadHeader {
                    path: path.to_path_buf(),
                    problem: "not a NRRD file (the first line must be the magic NRRD000N)".to_string(),
                });
            }
            continue;
        }
        if text.is_empty() {
            header.has_attached_data = true;
            break;
        }
        if text.starts_with('#') {
            continue;
        }
        let Some(colon) = text.find(':') else {
            return Err(IoError::BadHeader {
                path: path.to_path_buf(),
                problem: format!(
                    "NRRD header line '{}' has no ':'",
                    text.chars().take(60).collect::<String>()
                ),
            });
        };
        let name = text[..colon].trim().to_string();
        if text[colon + 1..].starts_with('=') {
            header
                .key_values
                .push((name, text[colon + 2..].trim().to_string()));
        } else {
            header.fields.push((name, text[colon + 1..].trim().to_string()));
        }
    }
    if first {
        return Err(IoError::BadHeader {
            path: path.to_path_buf(),
            problem: "empty file".to_string(),
        });
    }
    header.data_offset = consumed;
    Ok(header)
}

/// One entry of `space directions`: a vector or `none`.
pub(crate) fn parse_vectors(path: &Path, field: &str, value: &str) -> Result<Vec<Option<Vec<f64>>>, IoError> {
    let bad = || IoError::BadNumber {
        path: path.to_path_buf(),
        field: field.to_string(),
        value: value.to_string(),
        expected: "vectors like (1,0,0) or 'none'".to_string(),
    };
    let mut out = Vec::new();
    let mut rest = value.trim();
    while !rest.is_empty() {
        if let Some(after) = rest.strip_prefix("none") {
            out.push(None);
            rest = after.trim_start();
        } else if let Some(inner) = rest.strip_prefix('(') {
            let close = inner.find(')').ok_or_else(bad)?;
            let comps = inner[..close]
                .split(',')
                .map(|c| c.trim().parse::<f64>().ok())
                .collect::<Option<Vec<_>>>()
                .ok_or_else(bad)?;
            out.push(Some(comps));
            rest = inner[close + 1..].trim_start();
        } else {
            return Err(bad());
        }
    }
    Ok(out)
}

/// The sign changes that bring a NRRD space into LPS, and its dimension.
fn space_to_lps(path: &Path, space: &str) -> Result<([f64; 3], Option<&'static str>), IoError> {
    let s = space.trim().to_ascii_lowercase();
    Ok(match s.as_str() {
        "left-posterior-superior" | "lps" => ([1.0, 1.0, 1.0], None),
        "right-anterior-superior" | "ras" => ([-1.0, -1.0, 1.0], None),
        "left-anterior-superior" | "las" => ([1.0, -1.0, 1.0], None),
        "scanner-xyz" | "3d-right-handed" | "3d-left-handed" => (
            [1.0, 1.0, 1.0],
            Some("the NRRD space is not anatomical; its axes are taken as LPS"),
        ),
        _ => {
            return Err(IoError::Unsupported {
                path: path.to_path_buf(),
                what: format!("NRRD space '{space}' (3D anatomical spaces only)"),
            });
        }
    })
}

/// Kinds of an axis that holds the components of a pixel.
const CHANNEL_KINDS: &[&str] = &[
    "vector",
    "2-vector",
    "3-vector",
    "4-vector",
    "3-color",
    "rgb-color",
    "4-color",
    "rgba-color",
];

const NON_SPATIAL_KINDS: &[&str] = &[
    "time",
    "list",
    "point",
    "vector",
    "covariant-vector",
    "normal",
    "stub",
    "scalar",
    "complex",
    "2-vector",
    "3-color",
    "rgb-color",
    "hsv-color",
    "xyz-color",
    "4-color",
    "rgba-color",
    "3-vector",
    "3-gradient",
    "3-normal",
    "4-vector",
    "quaternion",
    "2d-symmetric-matrix",
    "2d-masked-symmetric-matrix",
    "2d-matrix",
    "2d-masked-matrix",
    "3d-symmetric-matrix",
    "3d-masked-symmetric-matrix",
    "3d-matrix",
    "3d-masked-matrix",
];

/// The required fields, checked.
pub(crate) struct NrrdBasics {
    pub sizes: Vec<u64>,
    pub element: ElementType,
    pub encoding: Encoding,
    pub ascii: bool,
    pub big_endian: bool,
    pub location: DataLocation,
}

pub(crate) fn basics(header: &NrrdHeader, path: &Path, source_is_file: bool) -> Result<NrrdBasics, IoError> {
    let missing = |key: &str| IoError::MissingKey {
        path: path.to_path_buf(),
        key: key.to_string(),
    };
    let dim_text = header.get("dimension").ok_or_else(|| missing("dimension"))?;
    let dimension = dim_text
        .parse::<usize>()
        .ok()
        .filter(|d| (1..=16).contains(d))
        .ok_or_else(|| IoError::BadNumber {
            path: path.to_path_buf(),
            field: "dimension".to_string(),
            value: dim_text.to_string(),
            expected: "an axis count from 1 to 16".to_string(),
        })?;
    let sizes_text = header.get("sizes").ok_or_else(|| missing("sizes"))?;
    let sizes = metaio::parse_dims(path, "sizes", sizes_text)?;
    if sizes.len() != dimension {
        return Err(IoError::BadHeader {
            path: path.to_path_buf(),
            problem: format!("sizes has {} values but dimension = {dimension}", sizes.len()),
        });
    }
    let type_text = header.get("type").ok_or_else(|| missing("type"))?;
    let element = ElementType::from_nrrd(type_text).ok_or_else(|| IoError::UnknownElementType {
        path: path.to_path_buf(),
        field: "type".to_string(),
        value: type_text.to_string(),
    })?;
    let enc_text = header.get("encoding").ok_or_else(|| missing("encoding"))?;
    let (encoding, ascii) = match enc_text.to_ascii_lowercase().as_str() {
        "raw" => (Encoding::Raw, false),
        "gzip" | "gz" => (Encoding::Gzip, false),
        "ascii" | "text" | "txt" => (Encoding::Raw, true),
        other => {
            return Err(IoError::Unsupported {
                path: path.to_path_buf(),
                what: format!("NRRD encoding '{other}' (raw, gzip and ascii are read)"),
            });
        }
    };
    let big_endian = match header.get("endian") {
        Some(e) if eq_ignore_case(e, "big") => true,
        Some(e) if eq_ignore_case(e, "little") => false,
        Some(e) => {
            return Err(IoError::BadHeader {
                path: path.to_path_buf(),
                problem: format!("endian: {e} (little or big)"),
            });
        }
        None if element.size_bytes() > 1 && !ascii => return Err(missing("endian")),
        None => false,
    };
    let byte_skip = match header.get("byte skip") {
        None => Some(0),
        Some(v) => match v.parse::<i64>() {
            Ok(-1) if !ascii && encoding == Encoding::Raw => None,
            Ok(n) if n >= 0 => Some(n as u64),
            _ => {
                return Err(IoError::BadNumber {
                    path: path.to_path_buf(),
                    field: "byte skip".to_string(),
                    value: v.to_string(),
                    expected: "a byte count (or -1 for raw data at the end of the file)".to_string(),
                });
            }
        },
    };
    let line_skip = match header.get("line skip") {
        None => 0,
        Some(v) => v.parse::<u64>().map_err(|_| IoError::BadNumber {
            path: path.to_path_buf(),
            field: "line skip".to_string(),
            value: v.to_string(),
            expected: "a line count".to_string(),
        })?,
    };
    let mut location = if let Some(file) = header.get("data file") {
        {
            let tokens: Vec<&str> = file.split_ascii_whitespace().collect();
            if tokens.len() != 1 || eq_ignore_case(tokens[0], "LIST") {
                return Err(IoError::Unsupported {
                    path: path.to_path_buf(),
                    what: format!("data file: {file} (a list or pattern of data files)"),
                });
            }
            DataLocation::Detached {
                file: tokens[0].to_string(),
                skip: byte_skip,
            }
        }
    } else {
        {
            if !header.has_attached_data {
                return Err(IoError::Truncated {
                    path: path.to_path_buf(),
                    what: "NRRD header (no blank line before the data, and no data file)".to_string(),
                    expected: header.data_offset + 1,
                    found: header.data_offset,
                });
            }
            match byte_skip {
                Some(skip) => DataLocation::Local {
                    offset: header.data_offset + skip,
                },
                None => {
                    return Err(IoError::Unsupported {
                        path: path.to_path_buf(),
                        what: "byte skip: -1 with attached data".to_string(),
                    });
                }
            }
        }
    };
    if line_skip > 0 {
        location = skip_lines(path, location, line_skip, source_is_file)?;
    }
    Ok(NrrdBasics {
        sizes,
        element,
        encoding,
        ascii,
        big_endian: big_endian && !ascii,
        location,
    })
}

/// Applies `line skip` to a data location (before the byte skip, as NRRD defines it).
fn skip_lines(
    path: &Path,
    location: DataLocation,
    lines: u64,
    source_is_file: bool,
) -> Result<DataLocation, IoError> {
    let (file_path, start, extra) = match &location {
        DataLocation::Local { offset } => (path.to_path_buf(), *offset, 0),
        DataLocation::Detached { file, skip } => (metaio::resolve_detached(path, file), 0, skip.unwrap_or(0)),
    };
    if !source_is_file {
        return Err(IoError::Unsupported {
            path: path.to_path_buf(),
            what: "line skip when reading from memory".to_string(),
        });
    }
    let f = File::open(&file_path).map_err(|e| os_error(&file_path, e))?;
    let mut reader = BufReader::new(f);
    reader
        .seek(SeekFrom::Start(start))
        .map_err(|e| os_error(&file_path, e))?;
    let mut buf = Vec::new();
    for skipped in 0..lines {
        buf.clear();
        let n = reader
            .by_ref()
            .take(1 << 20)
            .read_until(b'\n', &mut buf)
            .map_err(|e| os_error(&file_path, e))?;
        if n == 0 {
            return Err(IoError::Truncated {
                path: file_path,
                what: "lines to skip before the data (line skip)".to_string(),
                expected: lines,
                found: skipped,
            });
        }
    }
    let pos = reader.stream_position().map_err(|e| os_error(&file_path, e))?;
    Ok(match location {
        DataLocation::Local { offset } => DataLocation::Local {
            offset: pos + (offset - start),
        },
        DataLocation::Detached { file, skip } => DataLocation::Detached {
            file,
            skip: skip.map(|_| pos + extra),
        },
    })
}

/// The layout of a NRRD volume: up to three spatial axes, optionally a leading channel axis.
pub(crate) fn volume_layout(header: &NrrdHeader, path: &Path) -> Result<VolumeLayout, IoError> {
    let b = basics(header, path, true)?;
    let dimension = b.sizes.len();
    let mut warnings = Vec::new();
    let kinds: Option<Vec<String>> = header
        .get("kinds")
        .map(|k| k.split_ascii_whitespace().map(str::to_ascii_lowercase).collect());
    if let Some(k) = &kinds
        && k.len() != dimension
    {
        return Err(IoError::BadHeader {
            path: path.to_path_buf(),
            problem: format!("kinds has {} entries but dimension = {dimension}", k.len()),
        });
    }
    let (signs, space_dim) = match (header.get("space"), header.get("space dimension")) {
        (Some(space), _) => {
            let (signs, warning) = space_to_lps(path, space)?;
            warnings.extend(warning.map(str::to_string));
            (signs, 3usize)
        }
        (None, Some(sd)) => {
            let d = sd
                .parse::<usize>()
                .ok()
                .filter(|d| (1..=3).contains(d))
                .ok_or_else(|| IoError::Unsupported {
                    path: path.to_path_buf(),
                    what: format!("space dimension: {sd} (1 to 3 spatial dimensions)"),
                })?;
            ([1.0, 1.0, 1.0], d)
        }
        (None, None) => ([1.0, 1.0, 1.0], 3),
    };
    let directions = match header.get("space directions") {
        Some(v) => {
            let d = parse_vectors(path, "space directions", v)?;
            if d.len() != dimension {
                return Err(IoError::BadHeader {
                    path: path.to_path_buf(),
                    problem: format!(
                        "space directions has {} entries but dimension = {dimension}",
                        d.len()
                    ),
                });
            }
            if d.iter().flatten().any(|v| v.len() != space_dim) {
                return Err(IoError::BadHeader {
                    path: path.to_path_buf(),
                    problem: format!("space directions vectors must have {space_dim} components"),
                });
            }
            Some(d)
        }
        None => None,
    };
    let is_spatial = |axis: usize| -> bool {
        match &directions {
            Some(d) => d[axis].is_some(),
            None => kinds
                .as_ref()
                .is_none_or(|k| !NON_SPATIAL_KINDS.contains(&k[axis].as_str())),
        }
    };
    let spatial_axes: Vec<usize> = (0..dimension).filter(|a| is_spatial(*a)).collect();
    let other_axes: Vec<usize> = (0..dimension).filter(|a| !is_spatial(*a)).collect();
    if spatial_axes.is_empty() || spatial_axes.len() > 3 {
        return Err(IoError::Unsupported {
            path: path.to_path_buf(),
            what: format!("{} spatial axes (a volume has 1 to 3)", spatial_axes.len()),
        });
    }
    let channels = match other_axes[..] {
        [] => 1,
        [0] => u32::try_from(b.sizes[0]).map_err(|_| IoError::BadHeader {
            path: path.to_path_buf(),
            problem: format!("{} components per voxel", b.sizes[0]),
        })?,
        _ => {
            return Err(IoError::Unsupported {
                path: path.to_path_buf(),
                what: "non-spatial axes other than a leading component axis (e.g. time)".to_string(),
            });
        }
    };
    let mut dims = [1u64; 3];
    let mut spacing = [1.0f64; 3];
    let mut direction = Matrix3::identity();
    let mut columns_given = 0;
    for (slot, &axis) in spatial_axes.iter().enumerate() {
        dims[slot] = b.sizes[axis];
        if let Some(d) = &directions {
            let v = d[axis].as_ref().map_or_else(Vec::new, Clone::clone);
            let mut col = Vector3::zeros();
            for (c, value) in v.iter().enumerate() {
                col[c] = value * signs[c];
            }
            let norm = col.norm();
            if !norm.is_finite() || norm == 0.0 {
                return Err(IoError::BadHeader {
                    path: path.to_path_buf(),
                    problem: format!("space direction of axis {axis} has zero or non-finite length"),
                });
            }
            spacing[slot] = norm;
            direction.set_column(slot, &(col / norm));
            columns_given += 1;
        }
    }
    if directions.is_none()
        && let Some(s) = header.get("spacings")
    {
        let values: Vec<f64> = s
            .split_ascii_whitespace()
            .map(|t| t.parse::<f64>().unwrap_or(f64::NAN))
            .collect();
        if values.len() != dimension {
            return Err(IoError::BadHeader {
                path: path.to_path_buf(),
                problem: format!("spacings has {} values but dimension = {dimension}", values.len()),
            });
        }
        for (slot, &axis) in spatial_axes.iter().enumerate() {
            if values[axis].is_finite() {
                spacing[slot] = values[axis].abs();
            }
        }
    }
    // Fewer than three spatial axes: complete the frame to a right-handed one.
    if columns_given == 2 {
        let c2 = direction.column(0).cross(&direction.column(1));
        let n = c2.norm();
        if n > 0.0 {
            direction.set_column(2, &(c2 / n));
        }
    } else if columns_given == 1 {
        let c0: Vector3<f64> = direction.column(0).into();
        let helper = if c0.x.abs() < 0.9 {
            Vector3::x()
        } else {
            Vector3::y()
        };
        let c1 = (helper - c0 * c0.dot(&helper)).normalize();
        direction.set_column(1, &c1);
        direction.set_column(2, &c0.cross(&c1));
    }
    let mut origin = [0.0f64; 3];
    if let Some(o) = header.get("space origin") {
        let v = parse_vectors(path, "space origin", o)?;
        match &v[..] {
            [Some(comps)] if comps.len() == space_dim => {
                for (c, value) in comps.iter().enumerate() {
                    origin[c] = value * signs[c];
                }
            }
            _ => {
                return Err(IoError::BadNumber {
                    path: path.to_path_buf(),
                    field: "space origin".to_string(),
                    value: o.to_string(),
                    expected: format!("one vector of {space_dim} components"),
                });
            }
        }
    }
    let mut all = header.fields.clone();
    all.extend(
        header
            .key_values
            .iter()
            .map(|(k, v)| (format!("{k}:"), v.clone())),
    );
    Ok(VolumeLayout {
        dims,
        spacing,
        origin,
        direction,
        element: b.element,
        channels,
        big_endian: b.big_endian,
        location: b.location,
        encoding: b.encoding,
        ascii: b.ascii,
        header: all,
        warnings,
    })
}

/// A PLUS NRRD sequence (`vtkIGSIONrrdSequenceIO`): `kinds` with `domain`s, a `list`/`time` axis and
/// an optional leading `vector` (channels) axis; `ultrasound image orientation:=` and `... type:=`
/// key/values; per-frame `Seq_FrameNNNN_<Name>:=` key/values, with `Status` for the image status.
/// Translated to the MetaImage vocabulary and read by the same code as `.igs.mha` files.
pub(crate) fn build_nrrd_sequence(
    header: &NrrdHeader,
    source: Source<'_>,
    limits: &ReadLimits,
) -> Result<Sequence, IoError> {
    let path = source.name();
    let b = basics(header, path, matches!(source, Source::File(_)))?;
    if b.ascii {
        return Err(IoError::Unsupported {
            path: path.to_path_buf(),
            what: "ASCII-encoded NRRD sequences".to_string(),
        });
    }
    let kinds: Vec<String> = if let Some(k) = header.get("kinds") {
        k.split_ascii_whitespace().map(str::to_string).collect()
    } else {
        let mut k = vec!["domain".to_string(); b.sizes.len().saturating_sub(1)];
        k.push(if b.sizes.len() > 2 { "list" } else { "domain" }.to_string());
        k
    };
    if kinds.len() != b.sizes.len() {
        return Err(IoError::BadHeader {
            path: path.to_path_buf(),
            problem: format!(
                "kinds has {} entries but dimension = {}",
                kinds.len(),
                b.sizes.len()
            ),
        });
    }
    let mut meta = MetaHeader::default();
    let mut channels = 1u64;
    for (k, &size) in kinds.iter().zip(&b.sizes) {
        if CHANNEL_KINDS.contains(&k.to_ascii_lowercase().as_str()) {
            channels = size;
        }
    }
    let sizes: Vec<String> = b.sizes.iter().map(u64::to_string).collect();
    meta.fields.push(("NDims".to_string(), b.sizes.len().to_string()));
    meta.fields.push(("DimSize".to_string(), sizes.join(" ")));
    meta.fields.push(("Kinds".to_string(), kinds.join(" ")));
    meta.fields
        .push(("ElementType".to_string(), b.element.meta_name().to_string()));
    meta.fields
        .push(("ElementNumberOfChannels".to_string(), channels.to_string()));
    for (key, value) in &header.key_values {
        match metaio::frame_field_name(key) {
            FrameFieldName::Frame(frame, field) => {
                // IGSIO's NRRD sequences call the image status "Status".
                let name = if field == "Status" { "ImageStatus" } else { field };
                meta.frame_fields.push(FrameField {
                    frame,
                    name: name.to_string(),
                    value: value.clone(),
                });
            }
            FrameFieldName::TooLarge => {
                return Err(IoError::BadHeader {
                    path: path.to_path_buf(),
                    problem: format!("frame number in '{key}' is too large"),
                });
            }
            FrameFieldName::Malformed => {
                meta.warnings.push(format!(
                    "cannot get the frame number from '{key}', skipped (as PLUS does)"
                ));
            }
            FrameFieldName::NotFrame => {
                if key == "ultrasound image orientation" {
                    meta.fields
                        .push(("UltrasoundImageOrientation".to_string(), value.clone()));
                } else if key == "ultrasound image type" {
                    meta.fields
                        .push(("UltrasoundImageType".to_string(), value.clone()));
                }
            }
        }
    }
    let mut seq = build_sequence(
        &meta,
        source,
        limits,
        Some(DataSpec {
            location: b.location,
            encoding: b.encoding,
            big_endian: b.big_endian,
        }),
    )?;
    // Keep the NRRD header as written.
    let mut all = header.fields.clone();
    all.extend(
        header
            .key_values
            .iter()
            .filter(|(k, _)| matches!(metaio::frame_field_name(k), FrameFieldName::NotFrame))
            .map(|(k, v)| (format!("{k}:"), v.clone())),
    );
    seq.header = all;
    Ok(seq)
}

/// Reads a PLUS NRRD sequence from bytes (attached data only); `name` is used in messages.
pub fn parse_nrrd_sequence_from_bytes(
    bytes: &[u8],
    name: &Path,
    limits: &ReadLimits,
) -> Result<Sequence, IoError> {
    let header = parse_nrrd_header(&mut &bytes[..], name, limits)?;
    build_nrrd_sequence(&header, Source::Bytes { name, bytes }, limits)
}

/// Reads `count` numbers of ASCII data and returns them as little-endian bytes of the element type.
pub(crate) fn read_ascii_data(
    layout: &VolumeLayout,
    source: Source<'_>,
    count: u64,
    limits: &ReadLimits,
) -> Result<Vec<u8>, IoError> {
    let path = source.name().to_path_buf();
    let text: Vec<u8> = match (source, &layout.location) {
        (Source::Bytes { bytes, .. }, DataLocation::Local { offset }) => {
            bytes.get(*offset as usize..).unwrap_or(&[]).to_vec()
        }
        (Source::Bytes { .. }, DataLocation::Detached { file, .. }) => {
            return Err(IoError::Unsupported {
                path,
                what: format!("detached data file '{file}' when reading from memory"),
            });
        }
        (Source::File(header_path), loc) => {
            let (data_path, start) = match loc {
                DataLocation::Local { offset } => (header_path.to_path_buf(), *offset),
                DataLocation::Detached { file, skip } => {
                    (metaio::resolve_detached(header_path, file), skip.unwrap_or(0))
                }
            };
            let mut f = File::open(&data_path).map_err(|e| os_error(&data_path, e))?;
            f.seek(SeekFrom::Start(start))
                .map_err(|e| os_error(&data_path, e))?;
            let mut buf = Vec::new();
            f.take(limits.max_bytes.saturating_add(1))
                .read_to_end(&mut buf)
                .map_err(|e| os_error(&data_path, e))?;
            if buf.len() as u64 > limits.max_bytes {
                return Err(IoError::TooLarge {
                    path: data_path,
                    what: "the ASCII data".to_string(),
                    needed_bytes: buf.len() as u128,
                    cap_bytes: u128::from(limits.max_bytes),
                });
            }
            buf
        }
    };
    let text = String::from_utf8_lossy(&text);
    let mut out = Vec::with_capacity((count as usize).saturating_mul(layout.element.size_bytes()));
    let mut n = 0u64;
    for token in text.split_ascii_whitespace() {
        if n == count {
            break;
        }
        let v: f64 = token.parse().map_err(|_| IoError::BadNumber {
            path: path.clone(),
            field: format!("ASCII value {n}"),
            value: token.chars().take(40).collect(),
            expected: "a number".to_string(),
        })?;
        push_le(v, layout.element, &mut out);
        n += 1;
    }
    if n < count {
        return Err(IoError::DataSizeMismatch {
            path,
            what: "the ASCII data".to_string(),
            expected: count,
            found: n,
        });
    }
    Ok(out)
}

fn push_le(v: f64, t: ElementType, out: &mut Vec<u8>) {
    match t {
        ElementType::U8 => out.push(v as u8),
        ElementType::I8 => out.extend_from_slice(&(v as i8).to_le_bytes()),
        ElementType::U16 => out.extend_from_slice(&(v as u16).to_le_bytes()),
        ElementType::I16 => out.extend_from_slice(&(v as i16).to_le_bytes()),
        ElementType::U32 => out.extend_from_slice(&(v as u32).to_le_bytes()),
        ElementType::I32 => out.extend_from_slice(&(v as i32).to_le_bytes()),
        ElementType::U64 => out.extend_from_slice(&(v as u64).to_le_bytes()),
        ElementType::I64 => out.extend_from_slice(&(v as i64).to_le_bytes()),
        ElementType::F32 => out.extend_from_slice(&(v as f32).to_le_bytes()),
        ElementType::F64 => out.extend_from_slice(&v.to_le_bytes()),
    }
}

/// The header ITK's `NrrdImageIO` writes for a 3D scalar volume in LPS.
pub(crate) fn nrrd_volume_header(
    geometry: &VolumeGeometry,
    element: ElementType,
    gzip: bool,
    data_file: Option<&str>,
) -> String {
    let mut h = String::from(
        "NRRD0004\n# Complete NRRD file format specification at:\n# http://teem.sourceforge.net/nrrd/format.html\n",
    );
    let _ = writeln!(h, "type: {}", element.nrrd_name());
    h.push_str("dimension: 3\nspace: left-posterior-superior\n");
    let [nx, ny, nz] = geometry.dims;
    let _ = writeln!(h, "sizes: {nx} {ny} {nz}");
    let dirs: Vec<String> = (0..3)
        .map(|axis| {
            let col: Vec<f64> = (0..3)
                .map(|c| geometry.direction[(c, axis)] * geometry.spacing_mm[axis])
                .collect();
            nrrd_vector(&col)
        })
        .collect();
    let _ = writeln!(h, "space directions: {}", dirs.join(" "));
    h.push_str("kinds: domain domain domain\n");
    if element.size_bytes() > 1 {
        h.push_str("endian: little\n");
    }
    let _ = writeln!(h, "encoding: {}", if gzip { "gzip" } else { "raw" });
    let _ = writeln!(h, "space origin: {}", nrrd_vector(geometry.origin_mm.as_slice()));
    match data_file {
        Some(f) => {
            let _ = writeln!(h, "data file: {f}");
        }
        None => h.push('\n'),
    }
    h
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn vectors_parse_with_spaces_and_none() {
        let v = parse_vectors(Path::new("t"), "space directions", "(1, 0,0) none (0,0.5,0)").unwrap();
        assert_eq!(
            v,
            vec![Some(vec![1.0, 0.0, 0.0]), None, Some(vec![0.0, 0.5, 0.0])]
        );
        assert!(parse_vectors(Path::new("t"), "space directions", "(1,0").is_err());
        assert!(parse_vectors(Path::new("t"), "space directions", "[1,0,0]").is_err());
    }
}
