//! Ultrasound over OpenIGTLink: SUPRA (which drives the Cephasonics Cicada) and PLUS Server, behind
//! [`UltrasoundSource`].
//!
//! ```text
//!  SUPRA       IMAGE "IGTL" (u8/i16/f32, little-endian, spacing = resolution mm/px, matrix = display flip
//!              diag(-1,-1,1) about the image centre, no pose)
//!                -> probe_from_image = the calibration; reference_from_image = None (pose from the robot)
//!  PLUS Server IMAGE "Image_Reference": matrix = ImageToReference (pixel (i, j) -> Reference mm)
//!                -> reference_from_image = world_from_ijk of the IMAGE (index (0,0) = first pixel centre)
//!              or IMAGE + TRANSFORM "ProbeToTracker" (+ "ReferenceToTracker"), paired by timestamp
//!                -> reference_from_image = reference_from_tracker * tracker_from_probe * probe_from_image
//! ```
//!
//! PLUS names `AToB` are marus `b_from_a`: the TRANSFORM `ProbeToTracker` is `tracker_from_probe`.
//!
//! Device names are those the senders really use ([`device_names`]). An IMAGE from another device than
//! the configured one is not used, but it is never dropped silently: each such device name is counted
//! and named in [`UltrasoundSource::warnings`] ("412 IMAGE messages from `Image_Image`, expected
//! `Image`"), which the sweep report and the CLI show.
//!
//! Pixels: the IMAGE's pixel buffer is taken as PLUS's MF orientation (x lateral, y depth downwards, row 0
//! at the transducer), which is how both senders lay it out; SUPRA's display flip is not applied to the
//! pixels. Single-component u8 is used as it is; wider scalars are rounded and clamped to 0..255 (B-mode
//! senders already scale to that range); 3/4-component u8 (RGB/RGBA video) becomes Rec. 601 luminance.
//!
//! Time (converted once, here): see [`DeviceClock`]. Pairing uses the sender's own timestamps, before any
//! conversion, so network jitter does not enter it.

use std::sync::Arc;
use std::time::{Instant, SystemTime, UNIX_EPOCH};

use marus_engine::GrayImage;
use nalgebra::Matrix4;

use crate::device::{Clock, DeviceError, Stamped, UltrasoundFrame, UltrasoundSource};
use crate::igtl::client::{ClientEvent, ClientOptions, IgtlClient};
use crate::igtl::header::IgtlTimestamp;
use crate::igtl::message::{Content, Endian, ImageContent, Message, ScalarType};
use crate::igtl::pairing::{PoseLookup, PoseTrack};

/// The device names SUPRA and PLUS Server send, defined once for the drivers, the CLI and the docs.
pub mod device_names {
    /// SUPRA's OpenIGTLink output node: the default of its `streamName` setting
    /// (`OpenIGTLinkOutputDevice`), used for IMAGEs (and TDATA).
    pub const SUPRA_IMAGE: &str = "IGTL";
    /// PLUS Server's IMAGE for `<Image Name="Image" EmbeddedTransformToFrame="Reference"/>`, the usual
    /// server config: the matrix is `ImageToReference`.
    pub const PLUS_IMAGE_REFERENCE: &str = "Image_Reference";
    /// PLUS Server's IMAGE for `<Image Name="Image" EmbeddedTransformToFrame="Image"/>`: an identity
    /// matrix, the poses come as TRANSFORMs.
    pub const PLUS_IMAGE_IMAGE: &str = "Image_Image";
    /// PLUS's usual probe TRANSFORM (`<Transform Name="ProbeToTracker"/>`).
    pub const PLUS_PROBE_TO_TRACKER: &str = "ProbeToTracker";
    /// PLUS's usual reference TRANSFORM.
    pub const PLUS_REFERENCE_TO_TRACKER: &str = "ReferenceToTracker";

    /// The IMAGE device name PLUS Server sends for an `<Image Name=.. EmbeddedTransformToFrame=..>`
    /// element: `<Name>_<EmbeddedTransformToFrame>` (`vtkPlusIgtlMessageFactory::PackImageMessage`).
    pub fn plus_image(name: &str, embedded_transform_to_frame: &str) -> String {
        format!("{name}_{embedded_transform_to_frame}")
    }
}

/// How many distinct unexpected IMAGE device names are told apart; the rest are counted together.
const MAX_UNEXPECTED_NAMES: usize = 16;

