//! OpenIGTLink against the reference C++ library (Debian's libopenigtlink-dev 1.11, header version 1): a
//! small peer program (`tests/peers/igtl_cpp_peer.cpp`) is compiled here and acts as server and as client.
//! Every message type round-trips with the CRC checked by the library (`Unpack(1)`) and by us; a corrupted
//! CRC and an oversized body from the library's side are refused with the connection surviving or
//! closing cleanly; a SUPRA-style B-mode stream becomes ultrasound frames.
#![allow(clippy::unwrap_used)]

#[path = "peers/messages.rs"]
mod messages;
#[path = "peers/support.rs"]
mod support;

use std::sync::Arc;
use std::time::{Duration, Instant};

use marus_drivers::igtl::{
    ClientEvent, ClientOptions, Connection, Content, IgtlClient, IgtlError, IgtlServer, Message, ReadOptions,
    ServerEvent, ServerOptions, UltrasoundStreamConfig, crc64,
};
use marus_drivers::igtl::{IgtlUltrasoundSource, StringContent};
use marus_drivers::{Clock, SystemClock, UltrasoundSource};
use messages::{assert_same, every_type, world_from_ijk};
use serde_json::Value;
use support::{Peer, f64s, free_port, matrix4};

fn connect_with_retry(port: u16) -> Connection {
    let deadline = Instant::now() + support::PEER_TIMEOUT;
    loop {
        match Connection::connect(
            &format!("127.0.0.1:{port}"),
            Duration::from_secs(1),
            ReadOptions::default(),
        ) {
            Ok(c) => return c,
            Err(e) if Instant::now() > deadline => panic!("cannot connect to the peer: {e}"),
            Err(_) => std::thread::sleep(Duration::from_millis(20)),
        }
    }
}

fn receive(connection: &mut Connection) -> Message {
    connection
        .receive_timeout(support::PEER_TIMEOUT)
        .unwrap()
        .expect("the peer echoed within the timeout")
}

/// Checks what the reference library decoded (its JSON line) against what we sent.
fn check_library_view(sent: &Message, seen: &Value) {
    assert_eq!(seen["event"], "received", "{seen}");
    assert_eq!(seen["type"], sent.content.type_name(), "{seen}");
    assert_eq!(seen["device"], sent.device_name.as_str());
    assert_eq!(seen["crc_ok"], true, "the library's CRC check failed: {seen}");
    let sec = seen["sec"].as_u64().unwrap();
    let nsec = seen["nsec"].as_u64().unwrap();
    assert_eq!(sec, u64::from(sent.timestamp.seconds()));
    // The library's bitwise igtl_frac_to_nanosec truncates by up to about 10 ns; ours rounds exactly.
    let ns_err = nsec.abs_diff(u64::from(sent.timestamp.nanoseconds()));
    assert!(ns_err <= 20, "{nsec} ns vs {} ns", sent.timestamp.nanoseconds());
    match &sent.content {
        Content::Image(image) => {
            assert_eq!(f64s(&seen["size"]), image.size.map(f64::from).to_vec());
            assert_eq!(seen["scalar_type"], image.scalar_type.code());
            assert_eq!(seen["pixels_crc64"], format!("{:016x}", crc64(&image.data)));
            // The library keeps the centre as its "origin" and unit axis vectors times the spacing.
            let spacing = f64s(&seen["spacing"]);
            let normals = matrix4(&seen["matrix"]);
            let mut library_world = normals;
            for c in 0..3 {
                for r in 0..3 {
                    library_world[(r, c)] *= spacing[c];
                }
            }
            let centre = f64s(&seen["origin"]);
            let expected_centre = image.matrix.centre_mm.map(f64::from);
            for (a, b) in centre.iter().zip(expected_centre) {
                assert!((a - b).abs() < 1e-4, "centre {centre:?} vs {expected_centre:?}");
            }
            let ours = world_from_ijk(sent);
            for c in 0..3 {
                for r in 0..3 {
                    assert!(
                        (library_world[(r, c)] - ours[(r, c)]).abs() < 1e-5,
                        "axes {library_world} vs {ours}"
                    );
                }
            }
        }
        Content::Transform(m) => assert!(support::max_abs_diff(&matrix4(&seen["matrix"]), m) < 1e-5),
        Content::Position(p) => {
            // %.9g round-trips an f32 exactly.
            let as_f32 = |v: &Value| f64s(v).into_iter().map(|x| x as f32).collect::<Vec<f32>>();
            assert_eq!(as_f32(&seen["position"]), p.position_mm.to_vec());
            assert_eq!(as_f32(&seen["quaternion"]), p.quaternion.to_vec());
        }
        Content::Status(s) => {
            assert_eq!(seen["code"], s.code);
            assert_eq!(seen["subcode"], s.subcode);
            assert_eq!(seen["error_name"], s.error_name.as_str());
            assert_eq!(seen["message"], s.message.as_str());
        }
        Content::String(s) => {
            assert_eq!(seen["text"], s.text.as_str());
            assert_eq!(seen["encoding"], s.encoding);
        }
        Content::TrackingData(tools) => {
            let seen_tools = seen["tools"].as_array().unwrap();
            assert_eq!(seen_tools.len(), tools.len());
            for (t, s) in tools.iter().zip(seen_tools) {
                assert_eq!(s["name"], t.name.as_str());
                assert!(support::max_abs_diff(&matrix4(&s["matrix"]), &t.matrix) < 1e-5);
            }
        }
        Content::StartTrackingData {
            resolution_ms,
            coordinate_name,
        } => {
            assert_eq!(seen["resolution_ms"], *resolution_ms);
            assert_eq!(seen["coordinate_name"], coordinate_name.as_str());
        }
        Content::Rts(_, status) => assert_eq!(seen["status"], *status),
        Content::Query(..) | Content::Other { .. } | Content::Empty(_) => {}
    }
}

