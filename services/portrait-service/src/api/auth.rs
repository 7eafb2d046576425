//! Bearer API keys for clients, an admin key for the fleet, and per-client rate limits.

use std::net::{IpAddr, Ipv6Addr, SocketAddr};

use axum::extract::{ConnectInfo, Request, State};
use axum::middleware::Next;
use axum::response::Response;
use http::header::{AUTHORIZATION, HOST, ORIGIN};

use super::ApiError;
use super::ApiState;
use crate::config::Network;

/// Who is calling: the identity jobs, idempotency keys and rate limits are scoped to.
#[derive(Debug, Clone)]
pub struct Client {
    /// `key:<first 16 hex digits of the key's SHA-256>` (stable when keys are reordered or
    /// added), `admin`, or `public` when keys are off.
    pub id: String,
    /// Rate-limit key: the client id, or the peer IP when nobody presents a key.
    pub bucket: String,
}

impl Client {
    pub fn is_admin(&self) -> bool {
        self.id == "admin"
    }

    /// Whether this client may see and change a job owned by `owner`.
    pub fn owns(&self, owner: &str) -> bool {
        self.is_admin() || self.id == owner
    }
}

/// Marks a request from this machine's own tools or pages when no admin key is configured:
/// the operator the keyless fleet answers, who may also list every job (the operator page's
/// failures), which a visitor with keys off may not.
#[derive(Debug, Clone, Copy)]
pub struct LocalOperator;

fn key_identity(key: &str) -> String {
    use sha2::Digest;
    let d = sha2::Sha256::digest(key.as_bytes());
    let hex: String = d.iter().take(8).map(|b| format!("{b:02x}")).collect();
    format!("key:{hex}")
}

fn bearer(req: &Request) -> Option<&str> {
    let v = req.headers().get(AUTHORIZATION)?.to_str().ok()?;
    let (scheme, token) = v.split_once(' ')?;
    scheme.eq_ignore_ascii_case("bearer").then_some(token.trim())
}

/// Constant-time comparison, so a key cannot be guessed byte by byte from timings.
fn same(a: &str, b: &str) -> bool {
    let (a, b) = (a.as_bytes(), b.as_bytes());
    if a.len() != b.len() {
        return false;
    }
    a.iter().zip(b).fold(0u8, |acc, (x, y)| acc | (x ^ y)) == 0
}

/// The client a request is counted by: its connection's peer, or, when the peer is a
/// trusted reverse proxy, the client that proxy names in `X-Forwarded-For`.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Caller {
    pub ip: IpAddr,
    /// The request came through a trusted proxy, so it is never this machine's own tool,
    /// even when the proxy runs here or names no client.
    pub via_proxy: bool,
}

impl Caller {
    /// Reads the client behind a trusted proxy from `X-Forwarded-For` (every such header, in
    /// order): the right-most address that is not itself a trusted proxy, since each proxy
    /// appends the peer it saw and only the entries the trusted ones appended can be believed.
    /// An entry that is not an address ends the walk at the nearest proxy's.
    pub fn of(peer: IpAddr, headers: &http::HeaderMap, trusted: &[Network]) -> Caller {
        let is_trusted = |ip: IpAddr| trusted.iter().any(|n| n.contains(ip));
        if !is_trusted(peer) {
            return Caller { ip: peer, via_proxy: false };
        }
        let mut ip = peer;
        let entries: Vec<&str> = headers
            .get_all("x-forwarded-for")
            .iter()
            .filter_map(|v| v.to_str().ok())
            .flat_map(|v| v.split(','))
            .collect();
        for entry in entries.iter().rev() {
            // Some proxies write the port too (`192.0.2.7:5100`, `[2001:db8::7]:5100`).
            let entry = entry.trim();
            let hop =
                entry.parse::<IpAddr>().or_else(|_| entry.parse::<SocketAddr>().map(|a| a.ip()));
            match hop {
                Ok(hop) => {
                    ip = hop;
                    if !is_trusted(hop) {
                        break;
                    }
                }
                Err(_) => break,
            }
        }
        Caller { ip, via_proxy: true }
    }
}

/// The caller of an HTTP request that came over a socket (in-process requests carry none).
fn caller(req: &Request) -> Option<Caller> {
    req.extensions().get::<Caller>().copied().or_else(|| {
        req.extensions()
            .get::<ConnectInfo<SocketAddr>>()
            .map(|c| Caller { ip: c.0.ip(), via_proxy: false })
    })
}

