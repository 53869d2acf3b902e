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

use std::collections::BTreeMap;
use std::fmt::Write as _;
use std::fs::File;
use std::io::{BufReader, BufWriter, Seek, SeekFrom, Write};
use std::path::{Path, PathBuf};

use flate2::Compression;
use flate2::write::ZlibEncoder;
use nalgebra::Matrix4;

use crate::image::GrayImage;
use crate::io::element::{
    ConversionStats, ElementType, PixelConversion, channels_convertible, convert_to_u8,
};
use crate::io::error::{IoError, os_error};
use crate::io::metaio::{self, MetaHeader, Source};
use crate::io::orientation::{
    ApplyFlipError, FlipError, UsImageOrientation, UsImageType, apply_flip_2d, flip_axes,
};
use crate::io::text::{eq_ignore_case, format_f64, parse_f64s};
use crate::io::transforms::{ToolStatus, TransformError, TransformName};
use crate::io::{ReadLimits, checked_bytes};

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

/// Reads a PLUS sequence: a metafile (`.mha`, or `.mhd` with its `.raw`/`.zraw`), or PLUS's NRRD
/// sequence (`.igs.nrrd`, `.nhdr`).
pub fn read_sequence(path: &Path, limits: &ReadLimits) -> Result<Sequence, IoError> {
    let file = File::open(path).map_err(|e| os_error(path, e))?;
    let mut reader = BufReader::new(file);
    let ext = path.extension().and_then(|e| e.to_str()).unwrap_or("");
    if eq_ignore_case(ext, "nrrd") || eq_ignore_case(ext, "nhdr") {
        let header = crate::io::nrrd::parse_nrrd_header(&mut reader, path, limits)?;
        drop(reader);
        return crate::io::nrrd::build_nrrd_sequence(&header, Source::File(path), limits);
    }
    let header = metaio::parse_meta_header(&mut reader, path, limits)?;
    drop(reader);
    build_sequence(&header, Source::File(path), limits, None)
}

/// Reads a sequence from bytes (header and LOCAL data); `name` is used in messages.
pub fn parse_sequence_from_bytes(
    bytes: &[u8],
    name: &Path,
    limits: &ReadLimits,
) -> Result<Sequence, IoError> {
    let header = metaio::parse_meta_header(&mut &bytes[..], name, limits)?;
    build_sequence(&header, Source::Bytes { name, bytes }, limits, None)
}

/// Frame layout of a sequence, read with IGSIO's rules (`ReadImageHeader`).
struct Layout {
    width: u64,
    height: u64,
    frames: u64,
}

fn sequence_layout(header: &MetaHeader, path: &Path, warnings: &mut Vec<String>) -> Result<Layout, IoError> {
    let bad = |problem: String| IoError::BadHeader {
        path: path.to_path_buf(),
        problem,
    };
    let ndims = match header.get("NDims") {
        None => 3,
        Some(v) => v
            .parse::<u32>()
            .ok()
            .filter(|n| (2..=4).contains(n))
            .ok_or_else(|| bad(format!("NDims = {v}: PLUS reads 2, 3 or 4 dimensions")))?,
    };
    let kinds: Vec<String> = match header.get("Kinds") {
        Some(k) => k.split_ascii_whitespace().map(str::to_string).collect(),
        None if ndims == 2 => {
            warnings.push(
                "Kinds is missing and NDims = 2: read as one 2D frame (PLUS would take the second dimension as time)"
                    .to_string(),
            );
            vec!["domain".into(), "domain".into()]
        }
        None => {
            warnings.push("Kinds is missing: the last dimension is taken as time (as PLUS does)".to_string());
            let mut k = vec!["domain".to_string(); ndims as usize - 1];
            k.push("list".into());
            k
        }
    };
    let dim_text = header.get("DimSize").ok_or_else(|| IoError::MissingKey {
        path: path.to_path_buf(),
        key: "DimSize".to_string(),
    })?;
    let dims = metaio::parse_dims(path, "DimSize", dim_text)?;
    if dims.len() != kinds.len() {
        return Err(bad(format!(
            "DimSize has {} values but Kinds has {} entries",
            dims.len(),
            kinds.len()
        )));
    }
    let mut spatial = [1u64; 3];
    let mut spatial_count = 0;
    let mut frames = 1u64;
    for (kind, &size) in kinds.iter().zip(&dims) {
        if eq_ignore_case(kind, "domain") {
            if spatial_count == 3 {
                if size > 1 {
                    return Err(bad(
                        "more than 3 spatial dimensions (PLUS supports up to 3)".to_string()
                    ));
                }
            } else {
                spatial[spatial_count] = size;
            }
            spatial_count += 1;
        } else if eq_ignore_case(kind, "time") || eq_ignore_case(kind, "list") {
            frames = size;
        }
    }
    if spatial[0] == 0 || spatial[1] == 0 {
        spatial = [0, 0, 0];
    }
    if spatial[2] > 1 {
        return Err(IoError::Unsupported {
            path: path.to_path_buf(),
            what: format!(
                "frames of {}x{}x{} voxels (a sequence of 3D images; read a single volume with read_volume)",
                spatial[0], spatial[1], spatial[2]
            ),
        });
    }
    if spatial[2] == 0 {
        spatial = [0, 0, 0];
    }
    Ok(Layout {
        width: spatial[0],
        height: spatial[1],
        frames,
    })
}

