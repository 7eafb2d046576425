//! Command line: `serve` (the job service) and `plan` (the pipeline offline for one photo).

use std::net::SocketAddr;
use std::time::Duration;

use anyhow::Context;
use clap::{Args, Parser, Subcommand};

use crate::config::{
    Config, FaceDetectorChoice, Network, RobotSpec, SketchBackendChoice, sweep_interval_for,
};

#[derive(Debug, Parser)]
#[command(name = "portrait-service", version, about = "GeminiPainter portrait-job service")]
pub struct Cli {
    #[command(subcommand)]
    pub command: Command,
}

#[derive(Debug, Subcommand)]
pub enum Command {
    /// Run the HTTP job service, its workers and the robot dispatcher.
    Serve(Box<ServeArgs>),
    /// The whole pipeline offline for one photo: writes face.png, sketch.png, plan.svg,
    /// plan.json and timings.json to --out.
    Plan(crate::offline::PlanArgs),
}

#[derive(Debug, Args)]
pub struct ServeArgs {
    /// Address to listen on (port 0 picks a free port; the chosen one is printed).
    #[arg(long, env = "PAINTER_LISTEN", default_value = "127.0.0.1:8080")]
    pub listen: SocketAddr,
    /// The job database: `sqlite://path` (created if missing; one instance per file) or
    /// `postgres://user:pass@host/db` (must exist; any number of instances may share it).
    #[arg(long, env = "PAINTER_DATABASE", default_value = "sqlite://painter.db")]
    pub database: String,
    /// A robot agent, `http://host:port` or `host:port`, optionally `URL#token`. Repeatable.
    #[arg(long = "robot", env = "PAINTER_ROBOTS", value_delimiter = ',')]
    pub robots: Vec<String>,
    /// Bearer token for every `--robot` that does not carry its own `#token`.
    #[arg(long, env = "PAINTER_ROBOT_TOKEN")]
    pub robot_token: Option<String>,
    /// Client API key (Bearer). Repeatable; none means uploads are open.
    #[arg(long = "api-key", env = "PAINTER_API_KEYS", value_delimiter = ',')]
    pub api_keys: Vec<String>,
    /// Admin key required by the fleet endpoints (/v1/robots) and to list every job. Without
    /// it a non-loopback --listen is refused (see --insecure-open-fleet).
    #[arg(long, env = "PAINTER_ADMIN_KEY")]
    pub admin_key: Option<String>,
    /// Start on a non-loopback address without an admin key: anyone can change the fleet.
    /// A warning is logged every minute.
    #[arg(long, env = "PAINTER_INSECURE_OPEN_FLEET")]
    pub insecure_open_fleet: bool,
    /// A network robots registered over the API may be on, CIDR (`10.0.0.0/24`), besides
    /// loopback. Repeatable.
    #[arg(long = "robot-network", env = "PAINTER_ROBOT_NETWORKS", value_delimiter = ',')]
    pub robot_networks: Vec<String>,
    /// A reverse proxy in front of the service, CIDR (`127.0.0.1/32`): its connections are
    /// counted by the client its `X-Forwarded-For` names, not as one caller. Repeatable.
    #[arg(long = "trusted-proxy", env = "PAINTER_TRUSTED_PROXIES", value_delimiter = ',')]
    pub trusted_proxies: Vec<String>,
    /// Largest accepted upload, in bytes.
    #[arg(long, env = "PAINTER_MAX_UPLOAD_BYTES", default_value_t = 15 * 1024 * 1024)]
    pub max_upload_bytes: usize,
    /// Uploads per minute per client (0: no limit).
    #[arg(long, env = "PAINTER_UPLOAD_RATE", default_value_t = 30)]
    pub upload_rate: u32,
    /// Uploads a client may send in a burst.
    #[arg(long, env = "PAINTER_UPLOAD_BURST", default_value_t = 10)]
    pub upload_burst: u32,
    /// Other /v1 requests per second per client (0: no limit).
    #[arg(long, env = "PAINTER_READ_RATE", default_value_t = 0)]
    pub read_rate: u32,
    /// Allowed CORS origin (`*` for any). Repeatable; none: no CORS headers.
    #[arg(long = "cors-origin", env = "PAINTER_CORS_ORIGINS", value_delimiter = ',')]
    pub cors_origins: Vec<String>,
    /// Sketch generator: auto (Gemini when GEMINI_API_KEY is set, else local), local, or gemini
    /// (refuses to start without the key). A failed Gemini call falls back to local.
    #[arg(long, env = "PAINTER_SKETCH_BACKEND", value_enum, default_value = "auto")]
    pub sketch_backend: SketchBackendChoice,
    /// Face detector: learned (BlazeFace) or haar (the paper's cascade).
    #[arg(long, env = "PAINTER_FACE_DETECTOR", value_enum, default_value = "learned")]
    pub detector: FaceDetectorChoice,
    /// Sketches generated at once.
    #[arg(long, env = "PAINTER_SKETCH_CONCURRENCY", default_value_t = 8)]
    pub sketch_concurrency: usize,
    /// Plans computed at once (default: the number of cores).
    #[arg(long, env = "PAINTER_PLAN_CONCURRENCY")]
    pub plan_concurrency: Option<usize>,
    /// Lease length of a claimed job, in seconds (renewed while the work runs).
    #[arg(long, env = "PAINTER_LEASE_SECS", default_value_t = 30.0)]
    pub lease_secs: f64,
    /// Seconds between robot health checks.
    #[arg(long, env = "PAINTER_HEALTH_INTERVAL", default_value_t = 2.0)]
    pub health_interval: f64,
    /// Seconds an agent call (and connecting) may take.
    #[arg(long, env = "PAINTER_RPC_TIMEOUT", default_value_t = 3.0)]
    pub rpc_timeout: f64,
    /// Seconds without any progress from a drawing robot before it counts as lost.
    #[arg(long, env = "PAINTER_DRAW_STALL_SECS", default_value_t = 60.0)]
    pub draw_stall_secs: f64,
    /// Drawings started for one job before it fails.
    #[arg(long, env = "PAINTER_MAX_DRAW_ATTEMPTS", default_value_t = 3)]
    pub max_draw_attempts: i64,
    /// Seconds to keep the photo and face crop once the sketch exists (0: delete at once).
    #[arg(long, env = "PAINTER_PHOTO_RETENTION_SECS", default_value_t = 0)]
    pub photo_retention_secs: u64,
    /// Seconds to keep a finished job's sketch, plan and drawing (then deleted; the job stays
    /// and says so). Unset: kept until the operators clear the database.
    #[arg(long, env = "PAINTER_ARTIFACT_RETENTION_SECS")]
    pub artifact_retention_secs: Option<u64>,
    /// Waiting jobs beyond which uploads are refused with 503.
    #[arg(long, env = "PAINTER_MAX_BACKLOG", default_value_t = 1000)]
    pub max_backlog: i64,
    /// Uploads read and checked at once (each up to --max-upload-bytes); more get 503.
    #[arg(long, env = "PAINTER_MAX_UPLOADS_IN_FLIGHT", default_value_t = 32)]
    pub max_uploads_in_flight: usize,
    /// Of those, uploads from one address at once (an IPv6 client by its /64); more get 429.
    #[arg(long, env = "PAINTER_MAX_UPLOADS_PER_IP", default_value_t = 4)]
    pub max_uploads_per_ip: usize,
    /// Width of the canvas plans are fitted to, in mm (default: A4 portrait, 210).
    #[arg(long, env = "PAINTER_CANVAS_WIDTH_MM", requires = "canvas_height_mm")]
    pub canvas_width_mm: Option<f64>,
    /// Height of the canvas plans are fitted to, in mm (default: 297).
    #[arg(long, env = "PAINTER_CANVAS_HEIGHT_MM", requires = "canvas_width_mm")]
    pub canvas_height_mm: Option<f64>,
    /// Seconds shutdown waits for in-flight work before handing leases back.
    #[arg(long, env = "PAINTER_SHUTDOWN_GRACE", default_value_t = 10.0)]
    pub shutdown_grace: f64,
    /// Seconds an upload may wait for a face-detection slot before it gets 503.
    #[arg(long, env = "PAINTER_FACE_WAIT_SECS", default_value_t = 20.0)]
    pub face_wait_secs: f64,
    /// Seconds a client has to send a request's headers (also the idle keep-alive limit).
    #[arg(long, env = "PAINTER_HEADER_TIMEOUT_SECS", default_value_t = 10.0)]
    pub header_timeout_secs: f64,
    /// Seconds a client has to send a whole request body.
    #[arg(long, env = "PAINTER_BODY_TIMEOUT_SECS", default_value_t = 60.0)]
    pub body_timeout_secs: f64,
    /// Open connections per client IP.
    #[arg(long, env = "PAINTER_MAX_CONNS_PER_IP", default_value_t = 64)]
    pub max_conns_per_ip: usize,
}

