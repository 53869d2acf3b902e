//! An OpenIGTLink server: accepts any number of clients at any time (a client that drops can simply
//! connect again), reads what they send into one bounded event queue, and writes to each through its own
//! writer thread so that a slow client never blocks the caller.
//!
//! ```text
//!  accept thread --> per client: reader thread --(ClientConnected | Message | Rejected | ClientDisconnected)--> events
//!                                writer thread <-- mailbox <-- send_to / broadcast / publish
//! ```
//!
//! [`IgtlServer::publish`] is for state streams (the live volume, the current slice): a message not yet
//! written to a client is *replaced* by a newer one with the same type and device name, so a slow viewer
//! gets the latest state instead of an ever-growing backlog; replacements are counted
//! ([`IgtlServer::superseded_messages`]). [`IgtlServer::send_to`] and [`IgtlServer::broadcast`] queue every
//! message; a client whose backlog exceeds [`ServerOptions::send_queue_capacity`] is disconnected.
//!
//! Clients are untrusted (anything on the network can connect), so everything a client can make the
//! server hold is bounded: at most [`ServerOptions::max_clients`] connections (more are closed on
//! accept and counted), per client at most one unsent message per published stream plus
//! `send_queue_capacity` others, bodies no larger than the read cap, received messages and rejections in
//! one bounded queue, and a client that sends [`ServerOptions::max_rejected_in_a_row`] rejected messages
//! without a good one in between is disconnected ([`IgtlError::TooManyRejected`]).

use std::collections::{HashMap, VecDeque};
use std::io::Write;
use std::net::{Shutdown, SocketAddr, TcpListener, TcpStream};
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::{Arc, Condvar, Mutex, MutexGuard, PoisonError};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

use crate::igtl::connection::{Connection, ReadOptions, Received, read_until_failure};
use crate::igtl::error::IgtlError;
use crate::igtl::message::Message;
use crate::igtl::queue::EventQueue;

/// Identifies a connected client for the server's lifetime.
pub type ClientId = u64;

/// How the server receives and sends.
#[derive(Debug, Clone)]
pub struct ServerOptions {
    /// Receive limits.
    pub read: ReadOptions,
    /// Most messages from clients held for the consumer; more are counted as dropped.
    pub queue_capacity: usize,
    /// Most queued (non-replaceable) messages per client before it is considered stuck and dropped.
    pub send_queue_capacity: usize,
    /// Most clients connected at once; a connection beyond it is closed as soon as it is accepted.
    pub max_clients: usize,
    /// Rejected messages (bad CRC, malformed) in a row after which a client is disconnected.
    pub max_rejected_in_a_row: u32,
}

impl Default for ServerOptions {
    fn default() -> Self {
        Self {
            read: ReadOptions::default(),
            queue_capacity: 512,
            send_queue_capacity: 64,
            max_clients: 32,
            max_rejected_in_a_row: 8,
        }
    }
}

/// What the server reports.
#[derive(Debug)]
pub enum ServerEvent {
    /// A client connected.
    ClientConnected {
        /// Its id.
        client: ClientId,
        /// Its address.
        peer: SocketAddr,
    },
    /// A client sent a message.
    Message {
        /// Who sent it.
        client: ClientId,
        /// The message.
        message: Message,
        /// When its last byte was read.
        arrival: Instant,
    },
    /// A client's message was rejected and skipped; the connection is still up.
    Rejected {
        /// Who sent it.
        client: ClientId,
        /// Why.
        error: IgtlError,
    },
    /// A client is gone.
    ClientDisconnected {
        /// Its id.
        client: ClientId,
        /// Why.
        reason: IgtlError,
    },
}

struct Outgoing {
    /// `(type name, device name)` for replaceable (published) messages.
    key: Option<(String, String)>,
    bytes: Arc<[u8]>,
}

/// A message encoded once, to be published to any number of clients without encoding it again (the
/// bytes are shared, not copied, between the clients' queues).
#[derive(Debug, Clone)]
pub struct EncodedMessage {
    key: (String, String),
    bytes: Arc<[u8]>,
}

impl EncodedMessage {
    /// Encodes `message`.
    pub fn new(message: &Message) -> Result<Self, IgtlError> {
        Ok(Self {
            key: (message.content.type_name(), message.device_name.clone()),
            bytes: message.encode()?.into(),
        })
    }