#[test]
fn reference_library_server_round_trips_every_message_type() {
    let port = free_port();
    let peer = Peer::cpp("echo-server", port, &[]);
    peer.wait_for("listening");
    let mut connection = connect_with_retry(port);
    let sent = every_type();
    for message in &sent {
        connection.send(message).unwrap();
        check_library_view(message, &peer.next());
        assert_same(message, &receive(&mut connection));
    }
    connection
        .send(&Message::new(
            "Note",
            messages::stamp(0),
            Content::String(StringContent::new("quit")),
        ))
        .unwrap();
    peer.wait_for("done");
    assert_eq!(sent.len(), 26, "message kinds round-tripped");
}

#[test]
fn reference_library_client_round_trips_against_our_server() {
    let server = IgtlServer::bind("127.0.0.1:0", ServerOptions::default()).unwrap();
    let peer = Peer::cpp("echo-client", server.local_addr().port(), &[]);
    let client = match server.recv_timeout(support::PEER_TIMEOUT) {
        Some(ServerEvent::ClientConnected { client, .. }) => client,
        other => panic!(
            "expected a connection, got {other:?}; peer stderr: {}",
            peer.stderr()
        ),
    };
    peer.wait_for("connected");
    for message in &every_type() {
        server.send_to(client, message).unwrap();
        check_library_view(message, &peer.next());
        match server.recv_timeout(support::PEER_TIMEOUT) {
            Some(ServerEvent::Message {
                client: from,
                message: echo,
                ..
            }) => {
                assert_eq!(from, client);
                assert_same(message, &echo);
            }
            other => panic!(
                "expected the echo of {}, got {other:?}",
                message.content.type_name()
            ),
        }
    }
    server
        .send_to(
            client,
            &Message::new(
                "Note",
                messages::stamp(0),
                Content::String(StringContent::new("quit")),
            ),
        )
        .unwrap();
    peer.wait_for("done");
    assert!(matches!(
        server.recv_timeout(support::PEER_TIMEOUT),
        Some(ServerEvent::ClientDisconnected { .. })
    ));
}

fn next_client_event(client: &IgtlClient) -> ClientEvent {
    client
        .recv_timeout(support::PEER_TIMEOUT)
        .expect("a client event within the timeout")
}

#[test]
fn a_corrupted_crc_is_rejected_and_the_connection_survives() {
    let port = free_port();
    let peer = Peer::cpp("bad-crc-server", port, &[]);
    peer.wait_for("listening");
    let client = IgtlClient::spawn(&format!("127.0.0.1:{port}"), ClientOptions::default());
    assert!(matches!(
        next_client_event(&client),
        ClientEvent::Connected { count: 1 }
    ));
    match next_client_event(&client) {
        ClientEvent::Rejected(IgtlError::CrcMismatch {
            type_name,
            device_name,
            expected,
            computed,
        }) => {
            assert_eq!(
                (type_name.as_str(), device_name.as_str()),
                ("TRANSFORM", "Corrupted")
            );
            assert_ne!(expected, computed);
        }
        other => panic!("expected a CRC rejection, got {other:?}"),
    }
    match next_client_event(&client) {
        ClientEvent::Message { message, .. } => {
            assert_eq!(message.device_name, "AfterBadCrc");
            assert_eq!(
                message.content,
                Content::String(StringContent::new("still connected"))
            );
        }
        other => panic!("expected the next message on the same connection, got {other:?}"),
    }
    client
        .send(&Message::new(
            "Note",
            messages::stamp(0),
            Content::String(StringContent::new("quit")),
        ))
        .unwrap();
    peer.wait_for("done");
}

