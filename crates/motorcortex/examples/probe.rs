//! Connects to a controller, prints its tree size and the live joint positions for a second.
//!
//! ```text
//! MOTORCORTEX_LOGIN=… MOTORCORTEX_PASSWORD=… MOTORCORTEX_CERT_SHA256=ab:cd:… \
//!     cargo run -p motorcortex --example probe -- wss://192.168.2.100:5568:5567
//! ```
//! Try it against the mock: `cargo run -p motorcortex-mock` prints a URL; its default
//! credentials are `operator` / `mock-password`.
#![allow(clippy::print_stdout)] // printing is what this example is for

use anyhow::Context as _;
use motorcortex::{Client, ConnectOptions, TlsPin};
use std::time::Duration;

const JOINTS: &str = "root/ManipulatorControl/jointPositionsActual";
const STATE: &str = "root/Logic/state";

#[tokio::main]
async fn main() -> anyhow::Result<()> {
    let url = std::env::args().nth(1).context("usage: probe URL (e.g. wss://host:5568:5567)")?;
    let env = |k: &str| std::env::var(k).unwrap_or_default();
    let mut opts =
        ConnectOptions::new(url).credentials(env("MOTORCORTEX_LOGIN"), env("MOTORCORTEX_PASSWORD"));
    if let Ok(fp) = std::env::var("MOTORCORTEX_CERT_SHA256") {
        opts = opts.tls(TlsPin::from_fingerprint_hex(&fp)?);
    } else if let Ok(file) = std::env::var("MOTORCORTEX_CA_FILE") {
        opts = opts.tls(TlsPin::from_pem_file(file)?);
    }
    let client = Client::connect(opts).await.context("connecting")?;
    let tree = client.tree();
    println!("connected: {} parameters, tree hash {:#010x}", tree.len(), tree.hash);
    for missing in tree.missing([JOINTS, STATE]) {
        println!("missing path: {missing}");
    }
    println!("state: {:?}", client.get(STATE).await?.value);
    let mut sub = client.subscribe("probe", &[JOINTS, STATE], 100).await?;
    let until = tokio::time::Instant::now() + Duration::from_secs(1);
    while tokio::time::Instant::now() < until {
        let f = sub.next_within(Duration::from_secs(1)).await?;
        println!(
            "t={:.3} joints={:?} state={:?}",
            f.timestamp().as_secs_f64(),
            f.values[0],
            f.values[1]
        );
    }
    sub.close().await?;
    client.close().await;
    Ok(())
}
