//! `motorcortex-mock`: runs the loopback controller until interrupted. Prints one JSON line
//! with its URL (and certificate fingerprint under TLS) on stdout once it listens.

use anyhow::Context as _;
use clap::Parser;
use motorcortex_mock::{Faults, MockConfig, MockHandle, Transport};
use std::io::Write as _;
use std::time::Duration;

#[derive(Parser, Debug)]
#[command(about = "Loopback Motorcortex controller (ARM-95 tree) for tests and bring-up rehearsal")]
struct Args {
    #[arg(long, default_value = "127.0.0.1")]
    bind: String,
    /// Request port (0 = any free port).
    #[arg(long, default_value_t = 0)]
    req_port: u16,
    /// Data (publish) port (0 = any free port).
    #[arg(long, default_value_t = 0)]
    sub_port: u16,
    /// tcp or ws.
    #[arg(long, default_value = "tcp")]
    transport: String,
    /// Serve TLS (tls+tcp:// or wss://) with a self-signed certificate made at start.
    #[arg(long)]
    tls: bool,
    /// Write the certificate's PEM here (TLS only).
    #[arg(long)]
    cert_out: Option<std::path::PathBuf>,
    #[arg(long, env = "MOCK_LOGIN", default_value = "operator")]
    login: String,
    #[arg(long, env = "MOCK_PASSWORD", default_value = "mock-password", hide_env_values = true)]
    password: String,
    #[arg(long, default_value_t = 1000.0)]
    base_rate_hz: f64,
    /// Frame layout: 1 (shared timestamp) or 0 (timestamp per parameter).
    #[arg(long, default_value_t = 1)]
    frame_protocol: u8,
    /// Hand out routing cookies like newer engines.
    #[arg(long)]
    cookies: bool,
    /// Refuse every login (WRONG_PASSWORD).
    #[arg(long)]
    refuse_login: bool,
    /// Drop all connections this many ms after start.
    #[arg(long)]
    drop_after_ms: Option<u64>,
    /// Stop publishing frames this many ms after start.
    #[arg(long)]
    stall_after_ms: Option<u64>,
    /// Raise the emergency stop this many ms after start.
    #[arg(long)]
    estop_after_ms: Option<u64>,
    /// Append every write received as a JSON line to this file.
    #[arg(long)]
    command_log: Option<std::path::PathBuf>,
}

#[tokio::main]
async fn main() -> anyhow::Result<()> {
    tracing_subscriber::fmt()
        .with_env_filter(
            tracing_subscriber::EnvFilter::try_from_default_env().unwrap_or_else(|_| "info".into()),
        )
        .with_writer(std::io::stderr)
        .with_ansi(std::io::IsTerminal::is_terminal(&std::io::stderr()))
        .init();
    let a = Args::parse();
    let transport = match a.transport.as_str() {
        "tcp" => Transport::Tcp,
        "ws" => Transport::Ws,
        other => anyhow::bail!("--transport must be tcp or ws, not {other:?}"),
    };
    anyhow::ensure!(a.frame_protocol <= 1, "--frame-protocol must be 0 or 1");
    let ms = |v: Option<u64>| v.map(Duration::from_millis);
    let cfg = MockConfig {
        bind: a.bind,
        req_port: a.req_port,
        sub_port: a.sub_port,
        transport,
        tls: a.tls,
        login: a.login,
        password: a.password,
        base_rate_hz: a.base_rate_hz,
        frame_protocol: a.frame_protocol,
        cookies: a.cookies,
        faults: Faults {
            refuse_login: a.refuse_login,
            drop_after: ms(a.drop_after_ms),
            stall_after: ms(a.stall_after_ms),
            estop_after: ms(a.estop_after_ms),
        },
        command_log: a.command_log,
        ..MockConfig::default()
    };
    let mock = MockHandle::start(cfg).await.context("starting the mock")?;
    if let (Some(path), Some(pem)) = (&a.cert_out, &mock.cert_pem) {
        std::fs::write(path, pem).with_context(|| format!("writing {}", path.display()))?;
    }
    let line = serde_json::json!({
        "url": mock.url(),
        "req_port": mock.req_addr.port(),
        "sub_port": mock.sub_addr.port(),
        "cert_sha256": mock.cert_sha256.map(hex::encode),
    });
    let mut out = std::io::stdout().lock();
    writeln!(out, "{line}")?;
    out.flush()?;
    drop(out);
    tokio::signal::ctrl_c().await.context("waiting for ctrl-c")?;
    drop(mock);
    Ok(())
}
