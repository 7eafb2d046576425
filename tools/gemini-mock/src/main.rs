//! `gemini-mock` binary: serves the mock on a loopback port and prints its base URL on the first
//! line of stdout, so tests and `make run` can start it and read where it listens.

use std::{io::Write, net::SocketAddr};

use anyhow::Context;
use clap::Parser;
use gemini_mock::{MockConfig, Scenario};

#[derive(Debug, Parser)]
#[command(about = "Loopback mock of the Gemini generateContent REST API")]
struct Args {
    /// Address to listen on (port 0 picks a free port).
    #[arg(long, env = "GEMINI_MOCK_LISTEN", default_value = "127.0.0.1:0")]
    listen: SocketAddr,
    /// Default answer: image, text-image, no-image, no-image-empty, image-safety, text-refusal,
    /// blocked, bad-key, missing-key, unknown-model, rate-limit[:DELAY], quota-day,
    /// quota-no-details, internal, unavailable, deadline, slow[:MS].
    #[arg(long, env = "GEMINI_MOCK_SCENARIO", default_value = "image")]
    scenario: String,
    /// The API key the mock accepts.
    #[arg(long, env = "GEMINI_MOCK_API_KEY", default_value = "test-key")]
    api_key: String,
}

#[tokio::main]
async fn main() -> anyhow::Result<()> {
    tracing_subscriber::fmt()
        .with_env_filter(
            tracing_subscriber::EnvFilter::try_from_default_env()
                .unwrap_or_else(|_| "gemini_mock=info".into()),
        )
        .with_writer(std::io::stderr)
        .with_ansi(std::io::IsTerminal::is_terminal(&std::io::stderr()))
        .init();
    let args = Args::parse();
    let scenario: Scenario = args.scenario.parse().map_err(anyhow::Error::msg)?;
    let server = gemini_mock::spawn(MockConfig {
        listen: args.listen,
        api_key: args.api_key,
        default_scenario: scenario.clone(),
        ..MockConfig::default()
    })
    .await
    .with_context(|| format!("binding {}", args.listen))?;
    {
        let mut out = std::io::stdout().lock();
        writeln!(out, "{}", server.base_url())?;
        out.flush()?;
    }
    tracing::info!(url = %server.base_url(), ?scenario, "gemini mock listening");
    shutdown_signal().await?;
    Ok(())
}

/// Ctrl-C or (on Unix) SIGTERM, so `make run` and test harnesses can stop it cleanly.
async fn shutdown_signal() -> anyhow::Result<()> {
    #[cfg(unix)]
    {
        let mut term = tokio::signal::unix::signal(tokio::signal::unix::SignalKind::terminate())
            .context("installing the SIGTERM handler")?;
        tokio::select! {
            r = tokio::signal::ctrl_c() => r.context("waiting for ctrl-c")?,
            _ = term.recv() => {}
        }
    }
    #[cfg(not(unix))]
    tokio::signal::ctrl_c().await.context("waiting for ctrl-c")?;
    Ok(())
}
