//! Round trips, orientation conversion and error handling of the sequence, volume and config readers.
#![allow(clippy::unwrap_used)]
// Values written and read back must be the same bits.
#![allow(clippy::float_cmp)]

use std::path::{Path, PathBuf};

use marus_engine::io::{
    ElementType, IoError, NamedTransform, ReadLimits, ScalarVolume, Sequence, SequenceFrame, ToolStatus,
    TransformError, UsImageOrientation, VolumeWriteOptions, frames_from_sequence,
    parse_metaimage_volume_from_bytes, parse_nrrd_volume_from_bytes, parse_plus_config_from_bytes,
    parse_sequence_from_bytes, read_scalar_volume, read_sequence, read_volume, read_volume_with_info,
    write_scalar_volume, write_sequence, write_volume,
};
use marus_engine::{GrayImage, Volume, VolumeGeometry};
use nalgebra::{Matrix4, Rotation3, Translation3, Vector3};

fn pose(rx: f64, ry: f64, rz: f64, t: [f64; 3]) -> Matrix4<f64> {
    Translation3::new(t[0], t[1], t[2]).to_homogeneous()
        * Rotation3::from_euler_angles(rx, ry, rz).to_homogeneous()
}

/// Three 5x4 frames: the second without an image, values that need all 17 digits, custom fields.
fn sample_sequence() -> Sequence {
    let mut seq = Sequence::new([5, 4]);
    for k in 0..3u8 {
        let image =
            (k != 1).then(|| GrayImage::new(5, 4, (0..20).map(|i| i * 12 + k).collect::<Vec<u8>>()).unwrap());
        let frame = SequenceFrame::new(image, Some(215.102_186 + f64::from(k) * (0.1 + 0.2)))
            .with_transform(
                NamedTransform::new(
                    "ProbeToTracker",
                    pose(0.1 * f64::from(k), -0.2, 0.3, [172.641, -98.0022, 1e-20]),
                    ToolStatus::Ok,
                )
                .unwrap(),
            )
            .with_transform(
                NamedTransform::new(
                    "ReferenceToTracker",
                    pose(0.0, 0.0, std::f64::consts::PI / 3.0, [264.096, 93.8733, 3.0506]),
                    if k == 2 {
                        ToolStatus::Invalid
                    } else {
                        ToolStatus::Ok
                    },
                )
                .unwrap(),
            )
            .with_field("FrameNumber", &(100 + u32::from(k)).to_string())
            .with_field("SegmentId", &u32::from(k / 2).to_string());
        seq.frames.push(frame);
    }
    seq
}

fn assert_same_frames(read: &Sequence, written: &Sequence) {
    assert_eq!(read.image_size, written.image_size);
    assert_eq!(read.frames.len(), written.frames.len());
    for (i, (a, b)) in read.frames.iter().zip(&written.frames).enumerate() {
        assert_eq!(a, b, "frame {i}");
    }
}

#[test]
fn sequences_round_trip_exactly_in_every_container() {
    let dir = tempfile::tempdir().unwrap();
    let seq = sample_sequence();
    for (name, compress) in [
        ("plain.igs.mha", false),
        ("zlib.igs.mha", true),
        ("detached.igs.mhd", false),
        ("detached_z.igs.mhd", true),
    ] {
        let path = dir.path().join(name);
        write_sequence(&path, &seq, compress).unwrap();
        let back = read_sequence(&path, &ReadLimits::default()).unwrap();
        assert_same_frames(&back, &seq);
        assert_eq!(back.orientation, UsImageOrientation::Mf);
        assert_eq!(
            back.header_field("CompressedData"),
            Some(if compress { "True" } else { "False" })
        );
    }
    // IGSIO names the data file after the header up to its first dot.
    assert!(dir.path().join("detached.raw").exists());
    assert!(dir.path().join("detached_z.zraw").exists());
    // A read sequence written again keeps its custom header fields.
    let mut with_header = seq.clone();
    with_header
        .header
        .push(("CustomDeviceName".into(), "SimulatedProbe".into()));
    let path = dir.path().join("custom.mha");
    write_sequence(&path, &with_header, true).unwrap();
    let back = read_sequence(&path, &ReadLimits::default()).unwrap();
    assert_eq!(back.header_field("CustomDeviceName"), Some("SimulatedProbe"));
    let again = dir.path().join("again.mha");
    write_sequence(&again, &back, true).unwrap();
    assert_eq!(std::fs::read(&path).unwrap(), std::fs::read(&again).unwrap());
}

