//! How the service reaches an agent: the host name is resolved at every new connection (a
//! health poll or a dispatch that finds the old connection gone), and for robots registered
//! over the API every resolved address must lie in the allowed networks, checked again at
//! that moment. A name that passed at registration and later resolves elsewhere (DNS
//! rebinding) reaches nothing. Resolution is a trait so tests can answer differently per call.

use std::io;
use std::net::SocketAddr;
use std::sync::Arc;
use std::time::Duration;

use hyper_util::rt::TokioIo;
use tokio::net::TcpStream;

use crate::config::Network;

/// Host name (or literal address) and port → addresses.
#[async_trait::async_trait]
pub trait Resolve: Send + Sync + std::fmt::Debug {
    async fn resolve(&self, host: &str, port: u16) -> io::Result<Vec<SocketAddr>>;
}

/// The system resolver (`getaddrinfo` through tokio).
#[derive(Debug, Default)]
pub struct SystemResolver;

#[async_trait::async_trait]
impl Resolve for SystemResolver {
    async fn resolve(&self, host: &str, port: u16) -> io::Result<Vec<SocketAddr>> {
        Ok(tokio::net::lookup_host((host, port)).await?.collect())
    }
}

/// Why a destination is refused, for the log (callers of the API get a generic answer).
#[derive(Debug, thiserror::Error)]
pub enum DialError {
    #[error("no host:port in {0:?}")]
    NoHostPort(String),
    #[error("{host}: {source}")]
    Lookup { host: String, source: io::Error },
    #[error("{0}: lookup timed out")]
    LookupTimeout(String),
    #[error("{0} resolves to nothing")]
    Nothing(String),
    #[error("{host} is {ip} (outside --robot-network)")]
    Outside { host: String, ip: std::net::IpAddr },
}

/// `http(s)://host:port[/…]` → (host, port), brackets of an IPv6 host removed.
pub fn host_port(address: &str) -> Option<(&str, u16)> {
    let rest = address.split_once("://").map(|(_, r)| r).unwrap_or(address);
    let rest = rest.split('/').next().unwrap_or(rest);
    let (host, port) = rest.rsplit_once(':')?;
    let host = host.strip_prefix('[').and_then(|h| h.strip_suffix(']')).unwrap_or(host);
    if host.is_empty() {
        return None;
    }
    Some((host, port.parse().ok()?))
}

/// Resolution and, when `allowed` is set, the network check; shared by the fleet's clients.
#[derive(Debug, Clone)]
pub struct Dialer {
    resolver: Arc<dyn Resolve>,
    /// `None`: anywhere (robots the operator named with `--robot`).
    allowed: Option<Arc<Vec<Network>>>,
    timeout: Duration,
}

impl Dialer {
    pub fn new(
        resolver: Arc<dyn Resolve>,
        allowed: Option<Arc<Vec<Network>>>,
        timeout: Duration,
    ) -> Self {
        Dialer { resolver, allowed, timeout }
    }

    /// Every address of `address`, all inside the allowed networks (when there are any).
    pub async fn addresses(&self, address: &str) -> Result<Vec<SocketAddr>, DialError> {
        let (host, port) =
            host_port(address).ok_or_else(|| DialError::NoHostPort(address.to_string()))?;
        let addrs =
            match tokio::time::timeout(self.timeout, self.resolver.resolve(host, port)).await {
                Ok(Ok(a)) => a,
                Ok(Err(source)) => return Err(DialError::Lookup { host: host.into(), source }),
                Err(_) => return Err(DialError::LookupTimeout(host.into())),
            };
        if addrs.is_empty() {
            return Err(DialError::Nothing(host.into()));
        }
        if let Some(nets) = &self.allowed
            && let Some(bad) = addrs.iter().find(|a| !nets.iter().any(|n| n.contains(a.ip())))
        {
            return Err(DialError::Outside { host: host.into(), ip: bad.ip() });
        }
        Ok(addrs)
    }

    /// A TCP connection to `address`: resolved and checked now, then each address tried in
    /// turn within the timeout.
    pub async fn connect(&self, address: &str) -> io::Result<TokioIo<TcpStream>> {
        let addrs = self.addresses(address).await.map_err(|e| {
            tracing::warn!(error = %e, "robot connection refused");
            io::Error::new(io::ErrorKind::PermissionDenied, e.to_string())
        })?;
        let mut last = None;
        for a in addrs {
            match tokio::time::timeout(self.timeout, TcpStream::connect(a)).await {
                Ok(Ok(s)) => {
                    let _ = s.set_nodelay(true);
                    return Ok(TokioIo::new(s));
                }
                Ok(Err(e)) => last = Some(e),
                Err(_) => last = Some(io::Error::new(io::ErrorKind::TimedOut, "connect timed out")),
            }
        }
        Err(last.unwrap_or_else(|| io::Error::other("no address")))
    }
}

#[cfg(test)]
mod tests {
    use super::host_port;

    #[test]
    fn host_and_port_of_every_address_form() {
        assert_eq!(host_port("http://arm.local:50051"), Some(("arm.local", 50051)));
        assert_eq!(host_port("https://[::1]:7/"), Some(("::1", 7)));
        assert_eq!(host_port("10.0.0.2:50051"), Some(("10.0.0.2", 50051)));
        assert_eq!(host_port("http://:50051"), None);
        assert_eq!(host_port("http://arm"), None);
    }
}
