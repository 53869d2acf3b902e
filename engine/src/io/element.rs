//! Pixel/voxel component types shared by MetaImage and NRRD, and their conversion to u8 and f64.

/// The type of one pixel component as stored in a file.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum ElementType {
    /// `MET_UCHAR`, NRRD `uint8`.
    U8,
    /// `MET_CHAR`, NRRD `int8`.
    I8,
    /// `MET_USHORT`, NRRD `uint16`.
    U16,
    /// `MET_SHORT`, NRRD `int16`.
    I16,
    /// `MET_UINT` (and `MET_ULONG`, 4 bytes in MetaIO), NRRD `uint32`.
    U32,
    /// `MET_INT` (and `MET_LONG`, 4 bytes in MetaIO), NRRD `int32`.
    I32,
    /// `MET_ULONG_LONG`, NRRD `uint64`.
    U64,
    /// `MET_LONG_LONG`, NRRD `int64`.
    I64,
    /// `MET_FLOAT`, NRRD `float`.
    F32,
    /// `MET_DOUBLE`, NRRD `double`.
    F64,
}

impl ElementType {
    /// Bytes per component.
    pub fn size_bytes(self) -> usize {
        match self {
            ElementType::U8 | ElementType::I8 => 1,
            ElementType::U16 | ElementType::I16 => 2,
            ElementType::U32 | ElementType::I32 | ElementType::F32 => 4,
            ElementType::U64 | ElementType::I64 | ElementType::F64 => 8,
        }
    }

    /// Parses a MetaIO `ElementType` value (case-insensitive, as IGSIO compares it). `MET_OTHER`,
    /// `MET_NONE` and unknown names give `None`.
    pub fn from_meta(name: &str) -> Option<Self> {
        let upper = name.trim().to_ascii_uppercase();
        Some(match upper.as_str() {
            "MET_UCHAR" => ElementType::U8,
            "MET_CHAR" | "MET_ASCII_CHAR" => ElementType::I8,
            "MET_USHORT" => ElementType::U16,
            "MET_SHORT" => ElementType::I16,
            // MetaIO's MET_ValueTypeSize gives 4 bytes to MET_LONG/MET_ULONG.
            "MET_UINT" | "MET_ULONG" => ElementType::U32,
            "MET_INT" | "MET_LONG" => ElementType::I32,
            "MET_ULONG_LONG" => ElementType::U64,
            "MET_LONG_LONG" => ElementType::I64,
            "MET_FLOAT" => ElementType::F32,
            "MET_DOUBLE" => ElementType::F64,
            _ => return None,
        })
    }

    /// The MetaIO name written by ITK/IGSIO.
    pub fn meta_name(self) -> &'static str {
        match self {
            ElementType::U8 => "MET_UCHAR",
            ElementType::I8 => "MET_CHAR",
            ElementType::U16 => "MET_USHORT",
            ElementType::I16 => "MET_SHORT",
            ElementType::U32 => "MET_UINT",
            ElementType::I32 => "MET_INT",
            ElementType::U64 => "MET_ULONG_LONG",
            ElementType::I64 => "MET_LONG_LONG",
            ElementType::F32 => "MET_FLOAT",
            ElementType::F64 => "MET_DOUBLE",
        }
    }

    /// Parses a NRRD `type:` value (all the spellings of the NRRD0005 specification).
    pub fn from_nrrd(name: &str) -> Option<Self> {
        let lower = name.trim().to_ascii_lowercase();
        Some(match lower.as_str() {
            "signed char" | "int8" | "int8_t" => ElementType::I8,
            "uchar" | "unsigned char" | "uint8" | "uint8_t" => ElementType::U8,
            "short" | "short int" | "signed short" | "signed short int" | "int16" | "int16_t" => {
                ElementType::I16
            }
            "ushort" | "unsigned short" | "unsigned short int" | "uint16" | "uint16_t" => ElementType::U16,
            "int" | "signed int" | "int32" | "int32_t" => ElementType::I32,
            "uint" | "unsigned int" | "uint32" | "uint32_t" => ElementType::U32,
            "longlong"
            | "long long"
            | "long long int"
            | "signed long long"
            | "signed long long int"
            | "int64"
            | "int64_t" => ElementType::I64,
            "ulonglong" | "unsigned long long" | "unsigned long long int" | "uint64" | "uint64_t" => {
                ElementType::U64
            }
            "float" => ElementType::F32,
            "double" => ElementType::F64,
            _ => return None,
        })
    }

    /// The NRRD name written by ITK.
    pub fn nrrd_name(self) -> &'static str {
        match self {
            ElementType::U8 => "unsigned char",
            ElementType::I8 => "signed char",
            ElementType::U16 => "unsigned short",
            ElementType::I16 => "short",
            ElementType::U32 => "unsigned int",
            ElementType::I32 => "int",
            ElementType::U64 => "unsigned long long",
            ElementType::I64 => "long long",
            ElementType::F32 => "float",
            ElementType::F64 => "double",
        }
    }

    /// Whether the type stores floating-point values.
    pub fn is_float(self) -> bool {
        matches!(self, ElementType::F32 | ElementType::F64)
    }
}