/// The header IGSIO's `vtkIGSIOMetaImageSequenceIO` writes for a 2-frame 3x2 B-mode list: `ObjectType`
/// and `NDims` first, the other fields in `std::map` order with IGSIO's defaults (`Offset`,
/// `TransformMatrix`, `ElementSpacing`, `CenterOfRotation`, `AnatomicalOrientation = RAI`), `DimSize`
/// and `Kinds` padded to 40 characters, the orientation spelled `MFA`, per-frame fields sorted with
/// `ImageStatus` last, transforms written by `SetFrameTransform` (each number followed by a space).
const IGSIO_HEADER: &str = "ObjectType = Image
NDims = 3
AnatomicalOrientation = RAI
BinaryData = True
BinaryDataByteOrderMSB = False
CenterOfRotation = 0 0 0
CompressedData = False
DimSize = 3 2                          2
ElementNumberOfChannels = 1
ElementSpacing = 1 1 1
ElementType = MET_UCHAR
Kinds = domain domain               list
Offset = 0 0 0
TransformMatrix = 1 0 0 0 1 0 0 0 1
UltrasoundImageOrientation = MFA
UltrasoundImageType = BRIGHTNESS
Seq_Frame0000_ProbeToTrackerTransform = 1 0 0 10 0 1 0 -2.5 0 0 1 0.125 0 0 0 1 
Seq_Frame0000_ProbeToTrackerTransformStatus = OK
Seq_Frame0000_SegmentId = 0
Seq_Frame0000_Timestamp = 1.5
Seq_Frame0000_ImageStatus = OK
Seq_Frame0001_ProbeToTrackerTransform = 1 0 0 10 0 1 0 -2.5 0 0 1 0.125 0 0 0 1 
Seq_Frame0001_ProbeToTrackerTransformStatus = INVALID
Seq_Frame0001_SegmentId = 1
Seq_Frame0001_Timestamp = 1.52
Seq_Frame0001_ImageStatus = INVALID
ElementDataFile = LOCAL
";

#[test]
fn written_header_matches_igsio() {
    let m = Matrix4::new_translation(&Vector3::new(10.0, -2.5, 0.125));
    let mut seq = Sequence::new([3, 2]);
    seq.frames.push(
        SequenceFrame::new(
            Some(GrayImage::new(3, 2, vec![1, 2, 3, 4, 5, 6]).unwrap()),
            Some(1.5),
        )
        .with_transform(NamedTransform::new("ProbeToTracker", m, ToolStatus::Ok).unwrap())
        .with_field("SegmentId", "0"),
    );
    seq.frames.push(
        SequenceFrame::new(None, Some(1.52))
            .with_transform(NamedTransform::new("ProbeToTracker", m, ToolStatus::Invalid).unwrap())
            .with_field("SegmentId", "1"),
    );
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("igsio.mha");
    write_sequence(&path, &seq, false).unwrap();
    let bytes = std::fs::read(&path).unwrap();
    assert_eq!(
        String::from_utf8_lossy(&bytes[..IGSIO_HEADER.len()]),
        IGSIO_HEADER
    );
    // Then the pixels, a blank frame for the invalid one.
    assert_eq!(
        &bytes[IGSIO_HEADER.len()..],
        &[1, 2, 3, 4, 5, 6, 0, 0, 0, 0, 0, 0]
    );

    // Compressed: a 40-character CompressedDataSize line that gives the exact zlib size.
    write_sequence(&path, &seq, true).unwrap();
    let bytes = std::fs::read(&path).unwrap();
    let text = String::from_utf8_lossy(&bytes);
    let line = text
        .lines()
        .find(|l| l.starts_with("CompressedDataSize"))
        .unwrap();
    assert_eq!(line.len(), 40);
    let size: usize = line["CompressedDataSize = ".len()..].trim().parse().unwrap();
    let data_start = text.find("ElementDataFile = LOCAL\n").unwrap() + "ElementDataFile = LOCAL\n".len();
    assert_eq!(bytes.len() - data_start, size);
    let back = read_sequence(&path, &ReadLimits::default()).unwrap();
    assert_same_frames(&back, &seq);
}

/// A 3x2 single-list sequence with the given orientation; disk pixels `1 2 3 / 4 5 6`.
fn oriented(orientation: &str) -> Vec<u8> {
    let mut v = format!(
        "ObjectType = Image\nNDims = 3\nDimSize = 3 2 2\nKinds = domain domain list\nElementType = MET_UCHAR\n\
         UltrasoundImageOrientation = {orientation}\nElementDataFile = LOCAL\n"
    )
    .into_bytes();
    v.extend_from_slice(&[1, 2, 3, 4, 5, 6, 10, 20, 30, 40, 50, 60]);
    v
}

#[test]
fn orientations_convert_to_mf_like_plus() {
    let cases: [(&str, [u8; 6]); 8] = [
        ("MF", [1, 2, 3, 4, 5, 6]),
        ("MFA", [1, 2, 3, 4, 5, 6]),
        ("UF", [3, 2, 1, 6, 5, 4]),
        ("UFD", [3, 2, 1, 6, 5, 4]),
        ("MN", [4, 5, 6, 1, 2, 3]),
        ("MND", [4, 5, 6, 1, 2, 3]),
        ("UN", [6, 5, 4, 3, 2, 1]),
        ("una", [6, 5, 4, 3, 2, 1]),
    ];
    for (orientation, expected) in cases {
        let seq =
            parse_sequence_from_bytes(&oriented(orientation), Path::new("o.mha"), &ReadLimits::default())
                .unwrap();
        assert_eq!(seq.orientation, UsImageOrientation::Mf, "{orientation}");
        assert_eq!(
            seq.frames[0].image.as_ref().unwrap().pixels(),
            &expected,
            "{orientation}"
        );
        let second: Vec<u8> = expected.iter().map(|v| v * 10).collect();
        assert_eq!(
            seq.frames[1].image.as_ref().unwrap().pixels(),
            &second[..],
            "{orientation} frame 1"
        );
    }
    // IGSIO has no rule from MNA (nor from FM for B-mode) to MF: refused, as PLUS refuses it.
    for orientation in ["MNA", "FM", "XX", "bogus"] {
        let err =
            parse_sequence_from_bytes(&oriented(orientation), Path::new("o.mha"), &ReadLimits::default())
                .unwrap_err();
        assert!(
            matches!(err, IoError::UnsupportedOrientation { .. }),
            "{orientation}: {err}"
        );
        assert!(err.to_string().contains("o.mha"));
    }
}