/// Whether the caller connects from this machine (in-process requests carry no peer).
fn from_loopback(req: &Request) -> bool {
    caller(req).is_none_or(|c| c.ip.is_loopback() && !c.via_proxy)
}

/// Whether a host name or address (a `Host` header's, without the port) may name this
/// machine: a loopback address, `localhost`, or a name without a dot (an alias in the hosts
/// file). A name with a dot may be a public one that its owner points at 127.0.0.1.
fn loopback_host(host: &str) -> bool {
    let host = host.trim_start_matches('[').trim_end_matches(']').to_ascii_lowercase();
    match host.parse::<IpAddr>() {
        Ok(ip) => ip.is_loopback(),
        Err(_) => host == "localhost" || host.ends_with(".localhost") || !host.contains('.'),
    }
}

/// `host[:port]` without the port (an IPv6 literal keeps its brackets off).
fn host_of(authority: &str) -> &str {
    match authority.strip_prefix('[') {
        Some(rest) => rest.split(']').next().unwrap_or(rest),
        None => authority.rsplit_once(':').map_or(authority, |(h, _)| h),
    }
}

/// Why a request from a loopback address is not one of this machine's own tools or the
/// service's own pages, if it is not. A browser on this machine showing another site's page
/// sends that page's requests from 127.0.0.1 too: it names the page in `Origin` (on every
/// request that is not a plain navigation) and in `Sec-Fetch-Site`; and a site that points
/// its own host name at 127.0.0.1 (DNS rebinding) has its name in `Host`.
fn foreign_caller(req: &Request) -> Option<String> {
    // A reverse proxy on this machine that is not named by --trusted-proxy: its visitors
    // would all look local. This machine's own tools send no forwarding headers.
    for name in ["x-forwarded-for", "x-real-ip", "forwarded"] {
        if req.headers().contains_key(name) {
            return Some(format!(
                "it came through a proxy ({name}); name the proxy with --trusted-proxy"
            ));
        }
    }
    let host = req
        .headers()
        .get(HOST)
        .and_then(|v| v.to_str().ok())
        .map(str::to_string)
        .or_else(|| req.uri().authority().map(|a| a.to_string()));
    if let Some(h) = &host
        && !loopback_host(host_of(h))
    {
        return Some(format!("it was addressed to {h}, not to this machine by name"));
    }
    if let Some(origin) = req.headers().get(ORIGIN) {
        let origin = origin.to_str().unwrap_or("");
        let own = host.as_deref().is_some_and(|h| {
            origin.split_once("://").is_some_and(|(scheme, authority)| {
                matches!(scheme, "http" | "https") && authority.eq_ignore_ascii_case(h)
            })
        });
        if !own {
            return Some(format!("it came from a page of {origin}"));
        }
    }
    match req.headers().get("sec-fetch-site").and_then(|v| v.to_str().ok()) {
        Some(site @ ("cross-site" | "same-site")) => {
            Some(format!("it came from another site's page (Sec-Fetch-Site: {site})"))
        }
        _ => None,
    }
}

/// The address a client is counted by: IPv4 as it is (also when mapped into IPv6), IPv6 by
/// its /64, since one host is given a whole /64 and may send from any address in it.
pub fn client_net(ip: IpAddr) -> IpAddr {
    match ip {
        IpAddr::V4(v4) => IpAddr::V4(v4),
        IpAddr::V6(v6) => match v6.to_ipv4_mapped() {
            Some(v4) => IpAddr::V4(v4),
            None => {
                let s = v6.segments();
                IpAddr::V6(Ipv6Addr::new(s[0], s[1], s[2], s[3], 0, 0, 0, 0))
            }
        },
    }
}

/// The caller's address as the rate limits count it (`ip:…`).
pub fn peer(req: &Request) -> String {
    caller(req)
        .map(|c| format!("ip:{}", client_net(c.ip)))
        .unwrap_or_else(|| "ip:local".to_string())
}

/// Who presents which key, with wrong keys counted per address: once an address has used up
/// its allowance of wrong keys it is answered 429 whatever key it sends, so that a right guess
/// cannot be told from a wrong one until the allowance refills.
fn identify(state: &ApiState, req: &Request) -> Result<Option<Client>, ApiError> {
    if bearer(req).is_none() {
        // No key, no guess: the public path costs nothing more.
        return Ok(None);
    }
    let failures = &state.limits.auth_failures;
    let net = peer(req);
    if let Err(wait) = failures.peek(&net) {
        return Err(wrong_keys(wait));
    }
    let found = identify_key(state, req);
    if found.is_err() {
        match failures.check(&net) {
            Ok(()) if failures.peek(&net).is_err() => tracing::warn!(
                peer = %net,
                "wrong API keys from one address: its further keys are refused for a while"
            ),
            Ok(()) => tracing::debug!(peer = %net, "wrong API key"),
            Err(wait) => return Err(wrong_keys(wait)),
        }
    }
    found
}

