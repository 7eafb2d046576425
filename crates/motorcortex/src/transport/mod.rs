//! Message transports: NNG SP over byte streams (tcp, tls+tcp) and over websockets (ws, wss).

pub mod sp;
pub mod tls;
pub mod ws;

use crate::error::{Error, Result};
use crate::url::Endpoint;
use bytes::Bytes;
use std::time::Duration;
use tokio::io::{AsyncRead, AsyncWrite, ReadHalf, WriteHalf};
use tokio::net::TcpStream;

/// Anything a channel can run over (plain or TLS TCP stream).
pub trait Io: AsyncRead + AsyncWrite + Send + Unpin {}
impl<T: AsyncRead + AsyncWrite + Send + Unpin> Io for T {}
pub type BoxIo = Box<dyn Io>;

/// The SP protocol of one side of a channel.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum SpProto {
    Req,
    Rep,
    Pub,
    Sub,
}

impl SpProto {
    /// The 16-bit protocol number of the SP handshake.
    pub fn id(self) -> u16 {
        match self {
            SpProto::Req => 48,
            SpProto::Rep => 49,
            SpProto::Pub => 32,
            SpProto::Sub => 33,
        }
    }
    /// The websocket subprotocol naming this protocol.
    pub fn ws_name(self) -> &'static str {
        match self {
            SpProto::Req => "req.sp.nanomsg.org",
            SpProto::Rep => "rep.sp.nanomsg.org",
            SpProto::Pub => "pub.sp.nanomsg.org",
            SpProto::Sub => "sub.sp.nanomsg.org",
        }
    }
}

/// How messages are delimited on the stream.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Framing {
    /// u64 big-endian length, then the body.
    Sp,
    /// One binary websocket message per SP message; `mask` is set on the client side.
    Ws { mask: bool },
}

/// Receiving half of a message connection.
pub struct MsgReader {
    io: ReadHalf<BoxIo>,
    framing: Framing,
    limit: usize,
}

/// Sending half of a message connection.
pub struct MsgWriter {
    io: WriteHalf<BoxIo>,
    framing: Framing,
}

impl std::fmt::Debug for MsgReader {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("MsgReader").field("framing", &self.framing).finish()
    }
}
impl std::fmt::Debug for MsgWriter {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("MsgWriter").field("framing", &self.framing).finish()
    }
}

impl MsgReader {
    /// The next message; `None` when the peer closed cleanly.
    pub async fn recv(&mut self) -> Result<Option<Bytes>> {
        match self.framing {
            Framing::Sp => sp::read_msg(&mut self.io, self.limit).await,
            Framing::Ws { .. } => ws::read_msg(&mut self.io, self.limit).await,
        }
    }
}

impl MsgWriter {
    pub async fn send(&mut self, msg: &[u8]) -> Result<()> {
        match self.framing {
            Framing::Sp => sp::write_msg(&mut self.io, msg).await,
            Framing::Ws { mask } => ws::write_msg(&mut self.io, msg, mask).await,
        }
    }

    /// Closes the write side (sends a websocket close frame first).
    pub async fn shutdown(&mut self) {
        use tokio::io::AsyncWriteExt;
        if let Framing::Ws { mask } = self.framing {
            let _ = ws::write_close(&mut self.io, mask).await;
        }
        let _ = self.io.shutdown().await;
    }
}

/// Splits an established stream into message halves.
pub fn split(io: BoxIo, framing: Framing, limit: usize) -> (MsgReader, MsgWriter) {
    let (r, w) = tokio::io::split(io);
    (MsgReader { io: r, framing, limit }, MsgWriter { io: w, framing })
}

/// Dials one channel: TCP, then TLS when the scheme asks for it, then the SP or websocket
/// handshake, all within `timeout`.
pub async fn dial(
    ep: &Endpoint,
    local: SpProto,
    peer: SpProto,
    pin: Option<&tls::TlsPin>,
    timeout: Duration,
    limit: usize,
) -> Result<(MsgReader, MsgWriter)> {
    let addr = ep.socket_addr();
    let work = async {
        let tcp = TcpStream::connect(&addr)
            .await
            .map_err(|source| Error::Connect { addr: addr.clone(), source })?;
        let _ = tcp.set_nodelay(true);
        let mut io: BoxIo = if ep.scheme.is_tls() {
            let pin = pin.ok_or_else(|| {
                Error::TlsConfig(format!(
                    "{ep} is a TLS URL: give the controller's certificate (CA file or SHA-256 fingerprint) to pin"
                ))
            })?;
            Box::new(tls::connect(tcp, &ep.host, pin, &addr).await?)
        } else {
            Box::new(tcp)
        };
        if ep.scheme.is_ws() {
            ws::client_handshake(&mut io, ep, peer, &addr).await?;
            Ok(split(io, Framing::Ws { mask: true }, limit))
        } else {
            sp::handshake(&mut io, local, peer, &addr).await?;
            Ok(split(io, Framing::Sp, limit))
        }
    };
    match tokio::time::timeout(timeout, work).await {
        Ok(r) => r,
        Err(_) => Err(Error::ConnectTimeout { addr: ep.to_string(), after: timeout }),
    }
}