fn secs(name: &str, v: f64) -> anyhow::Result<Duration> {
    Duration::try_from_secs_f64(v)
        .map_err(|_| anyhow::anyhow!("--{name} must be a positive number of seconds"))
}

impl ServeArgs {
    pub fn into_config(self) -> anyhow::Result<Config> {
        let robots = self
            .robots
            .iter()
            .filter(|r| !r.trim().is_empty())
            .map(|r| RobotSpec::parse(r, self.robot_token.as_deref()).map_err(anyhow::Error::msg))
            .collect::<anyhow::Result<Vec<_>>>()?;
        if self.max_draw_attempts < 1 {
            anyhow::bail!("--max-draw-attempts must be at least 1");
        }
        if self.lease_secs < 0.3 {
            anyhow::bail!("--lease-secs must be at least 0.3");
        }
        let defaults = Config::default();
        let mut robot_networks = Network::loopback();
        for n in self.robot_networks.iter().filter(|n| !n.trim().is_empty()) {
            robot_networks
                .push(Network::parse(n).map_err(|e| anyhow::anyhow!("--robot-network {e}"))?);
        }
        let trusted_proxies = self
            .trusted_proxies
            .iter()
            .filter(|n| !n.trim().is_empty())
            .map(|n| Network::parse(n).map_err(|e| anyhow::anyhow!("--trusted-proxy {e}")))
            .collect::<anyhow::Result<Vec<_>>>()?;
        let lease = secs("lease-secs", self.lease_secs)?;
        Ok(Config {
            listen: self.listen,
            database: self.database,
            robots,
            api_keys: self.api_keys.into_iter().filter(|k| !k.is_empty()).collect(),
            admin_key: self.admin_key.filter(|k| !k.is_empty()),
            insecure_open_fleet: self.insecure_open_fleet,
            robot_networks,
            trusted_proxies,
            max_upload_bytes: self.max_upload_bytes,
            upload_rate_per_min: self.upload_rate,
            upload_burst: self.upload_burst,
            read_rate_per_sec: self.read_rate,
            cors_origins: self.cors_origins.into_iter().filter(|o| !o.is_empty()).collect(),
            sketch_backend: self.sketch_backend,
            face_detector: self.detector,
            sketch_concurrency: self.sketch_concurrency.max(1),
            plan_concurrency: self.plan_concurrency.unwrap_or(defaults.plan_concurrency).max(1),
            lease,
            sweep_interval: sweep_interval_for(lease),
            health_interval: secs("health-interval", self.health_interval)?,
            rpc_timeout: secs("rpc-timeout", self.rpc_timeout)?,
            draw_stall_timeout: secs("draw-stall-secs", self.draw_stall_secs)?,
            max_draw_attempts: self.max_draw_attempts,
            photo_retention: Duration::from_secs(self.photo_retention_secs),
            artifact_retention: self.artifact_retention_secs.map(Duration::from_secs),
            max_backlog: self.max_backlog,
            max_uploads_in_flight: self.max_uploads_in_flight.max(1),
            max_uploads_per_ip: self.max_uploads_per_ip.max(1),
            canvas_mm: self.canvas_width_mm.zip(self.canvas_height_mm),
            shutdown_grace: secs("shutdown-grace", self.shutdown_grace)?,
            face_wait: secs("face-wait-secs", self.face_wait_secs)?,
            header_timeout: secs("header-timeout-secs", self.header_timeout_secs)?,
            body_timeout: secs("body-timeout-secs", self.body_timeout_secs)?,
            max_conns_per_ip: self.max_conns_per_ip.max(1),
        })
    }
}