/// How the sender's timestamps relate to the system clock (`SYSTEM.toml`: `auto`, `unix`, `relative`,
/// `arrival`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum DeviceClock {
    /// Decided on the first timestamped message: 0 (unset) -> `Arrival`; within
    /// [`UNIX_AGREEMENT_S`] of this host's Unix time -> `Unix`; otherwise `Relative`.
    #[default]
    Auto,
    /// The sender stamps with Unix time on a clock synchronised with this host's (PLUS Server and SUPRA
    /// both do): `time_s = device_time + (clock.now_s() - unix_now)`, the offset between the host's Unix
    /// time and the system clock read once, at the first message (re-reading it per message would add the
    /// scheduling jitter between the two reads to every frame).
    Unix,
    /// Only the sender's rate is trusted: the offset to the system clock is measured once, at the first
    /// message (`clock time of arrival - device time`), and kept.
    Relative,
    /// The sender's timestamps are ignored; the arrival time is used.
    Arrival,
}

/// How far a sender's Unix time may be from ours to be taken as synchronised, s.
pub const UNIX_AGREEMENT_S: f64 = 30.0;

/// Converts sender timestamps to the system clock (see [`DeviceClock`]).
#[derive(Debug, Clone)]
pub struct TimestampMapper {
    mode: DeviceClock,
    relative_offset_s: Option<f64>,
    unix_offset_s: Option<f64>,
}

impl TimestampMapper {
    /// A mapper in `mode`.
    pub fn new(mode: DeviceClock) -> Self {
        Self {
            mode,
            relative_offset_s: None,
            unix_offset_s: None,
        }
    }

    /// The mode in use (`Auto` until the first message decided it).
    pub fn mode(&self) -> DeviceClock {
        self.mode
    }

    /// The system-clock time of a message stamped `device` that arrived at `arrival_clock_s`, with the
    /// host's Unix time `unix_now_s` and system clock `clock_now_s` read together now.
    pub fn to_clock_s(
        &mut self,
        device: IgtlTimestamp,
        arrival_clock_s: f64,
        unix_now_s: f64,
        clock_now_s: f64,
    ) -> f64 {
        let device_s = device.as_secs_f64();
        if self.mode == DeviceClock::Auto {
            self.mode = if device.is_unset() {
                DeviceClock::Arrival
            } else if (unix_now_s - device_s).abs() <= UNIX_AGREEMENT_S {
                DeviceClock::Unix
            } else {
                DeviceClock::Relative
            };
        }
        match self.mode {
            DeviceClock::Arrival | DeviceClock::Auto => arrival_clock_s,
            _ if device.is_unset() => arrival_clock_s,
            DeviceClock::Unix => device_s + *self.unix_offset_s.get_or_insert(clock_now_s - unix_now_s),
            DeviceClock::Relative => {
                device_s + *self.relative_offset_s.get_or_insert(arrival_clock_s - device_s)
            }
        }
    }
}

/// Where the probe pose of each image comes from.
#[derive(Debug, Clone, PartialEq)]
pub enum PoseSource {
    /// Not from the stream (SUPRA): `reference_from_image` is `None`, the controller uses the robot pose.
    Robot,
    /// The IMAGE matrix is `ImageToReference` (PLUS Server's `Image_Reference`).
    EmbeddedInImage,
    /// TRANSFORM (or TDATA tool) streams, paired with the images by timestamp.
    Transforms {
        /// Device (or TDATA tool) name of `ProbeToTracker`.
        probe_to_tracker: String,
        /// Device name of `ReferenceToTracker`; `None` = the volume is compounded in the tracker frame.
        reference_to_tracker: Option<String>,
        /// Largest time difference between an image and a transform sample used for it, s.
        tolerance_s: f64,
    },
}

/// The probe calibration of the frames.
#[derive(Debug, Clone, PartialEq)]
pub enum ProbeCalibration {
    /// PLUS's `ImageToProbe` (mm per pixel inside), e.g. from a PLUS config.
    Matrix(Matrix4<f64>),
    /// Uncalibrated: the IMAGE's spacing, the probe origin at the middle of the top row (the transducer
    /// face), x lateral, y depth, z = x cross y.
    FromImageSpacing,
}