#[test]
fn non_u8_pixels_are_converted_and_reported() {
    // Float frames holding 0..255 values (PLUS test data) and an RGB frame.
    let floats: [f32; 4] = [0.0, 12.4, 254.6, 300.0];
    let mut v = b"ObjectType = Image\nNDims = 3\nDimSize = 2 2 1\nKinds = domain domain list\nElementType = MET_FLOAT\nUltrasoundImageOrientation = MF\nElementDataFile = LOCAL\n".to_vec();
    v.extend(floats.iter().flat_map(|f| f.to_le_bytes()));
    let seq = parse_sequence_from_bytes(&v, Path::new("f.mha"), &ReadLimits::default()).unwrap();
    assert_eq!(seq.frames[0].image.as_ref().unwrap().pixels(), &[0, 12, 255, 255]);
    let c = seq.conversion.unwrap();
    assert_eq!(
        (c.source_type, c.values_rounded, c.values_clamped),
        (ElementType::F32, 2, 1)
    );

    let mut v = b"ObjectType = Image\nNDims = 3\nDimSize = 2 1 1\nKinds = domain domain list\nElementType = MET_UCHAR\nElementNumberOfChannels = 3\nUltrasoundImageType = RGB_COLOR\nUltrasoundImageOrientation = UF\nElementDataFile = LOCAL\n".to_vec();
    v.extend([100, 200, 40, 200, 0, 0]);
    let seq = parse_sequence_from_bytes(&v, Path::new("rgb.mha"), &ReadLimits::default()).unwrap();
    // Luminance 0.30 R + 0.59 G + 0.11 B, then UF -> MF swaps the two pixels.
    assert_eq!(seq.frames[0].image.as_ref().unwrap().pixels(), &[60, 152]);
    assert_eq!(seq.conversion.unwrap().source_channels, 3);

    // Big-endian shorts.
    let mut v = b"ObjectType = Image\nNDims = 2\nDimSize = 3 1\nElementType = MET_SHORT\nBinaryDataByteOrderMSB = True\nUltrasoundImageOrientation = MF\nElementDataFile = LOCAL\n".to_vec();
    v.extend([7i16, -4, 1000].iter().flat_map(|s| s.to_be_bytes()));
    let seq = parse_sequence_from_bytes(&v, Path::new("s.mha"), &ReadLimits::default()).unwrap();
    assert_eq!(seq.frames.len(), 1);
    assert_eq!(seq.frames[0].image.as_ref().unwrap().pixels(), &[7, 0, 255]);
}

fn rotated_geometry() -> VolumeGeometry {
    let direction = Rotation3::from_euler_angles(0.3, -0.2, 1.1).into_inner();
    VolumeGeometry::with_direction(
        Vector3::new(-74.5217, 165.573, 29.072),
        Vector3::new(0.5, 0.25, 1.5),
        [7, 5, 3],
        direction,
    )
    .unwrap()
}

#[test]
fn volumes_round_trip_in_every_format() {
    let geometry = rotated_geometry();
    let voxels: Vec<u8> = (0..geometry.voxel_count())
        .map(|i| (i * 37 % 251) as u8)
        .collect();
    let volume = Volume { geometry, voxels };
    let dir = tempfile::tempdir().unwrap();
    for name in ["v.mha", "v.mhd", "v.nrrd", "v.nhdr"] {
        for compress in [false, true] {
            let path = dir.path().join(name);
            write_volume(&path, &volume, VolumeWriteOptions { compress }).unwrap();
            let (back, info) = read_volume_with_info(&path, &ReadLimits::default()).unwrap();
            assert_eq!(back.voxels, volume.voxels, "{name} compress={compress}");
            assert_eq!(back.geometry.dims, volume.geometry.dims);
            assert!(info.conversion.is_none());
            if name.starts_with("v.mh") {
                // MetaImage stores origin, spacing and direction separately: exact.
                assert_eq!(back.geometry, volume.geometry, "{name}");
            } else {
                // NRRD stores direction * spacing: equal to rounding.
                assert_eq!(back.geometry.origin_mm, volume.geometry.origin_mm);
                assert!(
                    (back.geometry.spacing_mm - volume.geometry.spacing_mm)
                        .abs()
                        .max()
                        < 1e-14
                );
                assert!((back.geometry.direction - volume.geometry.direction).abs().max() < 1e-14);
            }
        }
    }
    assert!(dir.path().join("v.zraw").exists() && dir.path().join("v.raw.gz").exists());

    // Float volumes (like PLUS's float references) keep their values.
    let scalar = ScalarVolume {
        geometry: volume.geometry.clone(),
        voxels: volume.voxels.iter().map(|&v| f64::from(v) * 0.5 - 3.25).collect(),
        element_type: ElementType::F32,
    };
    for name in ["f.mha", "f.nrrd"] {
        let path = dir.path().join(name);
        write_scalar_volume(&path, &scalar, ElementType::F32, VolumeWriteOptions::default()).unwrap();
        let back = read_scalar_volume(&path, &ReadLimits::default()).unwrap();
        assert_eq!(back.voxels, scalar.voxels, "{name}");
        assert_eq!(back.element_type, ElementType::F32);
        let as_u8 = read_volume(&path, &ReadLimits::default()).unwrap();
        assert_eq!(as_u8.get(0, 0, 0), Some(0), "-3.25 clamps to 0");
    }
}

