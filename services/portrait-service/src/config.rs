//! Service configuration: everything `serve` can be told, with defaults fit for a public event.

use std::net::{IpAddr, SocketAddr};
use std::time::Duration;

pub use crate::model::{FaceDetectorChoice, SketchBackendChoice};

/// A robot agent given on the command line: `URL` or `URL#token`.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct RobotSpec {
    pub address: String,
    pub token: Option<String>,
}

impl RobotSpec {
    /// Parses `URL[#token]`; an explicit fragment wins over `default_token`.
    pub fn parse(s: &str, default_token: Option<&str>) -> Result<RobotSpec, String> {
        let (address, token) = match s.split_once('#') {
            Some((a, t)) if !t.is_empty() => (a, Some(t.to_string())),
            Some((a, _)) => (a, None),
            None => (s, None),
        };
        let address = normalize_address(address)?;
        Ok(RobotSpec { address, token: token.or_else(|| default_token.map(str::to_string)) })
    }
}

/// An IP network in CIDR form (`10.0.0.0/24`, `::1/128`; a bare address is one host).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Network {
    pub addr: IpAddr,
    pub prefix: u8,
}

impl Network {
    pub fn parse(s: &str) -> Result<Network, String> {
        let s = s.trim();
        let (a, p) = s.split_once('/').map(|(a, p)| (a, Some(p))).unwrap_or((s, None));
        let addr: IpAddr =
            a.parse().map_err(|_| format!("{s:?} is not an IP network (a.b.c.d/n)"))?;
        let max = if addr.is_ipv4() { 32 } else { 128 };
        let prefix = match p {
            None => max,
            Some(p) => p
                .parse::<u8>()
                .ok()
                .filter(|p| *p <= max)
                .ok_or_else(|| format!("{s:?}: the prefix must be 0–{max}"))?,
        };
        Ok(Network { addr, prefix })
    }

    /// Whether `ip` lies inside (an IPv4-mapped IPv6 address counts as its IPv4 form).
    pub fn contains(&self, ip: IpAddr) -> bool {
        let ip = match ip {
            IpAddr::V6(v6) => v6.to_ipv4_mapped().map(IpAddr::V4).unwrap_or(ip),
            v4 => v4,
        };
        match (self.addr, ip) {
            (IpAddr::V4(n), IpAddr::V4(a)) => {
                let mask = u32::MAX.checked_shl(32 - u32::from(self.prefix)).unwrap_or(0);
                u32::from(n) & mask == u32::from(a) & mask
            }
            (IpAddr::V6(n), IpAddr::V6(a)) => {
                let mask = u128::MAX.checked_shl(128 - u32::from(self.prefix)).unwrap_or(0);
                u128::from(n) & mask == u128::from(a) & mask
            }
            _ => false,
        }
    }

    /// Loopback, the networks robots may always be registered on.
    pub fn loopback() -> Vec<Network> {
        vec![
            Network { addr: IpAddr::from([127, 0, 0, 0]), prefix: 8 },
            Network { addr: IpAddr::from([0u16, 0, 0, 0, 0, 0, 0, 1]), prefix: 128 },
        ]
    }
}

/// `host:port` or `http://host:port` → `http://host:port` (agents speak plaintext gRPC).
pub fn normalize_address(a: &str) -> Result<String, String> {
    let a = a.trim().trim_end_matches('/');
    if a.is_empty() {
        return Err("empty robot address".into());
    }
    let url = if a.contains("://") { a.to_string() } else { format!("http://{a}") };
    let rest = url.split_once("://").map(|(_, r)| r).unwrap_or("");
    if !(url.starts_with("http://") || url.starts_with("https://")) {
        return Err(format!("robot address {a:?} must be http://host:port or host:port"));
    }
    if rest.contains('@') {
        return Err("a robot address carries no credentials; pass the token separately".into());
    }
    let (host, port) = rest.rsplit_once(':').ok_or(format!("robot address {a:?} has no port"))?;
    if host.is_empty() || port.parse::<u16>().is_err() || rest.contains('/') {
        return Err(format!("robot address {a:?} must be host:port"));
    }
    Ok(url)
}

