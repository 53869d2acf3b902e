//! 3D volumes in MetaImage (`.mha`, `.mhd` + `.raw`/`.zraw`) and NRRD (`.nrrd`, `.nhdr`) files, with
//! the geometry conventions of ITK, so 3D Slicer, ITK-SNAP and SimpleITK see the same volume.
//!
//! ```text
//!  p_LPS = origin + D * diag(spacing) * (i, j, k)       D columns = directions of the i, j, k axes
//!  MetaImage: Offset = origin, ElementSpacing = spacing, TransformMatrix = D column by column
//!  NRRD:      space: left-posterior-superior, space origin = origin, space directions = D * diag(spacing)
//! ```
//! The reference space of marus volumes is written as ITK's LPS physical space (PLUS does the same
//! and labels it `AnatomicalOrientation = RAI`, ITK's code for the identity direction).

use std::fmt::Write as _;
use std::fs::File;
use std::io::BufReader;
use std::path::{Path, PathBuf};

use flate2::Compression;
use nalgebra::{Matrix3, Vector3};

use crate::geometry::VolumeGeometry;
use crate::io::deflate;
use crate::io::element::{
    ConversionStats, ElementType, PixelConversion, channels_convertible, convert_to_f64, convert_to_u8,
};
use crate::io::error::{IoError, os_error};
use crate::io::metaio::{self, DataLocation, Encoding, MetaHeader, Source};
use crate::io::nrrd;
use crate::io::text::{eq_ignore_case, format_f64, format_f64s, parse_f64s};
use crate::io::{ReadLimits, checked_bytes};
use crate::volume::Volume;

/// Everything needed to load the voxels of a volume file, whatever its format.
#[derive(Debug, Clone)]
pub(crate) struct VolumeLayout {
    pub dims: [u64; 3],
    pub spacing: [f64; 3],
    pub origin: [f64; 3],
    /// Columns: directions of i, j, k in LPS.
    pub direction: Matrix3<f64>,
    pub element: ElementType,
    pub channels: u32,
    pub big_endian: bool,
    pub location: DataLocation,
    pub encoding: Encoding,
    /// NRRD `ascii` encoding: numbers as text.
    pub ascii: bool,
    pub header: Vec<(String, String)>,
    pub warnings: Vec<String>,
}

/// What a volume file held before it became u8 voxels.
#[derive(Debug, Clone, PartialEq)]
pub struct VolumeInfo {
    /// Component type in the file.
    pub element_type: ElementType,
    /// Components per voxel in the file.
    pub channels: u32,
    /// Set when the voxels were not single-channel u8.
    pub conversion: Option<PixelConversion>,
    /// The header fields in file order.
    pub header: Vec<(String, String)>,
    /// Things a reader would warn about (e.g. a direction matrix re-orthonormalised).
    pub warnings: Vec<String>,
}

/// A volume of f64 voxels, for comparing against PLUS's float reference volumes.
#[derive(Debug, Clone, PartialEq)]
pub struct ScalarVolume {
    /// Where the voxels are.
    pub geometry: VolumeGeometry,
    /// One value per voxel, x fastest (multi-channel files reduced to luminance).
    pub voxels: Vec<f64>,
    /// Component type in the file.
    pub element_type: ElementType,
}

impl ScalarVolume {
    /// The voxel at `(i, j, k)`, or `None` outside the volume.
    pub fn get(&self, i: u32, j: u32, k: u32) -> Option<f64> {
        let [nx, ny, nz] = self.geometry.dims;
        (i < nx && j < ny && k < nz).then(|| self.voxels[self.geometry.index(i, j, k)])
    }
}

/// How to write a volume.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct VolumeWriteOptions {
    /// zlib (MetaImage) or gzip (NRRD) compression.
    pub compress: bool,
}

impl Default for VolumeWriteOptions {
    fn default() -> Self {
        Self { compress: true }
    }
}