fn wrong_keys(wait_s: u64) -> ApiError {
    let mut e = ApiError::new(
        crate::model::ErrorCode::RateLimited,
        format!("Too many wrong API keys from your address; please try again in {wait_s} s."),
    );
    e.retry_after = Some(wait_s);
    e
}

fn identify_key(state: &ApiState, req: &Request) -> Result<Option<Client>, ApiError> {
    let cfg = &state.config;
    let Some(token) = bearer(req) else {
        return Ok(None);
    };
    if let Some(admin) = &cfg.admin_key
        && same(token, admin)
    {
        return Ok(Some(Client { id: "admin".into(), bucket: "admin".into() }));
    }
    if let Some(k) = cfg.api_keys.iter().find(|k| same(token, k)) {
        let id = key_identity(k);
        return Ok(Some(Client { bucket: id.clone(), id }));
    }
    if cfg.api_keys.is_empty() && cfg.admin_key.is_none() {
        // Auth is off: a stray header is not an error.
        return Ok(None);
    }
    Err(ApiError::unauthorized("The API key is not valid."))
}

/// Client endpoints: a valid key when keys are configured; rate limits always.
pub async fn client_auth(
    State(state): State<ApiState>,
    mut req: Request,
    next: Next,
) -> Result<Response, ApiError> {
    let client = match identify(&state, &req)? {
        Some(c) => c,
        None if state.config.api_keys.is_empty() => {
            Client { id: "public".into(), bucket: peer(&req) }
        }
        None => {
            return Err(ApiError::unauthorized(
                "An API key is required (Authorization: Bearer …).",
            ));
        }
    };
    if state.config.admin_key.is_none() && from_loopback(&req) && foreign_caller(&req).is_none() {
        req.extensions_mut().insert(LocalOperator);
    }
    let upload = req.method() == http::Method::POST && req.uri().path() == "/v1/jobs";
    let limiter = if upload { &state.limits.upload } else { &state.limits.read };
    if let Err(wait) = limiter.check(&client.bucket) {
        return Err(ApiError::rate_limited(wait));
    }
    req.extensions_mut().insert(client);
    Ok(next.run(req).await)
}