#[test]
fn frames_from_sequence_marks_invalid_frames_and_reads_segments() {
    let seq = sample_sequence();
    let frames = frames_from_sequence(&seq, None, "ProbeToReference").unwrap();
    assert_eq!(frames.len(), 3);
    // Frame 1 has no image; frame 2's ReferenceToTracker is INVALID.
    assert_eq!(
        frames.iter().map(|f| f.valid).collect::<Vec<_>>(),
        vec![true, false, false]
    );
    assert_eq!(
        frames.iter().map(|f| f.segment).collect::<Vec<_>>(),
        vec![0, 0, 1]
    );
    let expected =
        seq.frames[0].transforms[1].matrix.try_inverse().unwrap() * seq.frames[0].transforms[0].matrix;
    assert!((frames[0].reference_from_image - expected).abs().max() < 1e-12);
    assert_eq!(frames[1].image.width(), 5, "blank stand-in image");
}

// ---------------------------------------------------------------------------------------------
// Errors: each names the file.

fn write_temp(dir: &Path, name: &str, bytes: &[u8]) -> PathBuf {
    let p = dir.join(name);
    std::fs::write(&p, bytes).unwrap();
    p
}

fn assert_names_file(err: &IoError, name: &str) {
    assert!(
        err.to_string().contains(name),
        "message does not name {name}: {err}"
    );
}

#[test]
fn truncated_and_inconsistent_data_are_reported() {
    let dir = tempfile::tempdir().unwrap();
    let good = dir.path().join("good.mha");
    write_sequence(&good, &sample_sequence(), false).unwrap();
    let bytes = std::fs::read(&good).unwrap();

    // Truncated: 15 bytes short of 3 frames of 20 pixels.
    let path = write_temp(dir.path(), "short.mha", &bytes[..bytes.len() - 15]);
    let err = read_sequence(&path, &ReadLimits::default()).unwrap_err();
    match &err {
        IoError::Truncated { expected, found, .. } => assert_eq!((*expected, *found), (60, 45)),
        other => panic!("{other}"),
    }
    assert_names_file(&err, "short.mha");

    // DimSize larger than the compressed data holds.
    let z = dir.path().join("z.mha");
    write_sequence(&z, &sample_sequence(), true).unwrap();
    let text = std::fs::read(&z).unwrap();
    let swap = |from: &[u8], to: &[u8]| -> Vec<u8> {
        let i = text.windows(from.len()).position(|w| w == from).unwrap();
        [&text[..i], to, &text[i + from.len()..]].concat()
    };
    let path = write_temp(dir.path(), "dims.mha", &swap(b"DimSize = 5 4", b"DimSize = 5 5"));
    let err = read_sequence(&path, &ReadLimits::default()).unwrap_err();
    assert!(
        matches!(
            err,
            IoError::DataSizeMismatch {
                expected: 75,
                found: 60,
                ..
            }
        ),
        "{err}"
    );
    assert_names_file(&err, "dims.mha");
    // DimSize smaller than the data.
    let path = write_temp(dir.path(), "small.mha", &swap(b"DimSize = 5 4", b"DimSize = 5 3"));
    let err = read_sequence(&path, &ReadLimits::default()).unwrap_err();
    assert!(
        matches!(
            err,
            IoError::DataSizeMismatch {
                expected: 45,
                found: 60,
                ..
            }
        ),
        "{err}"
    );

    // CompressedDataSize larger than what follows, or not a number.
    let line_start = text.windows(18).position(|w| w == b"CompressedDataSize").unwrap();
    let mut bad = text.clone();
    bad[line_start..line_start + 40]
        .copy_from_slice(format!("{:<40}", "CompressedDataSize = 999999").as_bytes());
    let path = write_temp(dir.path(), "csize.mha", &bad);
    let err = read_sequence(&path, &ReadLimits::default()).unwrap_err();
    assert!(matches!(err, IoError::BadCompressedSize { .. }), "{err}");
    assert_names_file(&err, "csize.mha");
    bad[line_start..line_start + 40]
        .copy_from_slice(format!("{:<40}", "CompressedDataSize = 12x").as_bytes());
    let path = write_temp(dir.path(), "csize2.mha", &bad);
    assert!(matches!(
        read_sequence(&path, &ReadLimits::default()),
        Err(IoError::BadCompressedSize { .. })
    ));
    // Compressed size too small to be the data: the zlib stream ends early.
    bad[line_start..line_start + 40].copy_from_slice(format!("{:<40}", "CompressedDataSize = 20").as_bytes());
    let path = write_temp(dir.path(), "csize3.mha", &bad);
    let err = read_sequence(&path, &ReadLimits::default()).unwrap_err();
    assert!(
        matches!(err, IoError::DataSizeMismatch { .. } | IoError::Decompress { .. }),
        "{err}"
    );

    // Unknown element type.
    let path = write_temp(dir.path(), "type.mha", &swap(b"MET_UCHAR", b"MET_QUUX"));
    let err = read_sequence(&path, &ReadLimits::default()).unwrap_err();
    assert!(
        matches!(err, IoError::UnknownElementType { ref value, .. } if value == "MET_QUUX"),
        "{err}"
    );
    assert_names_file(&err, "type.mha");
}