    /// The device name.
    pub fn device_name(&self) -> &str {
        &self.key.1
    }

    /// The encoded size, header included.
    pub fn len(&self) -> usize {
        self.bytes.len()
    }

    /// Whether it has no bytes (never, for an encoded message).
    pub fn is_empty(&self) -> bool {
        self.bytes.is_empty()
    }
}

struct Mailbox {
    queue: VecDeque<Outgoing>,
    closed: bool,
}

struct ClientWriter {
    mailbox: Mutex<Mailbox>,
    ready: Condvar,
    stream: TcpStream,
}

impl ClientWriter {
    fn lock(&self) -> MutexGuard<'_, Mailbox> {
        self.mailbox.lock().unwrap_or_else(PoisonError::into_inner)
    }

    fn close(&self) {
        self.lock().closed = true;
        self.ready.notify_all();
        // Wakes the reader too; the peer may have closed already.
        let _ = self.stream.shutdown(Shutdown::Both);
    }

    /// Queues bytes; returns whether an older message was replaced.
    fn push(&self, outgoing: Outgoing, capacity: usize) -> Result<bool, ()> {
        let mut m = self.lock();
        if m.closed {
            return Err(());
        }
        if let Some(key) = &outgoing.key
            && let Some(slot) = m.queue.iter_mut().find(|o| o.key.as_ref() == Some(key))
        {
            slot.bytes = outgoing.bytes;
            return Ok(true);
        }
        if outgoing.key.is_none() && m.queue.iter().filter(|o| o.key.is_none()).count() >= capacity {
            drop(m);
            self.close();
            return Err(());
        }
        m.queue.push_back(outgoing);
        drop(m);
        self.ready.notify_all();
        Ok(false)
    }

    fn queued_bytes(&self) -> u64 {
        self.lock().queue.iter().map(|o| o.bytes.len() as u64).sum()
    }

    fn run(&self) -> Result<(), IgtlError> {
        let mut stream = &self.stream;
        loop {
            let next = {
                let mut m = self.lock();
                loop {
                    if m.closed {
                        return Ok(());
                    }
                    if let Some(o) = m.queue.pop_front() {
                        break o;
                    }
                    m = self.ready.wait(m).unwrap_or_else(PoisonError::into_inner);
                }
            };
            stream.write_all(&next.bytes)?;
        }
    }
}

struct Shared {
    clients: Mutex<HashMap<ClientId, Arc<ClientWriter>>>,
    events: EventQueue<ServerEvent>,
    stop: AtomicBool,
    superseded: AtomicU64,
    refused_clients: AtomicU64,
    options: ServerOptions,
}

impl Shared {
    fn clients(&self) -> MutexGuard<'_, HashMap<ClientId, Arc<ClientWriter>>> {
        self.clients.lock().unwrap_or_else(PoisonError::into_inner)
    }
}

/// The server (see the module docs). Dropping it closes every connection and stops its threads.
pub struct IgtlServer {
    local_addr: SocketAddr,
    shared: Arc<Shared>,
    accept_thread: Option<JoinHandle<()>>,
}

impl IgtlServer {
    /// Listens on `address` (`host:port`; port 0 picks a free one).
    pub fn bind(address: &str, options: ServerOptions) -> Result<Self, IgtlError> {
        let listener = TcpListener::bind(address)?;
        listener.set_nonblocking(true)?;
        let local_addr = listener.local_addr()?;
        let shared = Arc::new(Shared {
            clients: Mutex::new(HashMap::new()),
            events: EventQueue::new(options.queue_capacity),
            stop: AtomicBool::new(false),
            superseded: AtomicU64::new(0),
            refused_clients: AtomicU64::new(0),
            options,
        });
        let accept_shared = Arc::clone(&shared);
        let accept_thread = std::thread::Builder::new()
            .name(format!("igtl-server {local_addr}"))
            .spawn(move || accept_loop(&listener, &accept_shared))?;
        Ok(Self {
            local_addr,
            shared,
            accept_thread: Some(accept_thread),
        })
    }

    /// The bound address.
    pub fn local_addr(&self) -> SocketAddr {
        self.local_addr
    }

    /// Clients connected now.
    pub fn client_count(&self) -> usize {
        self.shared.clients().len()
    }