/// How non-u8 or multi-channel pixels were turned into the u8 grey levels the engine uses.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct PixelConversion {
    /// The component type in the file.
    pub source_type: ElementType,
    /// Components per pixel in the file (3 or 4 are reduced to luminance).
    pub source_channels: u32,
    /// Values that were rounded because they were not integers.
    pub values_rounded: u64,
    /// Values outside 0..=255 (or NaN) that were clamped.
    pub values_clamped: u64,
}

impl std::fmt::Display for PixelConversion {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "converted {:?}", self.source_type)?;
        if self.source_channels > 1 {
            write!(
                f,
                " x{} channels (luminance 0.30 R + 0.59 G + 0.11 B)",
                self.source_channels
            )?;
        }
        write!(
            f,
            " to u8: {} values rounded, {} clamped to 0..255",
            self.values_rounded, self.values_clamped
        )
    }
}

/// Reads component `index` of a little- or big-endian buffer as f64.
#[inline]
pub(crate) fn sample_f64(bytes: &[u8], element: ElementType, big_endian: bool, index: usize) -> f64 {
    let n = element.size_bytes();
    let s = &bytes[index * n..index * n + n];
    macro_rules! read {
        ($t:ty) => {{
            let mut a = [0u8; std::mem::size_of::<$t>()];
            a.copy_from_slice(s);
            if big_endian {
                <$t>::from_be_bytes(a)
            } else {
                <$t>::from_le_bytes(a)
            }
        }};
    }
    match element {
        ElementType::U8 => f64::from(s[0]),
        ElementType::I8 => f64::from(s[0] as i8),
        ElementType::U16 => f64::from(read!(u16)),
        ElementType::I16 => f64::from(read!(i16)),
        ElementType::U32 => f64::from(read!(u32)),
        ElementType::I32 => f64::from(read!(i32)),
        ElementType::U64 => read!(u64) as f64,
        ElementType::I64 => read!(i64) as f64,
        ElementType::F32 => f64::from(read!(f32)),
        ElementType::F64 => read!(f64),
    }
}

/// Accumulates the statistics of a conversion to u8.
#[derive(Debug, Default, Clone, Copy)]
pub(crate) struct ConversionStats {
    pub rounded: u64,
    pub clamped: u64,
}

impl ConversionStats {
    /// Rounds half away from zero and clamps to 0..=255 (NaN gives 0), counting what it changed.
    #[inline]
    pub fn convert(&mut self, v: f64) -> u8 {
        if v.is_nan() {
            self.clamped += 1;
            return 0;
        }
        let r = v.round();
        if (r - v).abs() > 0.0 {
            self.rounded += 1;
        }
        if r < 0.0 {
            self.clamped += 1;
            0
        } else if r > 255.0 {
            self.clamped += 1;
            255
        } else {
            r as u8
        }
    }
}

/// Rec. 601 luma as VTK's `vtkImageLuminance` (which PLUS uses) computes it.
const LUMINANCE_WEIGHTS: [f64; 3] = [0.30, 0.59, 0.11];

/// Whether a pixel of `channels` components can be reduced to one grey level.
pub(crate) fn channels_convertible(channels: u32) -> bool {
    matches!(channels, 1 | 3 | 4)
}

