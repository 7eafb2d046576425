//! The Motorcortex URL forms: `scheme://host:REQ:SUB` and `scheme://host[/path]`.

use crate::error::{Error, Result};

/// Transport scheme of a channel.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Scheme {
    Tcp,
    Ws,
    TlsTcp,
    Wss,
}

impl Scheme {
    pub fn is_tls(self) -> bool {
        matches!(self, Scheme::TlsTcp | Scheme::Wss)
    }
    pub fn is_ws(self) -> bool {
        matches!(self, Scheme::Ws | Scheme::Wss)
    }
    pub fn as_str(self) -> &'static str {
        match self {
            Scheme::Tcp => "tcp",
            Scheme::Ws => "ws",
            Scheme::TlsTcp => "tls+tcp",
            Scheme::Wss => "wss",
        }
    }
    fn default_port(self) -> Option<u16> {
        match self {
            Scheme::Ws => Some(80),
            Scheme::Wss => Some(443),
            Scheme::Tcp | Scheme::TlsTcp => None,
        }
    }
}

/// One dialable channel.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Endpoint {
    pub scheme: Scheme,
    /// Host as written, without IPv6 brackets.
    pub host: String,
    pub port: u16,
    /// HTTP request target for websocket schemes; empty when the URL had no path (what NNG sends).
    pub path: String,
}

impl Endpoint {
    /// `host:port` for the socket dial (IPv6 in brackets).
    pub fn socket_addr(&self) -> String {
        if self.host.contains(':') {
            format!("[{}]:{}", self.host, self.port)
        } else {
            format!("{}:{}", self.host, self.port)
        }
    }
}

impl std::fmt::Display for Endpoint {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "{}://{}{}", self.scheme.as_str(), self.socket_addr(), self.path)
    }
}

/// The request and data channel of one controller URL.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Endpoints {
    pub request: Endpoint,
    pub data: Endpoint,
}

impl Endpoints {
    /// Parses `scheme://host:REQ:SUB` (request port first) or `scheme://host` (paths
    /// `/mcx_req` and `/mcx_sub` on the scheme's default port). A single port is ambiguous
    /// and refused.
    pub fn parse(url: &str) -> Result<Self> {
        let bad = |reason| Error::InvalidUrl { url: url.to_string(), reason };
        if url.len() > 2048 {
            return Err(bad("longer than 2048 bytes"));
        }
        let (scheme, rest) = url.split_once("://").ok_or(bad("missing scheme://"))?;
        let scheme = match scheme {
            "tcp" => Scheme::Tcp,
            "ws" => Scheme::Ws,
            "tls+tcp" => Scheme::TlsTcp,
            "wss" => Scheme::Wss,
            _ => return Err(bad("scheme must be tcp, ws, tls+tcp or wss")),
        };
        let (authority, path) = match rest.find('/') {
            Some(i) => (&rest[..i], &rest[i..]),
            None => (rest, ""),
        };
        let (host, ports) = if let Some(after) = authority.strip_prefix('[') {
            let end = after.find(']').ok_or(bad("unclosed IPv6 bracket"))?;
            (&after[..end], &after[end + 1..])
        } else {
            match authority.find(':') {
                Some(i) => (&authority[..i], &authority[i..]),
                None => (authority, ""),
            }
        };
        if host.is_empty() {
            return Err(bad("empty host"));
        }
        let ports: Vec<&str> = ports.split(':').skip(1).collect();
        let parse_port =
            |p: &str| p.parse::<u16>().map_err(|_| bad("port is not a number 0..65535"));
        let host = host.to_string();
        match ports.len() {
            2 => {
                let (req, sub) = (parse_port(ports[0])?, parse_port(ports[1])?);
                let mk =
                    |port| Endpoint { scheme, host: host.clone(), port, path: path.to_string() };
                Ok(Self { request: mk(req), data: mk(sub) })
            }
            0 => {
                if !path.is_empty() && path != "/" {
                    return Err(bad("a URL without ports may not have a path"));
                }
                let port =
                    scheme.default_port().ok_or(bad("tcp schemes need explicit REQ:SUB ports"))?;
                let mk =
                    |p: &str| Endpoint { scheme, host: host.clone(), port, path: p.to_string() };
                Ok(Self { request: mk("/mcx_req"), data: mk("/mcx_sub") })
            }
            _ => Err(bad("give both ports, host:REQ_PORT:SUB_PORT")),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn two_ports_request_first() {
        let e = Endpoints::parse("wss://192.168.2.100:5568:5567").unwrap();
        assert_eq!(e.request.port, 5568);
        assert_eq!(e.data.port, 5567);
        assert_eq!(e.request.scheme, Scheme::Wss);
        assert_eq!(e.request.path, "");
        assert_eq!(e.data.to_string(), "wss://192.168.2.100:5567");
    }

    #[test]
    fn ipv6_and_no_port_forms() {
        let e = Endpoints::parse("tcp://[::1]:1:2").unwrap();
        assert_eq!(e.request.socket_addr(), "[::1]:1");
        let e = Endpoints::parse("wss://robot.local").unwrap();
        assert_eq!((e.request.port, e.request.path.as_str()), (443, "/mcx_req"));
        assert_eq!(e.data.path, "/mcx_sub");
    }

    #[test]
    fn bad_forms_are_refused() {
        for url in
            ["wss://h:5568", "tcp://h", "http://h:1:2", "ws://:1:2", "ws://h:1:x", "ws://h:1:2:3"]
        {
            assert!(Endpoints::parse(url).is_err(), "{url}");
        }
    }
}