/// The per-frame fields grouped by frame, with IGSIO's meaning.
fn frames_from_fields(
    header: &MetaHeader,
    frame_count: usize,
    path: &Path,
    warnings: &mut Vec<String>,
) -> Result<Vec<SequenceFrame>, IoError> {
    let mut grouped: Vec<Vec<(&str, &str)>> = vec![Vec::new(); frame_count];
    for f in &header.frame_fields {
        let Some(slot) = usize::try_from(f.frame).ok().and_then(|i| grouped.get_mut(i)) else {
            return Err(IoError::BadHeader {
                path: path.to_path_buf(),
                problem: format!(
                    "field Seq_Frame{:04}_{} refers to frame {} but DimSize announces {frame_count} frames",
                    f.frame, f.name, f.frame
                ),
            });
        };
        // A repeated field replaces the earlier value, as in IGSIO's field map.
        if let Some(existing) = slot.iter_mut().find(|(k, _)| *k == f.name) {
            existing.1 = &f.value;
        } else {
            slot.push((&f.name, &f.value));
        }
    }
    grouped
        .into_iter()
        .enumerate()
        .map(|(index, fields)| frame_from_fields(index, &fields, path, warnings))
        .collect()
}

fn ends_with_ignore_case(s: &str, suffix: &str) -> bool {
    s.len() > suffix.len()
        && s.is_char_boundary(s.len() - suffix.len())
        && eq_ignore_case(&s[s.len() - suffix.len()..], suffix)
}

fn frame_from_fields(
    index: usize,
    fields: &[(&str, &str)],
    path: &Path,
    warnings: &mut Vec<String>,
) -> Result<SequenceFrame, IoError> {
    let mut frame = SequenceFrame {
        image: None,
        timestamp_s: None,
        image_status_ok: true,
        transforms: Vec::new(),
        fields: Vec::new(),
    };
    // Transform fields first, so that their statuses can be attached wherever they appear.
    let mut transform_fields: Vec<&str> = Vec::new();
    for &(name, value) in fields {
        if ends_with_ignore_case(name, "Transform") {
            let base = &name[..name.len() - "Transform".len()];
            match TransformName::parse(base) {
                Ok(tn) => {
                    let numbers =
                        parse_f64s(value)
                            .filter(|v| v.len() == 16)
                            .ok_or_else(|| IoError::BadNumber {
                                path: path.to_path_buf(),
                                field: format!("frame {index}: {name}"),
                                value: value.to_string(),
                                expected: "16 numbers (a row-major 4x4 matrix)".to_string(),
                            })?;
                    frame.transforms.push(NamedTransform {
                        name: tn,
                        matrix: Matrix4::from_row_slice(&numbers),
                        status: None,
                    });
                    transform_fields.push(name);
                }
                Err(e) => {
                    if index == 0 {
                        warnings.push(format!("per-frame field {name} is kept as a plain field: {e}"));
                    }
                }
            }
        }
    }
    for &(name, value) in fields {
        if eq_ignore_case(name, "Timestamp") {
            let t = value.parse::<f64>().map_err(|_| IoError::BadNumber {
                path: path.to_path_buf(),
                field: format!("frame {index}: Timestamp"),
                value: value.to_string(),
                expected: "a number of seconds".to_string(),
            })?;
            frame.timestamp_s = Some(t);
        } else if eq_ignore_case(name, "ImageStatus") {
            frame.image_status_ok = eq_ignore_case(value, "OK");
        } else if transform_fields.contains(&name) {
            // Already taken.
        } else if ends_with_ignore_case(name, "TransformStatus") {
            let base = &name[..name.len() - "Status".len()];
            if let Some(pos) = transform_fields.iter().position(|t| eq_ignore_case(t, base)) {
                frame.transforms[pos].status = Some(ToolStatus::parse(value));
            } else {
                frame.fields.push((name.to_string(), value.to_string()));
            }
        } else {
            frame.fields.push((name.to_string(), value.to_string()));
        }
    }
    Ok(frame)
}

