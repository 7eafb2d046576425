//! Typed errors of the protocol client.

use crate::pb::StatusCode;
use std::time::Duration;

/// Everything a call can fail with.
#[derive(Debug, thiserror::Error)]
pub enum Error {
    #[error("invalid URL {url:?}: {reason}")]
    InvalidUrl { url: String, reason: &'static str },
    #[error("connecting to {addr} failed: {source}")]
    Connect {
        addr: String,
        #[source]
        source: std::io::Error,
    },
    #[error("connecting to {addr} timed out after {after:?}")]
    ConnectTimeout { addr: String, after: Duration },
    #[error("handshake with {addr} failed: {reason}")]
    Handshake { addr: String, reason: String },
    #[error("TLS to {addr} failed: {reason}")]
    Tls { addr: String, reason: String },
    #[error("TLS configuration: {0}")]
    TlsConfig(String),
    #[error("{what} got no reply within {after:?}")]
    Timeout { what: &'static str, after: Duration },
    #[error("connection lost: {0}")]
    Disconnected(String),
    #[error("I/O: {0}")]
    Io(#[from] std::io::Error),
    #[error("protocol violation: {0}")]
    Protocol(String),
    #[error("message of {size} bytes exceeds the limit of {limit}")]
    TooLarge { size: usize, limit: usize },
    #[error("unexpected reply type {got:#010x} (expected {expected})")]
    UnexpectedReply { got: u32, expected: &'static str },
    #[error("could not decode {what}: {source}")]
    Decode {
        what: &'static str,
        #[source]
        source: prost::DecodeError,
    },
    #[error("login refused: {0:?}")]
    LoginRefused(StatusCode),
    #[error("{op} on {path:?} refused by the controller: {status:?}")]
    Status { op: &'static str, path: String, status: StatusCode },
    #[error("no parameter {0:?} in the controller's tree")]
    UnknownPath(String),
    #[error("value for {path:?}: {reason}")]
    Value { path: String, reason: String },
    #[error("the client is closed")]
    Closed,
}

pub type Result<T, E = Error> = std::result::Result<T, E>;

impl Error {
    /// True when retrying after a reconnect could help (transport trouble, not a refusal).
    pub fn is_connection_problem(&self) -> bool {
        matches!(
            self,
            Error::Connect { .. }
                | Error::ConnectTimeout { .. }
                | Error::Disconnected(_)
                | Error::Io(_)
                | Error::Timeout { .. }
        )
    }
}

/// Maps a raw status number to the enum, keeping unknown codes as FAILED.
pub(crate) fn status_from(raw: i32) -> StatusCode {
    StatusCode::try_from(raw).unwrap_or(StatusCode::Failed)
}
