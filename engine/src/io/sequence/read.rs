//! Reading a PLUS sequence metafile: the frame layout and the per-frame fields with IGSIO's rules
//! (`ReadImageHeader`), each frame's transforms, status and custom fields, and its pixels converted to
//! PLUS's in-memory orientation and to u8.

use std::fs::File;
use std::io::BufReader;
use std::path::Path;

use nalgebra::Matrix4;

use super::{NamedTransform, Sequence, SequenceFrame, ends_with_ignore_case};
use crate::image::GrayImage;
use crate::io::element::{
    ConversionStats, ElementType, PixelConversion, channels_convertible, convert_to_u8,
};
use crate::io::error::{IoError, os_error};
use crate::io::metaio::{self, MetaHeader, Source};
use crate::io::orientation::{
    ApplyFlipError, FlipError, UsImageOrientation, UsImageType, apply_flip_2d, flip_axes,
};
use crate::io::text::{eq_ignore_case, parse_f64s};
use crate::io::transforms::{ToolStatus, TransformName};
use crate::io::{ReadLimits, checked_bytes};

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