/// Everything the source needs to know about a stream.
#[derive(Debug, Clone)]
pub struct UltrasoundStreamConfig {
    /// `host:port` of the sender's server.
    pub address: String,
    /// Device name of the IMAGE stream; `None` takes every IMAGE.
    pub image_device: Option<String>,
    /// Where poses come from.
    pub pose: PoseSource,
    /// The calibration put into each frame's `probe_from_image`.
    pub calibration: ProbeCalibration,
    /// How to convert the sender's timestamps.
    pub clock: DeviceClock,
    /// Connection, buffering and receive limits.
    pub client: ClientOptions,
}

impl UltrasoundStreamConfig {
    /// SUPRA's OpenIGTLink output node: server port 18944, stream name "IGTL", no tracking.
    pub fn supra(address: &str) -> Self {
        Self {
            address: address.to_owned(),
            image_device: Some(device_names::SUPRA_IMAGE.to_owned()),
            pose: PoseSource::Robot,
            calibration: ProbeCalibration::FromImageSpacing,
            clock: DeviceClock::Auto,
            client: ClientOptions::default(),
        }
    }

    /// PLUS Server sending `Image_Reference` (`ImageToReference` embedded in the IMAGE).
    pub fn plus_image_reference(address: &str) -> Self {
        Self {
            image_device: Some(device_names::PLUS_IMAGE_REFERENCE.to_owned()),
            pose: PoseSource::EmbeddedInImage,
            ..Self::supra(address)
        }
    }

    /// PLUS Server sending the image and `ProbeToTracker` / `ReferenceToTracker` TRANSFORMs.
    pub fn plus_transforms(address: &str, image_device: &str, image_to_probe: Matrix4<f64>) -> Self {
        Self {
            image_device: Some(image_device.to_owned()),
            pose: PoseSource::Transforms {
                probe_to_tracker: device_names::PLUS_PROBE_TO_TRACKER.to_owned(),
                reference_to_tracker: Some(device_names::PLUS_REFERENCE_TO_TRACKER.to_owned()),
                tolerance_s: 0.05,
            },
            calibration: ProbeCalibration::Matrix(image_to_probe),
            ..Self::supra(address)
        }
    }
}

/// Counters of what the source received and what it could not use.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct UltrasoundStreamStats {
    /// Frames delivered by `poll`.
    pub frames_delivered: u64,
    /// IMAGE messages of the configured device that could not become a frame (3D, subvolume, type...).
    pub frames_unusable: u64,
    /// Images without a pose within the tolerance (transform mode).
    pub frames_unpaired: u64,
    /// Messages rejected by the codec (CRC, malformed) on a surviving connection.
    pub messages_rejected: u64,
    /// Messages dropped because the receive queue was full (the consumer was too slow).
    pub messages_dropped: u64,
    /// IMAGE messages from another device than the configured one (not used; see
    /// [`IgtlUltrasoundSource::unexpected_image_devices`] for the names).
    pub images_from_other_devices: u64,
    /// Connections made (reconnections included).
    pub connections: u64,
    /// Well-formed messages received, of any type and device.
    pub messages_received: u64,
    /// Connections closed because the peer sent what is not OpenIGTLink (a header of another version, a
    /// body over the size limit, a message cut short), not because it hung up cleanly.
    pub connections_cut: u64,
}

/// Faults of a peer that has not sent one well-formed message after which it is taken to be no
/// OpenIGTLink sender at all (see [`IgtlUltrasoundSource::unusable_peer`]).
pub const UNUSABLE_PEER_FAULTS: u64 = 5;

struct PendingImage {
    stream_time_s: f64,
    time_s: f64,
    image: GrayImage,
    spacing_mm: [f64; 3],
}

/// An [`UltrasoundSource`] reading an OpenIGTLink stream (see the module docs).
pub struct IgtlUltrasoundSource {
    name: String,
    config: UltrasoundStreamConfig,
    client: IgtlClient,
    clock: Arc<dyn Clock>,
    mapper: TimestampMapper,
    probe_track: PoseTrack,
    reference_track: PoseTrack,
    pending: std::collections::VecDeque<PendingImage>,
    newest_stream_time_s: f64,
    stats: UltrasoundStreamStats,
    last_problem: Option<String>,
    /// IMAGE messages per unexpected device name (at most [`MAX_UNEXPECTED_NAMES`] names).
    unexpected_images: std::collections::BTreeMap<String, u64>,
    /// Unexpected IMAGEs whose name did not fit in the map.
    unexpected_other_names: u64,
}