/// Fleet endpoints: the admin key when one is configured; without one only callers on this
/// machine (or anyone, with `insecure_open_fleet`). Client API keys never open them.
pub async fn admin_auth(
    State(state): State<ApiState>,
    mut req: Request,
    next: Next,
) -> Result<Response, ApiError> {
    if state.config.admin_key.is_none() {
        if state.config.insecure_open_fleet {
            return Ok(next.run(req).await);
        }
        if from_loopback(&req) {
            if let Some(why) = foreign_caller(&req) {
                tracing::warn!(%why, "keyless fleet call from this machine refused");
                return Err(ApiError::forbidden(format!(
                    "Without an admin key the fleet endpoints answer only this machine's own \
                     tools and this service's own pages, and {why}. Set --admin-key to use \
                     them from elsewhere."
                )));
            }
            return Ok(next.run(req).await);
        }
        return Err(ApiError::forbidden(
            "The fleet endpoints need the admin key, and none is configured.",
        ));
    }
    match identify(&state, &req)? {
        Some(c) if c.is_admin() => {
            req.extensions_mut().insert(c);
            Ok(next.run(req).await)
        }
        Some(_) => Err(ApiError::forbidden("The fleet endpoints need the admin key.")),
        None => Err(ApiError::unauthorized("The admin key is required (Authorization: Bearer …).")),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn an_ipv6_client_is_counted_by_its_64_and_a_mapped_ipv4_as_itself() {
        let a: IpAddr = "2001:db8:1:2:aaaa::1".parse().unwrap();
        let b: IpAddr = "2001:db8:1:2:ffff:1:2:3".parse().unwrap();
        let other: IpAddr = "2001:db8:1:3::1".parse().unwrap();
        assert_eq!(client_net(a), client_net(b), "one host's /64");
        assert_ne!(client_net(a), client_net(other));
        let mapped: IpAddr = "::ffff:192.0.2.7".parse().unwrap();
        assert_eq!(client_net(mapped), "192.0.2.7".parse::<IpAddr>().unwrap());
        assert_eq!(
            client_net("192.0.2.7".parse().unwrap()),
            "192.0.2.7".parse::<IpAddr>().unwrap()
        );
    }

    fn forwarded(entries: &[&str]) -> http::HeaderMap {
        let mut h = http::HeaderMap::new();
        for e in entries {
            h.append("x-forwarded-for", e.parse().unwrap());
        }
        h
    }

    fn ip(s: &str) -> IpAddr {
        s.parse().unwrap()
    }

    #[test]
    fn the_client_behind_a_trusted_proxy_is_the_right_most_untrusted_forwarded_address() {
        let proxies =
            vec![Network::parse("127.0.0.1/32").unwrap(), Network::parse("10.9.0.0/16").unwrap()];
        let at = |peer: &str, h: &[&str]| Caller::of(ip(peer), &forwarded(h), &proxies);
        // A peer that is not a trusted proxy is the caller, whatever it claims.
        assert_eq!(
            at("192.0.2.7", &["198.51.100.1"]),
            Caller { ip: ip("192.0.2.7"), via_proxy: false }
        );
        // One proxy: the address it appended; what the client wrote before it is not believed.
        assert_eq!(at("127.0.0.1", &["6.6.6.6, 192.0.2.7"]).ip, ip("192.0.2.7"));
        assert!(at("127.0.0.1", &["192.0.2.7"]).via_proxy);
        // Two trusted proxies in a row, in one header or in two.
        assert_eq!(at("127.0.0.1", &["6.6.6.6, 192.0.2.8, 10.9.1.1"]).ip, ip("192.0.2.8"));
        assert_eq!(at("127.0.0.1", &["6.6.6.6, 192.0.2.8", "10.9.1.1"]).ip, ip("192.0.2.8"));
        // Ports and IPv6 are read as the address.
        assert_eq!(at("127.0.0.1", &["192.0.2.9:5100"]).ip, ip("192.0.2.9"));
        assert_eq!(at("127.0.0.1", &["[2001:db8::7]:5100"]).ip, ip("2001:db8::7"));
        assert_eq!(at("127.0.0.1", &["2001:db8::8"]).ip, ip("2001:db8::8"));
        // Garbage ends the walk at the nearest trusted hop, never past it.
        assert_eq!(at("127.0.0.1", &["192.0.2.1, unknown"]).ip, ip("127.0.0.1"));
        assert_eq!(at("127.0.0.1", &["192.0.2.1, bogus, 10.9.0.5"]).ip, ip("10.9.0.5"));
        // No header: the proxy itself, still never taken for this machine's own tool.
        assert_eq!(at("127.0.0.1", &[]), Caller { ip: ip("127.0.0.1"), via_proxy: true });
        // Only trusted proxies everywhere: the left-most of them.
        assert_eq!(at("127.0.0.1", &["10.9.0.1, 10.9.0.2"]).ip, ip("10.9.0.1"));
        // No proxies configured: forwarding headers mean nothing.
        assert_eq!(
            Caller::of(ip("127.0.0.1"), &forwarded(&["192.0.2.7"]), &[]).ip,
            ip("127.0.0.1")
        );
    }

    #[test]
    fn a_local_request_with_forwarding_headers_is_not_this_machines_own_tool() {
        for name in ["x-forwarded-for", "x-real-ip", "forwarded"] {
            let r = Request::builder()
                .uri("/v1/robots")
                .header(HOST, "127.0.0.1:8080")
                .header(name, "for=192.0.2.7")
                .body(axum::body::Body::empty())
                .unwrap();
            let why = foreign_caller(&r).expect(name);
            assert!(why.contains("--trusted-proxy"), "{why}");
        }
        let plain = Request::builder()
            .uri("/v1/robots")
            .header(HOST, "127.0.0.1:8080")
            .body(axum::body::Body::empty())
            .unwrap();
        assert_eq!(foreign_caller(&plain), None);
    }

    #[test]
    fn names_of_this_machine_and_names_that_may_be_someone_elses() {
        for local in [
            "localhost",
            "LOCALHOST",
            "painter",
            "kiosk.localhost",
            "127.0.0.1",
            "127.1.2.3",
            "[::1]",
            "::1",
        ] {
            assert!(loopback_host(local), "{local}");
        }
        for far in ["evil.example", "192.0.2.7", "[2001:db8::1]", "localhost.evil.example"] {
            assert!(!loopback_host(far), "{far}");
        }
        assert_eq!(host_of("[::1]:8080"), "::1");
        assert_eq!(host_of("localhost:8080"), "localhost");
        assert_eq!(host_of("painter"), "painter");
    }
}
