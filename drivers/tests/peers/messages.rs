//! The messages the peer tests round-trip, and how to compare a decoded echo with what was sent.
#![allow(dead_code, clippy::unwrap_used)]

use marus_drivers::igtl::{
    Content, CoordinateSystem, DataType, Endian, IgtlTimestamp, ImageContent, ImageMatrix, Message,
    MetadataEntry, PositionContent, QueryKind, ScalarType, StatusContent, StringContent, TrackingElement,
    TrackingKind,
};
use nalgebra::{Matrix4, Rotation3, Vector3};

/// A rigid pose with a non-trivial rotation, mm.
pub fn pose(seed: f64) -> Matrix4<f64> {
    let mut m = Rotation3::from_euler_angles(0.3 * seed, -0.2, 1.1 + seed).to_homogeneous();
    m.fixed_view_mut::<3, 1>(0, 3)
        .copy_from(&Vector3::new(12.5 * seed, -40.25, 300.0));
    m
}

/// `pose` with anisotropic pixel spacing folded in (an ImageToReference-like matrix).
pub fn scaled_pose(seed: f64, spacing: [f64; 3]) -> Matrix4<f64> {
    let mut m = pose(seed);
    for c in 0..3 {
        for r in 0..3 {
            m[(r, c)] *= spacing[c];
        }
    }
    m
}

/// A timestamp with a fraction that exercises the 32.32 conversion.
pub fn stamp(n: u32) -> IgtlTimestamp {
    IgtlTimestamp::from_parts(1_700_000_000 + n, 123_456_789 + n * 1000)
}

/// 2D u8, 3D big-endian i16 in LPS, 2D f32: the image shapes the peers must agree on.
pub fn images() -> Vec<Message> {
    let u8_2d = ImageContent::new(
        ScalarType::U8,
        [7, 5, 1],
        &scaled_pose(1.0, [0.2, 0.3, 1.0]),
        (0..35).map(|i| (i * 7) as u8).collect(),
    );
    let mut i16_3d = ImageContent::new(
        ScalarType::I16,
        [4, 3, 2],
        &scaled_pose(2.0, [0.5, 0.5, 1.5]),
        (0..24i16).flat_map(|i| (i * 300 - 2000).to_be_bytes()).collect(),
    );
    i16_3d.endian = Endian::Big;
    i16_3d.coordinate = CoordinateSystem::Lps;
    let f32_2d = ImageContent::new(
        ScalarType::F32,
        [3, 2, 1],
        &scaled_pose(3.0, [0.1, 0.1, 0.1]),
        (0..6)
            .flat_map(|i| (i as f32 * 0.25 - 0.5).to_le_bytes())
            .collect(),
    );
    vec![
        Message::new("ImageU8", stamp(1), Content::Image(u8_2d)),
        Message::new("ImageI16", stamp(2), Content::Image(i16_3d)),
        Message::new("ImageF32", stamp(3), Content::Image(f32_2d)),
    ]
}

/// Every content type and query this implementation speaks, header version 1.
pub fn every_type() -> Vec<Message> {
    let mut all = images();
    all.push(Message::new(
        "ProbeToTracker",
        stamp(4),
        Content::Transform(pose(0.5)),
    ));
    all.push(Message::new(
        "Stylus",
        stamp(5),
        Content::Position(PositionContent {
            position_mm: [1.5, -2.25, 300.125],
            quaternion: [0.0, 0.6, 0.0, 0.8],
        }),
    ));
    all.push(Message::new(
        "Scanner",
        stamp(6),
        Content::Status(StatusContent {
            code: 13,
            subcode: -4_294_967_296,
            error_name: "NotReady".into(),
            message: "probe warming up".into(),
        }),
    ));
    all.push(Message::new(
        "Note",
        stamp(7),
        Content::String(StringContent::new("sweep 3 of 5")),
    ));
    all.push(Message::new(
        "Tracker",
        stamp(8),
        Content::TrackingData(vec![
            TrackingElement {
                name: "Probe".into(),
                kind: TrackingKind::SixDof,
                matrix: pose(1.5),
            },
            TrackingElement {
                name: "Reference".into(),
                kind: TrackingKind::Tracker,
                matrix: pose(-0.5),
            },
        ]),
    ));
    let data_types = [
        DataType::Image,
        DataType::Transform,
        DataType::Position,
        DataType::Status,
        DataType::String,
        DataType::TrackingData,
    ];
    for d in data_types {
        all.push(Message::new("Query", stamp(9), Content::Query(QueryKind::Get, d)));
    }
    for d in [DataType::Image, DataType::Transform, DataType::Position] {
        all.push(Message::new(
            "Query",
            stamp(10),
            Content::Query(QueryKind::Start, d),
        ));
        all.push(Message::new(
            "Query",
            stamp(11),
            Content::Query(QueryKind::Stop, d),
        ));
    }
    all.push(Message::new(
        "Tracker",
        stamp(12),
        Content::StartTrackingData {
            resolution_ms: 50,
            coordinate_name: "Reference".into(),
        },
    ));
    all.push(Message::new(
        "Tracker",
        stamp(13),
        Content::Query(QueryKind::Stop, DataType::TrackingData),
    ));
    for (i, d) in [
        DataType::Image,
        DataType::Transform,
        DataType::Position,
        DataType::TrackingData,
    ]
    .into_iter()
    .enumerate()
    {
        all.push(Message::new("Ack", stamp(14), Content::Rts(d, (i % 2) as u8)));
    }
    all
}