impl IgtlUltrasoundSource {
    /// Starts receiving (the connection is made, and remade, in the background).
    pub fn connect(config: UltrasoundStreamConfig, clock: Arc<dyn Clock>) -> Self {
        let client = IgtlClient::spawn(&config.address, config.client.clone());
        Self {
            name: format!("OpenIGTLink ultrasound {}", config.address),
            mapper: TimestampMapper::new(config.clock),
            config,
            client,
            clock,
            probe_track: PoseTrack::new(),
            reference_track: PoseTrack::new(),
            pending: std::collections::VecDeque::new(),
            newest_stream_time_s: f64::NEG_INFINITY,
            stats: UltrasoundStreamStats::default(),
            last_problem: None,
            unexpected_images: std::collections::BTreeMap::new(),
            unexpected_other_names: 0,
        }
    }

    /// The IMAGE device names received that are not the configured one, with their message counts,
    /// most frequent first (a sender configured differently than marus: nothing of them is used).
    pub fn unexpected_image_devices(&self) -> Vec<(String, u64)> {
        let mut names: Vec<(String, u64)> = self
            .unexpected_images
            .iter()
            .map(|(name, count)| (name.clone(), *count))
            .collect();
        names.sort_by(|a, b| b.1.cmp(&a.1).then_with(|| a.0.cmp(&b.0)));
        if self.unexpected_other_names > 0 {
            names.push(("(other names)".to_owned(), self.unexpected_other_names));
        }
        names
    }

    fn note_unexpected_image(&mut self, device: &str) {
        self.stats.images_from_other_devices += 1;
        if let Some(count) = self.unexpected_images.get_mut(device) {
            *count += 1;
        } else if self.unexpected_images.len() < MAX_UNEXPECTED_NAMES {
            self.unexpected_images.insert(device.to_owned(), 1);
            let expected = self.config.image_device.as_deref().unwrap_or_default();
            self.last_problem = Some(format!(
                "IMAGE messages from `{device}` are not used: expected `{expected}`"
            ));
        } else {
            self.unexpected_other_names += 1;
        }
    }

    /// What was received and refused so far.
    pub fn stats(&self) -> UltrasoundStreamStats {
        UltrasoundStreamStats {
            messages_dropped: self.client.dropped_messages(),
            ..self.stats
        }
    }

    /// Why the peer is no OpenIGTLink sender marus can use, once it has answered
    /// [`UNUSABLE_PEER_FAULTS`] times with rejected messages or cut connections and never with a
    /// well-formed message (random bytes, a 4 GiB size claim, wrong CRCs, cut headers). `None` while it
    /// may still be one.
    pub fn unusable_peer(&self) -> Option<String> {
        let s = self.stats;
        let faults = s.messages_rejected + s.connections_cut;
        (s.messages_received == 0 && faults >= UNUSABLE_PEER_FAULTS).then(|| {
            format!(
                "{} sent no well-formed OpenIGTLink message: {} rejected, {} connection(s) of {} closed for \
                 what it sent; last: {}",
                self.config.address,
                s.messages_rejected,
                s.connections_cut,
                s.connections,
                self.last_problem.as_deref().unwrap_or("-")
            )
        })
    }

    /// The latest problem (rejected message, unusable image, disconnection), for reports.
    pub fn last_problem(&self) -> Option<&str> {
        self.last_problem.as_deref()
    }

    /// Whether the connection is up.
    pub fn is_connected(&self) -> bool {
        self.client.is_connected()
    }

    /// Sends a message to the sender (e.g. a query).
    pub fn send(&self, message: &Message) -> Result<(), DeviceError> {
        self.client.send(message).map_err(|e| DeviceError::Protocol {
            device: self.name.clone(),
            message: e.to_string(),
        })
    }

    fn clock_time_s(&mut self, stamp: IgtlTimestamp, arrival: Instant) -> f64 {
        let clock_now_s = self.clock.now_s();
        let unix_now_s = SystemTime::now()
            .duration_since(UNIX_EPOCH)
            .map_or(0.0, |d| d.as_secs_f64());
        let arrival_clock_s = clock_now_s - arrival.elapsed().as_secs_f64();
        self.mapper
            .to_clock_s(stamp, arrival_clock_s, unix_now_s, clock_now_s)
    }

    /// The sender-clock time used for pairing (the arrival time when the sender does not stamp).
    fn stream_time_s(stamp: IgtlTimestamp, time_s: f64) -> f64 {
        if stamp.is_unset() {
            time_s
        } else {
            stamp.as_secs_f64()
        }
    }