/// Where and how the pixel data of a sequence is stored, when the container is not MetaImage.
pub(crate) struct DataSpec {
    pub location: metaio::DataLocation,
    pub encoding: metaio::Encoding,
    pub big_endian: bool,
}

pub(crate) fn build_sequence(
    header: &MetaHeader,
    source: Source<'_>,
    limits: &ReadLimits,
    data: Option<DataSpec>,
) -> Result<Sequence, IoError> {
    let path = source.name().to_path_buf();
    let mut warnings = header.warnings.clone();
    let layout = sequence_layout(header, &path, &mut warnings)?;
    if layout.frames > limits.max_frames {
        return Err(IoError::TooLarge {
            path,
            what: format!("{} frames", layout.frames),
            needed_bytes: u128::from(layout.frames) * std::mem::size_of::<SequenceFrame>() as u128,
            cap_bytes: u128::from(limits.max_frames) * std::mem::size_of::<SequenceFrame>() as u128,
        });
    }
    let frame_count = layout.frames as usize;
    let mut frames = frames_from_fields(header, frame_count, &path, &mut warnings)?;
    let has_images = layout.width > 0 && layout.height > 0;
    let mut sequence = Sequence {
        frames: Vec::new(),
        image_size: [0, 0],
        orientation_on_disk: UsImageOrientation::Undefined,
        orientation: UsImageOrientation::Undefined,
        image_type: UsImageType::Undefined,
        conversion: None,
        header: header.fields.clone(),
        source: path.clone(),
        warnings: Vec::new(),
    };
    if !has_images {
        for f in &mut frames {
            f.image = None;
        }
        sequence.frames = frames;
        sequence.warnings = warnings;
        return Ok(sequence);
    }
    if let Some(b) = header.get("BinaryData")
        && !eq_ignore_case(b, "true")
    {
        return Err(IoError::Unsupported {
            path,
            what: "BinaryData = False (ASCII pixel data; PLUS reads only binary data)".to_string(),
        });
    }
    let (width, height) = (
        u32::try_from(layout.width).map_err(|_| too_wide(&path, layout.width))?,
        u32::try_from(layout.height).map_err(|_| too_wide(&path, layout.height))?,
    );
    let element = metaio::element_type(header, &path)?;
    let channels = metaio::channels(header, &path)?;
    if !channels_convertible(channels) {
        return Err(IoError::Unsupported {
            path,
            what: format!(
                "{channels} channels per pixel (1, 3 = RGB or 4 = RGBA can be reduced to grey levels)"
            ),
        });
    }
    let image_type = header
        .get("UltrasoundImageType")
        .map_or(UsImageType::Brightness, UsImageType::parse);
    let orientation_on_disk = if let Some(v) = header.get("UltrasoundImageOrientation") {
        UsImageOrientation::parse(v)
    } else {
        warnings.push("UltrasoundImageOrientation is missing: MF assumed".to_string());
        UsImageOrientation::Mf
    };
    let orientation = image_type.orientation_in_memory(orientation_on_disk);
    let orientation_text = header
        .get("UltrasoundImageOrientation")
        .unwrap_or("MF")
        .to_string();
    let flip = flip_axes(orientation_on_disk, image_type, orientation).map_err(|e| match e {
        FlipError::UndefinedInput | FlipError::NoRule => IoError::UnsupportedOrientation {
            path: path.clone(),
            from: orientation_text.clone(),
            to: orientation.igsio_name().to_string(),
        },
        FlipError::RfNotInRows => IoError::Unsupported {
            path: path.clone(),
            what: format!(
                "RF data ({}) with UltrasoundImageOrientation {orientation_text}: scan lines must be image rows (FM, FU, NM, NU)",
                image_type.igsio_name()
            ),
        },
    })?;
    let pixel_count = layout.width * layout.height;
    let frame_bytes = checked_bytes(
        &path,
        "one frame",
        u128::from(pixel_count) * u128::from(channels) * element.size_bytes() as u128,
        limits,
    )?;
    let total = checked_bytes(
        &path,
        "the pixel data",
        u128::from(frame_bytes) * u128::from(layout.frames),
        limits,
    )?;
    let (location, encoding, big_endian) = match data {
        Some(d) => (d.location, d.encoding, d.big_endian),
        None => (
            metaio::data_location(header, &path)?,
            metaio::encoding(header, &path)?,
            metaio::big_endian(header),
        ),
    };
    let mut stream = metaio::open_data(source, &location, encoding, total, "pixel data", limits)?;
    let mut raw = vec![0u8; frame_bytes as usize];
    let mut stats = ConversionStats::default();
    for (index, frame) in frames.iter_mut().enumerate() {
        if !frame.image_status_ok {
            stream.skip(frame_bytes)?;
            continue;
        }
        stream.read_chunk(&mut raw)?;
        let mut pixels = Vec::with_capacity(pixel_count as usize);
        convert_to_u8(
            &raw,
            element,
            big_endian,
            channels,
            pixel_count as usize,
            &mut stats,
            &mut pixels,
        );
        apply_flip_2d(&mut pixels, width as usize, height as usize, flip).map_err(|e| match e {
            ApplyFlipError::TransposeOf2d => IoError::Unsupported {
                path: path.clone(),
                what: format!("UltrasoundImageOrientation {orientation_text} transposes slices, which needs 3D frames"),
            },
            ApplyFlipError::OddPairs => IoError::BadHeader {
                path: path.clone(),
                problem: format!(
                    "frame {index}: {} data cannot be flipped with an odd number of rows/columns ({width}x{height})",
                    image_type.igsio_name()
                ),
            },
        })?;
        frame.image = Some(
            GrayImage::new(width, height, pixels).map_err(|e| IoError::BadHeader {
                path: path.clone(),
                problem: e.to_string(),
            })?,
        );
    }
    stream.finish()?;
    if element != ElementType::U8 || channels != 1 {
        sequence.conversion = Some(PixelConversion {
            source_type: element,
            source_channels: channels,
            values_rounded: stats.rounded,
            values_clamped: stats.clamped,
        });
    }
    sequence.frames = frames;
    sequence.image_size = [width, height];
    sequence.orientation_on_disk = orientation_on_disk;
    sequence.orientation = orientation;
    sequence.image_type = image_type;
    sequence.warnings = warnings;
    Ok(sequence)
}