#[test]
fn huge_claims_are_rejected_before_allocating() {
    let header = b"ObjectType = Image\nNDims = 3\nDimSize = 100000 100000 100000\nKinds = domain domain list\nElementType = MET_UCHAR\nUltrasoundImageOrientation = MF\nElementDataFile = LOCAL\nxyz";
    let err = parse_sequence_from_bytes(header, Path::new("huge.mha"), &ReadLimits::default()).unwrap_err();
    assert!(matches!(err, IoError::TooLarge { .. }), "{err}");
    assert_names_file(&err, "huge.mha");
    // Within the cap but not in the file: truncated, still before allocating.
    let header = b"ObjectType = Image\nNDims = 3\nDimSize = 10000 10000 10\nKinds = domain domain list\nElementType = MET_UCHAR\nUltrasoundImageOrientation = MF\nElementDataFile = LOCAL\nxyz";
    let err = parse_sequence_from_bytes(header, Path::new("big.mha"), &ReadLimits::default()).unwrap_err();
    assert!(
        matches!(
            err,
            IoError::Truncated {
                expected: 1_000_000_000,
                found: 3,
                ..
            }
        ),
        "{err}"
    );
    // Compressed: more than deflate can expand 3 bytes to.
    let header = b"ObjectType = Image\nNDims = 3\nDimSize = 10000 10000 10\nKinds = domain domain list\nElementType = MET_UCHAR\nCompressedData = True\nUltrasoundImageOrientation = MF\nElementDataFile = LOCAL\nxyz";
    let err = parse_sequence_from_bytes(header, Path::new("zip.mha"), &ReadLimits::default()).unwrap_err();
    assert!(matches!(err, IoError::DataSizeMismatch { .. }), "{err}");
    // A frame count beyond the frame cap.
    let header = b"ObjectType = Image\nNDims = 3\nDimSize = 0 0 9999999999\nKinds = domain domain list\nElementDataFile = LOCAL\n";
    let err = parse_sequence_from_bytes(header, Path::new("frames.mha"), &ReadLimits::default()).unwrap_err();
    assert!(matches!(err, IoError::TooLarge { .. }), "{err}");
    // A per-frame field beyond DimSize's frames.
    let header = b"ObjectType = Image\nNDims = 3\nDimSize = 0 0 2\nKinds = domain domain list\nSeq_Frame4000000000_Timestamp = 1\nElementDataFile = LOCAL\n";
    let err = parse_sequence_from_bytes(header, Path::new("index.mha"), &ReadLimits::default()).unwrap_err();
    assert!(matches!(err, IoError::BadHeader { .. }), "{err}");
    // Volumes: the voxel count is checked against the cap too.
    let vol = b"ObjectType = Image\nNDims = 3\nDimSize = 4096 4096 4096\nElementType = MET_DOUBLE\nElementDataFile = LOCAL\n";
    let err =
        parse_metaimage_volume_from_bytes(vol, Path::new("vol.mha"), &ReadLimits::default()).unwrap_err();
    assert!(matches!(err, IoError::TooLarge { .. }), "{err}");
    let nrrd = b"NRRD0004\ntype: uint8\ndimension: 3\nsizes: 100000 100000 1000\nencoding: raw\n\nab";
    let err = parse_nrrd_volume_from_bytes(nrrd, Path::new("vol.nrrd"), &ReadLimits::default()).unwrap_err();
    assert!(matches!(err, IoError::TooLarge { .. }), "{err}");
    // A small cap is honoured.
    let limits = ReadLimits {
        max_bytes: 10,
        ..ReadLimits::default()
    };
    let err = parse_sequence_from_bytes(&oriented("MF"), Path::new("cap.mha"), &limits).unwrap_err();
    assert!(matches!(err, IoError::TooLarge { cap_bytes: 10, .. }), "{err}");
}

/// A one-frame sequence whose `ProbeToReference` transform is `matrix` with `status`.
fn sequence_with_probe(matrix: &str, status: &str) -> Vec<u8> {
    let mut v = format!(
        "ObjectType = Image\nNDims = 3\nDimSize = 2 1 1\nKinds = domain domain list\nElementType = MET_UCHAR\n\
         UltrasoundImageOrientation = MF\nSeq_Frame0000_ProbeToReferenceTransform = {matrix}\n\
         Seq_Frame0000_ProbeToReferenceTransformStatus = {status}\nSeq_Frame0000_Timestamp = 3\nElementDataFile = LOCAL\n"
    )
    .into_bytes();
    v.extend([9, 8]);
    v
}

