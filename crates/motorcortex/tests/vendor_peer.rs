//! Our client against an independent peer: real NNG (pynng) rep0/pub0 sockets framing the
//! vendor's compiled protobuf messages with the vendor's hash table. This checks the client
//! against the protocol as NNG and the vendor implement it, not against our own mock.

mod common;

use motorcortex::{Client, ConnectOptions, Error, StatusCode, TlsPin, Value};
use std::process::Stdio;
use std::time::Duration;
use tokio::io::{AsyncBufReadExt, BufReader};

struct Peer {
    child: tokio::process::Child,
    req_port: u16,
    sub_port: u16,
}

struct Tls {
    _dir: tempfile::TempDir,
    cert: std::path::PathBuf,
    key: std::path::PathBuf,
    pem: String,
    sha256: [u8; 32],
}

fn make_tls() -> Tls {
    let ck =
        rcgen::generate_simple_self_signed(vec!["localhost".to_string(), "127.0.0.1".to_string()])
            .unwrap();
    let dir = tempfile::tempdir().unwrap();
    let (cert, key) = (dir.path().join("cert.pem"), dir.path().join("key.pem"));
    std::fs::write(&cert, ck.cert.pem()).unwrap();
    std::fs::write(&key, ck.signing_key.serialize_pem()).unwrap();
    Tls { _dir: dir, cert, key, pem: ck.cert.pem(), sha256: TlsPin::fingerprint(ck.cert.der()) }
}

async fn start_peer(scheme: &str, tls: Option<&Tls>) -> Option<Peer> {
    let py = common::vendor_python()?;
    let mut cmd = tokio::process::Command::new(py);
    cmd.arg(common::repo_root().join("deploy/interop/vendor_peer.py")).args(["--scheme", scheme]);
    if let Some(t) = tls {
        cmd.arg("--tls-cert").arg(&t.cert).arg("--tls-key").arg(&t.key);
    }
    let mut child = cmd
        .stdin(Stdio::piped())
        .stdout(Stdio::piped())
        .kill_on_drop(true)
        .spawn()
        .expect("start the python peer");
    let mut lines = BufReader::new(child.stdout.take().unwrap()).lines();
    let line = tokio::time::timeout(Duration::from_secs(30), lines.next_line())
        .await
        .expect("peer prints its ports")
        .unwrap()
        .expect("a line");
    let v: serde_json::Value = serde_json::from_str(&line).unwrap();
    Some(Peer {
        child,
        req_port: v["req_port"].as_u64().unwrap() as u16,
        sub_port: v["sub_port"].as_u64().unwrap() as u16,
    })
}

async fn exercise(scheme: &str) {
    let tls = scheme.contains("tls") || scheme == "wss";
    let tls = tls.then(make_tls);
    let Some(mut peer) = start_peer(scheme, tls.as_ref()).await else { return };
    let url = format!("{scheme}://127.0.0.1:{}:{}", peer.req_port, peer.sub_port);
    let mut o = ConnectOptions::new(&url).credentials("peer", "wrong");
    if let Some(t) = &tls {
        // A pin that does not match is refused by our client before any login is sent.
        let other = make_tls();
        let wrong = o.clone().tls(TlsPin::from_pem(other.pem.as_bytes()).unwrap());
        let err = Client::connect(wrong).await.unwrap_err();
        assert!(matches!(err, Error::Tls { .. }), "{err}");
        o = o.tls(TlsPin::Sha256(t.sha256));
        let by_pem = o.clone().tls(TlsPin::from_pem(t.pem.as_bytes()).unwrap());
        let err = Client::connect(by_pem).await.unwrap_err();
        assert!(matches!(err, Error::LoginRefused(_)), "pinned by PEM reaches the login: {err}");
    }
    o.probe_timeout = Duration::from_millis(500);
    let err = Client::connect(o.clone()).await.unwrap_err();
    assert!(matches!(err, Error::LoginRefused(StatusCode::WrongPassword)), "{err}");

    let c = Client::connect(o.credentials("peer", "peer-password")).await.unwrap();
    assert!(!c.is_routed());
    assert_eq!(c.tree().len(), 5);
    assert_eq!(c.tree_hash().await.unwrap(), 0x5EED1234);
    let j = "root/ManipulatorControl/jointPositionsActual";
    assert_eq!(c.get(j).await.unwrap().value, Value::F64(vec![0.1; 6]));
    c.set("root/ManipulatorControl/hostInJointVelocity", [0.5f64, 0.0, 0.0, 0.0, 0.0, -0.5])
        .await
        .unwrap();
    c.set_many(&[
        ("root/Control/flag", Value::from(true)),
        ("root/Logic/stateCommand", Value::from(2i32)),
    ])
    .await
    .unwrap();
    let got = c
        .get_many(&[
            "root/ManipulatorControl/hostInJointVelocity",
            "root/Control/flag",
            "root/Logic/stateCommand",
        ])
        .await
        .unwrap();
    assert_eq!(got[0].value, Value::F64(vec![0.5, 0.0, 0.0, 0.0, 0.0, -0.5]));
    assert_eq!(got[1].value, Value::Bool(vec![true]));
    assert_eq!(got[2].value, Value::I32(vec![2]));
    let err = c.set(j, [0.0f64; 6]).await.unwrap_err();
    assert!(matches!(err, Error::Status { status: StatusCode::PermissionDenied, .. }), "{err}");
    assert_eq!(c.refresh_token().await.unwrap(), "peer-token");

    let mut sub = c.subscribe("rust", &[j, "root/Logic/state"], 10).await.unwrap();
    for _ in 0..100 {
        let f = sub.next_within(Duration::from_secs(5)).await.unwrap();
        assert_eq!(f.values[0], Value::F64(vec![0.1; 6]));
        assert_eq!(f.values[1], Value::I32(vec![4]));
    }
    sub.close().await.unwrap();
    c.close().await;
    drop(peer.child.stdin.take());
    let _ = tokio::time::timeout(Duration::from_secs(5), peer.child.wait()).await;
}

#[tokio::test]
async fn our_client_against_pynng_peer_over_tcp() {
    exercise("tcp").await;
}

#[tokio::test]
async fn our_client_against_pynng_peer_over_ws() {
    exercise("ws").await;
}

#[tokio::test]
async fn our_client_against_pynng_peer_over_tls_tcp() {
    exercise("tls+tcp").await;
}

#[tokio::test]
async fn our_client_against_pynng_peer_over_wss() {
    exercise("wss").await;
}