#[test]
fn an_oversized_body_closes_the_connection_and_the_client_reconnects() {
    let port = free_port();
    let peer = Peer::cpp("oversized-server", port, &[]);
    peer.wait_for("listening");
    let options = ClientOptions {
        read: ReadOptions {
            max_body_bytes: 64 << 20,
            ..ReadOptions::default()
        },
        ..ClientOptions::default()
    };
    let client = IgtlClient::spawn(&format!("127.0.0.1:{port}"), options);
    assert!(matches!(
        next_client_event(&client),
        ClientEvent::Connected { count: 1 }
    ));
    match next_client_event(&client) {
        ClientEvent::Disconnected(IgtlError::BodyTooLarge {
            body_size,
            cap,
            device_name,
            ..
        }) => {
            assert_eq!((body_size, cap), (1 << 40, 64 << 20));
            assert_eq!(device_name, "Oversized");
        }
        other => panic!("expected the connection to be closed for the oversized body, got {other:?}"),
    }
    peer.wait_for("first_connection_closed");
    assert!(matches!(
        next_client_event(&client),
        ClientEvent::Connected { count: 2 }
    ));
    match next_client_event(&client) {
        ClientEvent::Message { message, .. } => {
            assert_eq!(
                message.content,
                Content::String(StringContent::new("hello again"))
            );
        }
        other => panic!("expected a message on the new connection, got {other:?}"),
    }
    client
        .send(&Message::new(
            "Note",
            messages::stamp(0),
            Content::String(StringContent::new("quit")),
        ))
        .unwrap();
    peer.wait_for("done");
}

#[test]
fn a_supra_style_stream_becomes_ultrasound_frames() {
    let port = free_port();
    let frames = 12;
    let peer = Peer::cpp("supra-server", port, &[&frames.to_string()]);
    peer.wait_for("listening");
    let clock: Arc<dyn Clock> = Arc::new(SystemClock::new());
    let mut source = IgtlUltrasoundSource::connect(
        UltrasoundStreamConfig::supra(&format!("127.0.0.1:{port}")),
        Arc::clone(&clock),
    );
    let mut received = Vec::new();
    let deadline = Instant::now() + support::PEER_TIMEOUT;
    while received.len() < frames && Instant::now() < deadline {
        received.extend(source.poll().unwrap());
        std::thread::sleep(Duration::from_millis(5));
    }
    assert_eq!(
        received.len(),
        frames,
        "frames received; stats {:?}",
        source.stats()
    );
    let mut sent_times = Vec::new();
    for _ in 0..frames {
        let line = peer.wait_for("sent_frame");
        sent_times.push(line["sec"].as_f64().unwrap() + line["nsec"].as_f64().unwrap() * 1e-9);
    }
    for (f, stamped) in received.iter().enumerate() {
        let frame = &stamped.value;
        assert_eq!((frame.image.width(), frame.image.height()), (64, 48));
        let wrong = (0..48u32)
            .flat_map(|y| (0..64u32).map(move |x| (x, y)))
            .filter(|&(x, y)| frame.image.get(x, y) != Some(((x + 2 * y + 7 * f as u32) & 0xFF) as u8))
            .count();
        assert_eq!(wrong, 0, "frame {f}: pixels differ from what SUPRA sent");
        // 0.2 mm/px from the IMAGE spacing; the probe origin at the middle of the top row.
        assert!(
            (frame.probe_from_image[(0, 0)] - 0.2).abs() < 1e-6
                && (frame.probe_from_image[(1, 1)] - 0.2).abs() < 1e-6
        );
        assert!((frame.probe_from_image[(0, 3)] + 0.2 * 31.5).abs() < 1e-5);
        assert!(frame.reference_from_image.is_none(), "SUPRA carries no pose");
    }
    // Unix timestamps map onto the system clock keeping the sender's spacing (to 2 us) and landing before
    // the moment they were polled.
    for f in 1..frames {
        let ours = received[f].time_s - received[0].time_s;
        let theirs = sent_times[f] - sent_times[0];
        assert!((ours - theirs).abs() < 2e-6, "frame {f}: {ours} s vs {theirs} s");
    }
    assert!(received[frames - 1].time_s <= clock.now_s() + 1e-3);
    assert_eq!(source.stats().frames_delivered, frames as u64);
    assert_eq!(source.dropped_frames(), 0);
}
