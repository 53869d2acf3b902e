//! An OpenIGTLink client that keeps itself connected: a background thread connects (retrying with
//! exponential backoff), reads messages into a bounded queue, and reconnects whenever the connection drops
//! or had to be closed (an oversized or non-OpenIGTLink header).
//!
//! ```text
//!  server --TCP--> reader thread --(Connected | Message | Rejected | Disconnected)--> EventQueue --> recv/drain
//!  send() ---------------------------> the current socket (error while disconnected)
//! ```

use std::net::{Shutdown, TcpStream};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex, PoisonError};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

use crate::igtl::connection::{Connection, ReadOptions, Received, read_until_failure};
use crate::igtl::error::IgtlError;
use crate::igtl::message::Message;
use crate::igtl::queue::EventQueue;

/// How the client connects and buffers.
#[derive(Debug, Clone)]
pub struct ClientOptions {
    /// Receive limits.
    pub read: ReadOptions,
    /// Timeout of one connection attempt.
    pub connect_timeout: Duration,
    /// First wait after a failed attempt; doubles up to `backoff_max`.
    pub backoff_initial: Duration,
    /// Longest wait between attempts.
    pub backoff_max: Duration,
    /// Most messages held for the consumer; more are counted in [`IgtlClient::dropped_messages`].
    pub queue_capacity: usize,
    /// Sent after every (re)connection, e.g. `STT_TDATA` or `GET_IMAGE` queries.
    pub on_connect: Vec<Message>,
}

impl Default for ClientOptions {
    fn default() -> Self {
        Self {
            read: ReadOptions::default(),
            connect_timeout: Duration::from_secs(2),
            backoff_initial: Duration::from_millis(50),
            backoff_max: Duration::from_secs(2),
            queue_capacity: 512,
            on_connect: Vec::new(),
        }
    }
}

/// What the client thread reports.
#[derive(Debug)]
pub enum ClientEvent {
    /// A connection was established (the `n`th, from 1).
    Connected {
        /// Connections so far, this one included.
        count: u64,
    },
    /// A message arrived.
    Message {
        /// The message.
        message: Message,
        /// When its last byte was read (local monotonic time).
        arrival: Instant,
    },
    /// A message was rejected and skipped; the connection is still up.
    Rejected(IgtlError),
    /// The connection dropped or was closed because of the error; the client will reconnect.
    Disconnected(IgtlError),
}

/// A self-reconnecting client (see the module docs). Dropping it stops the thread and closes the socket.
pub struct IgtlClient {
    address: String,
    events: Arc<EventQueue<ClientEvent>>,
    socket: Arc<Mutex<Option<TcpStream>>>,
    stop: Arc<AtomicBool>,
    thread: Option<JoinHandle<()>>,
}

impl IgtlClient {
    /// Starts connecting to `address` (`host:port`) in the background.
    pub fn spawn(address: &str, options: ClientOptions) -> Self {
        let events = Arc::new(EventQueue::new(options.queue_capacity));
        let socket = Arc::new(Mutex::new(None));
        let stop = Arc::new(AtomicBool::new(false));
        let thread = {
            let (address, events, socket, stop) = (
                address.to_owned(),
                Arc::clone(&events),
                Arc::clone(&socket),
                Arc::clone(&stop),
            );
            std::thread::Builder::new()
                .name(format!("igtl-client {address}"))
                .spawn(move || run_client(&address, &options, &events, &socket, &stop))
                .ok()
        };
        Self {
            address: address.to_owned(),
            events,
            socket,
            stop,
            thread,
        }
    }

    /// The address it connects to.
    pub fn address(&self) -> &str {
        &self.address
    }

    /// The next event, waiting up to `timeout`.
    pub fn recv_timeout(&self, timeout: Duration) -> Option<ClientEvent> {
        self.events.pop_timeout(timeout)
    }

    /// Every event queued so far.
    pub fn drain(&self) -> Vec<ClientEvent> {
        self.events.drain()
    }

    /// Messages that arrived while the queue was full, since start.
    pub fn dropped_messages(&self) -> u64 {
        self.events.dropped()
    }

    /// Whether a connection is up now.
    pub fn is_connected(&self) -> bool {
        self.socket
            .lock()
            .unwrap_or_else(PoisonError::into_inner)
            .is_some()
    }

    /// Sends `message` on the current connection.
    pub fn send(&self, message: &Message) -> Result<(), IgtlError> {
        let bytes = message.encode()?;
        let guard = self.socket.lock().unwrap_or_else(PoisonError::into_inner);
        let Some(stream) = guard.as_ref() else {
            return Err(IgtlError::Io(std::io::Error::new(
                std::io::ErrorKind::NotConnected,
                format!("not connected to {}", self.address),
            )));
        };
        std::io::Write::write_all(&mut &*stream, &bytes)?;
        Ok(())
    }
}

impl Drop for IgtlClient {
    fn drop(&mut self) {
        self.stop.store(true, Ordering::SeqCst);
        if let Some(s) = self.socket.lock().unwrap_or_else(PoisonError::into_inner).take() {
            // Unblocks the reader; the socket may already be closed.
            let _ = s.shutdown(Shutdown::Both);
        }
        if let Some(t) = self.thread.take() {
            // A panicked reader thread has nothing left to clean up.
            let _ = t.join();
        }
    }
}

fn sleep_unless_stopped(stop: &AtomicBool, total: Duration) {
    let end = Instant::now() + total;
    while !stop.load(Ordering::SeqCst) {
        let now = Instant::now();
        if now >= end {
            return;
        }
        std::thread::sleep((end - now).min(Duration::from_millis(20)));
    }
}

fn run_client(
    address: &str,
    options: &ClientOptions,
    events: &EventQueue<ClientEvent>,
    socket: &Mutex<Option<TcpStream>>,
    stop: &AtomicBool,
) {
    let mut backoff = options.backoff_initial;
    let mut connections = 0u64;
    while !stop.load(Ordering::SeqCst) {
        let Ok(mut connection) = Connection::connect(address, options.connect_timeout, options.read.clone())
        else {
            sleep_unless_stopped(stop, backoff);
            backoff = (backoff * 2).min(options.backoff_max);
            continue;
        };
        backoff = options.backoff_initial;
        match connection.try_clone_stream() {
            Ok(s) => *socket.lock().unwrap_or_else(PoisonError::into_inner) = Some(s),
            Err(e) => {
                events.push_control(ClientEvent::Disconnected(e));
                continue;
            }
        }
        connections += 1;
        events.push_control(ClientEvent::Connected { count: connections });
        let greeting = options.on_connect.iter().try_for_each(|m| connection.send(m));
        let reason = match greeting {
            Err(e) => e,
            Ok(()) => read_until_failure(&mut connection, stop, |received| match received {
                Received::Message { message, arrival } => {
                    events.push_data(ClientEvent::Message { message, arrival });
                    Ok(())
                }
                // Data, not control: a peer sending garbage faster than it is read must not grow the
                // queue; a rejection that does not fit is counted as a dropped message.
                Received::Rejected(e) => {
                    events.push_data(ClientEvent::Rejected(e));
                    Ok(())
                }
            }),
        };
        connection.shutdown();
        *socket.lock().unwrap_or_else(PoisonError::into_inner) = None;
        if stop.load(Ordering::SeqCst) {
            break;
        }
        events.push_control(ClientEvent::Disconnected(reason));
        sleep_unless_stopped(stop, backoff);
    }
}
