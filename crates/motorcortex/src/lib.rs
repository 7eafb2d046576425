//! Async client for the Vectioneer Motorcortex controller protocol.
//!
//! A session is two NNG scalability-protocol connections: a req0 channel for RPCs (login,
//! parameter tree, get/set, groups) and a sub0 data channel on which the controller publishes
//! group frames. Both run over `tcp://`, `ws://`, `tls+tcp://` or `wss://`. Every RPC message
//! is a 4-byte little-endian type hash followed by the protobuf body.
//!
//! ```no_run
//! # async fn demo() -> Result<(), motorcortex::Error> {
//! use motorcortex::{Client, ConnectOptions, TlsPin};
//! let opts = ConnectOptions::new("wss://192.168.2.100:5568:5567")
//!     .credentials("operator", "secret")
//!     .tls(TlsPin::from_fingerprint_hex("ab12…")?);
//! let client = Client::connect(opts).await?;
//! let joints = client.get("root/ManipulatorControl/jointPositionsActual").await?;
//! # Ok(()) }
//! ```

pub mod client;
pub mod codec;
pub mod error;
pub mod frame;
pub mod hash;
mod hash_algo;
pub mod program;
pub mod req;
pub mod server;
pub mod subscription;
pub mod transport;
pub mod tree;
pub mod url;
pub mod value;

/// The prost-generated core messages (package `motorcortex`).
pub mod pb {
    #![allow(clippy::all, missing_docs, rust_2018_idioms)]
    include!(concat!(env!("OUT_DIR"), "/motorcortex.rs"));
}

/// The prost-generated robot_control messages (package `motion_spec`): motion programs and
/// the kinematics services.
pub mod motion {
    #![allow(clippy::all, missing_docs, rust_2018_idioms)]
    include!(concat!(env!("OUT_DIR"), "/motion_spec.rs"));
}

pub use client::{Client, ConnectOptions, Parameter};
pub use error::{Error, Result};
pub use frame::{Frame, Timespec};
pub use pb::StatusCode;
pub use subscription::Subscription;
pub use transport::tls::TlsPin;
pub use tree::ParameterTree;
pub use url::Endpoints;
pub use value::{DataType, Value};