/// The file formats, from the extension.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Format {
    Mha,
    Mhd,
    Nrrd,
    Nhdr,
}

fn format_of(path: &Path) -> Result<Format, IoError> {
    let ext = path.extension().and_then(|e| e.to_str()).unwrap_or("");
    if eq_ignore_case(ext, "mha") {
        Ok(Format::Mha)
    } else if eq_ignore_case(ext, "mhd") {
        Ok(Format::Mhd)
    } else if eq_ignore_case(ext, "nrrd") {
        Ok(Format::Nrrd)
    } else if eq_ignore_case(ext, "nhdr") {
        Ok(Format::Nhdr)
    } else {
        Err(IoError::Unsupported {
            path: path.to_path_buf(),
            what: format!("volume file extension '.{ext}' (use .mha, .mhd, .nrrd or .nhdr)"),
        })
    }
}

/// Reads a volume (`.mha`, `.mhd`, `.nrrd`, `.nhdr`) as u8 voxels; other types are rounded and
/// clamped to 0..255 (see [`read_volume_with_info`] for what was converted).
pub fn read_volume(path: &Path, limits: &ReadLimits) -> Result<Volume, IoError> {
    read_volume_with_info(path, limits).map(|(v, _)| v)
}

/// Reads a volume as u8 voxels and says what the file held.
pub fn read_volume_with_info(path: &Path, limits: &ReadLimits) -> Result<(Volume, VolumeInfo), IoError> {
    let layout = layout_from_file(path, limits)?;
    load_u8(layout, Source::File(path), limits)
}

/// Reads a volume keeping the values as f64 (float reference volumes, other scalar types).
pub fn read_scalar_volume(path: &Path, limits: &ReadLimits) -> Result<ScalarVolume, IoError> {
    let layout = layout_from_file(path, limits)?;
    load_f64(layout, Source::File(path), limits)
}

/// Reads a MetaImage volume from bytes (LOCAL data only); `name` is used in messages.
pub fn parse_metaimage_volume_from_bytes(
    bytes: &[u8],
    name: &Path,
    limits: &ReadLimits,
) -> Result<(Volume, VolumeInfo), IoError> {
    let header = metaio::parse_meta_header(&mut &bytes[..], name, limits)?;
    let layout = metaimage_layout(header, name)?;
    load_u8(layout, Source::Bytes { name, bytes }, limits)
}

/// Reads a NRRD volume from bytes (attached data only); `name` is used in messages.
pub fn parse_nrrd_volume_from_bytes(
    bytes: &[u8],
    name: &Path,
    limits: &ReadLimits,
) -> Result<(Volume, VolumeInfo), IoError> {
    let header = nrrd::parse_nrrd_header(&mut &bytes[..], name, limits)?;
    let layout = nrrd::volume_layout(&header, name)?;
    load_u8(layout, Source::Bytes { name, bytes }, limits)
}

fn layout_from_file(path: &Path, limits: &ReadLimits) -> Result<VolumeLayout, IoError> {
    let format = format_of(path)?;
    let file = File::open(path).map_err(|e| os_error(path, e))?;
    let mut reader = BufReader::new(file);
    match format {
        Format::Mha | Format::Mhd => {
            let header = metaio::parse_meta_header(&mut reader, path, limits)?;
            metaimage_layout(header, path)
        }
        Format::Nrrd | Format::Nhdr => {
            let header = nrrd::parse_nrrd_header(&mut reader, path, limits)?;
            nrrd::volume_layout(&header, path)
        }
    }
}

