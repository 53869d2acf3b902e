//! Reading and writing whole messages on a byte stream, with a cap on what a header may ask for.
//!
//! Receive rules (the connection survives or closes cleanly, nothing is allocated on a header's word):
//! - the header's version must be 1 or 2 and its body size at most [`ReadOptions::max_body_bytes`], else
//!   [`IgtlError::UnsupportedHeaderVersion`] / [`IgtlError::BodyTooLarge`] and the caller closes the
//!   connection (the framing can no longer be trusted);
//! - the body is read as it arrives (the buffer grows with the bytes received, from at most 1 MiB), then
//!   its CRC is checked and its content parsed: a bad CRC, a bad name or a malformed content is
//!   [`IgtlError::CrcMismatch`] / [`IgtlError::InvalidName`] / [`IgtlError::Malformed`] with the body
//!   consumed, so the next message can be read ([`IgtlError::connection_survives`]).
//!
//! Blocking `std::net` I/O with one reader thread per connection was chosen over an async runtime: marus
//! has a handful of connections (scanner, tracker, Slicer), the device traits are synchronous `poll`s,
//! and a thread per socket keeps the code and the failure modes simple.

use std::io::{ErrorKind, Read, Write};
use std::net::{Shutdown, SocketAddr, TcpStream, ToSocketAddrs};
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

use crate::igtl::error::IgtlError;
use crate::igtl::header::{HEADER_BYTES, Header};
use crate::igtl::message::Message;

/// Default cap on a message body: 256 MiB (a 512^3 volume of u16 is 256 MiB; a B-mode frame is < 2 MiB).
pub const DEFAULT_MAX_BODY_BYTES: u64 = 256 << 20;

/// The most a body buffer is allocated ahead of the bytes actually received.
const BODY_PREALLOCATION_BYTES: u64 = 1 << 20;

/// How messages are received.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct ReadOptions {
    /// Bodies announced larger than this are refused without allocating.
    pub max_body_bytes: u64,
    /// Check the CRC-64 of every body (on by default; only benchmarks turn it off).
    pub check_crc: bool,
    /// Once a message has started, how long the rest may take to trickle in before the connection is
    /// declared dead.
    pub stall_timeout: Duration,
}

impl Default for ReadOptions {
    fn default() -> Self {
        Self {
            max_body_bytes: DEFAULT_MAX_BODY_BYTES,
            check_crc: true,
            stall_timeout: Duration::from_secs(10),
        }
    }
}

/// Fills `buf` from `reader`. Returns `Ok(false)` on a timeout before the first byte when `may_idle` (so
/// the caller can check for shutdown without losing data), `Err(Closed)` on EOF before the first byte.
fn read_full<R: Read>(
    reader: &mut R,
    buf: &mut [u8],
    may_idle: bool,
    what: &dyn Fn() -> String,
    options: &ReadOptions,
) -> Result<bool, IgtlError> {
    let mut filled = 0;
    let mut last_progress = Instant::now();
    while filled < buf.len() {
        match reader.read(&mut buf[filled..]) {
            Ok(0) if filled == 0 && may_idle => return Err(IgtlError::Closed),
            Ok(0) => {
                return Err(IgtlError::Truncated {
                    what: what(),
                    expected: buf.len() as u64,
                    received: filled as u64,
                });
            }
            Ok(n) => {
                filled += n;
                last_progress = Instant::now();
            }
            Err(e) if e.kind() == ErrorKind::Interrupted => {}
            Err(e) if matches!(e.kind(), ErrorKind::WouldBlock | ErrorKind::TimedOut) => {
                if filled == 0 && may_idle {
                    return Ok(false);
                }
                if last_progress.elapsed() > options.stall_timeout {
                    return Err(IgtlError::Truncated {
                        what: format!("{} (stalled for {:?})", what(), options.stall_timeout),
                        expected: buf.len() as u64,
                        received: filled as u64,
                    });
                }
            }
            Err(e) => return Err(IgtlError::Io(e)),
        }
    }
    Ok(true)
}

