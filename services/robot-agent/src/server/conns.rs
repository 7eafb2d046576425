//! Bounds on the agent's TCP connections: how many it holds at once, in all and from one peer
//! address, and how long a new one may stay silent before sending its HTTP/2 preface. The
//! per-connection stream cap lives on the HTTP/2 server; this bounds the connections
//! themselves, so a phone on the arm's network cannot hold every socket of the agent, and a
//! peer that connects and never speaks loses its place.

use std::collections::HashMap;
use std::io;
use std::net::{IpAddr, SocketAddr};
use std::pin::Pin;
use std::sync::{Arc, Mutex};
use std::task::{Context, Poll};
use std::time::Duration;

use futures::Stream;
use tokio::io::{AsyncRead, AsyncWrite, ReadBuf};
use tokio::net::{TcpListener, TcpStream};
use tokio::time::Sleep;
use tonic::transport::server::{Connected, TcpConnectInfo};
use tracing::{debug, warn};

/// Bytes of the HTTP/2 client preface (`PRI * HTTP/2.0…`): a connection that has not sent
/// this many within the deadline is closed.
const PREFACE_BYTES: usize = 24;

/// The bounds (`--max-connections`, `--max-connections-per-ip`, `--handshake-timeout-secs`,
/// `--allow-peer`).
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct ConnLimits {
    pub max_total: usize,
    pub max_per_ip: usize,
    pub handshake: Duration,
    /// Peer networks a connection may come from; empty: any. Checked before a connection
    /// takes a place, so peers outside cannot fill the places the service needs.
    pub allow: Vec<PeerNet>,
}

impl Default for ConnLimits {
    fn default() -> Self {
        // One service holds one connection per agent; tools (grpcurl, the CLI) a few more.
        ConnLimits {
            max_total: 64,
            max_per_ip: 16,
            handshake: Duration::from_secs(10),
            allow: Vec::new(),
        }
    }
}

impl ConnLimits {
    fn allows(&self, ip: IpAddr) -> bool {
        let ip = ip.to_canonical();
        self.allow.is_empty() || self.allow.iter().any(|n| n.contains(ip))
    }
}

/// A network as `address/prefix` (`10.0.0.5/32`, `192.168.1.0/24`, `fd00::/64`), or one address.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct PeerNet {
    addr: IpAddr,
    prefix: u8,
}

impl PeerNet {
    pub fn contains(&self, ip: IpAddr) -> bool {
        let keep = |bits: u32, width: u32| {
            if self.prefix == 0 { 0 } else { bits & (u32::MAX << (width - u32::from(self.prefix))) }
        };
        match (self.addr, ip) {
            (IpAddr::V4(net), IpAddr::V4(ip)) => {
                keep(u32::from(net), 32) == keep(u32::from(ip), 32)
            }
            (IpAddr::V6(net), IpAddr::V6(ip)) => {
                let mask =
                    if self.prefix == 0 { 0 } else { u128::MAX << (128 - u32::from(self.prefix)) };
                u128::from(net) & mask == u128::from(ip) & mask
            }
            _ => false,
        }
    }
}

impl std::str::FromStr for PeerNet {
    type Err = String;

    fn from_str(s: &str) -> Result<Self, String> {
        let (addr, prefix) = match s.split_once('/') {
            Some((a, p)) => (a, Some(p)),
            None => (s, None),
        };
        let addr: IpAddr = addr
            .trim()
            .parse()
            .map_err(|_| format!("{s:?} is not an address or address/prefix"))?;
        let addr = addr.to_canonical();
        let width = if addr.is_ipv4() { 32 } else { 128 };
        let prefix = match prefix {
            None => width,
            Some(p) => p
                .trim()
                .parse::<u8>()
                .ok()
                .filter(|p| *p <= width)
                .ok_or_else(|| format!("{s:?}: the prefix must be 0 to {width}"))?,
        };
        Ok(PeerNet { addr, prefix })
    }
}

#[derive(Debug, Default)]
struct Counts {
    total: usize,
    per_ip: HashMap<IpAddr, usize>,
}

/// One open connection's place in the counts, given back when the connection is dropped.
#[derive(Debug)]
struct Slot {
    counts: Arc<Mutex<Counts>>,
    ip: IpAddr,
}

impl Drop for Slot {
    fn drop(&mut self) {
        let mut c = self.counts.lock().unwrap_or_else(|e| e.into_inner());
        c.total -= 1;
        if let Some(n) = c.per_ip.get_mut(&self.ip) {
            *n -= 1;
            if *n == 0 {
                c.per_ip.remove(&self.ip);
            }
        }
    }
}

fn take(counts: &Arc<Mutex<Counts>>, ip: IpAddr, limits: &ConnLimits) -> Option<Slot> {
    let mut c = counts.lock().unwrap_or_else(|e| e.into_inner());
    let from_ip = c.per_ip.get(&ip).copied().unwrap_or(0);
    if c.total >= limits.max_total || from_ip >= limits.max_per_ip {
        return None;
    }
    c.total += 1;
    *c.per_ip.entry(ip).or_insert(0) += 1;
    Some(Slot { counts: counts.clone(), ip })
}

/// An accepted connection holding its place; reads fail with `TimedOut` when the preface
/// does not arrive in time.
#[derive(Debug)]
pub struct CappedStream {
    inner: TcpStream,
    _slot: Slot,
    /// Until the preface is in: its deadline, and how many bytes came so far.
    handshake: Option<(Pin<Box<Sleep>>, usize)>,
}