#[test]
fn bad_transforms_and_missing_paths_are_reported() {
    let nan = "nan 0 0 0 0 1 0 0 0 0 1 0 0 0 0 1";
    let singular = "1 0 0 0 0 0 0 0 0 0 1 0 0 0 0 1";
    let name = Path::new("track.igs.mha");
    let seq =
        parse_sequence_from_bytes(&sequence_with_probe(nan, "OK"), name, &ReadLimits::default()).unwrap();
    let err = frames_from_sequence(&seq, None, "ProbeToReference").unwrap_err();
    match &err {
        IoError::BadTransform { frame, field, .. } => {
            assert_eq!((*frame, field.as_str()), (0, "ProbeToReferenceTransform"));
        }
        other => panic!("{other}"),
    }
    assert_names_file(&err, "track.igs.mha");
    // The inverse direction needs an inversion: a singular OK matrix is an error too.
    let seq = parse_sequence_from_bytes(&sequence_with_probe(singular, "OK"), name, &ReadLimits::default())
        .unwrap();
    let err = frames_from_sequence(&seq, None, "ReferenceToProbe").unwrap_err();
    assert!(matches!(err, IoError::BadTransform { frame: 0, .. }), "{err}");
    // With an INVALID status the matrix does not matter: the frame is just invalid.
    let seq = parse_sequence_from_bytes(&sequence_with_probe(nan, "INVALID"), name, &ReadLimits::default())
        .unwrap();
    let frames = frames_from_sequence(&seq, None, "ProbeToReference").unwrap();
    assert!(!frames[0].valid);
    // A matrix that is not 16 numbers is a bad number naming the frame and field.
    let err = parse_sequence_from_bytes(&sequence_with_probe("1 0 0", "OK"), name, &ReadLimits::default())
        .unwrap_err();
    assert!(
        matches!(err, IoError::BadNumber { ref field, .. } if field.contains("frame 0")),
        "{err}"
    );

    // No path: the message names the file, the frame, and lists what there is.
    let seq = parse_sequence_from_bytes(
        &sequence_with_probe("1 0 0 0 0 1 0 0 0 0 1 0 0 0 0 1", "OK"),
        name,
        &ReadLimits::default(),
    )
    .unwrap();
    let err = frames_from_sequence(&seq, None, "ImageToReference").unwrap_err();
    assert!(
        matches!(
            err,
            IoError::Transform {
                frame: Some(0),
                source: TransformError::NoPath { .. },
                ..
            }
        ),
        "{err}"
    );
    assert_names_file(&err, "track.igs.mha");
    assert!(err.to_string().contains("ProbeToReference (valid"), "{err}");
}

#[test]
fn config_errors_name_the_file_and_attribute() {
    let name = Path::new("bad.xml");
    let cases: [(&str, &str); 6] = [
        (
            r#"<PlusConfiguration><CoordinateDefinitions><Transform From="Image" To="Probe" Matrix="1 0 0"/></CoordinateDefinitions></PlusConfiguration>"#,
            "Matrix",
        ),
        (
            r#"<PlusConfiguration><VolumeReconstruction OutputSpacing="0.5 x 0.5"/></PlusConfiguration>"#,
            "OutputSpacing",
        ),
        (
            r#"<PlusConfiguration><VolumeReconstruction OutputSpacing="1 1 1" FillHoles="ON"/></PlusConfiguration>"#,
            "FillHoles",
        ),
        (
            r#"<PlusConfiguration><VolumeReconstruction OutputSpacing="1 1 1" FillHoles="ON"><HoleFilling><HoleFillingElement Type="GAUSSIAN" Size="3"/></HoleFilling></VolumeReconstruction></PlusConfiguration>"#,
            "Stdev",
        ),
        (
            r#"<PlusConfiguration><VolumeReconstruction OutputSpacing="1 1 1" CompoundingMode="IMPORTANCE_MASK"/></PlusConfiguration>"#,
            "ImportanceMaskFilename",
        ),
        (
            r#"<PlusConfiguration><VolumeReconstruction OutputSpacing="1 1 1"></PlusConfiguration>"#,
            "XML",
        ),
    ];
    for (xml, what) in cases {
        let err = parse_plus_config_from_bytes(xml.as_bytes(), name, &ReadLimits::default()).unwrap_err();
        assert!(err.to_string().contains(what), "{what}: {err}");
        assert_names_file(&err, "bad.xml");
    }
    // Two transforms closing a loop are refused, like PLUS's repository refuses them.
    let loop_xml = r#"<PlusConfiguration><CoordinateDefinitions>
        <Transform From="A" To="B" Matrix="1 0 0 0 0 1 0 0 0 0 1 0 0 0 0 1"/>
        <Transform From="B" To="C" Matrix="1 0 0 0 0 1 0 0 0 0 1 0 0 0 0 1"/>
        <Transform From="C" To="A" Matrix="1 0 0 0 0 1 0 0 0 0 1 0 0 0 0 1"/>
        </CoordinateDefinitions></PlusConfiguration>"#;
    let err = parse_plus_config_from_bytes(loop_xml.as_bytes(), name, &ReadLimits::default()).unwrap_err();
    assert!(
        matches!(
            err,
            IoError::Transform {
                source: TransformError::WouldCreateCycle { .. },
                ..
            }
        ),
        "{err}"
    );
}

