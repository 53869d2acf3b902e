//! OpenIGTLink bytes: `Header::decode` + `Message::decode` on one message, and `read_message` over the
//! whole input as a stream (with a 64 KiB body cap). Properties: nothing panics; a decoded message that
//! encodes again decodes to the same bytes; a header announcing 4 GiB is refused as too large.
#![no_main]

use std::io::Cursor;
use std::time::Duration;

use libfuzzer_sys::fuzz_target;
use marus_drivers::igtl::{
    Content, DataType, HEADER_BYTES, Header, IgtlError, IgtlTimestamp, ImageContent, Message, MetadataEntry,
    QueryKind, ReadOptions, ScalarType, StatusContent, StringContent, TrackingElement, TrackingKind,
    read_message,
};
use nalgebra::Matrix4;

mod common;

/// Small enough that no input makes the reader allocate much (it grows the body with the bytes read).
const MAX_BODY_BYTES: u64 = 64 << 10;
/// Messages read from one input at most (each consumes at least a header, so the input bounds it too).
const MAX_MESSAGES: usize = 64;

fn options(check_crc: bool) -> ReadOptions {
    ReadOptions {
        max_body_bytes: MAX_BODY_BYTES,
        check_crc,
        stall_timeout: Duration::from_millis(10),
    }
}

fn seeds() -> Vec<(String, Vec<u8>)> {
    let mut pose = Matrix4::identity();
    pose[(0, 3)] = 12.5;
    pose[(2, 3)] = -40.0;
    let t = IgtlTimestamp::from_parts(1_700_000_000, 500);
    let messages = [
        Message::new("Probe", t, Content::Transform(pose)),
        Message::new(
            "US",
            t,
            Content::Image(ImageContent::new(ScalarType::U8, [4, 3, 1], &pose, vec![7; 12])),
        ),
        Message::new(
            "Tracker",
            t,
            Content::TrackingData(vec![TrackingElement {
                name: "Stylus".into(),
                kind: TrackingKind::SixDof,
                matrix: pose,
            }]),
        ),
        Message::new(
            "Server",
            t,
            Content::Status(StatusContent {
                code: 1,
                subcode: 0,
                error_name: String::new(),
                message: "ok".into(),
            }),
        ),
        Message::new("Cmd", t, Content::String(StringContent::new("start"))),
        Message::new("Q", t, Content::Query(QueryKind::Start, DataType::Image)),
        Message::new(
            "Q",
            t,
            Content::StartTrackingData {
                resolution_ms: 50,
                coordinate_name: "RAS".into(),
            },
        ),
        Message::new("Q", t, Content::Rts(DataType::TrackingData, 0)),
        Message::new("Probe", t, Content::Transform(pose))
            .with_metadata(7, vec![MetadataEntry::new("Status", "OK")]),
    ];
    let mut seeds = Vec::new();
    let mut stream = Vec::new();
    for (k, message) in messages.iter().enumerate() {
        let Ok(bytes) = message.encode() else { continue };
        stream.extend_from_slice(&bytes);
        seeds.push((format!("message-{k}.igtl"), bytes));
    }
    seeds.push(("stream.igtl".into(), stream));
    seeds
}

/// `encode(decode(encode(m))) == encode(m)`: compared as bytes, as NaN matrices are never equal.
fn check_round_trip(message: &Message) {
    let Ok(bytes) = message.encode() else { return };
    let mut header = [0u8; HEADER_BYTES];
    header.copy_from_slice(&bytes[..HEADER_BYTES]);
    let header = Header::decode(&header).expect("an encoded header decodes");
    let again = Message::decode(&header, &bytes[HEADER_BYTES..], true).expect("an encoded message decodes");
    assert_eq!(again.encode().expect("a decoded encoding encodes"), bytes);
}

fuzz_target!(init: common::write_seeds_if_asked(seeds), |data: &[u8]| {
    if let Some(raw) = data.first_chunk::<HEADER_BYTES>() {
        if let Ok(header) = Header::decode(raw) {
            let body = &data[HEADER_BYTES..];
            // The body as given (its size rarely matches the header's) and cut to the announced size.
            let _ = Message::decode(&header, body, true);
            let announced = usize::try_from(header.body_size).unwrap_or(usize::MAX);
            if let Some(body) = body.get(..announced)
                && let Ok(message) = Message::decode(&header, body, false)
            {
                check_round_trip(&message);
            }
        }
        // The same header announcing 4 GiB: refused before any body is read or allocated.
        let mut huge = *raw;
        huge[42..50].copy_from_slice(&(4u64 << 30).to_be_bytes());
        let refused = read_message(&mut Cursor::new(huge.to_vec()), &options(false));
        assert!(
            matches!(
                refused,
                Err(IgtlError::BodyTooLarge { .. } | IgtlError::UnsupportedHeaderVersion { .. })
            ),
            "{refused:?}"
        );
    }
    for check_crc in [true, false] {
        let mut stream = Cursor::new(data);
        for _ in 0..MAX_MESSAGES {
            match read_message(&mut stream, &options(check_crc)) {
                Ok(Some(message)) => check_round_trip(&message),
                // The stream is still in step after these: read on.
                Err(e) if e.connection_survives() => {}
                Ok(None) | Err(_) => break,
            }
        }
    }
});
