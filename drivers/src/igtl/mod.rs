//! OpenIGTLink: the codec, a self-reconnecting client, a multi-client server, the ultrasound inputs
//! (SUPRA, PLUS Server) behind [`UltrasoundSource`](crate::device::UltrasoundSource), and the 3D Slicer
//! output.
//!
//! ```text
//!  SUPRA / PLUS Server --IMAGE, TRANSFORM, TDATA--> IgtlClient --> IgtlUltrasoundSource --> Stamped<UltrasoundFrame>
//!                                                   (reconnects)   (pairing by timestamp, clock conversion)
//!  compounder --Volume, slice--> SlicerServer (IgtlServer) --IMAGE (RAS)--> 3D Slicer OpenIGTLinkIF
//! ```
//!
//! Layers: [`header`] (58-byte header, 32.32 timestamps, header-version-2 extended header and metadata),
//! [`crc`] (CRC-64 ECMA-182), [`message`] (IMAGE, TRANSFORM, POSITION, STATUS, STRING, TDATA and the
//! GET_/STT_/STP_/RTS_ queries), [`connection`] (whole messages on a stream, with a body-size cap),
//! [`client`] / [`server`] (threads, reconnection, bounded queues), [`pairing`], [`ultrasound`], [`slicer`].
//!
//! # Why not the `openigtlink-rust` crate
//! `openigtlink-rust` 0.4.1 (crates.io) was evaluated first, by reading its source and running it on
//! messages packed by pyigtl:
//! - its IMAGE header is 60 bytes: the subvolume offset and size (12 bytes of the 72-byte image header)
//!   are neither written nor read, so every IMAGE from pyigtl, the reference library, PLUS or SUPRA is
//!   rejected ("Invalid message size: expected 12, got 24" on a 4x3 pyigtl image) and its own IMAGEs are
//!   unreadable by them;
//! - every stream reader (`SyncIgtlClient::receive`, the async clients, the server) allocates
//!   `vec![0u8; header.body_size]` before reading, with no cap: one header can exhaust memory;
//! - a header-version-2 body whose metadata sizes exceed the body (CRC correct) panics with "attempt to
//!   subtract with overflow" (`message.rs:496`); release builds wrap and slice out of bounds;
//! - it guesses the extended header from the body's first bytes instead of the header version, and writes
//!   header version 3, which the protocol does not define;
//! - it pulls in tokio (full), rustls and aws-lc-sys (a C build) even for the synchronous API.
//!
//! So the codec is written here, checked against pyigtl and the reference library (tests `igtl_*.rs`).
//!
//! # Conventions at this boundary
//! - IMAGE matrices: the wire's axis vectors carry the spacing and its position is the image *centre*;
//!   [`ImageMatrix::world_from_ijk`] gives the matrix of voxel indices, index `(0,0,0)` at the centre of
//!   the first voxel (PLUS `ImageToReference`, VTK, Slicer), so `centre = world_from_ijk * ((size-1)/2)`.
//! - TRANSFORM / TDATA matrices are PLUS `AToB` = marus `b_from_a` (`ProbeToTracker` = `tracker_from_probe`).
//! - Timestamps are converted to the system clock once, in [`ultrasound`] ([`DeviceClock`]); the codec keeps
//!   the sender's [`IgtlTimestamp`].
//! - Receive: CRC checked; a body over [`ReadOptions::max_body_bytes`] is refused before any allocation and
//!   closes the connection; a bad CRC or malformed content skips that message only.
//! - I/O is blocking `std::net` with a thread per connection (see [`connection`] for why).
//!
//! Peers: the tests need pyigtl (PyPI) and the reference library (Debian `libopenigtlink-dev` 1.11, which
//! implements header version 1 only; header version 2 is tested with pyigtl). A pyigtl playback of the
//! repository's `SpinePhantomFreehand` sequence (`data/plus/`) names its IMAGEs as PLUS Server does; it feeds
//! `drivers/tests/igtl_plus.rs` and `marus live`'s test (`tests/cli_live.rs`: the live volume equals
//! offline compounding of the frames as received, byte for byte).

pub mod client;
pub mod connection;
pub mod crc;
pub mod error;
pub mod header;
pub mod message;
pub mod pairing;
mod queue;
pub mod server;
pub mod settings;
pub mod slicer;
pub mod ultrasound;

pub use client::{ClientEvent, ClientOptions, IgtlClient};
pub use connection::{Connection, DEFAULT_MAX_BODY_BYTES, ReadOptions, read_message};
pub use crc::crc64;
pub use error::IgtlError;
pub use header::{HEADER_BYTES, Header, HeaderVersion, IgtlTimestamp, MetadataEntry};
pub use message::{
    Content, CoordinateSystem, DataType, Endian, ImageContent, ImageMatrix, Message, PositionContent,
    QueryKind, ScalarType, StatusContent, StringContent, TrackingElement, TrackingKind,
};
pub use pairing::{PoseLookup, PoseMatch, PoseTrack};
pub use server::{ClientId, EncodedMessage, IgtlServer, ServerEvent, ServerOptions};
pub use settings::{IgtlSourceSettings, IgtlStream};
pub use slicer::{SLICER_MAX_CLIENT_BODY_BYTES, SlicerFrame, SlicerOptions, SlicerServer};
pub use ultrasound::{
    DeviceClock, IgtlUltrasoundSource, PoseSource, ProbeCalibration, TimestampMapper, UltrasoundStreamConfig,
    UltrasoundStreamStats, device_names, gray_image_from,
};