/// What `serve` runs with. [`Config::default`] is what `serve` gets without flags (a test in
/// `cli` checks the two agree).
#[derive(Debug, Clone, PartialEq)]
pub struct Config {
    pub listen: SocketAddr,
    pub database: String,
    pub robots: Vec<RobotSpec>,
    /// Client API keys (Bearer). Empty: uploads and reads are open.
    pub api_keys: Vec<String>,
    /// Admin key for the fleet endpoints and for listing every job. None: the fleet
    /// endpoints answer only loopback callers (or anyone with `insecure_open_fleet`).
    pub admin_key: Option<String>,
    /// Run on a non-loopback address without an admin key, fleet open to anyone (logged
    /// every minute). Off: such a start is refused.
    pub insecure_open_fleet: bool,
    /// Networks a robot registered over the API may be on (resolved addresses are checked).
    pub robot_networks: Vec<Network>,
    /// Reverse proxies in front of the service: a connection from one of these networks is
    /// counted by the client its `X-Forwarded-For` names (rate limits, uploads in progress,
    /// wrong keys), is never taken for this machine's own tool, and takes no place of the
    /// per-address connection cap. Empty: every caller is its connection's peer.
    pub trusted_proxies: Vec<Network>,
    pub max_upload_bytes: usize,
    /// Uploads per minute per client (token bucket); 0 turns the limit off.
    pub upload_rate_per_min: u32,
    /// Bucket size of the upload limit (uploads in a burst).
    pub upload_burst: u32,
    /// Other `/v1` requests per second per client; 0 turns the limit off.
    pub read_rate_per_sec: u32,
    /// Allowed CORS origins (`*` for any); empty: no CORS headers (same-origin web client).
    pub cors_origins: Vec<String>,
    pub sketch_backend: SketchBackendChoice,
    pub face_detector: FaceDetectorChoice,
    /// Sketches in flight at once (Gemini calls take seconds and are I/O bound).
    pub sketch_concurrency: usize,
    /// Plans computed at once (CPU bound): the cores.
    pub plan_concurrency: usize,
    pub lease: Duration,
    /// How often expired leases are swept and orphaned drawings reconciled.
    pub sweep_interval: Duration,
    pub health_interval: Duration,
    /// Timeout of one agent call (Info, Abort, GetDrawing) and of connecting.
    pub rpc_timeout: Duration,
    /// A drawing whose agent sends nothing for this long is treated as lost.
    pub draw_stall_timeout: Duration,
    /// Drawings started for one job before it fails (a lost robot costs one).
    pub max_draw_attempts: i64,
    /// How long the photo and face crop are kept once the sketch exists (0: deleted at once).
    pub photo_retention: Duration,
    /// How long the sketch, plan and drawing of a finished job are kept (from its end);
    /// None: until the operators clear the database.
    pub artifact_retention: Option<Duration>,
    /// Jobs waiting (queued … ready), uploads in progress included, beyond which uploads
    /// get 503.
    pub max_backlog: i64,
    /// Uploads read and checked at once (each holds up to `max_upload_bytes`); more get 503.
    pub max_uploads_in_flight: usize,
    /// Of those, uploads from one address (an IPv6 client by its /64) at once: a client
    /// trickling bodies in slowly holds only these, not every place.
    pub max_uploads_per_ip: usize,
    /// Canvas the plans are fitted to (mm); None: the planner's default (A4 portrait).
    /// Only robots whose canvas is at least this large get the job.
    pub canvas_mm: Option<(f64, f64)>,
    /// How long shutdown waits for in-flight stages before handing their leases back.
    pub shutdown_grace: Duration,
    /// How long an upload may wait for a face-detection slot before it gets 503.
    pub face_wait: Duration,
    /// Time a client has to send a request's headers; also how long an idle keep-alive
    /// connection waits for its next request.
    pub header_timeout: Duration,
    /// Time a client has to send a request's whole body (uploads).
    pub body_timeout: Duration,
    /// Open connections one client address may hold (an IPv6 client counted by its /64).
    pub max_conns_per_ip: usize,
}

impl Config {
    /// Refuses settings that would leave the fleet open on a reachable address.
    pub fn check_secure(&self) -> Result<(), String> {
        if !self.listen.ip().is_loopback() && self.admin_key.is_none() && !self.insecure_open_fleet
        {
            return Err(format!(
                "listening on {} (not loopback) without an admin key would let anyone take over \
                 the robots: set --admin-key (PAINTER_ADMIN_KEY), or --insecure-open-fleet to \
                 accept that",
                self.listen
            ));
        }
        let keys = self.api_keys.iter().map(|k| ("--api-key", k));
        for (flag, key) in self.admin_key.iter().map(|k| ("--admin-key", k)).chain(keys) {
            // A client sends the key in a header, after `Bearer ` and trimmed: a key with
            // spaces or other invisible bytes could never be presented.
            if key.is_empty() || !key.bytes().all(|b| b.is_ascii_graphic()) {
                return Err(format!(
                    "{flag} must be printable ASCII without spaces (it is sent as \
                     `Authorization: Bearer <key>`), got {} bytes that are not",
                    key.len()
                ));
            }
        }
        if let Some(admin) = &self.admin_key
            && self.api_keys.contains(admin)
        {
            return Err("an --api-key equals the --admin-key: every holder of that client key \
                        would be the admin"
                .into());
        }
        Ok(())
    }

