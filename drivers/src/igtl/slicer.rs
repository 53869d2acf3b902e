//! The live output to 3D Slicer (OpenIGTLinkIF): a server Slicer connects to as a client, publishing the
//! growing volume and the current B-mode slice as IMAGE messages.
//!
//! Placement convention. Slicer's world is RAS and OpenIGTLinkIF ignores the IMAGE coordinate field. marus
//! writes volumes as MetaImage/NRRD, whose physical space is LPS (ITK), so by default the reference space
//! is taken as LPS and every matrix is sent as
//! ```text
//!  ras_from_ijk = diag(-1, -1, 1) * reference_from_ijk      (reference_from_volume, or reference_from_image)
//! ```
//! which puts the live volume exactly where Slicer shows `OUT.mha` once written. With
//! [`SlicerFrame::ReferenceIsRas`] the matrices are sent unchanged, which matches how Slicer shows PLUS
//! Server's own `Image_Reference` stream (PLUS sends its Reference coordinates as they are). The IMAGE
//! position is the image centre (`ras_from_ijk * ((size-1)/2)`), which [`ImageMatrix`] computes.
//!
//! Queries: `GET_IMAGE` (with a device name, or empty for all) is answered with the latest image (an empty
//! IMAGE body when there is none yet, as the protocol asks); `STP_IMAGE` pauses the stream for that
//! client and `STT_IMAGE` resumes it, both acknowledged with `RTS_IMAGE` 0.
//!
//! Viewers are untrusted and may be slow: each image is encoded once and its bytes shared by every
//! client's queue, a viewer that has not yet read the previous volume gets the newest one in its place
//! (never a backlog), and an answer to `GET_IMAGE` is the latest image, replacing an unsent one, so that
//! a client repeating the query cannot make the server hold more. Clients send only queries, so their
//! messages are capped at [`SLICER_MAX_CLIENT_BODY_BYTES`].

use std::collections::{HashMap, HashSet};
use std::time::Duration;

use marus_engine::{GrayImage, Volume};
use nalgebra::{Matrix4, Vector3};

use crate::igtl::connection::ReadOptions;
use crate::igtl::error::IgtlError;
use crate::igtl::header::IgtlTimestamp;
use crate::igtl::message::{
    Content, CoordinateSystem, DataType, ImageContent, ImageMatrix, Message, QueryKind, ScalarType,
};
use crate::igtl::server::{ClientId, EncodedMessage, IgtlServer, ServerEvent, ServerOptions};

/// Largest message body accepted from a viewer: queries have empty bodies, and a STRING or STATUS a
/// client may send fits many times over.
pub const SLICER_MAX_CLIENT_BODY_BYTES: u64 = 64 << 10;

/// What the reference space is, for Slicer.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum SlicerFrame {
    /// The reference space is LPS (as in the `.mha` files marus writes): flip x and y for Slicer.
    #[default]
    ReferenceIsLps,
    /// Send the reference coordinates unchanged.
    ReferenceIsRas,
}

impl SlicerFrame {
    /// The matrix from reference mm to Slicer's RAS.
    pub fn ras_from_reference(self) -> Matrix4<f64> {
        match self {
            SlicerFrame::ReferenceIsLps => {
                Matrix4::from_diagonal(&nalgebra::Vector4::new(-1.0, -1.0, 1.0, 1.0))
            }
            SlicerFrame::ReferenceIsRas => Matrix4::identity(),
        }
    }
}

/// Device names and placement.
#[derive(Debug, Clone)]
pub struct SlicerOptions {
    /// Device name of the volume (the name of the volume node in Slicer).
    pub volume_device: String,
    /// Device name of the current slice.
    pub slice_device: String,
    /// Placement convention.
    pub frame: SlicerFrame,
    /// Server limits.
    pub server: ServerOptions,
}

impl Default for SlicerOptions {
    fn default() -> Self {
        Self {
            volume_device: "marus_volume".to_owned(),
            slice_device: "marus_slice".to_owned(),
            frame: SlicerFrame::default(),
            server: ServerOptions {
                read: ReadOptions {
                    max_body_bytes: SLICER_MAX_CLIENT_BODY_BYTES,
                    ..ReadOptions::default()
                },
                ..ServerOptions::default()
            },
        }
    }
}

/// The Slicer output server (see the module docs).
pub struct SlicerServer {
    server: IgtlServer,
    options: SlicerOptions,
    latest: HashMap<String, EncodedMessage>,
    known_clients: HashSet<ClientId>,
    paused: HashSet<ClientId>,
}

fn image_size(dims: [u32; 3]) -> Result<[u16; 3], IgtlError> {
    let mut size = [0u16; 3];
    for (s, d) in size.iter_mut().zip(dims) {
        *s = u16::try_from(d).map_err(|_| IgtlError::TooLarge {
            what: format!("image dimension {d}"),
            size: u64::from(d),
            limit: u64::from(u16::MAX),
        })?;
    }
    Ok(size)
}

impl SlicerServer {
    /// Listens on `address` (Slicer's default port is 18944).
    pub fn bind(address: &str, options: SlicerOptions) -> Result<Self, IgtlError> {
        Ok(Self {
            server: IgtlServer::bind(address, options.server.clone())?,
            options,
            latest: HashMap::new(),
            known_clients: HashSet::new(),
            paused: HashSet::new(),
        })
    }

    /// Where it listens.
    pub fn local_addr(&self) -> std::net::SocketAddr {
        self.server.local_addr()
    }

    /// Connected clients.
    pub fn client_count(&self) -> usize {
        self.server.client_count()
    }

    /// The underlying server (statistics, other messages).
    pub fn server(&self) -> &IgtlServer {
        &self.server
    }