/// Converts `pixel_count` pixels of `channels` components each to u8 grey levels, appending to `out`.
/// Three or four channels are RGB(A): the luminance of RGB is taken, alpha ignored.
pub(crate) fn convert_to_u8(
    bytes: &[u8],
    element: ElementType,
    big_endian: bool,
    channels: u32,
    pixel_count: usize,
    stats: &mut ConversionStats,
    out: &mut Vec<u8>,
) {
    let c = channels as usize;
    if element == ElementType::U8 && c == 1 {
        out.extend_from_slice(&bytes[..pixel_count]);
        return;
    }
    out.reserve(pixel_count);
    for p in 0..pixel_count {
        let v = if c == 1 {
            sample_f64(bytes, element, big_endian, p)
        } else {
            LUMINANCE_WEIGHTS
                .iter()
                .enumerate()
                .map(|(k, w)| w * sample_f64(bytes, element, big_endian, p * c + k))
                .sum()
        };
        out.push(stats.convert(v));
    }
}

/// Converts components to f64 (channels reduced to luminance like [`convert_to_u8`], without rounding).
pub(crate) fn convert_to_f64(
    bytes: &[u8],
    element: ElementType,
    big_endian: bool,
    channels: u32,
    pixel_count: usize,
    out: &mut Vec<f64>,
) {
    let c = channels as usize;
    out.reserve(pixel_count);
    for p in 0..pixel_count {
        let v = if c == 1 {
            sample_f64(bytes, element, big_endian, p)
        } else {
            LUMINANCE_WEIGHTS
                .iter()
                .enumerate()
                .map(|(k, w)| w * sample_f64(bytes, element, big_endian, p * c + k))
                .sum()
        };
        out.push(v);
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn names_round_trip() {
        for t in [
            ElementType::U8,
            ElementType::I8,
            ElementType::U16,
            ElementType::I16,
            ElementType::U32,
            ElementType::I32,
            ElementType::U64,
            ElementType::I64,
            ElementType::F32,
            ElementType::F64,
        ] {
            assert_eq!(ElementType::from_meta(t.meta_name()), Some(t));
            assert_eq!(ElementType::from_nrrd(t.nrrd_name()), Some(t));
        }
        assert_eq!(ElementType::from_meta("met_short"), Some(ElementType::I16));
        assert_eq!(ElementType::from_meta("MET_OTHER"), None);
        assert_eq!(ElementType::from_nrrd("uint8"), Some(ElementType::U8));
    }

    #[test]
    fn float_and_short_conversion_rounds_and_clamps() {
        let vals: [f32; 5] = [0.4, 12.5, 254.6, -3.0, 300.0];
        let bytes: Vec<u8> = vals.iter().flat_map(|v| v.to_le_bytes()).collect();
        let mut stats = ConversionStats::default();
        let mut out = Vec::new();
        convert_to_u8(&bytes, ElementType::F32, false, 1, 5, &mut stats, &mut out);
        assert_eq!(out, vec![0, 13, 255, 0, 255]);
        assert_eq!(stats.rounded, 3);
        assert_eq!(stats.clamped, 2);

        let shorts: [i16; 3] = [7, -1, 1000];
        let bytes: Vec<u8> = shorts.iter().flat_map(|v| v.to_be_bytes()).collect();
        let mut stats = ConversionStats::default();
        let mut out = Vec::new();
        convert_to_u8(&bytes, ElementType::I16, true, 1, 3, &mut stats, &mut out);
        assert_eq!(out, vec![7, 0, 255]);
        assert_eq!((stats.rounded, stats.clamped), (0, 2));
    }

    #[test]
    fn rgb_becomes_vtk_luminance() {
        let rgb = [100u8, 200, 40, 200, 0, 0];
        let mut stats = ConversionStats::default();
        let mut out = Vec::new();
        convert_to_u8(&rgb, ElementType::U8, false, 3, 2, &mut stats, &mut out);
        // 0.30*100 + 0.59*200 + 0.11*40 = 152.4 -> 152 ; 0.30*200 = 60
        assert_eq!(out, vec![152, 60]);
    }
}