/// ITK's reading of a MetaImage header as a volume.
fn metaimage_layout(header: MetaHeader, path: &Path) -> Result<VolumeLayout, IoError> {
    let bad_number = |field: &str, value: &str, expected: String| IoError::BadNumber {
        path: path.to_path_buf(),
        field: field.to_string(),
        value: value.to_string(),
        expected,
    };
    let ndims_text = header.get("NDims").ok_or_else(|| IoError::MissingKey {
        path: path.to_path_buf(),
        key: "NDims".to_string(),
    })?;
    let n = ndims_text
        .parse::<usize>()
        .ok()
        .filter(|n| (1..=4).contains(n))
        .ok_or_else(|| bad_number("NDims", ndims_text, "1, 2, 3 or 4".to_string()))?;
    let dim_text = header.get("DimSize").ok_or_else(|| IoError::MissingKey {
        path: path.to_path_buf(),
        key: "DimSize".to_string(),
    })?;
    let dims = metaio::parse_dims(path, "DimSize", dim_text)?;
    if dims.len() != n {
        return Err(IoError::BadHeader {
            path: path.to_path_buf(),
            problem: format!("DimSize has {} values but NDims = {n}", dims.len()),
        });
    }
    if n == 4 && dims[3] != 1 {
        return Err(IoError::Unsupported {
            path: path.to_path_buf(),
            what: format!("a 4D image with {} time points (read it as a sequence)", dims[3]),
        });
    }
    let numbers = |keys: &[&str], count: usize| -> Result<Option<Vec<f64>>, IoError> {
        match header.get_any(keys) {
            None => Ok(None),
            Some((key, value)) => parse_f64s(value)
                .filter(|v| v.len() == count)
                .map(Some)
                .ok_or_else(|| bad_number(key, value, format!("{count} numbers"))),
        }
    };
    let spacing_v = numbers(&["ElementSpacing"], n)?.unwrap_or_else(|| vec![1.0; n]);
    let origin_v = numbers(&["Offset", "Position", "Origin"], n)?.unwrap_or_else(|| vec![0.0; n]);
    let matrix_v = numbers(&["TransformMatrix", "Rotation", "Orientation"], n * n)?;
    let spatial = n.min(3);
    let mut out_dims = [1u64; 3];
    let mut spacing = [1.0f64; 3];
    let mut origin = [0.0f64; 3];
    let mut direction = Matrix3::identity();
    out_dims[..spatial].copy_from_slice(&dims[..spatial]);
    spacing[..spatial].copy_from_slice(&spacing_v[..spatial]);
    origin[..spatial].copy_from_slice(&origin_v[..spatial]);
    if let Some(m) = matrix_v {
        // MetaIO stores the direction cosines axis by axis: element [i * n + j] is component j of axis i.
        for axis in 0..spatial {
            for comp in 0..spatial {
                direction[(comp, axis)] = m[axis * n + comp];
            }
        }
    }
    let element = metaio::element_type(&header, path)?;
    let channels = metaio::channels(&header, path)?;
    if let Some(b) = header.get("BinaryData")
        && !eq_ignore_case(b, "true")
    {
        return Err(IoError::Unsupported {
            path: path.to_path_buf(),
            what: "BinaryData = False (ASCII voxel data)".to_string(),
        });
    }
    let location = metaio::data_location(&header, path)?;
    let encoding = metaio::encoding(&header, path)?;
    Ok(VolumeLayout {
        dims: out_dims,
        spacing,
        origin,
        direction,
        element,
        channels,
        big_endian: metaio::big_endian(&header),
        location,
        encoding,
        ascii: false,
        header: header.fields,
        warnings: header.warnings,
    })
}