impl AsyncRead for CappedStream {
    fn poll_read(
        self: Pin<&mut Self>,
        cx: &mut Context<'_>,
        buf: &mut ReadBuf<'_>,
    ) -> Poll<io::Result<()>> {
        let this = self.get_mut();
        let before = buf.filled().len();
        match Pin::new(&mut this.inner).poll_read(cx, buf) {
            Poll::Ready(r) => {
                if let Some((_, seen)) = &mut this.handshake {
                    *seen += buf.filled().len() - before;
                    if *seen >= PREFACE_BYTES {
                        this.handshake = None;
                    }
                }
                Poll::Ready(r)
            }
            Poll::Pending => {
                if let Some((deadline, _)) = &mut this.handshake
                    && deadline.as_mut().poll(cx).is_ready()
                {
                    return Poll::Ready(Err(io::Error::new(
                        io::ErrorKind::TimedOut,
                        "no HTTP/2 preface in time",
                    )));
                }
                Poll::Pending
            }
        }
    }
}

impl AsyncWrite for CappedStream {
    fn poll_write(
        self: Pin<&mut Self>,
        cx: &mut Context<'_>,
        buf: &[u8],
    ) -> Poll<io::Result<usize>> {
        Pin::new(&mut self.get_mut().inner).poll_write(cx, buf)
    }

    fn poll_flush(self: Pin<&mut Self>, cx: &mut Context<'_>) -> Poll<io::Result<()>> {
        Pin::new(&mut self.get_mut().inner).poll_flush(cx)
    }

    fn poll_shutdown(self: Pin<&mut Self>, cx: &mut Context<'_>) -> Poll<io::Result<()>> {
        Pin::new(&mut self.get_mut().inner).poll_shutdown(cx)
    }

    fn poll_write_vectored(
        self: Pin<&mut Self>,
        cx: &mut Context<'_>,
        bufs: &[io::IoSlice<'_>],
    ) -> Poll<io::Result<usize>> {
        Pin::new(&mut self.get_mut().inner).poll_write_vectored(cx, bufs)
    }

    fn is_write_vectored(&self) -> bool {
        self.inner.is_write_vectored()
    }
}

impl Connected for CappedStream {
    type ConnectInfo = TcpConnectInfo;

    fn connect_info(&self) -> TcpConnectInfo {
        self.inner.connect_info()
    }
}

/// The connections of `listener` within `limits`: one over a bound is closed at once (the
/// peer sees a reset, not a hang) and accepting goes on. Accept errors (out of descriptors)
/// back off instead of ending the server.
pub fn incoming(
    listener: TcpListener,
    limits: ConnLimits,
) -> impl Stream<Item = Result<CappedStream, io::Error>> + Send + 'static {
    let counts = Arc::new(Mutex::new(Counts::default()));
    futures::stream::unfold((listener, counts), move |(listener, counts)| {
        let limits = limits.clone();
        async move {
            loop {
                let (stream, peer): (TcpStream, SocketAddr) = match listener.accept().await {
                    Ok(c) => c,
                    Err(e) => {
                        warn!(error = %e, "accept failed");
                        tokio::time::sleep(Duration::from_millis(50)).await;
                        continue;
                    }
                };
                if !limits.allows(peer.ip()) {
                    debug!(peer = %peer, "connection refused: not from an allowed network");
                    drop(stream);
                    continue;
                }
                let Some(slot) = take(&counts, peer.ip(), &limits) else {
                    debug!(peer = %peer, "connection refused: too many open");
                    drop(stream);
                    continue;
                };
                let _ = stream.set_nodelay(true);
                let handshake = Some((Box::pin(tokio::time::sleep(limits.handshake)), 0));
                let conn = CappedStream { inner: stream, _slot: slot, handshake };
                return Some((Ok(conn), (listener, counts)));
            }
        }
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn only_peers_of_the_allowed_networks_get_in() {
        let net = |s: &str| s.parse::<PeerNet>().unwrap();
        let limits = ConnLimits {
            allow: vec![net("192.168.10.0/24"), net("10.0.0.5"), net("fd00:1::/64")],
            ..ConnLimits::default()
        };
        for ok in ["192.168.10.1", "192.168.10.254", "10.0.0.5", "::ffff:10.0.0.5", "fd00:1::9"] {
            assert!(limits.allows(ok.parse().unwrap()), "{ok}");
        }
        for no in ["192.168.11.1", "10.0.0.6", "127.0.0.1", "fd00:2::1", "::1"] {
            assert!(!limits.allows(no.parse().unwrap()), "{no}");
        }
        assert!(ConnLimits::default().allows("203.0.113.9".parse().unwrap()), "empty: any");
        assert!(net("0.0.0.0/0").contains("203.0.113.9".parse().unwrap()));
        for bad in ["10.0.0.0/33", "fd00::/129", "host", "10.0.0.0/x", ""] {
            assert!(bad.parse::<PeerNet>().is_err(), "{bad}");
        }
    }

    #[test]
    fn slots_count_in_all_and_per_address_and_come_back_on_drop() {
        let counts = Arc::new(Mutex::new(Counts::default()));
        let limits = ConnLimits { max_total: 3, max_per_ip: 2, ..ConnLimits::default() };
        let a: IpAddr = [10, 0, 0, 1].into();
        let b: IpAddr = [10, 0, 0, 2].into();
        let a1 = take(&counts, a, &limits).unwrap();
        let _a2 = take(&counts, a, &limits).unwrap();
        assert!(take(&counts, a, &limits).is_none(), "third from one address");
        let _b1 = take(&counts, b, &limits).unwrap();
        assert!(take(&counts, b, &limits).is_none(), "fourth in all");
        drop(a1);
        let _b2 = take(&counts, b, &limits).expect("a place was given back");
        assert_eq!(counts.lock().unwrap().total, 3);
        assert_eq!(counts.lock().unwrap().per_ip.get(&a), Some(&1));
    }
}
