//! Service configuration: everything `serve` can be told, with defaults fit for a public event.

use std::net::SocketAddr;
use std::time::Duration;

pub use crate::model::SketchBackendChoice;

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
    /// Admin key for the fleet endpoints. None: they follow the client rules.
    pub admin_key: Option<String>,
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
    /// Jobs waiting (queued … ready) beyond which uploads get 503.
    pub max_backlog: i64,
    /// Canvas the plans are fitted to (mm); None: the planner's default (A4 portrait).
    /// Only robots whose canvas is at least this large get the job.
    pub canvas_mm: Option<(f64, f64)>,
    /// How long shutdown waits for in-flight stages before handing their leases back.
    pub shutdown_grace: Duration,
}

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
            max_upload_bytes: 15 * 1024 * 1024,
            upload_rate_per_min: 30,
            upload_burst: 10,
            read_rate_per_sec: 0,
            cors_origins: Vec::new(),
            sketch_backend: SketchBackendChoice::Auto,
            sketch_concurrency: 8,
            plan_concurrency: cores,
            lease: Duration::from_secs(30),
            sweep_interval: sweep_interval_for(Duration::from_secs(30)),
            health_interval: Duration::from_secs(2),
            rpc_timeout: Duration::from_secs(3),
            draw_stall_timeout: Duration::from_secs(60),
            max_draw_attempts: 3,
            photo_retention: Duration::ZERO,
            max_backlog: 1000,
            canvas_mm: None,
            shutdown_grace: Duration::from_secs(10),
        }
    }
}
