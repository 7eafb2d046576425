//! The controller vendor's own Python client (motorcortex-python 1.2.1 from PyPI) against our
//! mock: login, tree, get/set, a subscription of at least 100 frames, and robot_control's
//! state machine commands. This is what shows the mock speaks the real protocol.

use motorcortex_mock::{MockConfig, MockHandle, Transport, params};
use std::process::Stdio;
use std::time::Duration;

#[path = "../../../crates/motorcortex/tests/common/mod.rs"]
mod common;
use common::{repo_root, vendor_python};

/// Runs the vendor client script; returns its JSON report (None when the venv is unavailable).
async fn run_vendor(
    url: &str,
    extra: &[&str],
    cert_pem: Option<&str>,
) -> Option<serde_json::Value> {
    let py = vendor_python()?;
    let cfg = MockConfig::default();
    let cert = cert_pem.map(|pem| {
        let f = tempfile::NamedTempFile::new().unwrap();
        std::fs::write(f.path(), pem).unwrap();
        f
    });
    let mut cmd = tokio::process::Command::new(py);
    cmd.arg(repo_root().join("deploy/interop/vendor_client.py"))
        .arg(url)
        .args(["--login", &cfg.login, "--password", &cfg.password])
        .args(extra)
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .kill_on_drop(true);
    if let Some(f) = &cert {
        cmd.arg("--certificate").arg(f.path());
    }
    let out = tokio::time::timeout(Duration::from_secs(120), cmd.output())
        .await
        .expect("vendor client finished within 120 s")
        .expect("vendor client ran");
    let stdout = String::from_utf8_lossy(&out.stdout);
    let stderr = String::from_utf8_lossy(&out.stderr);
    let line = stdout.lines().last().unwrap_or("");
    let report: serde_json::Value = serde_json::from_str(line)
        .unwrap_or_else(|e| panic!("no report ({e}); stdout={stdout} stderr={stderr}"));
    assert!(
        out.status.success() && report["ok"] == true,
        "vendor client failed: {report} stderr={stderr}"
    );
    Some(report)
}

fn check_full(r: &serde_json::Value) {
    assert_eq!(r["vendor_version"], "1.2.1");
    assert!(r["tree_size"].as_u64().unwrap() >= 20);
    assert_eq!(r["get_after_set"], serde_json::json!([1.25]));
    assert_eq!(r["set_output_refused"], true);
    assert!(r["frames"].as_u64().unwrap() >= 100);
    assert_eq!(r["joints_len"], 6);
    assert_eq!(r["timestamps_increase"], true);
    assert_eq!(r["session_token"], true);
}