/// The checked geometry of a layout (a nearly orthonormal direction is re-orthonormalised).
fn geometry_of(
    layout: &mut VolumeLayout,
    path: &Path,
    limits: &ReadLimits,
) -> Result<VolumeGeometry, IoError> {
    // Checked in 128 bits before anything multiplies the dimensions in 64.
    let count: u128 = layout.dims.iter().map(|&d| u128::from(d)).product();
    checked_bytes(
        path,
        "the voxel data",
        count * u128::from(layout.channels) * layout.element.size_bytes() as u128,
        limits,
    )?;
    let mut dims = [0u32; 3];
    for (d, &n) in dims.iter_mut().zip(&layout.dims) {
        *d = u32::try_from(n).map_err(|_| IoError::BadHeader {
            path: path.to_path_buf(),
            problem: format!("volume dimension {n} does not fit in 32 bits"),
        })?;
    }
    let mut direction = layout.direction;
    let error = (direction.transpose() * direction - Matrix3::identity())
        .abs()
        .max();
    if (1e-6..1e-3).contains(&error) && direction.iter().all(|v| v.is_finite()) {
        let svd = direction.svd(true, true);
        if let (Some(u), Some(v_t)) = (svd.u, svd.v_t) {
            direction = u * v_t;
            layout.warnings.push(format!(
                "the direction matrix was {error:.1e} from orthonormal and has been re-orthonormalised"
            ));
        }
    }
    VolumeGeometry::with_direction(
        Vector3::from(layout.origin),
        Vector3::from(layout.spacing),
        dims,
        direction,
    )
    .map_err(|source| IoError::Geometry {
        path: path.to_path_buf(),
        source,
    })
}

/// Reads the raw (decoded) voxel bytes of a layout.
fn load_raw(
    layout: &VolumeLayout,
    source: Source<'_>,
    voxels: u64,
    limits: &ReadLimits,
) -> Result<Vec<u8>, IoError> {
    let path = source.name();
    if !channels_convertible(layout.channels) {
        return Err(IoError::Unsupported {
            path: path.to_path_buf(),
            what: format!(
                "{} components per voxel (1, 3 = RGB or 4 = RGBA can be reduced to grey levels)",
                layout.channels
            ),
        });
    }
    let bytes = checked_bytes(
        path,
        "the voxel data",
        u128::from(voxels) * u128::from(layout.channels) * layout.element.size_bytes() as u128,
        limits,
    )?;
    if layout.ascii {
        return nrrd::read_ascii_data(layout, source, voxels * u64::from(layout.channels), limits);
    }
    let mut stream = metaio::open_data(
        source,
        &layout.location,
        layout.encoding,
        bytes,
        "voxel data",
        limits,
    )?;
    let mut raw = vec![0u8; bytes as usize];
    stream.read_chunk(&mut raw)?;
    stream.finish()?;
    Ok(raw)
}

fn load_u8(
    mut layout: VolumeLayout,
    source: Source<'_>,
    limits: &ReadLimits,
) -> Result<(Volume, VolumeInfo), IoError> {
    let path = source.name().to_path_buf();
    let geometry = geometry_of(&mut layout, &path, limits)?;
    let voxels = geometry.voxel_count();
    let raw = load_raw(&layout, source, voxels, limits)?;
    let mut stats = ConversionStats::default();
    let mut out = Vec::new();
    convert_to_u8(
        &raw,
        layout.element,
        layout.big_endian,
        layout.channels,
        voxels as usize,
        &mut stats,
        &mut out,
    );
    let conversion = (layout.element != ElementType::U8 || layout.channels != 1).then_some(PixelConversion {
        source_type: layout.element,
        source_channels: layout.channels,
        values_rounded: stats.rounded,
        values_clamped: stats.clamped,
    });
    Ok((
        Volume {
            geometry,
            voxels: out,
        },
        VolumeInfo {
            element_type: layout.element,
            channels: layout.channels,
            conversion,
            header: layout.header,
            warnings: layout.warnings,
        },
    ))
}

fn load_f64(
    mut layout: VolumeLayout,
    source: Source<'_>,
    limits: &ReadLimits,
) -> Result<ScalarVolume, IoError> {
    let path = source.name().to_path_buf();
    let geometry = geometry_of(&mut layout, &path, limits)?;
    let voxels = geometry.voxel_count();
    // The f64 copy takes 8 bytes a voxel: check that against the cap too.
    checked_bytes(&path, "the voxels as f64", u128::from(voxels) * 8, limits)?;
    let raw = load_raw(&layout, source, voxels, limits)?;
    let mut out = Vec::new();
    convert_to_f64(
        &raw,
        layout.element,
        layout.big_endian,
        layout.channels,
        voxels as usize,
        &mut out,
    );
    Ok(ScalarVolume {
        geometry,
        voxels: out,
        element_type: layout.element,
    })
}