fn too_wide(path: &Path, n: u64) -> IoError {
    IoError::BadHeader {
        path: path.to_path_buf(),
        problem: format!("image dimension {n} does not fit in 32 bits"),
    }
}

// ---------------------------------------------------------------------------------------------
// Writing

/// The header keys the writer computes itself; values of these in [`Sequence::header`] are ignored.
const MANAGED_KEYS: &[&str] = &[
    "ObjectType",
    "NDims",
    "DimSize",
    "Kinds",
    "ElementType",
    "ElementNumberOfChannels",
    "BinaryData",
    "BinaryDataByteOrderMSB",
    "ElementByteOrderMSB",
    "CompressedData",
    "CompressedDataSize",
    "HeaderSize",
    "ElementDataFile",
    "UltrasoundImageOrientation",
    "UltrasoundImageType",
];

/// Per-frame field names the writer produces from typed members.
const MANAGED_FRAME_FIELDS: &[&str] = &["Timestamp", "ImageStatus"];

/// IGSIO pads the lines that may be rewritten later to this many characters.
const PADDED_LINE_LENGTH: usize = 40;

/// Writes `seq` as IGSIO's `vtkIGSIOMetaImageSequenceIO` would: same key order (the custom fields
/// sorted as in IGSIO's field map), `Kinds = domain domain list`, padded `DimSize`/`Kinds`/
/// `CompressedDataSize`, `UltrasoundImageOrientation = MFA` (IGSIO's spelling of MF), per-frame fields
/// sorted with `ImageStatus` last, zlib data when `compress`. `.mha` keeps the data in the file;
/// `.mhd` writes it to `<name up to the first dot>.raw` (or `.zraw`) beside it, as IGSIO names it.
pub fn write_sequence(path: &Path, seq: &Sequence, compress: bool) -> Result<(), IoError> {
    let detached = match path.extension().and_then(|e| e.to_str()) {
        Some(e) if eq_ignore_case(e, "mha") => None,
        Some(e) if eq_ignore_case(e, "mhd") => {
            let name = path.file_name().and_then(|n| n.to_str()).unwrap_or("sequence");
            let stem = name.split('.').next().unwrap_or(name);
            Some(format!("{stem}.{}", if compress { "zraw" } else { "raw" }))
        }
        _ => {
            return Err(IoError::BadSequence {
                path: path.to_path_buf(),
                problem: "a sequence is written as .mha or .mhd".to_string(),
            });
        }
    };
    validate_for_writing(path, seq)?;
    let header = sequence_header(seq, compress, detached.as_deref());
    let pixels = PixelWriter { seq };
    match detached {
        None => {
            let file = File::create(path).map_err(|e| os_error(path, e))?;
            let mut out = BufWriter::new(file);
            out.write_all(header.text.as_bytes())
                .map_err(|e| os_error(path, e))?;
            let compressed = pixels.write(&mut out, compress).map_err(|e| os_error(path, e))?;
            let mut file = out.into_inner().map_err(|e| os_error(path, e.into_error()))?;
            if let (Some(offset), Some(size)) = (header.compressed_size_offset, compressed) {
                file.seek(SeekFrom::Start(offset as u64))
                    .map_err(|e| os_error(path, e))?;
                file.write_all(compressed_size_line(size).as_bytes())
                    .map_err(|e| os_error(path, e))?;
            }
            file.sync_all().map_err(|e| os_error(path, e))?;
        }
        Some(data_name) => {
            let data_path = metaio::resolve_detached(path, &data_name);
            let file = File::create(&data_path).map_err(|e| os_error(&data_path, e))?;
            let mut out = BufWriter::new(file);
            let compressed = pixels
                .write(&mut out, compress)
                .map_err(|e| os_error(&data_path, e))?;
            out.flush().map_err(|e| os_error(&data_path, e))?;
            let mut text = header.text;
            if let (Some(offset), Some(size)) = (header.compressed_size_offset, compressed) {
                text.replace_range(offset..offset + PADDED_LINE_LENGTH, &compressed_size_line(size));
            }
            std::fs::write(path, text).map_err(|e| os_error(path, e))?;
        }
    }
    Ok(())
}

