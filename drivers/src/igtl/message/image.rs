//! IMAGE content: pixel scalar types, byte order, the world frame, the matrix as the wire carries it
//! (axis vectors and the image centre) converted to and from `world_from_ijk`, and the content's
//! encoding and checked decoding (every size against the body).

use nalgebra::{Matrix4, Vector4};

use super::IMAGE_HEADER_BYTES;
use super::codec::{f32_at, put_f32s, u16_at};
use crate::igtl::error::IgtlError;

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

pub(super) fn encode_image(image: &ImageContent, out: &mut Vec<u8>) -> Result<(), IgtlError> {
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

pub(super) fn decode_image(bytes: &[u8]) -> Result<ImageContent, String> {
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