/// What pyigtl speaks: IMAGE, TRANSFORM, STRING, in both header versions (version 2 with metadata).
pub fn pyigtl_types() -> Vec<Message> {
    let mut v1 = images();
    v1.push(Message::new(
        "ProbeToTracker",
        stamp(4),
        Content::Transform(pose(0.5)),
    ));
    v1.push(Message::new(
        "Note",
        stamp(7),
        Content::String(StringContent::new("sweep 3 of 5")),
    ));
    v1.push(Message::new(
        "Note",
        stamp(8),
        Content::String(StringContent::new("depth 5 mm, gain 40%")),
    ));
    let v2: Vec<Message> = v1
        .iter()
        .enumerate()
        .map(|(i, m)| {
            m.clone().with_metadata(
                100 + i as u32,
                vec![
                    MetadataEntry::new("TransformStatus", "OK"),
                    MetadataEntry::new("Probe", "Cicada-64"),
                ],
            )
        })
        .collect();
    v1.into_iter().chain(v2).collect()
}

/// Asserts that `back` (an echo decoded by us) carries what `sent` carried; floats within f32 precision.
pub fn assert_same(sent: &Message, back: &Message) {
    assert_eq!(back.device_name, sent.device_name);
    assert_eq!(back.content.type_name(), sent.content.type_name());
    assert!(
        back.timestamp.0.abs_diff(sent.timestamp.0) < 1 << 13,
        "{}: timestamp {} vs {} (more than 2 us apart)",
        sent.device_name,
        back.timestamp.as_secs_f64(),
        sent.timestamp.as_secs_f64()
    );
    match (&sent.content, &back.content) {
        (Content::Transform(a), Content::Transform(b)) => assert!((a - b).abs().max() < 1e-4, "{a} vs {b}"),
        (Content::TrackingData(a), Content::TrackingData(b)) => {
            assert_eq!(a.len(), b.len());
            for (x, y) in a.iter().zip(b) {
                assert_eq!((&x.name, x.kind), (&y.name, y.kind));
                assert!((x.matrix - y.matrix).abs().max() < 1e-4);
            }
        }
        (Content::Position(a), Content::Position(b)) => {
            for (x, y) in a
                .position_mm
                .iter()
                .chain(&a.quaternion)
                .zip(b.position_mm.iter().chain(&b.quaternion))
            {
                assert!((x - y).abs() < 1e-6, "{a:?} vs {b:?}");
            }
        }
        (Content::Image(a), Content::Image(b)) => {
            assert_eq!(
                (
                    a.scalar_type,
                    a.components,
                    a.endian,
                    a.coordinate,
                    a.size,
                    a.subvolume_size,
                    a.subvolume_offset
                ),
                (
                    b.scalar_type,
                    b.components,
                    b.endian,
                    b.coordinate,
                    b.size,
                    b.subvolume_size,
                    b.subvolume_offset
                )
            );
            assert_eq!(a.data, b.data, "{}: pixel data", sent.device_name);
            let err = (a.world_from_ijk() - b.world_from_ijk()).abs().max();
            assert!(
                err < 1e-4,
                "{}: world_from_ijk differs by {err}",
                sent.device_name
            );
        }
        (a, b) => assert_eq!(a, b),
    }
}

/// The image's `world_from_ijk`, for comparing with a peer's.
pub fn world_from_ijk(m: &Message) -> Matrix4<f64> {
    match &m.content {
        Content::Image(i) => ImageMatrix::world_from_ijk(&i.matrix, i.size),
        _ => panic!("not an image"),
    }
}