    /// Keys short enough to guess, as a warning for the log (the service still starts).
    pub fn weak_keys(&self) -> Vec<&'static str> {
        let mut weak = Vec::new();
        if self.admin_key.as_ref().is_some_and(|k| k.len() < MIN_STRONG_KEY) {
            weak.push("--admin-key");
        }
        if self.api_keys.iter().any(|k| k.len() < MIN_STRONG_KEY) {
            weak.push("--api-key");
        }
        weak
    }
}

/// Keys shorter than this are warned about: 16 random characters are beyond guessing at the
/// wrong-key allowance.
pub const MIN_STRONG_KEY: usize = 16;

/// How often leases are swept for a given lease length: a few times per lease, at most every 5 s.
pub fn sweep_interval_for(lease: Duration) -> Duration {
    Duration::from_secs_f64((lease.as_secs_f64() / 4.0).clamp(0.1, 5.0))
}

impl Default for Config {
    fn default() -> Self {
        let cores = std::thread::available_parallelism().map(|n| n.get()).unwrap_or(2);
        Config {
            listen: SocketAddr::from(([127, 0, 0, 1], 8080)),
            database: "sqlite://painter.db".into(),
            robots: Vec::new(),
            api_keys: Vec::new(),
            admin_key: None,
            insecure_open_fleet: false,
            robot_networks: Network::loopback(),
            trusted_proxies: Vec::new(),
            max_upload_bytes: 15 * 1024 * 1024,
            upload_rate_per_min: 30,
            upload_burst: 10,
            read_rate_per_sec: 0,
            cors_origins: Vec::new(),
            sketch_backend: SketchBackendChoice::Auto,
            face_detector: FaceDetectorChoice::Learned,
            sketch_concurrency: 8,
            plan_concurrency: cores,
            lease: Duration::from_secs(30),
            sweep_interval: sweep_interval_for(Duration::from_secs(30)),
            health_interval: Duration::from_secs(2),
            rpc_timeout: Duration::from_secs(3),
            draw_stall_timeout: Duration::from_secs(60),
            max_draw_attempts: 3,
            photo_retention: Duration::ZERO,
            artifact_retention: None,
            max_backlog: 1000,
            max_uploads_in_flight: 32,
            max_uploads_per_ip: 4,
            canvas_mm: None,
            shutdown_grace: Duration::from_secs(10),
            face_wait: Duration::from_secs(20),
            header_timeout: Duration::from_secs(10),
            body_timeout: Duration::from_secs(60),
            max_conns_per_ip: 64,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn networks_contain_what_they_should() {
        let n = Network::parse("10.1.0.0/16").unwrap();
        assert!(n.contains("10.1.200.3".parse().unwrap()));
        assert!(!n.contains("10.2.0.1".parse().unwrap()));
        assert!(n.contains("::ffff:10.1.0.9".parse().unwrap()));
        assert!(Network::parse("0.0.0.0/0").unwrap().contains("8.8.8.8".parse().unwrap()));
        assert!(Network::loopback().iter().any(|n| n.contains("::1".parse().unwrap())));
        assert!(Network::parse("10.0.0.0/33").is_err());
        assert!(Network::parse("example.com").is_err());
    }

    #[test]
    fn a_reachable_address_needs_an_admin_key() {
        let open = Config { listen: "0.0.0.0:8080".parse().unwrap(), ..Config::default() };
        assert!(open.check_secure().is_err());
        assert!(Config { admin_key: Some("k".into()), ..open.clone() }.check_secure().is_ok());
        assert!(Config { insecure_open_fleet: true, ..open }.check_secure().is_ok());
        assert!(Config::default().check_secure().is_ok());
    }

    #[test]
    fn addresses_carry_no_credentials() {
        assert!(normalize_address("http://user:pw@127.0.0.1:50051").is_err());
        assert!(normalize_address("ftp://127.0.0.1:21").is_err());
        assert!(normalize_address("127.0.0.1:50051").is_ok());
    }
}