#[test]
fn config_resolves_deprecated_keys_and_keeps_unknown_values_visible() {
    use marus_engine::io::{CompoundingMode, CompoundingModeSource, HoleFillingType, Interpolation};
    let xml = r#"<PlusConfiguration version="2.1"><DataCollection><Device Id="R">
        <VolumeReconstruction OutputSpacing="0.2 0.2 0.2" Interpolation="linear" Compounding="OFF"
          FanAngles="-30 30" FanOrigin="100 -5" FanDepth="400" SkipInterval="0" Optimization="TURBO"
          FillHoles="on" MyCustomKey="7" ImageCoordinateFrame="Image2">
          <HoleFilling>
            <HoleFillingElement Type="GAUSSIAN" Size="5" Stdev="0.6" MinimumKnownVoxelsRatio="0.25"/>
            <HoleFillingElement Type="SPLINE" Size="3" MinimumKnownVoxelsRatio="0.5"/>
          </HoleFilling>
        </VolumeReconstruction></Device></DataCollection></PlusConfiguration>"#;
    let c =
        parse_plus_config_from_bytes(xml.as_bytes(), Path::new("dep.xml"), &ReadLimits::default()).unwrap();
    let r = c.reconstruction.unwrap();
    assert_eq!(r.interpolation, Interpolation::Linear);
    assert_eq!(r.compounding_mode, CompoundingMode::Latest);
    assert_eq!(
        r.compounding_mode_source,
        CompoundingModeSource::DeprecatedCompoundingOff
    );
    assert_eq!(r.fan_angles_deg, Some([-30.0, 30.0]));
    assert_eq!(r.fan_origin_pixel, Some([100.0, -5.0]));
    assert_eq!(r.fan_radius_stop_pixel, Some(400.0));
    assert_eq!(r.skip_interval, 1);
    assert_eq!(r.image_coordinate_frame, "Image2");
    assert_eq!(r.hole_filling.len(), 2);
    assert_eq!(r.hole_filling[0].kind, HoleFillingType::Gaussian);
    assert_eq!((r.hole_filling[0].size, r.hole_filling[0].stdev), (5, 0.6));
    assert_eq!(r.hole_filling[1].kind, HoleFillingType::NearestNeighbor);
    let unrecognized: Vec<&str> = r.unrecognized.iter().map(|u| u.value.as_str()).collect();
    assert_eq!(unrecognized, vec!["TURBO", "SPLINE"]);
    assert_eq!(
        r.unknown_attributes,
        vec![("MyCustomKey".to_string(), "7".to_string())]
    );
    assert!(r.warnings.iter().any(|w| w.contains("SkipInterval")));
    // Without CompoundingMode and deprecated keys PLUS falls back to MEAN.
    let xml = r#"<PlusConfiguration><VolumeReconstruction OutputSpacing="1 1 1" Calculation="MAXIMUM"/></PlusConfiguration>"#;
    let r = parse_plus_config_from_bytes(xml.as_bytes(), Path::new("c.xml"), &ReadLimits::default())
        .unwrap()
        .reconstruction
        .unwrap();
    assert_eq!(r.compounding_mode, CompoundingMode::Maximum);
    let xml = r#"<PlusConfiguration><VolumeReconstruction OutputSpacing="1 1 1" CompoundingMode="WHATEVER"/></PlusConfiguration>"#;
    let r = parse_plus_config_from_bytes(xml.as_bytes(), Path::new("c.xml"), &ReadLimits::default())
        .unwrap()
        .reconstruction
        .unwrap();
    assert_eq!(
        (r.compounding_mode, r.compounding_mode_source),
        (CompoundingMode::Mean, CompoundingModeSource::Fallback)
    );
    assert_eq!(r.unrecognized[0].value, "WHATEVER");
}

#[test]
fn nrrd_variants_read_with_lps_geometry() {
    // RAS space, big-endian shorts, ascii, detached: all give the same LPS volume.
    let raw = b"NRRD0004\ntype: short\ndimension: 3\nspace: right-anterior-superior\nsizes: 2 1 1\n\
                space directions: (-0.5,0,0) (0,-1,0) (0,0,2)\nspace origin: (10,20,30)\nendian: big\nencoding: raw\n\n";
    let mut v = raw.to_vec();
    v.extend([5i16, 300].iter().flat_map(|s| s.to_be_bytes()));
    let (vol, info) =
        parse_nrrd_volume_from_bytes(&v, Path::new("ras.nrrd"), &ReadLimits::default()).unwrap();
    assert_eq!(vol.voxels, vec![5, 255]);
    assert_eq!(info.conversion.unwrap().values_clamped, 1);
    assert_eq!(vol.geometry.origin_mm, Vector3::new(-10.0, -20.0, 30.0));
    assert_eq!(vol.geometry.spacing_mm, Vector3::new(0.5, 1.0, 2.0));
    assert_eq!(vol.geometry.direction, nalgebra::Matrix3::identity());
    let ascii = b"NRRD0005\n# a comment\ntype: float\ndimension: 3\nsizes: 2 1 1\nspacings: 2 3 4\nencoding: ascii\n\n1.5 7\n";
    let (vol, _) = parse_nrrd_volume_from_bytes(ascii, Path::new("a.nrrd"), &ReadLimits::default()).unwrap();
    assert_eq!(vol.voxels, vec![2, 7]);
    assert_eq!(vol.geometry.spacing_mm, Vector3::new(2.0, 3.0, 4.0));
    // Missing or wrong fields.
    for (text, what) in [
        (
            &b"NRRD0004\ndimension: 3\nsizes: 2 1 1\nencoding: raw\n\nab"[..],
            "type",
        ),
        (
            b"NRRD0004\ntype: short\ndimension: 3\nsizes: 1 1 1\nencoding: raw\n\nab",
            "endian",
        ),
        (
            b"NRRD0004\ntype: uint8\ndimension: 3\nsizes: 2 1\nencoding: raw\n\nab",
            "sizes",
        ),
        (
            b"NRRD0004\ntype: uint8\ndimension: 3\nsizes: 2 1 1\nencoding: bzip2\n\nab",
            "bzip2",
        ),
        (
            b"NRRD0004\ntype: quux\ndimension: 3\nsizes: 2 1 1\nencoding: raw\n\nab",
            "quux",
        ),
        (
            b"NRRD0004\ntype: uint8\ndimension: 3\nsizes: 4 1 1\nencoding: raw\n\nab",
            "truncated",
        ),
        (b"MHD\n", "NRRD"),
    ] {
        let err =
            parse_nrrd_volume_from_bytes(text, Path::new("x.nrrd"), &ReadLimits::default()).unwrap_err();
        assert!(err.to_string().contains(what), "{what}: {err}");
        assert_names_file(&err, "x.nrrd");
    }
}

