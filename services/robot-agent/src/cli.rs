//! Command line of the `robot-agent` binary: `serve` (the gRPC agent) and `plan` (offline
//! motion planning). Every flag has an env fallback so deployments configure by environment.

use std::net::SocketAddr;
use std::time::Duration;

use anyhow::Context as _;
use clap::{Args, Parser, Subcommand};

use crate::config::MotionArgs;
use crate::drivers::DriverKind;
use crate::offline::PlanArgs;
use crate::server::{ServeConfig, SimOptions};

#[derive(Debug, Parser)]
#[command(
    name = "robot-agent",
    version,
    about = "GeminiPainter robot agent: plans and draws portraits on one arm"
)]
pub struct Cli {
    #[command(subcommand)]
    pub command: Command,
}

#[derive(Debug, Subcommand)]
pub enum Command {
    /// Run the gRPC agent (painter.v1.RobotAgent, health, reflection).
    Serve(ServeArgs),
    /// Plan the motion for a plan.json offline; writes trajectory.json and drawing.png.
    Plan(PlanArgs),
}

fn positive(s: &str) -> Result<f64, String> {
    let v: f64 = s.parse().map_err(|e| format!("{s:?} is not a number: {e}"))?;
    if v.is_finite() && v > 0.0 { Ok(v) } else { Err(format!("must be > 0, got {v}")) }
}

#[derive(Debug, Clone, Args)]
pub struct ServeArgs {
    /// Address to listen on; port 0 picks a free port (printed as `listening on ADDR`).
    #[arg(long, env = "AGENT_LISTEN", default_value = "127.0.0.1:50051")]
    pub listen: SocketAddr,
    /// Arm driver.
    #[arg(long, env = "AGENT_DRIVER", value_enum, default_value_t = DriverKind::Sim)]
    pub driver: DriverKind,
    #[command(flatten)]
    pub motion: MotionArgs,
    /// Run the simulated arm this many times faster than real time.
    #[arg(long, env = "AGENT_SIM_SPEED", default_value_t = 1.0, value_parser = positive)]
    pub sim_speed: f64,
    /// Failure injection (tests): the simulated arm stops answering after this many seconds
    /// of simulated motion.
    #[arg(long, env = "AGENT_SIM_FAIL_AFTER_S", value_parser = positive)]
    pub sim_fail_after_s: Option<f64>,
    /// Failure injection (tests): the simulated arm reports a joint drive fault after this many
    /// seconds of simulated motion.
    #[arg(long, env = "AGENT_SIM_JOINT_FAULT_AFTER_S", value_parser = positive)]
    pub sim_joint_fault_after_s: Option<f64>,
    /// Bearer token required on every call (`authorization: Bearer <token>`).
    #[arg(long, env = "AGENT_TOKEN", hide_env_values = true)]
    pub token: Option<String>,
    /// Robot id reported by Info [default: <hostname>-<port>].
    #[arg(long, env = "AGENT_ROBOT_ID")]
    pub robot_id: Option<String>,
    /// Finished drawings kept for GetDrawing.
    #[arg(long, env = "AGENT_KEEP_DRAWINGS", default_value_t = 16)]
    pub keep_drawings: usize,
    /// Arm watchdog: no feedback for this long while moving stops the job (ms).
    #[arg(long, env = "AGENT_WATCHDOG_MS", default_value_t = 150)]
    pub watchdog_ms: u64,
}

impl ServeArgs {
    pub fn to_config(&self) -> ServeConfig {
        ServeConfig {
            robot_id: self.robot_id.clone(),
            driver: self.driver,
            motion: self.motion.clone(),
            sim: SimOptions {
                speed: self.sim_speed,
                fail_after_s: self.sim_fail_after_s,
                fail_after_cycles: None,
                joint_fault_after_s: self.sim_joint_fault_after_s,
            },
            token: self.token.clone(),
            keep_drawings: self.keep_drawings,
            watchdog: Duration::from_millis(self.watchdog_ms.max(1)),
            ..ServeConfig::new(self.motion.clone())
        }
    }
}