    /// The next event, waiting up to `timeout`.
    pub fn recv_timeout(&self, timeout: Duration) -> Option<ServerEvent> {
        self.shared.events.pop_timeout(timeout)
    }

    /// Every event queued so far.
    pub fn drain(&self) -> Vec<ServerEvent> {
        self.shared.events.drain()
    }

    /// Client messages that arrived while the queue was full.
    pub fn dropped_messages(&self) -> u64 {
        self.shared.events.dropped()
    }

    /// Published messages replaced by newer ones before they were written.
    pub fn superseded_messages(&self) -> u64 {
        self.shared.superseded.load(Ordering::Relaxed)
    }

    /// Connections closed on accept because [`ServerOptions::max_clients`] were connected.
    pub fn refused_clients(&self) -> u64 {
        self.shared.refused_clients.load(Ordering::SeqCst)
    }

    /// Bytes queued for all clients and not yet written to their sockets (a message shared by several
    /// clients counts once per client): what slow readers make the server hold.
    pub fn queued_bytes(&self) -> u64 {
        self.all_clients().iter().map(|(_, w)| w.queued_bytes()).sum()
    }

    fn enqueue(
        &self,
        targets: &[(ClientId, Arc<ClientWriter>)],
        message: &Message,
        replaceable: bool,
    ) -> Result<usize, IgtlError> {
        let encoded = EncodedMessage::new(message)?;
        Ok(self.enqueue_encoded(targets, &encoded, replaceable))
    }

    fn enqueue_encoded(
        &self,
        targets: &[(ClientId, Arc<ClientWriter>)],
        encoded: &EncodedMessage,
        replaceable: bool,
    ) -> usize {
        let key = replaceable.then(|| encoded.key.clone());
        let bytes = &encoded.bytes;
        let mut delivered = 0;
        for (_, writer) in targets {
            let outgoing = Outgoing {
                key: key.clone(),
                bytes: Arc::clone(bytes),
            };
            // A refused push means the client is closed (or was just dropped for a full queue).
            if let Ok(replaced) = writer.push(outgoing, self.shared.options.send_queue_capacity) {
                delivered += 1;
                if replaced {
                    self.shared.superseded.fetch_add(1, Ordering::Relaxed);
                }
            }
        }
        delivered
    }

    fn all_clients(&self) -> Vec<(ClientId, Arc<ClientWriter>)> {
        self.shared
            .clients()
            .iter()
            .map(|(id, w)| (*id, Arc::clone(w)))
            .collect()
    }

    /// Queues `message` for one client.
    pub fn send_to(&self, client: ClientId, message: &Message) -> Result<(), IgtlError> {
        let writer = self.shared.clients().get(&client).map(Arc::clone);
        let Some(writer) = writer else {
            return Err(IgtlError::Io(std::io::Error::new(
                std::io::ErrorKind::NotConnected,
                format!("client {client} is not connected"),
            )));
        };
        match self.enqueue(&[(client, writer)], message, false)? {
            0 => Err(IgtlError::Io(std::io::Error::new(
                std::io::ErrorKind::NotConnected,
                format!("client {client} was disconnected (closed or send queue full)"),
            ))),
            _ => Ok(()),
        }
    }

    /// Queues `message` for every client; returns to how many.
    pub fn broadcast(&self, message: &Message) -> Result<usize, IgtlError> {
        self.enqueue(&self.all_clients(), message, false)
    }

    /// Queues `message` for every client, replacing an unsent one of the same type and device.
    pub fn publish(&self, message: &Message) -> Result<usize, IgtlError> {
        self.enqueue(&self.all_clients(), message, true)
    }

    /// Publishes to the given clients only.
    pub fn publish_to(&self, clients: &[ClientId], message: &Message) -> Result<usize, IgtlError> {
        Ok(self.publish_encoded_to(clients, &EncodedMessage::new(message)?))
    }

    /// Publishes an already encoded message to the given clients (replacing an unsent one of the same
    /// type and device for each); returns to how many.
    pub fn publish_encoded_to(&self, clients: &[ClientId], message: &EncodedMessage) -> usize {
        let targets: Vec<_> = self
            .all_clients()
            .into_iter()
            .filter(|(id, _)| clients.contains(id))
            .collect();
        self.enqueue_encoded(&targets, message, true)
    }
}