/// Reads the body of `body_size` bytes as it arrives, never allocating far ahead of it.
fn read_body<R: Read>(
    reader: &mut R,
    body_size: u64,
    type_name: &str,
    options: &ReadOptions,
) -> Result<Vec<u8>, IgtlError> {
    let total = usize::try_from(body_size).map_err(|_| IgtlError::BodyTooLarge {
        type_name: type_name.to_owned(),
        device_name: String::new(),
        body_size,
        cap: options.max_body_bytes,
    })?;
    let mut body = Vec::with_capacity(body_size.min(BODY_PREALLOCATION_BYTES) as usize);
    let what = || format!("body of {type_name}");
    while body.len() < total {
        let chunk = (total - body.len()).min(BODY_PREALLOCATION_BYTES as usize);
        let start = body.len();
        body.resize(start + chunk, 0);
        if let Err(e) = read_full(reader, &mut body[start..], false, &what, options) {
            return Err(match e {
                IgtlError::Truncated { what, received, .. } => IgtlError::Truncated {
                    what,
                    expected: body_size,
                    received: (start as u64) + received,
                },
                other => other,
            });
        }
    }
    Ok(body)
}

/// Reads one message. `Ok(None)` = a read timeout before any byte of a message (nothing lost).
pub fn read_message<R: Read>(reader: &mut R, options: &ReadOptions) -> Result<Option<Message>, IgtlError> {
    let mut raw = [0u8; HEADER_BYTES];
    if !read_full(reader, &mut raw, true, &|| "header".to_owned(), options)? {
        return Ok(None);
    }
    let lossy = |range: std::ops::Range<usize>| {
        let b = &raw[range];
        let end = b.iter().position(|&c| c == 0).unwrap_or(b.len());
        String::from_utf8_lossy(&b[..end]).into_owned()
    };
    let version = u16::from_be_bytes([raw[0], raw[1]]);
    let mut size_bytes = [0u8; 8];
    size_bytes.copy_from_slice(&raw[42..50]);
    let body_size = u64::from_be_bytes(size_bytes);
    if version != 1 && version != 2 {
        return Err(IgtlError::UnsupportedHeaderVersion {
            version,
            type_name: lossy(2..14),
            device_name: lossy(14..34),
        });
    }
    if body_size > options.max_body_bytes {
        return Err(IgtlError::BodyTooLarge {
            type_name: lossy(2..14),
            device_name: lossy(14..34),
            body_size,
            cap: options.max_body_bytes,
        });
    }
    let body = read_body(reader, body_size, &lossy(2..14), options)?;
    // The body is consumed: from here on every error leaves the stream in step.
    let header = Header::decode(&raw)?;
    Message::decode(&header, &body, options.check_crc).map(Some)
}

/// One TCP connection speaking OpenIGTLink.
#[derive(Debug)]
pub struct Connection {
    stream: TcpStream,
    peer: SocketAddr,
    options: ReadOptions,
    write_buffer: Vec<u8>,
}

impl Connection {
    /// Connects to `addr` within `timeout`.
    pub fn connect(addr: &str, timeout: Duration, options: ReadOptions) -> Result<Self, IgtlError> {
        let mut last = None;
        for a in addr.to_socket_addrs()? {
            match TcpStream::connect_timeout(&a, timeout) {
                Ok(stream) => return Self::from_stream(stream, options),
                Err(e) => last = Some(e),
            }
        }
        Err(IgtlError::Io(last.unwrap_or_else(|| {
            std::io::Error::new(
                ErrorKind::AddrNotAvailable,
                format!("{addr} resolves to no address"),
            )
        })))
    }

    /// Wraps an accepted or connected stream.
    pub fn from_stream(stream: TcpStream, options: ReadOptions) -> Result<Self, IgtlError> {
        stream.set_nodelay(true)?;
        let peer = stream.peer_addr()?;
        Ok(Self {
            stream,
            peer,
            options,
            write_buffer: Vec::new(),
        })
    }

    /// The peer's address.
    pub fn peer(&self) -> SocketAddr {
        self.peer
    }

    /// Encodes and sends `message`.
    pub fn send(&mut self, message: &Message) -> Result<(), IgtlError> {
        message.encode_into(&mut self.write_buffer)?;
        self.stream.write_all(&self.write_buffer)?;
        Ok(())
    }

    /// Sends bytes as they are (pre-encoded messages).
    pub fn send_raw(&mut self, bytes: &[u8]) -> Result<(), IgtlError> {
        self.stream.write_all(bytes)?;
        Ok(())
    }