/// Parses `serve` flags (without the subcommand) into a config; for tests and embedding.
pub fn serve_config_from_args<I, T>(args: I) -> Result<ServeConfig, clap::Error>
where
    I: IntoIterator<Item = T>,
    T: Into<std::ffi::OsString> + Clone,
{
    #[derive(Parser)]
    struct Wrapper {
        #[command(flatten)]
        serve: ServeArgs,
    }
    let argv = std::iter::once(std::ffi::OsString::from("robot-agent"))
        .chain(args.into_iter().map(Into::into));
    Ok(Wrapper::try_parse_from(argv)?.serve.to_config())
}

fn init_tracing() {
    use tracing_subscriber::EnvFilter;
    let filter = EnvFilter::try_from_default_env().unwrap_or_else(|_| EnvFilter::new("info"));
    use std::io::IsTerminal as _;
    let _ = tracing_subscriber::fmt()
        .with_env_filter(filter)
        .with_writer(std::io::stderr)
        .with_ansi(std::io::stderr().is_terminal())
        .try_init();
}

async fn shutdown_signal() {
    let ctrl_c = async {
        if let Err(e) = tokio::signal::ctrl_c().await {
            tracing::warn!(error = %e, "cannot listen for ctrl-c");
            std::future::pending::<()>().await;
        }
    };
    #[cfg(unix)]
    let term = async {
        match tokio::signal::unix::signal(tokio::signal::unix::SignalKind::terminate()) {
            Ok(mut s) => {
                s.recv().await;
            }
            Err(e) => {
                tracing::warn!(error = %e, "cannot listen for SIGTERM");
                std::future::pending::<()>().await;
            }
        }
    };
    #[cfg(not(unix))]
    let term = std::future::pending::<()>();
    tokio::select! {
        _ = ctrl_c => tracing::info!("ctrl-c: shutting down"),
        _ = term => tracing::info!("SIGTERM: shutting down"),
    }
}

async fn serve(args: ServeArgs) -> anyhow::Result<()> {
    let cfg = args.to_config();
    cfg.motion.validate().map_err(anyhow::Error::msg)?;
    let listener = tokio::net::TcpListener::bind(args.listen)
        .await
        .with_context(|| format!("binding {}", args.listen))?;
    let addr = listener.local_addr().context("reading the bound address")?;
    // Build before announcing the port, so "listening" means ready to draw.
    let app = crate::server::App::build(&cfg, addr)?;
    #[allow(clippy::print_stdout)]
    {
        // The one line on stdout: test harnesses and scripts read the port from it.
        println!("listening on {addr}");
    }
    app.run(listener, shutdown_signal()).await
}

fn run(cli: Cli) -> anyhow::Result<()> {
    match cli.command {
        Command::Serve(args) => tokio::runtime::Builder::new_multi_thread()
            .enable_all()
            .build()
            .context("starting the async runtime")?
            .block_on(serve(args)),
        Command::Plan(args) => crate::offline::plan_command(args),
    }
}

/// Entry point of the binary: one clear error line on stderr and a non-zero exit on failure.
pub fn main() -> anyhow::Result<()> {
    let cli = Cli::parse();
    init_tracing();
    if let Err(e) = run(cli) {
        eprintln!("robot-agent: error: {e:#}");
        std::process::exit(1);
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use clap::CommandFactory;

    #[test]
    fn cli_is_consistent() {
        Cli::command().debug_assert();
    }

    #[test]
    fn serve_flags_parse() {
        let cfg = serve_config_from_args([
            "--sim-speed",
            "50",
            "--token",
            "t",
            "--robot-id",
            "r1",
            "--robot-model",
            "ur5e",
        ])
        .unwrap();
        assert_eq!(cfg.sim.speed, 50.0);
        assert_eq!(cfg.token.as_deref(), Some("t"));
        assert_eq!(cfg.robot_id.as_deref(), Some("r1"));
        assert!(serve_config_from_args(["--sim-speed", "0"]).is_err());
        assert!(serve_config_from_args(["--driver", "foo"]).is_err());
    }
}