impl Drop for IgtlServer {
    fn drop(&mut self) {
        self.shared.stop.store(true, Ordering::SeqCst);
        for writer in self.shared.clients().values() {
            writer.close();
        }
        if let Some(t) = self.accept_thread.take() {
            // The accept thread joins its client threads; a panic there leaves nothing to clean up.
            let _ = t.join();
        }
    }
}

fn accept_loop(listener: &TcpListener, shared: &Arc<Shared>) {
    let mut next_id: ClientId = 1;
    let mut threads = Vec::new();
    while !shared.stop.load(Ordering::SeqCst) {
        match listener.accept() {
            Ok((stream, _)) if shared.clients().len() >= shared.options.max_clients => {
                // Refused at once: a flood of connections must not become a flood of threads. Counted
                // before the close, so that whoever sees the connection closed also sees it counted.
                shared.refused_clients.fetch_add(1, Ordering::SeqCst);
                let _ = stream.shutdown(Shutdown::Both);
            }
            Ok((stream, peer)) => {
                let id = next_id;
                next_id += 1;
                if let Some(handles) = start_client(id, stream, peer, shared) {
                    threads.extend(handles);
                }
            }
            Err(e) if e.kind() == std::io::ErrorKind::WouldBlock => {
                std::thread::sleep(Duration::from_millis(10));
            }
            Err(_) => std::thread::sleep(Duration::from_millis(50)),
        }
        threads.retain(|t: &JoinHandle<()>| !t.is_finished());
    }
    for t in threads {
        // Client threads end once their sockets are shut down.
        let _ = t.join();
    }
}

fn start_client(
    id: ClientId,
    stream: TcpStream,
    peer: SocketAddr,
    shared: &Arc<Shared>,
) -> Option<[JoinHandle<()>; 2]> {
    // Accepted sockets inherit non-blocking mode on some platforms.
    stream.set_nonblocking(false).ok()?;
    let mut connection = Connection::from_stream(stream, shared.options.read.clone()).ok()?;
    let writer = Arc::new(ClientWriter {
        mailbox: Mutex::new(Mailbox {
            queue: VecDeque::new(),
            closed: false,
        }),
        ready: Condvar::new(),
        stream: connection.try_clone_stream().ok()?,
    });
    shared.clients().insert(id, Arc::clone(&writer));
    shared
        .events
        .push_control(ServerEvent::ClientConnected { client: id, peer });

    let writer_thread = {
        let writer = Arc::clone(&writer);
        std::thread::Builder::new()
            .name(format!("igtl-server writer {peer}"))
            .spawn(move || {
                if writer.run().is_err() {
                    writer.close();
                }
            })
            .ok()?
    };
    let reader_shared = Arc::clone(shared);
    let reader_thread = std::thread::Builder::new()
        .name(format!("igtl-server reader {peer}"))
        .spawn(move || {
            let reason = read_client(&mut connection, id, &reader_shared);
            writer.close();
            reader_shared.clients().remove(&id);
            reader_shared
                .events
                .push_control(ServerEvent::ClientDisconnected { client: id, reason });
        })
        .ok()?;
    Some([writer_thread, reader_thread])
}

/// Reads one client's messages into the server's queue until its connection fails, or until it has sent
/// too many rejected messages in a row.
fn read_client(connection: &mut Connection, client: ClientId, shared: &Shared) -> IgtlError {
    let mut rejected_in_a_row = 0u32;
    read_until_failure(connection, &shared.stop, |received| match received {
        Received::Message { message, arrival } => {
            rejected_in_a_row = 0;
            shared.events.push_data(ServerEvent::Message {
                client,
                message,
                arrival,
            });
            Ok(())
        }
        Received::Rejected(error) => {
            rejected_in_a_row += 1;
            let last = (rejected_in_a_row >= shared.options.max_rejected_in_a_row).then(|| error.to_string());
            // Data, not control: a client must not grow the queue with rejections either.
            shared.events.push_data(ServerEvent::Rejected { client, error });
            match last {
                Some(last) => Err(IgtlError::TooManyRejected {
                    rejected: rejected_in_a_row,
                    last,
                }),
                None => Ok(()),
            }
        }
    })
}
