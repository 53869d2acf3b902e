//! OpenIGTLink against pyigtl (PyPI) as server and as client: IMAGE, TRANSFORM and STRING (what pyigtl
//! implements to the specification) round-trip in header versions 1 and 2 (with metadata and message id),
//! with the CRC checked on both sides (pyigtl itself does not check CRCs, so its peer script compares the
//! header CRC with pyigtl's CRC64 of the bytes pyigtl read). Also: reconnection on both ends.
#![allow(clippy::unwrap_used)]

#[path = "peers/messages.rs"]
mod messages;
#[path = "peers/support.rs"]
mod support;

use std::time::{Duration, Instant};

use marus_drivers::igtl::{
    ClientEvent, ClientOptions, Connection, Content, CoordinateSystem, Endian, IgtlClient, IgtlServer,
    Message, ReadOptions, ScalarType, ServerEvent, ServerOptions, StringContent, crc64,
};
use messages::{assert_same, pyigtl_types, world_from_ijk};
use serde_json::Value;
use support::{Peer, free_port, matrix4};

/// Checks what pyigtl decoded (its JSON line) against what we sent.
fn check_pyigtl_view(sent: &Message, seen: &Value) {
    assert_eq!(seen["event"], "received", "{seen}");
    assert_eq!(seen["type"], sent.content.type_name().as_str());
    assert_eq!(seen["device"], sent.device_name.as_str());
    assert_eq!(
        seen["crc_ok"], true,
        "CRC of our message failed on the pyigtl side: {seen}"
    );
    assert_eq!(seen["header_version"], sent.header_version.number());
    assert_eq!(seen["message_id"], sent.message_id);
    let metadata = seen["metadata"].as_object().unwrap();
    assert_eq!(metadata.len(), sent.metadata.len());
    for entry in &sent.metadata {
        assert_eq!(
            metadata[&entry.key],
            entry.value.as_str(),
            "metadata {:?}",
            entry.key
        );
    }
    assert!((seen["timestamp"].as_f64().unwrap() - sent.timestamp.as_secs_f64()).abs() < 1e-6);
    match &sent.content {
        Content::Image(image) => {
            let shape: Vec<u64> = seen["shape"]
                .as_array()
                .unwrap()
                .iter()
                .map(|v| v.as_u64().unwrap())
                .collect();
            let [i, j, k] = image.size.map(u64::from);
            assert!(
                shape == [k, j, i] || shape == [j, i] && k == 1,
                "shape {shape:?} vs size {:?}",
                image.size
            );
            let dtype = seen["dtype"].as_str().unwrap();
            let expected = match image.scalar_type {
                ScalarType::U8 => "|u1",
                ScalarType::I16 => ">i2",
                ScalarType::F32 => "<f4",
                other => panic!("untested scalar type {other:?}"),
            };
            assert_eq!(dtype, expected);
            assert_eq!(
                seen["coordinate"],
                if image.coordinate == CoordinateSystem::Ras {
                    "ras"
                } else {
                    "lps"
                }
            );
            assert_eq!(seen["pixels_crc64"], format!("{:016x}", crc64(&image.data)));
            // pyigtl turns the centre back into the first voxel's position as Slicer does.
            let err = support::max_abs_diff(&matrix4(&seen["ijk_to_world"]), &world_from_ijk(sent));
            assert!(err < 1e-4, "ijk_to_world differs by {err} mm");
        }
        Content::Transform(m) => assert!(support::max_abs_diff(&matrix4(&seen["matrix"]), m) < 1e-5),
        Content::String(s) => assert_eq!(seen["text"], s.text.as_str()),
        other => panic!("pyigtl does not implement {other:?}"),
    }
}

/// What pyigtl echoes: pixels in native (little-endian) byte order, values unchanged.
fn as_pyigtl_echoes(sent: &Message) -> Message {
    let mut m = sent.clone();
    if let Content::Image(image) = &mut m.content
        && image.endian == Endian::Big
    {
        let n = image.scalar_type.bytes();
        for scalar in image.data.chunks_exact_mut(n) {
            scalar.reverse();
        }
        image.endian = Endian::Little;
    }
    m
}

fn quit() -> Message {
    Message::new(
        "Note",
        messages::stamp(0),
        Content::String(StringContent::new("quit")),
    )
}

fn connect_with_retry(port: u16) -> Connection {
    let deadline = Instant::now() + support::PEER_TIMEOUT;
    loop {
        match Connection::connect(
            &format!("127.0.0.1:{port}"),
            Duration::from_secs(1),
            ReadOptions::default(),
        ) {
            Ok(c) => return c,
            Err(e) if Instant::now() > deadline => panic!("cannot connect to pyigtl: {e}"),
            Err(_) => std::thread::sleep(Duration::from_millis(20)),
        }
    }
}