fn validate_for_writing(path: &Path, seq: &Sequence) -> Result<(), IoError> {
    let bad = |problem: String| IoError::BadSequence {
        path: path.to_path_buf(),
        problem,
    };
    if seq.frames.is_empty() {
        return Err(bad(
            "a sequence needs at least one frame (as in IGSIO)".to_string()
        ));
    }
    if seq.image_size.contains(&0) && seq.image_size != [0, 0] {
        return Err(bad(format!(
            "image size {:?} has an empty dimension",
            seq.image_size
        )));
    }
    if seq.orientation != UsImageOrientation::Mf && seq.frames.iter().any(|f| f.image.is_some()) {
        return Err(bad(format!(
            "images are in {} orientation; only MF (B-mode) sequences are written",
            seq.orientation.igsio_name()
        )));
    }
    let field_ok = |s: &str| !s.is_empty() && !s.contains(['=', '\n', '\r']) && s.trim() == s;
    for (k, v) in &seq.header {
        if !field_ok(k) || v.contains(['\n', '\r']) {
            return Err(bad(format!(
                "header field '{k}' cannot be written in a MetaImage header"
            )));
        }
    }
    for (i, f) in seq.frames.iter().enumerate() {
        if let Some(img) = &f.image
            && [img.width(), img.height()] != seq.image_size
        {
            return Err(bad(format!(
                "frame {i} is {}x{} but the sequence is {}x{}",
                img.width(),
                img.height(),
                seq.image_size[0],
                seq.image_size[1]
            )));
        }
        for (k, v) in &f.fields {
            let managed = MANAGED_FRAME_FIELDS.iter().any(|m| eq_ignore_case(m, k))
                || ends_with_ignore_case(k, "Transform") && TransformName::parse(&k[..k.len() - 9]).is_ok()
                || f.transforms
                    .iter()
                    .any(|t| eq_ignore_case(&format!("{}Status", t.field_name()), k));
            if !field_ok(k) || v.contains(['\n', '\r']) || managed {
                return Err(bad(format!(
                    "frame {i}: custom field '{k}' cannot be written (empty, contains '=' or a line break, or collides with a field the writer produces)"
                )));
            }
        }
        if f.transforms
            .iter()
            .any(|t| t.name.from.contains(['=', '\n', ' ']) || t.name.to.contains(['=', '\n', ' ']))
        {
            return Err(bad(format!(
                "frame {i}: a transform name contains '=', a space or a line break"
            )));
        }
    }
    Ok(())
}