// ---------------------------------------------------------------------------------------------
// Writing

/// Writes a u8 volume; the format follows the extension (`.mha`, `.mhd` + `.raw`/`.zraw`, `.nrrd`,
/// `.nhdr` + `.raw`/`.raw.gz`).
pub fn write_volume(path: &Path, volume: &Volume, options: VolumeWriteOptions) -> Result<(), IoError> {
    let expected = volume.geometry.voxel_count();
    if volume.voxels.len() as u64 != expected {
        return Err(IoError::BadSequence {
            path: path.to_path_buf(),
            problem: format!(
                "the volume holds {} voxels but its geometry has {expected}",
                volume.voxels.len()
            ),
        });
    }
    write_raw_volume(path, &volume.geometry, ElementType::U8, &volume.voxels, options)
}

/// Writes a volume of f64 values as `element_type` (integers rounded and clamped to the type's range).
pub fn write_scalar_volume(
    path: &Path,
    volume: &ScalarVolume,
    element_type: ElementType,
    options: VolumeWriteOptions,
) -> Result<(), IoError> {
    let expected = volume.geometry.voxel_count();
    if volume.voxels.len() as u64 != expected {
        return Err(IoError::BadSequence {
            path: path.to_path_buf(),
            problem: format!(
                "the volume holds {} voxels but its geometry has {expected}",
                volume.voxels.len()
            ),
        });
    }
    let mut bytes = Vec::with_capacity(volume.voxels.len() * element_type.size_bytes());
    for &v in &volume.voxels {
        encode_le(v, element_type, &mut bytes);
    }
    write_raw_volume(path, &volume.geometry, element_type, &bytes, options)
}

fn encode_le(v: f64, t: ElementType, out: &mut Vec<u8>) {
    macro_rules! int {
        ($ty:ty) => {{
            // `as` from f64 saturates and maps NaN to 0.
            out.extend_from_slice(&(v.round() as $ty).to_le_bytes())
        }};
    }
    match t {
        ElementType::U8 => int!(u8),
        ElementType::I8 => int!(i8),
        ElementType::U16 => int!(u16),
        ElementType::I16 => int!(i16),
        ElementType::U32 => int!(u32),
        ElementType::I32 => int!(i32),
        ElementType::U64 => int!(u64),
        ElementType::I64 => int!(i64),
        ElementType::F32 => out.extend_from_slice(&(v as f32).to_le_bytes()),
        ElementType::F64 => out.extend_from_slice(&v.to_le_bytes()),
    }
}

fn write_raw_volume(
    path: &Path,
    geometry: &VolumeGeometry,
    element: ElementType,
    bytes: &[u8],
    options: VolumeWriteOptions,
) -> Result<(), IoError> {
    let format = format_of(path)?;
    let payload = if options.compress {
        let compressed = match format {
            Format::Mha | Format::Mhd => deflate::zlib(bytes, Compression::fast()),
            Format::Nrrd | Format::Nhdr => deflate::gzip(bytes, Compression::fast()),
        };
        Some(compressed.map_err(|e| os_error(path, e))?)
    } else {
        None
    };
    let data: &[u8] = payload.as_deref().unwrap_or(bytes);
    let detached_name = match format {
        Format::Mha | Format::Nrrd => None,
        Format::Mhd => Some(replace_extension(
            path,
            if options.compress { "zraw" } else { "raw" },
        )),
        Format::Nhdr => Some(replace_extension(
            path,
            if options.compress { "raw.gz" } else { "raw" },
        )),
    };
    let header = match format {
        Format::Mha | Format::Mhd => metaimage_volume_header(
            geometry,
            element,
            payload.as_ref().map(Vec::len),
            detached_name.as_deref(),
        ),
        Format::Nrrd | Format::Nhdr => {
            nrrd::nrrd_volume_header(geometry, element, options.compress, detached_name.as_deref())
        }
    };
    match detached_name {
        None => {
            let mut out = Vec::with_capacity(header.len() + data.len());
            out.extend_from_slice(header.as_bytes());
            out.extend_from_slice(data);
            std::fs::write(path, out).map_err(|e| os_error(path, e))
        }
        Some(name) => {
            let data_path: PathBuf = metaio::resolve_detached(path, &name);
            std::fs::write(&data_path, data).map_err(|e| os_error(&data_path, e))?;
            std::fs::write(path, header).map_err(|e| os_error(path, e))
        }
    }
}