#[test]
fn pyigtl_server_round_trips_both_header_versions() {
    let port = free_port();
    let peer = Peer::pyigtl("echo-server", port, &[]);
    peer.wait_for("listening");
    let mut connection = connect_with_retry(port);
    let sent = pyigtl_types();
    for message in &sent {
        connection.send(message).unwrap();
        check_pyigtl_view(message, &peer.next());
        let echo = connection
            .receive_timeout(support::PEER_TIMEOUT)
            .unwrap_or_else(|e| panic!("{e}; pyigtl stderr:\n{}", peer.stderr()))
            .expect("pyigtl echoed");
        assert_same(&as_pyigtl_echoes(message), &echo);
        assert_eq!(
            (echo.header_version, echo.message_id),
            (message.header_version, message.message_id)
        );
        assert_eq!(echo.metadata.len(), message.metadata.len());
        for entry in &message.metadata {
            assert_eq!(echo.metadata_value(&entry.key), Some(entry.value.as_str()));
        }
    }
    assert_eq!(sent.len(), 12);
    connection.send(&quit()).unwrap();
    peer.wait_for("done");
}

#[test]
fn pyigtl_client_round_trips_against_our_server() {
    let server = IgtlServer::bind("127.0.0.1:0", ServerOptions::default()).unwrap();
    let peer = Peer::pyigtl("echo-client", server.local_addr().port(), &[]);
    let client = match server.recv_timeout(support::PEER_TIMEOUT) {
        Some(ServerEvent::ClientConnected { client, .. }) => client,
        other => panic!(
            "expected pyigtl to connect, got {other:?}; stderr: {}",
            peer.stderr()
        ),
    };
    peer.wait_for("started");
    for message in &pyigtl_types() {
        server.send_to(client, message).unwrap();
        check_pyigtl_view(message, &peer.next());
        match server.recv_timeout(support::PEER_TIMEOUT) {
            Some(ServerEvent::Message { message: echo, .. }) => {
                assert_same(&as_pyigtl_echoes(message), &echo);
                assert_eq!(echo.metadata, message.metadata);
            }
            other => panic!(
                "expected the echo of {}, got {other:?}",
                message.content.type_name()
            ),
        }
    }
    server.send_to(client, &quit()).unwrap();
    peer.wait_for("done");
}

fn echo_round_trip(client: &IgtlClient, text: &str) {
    let message = Message::new(
        "Note",
        messages::stamp(1),
        Content::String(StringContent::new(text)),
    );
    let deadline = Instant::now() + support::PEER_TIMEOUT;
    while client.send(&message).is_err() {
        assert!(Instant::now() < deadline, "never connected");
        std::thread::sleep(Duration::from_millis(20));
    }
    loop {
        match client.recv_timeout(support::PEER_TIMEOUT) {
            Some(ClientEvent::Message { message: echo, .. }) => {
                assert_eq!(echo.content, message.content);
                return;
            }
            Some(ClientEvent::Connected { .. }) => {}
            other => panic!("expected the echo, got {other:?}"),
        }
    }
}

#[test]
fn our_client_reconnects_when_the_pyigtl_server_comes_back() {
    let port = free_port();
    let first = Peer::pyigtl("echo-server", port, &[]);
    first.wait_for("listening");
    let client = IgtlClient::spawn(&format!("127.0.0.1:{port}"), ClientOptions::default());
    echo_round_trip(&client, "before restart");
    drop(first);
    match client.recv_timeout(support::PEER_TIMEOUT) {
        Some(ClientEvent::Disconnected(_)) => {}
        other => panic!("expected a disconnection, got {other:?}"),
    }
    let second = Peer::pyigtl("echo-server", port, &[]);
    second.wait_for("listening");
    match client.recv_timeout(support::PEER_TIMEOUT) {
        Some(ClientEvent::Connected { count: 2 }) => {}
        other => panic!("expected the second connection, got {other:?}"),
    }
    echo_round_trip(&client, "after restart");
    client.send(&quit()).unwrap();
    second.wait_for("done");
}

#[test]
fn our_server_accepts_a_new_client_after_one_leaves() {
    let server = IgtlServer::bind("127.0.0.1:0", ServerOptions::default()).unwrap();
    let port = server.local_addr().port();
    for round in 0..2 {
        let peer = Peer::pyigtl("echo-client", port, &[]);
        let client = match server.recv_timeout(support::PEER_TIMEOUT) {
            Some(ServerEvent::ClientConnected { client, .. }) => client,
            other => panic!("round {round}: expected a connection, got {other:?}"),
        };
        assert_eq!(client, round + 1);
        let note = Message::new(
            "Note",
            messages::stamp(2),
            Content::String(StringContent::new("ping")),
        );
        server.send_to(client, &note).unwrap();
        match server.recv_timeout(support::PEER_TIMEOUT) {
            Some(ServerEvent::Message { message, .. }) => assert_eq!(message.content, note.content),
            other => panic!("round {round}: expected the echo, got {other:?}"),
        }
        server.send_to(client, &quit()).unwrap();
        peer.wait_for("done");
        match server.recv_timeout(support::PEER_TIMEOUT) {
            Some(ServerEvent::ClientDisconnected { client: gone, .. }) => assert_eq!(gone, client),
            other => panic!("round {round}: expected the client to leave, got {other:?}"),
        }
        assert_eq!(server.client_count(), 0);
    }
}
