//! The codec's round trips in both header versions, the IMAGE centre convention, and the rejection of
//! malformed bodies with their reason.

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