struct SequenceHeader {
    text: String,
    /// Byte offset of the padded `CompressedDataSize` line, when compressed.
    compressed_size_offset: Option<usize>,
}

fn padded_value(prefix_values: &str, last: &str, key: &str) -> String {
    // IGSIO: pad so that "Key = <values> <last>" is 40 characters long.
    let used = prefix_values.len() + last.len() + key.len() + 3;
    let pad = PADDED_LINE_LENGTH.saturating_sub(used);
    format!("{prefix_values}{}{last}", " ".repeat(pad))
}

fn compressed_size_line(size: u64) -> String {
    let line = format!("CompressedDataSize = {size}");
    format!("{line:<PADDED_LINE_LENGTH$}")
}

fn sequence_header(seq: &Sequence, compress: bool, data_file: Option<&str>) -> SequenceHeader {
    let has_valid_image = seq.frames.iter().any(|f| f.image.is_some()) && seq.image_size != [0, 0];
    let n = seq.frames.len();
    let mut fields: BTreeMap<String, String> = BTreeMap::new();
    for (k, v) in &seq.header {
        if !MANAGED_KEYS.iter().any(|m| eq_ignore_case(m, k)) {
            fields.insert(k.clone(), v.clone());
        }
    }
    fields.insert("BinaryData".into(), "True".into());
    fields.insert("BinaryDataByteOrderMSB".into(), "False".into());
    fields.insert(
        "CompressedData".into(),
        if compress { "True" } else { "False" }.into(),
    );
    // DimSize/Kinds: "W H" then the frame count when there is more than one frame.
    let [w, h] = seq.image_size;
    let (prefix, last, kinds_prefix, last_kind) = if n > 1 {
        (format!("{w} {h} "), n.to_string(), "domain domain ", "list")
    } else {
        (format!("{w} "), h.to_string(), "domain ", "domain")
    };
    fields.insert("DimSize".into(), padded_value(&prefix, &last, "DimSize"));
    fields.insert("Kinds".into(), padded_value(kinds_prefix, last_kind, "Kinds"));
    fields.insert(
        "ElementType".into(),
        if has_valid_image { "MET_UCHAR" } else { "MET_OTHER" }.into(),
    );
    fields.insert("ElementNumberOfChannels".into(), "1".into());
    let (orientation, image_type) = if has_valid_image {
        (
            UsImageOrientation::Mf.igsio_name(),
            UsImageType::Brightness.igsio_name(),
        )
    } else {
        ("XX", "XX")
    };
    fields.insert("UltrasoundImageOrientation".into(), orientation.into());
    fields.insert("UltrasoundImageType".into(), image_type.into());
    let count = |fields: &BTreeMap<String, String>, key: &str| {
        fields.get(key).map(|v| v.split_ascii_whitespace().count())
    };
    if count(&fields, "TransformMatrix").is_none_or(|c| c / 3 != 3) {
        fields.insert("TransformMatrix".into(), "1 0 0 0 1 0 0 0 1".into());
    }
    if count(&fields, "Offset") != Some(3) {
        fields.insert("Offset".into(), "0 0 0".into());
    }
    if count(&fields, "CenterOfRotation") != Some(3) {
        fields.insert("CenterOfRotation".into(), "0 0 0".into());
    }
    if count(&fields, "ElementSpacing") != Some(3) {
        fields.insert("ElementSpacing".into(), "1 1 1".into());
    }
    fields
        .entry("AnatomicalOrientation".into())
        .or_insert_with(|| "RAI".into());
    if compress {
        // A placeholder, rewritten in place once the compressed size is known (as IGSIO does).
        fields.insert("CompressedDataSize".into(), String::new());
    }

    let mut text = String::from("ObjectType = Image\nNDims = 3\n");
    let mut compressed_size_offset = None;
    for (k, v) in &fields {
        if k == "CompressedDataSize" {
            compressed_size_offset = Some(text.len());
            text.push_str(&compressed_size_line(0));
            text.push('\n');
        } else {
            let _ = writeln!(text, "{k} = {v}");
        }
    }
    for (i, frame) in seq.frames.iter().enumerate() {
        let mut frame_fields: BTreeMap<String, String> = BTreeMap::new();
        for (k, v) in &frame.fields {
            frame_fields.insert(k.clone(), v.clone());
        }
        for t in &frame.transforms {
            // IGSIO's SetFrameTransform writes each number followed by a space.
            let mut m = String::new();
            for r in 0..4 {
                for c in 0..4 {
                    m.push_str(&format_f64(t.matrix[(r, c)]));
                    m.push(' ');
                }
            }
            frame_fields.insert(t.field_name(), m);
            if let Some(s) = t.status {
                frame_fields.insert(format!("{}Status", t.field_name()), s.as_str().to_string());
            }
        }
        if let Some(ts) = frame.timestamp_s {
            frame_fields.insert("Timestamp".into(), format_f64(ts));
        }
        for (k, v) in &frame_fields {
            let _ = writeln!(text, "Seq_Frame{i:04}_{k} = {v}");
        }
        let status = if frame.image.is_some() { "OK" } else { "INVALID" };
        let _ = writeln!(text, "Seq_Frame{i:04}_ImageStatus = {status}");
    }
    let _ = writeln!(text, "ElementDataFile = {}", data_file.unwrap_or("LOCAL"));
    SequenceHeader {
        text,
        compressed_size_offset,
    }
}

