//! Why an OpenIGTLink message could not be sent or was rejected on receive, and whether the connection
//! is still usable afterwards.

/// An OpenIGTLink error. [`IgtlError::connection_survives`] tells a reader whether the stream is still in
/// step (the bad message's body was consumed) or must be closed.
#[derive(Debug, thiserror::Error)]
pub enum IgtlError {
    /// The header's version field is neither 1 nor 2; the stream is most likely not OpenIGTLink (or out of
    /// step), so the connection is closed.
    #[error(
        "{type_name} message from {device_name:?}: unsupported header version {version} (1 and 2 are known)"
    )]
    UnsupportedHeaderVersion {
        /// The version found.
        version: u16,
        /// The type name found.
        type_name: String,
        /// The device name found.
        device_name: String,
    },
    /// A type or device name is not allowed (too long, not ASCII, ...).
    #[error("invalid {field} {name:?}: {reason}")]
    InvalidName {
        /// "type name" or "device name".
        field: &'static str,
        /// The name (lossy).
        name: String,
        /// What is wrong.
        reason: String,
    },
    /// The header announces a body larger than the configured cap. Nothing is allocated; the connection
    /// is closed because skipping that many bytes would mean trusting the same header.
    #[error(
        "{type_name} message from {device_name:?} announces a {body_size}-byte body, over the cap of {cap} bytes"
    )]
    BodyTooLarge {
        /// The type name.
        type_name: String,
        /// The device name.
        device_name: String,
        /// The announced size.
        body_size: u64,
        /// The configured cap.
        cap: u64,
    },
    /// The body's CRC-64 differs from the header's. The body was consumed; the connection survives.
    #[error(
        "{type_name} message from {device_name:?}: CRC mismatch (header says {expected:#018x}, body has {computed:#018x})"
    )]
    CrcMismatch {
        /// The type name.
        type_name: String,
        /// The device name.
        device_name: String,
        /// The CRC in the header.
        expected: u64,
        /// The CRC of the body received.
        computed: u64,
    },
    /// The body does not hold what its type requires. The body was consumed; the connection survives.
    #[error("{type_name} message from {device_name:?} is malformed: {reason}")]
    Malformed {
        /// The type name.
        type_name: String,
        /// The device name.
        device_name: String,
        /// What is wrong.
        reason: String,
    },
    /// A message to send is not representable (e.g. an image whose data does not match its size).
    #[error("cannot encode message: {reason}")]
    InvalidContent {
        /// What is wrong.
        reason: String,
    },
    /// A field to send exceeds what the protocol can carry.
    #[error("cannot encode message: {what} is {size} bytes, the protocol allows {limit}")]
    TooLarge {
        /// Which field.
        what: String,
        /// Its size.
        size: u64,
        /// The protocol limit.
        limit: u64,
    },
    /// The peer closed the connection between messages.
    #[error("connection closed by the peer")]
    Closed,
    /// The peer closed the connection in the middle of a message.
    #[error("connection closed after {received} of {expected} bytes of a {what}")]
    Truncated {
        /// "header" or "body of TYPE".
        what: String,
        /// Bytes expected.
        expected: u64,
        /// Bytes received.
        received: u64,
    },
    /// A peer sent nothing but rejected messages for too long; it was disconnected so that it cannot keep
    /// a reader busy with garbage.
    #[error("disconnected after {rejected} rejected messages in a row, none well-formed (last: {last})")]
    TooManyRejected {
        /// Rejected messages in a row.
        rejected: u32,
        /// The last rejection.
        last: String,
    },
    /// A socket operation failed.
    #[error("socket error: {0}")]
    Io(#[from] std::io::Error),
}

impl IgtlError {
    /// Whether a reader can go on with the next message after this error (the framing is intact).
    pub fn connection_survives(&self) -> bool {
        matches!(
            self,
            IgtlError::CrcMismatch { .. } | IgtlError::Malformed { .. } | IgtlError::InvalidName { .. }
        )
    }

    /// Whether the peer caused it by what it sent (not OpenIGTLink, too large, cut short), rather than by
    /// hanging up cleanly or a socket failure.
    pub fn is_peer_fault(&self) -> bool {
        !matches!(self, IgtlError::Closed | IgtlError::Io(_))
    }

    /// Whether this was a read timeout with nothing lost (no byte of a message had arrived).
    pub fn is_timeout(&self) -> bool {
        matches!(self, IgtlError::Io(e) if matches!(e.kind(), std::io::ErrorKind::WouldBlock | std::io::ErrorKind::TimedOut))
    }
}