#[test]
fn plus_nrrd_sequences_read_like_metafiles() {
    use flate2::{Compression, write::GzEncoder};
    use std::io::Write;
    // As IGSIO's vtkIGSIONrrdSequenceIO writes it: key/values for frames, "Status" for the image status.
    let header = "NRRD0004\n# Complete NRRD file format specification at:\n# http://teem.sourceforge.net/nrrd/format.html\n\
        dimension: 3\nencoding: gz\nendian: little\nkinds: domain domain                list\n\
        sizes: 3 2                        2\nspace dimension: 2\nspace directions: (1,0) (0,1) none\n\
        space origin: (0,0)\ntype: int16\nultrasound image orientation:=UF\nultrasound image type:=BRIGHTNESS\n\
        Seq_Frame0000_ProbeToTrackerTransform:=1 0 0 5 0 1 0 0 0 0 1 0 0 0 0 1\n\
        Seq_Frame0000_ProbeToTrackerTransformStatus:=OK\nSeq_Frame0000_Timestamp:=3.5\nSeq_Frame0000_Status:=OK\n\
        Seq_Frame0001_Timestamp:=3.6\nSeq_Frame0001_Status:=INVALID\n\n";
    let values: [i16; 12] = [1, 2, 3, 4, 5, 600, 0, 0, 0, 0, 0, 0];
    let mut gz = GzEncoder::new(Vec::new(), Compression::default());
    gz.write_all(&values.iter().flat_map(|v| v.to_le_bytes()).collect::<Vec<u8>>())
        .unwrap();
    let mut bytes = header.as_bytes().to_vec();
    bytes.extend(gz.finish().unwrap());
    let seq = marus_engine::io::parse_nrrd_sequence_from_bytes(
        &bytes,
        Path::new("s.igs.nrrd"),
        &ReadLimits::default(),
    )
    .unwrap();
    assert_eq!(seq.frames.len(), 2);
    assert_eq!(seq.image_size, [3, 2]);
    // UF -> MF flips the columns; 600 clamps to 255.
    assert_eq!(
        seq.frames[0].image.as_ref().unwrap().pixels(),
        &[3, 2, 1, 255, 5, 4]
    );
    assert!(seq.frames[1].image.is_none() && !seq.frames[1].image_status_ok);
    assert_eq!(seq.frames[0].timestamp_s, Some(3.5));
    assert_eq!(
        seq.frames[0].transform("ProbeToTracker").unwrap().matrix[(0, 3)],
        5.0
    );
    assert_eq!(seq.conversion.unwrap().values_clamped, 1);
    // read_sequence dispatches on the extension.
    let dir = tempfile::tempdir().unwrap();
    let path = write_temp(dir.path(), "s.igs.nrrd", &bytes);
    assert_eq!(
        read_sequence(&path, &ReadLimits::default()).unwrap().frames,
        seq.frames
    );
}

#[test]
fn dimensions_whose_product_overflows_64_bits_are_refused() {
    let vol = b"ObjectType = Image\nNDims = 3\nDimSize = 4294967295 4294967295 4294967295\nElementType = MET_UCHAR\nElementDataFile = LOCAL\n";
    let err = parse_metaimage_volume_from_bytes(vol, Path::new("o.mha"), &ReadLimits::default()).unwrap_err();
    assert!(matches!(err, IoError::TooLarge { .. }), "{err}");
    let nrrd =
        b"NRRD0004\ntype: uint8\ndimension: 3\nsizes: 4294967295 4294967295 4294967295\nencoding: raw\n\n";
    let err = parse_nrrd_volume_from_bytes(nrrd, Path::new("o.nrrd"), &ReadLimits::default()).unwrap_err();
    assert!(matches!(err, IoError::TooLarge { .. }), "{err}");
    let seq = b"ObjectType = Image\nNDims = 3\nDimSize = 4294967295 4294967295 4294967295\nElementType = MET_UCHAR\nUltrasoundImageOrientation = MF\nElementDataFile = LOCAL\n";
    let err = parse_sequence_from_bytes(seq, Path::new("o.mha"), &ReadLimits::default()).unwrap_err();
    assert!(matches!(err, IoError::TooLarge { .. }), "{err}");
}