    fn handle_message(
        &mut self,
        message: Message,
        arrival: Instant,
        out: &mut Vec<Stamped<UltrasoundFrame>>,
    ) {
        let time_s = self.clock_time_s(message.timestamp, arrival);
        let stream_time_s = Self::stream_time_s(message.timestamp, time_s);
        self.newest_stream_time_s = self.newest_stream_time_s.max(stream_time_s);
        match message.content {
            Content::Image(image) => {
                if self
                    .config
                    .image_device
                    .as_ref()
                    .is_some_and(|d| *d != message.device_name)
                {
                    self.note_unexpected_image(&message.device_name);
                    return;
                }
                let gray = match gray_image_from(&image) {
                    Ok(g) => g,
                    Err(reason) => {
                        self.stats.frames_unusable += 1;
                        self.last_problem = Some(format!("IMAGE {:?}: {reason}", message.device_name));
                        return;
                    }
                };
                match &self.config.pose {
                    PoseSource::Robot | PoseSource::EmbeddedInImage => {
                        let frame = self.frame(gray, &image, None);
                        self.stats.frames_delivered += 1;
                        out.push(Stamped::new(time_s, frame));
                    }
                    PoseSource::Transforms { .. } => self.pending.push_back(PendingImage {
                        stream_time_s,
                        time_s,
                        spacing_mm: image.matrix.spacing_mm(),
                        image: gray,
                    }),
                }
            }
            Content::Transform(m) => self.push_pose(&message.device_name, stream_time_s, m),
            Content::TrackingData(elements) => {
                for e in elements {
                    self.push_pose(&e.name, stream_time_s, e.matrix);
                }
            }
            _ => {}
        }
    }

    fn push_pose(&mut self, name: &str, stream_time_s: f64, matrix: Matrix4<f64>) {
        if let PoseSource::Transforms {
            probe_to_tracker,
            reference_to_tracker,
            ..
        } = &self.config.pose
        {
            if name == probe_to_tracker {
                self.probe_track.push(stream_time_s, matrix);
            } else if reference_to_tracker.as_deref() == Some(name) {
                self.reference_track.push(stream_time_s, matrix);
            }
        }
    }

    fn probe_from_image(&self, size: (u32, u32), spacing_mm: [f64; 3]) -> Matrix4<f64> {
        match &self.config.calibration {
            ProbeCalibration::Matrix(m) => *m,
            ProbeCalibration::FromImageSpacing => {
                let mut m = Matrix4::identity();
                m[(0, 0)] = spacing_mm[0];
                m[(1, 1)] = spacing_mm[1];
                m[(2, 2)] = spacing_mm[0].min(spacing_mm[1]);
                m[(0, 3)] = -spacing_mm[0] * (f64::from(size.0) - 1.0) / 2.0;
                m
            }
        }
    }

    fn frame(
        &self,
        gray: GrayImage,
        image: &ImageContent,
        reference_from_image: Option<Matrix4<f64>>,
    ) -> UltrasoundFrame {
        let probe_from_image =
            self.probe_from_image((gray.width(), gray.height()), image.matrix.spacing_mm());
        let reference_from_image = match self.config.pose {
            PoseSource::EmbeddedInImage => Some(image.world_from_ijk()),
            _ => reference_from_image,
        };
        UltrasoundFrame {
            image: gray,
            probe_from_image,
            reference_from_image,
        }
    }

