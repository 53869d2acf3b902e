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

/// A 128 x 128 x 64 volume (1 MiB), big enough that a handful fill a loopback socket's buffers.
fn large_volume() -> Volume {
    let geometry =
        VolumeGeometry::new(Vector3::zeros(), Vector3::new(0.5, 0.5, 0.5), [128, 128, 64]).unwrap();
    let mut v = Volume::zeros(geometry);
    for (i, voxel) in v.voxels.iter_mut().enumerate() {
        *voxel = (i % 251) as u8;
    }
    v
}

fn connect_raw(address: std::net::SocketAddr) -> std::net::TcpStream {
    let stream = std::net::TcpStream::connect(address).unwrap();
    stream.set_read_timeout(Some(Duration::from_millis(200))).unwrap();
    stream
}

/// Reads until the server closes the connection (true) or `within` passes (false).
fn closed_by_server(stream: &mut std::net::TcpStream, within: Duration) -> bool {
    use std::io::Read;
    let end = Instant::now() + within;
    let mut sink = vec![0u8; 64 << 10];
    while Instant::now() < end {
        match stream.read(&mut sink) {
            Ok(0) => return true,
            Ok(_) => {}
            Err(e)
                if matches!(
                    e.kind(),
                    std::io::ErrorKind::WouldBlock | std::io::ErrorKind::TimedOut
                ) => {}
            Err(_) => return true,
        }
    }
    false
}

/// The garbage a hostile or broken client sends, by kind: a header announcing a 4 GiB body, messages with
/// wrong CRCs, random bytes (not OpenIGTLink at all).
fn garbage(kind: usize, round: usize) -> Vec<u8> {
    let query = Message::new(
        "marus_volume",
        IgtlTimestamp::UNSET,
        Content::Query(QueryKind::Get, DataType::Image),
    );
    match kind {
        0 => {
            let mut bytes = query.encode().unwrap();
            bytes[42..50].copy_from_slice(&(4u64 << 30).to_be_bytes());
            bytes
        }
        1 => {
            let mut one = Message::new(
                "marus_volume",
                IgtlTimestamp::UNSET,
                Content::String(marus_drivers::igtl::StringContent::new("hello")),
            )
            .encode()
            .unwrap();
            let last = one.len() - 1;
            one[last] ^= 0x55;
            one.repeat(20)
        }
        _ => {
            let mut state = 0x9e37_79b9_7f4a_7c15_u64 ^ (round as u64);
            (0..4096)
                .map(|_| {
                    state ^= state << 13;
                    state ^= state >> 7;
                    state ^= state << 17;
                    (state >> 56) as u8
                })
                .collect()
        }
    }
}

