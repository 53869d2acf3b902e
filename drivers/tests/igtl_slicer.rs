//! The 3D Slicer output: a pyigtl client (whose IMAGE decoding matches OpenIGTLinkIF's: the centre position
//! shifted back by `(size-1)/2` voxels) receives the live volume and the current slice; their `ijk_to_ras`
//! must be `diag(-1,-1,1) * reference_from_volume` / `* reference_from_image` (the LPS reference of the
//! `.mha` files) to 1e-4 mm, with the voxels intact. Queries (`GET_IMAGE`, `STP_IMAGE`, `STT_IMAGE`) are answered.
#![allow(clippy::unwrap_used)]

#[path = "peers/support.rs"]
mod support;

use std::time::{Duration, Instant};

use marus_drivers::igtl::{
    Connection, Content, DataType, IgtlTimestamp, Message, QueryKind, ReadOptions, SlicerOptions,
    SlicerServer, crc64,
};
use marus_engine::{GrayImage, Volume, VolumeGeometry};
use nalgebra::{Matrix3, Matrix4, Rotation3, Vector3, Vector4};
use support::{Peer, matrix4};

fn volume() -> Volume {
    let direction: Matrix3<f64> = *Rotation3::from_euler_angles(0.1, 0.2, -0.3).matrix();
    let geometry = VolumeGeometry::with_direction(
        Vector3::new(-20.0, 35.5, 110.25),
        Vector3::new(0.5, 0.5, 0.8),
        [20, 15, 10],
        direction,
    )
    .unwrap();
    let mut v = Volume::zeros(geometry);
    for (i, voxel) in v.voxels.iter_mut().enumerate() {
        *voxel = (i * 13 % 256) as u8;
    }
    v
}

fn slice_pose() -> Matrix4<f64> {
    // An ImageToReference-like pose: 0.2 mm x 0.25 mm pixels, rotated, with a zero k column (2D pose).
    let r = Rotation3::from_euler_angles(0.4, -0.1, 0.7);
    let mut m = Matrix4::identity();
    m.fixed_view_mut::<3, 1>(0, 0)
        .copy_from(&(r * Vector3::x() * 0.2));
    m.fixed_view_mut::<3, 1>(0, 1)
        .copy_from(&(r * Vector3::y() * 0.25));
    m.fixed_view_mut::<3, 1>(0, 2).copy_from(&Vector3::zeros());
    m.fixed_view_mut::<3, 1>(0, 3)
        .copy_from(&Vector3::new(5.0, -7.0, 120.0));
    m
}

fn lps_to_ras() -> Matrix4<f64> {
    Matrix4::from_diagonal(&Vector4::new(-1.0, -1.0, 1.0, 1.0))
}

#[test]
fn slicer_sees_the_volume_and_the_slice_in_ras() {
    let mut slicer = SlicerServer::bind("127.0.0.1:0", SlicerOptions::default()).unwrap();
    let peer = Peer::pyigtl("watch-client", slicer.local_addr().port(), &["2"]);
    let deadline = Instant::now() + support::PEER_TIMEOUT;
    while slicer.client_count() == 0 {
        assert!(
            Instant::now() < deadline,
            "pyigtl never connected: {}",
            peer.stderr()
        );
        slicer.service();
        std::thread::sleep(Duration::from_millis(10));
    }
    slicer.service();
    let v = volume();
    let slice = GrayImage::new(64, 48, (0..64 * 48).map(|i| (i % 200) as u8).collect::<Vec<u8>>()).unwrap();
    assert_eq!(
        slicer
            .publish_volume(&v, IgtlTimestamp::from_secs_f64(1.7e9))
            .unwrap(),
        1
    );
    assert_eq!(
        slicer
            .publish_slice(&slice, &slice_pose(), IgtlTimestamp::from_secs_f64(1.7e9))
            .unwrap(),
        1
    );

    let seen_volume = peer.wait_for("received");
    assert_eq!(seen_volume["device"], "marus_volume");
    assert_eq!(seen_volume["crc_ok"], true);
    assert_eq!(seen_volume["shape"], serde_json::json!([10, 15, 20]));
    assert_eq!(seen_volume["pixels_crc64"], format!("{:016x}", crc64(&v.voxels)));
    let ras_from_ijk = matrix4(&seen_volume["ijk_to_world"]);
    let expected = lps_to_ras() * v.geometry.reference_from_volume();
    let err = support::max_abs_diff(&ras_from_ijk, &expected);
    assert!(
        err < 1e-4,
        "volume ijk_to_ras off by {err}:\n{ras_from_ijk}\nvs\n{expected}"
    );
    // The last voxel's centre, the one most sensitive to the centre convention.
    let last = ras_from_ijk * Vector4::new(19.0, 14.0, 9.0, 1.0);
    let want = v.geometry.voxel_centre_mm(19.0, 14.0, 9.0);
    assert!((last.xyz() - Vector3::new(-want.x, -want.y, want.z)).norm() < 1e-4);

    let seen_slice = peer.wait_for("received");
    assert_eq!(seen_slice["device"], "marus_slice");
    assert_eq!(seen_slice["crc_ok"], true);
    assert_eq!(
        seen_slice["pixels_crc64"],
        format!("{:016x}", crc64(slice.pixels()))
    );
    let ras_from_pixel = matrix4(&seen_slice["ijk_to_world"]);
    let want = lps_to_ras() * slice_pose();
    for (x, y) in [(0.0, 0.0), (63.0, 0.0), (0.0, 47.0), (63.0, 47.0)] {
        let p = Vector4::new(x, y, 0.0, 1.0);
        let e = (ras_from_pixel * p - want * p).norm();
        assert!(e < 1e-4, "pixel ({x}, {y}) off by {e} mm");
    }
    // The zero k column of a 2D pose is replaced by the plane normal (Slicer normalises it).
    let k: Vector3<f64> = ras_from_pixel.fixed_view::<3, 1>(0, 2).into_owned();
    assert!((k.norm() - 0.2).abs() < 1e-5);
    peer.wait_for("done");
}