    /// Pairs pending images with poses, oldest first; stops at the first that must wait.
    fn resolve_pending(&mut self, final_decision: bool, out: &mut Vec<Stamped<UltrasoundFrame>>) {
        let PoseSource::Transforms {
            reference_to_tracker,
            tolerance_s,
            ..
        } = &self.config.pose
        else {
            return;
        };
        let (tolerance_s, with_reference) = (*tolerance_s, reference_to_tracker.is_some());
        while let Some(p) = self.pending.front() {
            let t = p.stream_time_s;
            let probe = self
                .probe_track
                .lookup(t, tolerance_s, self.newest_stream_time_s, final_decision);
            let reference = if with_reference {
                self.reference_track
                    .lookup(t, tolerance_s, self.newest_stream_time_s, final_decision)
            } else {
                PoseLookup::Found(Matrix4::identity(), crate::igtl::pairing::PoseMatch::Exact)
            };
            match (probe, reference) {
                (PoseLookup::Wait, _) | (_, PoseLookup::Wait) => break,
                (PoseLookup::Found(tracker_from_probe, _), PoseLookup::Found(tracker_from_reference, _)) => {
                    let Some(p) = self.pending.pop_front() else { break };
                    let Some(reference_from_tracker) = tracker_from_reference.try_inverse() else {
                        self.stats.frames_unpaired += 1;
                        self.last_problem = Some("ReferenceToTracker is singular".to_owned());
                        continue;
                    };
                    let probe_from_image =
                        self.probe_from_image((p.image.width(), p.image.height()), p.spacing_mm);
                    let frame = UltrasoundFrame {
                        reference_from_image: Some(
                            reference_from_tracker * tracker_from_probe * probe_from_image,
                        ),
                        probe_from_image,
                        image: p.image,
                    };
                    self.stats.frames_delivered += 1;
                    out.push(Stamped::new(p.time_s, frame));
                }
                _ => {
                    self.pending.pop_front();
                    self.stats.frames_unpaired += 1;
                    self.last_problem = Some(format!(
                        "image at {t:.6} s has no pose within {:.0} ms",
                        tolerance_s * 1e3
                    ));
                }
            }
        }
        let keep_after = self
            .pending
            .front()
            .map_or(self.newest_stream_time_s, |p| p.stream_time_s)
            - tolerance_s;
        self.probe_track.forget_before(keep_after);
        self.reference_track.forget_before(keep_after);
    }
}

impl UltrasoundSource for IgtlUltrasoundSource {
    fn name(&self) -> &str {
        &self.name
    }

    fn poll(&mut self) -> Result<Vec<Stamped<UltrasoundFrame>>, DeviceError> {
        let mut out = Vec::new();
        for event in self.client.drain() {
            match event {
                ClientEvent::Message { message, arrival } => {
                    self.stats.messages_received += 1;
                    self.handle_message(message, arrival, &mut out);
                    self.resolve_pending(false, &mut out);
                }
                ClientEvent::Rejected(e) => {
                    self.stats.messages_rejected += 1;
                    self.last_problem = Some(e.to_string());
                }
                ClientEvent::Connected { count } => self.stats.connections = count,
                ClientEvent::Disconnected(e) => {
                    // Nothing more of this connection can arrive: decide what is pending.
                    self.resolve_pending(true, &mut out);
                    if e.is_peer_fault() {
                        self.stats.connections_cut += 1;
                    }
                    self.last_problem = Some(format!("disconnected: {e}"));
                }
            }
        }
        Ok(out)
    }

    fn dropped_frames(&self) -> u64 {
        let s = self.stats();
        s.messages_dropped + s.frames_unpaired + s.frames_unusable
    }

    fn warnings(&self) -> Vec<String> {
        let expected = self.config.image_device.as_deref().unwrap_or_default();
        let mut out: Vec<String> = self
            .unexpected_image_devices()
            .into_iter()
            .map(|(name, count)| {
                let messages = if count == 1 { "message" } else { "messages" };
                format!("{count} IMAGE {messages} from `{name}`, expected `{expected}`")
            })
            .collect();
        let s = self.stats();
        let counted = [
            (
                s.messages_dropped,
                "messages dropped: the receive queue was full (compounding too slow)",
            ),
            (
                s.frames_unpaired,
                "images without a pose within the pairing tolerance",
            ),
            (s.frames_unusable, "unusable IMAGE messages (not 2D B-mode)"),
            (s.messages_rejected, "messages rejected (CRC or malformed)"),
        ];
        out.extend(
            counted
                .iter()
                .filter(|(count, _)| *count > 0)
                .map(|(count, what)| format!("{count} {what}")),
        );
        out
    }
}

fn scalar_at(data: &[u8], index: usize, scalar: ScalarType, endian: Endian) -> f64 {
    let n = scalar.bytes();
    let mut b = [0u8; 8];
    b[..n].copy_from_slice(&data[index * n..index * n + n]);
    if endian == Endian::Big {
        b[..n].reverse();
    }
    match scalar {
        ScalarType::I8 => f64::from(b[0] as i8),
        ScalarType::U8 => f64::from(b[0]),
        ScalarType::I16 => f64::from(i16::from_le_bytes([b[0], b[1]])),
        ScalarType::U16 => f64::from(u16::from_le_bytes([b[0], b[1]])),
        ScalarType::I32 => f64::from(i32::from_le_bytes([b[0], b[1], b[2], b[3]])),
        ScalarType::U32 => f64::from(u32::from_le_bytes([b[0], b[1], b[2], b[3]])),
        ScalarType::F32 => f64::from(f32::from_le_bytes([b[0], b[1], b[2], b[3]])),
        ScalarType::F64 => f64::from_le_bytes(b),
    }
}

