//! The controller side of the transports, for mock controllers and test peers: listeners for
//! rep0 and pub0 over tcp, ws and their TLS forms, and the req0 backtrace header.

use crate::error::{Error, Result};
use crate::transport::{self, BoxIo, Framing, MsgReader, MsgWriter, SpProto};
use crate::url::Scheme;
use std::net::SocketAddr;
use std::sync::Arc;
use std::time::Duration;
use tokio::net::{TcpListener, TcpStream};

/// A listening endpoint that hands out handshaken message connections.
pub struct Listener {
    tcp: TcpListener,
    scheme: Scheme,
    tls: Option<tokio_rustls::TlsAcceptor>,
    local: SpProto,
    peer: SpProto,
    limit: usize,
}

impl std::fmt::Debug for Listener {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Listener")
            .field("addr", &self.tcp.local_addr().ok())
            .field("scheme", &self.scheme)
            .field("local", &self.local)
            .finish()
    }
}

/// An accepted TCP connection whose handshake has not run yet.
pub struct Incoming {
    stream: TcpStream,
    pub peer_addr: SocketAddr,
    scheme: Scheme,
    tls: Option<tokio_rustls::TlsAcceptor>,
    local: SpProto,
    peer: SpProto,
    limit: usize,
}

impl Listener {
    /// Binds `addr`; `tls` is required for TLS schemes.
    pub async fn bind(
        addr: &str,
        scheme: Scheme,
        tls: Option<Arc<rustls::ServerConfig>>,
        local: SpProto,
        peer: SpProto,
    ) -> Result<Self> {
        if scheme.is_tls() && tls.is_none() {
            return Err(Error::TlsConfig(format!(
                "{} needs a server certificate",
                scheme.as_str()
            )));
        }
        let tcp = TcpListener::bind(addr)
            .await
            .map_err(|source| Error::Connect { addr: addr.to_string(), source })?;
        Ok(Self {
            tcp,
            scheme,
            tls: if scheme.is_tls() { tls.map(tokio_rustls::TlsAcceptor::from) } else { None },
            local,
            peer,
            limit: 64 << 20,
        })
    }

    pub fn local_addr(&self) -> SocketAddr {
        self.tcp.local_addr().expect("bound listener has an address")
    }

    pub async fn accept(&self) -> Result<Incoming> {
        let (stream, peer_addr) = self.tcp.accept().await?;
        let _ = stream.set_nodelay(true);
        Ok(Incoming {
            stream,
            peer_addr,
            scheme: self.scheme,
            tls: self.tls.clone(),
            local: self.local,
            peer: self.peer,
            limit: self.limit,
        })
    }
}

impl Incoming {
    /// TLS (if any) and the SP or websocket handshake, bounded by `timeout`.
    pub async fn handshake(self, timeout: Duration) -> Result<(MsgReader, MsgWriter)> {
        let addr = self.peer_addr.to_string();
        let work = async {
            let mut io: BoxIo = match &self.tls {
                Some(acc) => Box::new(
                    acc.accept(self.stream)
                        .await
                        .map_err(|e| Error::Tls { addr: addr.clone(), reason: e.to_string() })?,
                ),
                None => Box::new(self.stream),
            };
            if self.scheme.is_ws() {
                transport::ws::server_handshake(&mut io, self.local, &addr).await?;
                Ok(transport::split(io, Framing::Ws { mask: false }, self.limit))
            } else {
                transport::sp::handshake(&mut io, self.local, self.peer, &addr).await?;
                Ok(transport::split(io, Framing::Sp, self.limit))
            }
        };
        match tokio::time::timeout(timeout, work).await {
            Ok(r) => r,
            Err(_) => Err(Error::ConnectTimeout { addr, after: timeout }),
        }
    }
}

/// Splits a request received by rep0 into its backtrace (to echo in front of the reply) and
/// the framed message. The backtrace ends with the first 32-bit word with the high bit set.
pub fn split_backtrace(msg: &[u8]) -> Result<(&[u8], &[u8])> {
    let mut at = 0;
    for _ in 0..8 {
        if msg.len() < at + 4 {
            break;
        }
        let last = msg[at] & 0x80 != 0;
        at += 4;
        if last {
            return Ok((&msg[..at], &msg[at..]));
        }
    }
    Err(Error::Protocol("request without an SP request id".into()))
}

/// A self-signed server configuration for `names`; returns it with the certificate's DER.
pub fn self_signed_config(
    cert_der: Vec<u8>,
    key_der: Vec<u8>,
) -> Result<Arc<rustls::ServerConfig>> {
    let provider = crate::transport::tls::provider();
    let cert = rustls::pki_types::CertificateDer::from(cert_der);
    let key = rustls::pki_types::PrivateKeyDer::Pkcs8(rustls::pki_types::PrivatePkcs8KeyDer::from(
        key_der,
    ));
    let cfg = rustls::ServerConfig::builder_with_provider(provider)
        .with_safe_default_protocol_versions()
        .map_err(|e| Error::TlsConfig(e.to_string()))?
        .with_no_client_auth()
        .with_single_cert(vec![cert], key)
        .map_err(|e| Error::TlsConfig(e.to_string()))?;
    Ok(Arc::new(cfg))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn backtrace_split() {
        let (h, b) = split_backtrace(&[0xed, 0x4a, 0x82, 0x50, 1, 2]).unwrap();
        assert_eq!((h.len(), b), (4, &[1u8, 2][..]));
        let (h, _) = split_backtrace(&[0, 0, 0, 1, 0x80, 0, 0, 2]).unwrap();
        assert_eq!(h.len(), 8);
        assert!(split_backtrace(&[0, 0, 0, 1]).is_err());
    }
}