fn replace_extension(path: &Path, ext: &str) -> String {
    let stem = path.file_stem().and_then(|s| s.to_str()).unwrap_or("volume");
    format!("{stem}.{ext}")
}

/// ITK's anatomical orientation code for a direction matrix: for each axis, the LPS axis it is
/// closest to, named by where it comes from (identity -> `RAI`).
fn anatomical_orientation(direction: &Matrix3<f64>) -> String {
    (0..3)
        .map(|axis| {
            let col = direction.column(axis);
            let (comp, v) = (0..3)
                .map(|c| (c, col[c]))
                .max_by(|a, b| a.1.abs().total_cmp(&b.1.abs()))
                .unwrap_or((axis, 1.0));
            match (comp, v >= 0.0) {
                (0, true) => 'R',
                (0, false) => 'L',
                (1, true) => 'A',
                (1, false) => 'P',
                (2, true) => 'I',
                _ => 'S',
            }
        })
        .collect()
}

/// The header ITK's `MetaImageIO` writes, in its order.
fn metaimage_volume_header(
    geometry: &VolumeGeometry,
    element: ElementType,
    compressed_size: Option<usize>,
    data_file: Option<&str>,
) -> String {
    let d = &geometry.direction;
    let matrix: Vec<f64> = (0..3)
        .flat_map(|axis| (0..3).map(move |c| d[(c, axis)]))
        .collect();
    let mut h = String::new();
    h.push_str("ObjectType = Image\nNDims = 3\nBinaryData = True\nBinaryDataByteOrderMSB = False\n");
    match compressed_size {
        Some(n) => {
            let _ = writeln!(h, "CompressedData = True\nCompressedDataSize = {n}");
        }
        None => h.push_str("CompressedData = False\n"),
    }
    let _ = writeln!(h, "TransformMatrix = {}", format_f64s(&matrix));
    let _ = writeln!(h, "Offset = {}", format_f64s(geometry.origin_mm.as_slice()));
    h.push_str("CenterOfRotation = 0 0 0\n");
    let _ = writeln!(h, "AnatomicalOrientation = {}", anatomical_orientation(d));
    let _ = writeln!(
        h,
        "ElementSpacing = {}",
        format_f64s(geometry.spacing_mm.as_slice())
    );
    let [nx, ny, nz] = geometry.dims;
    let _ = writeln!(h, "DimSize = {nx} {ny} {nz}");
    let _ = writeln!(h, "ElementType = {}", element.meta_name());
    let _ = writeln!(h, "ElementDataFile = {}", data_file.unwrap_or("LOCAL"));
    h
}

/// `format_f64` for a vector in NRRD's `(x,y,z)` notation.
pub(crate) fn nrrd_vector(v: &[f64]) -> String {
    format!(
        "({})",
        v.iter().map(|x| format_f64(*x)).collect::<Vec<_>>().join(",")
    )
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn orientation_codes_follow_itk() {
        assert_eq!(anatomical_orientation(&Matrix3::identity()), "RAI");
        let flip = Matrix3::from_diagonal(&Vector3::new(-1.0, -1.0, 1.0));
        assert_eq!(anatomical_orientation(&flip), "LPI");
    }
}