/// Sixteen viewers at once, as anything on the network may connect: four read everything, four never
/// read, four send garbage (a 4 GiB size claim, wrong CRCs, random bytes, a cut header), four ask for the
/// volume and hang up in the middle of the answer, again and again. While 40 volumes of 1 MiB are
/// published: the bytes the server holds for its clients stay within one volume and one slice per
/// client (no backlog for the readers that never read), the readers and, once they start reading, the
/// stalled ones end with the newest volume (the stalled ones having skipped most of the others), every
/// garbage sender is disconnected by the server within 2 s of its garbage, and nothing panics.
#[test]
fn untrusted_viewers_get_the_newest_volume_and_hold_a_bounded_amount_of_memory() {
    use std::io::{Read, Write};
    use std::sync::Arc;
    use std::sync::atomic::{AtomicBool, Ordering};

    let mut slicer = SlicerServer::bind("127.0.0.1:0", SlicerOptions::default()).unwrap();
    let address = slicer.local_addr();
    let done = Arc::new(AtomicBool::new(false));
    let newest_stamp = 40.0;

    let readers: Vec<_> = (0..4)
        .map(|_| {
            let done = Arc::clone(&done);
            std::thread::spawn(move || {
                let mut viewer = Connection::connect(
                    &address.to_string(),
                    Duration::from_secs(2),
                    ReadOptions::default(),
                )
                .unwrap();
                let mut last_volume = None;
                let mut quiet_since = Instant::now();
                while !done.load(Ordering::SeqCst) || quiet_since.elapsed() < Duration::from_millis(500) {
                    match viewer.receive_timeout(Duration::from_millis(20)).unwrap() {
                        Some(m) if m.device_name == "marus_volume" => {
                            last_volume = Some(m.timestamp.as_secs_f64());
                            quiet_since = Instant::now();
                        }
                        Some(_) => quiet_since = Instant::now(),
                        None => {}
                    }
                }
                last_volume
            })
        })
        .collect();
    let mut stalled: Vec<_> = (0..4).map(|_| connect_raw(address)).collect();

    let garbage_senders: Vec<_> = (0..4)
        .map(|kind| {
            std::thread::spawn(move || {
                let mut closed = Vec::new();
                for round in 0..3 {
                    let mut stream = connect_raw(address);
                    if kind == 3 {
                        // A cut header: the client itself hangs up mid-message.
                        stream.write_all(&garbage(0, round)[..30]).unwrap();
                        drop(stream);
                        closed.push(true);
                    } else {
                        // The server may close while the garbage is still being written.
                        let _ = stream.write_all(&garbage(kind, round));
                        closed.push(closed_by_server(&mut stream, Duration::from_secs(2)));
                    }
                    std::thread::sleep(Duration::from_millis(50));
                }
                closed
            })
        })
        .collect();
    let quitters: Vec<_> = (0..4)
        .map(|_| {
            let done = Arc::clone(&done);
            std::thread::spawn(move || {
                let query = Message::new(
                    "marus_volume",
                    IgtlTimestamp::UNSET,
                    Content::Query(QueryKind::Get, DataType::Image),
                )
                .encode()
                .unwrap();
                let mut rounds = 0;
                while !done.load(Ordering::SeqCst) {
                    let mut stream = connect_raw(address);
                    stream.write_all(&query).unwrap();
                    let mut part = [0u8; 1000];
                    let _ = stream.read(&mut part);
                    drop(stream);
                    rounds += 1;
                    std::thread::sleep(Duration::from_millis(30));
                }
                rounds
            })
        })
        .collect();

    let deadline = Instant::now() + support::PEER_TIMEOUT;
    while slicer.client_count() < 8 {
        assert!(
            Instant::now() < deadline,
            "{} viewers connected",
            slicer.client_count()
        );
        slicer.service();
        std::thread::sleep(Duration::from_millis(5));
    }
    let v = large_volume();
    let slice = GrayImage::filled(256, 256, 7).unwrap();
    let volume_bytes = slicer
        .volume_message(&v, IgtlTimestamp::UNSET)
        .unwrap()
        .encode()
        .unwrap()
        .len() as u64;
    let slice_bytes = slicer
        .slice_message(&slice, &slice_pose(), IgtlTimestamp::UNSET)
        .unwrap()
        .encode()
        .unwrap()
        .len() as u64;
    let mut most_queued = 0;
    for stamp in 1..=40 {
        slicer
            .publish_slice(
                &slice,
                &slice_pose(),
                IgtlTimestamp::from_secs_f64(f64::from(stamp)),
            )
            .unwrap();
        slicer
            .publish_volume(&v, IgtlTimestamp::from_secs_f64(f64::from(stamp)))
            .unwrap();
        most_queued = most_queued.max(slicer.server().queued_bytes());
        std::thread::sleep(Duration::from_millis(25));
    }
    for _ in 0..40 {
        slicer.service();
        most_queued = most_queued.max(slicer.server().queued_bytes());
        std::thread::sleep(Duration::from_millis(10));
    }
    done.store(true, Ordering::SeqCst);
    let per_client = volume_bytes + slice_bytes;
    println!(
        "most bytes held for clients: {most_queued} ({:.2} volume+slice per connected client); {} published \
         messages replaced before they were sent",
        most_queued as f64 / per_client as f64 / 16.0,
        slicer.server().superseded_messages()
    );
    assert!(
        most_queued <= 16 * per_client,
        "the server held {most_queued} bytes for its clients, over one volume and one slice for each of 16 \
         ({} bytes)",
        16 * per_client
    );

    for reader in readers {
        assert_eq!(reader.join().unwrap(), Some(newest_stamp));
    }
    for stream in &mut stalled {
        let mut received = Vec::new();
        let end = Instant::now() + Duration::from_secs(5);
        let mut buffer = vec![0u8; 1 << 20];
        let mut volumes = Vec::new();
        while Instant::now() < end && volumes.last() != Some(&newest_stamp) {
            slicer.service();
            match stream.read(&mut buffer) {
                Ok(0) => break,
                Ok(n) => received.extend_from_slice(&buffer[..n]),
                Err(_) => {}
            }
            let mut cursor = std::io::Cursor::new(&received[..]);
            volumes.clear();
            while let Ok(Some(m)) = marus_drivers::igtl::read_message(&mut cursor, &ReadOptions::default()) {
                if m.device_name == "marus_volume" {
                    volumes.push(m.timestamp.as_secs_f64());
                }
            }
        }
        println!("a stalled viewer, once it reads, gets the volumes {volumes:?}");
        assert_eq!(volumes.last(), Some(&newest_stamp), "{volumes:?}");
        assert!(
            volumes.len() < 20,
            "{} of 40 volumes were held for a stalled viewer",
            volumes.len()
        );
    }
    for (kind, sender) in garbage_senders.into_iter().enumerate() {
        assert_eq!(
            sender.join().unwrap(),
            vec![true; 3],
            "garbage of kind {kind} not disconnected"
        );
    }
    for quitter in quitters {
        assert!(quitter.join().unwrap() > 0);
    }
}

/// A flood of connections: beyond `max_clients` connected at once, a connection is closed on accept and
/// counted, and once a client leaves a new one is served again.
#[test]
fn connections_beyond_the_client_limit_are_closed_on_accept() {
    let options = marus_drivers::igtl::ServerOptions {
        max_clients: 2,
        ..marus_drivers::igtl::ServerOptions::default()
    };
    let server = marus_drivers::igtl::IgtlServer::bind("127.0.0.1:0", options).unwrap();
    let address = server.local_addr();
    let first = connect_raw(address);
    let _second = connect_raw(address);
    let deadline = Instant::now() + support::PEER_TIMEOUT;
    while server.client_count() < 2 {
        assert!(Instant::now() < deadline);
        std::thread::sleep(Duration::from_millis(5));
    }
    let mut third = connect_raw(address);
    assert!(closed_by_server(&mut third, Duration::from_secs(2)));
    assert_eq!(server.refused_clients(), 1);
    drop(first);
    while server.client_count() > 1 {
        assert!(Instant::now() < deadline);
        std::thread::sleep(Duration::from_millis(5));
    }
    let mut fourth = connect_raw(address);
    assert!(!closed_by_server(&mut fourth, Duration::from_millis(300)));
    assert_eq!(server.client_count(), 2);
}