async fn interop(cfg: MockConfig, extra: &[&str]) -> Option<(MockHandle, serde_json::Value)> {
    let m = MockHandle::start(cfg).await.unwrap();
    let r = run_vendor(&m.url(), extra, m.cert_pem.as_deref()).await?;
    check_full(&r);
    Some((m, r))
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn vendor_client_over_tcp_with_robot_control() {
    let Some((m, r)) = interop(MockConfig::default(), &["--robot-control"]).await else { return };
    assert!(r["move_to_point_error"].as_f64().unwrap() < 1e-3, "{r}");
    assert_eq!(r["state_after_estop"], params::state::ESTOP_OFF);
    assert_eq!(r["acknowledged"], true);
    assert_eq!(r["state_after_ack"], params::state::OFF);
    // The mock saw the vendor's writes, in order.
    let paths: Vec<String> = m.commands().into_iter().map(|c| c.path).collect();
    assert!(paths.iter().any(|p| p == params::ACTIVATE_SEMI_AUTO));
    assert!(paths.iter().any(|p| p == params::SEMI_AUTO_TARGET));
    // The vendor's MotionProgram (motion_spec, framed by its own hash) decoded by the mock.
    assert_eq!(r["motion_program_status"], 0, "{r}");
    let prog = m
        .commands()
        .into_iter()
        .find(|c| c.path == "motion_spec.MotionProgram")
        .expect("program recorded");
    assert_eq!(prog.values, vec![1.0, 1.0]);
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn vendor_client_over_ws() {
    interop(MockConfig { transport: Transport::Ws, ..Default::default() }, &[]).await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn vendor_client_over_tls_tcp() {
    interop(MockConfig { tls: true, ..Default::default() }, &[]).await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn vendor_client_over_wss() {
    interop(MockConfig { tls: true, transport: Transport::Ws, ..Default::default() }, &[]).await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn vendor_client_with_routing_cookies_and_frame_protocol_0() {
    for transport in [Transport::Tcp, Transport::Ws] {
        let cfg = MockConfig { cookies: true, frame_protocol: 0, transport, ..Default::default() };
        interop(cfg, &[]).await;
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn vendor_client_wrong_password_is_refused() {
    let m = MockHandle::start(MockConfig { password: "other".into(), ..Default::default() })
        .await
        .unwrap();
    let Some(r) = run_vendor(&m.url(), &["--expect-login-failure"], None).await else { return };
    assert!(r["login_refused"].is_string(), "{r}");
}

/// The real binary, as an operator would start it.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn vendor_client_against_the_mock_binary() {
    use tokio::io::AsyncBufReadExt;
    if vendor_python().is_none() {
        return;
    }
    let log = tempfile::NamedTempFile::new().unwrap();
    let mut child = tokio::process::Command::new(env!("CARGO_BIN_EXE_motorcortex-mock"))
        .args(["--transport", "ws", "--command-log"])
        .arg(log.path())
        .stdout(Stdio::piped())
        .kill_on_drop(true)
        .spawn()
        .unwrap();
    let mut lines = tokio::io::BufReader::new(child.stdout.take().unwrap()).lines();
    let line = tokio::time::timeout(Duration::from_secs(30), lines.next_line())
        .await
        .unwrap()
        .unwrap()
        .unwrap();
    let v: serde_json::Value = serde_json::from_str(&line).unwrap();
    let r = run_vendor(v["url"].as_str().unwrap(), &[], None).await.unwrap();
    check_full(&r);
    let logged = std::fs::read_to_string(log.path()).unwrap();
    assert!(logged.lines().any(|l| l.contains(params::DUMMY_DOUBLE)), "{logged}");
    child.kill().await.unwrap();
}

/// The vendor client's own reconnect (restore by token, resubscribe) after the mock drops it.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn vendor_client_reconnects_after_a_drop() {
    use tokio::io::{AsyncBufReadExt, AsyncWriteExt};
    let Some(py) = vendor_python() else { return };
    let m = MockHandle::start(MockConfig::default()).await.unwrap();
    let cfg = MockConfig::default();
    let mut child = tokio::process::Command::new(py)
        .arg(repo_root().join("deploy/interop/vendor_client.py"))
        .arg(m.url())
        .args(["--login", &cfg.login, "--password", &cfg.password, "--reconnect-check"])
        .stdin(Stdio::piped())
        .stdout(Stdio::piped())
        .kill_on_drop(true)
        .spawn()
        .unwrap();
    let mut stdin = child.stdin.take().unwrap();
    let mut lines = tokio::io::BufReader::new(child.stdout.take().unwrap()).lines();
    let first = tokio::time::timeout(Duration::from_secs(60), lines.next_line())
        .await
        .unwrap()
        .unwrap()
        .unwrap();
    assert_eq!(first, "READY", "{first}");
    let restores_before = m.requests_seen::<motorcortex::pb::RestoreSessionMsg>();
    m.drop_connections();
    stdin.write_all(b"dropped\n").await.unwrap();
    let last = tokio::time::timeout(Duration::from_secs(60), lines.next_line())
        .await
        .unwrap()
        .unwrap()
        .unwrap();
    let r: serde_json::Value = serde_json::from_str(&last).unwrap();
    assert_eq!(r["ok"], true, "{r}");
    assert!(r["frames_after_reconnect"].as_u64().unwrap() >= 50, "{r}");
    assert_eq!(r["get_after_reconnect"], serde_json::json!([1.25]), "{r}");
    assert!(m.requests_seen::<motorcortex::pb::RestoreSessionMsg>() > restores_before);
    let _ = child.wait().await;
}