/// The B-mode image of a 2D IMAGE (see the module docs for the conversions).
pub fn gray_image_from(image: &ImageContent) -> Result<GrayImage, String> {
    if image.size[2] != 1 {
        return Err(format!("a 2D image is needed, got size {:?}", image.size));
    }
    if !image.is_whole() {
        return Err("partial (subvolume) images are not supported".to_owned());
    }
    let (w, h) = (u32::from(image.size[0]), u32::from(image.size[1]));
    let count = w as usize * h as usize;
    let components = usize::from(image.components);
    let pixels: Vec<u8> = match (components, image.scalar_type) {
        (1, ScalarType::U8) => image.data.clone(),
        (1, scalar) => (0..count)
            .map(|i| {
                scalar_at(&image.data, i, scalar, image.endian)
                    .round()
                    .clamp(0.0, 255.0) as u8
            })
            .collect(),
        (3 | 4, ScalarType::U8) => image
            .data
            .chunks_exact(components)
            .map(|p| {
                (0.299 * f64::from(p[0]) + 0.587 * f64::from(p[1]) + 0.114 * f64::from(p[2])).round() as u8
            })
            .collect(),
        (c, s) => return Err(format!("{c}-component {s:?} images are not supported")),
    };
    GrayImage::new(w, h, pixels).map_err(|e| e.to_string())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn timestamps_map_to_the_system_clock() {
        let unix_now = 1_700_000_100.0;
        // A synchronised sender: a frame stamped 0.25 s ago is 0.25 s before the clock's now.
        let mut m = TimestampMapper::new(DeviceClock::Auto);
        let t = m.to_clock_s(IgtlTimestamp::from_secs_f64(unix_now - 0.25), 9.9, unix_now, 10.0);
        assert_eq!(m.mode(), DeviceClock::Unix);
        assert!((t - 9.75).abs() < 1e-6, "{t}");
        // A sender counting from its own boot: offset fixed at the first message, rate kept.
        let mut m = TimestampMapper::new(DeviceClock::Auto);
        let t0 = m.to_clock_s(IgtlTimestamp::from_secs_f64(500.0), 20.0, unix_now, 20.1);
        let t1 = m.to_clock_s(IgtlTimestamp::from_secs_f64(500.5), 20.9, unix_now, 21.0);
        assert_eq!(m.mode(), DeviceClock::Relative);
        assert!((t0 - 20.0).abs() < 1e-9 && (t1 - 20.5).abs() < 1e-6, "{t0} {t1}");
        // No timestamp at all: arrival time.
        let mut m = TimestampMapper::new(DeviceClock::Auto);
        assert!((m.to_clock_s(IgtlTimestamp::UNSET, 3.5, unix_now, 4.0) - 3.5).abs() < 1e-12);
        assert_eq!(m.mode(), DeviceClock::Arrival);
    }

    #[test]
    fn pixel_types_become_gray_levels() {
        let mut image = ImageContent::new(ScalarType::I16, [3, 1, 1], &Matrix4::identity(), Vec::new());
        image.data = [-5i16, 100, 300].iter().flat_map(|v| v.to_le_bytes()).collect();
        assert_eq!(gray_image_from(&image).unwrap().pixels(), &[0, 100, 255]);
        image.endian = Endian::Big;
        image.data = [-5i16, 100, 300].iter().flat_map(|v| v.to_be_bytes()).collect();
        assert_eq!(gray_image_from(&image).unwrap().pixels(), &[0, 100, 255]);
        let mut rgb = ImageContent::new(
            ScalarType::U8,
            [2, 1, 1],
            &Matrix4::identity(),
            vec![255, 0, 0, 10, 10, 10],
        );
        rgb.components = 3;
        assert_eq!(gray_image_from(&rgb).unwrap().pixels(), &[76, 10]);
        let volume = ImageContent::new(ScalarType::U8, [1, 1, 2], &Matrix4::identity(), vec![0, 0]);
        assert!(gray_image_from(&volume).unwrap_err().contains("2D"));
    }
}