/// Services the server until the viewer receives something.
fn answer(slicer: &mut SlicerServer, viewer: &mut Connection) -> Message {
    let end = Instant::now() + support::PEER_TIMEOUT;
    loop {
        slicer.service();
        if let Some(m) = viewer.receive_timeout(Duration::from_millis(20)).unwrap() {
            return m;
        }
        assert!(Instant::now() < end, "no answer from the Slicer server");
    }
}

#[test]
fn image_queries_are_answered() {
    let mut slicer = SlicerServer::bind("127.0.0.1:0", SlicerOptions::default()).unwrap();
    let mut viewer = Connection::connect(
        &slicer.local_addr().to_string(),
        Duration::from_secs(2),
        ReadOptions::default(),
    )
    .unwrap();
    let deadline = Instant::now() + support::PEER_TIMEOUT;
    while slicer.client_count() == 0 {
        assert!(Instant::now() < deadline);
        slicer.service();
        std::thread::sleep(Duration::from_millis(5));
    }
    slicer.service();
    let query = |kind| {
        Message::new(
            "marus_volume",
            IgtlTimestamp::UNSET,
            Content::Query(kind, DataType::Image),
        )
    };

    // Nothing published yet: an IMAGE without body, as the protocol asks.
    viewer.send(&query(QueryKind::Get)).unwrap();
    let empty = answer(&mut slicer, &mut viewer);
    assert_eq!(
        (empty.device_name.as_str(), &empty.content),
        ("marus_volume", &Content::Empty(DataType::Image))
    );

    let v = volume();
    assert_eq!(
        slicer
            .publish_volume(&v, IgtlTimestamp::from_secs_f64(5.0))
            .unwrap(),
        1
    );
    let pushed = answer(&mut slicer, &mut viewer);
    viewer.send(&query(QueryKind::Get)).unwrap();
    let fetched = answer(&mut slicer, &mut viewer);
    assert_eq!(fetched, pushed);
    assert!(matches!(&fetched.content, Content::Image(i) if i.data == v.voxels));

    // STP_IMAGE pauses this viewer (acknowledged), STT_IMAGE resumes it.
    let slice = GrayImage::filled(8, 6, 9).unwrap();
    viewer.send(&query(QueryKind::Stop)).unwrap();
    assert_eq!(
        answer(&mut slicer, &mut viewer).content,
        Content::Rts(DataType::Image, 0)
    );
    assert_eq!(
        slicer
            .publish_slice(&slice, &slice_pose(), IgtlTimestamp::UNSET)
            .unwrap(),
        0
    );
    viewer.send(&query(QueryKind::Start)).unwrap();
    assert_eq!(
        answer(&mut slicer, &mut viewer).content,
        Content::Rts(DataType::Image, 0)
    );
    assert_eq!(
        slicer
            .publish_slice(&slice, &slice_pose(), IgtlTimestamp::UNSET)
            .unwrap(),
        1
    );
    let resumed = answer(&mut slicer, &mut viewer);
    assert_eq!(resumed.device_name, "marus_slice");
}
