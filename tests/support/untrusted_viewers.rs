//! Sixteen untrusted 3D Slicer viewers for a `marus live --serve` server, shared by the end-to-end test
//! and the serving benchmark: 4 read everything, 4 never read, 4 send garbage (a 4 GiB size claim, a
//! message with a corrupted CRC, noise) and reconnect after each, 4 ask for the volume, read part of the
//! answer, hang up and reconnect. Each runs until `stop` is set and returns the bytes it read.

use std::io::{Read, Write};
use std::net::{SocketAddr, TcpStream};
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::thread::JoinHandle;
use std::time::Duration;

use marus_drivers::igtl::{Content, DataType, IgtlTimestamp, Message, QueryKind};

/// What each viewer does, by index modulo 4.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Viewer {
    /// Reads everything sent to it.
    Reader,
    /// Connects and never reads.
    Stalled,
    /// Sends garbage, reconnecting after each kind.
    Garbage,
    /// Asks for the volume, reads 1000 bytes of it and hangs up, again and again.
    Quitter,
}

impl Viewer {
    /// The kind of viewer number `i`.
    pub fn of(i: usize) -> Self {
        [Viewer::Reader, Viewer::Stalled, Viewer::Garbage, Viewer::Quitter][i % 4]
    }
}

fn connect(address: SocketAddr) -> Option<TcpStream> {
    let stream = TcpStream::connect(address).ok()?;
    stream.set_read_timeout(Some(Duration::from_millis(100))).ok()?;
    Some(stream)
}

/// Starts the 16 viewers against `address`; each handle yields `(kind, bytes read)`.
pub fn start(address: SocketAddr, stop: &Arc<AtomicBool>) -> Vec<JoinHandle<(Viewer, u64)>> {
    let query = Message::new(
        "marus_volume",
        IgtlTimestamp::UNSET,
        Content::Query(QueryKind::Get, DataType::Image),
    )
    .encode()
    .expect("a GET_IMAGE query encodes");
    (0..16)
        .map(|i| {
            let stop = Arc::clone(stop);
            let query = query.clone();
            std::thread::spawn(move || {
                let kind = Viewer::of(i);
                let mut buffer = vec![0u8; 1 << 16];
                let mut read = 0u64;
                let mut stream = connect(address);
                while !stop.load(Ordering::SeqCst) {
                    let Some(s) = stream.as_mut() else {
                        std::thread::sleep(Duration::from_millis(50));
                        stream = connect(address);
                        continue;
                    };
                    match kind {
                        Viewer::Reader => {
                            if let Ok(n) = s.read(&mut buffer) {
                                read += n as u64;
                            }
                        }
                        Viewer::Stalled => std::thread::sleep(Duration::from_millis(50)),
                        Viewer::Garbage => {
                            let mut claim = query.clone();
                            claim[42..50].copy_from_slice(&(4u64 << 30).to_be_bytes());
                            let mut bad_crc = query.clone();
                            bad_crc[50] ^= 1;
                            let noise: Vec<u8> = (0..2048u32)
                                .map(|k| (k.wrapping_mul(2_654_435_761) >> 13) as u8)
                                .collect();
                            for bytes in [claim, bad_crc.repeat(10), noise] {
                                if let Some(s) = stream.as_mut() {
                                    let _ = s.write_all(&bytes);
                                    let _ = s.read(&mut buffer);
                                }
                                std::thread::sleep(Duration::from_millis(100));
                                stream = connect(address);
                            }
                        }
                        Viewer::Quitter => {
                            let _ = s.write_all(&query);
                            if let Ok(n) = s.read(&mut buffer[..1000]) {
                                read += n as u64;
                            }
                            std::thread::sleep(Duration::from_millis(30));
                            stream = connect(address);
                        }
                    }
                }
                (kind, read)
            })
        })
        .collect()
}