fn pixels_or<'a>(f: &'a SequenceFrame, blank: &'a [u8]) -> &'a [u8] {
    f.image.as_ref().map_or(blank, |i| i.pixels())
}

struct PixelWriter<'a> {
    seq: &'a Sequence,
}

impl PixelWriter<'_> {
    /// Writes every frame (zeros for frames without an image); returns the compressed size.
    fn write<W: Write>(&self, out: &mut W, compress: bool) -> std::io::Result<Option<u64>> {
        let [w, h] = self.seq.image_size;
        let frame_len = w as usize * h as usize;
        if frame_len == 0 {
            return Ok(compress.then_some(0));
        }
        let blank = vec![0u8; frame_len];
        if compress {
            let mut counter = CountingWriter { inner: out, count: 0 };
            {
                let mut enc = ZlibEncoder::new(&mut counter, Compression::default());
                for f in &self.seq.frames {
                    enc.write_all(pixels_or(f, &blank))?;
                }
                enc.finish()?;
            }
            Ok(Some(counter.count))
        } else {
            for f in &self.seq.frames {
                out.write_all(pixels_or(f, &blank))?;
            }
            Ok(None)
        }
    }
}

struct CountingWriter<W> {
    inner: W,
    count: u64,
}

impl<W: Write> Write for CountingWriter<W> {
    fn write(&mut self, buf: &[u8]) -> std::io::Result<usize> {
        let n = self.inner.write(buf)?;
        self.count += n as u64;
        Ok(n)
    }

    fn flush(&mut self) -> std::io::Result<()> {
        self.inner.flush()
    }
}