fn init_tracing() {
    use tracing_subscriber::EnvFilter;
    let filter = EnvFilter::try_from_default_env()
        .unwrap_or_else(|_| EnvFilter::new("portrait_service=info,tower_http=warn,info"));
    // Logs go to stderr: stdout carries only the `listening on` line harnesses wait for.
    // Colours only on a terminal: a log file or the journal would keep the escape codes.
    use std::io::IsTerminal;
    let _ = tracing_subscriber::fmt()
        .with_env_filter(filter)
        .with_writer(std::io::stderr)
        .with_ansi(std::io::stderr().is_terminal())
        .try_init();
}

pub fn main() -> anyhow::Result<()> {
    let cli = Cli::parse();
    init_tracing();
    let runtime = tokio::runtime::Builder::new_multi_thread()
        .enable_all()
        .build()
        .context("starting the async runtime")?;
    match cli.command {
        Command::Serve(args) => runtime.block_on(serve(*args)),
        Command::Plan(args) => {
            if let Err(e) = runtime.block_on(crate::offline::plan_command(args)) {
                // One clear line for a person at a terminal, not a backtrace.
                use std::io::Write;
                let _ = writeln!(std::io::stderr(), "portrait-service plan: {e:#}");
                std::process::exit(1);
            }
            Ok(())
        }
    }
}

async fn serve(args: ServeArgs) -> anyhow::Result<()> {
    let config = args.into_config()?;
    let service = crate::app::Service::build(config).await?;
    let addr = service.local_addr();
    {
        use std::io::Write;
        let mut out = std::io::stdout().lock();
        writeln!(out, "listening on http://{addr}").context("writing to stdout")?;
        out.flush().context("writing to stdout")?;
    }
    tracing::info!(%addr, "portrait-service listening");
    service.run_until_stopped().await
}

#[cfg(test)]
mod tests {
    use clap::Parser;

    use super::{Cli, Command};
    use crate::config::Config;

    /// The flags' defaults are written as clap attributes and as `Config::default`; this keeps
    /// the two from drifting apart.
    #[test]
    fn serve_without_flags_is_the_default_config() {
        let cli = Cli::try_parse_from(["portrait-service", "serve"]).unwrap();
        let Command::Serve(args) = cli.command else { panic!("not serve") };
        let args = *args;
        let from_flags = args.into_config().unwrap();
        assert_eq!(from_flags, Config::default());
    }
}