    /// The IMAGE message for `volume` (u8 voxels).
    pub fn volume_message(&self, volume: &Volume, timestamp: IgtlTimestamp) -> Result<Message, IgtlError> {
        let size = image_size(volume.geometry.dims)?;
        let ras_from_ijk = self.options.frame.ras_from_reference() * volume.geometry.reference_from_volume();
        let mut image = ImageContent::new(ScalarType::U8, size, &ras_from_ijk, volume.voxels.clone());
        image.coordinate = CoordinateSystem::Ras;
        Ok(Message::new(
            &self.options.volume_device,
            timestamp,
            Content::Image(image),
        ))
    }

    /// The IMAGE message for a B-mode frame at `reference_from_image` (pixel -> reference mm).
    pub fn slice_message(
        &self,
        image: &GrayImage,
        reference_from_image: &Matrix4<f64>,
        timestamp: IgtlTimestamp,
    ) -> Result<Message, IgtlError> {
        let size = image_size([image.width(), image.height(), 1])?;
        let mut ras_from_ijk = self.options.frame.ras_from_reference() * reference_from_image;
        // Slicer normalises the k axis; a 2D pose may leave it zero, so give it the plane normal.
        let i: Vector3<f64> = ras_from_ijk.fixed_view::<3, 1>(0, 0).into_owned();
        let j: Vector3<f64> = ras_from_ijk.fixed_view::<3, 1>(0, 1).into_owned();
        let k: Vector3<f64> = ras_from_ijk.fixed_view::<3, 1>(0, 2).into_owned();
        if k.norm() < 1e-9 {
            let normal = i.cross(&j).normalize() * i.norm().min(j.norm());
            ras_from_ijk.fixed_view_mut::<3, 1>(0, 2).copy_from(&normal);
        }
        if ras_from_ijk.iter().any(|v| !v.is_finite()) {
            return Err(IgtlError::InvalidContent {
                reason: "the slice pose is not finite (degenerate reference_from_image)".into(),
            });
        }
        let content = ImageContent::new(ScalarType::U8, size, &ras_from_ijk, image.pixels().to_vec());
        Ok(Message::new(
            &self.options.slice_device,
            timestamp,
            Content::Image(content),
        ))
    }

    fn publish(&mut self, message: Message) -> Result<usize, IgtlError> {
        self.service();
        let encoded = EncodedMessage::new(&message)?;
        let targets: Vec<ClientId> = self.active_clients();
        let sent = self.server.publish_encoded_to(&targets, &encoded);
        self.latest.insert(message.device_name, encoded);
        Ok(sent)
    }

    fn active_clients(&self) -> Vec<ClientId> {
        self.known_clients
            .iter()
            .copied()
            .filter(|c| !self.paused.contains(c))
            .collect()
    }

    /// Publishes the volume to every streaming client; returns to how many.
    pub fn publish_volume(&mut self, volume: &Volume, timestamp: IgtlTimestamp) -> Result<usize, IgtlError> {
        let message = self.volume_message(volume, timestamp)?;
        self.publish(message)
    }

    /// Publishes the current slice to every streaming client; returns to how many.
    pub fn publish_slice(
        &mut self,
        image: &GrayImage,
        reference_from_image: &Matrix4<f64>,
        timestamp: IgtlTimestamp,
    ) -> Result<usize, IgtlError> {
        let message = self.slice_message(image, reference_from_image, timestamp)?;
        self.publish(message)
    }

    /// Answers queries from clients; call it regularly (the publish calls do).
    pub fn service(&mut self) {
        while let Some(event) = self.server.recv_timeout(Duration::ZERO) {
            match event {
                ServerEvent::ClientConnected { client, .. } => {
                    self.known_clients.insert(client);
                }
                ServerEvent::ClientDisconnected { client, .. } => {
                    self.known_clients.remove(&client);
                    self.paused.remove(&client);
                }
                ServerEvent::Message { client, message, .. } => self.answer(client, &message),
                ServerEvent::Rejected { .. } => {}
            }
        }
    }

    fn answer(&mut self, client: ClientId, query: &Message) {
        // A client that went away between its query and the answer needs no answer.
        match query.content {
            Content::Query(QueryKind::Get, DataType::Image) => {
                let replies: Vec<&EncodedMessage> = if query.device_name.is_empty() {
                    self.latest.values().collect()
                } else {
                    self.latest.get(&query.device_name).into_iter().collect()
                };
                if replies.is_empty() {
                    let empty = Message::new(
                        &query.device_name,
                        IgtlTimestamp::UNSET,
                        Content::Empty(DataType::Image),
                    );
                    let _ = self.server.send_to(client, &empty);
                }
                for reply in replies {
                    self.server.publish_encoded_to(&[client], reply);
                }
            }
            Content::Query(kind @ (QueryKind::Start | QueryKind::Stop), DataType::Image) => {
                if kind == QueryKind::Start {
                    self.paused.remove(&client);
                } else {
                    self.paused.insert(client);
                }
                let ack = Message::new(
                    &query.device_name,
                    IgtlTimestamp::UNSET,
                    Content::Rts(DataType::Image, 0),
                );
                let _ = self.server.send_to(client, &ack);
            }
            _ => {}
        }
    }
}

/// The IMAGE matrix a 3D Slicer client would compute for `message` (for tests and diagnostics):
/// `ras_from_ijk` with index (0,0,0) at the first voxel centre.
pub fn ras_from_ijk(message: &Message) -> Option<Matrix4<f64>> {
    match &message.content {
        Content::Image(image) => Some(ImageMatrix::world_from_ijk(&image.matrix, image.size)),
        _ => None,
    }
}