    /// Waits up to `timeout` for the next message; `Ok(None)` when none started in that time.
    pub fn receive_timeout(&mut self, timeout: Duration) -> Result<Option<Message>, IgtlError> {
        self.stream
            .set_read_timeout(Some(timeout.max(Duration::from_millis(1))))?;
        read_message(&mut self.stream, &self.options)
    }

    /// A second handle on the socket (for a writer thread).
    pub fn try_clone_stream(&self) -> Result<TcpStream, IgtlError> {
        Ok(self.stream.try_clone()?)
    }

    /// Closes both directions.
    pub fn shutdown(&self) {
        // Already closed by the peer is fine.
        let _ = self.stream.shutdown(Shutdown::Both);
    }
}

/// How often a blocked read wakes up to look at a stop flag.
const POLL_INTERVAL: Duration = Duration::from_millis(100);

/// What a reader loop delivers.
pub(crate) enum Received {
    /// A message and when its last byte arrived.
    Message { message: Message, arrival: Instant },
    /// A message that was rejected and skipped (the connection is still up).
    Rejected(IgtlError),
}

/// Reads messages until the connection fails, `stop` is set or `deliver` refuses to go on; returns why it
/// ended.
pub(crate) fn read_until_failure(
    connection: &mut Connection,
    stop: &AtomicBool,
    mut deliver: impl FnMut(Received) -> Result<(), IgtlError>,
) -> IgtlError {
    loop {
        if stop.load(Ordering::SeqCst) {
            return IgtlError::Closed;
        }
        let delivered = match connection.receive_timeout(POLL_INTERVAL) {
            Ok(None) => Ok(()),
            Ok(Some(message)) => deliver(Received::Message {
                message,
                arrival: Instant::now(),
            }),
            Err(e) if e.connection_survives() => deliver(Received::Rejected(e)),
            Err(_) if stop.load(Ordering::SeqCst) => return IgtlError::Closed,
            Err(e) => return e,
        };
        if let Err(e) = delivered {
            return e;
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::igtl::header::IgtlTimestamp;
    use crate::igtl::message::{Content, StringContent};

    fn string_message(text: &str) -> Vec<u8> {
        Message::new(
            "d",
            IgtlTimestamp::UNSET,
            Content::String(StringContent::new(text)),
        )
        .encode()
        .unwrap()
    }

    #[test]
    fn a_bad_crc_skips_one_message_and_the_next_one_is_read() {
        let mut stream = string_message("first");
        let last = stream.len() - 1;
        stream[last] ^= 0x20;
        stream.extend(string_message("second"));
        let mut reader = std::io::Cursor::new(stream);
        let options = ReadOptions::default();
        let err = read_message(&mut reader, &options).unwrap_err();
        assert!(matches!(err, IgtlError::CrcMismatch { .. }), "{err}");
        assert!(err.connection_survives());
        let next = read_message(&mut reader, &options).unwrap().unwrap();
        assert_eq!(next.content, Content::String(StringContent::new("second")));
        assert!(matches!(
            read_message(&mut reader, &options),
            Err(IgtlError::Closed)
        ));
    }

    #[test]
    fn an_oversized_body_is_refused_before_allocating() {
        let mut stream = string_message("x");
        stream[42..50].copy_from_slice(&(u64::MAX / 2).to_be_bytes());
        let options = ReadOptions {
            max_body_bytes: 1 << 20,
            ..ReadOptions::default()
        };
        let err = read_message(&mut std::io::Cursor::new(stream), &options).unwrap_err();
        assert!(
            matches!(err, IgtlError::BodyTooLarge { cap: 1_048_576, .. }),
            "{err}"
        );
        assert!(!err.connection_survives());
        assert!(err.to_string().contains("STRING"), "{err}");
    }

    #[test]
    fn a_body_cut_short_reports_how_much_arrived() {
        let stream = string_message("truncated text");
        let cut = stream[..stream.len() - 3].to_vec();
        let err = read_message(&mut std::io::Cursor::new(cut), &ReadOptions::default()).unwrap_err();
        match err {
            IgtlError::Truncated {
                expected, received, ..
            } => assert_eq!(expected - received, 3),
            other => panic!("{other}"),
        }
    }
}
