//! The client against the loopback mock controller, over every transport.

use motorcortex::{Client, ConnectOptions, Error, StatusCode, TlsPin, Value};
use motorcortex_mock::{MockConfig, MockHandle, Transport, params};
use std::time::Duration;

const JOINTS: &str = params::JOINTS_ACTUAL;

async fn mock(cfg: MockConfig) -> MockHandle {
    MockHandle::start(cfg).await.expect("mock starts")
}

fn opts(m: &MockHandle) -> ConnectOptions {
    let d = MockConfig::default();
    ConnectOptions::new(m.url())
        .credentials(d.login, d.password)
        .request_timeout(Duration::from_secs(5))
}

async fn connect(m: &MockHandle) -> Client {
    Client::connect(opts(m)).await.expect("client connects")
}

/// Polls `path` until `pred` holds (bounded by a generous deadline so a bug fails, not hangs).
async fn wait_for(c: &Client, path: &str, pred: impl Fn(&Value) -> bool) -> Value {
    let deadline = tokio::time::Instant::now() + Duration::from_secs(10);
    loop {
        let v = c.get(path).await.expect("get").value;
        if pred(&v) {
            return v;
        }
        assert!(
            tokio::time::Instant::now() < deadline,
            "{path} never satisfied the condition, last {v:?}"
        );
        tokio::time::sleep(Duration::from_millis(10)).await;
    }
}

async fn exercise(m: &MockHandle) {
    let c = connect(m).await;
    let tree = c.tree();
    assert!(tree.len() >= 20, "tree has {} params", tree.len());
    assert!(tree.missing([JOINTS, params::STATE, params::STATE_COMMAND]).is_empty());
    assert_eq!(c.tree_hash().await.unwrap(), tree.hash);

    c.set(params::DUMMY_DOUBLE, 1.25f64).await.unwrap();
    assert_eq!(c.get(params::DUMMY_DOUBLE).await.unwrap().value, Value::F64(vec![1.25]));
    c.set(params::DUMMY_INT, [1i32, -2, 3, 4]).await.unwrap();
    c.set(params::DUMMY_STRING, "hello").await.unwrap();
    c.set_elements(params::DUMMY_INT, 2, [30i32]).await.unwrap();
    assert_eq!(c.get(params::DUMMY_INT).await.unwrap().value, Value::I32(vec![1, -2, 30, 4]));
    c.set(params::DUMMY_INT, [1i32, -2, 3, 4]).await.unwrap();
    assert!(matches!(
        c.set_elements(params::DUMMY_INT, 3, [1i32, 2]).await,
        Err(Error::Value { .. })
    ));
    let many = c.get_many(&[params::DUMMY_INT, params::DUMMY_STRING, JOINTS]).await.unwrap();
    assert_eq!(many[0].value, Value::I32(vec![1, -2, 3, 4]));
    assert_eq!(many[1].value, Value::String("hello".into()));
    assert_eq!(many[2].value.len(), 6);
    c.set_many(&[
        (params::DUMMY_DOUBLE, Value::from(2.0f64)),
        (params::GRIPPER, Value::from(true)),
    ])
    .await
    .unwrap();
    assert_eq!(c.get(params::GRIPPER).await.unwrap().value, Value::Bool(vec![true]));

    let mut sub = c.subscribe("joints", &[JOINTS, params::STATE], 10).await.unwrap();
    let mut last = None;
    for _ in 0..50 {
        let f = sub.next_within(Duration::from_secs(2)).await.unwrap();
        assert_eq!(f.values[0].len(), 6);
        assert_eq!(f.values[1], Value::I32(vec![params::state::OFF]));
        if let Some(prev) = last {
            assert!(f.timestamp() > prev, "timestamps increase");
        }
        last = Some(f.timestamp());
    }
    sub.close().await.unwrap();
    c.close().await;
}

#[tokio::test]
async fn tcp_login_tree_get_set_subscribe() {
    exercise(&mock(MockConfig::default()).await).await;
}

#[tokio::test]
async fn ws_login_tree_get_set_subscribe() {
    exercise(&mock(MockConfig { transport: Transport::Ws, ..Default::default() }).await).await;
}

#[tokio::test]
async fn frame_protocol_0_and_routing_cookies() {
    let m = mock(MockConfig { frame_protocol: 0, cookies: true, ..Default::default() }).await;
    let c = connect(&m).await;
    assert!(c.is_routed());
    exercise(&m).await;
}

#[tokio::test]
async fn plain_tree_when_compressed_is_never_answered() {
    let m = mock(MockConfig { compressed_tree: false, ..Default::default() }).await;
    let mut o = opts(&m);
    o.probe_timeout = Duration::from_millis(200);
    let c = Client::connect(o).await.unwrap();
    assert!(c.tree().contains(JOINTS));
}

#[tokio::test]
async fn wrong_password_and_refused_login() {
    let m = mock(MockConfig::default()).await;
    let err = Client::connect(opts(&m).credentials("operator", "nope")).await.unwrap_err();
    assert!(matches!(err, Error::LoginRefused(StatusCode::WrongPassword)), "{err}");
    m.set_refuse_login(true);
    let err = Client::connect(opts(&m)).await.unwrap_err();
    assert!(matches!(err, Error::LoginRefused(_)), "{err}");
}

#[tokio::test]
async fn refusals_are_typed() {
    let m = mock(MockConfig::default()).await;
    let c = connect(&m).await;
    let err = c.set(JOINTS, [0.0f64; 6]).await.unwrap_err();
    assert!(matches!(err, Error::Status { status: StatusCode::PermissionDenied, .. }), "{err}");
    let err = c.get("root/nope").await.unwrap_err();
    assert!(matches!(err, Error::Status { status: StatusCode::WrongParameterPath, .. }), "{err}");
    assert!(matches!(c.set("root/nope", 1i32).await, Err(Error::UnknownPath(_))));
    assert!(matches!(c.set(params::DUMMY_INT, 1.5f64).await, Err(Error::Value { .. })));
    assert!(matches!(c.set(params::DUMMY_DOUBLE, [1.0f64, 2.0]).await, Err(Error::Value { .. })));
    let err = c.subscribe("bad", &["root/nope"], 1).await.unwrap_err();
    assert!(matches!(err, Error::Status { status: StatusCode::WrongParameterPath, .. }), "{err}");
    // An unreachable controller is a connect error, not a hang.
    let err = Client::connect(
        ConnectOptions::new("tcp://127.0.0.1:1:2").connect_timeout(Duration::from_secs(2)),
    )
    .await
    .unwrap_err();
    assert!(err.is_connection_problem(), "{err}");
}

#[tokio::test]
async fn no_reply_hits_the_deadline() {
    let m = mock(MockConfig::default()).await;
    let c = Client::connect(opts(&m).request_timeout(Duration::from_millis(300))).await.unwrap();
    m.set_stall_replies(true);
    let err = c.get(JOINTS).await.unwrap_err();
    assert!(matches!(err, Error::Timeout { .. }), "{err}");
    m.set_stall_replies(false);
    // The late reply of the abandoned request must not confuse the next one.
    assert_eq!(c.get(params::STATE).await.unwrap().value, Value::I32(vec![params::state::OFF]));
}

#[tokio::test]
async fn stalled_frames_time_out() {
    let m = mock(MockConfig::default()).await;
    let c = connect(&m).await;
    let mut sub = c.subscribe("j", &[JOINTS], 1).await.unwrap();
    sub.next_within(Duration::from_secs(2)).await.unwrap();
    m.set_publishing(false);
    // Frames already in flight drain first; then the stream must go quiet.
    let mut in_flight = 0;
    let err = loop {
        match sub.next_within(Duration::from_millis(200)).await {
            Ok(_) => in_flight += 1,
            Err(e) => break e,
        }
        assert!(in_flight < 5000, "frames kept coming after publishing stopped");
    };
    assert!(matches!(err, Error::Timeout { .. }), "{err}");
    m.set_publishing(true);
    sub.next_within(Duration::from_secs(2)).await.unwrap();
}

#[tokio::test]
async fn dropped_connection_then_reconnect() {
    let m = mock(MockConfig::default()).await;
    let c = connect(&m).await;
    let token = c.refresh_token().await.unwrap();
    assert_eq!(c.session_token().as_deref(), Some(token.as_str()));
    let mut sub = c.subscribe("j", &[JOINTS], 1).await.unwrap();
    sub.next_within(Duration::from_secs(2)).await.unwrap();
    m.drop_connections();
    let err = loop {
        match sub.next_within(Duration::from_secs(5)).await {
            Ok(_) => continue,
            Err(e) => break e,
        }
    };
    assert!(matches!(err, Error::Disconnected(_)), "{err}");
    let err = c.get(JOINTS).await.unwrap_err();
    assert!(err.is_connection_problem(), "{err}");
    assert!(!c.is_connected());
    c.reconnect().await.unwrap();
    assert!(c.is_connected());
    assert_eq!(c.get(JOINTS).await.unwrap().value.len(), 6);
    let mut sub = c.subscribe("j", &[JOINTS], 1).await.unwrap();
    sub.next_within(Duration::from_secs(2)).await.unwrap();
}

#[tokio::test]
async fn tls_pins_are_enforced() {
    for transport in [Transport::Tcp, Transport::Ws] {
        let m = mock(MockConfig { tls: true, transport, ..Default::default() }).await;
        let fp = hex::encode(m.cert_sha256.unwrap());
        let c = Client::connect(opts(&m).tls(TlsPin::from_fingerprint_hex(&fp).unwrap()))
            .await
            .unwrap();
        assert_eq!(c.get(JOINTS).await.unwrap().value.len(), 6);
        let mut sub = c.subscribe("j", &[JOINTS], 5).await.unwrap();
        sub.next_within(Duration::from_secs(2)).await.unwrap();

        let pem = m.cert_pem.clone().unwrap();
        Client::connect(opts(&m).tls(TlsPin::from_pem(pem.as_bytes()).unwrap())).await.unwrap();

        let wrong = TlsPin::from_fingerprint_hex(&"00".repeat(32)).unwrap();
        let err = Client::connect(opts(&m).tls(wrong)).await.unwrap_err();
        assert!(matches!(err, Error::Tls { .. }), "{err}");
        assert!(err.to_string().contains("pinned"), "{err}");

        let other = mock(MockConfig { tls: true, ..Default::default() }).await;
        let other_pin = TlsPin::from_pem(other.cert_pem.clone().unwrap().as_bytes()).unwrap();
        let err = Client::connect(opts(&m).tls(other_pin)).await.unwrap_err();
        assert!(matches!(err, Error::Tls { .. }), "{err}");

        let err = Client::connect(opts(&m)).await.unwrap_err();
        assert!(matches!(err, Error::TlsConfig(_)), "{err}");
    }
}

#[tokio::test]
async fn arm_follows_set_points_and_estop_freezes_it() {
    let m = mock(MockConfig::default()).await;
    let c = connect(&m).await;
    c.set(params::STATE_COMMAND, 2i32).await.unwrap();
    wait_for(&c, params::STATE, |v| v.as_i64() == Some(i64::from(params::state::ENGAGED))).await;
    let start = m.joints();
    let mut target = start;
    target[0] += 0.05;
    c.set(params::HOST_JOINT_POSITION, target).await.unwrap();
    wait_for(&c, JOINTS, |v| (v.as_f64s().unwrap()[0] - target[0]).abs() < 1e-3).await;

    m.raise_estop();
    assert_eq!(m.state(), params::state::ESTOP_OFF);
    let frozen = m.joints();
    let mut far = frozen;
    far[1] += 0.5;
    let err = c.set(params::HOST_JOINT_POSITION, far).await.unwrap_err();
    assert!(matches!(err, Error::Status { status: StatusCode::Failed, .. }), "{err}");
    let last = m.commands().into_iter().last().unwrap();
    assert!(!last.accepted && last.after_fault && last.path == params::HOST_JOINT_POSITION);
    // Engaging is refused until the stop is acknowledged.
    assert!(c.set(params::STATE_COMMAND, 2i32).await.is_err());
    c.set(params::STATE_COMMAND, 255i32).await.unwrap();
    assert_eq!(m.state(), params::state::OFF);
    assert_eq!(m.joints(), frozen);
}

#[tokio::test]
async fn session_token_is_refreshed_periodically() {
    let m = mock(MockConfig::default()).await;
    let mut o = opts(&m);
    o.token_refresh = Some(Duration::from_millis(50));
    let c = Client::connect(o).await.unwrap();
    assert!(c.session_token().is_some());
    let mut polls = 0;
    while m.requests_seen::<motorcortex::pb::GetSessionTokenMsg>() < 4 {
        polls += 1;
        assert!(polls < 1000, "token refresh never repeated");
        tokio::time::sleep(Duration::from_millis(10)).await;
    }
    c.close().await;
    assert_eq!(m.requests_seen::<motorcortex::pb::LogoutMsg>(), 1);
}

#[tokio::test]
async fn a_drop_wakes_a_pending_request_with_disconnected() {
    let m = mock(MockConfig::default()).await;
    // A deadline far beyond the test: only the drop can end this call.
    let c = Client::connect(opts(&m).request_timeout(Duration::from_secs(60))).await.unwrap();
    m.set_stall_replies(true);
    let pending = tokio::spawn({
        let c = c.clone();
        async move { c.get(JOINTS).await }
    });
    while m.requests_seen::<motorcortex::pb::GetParameterMsg>() == 0 {
        tokio::time::sleep(Duration::from_millis(5)).await;
    }
    m.drop_connections();
    let err = pending.await.unwrap().unwrap_err();
    assert!(matches!(err, Error::Disconnected(_)), "{err}");
}

#[tokio::test]
async fn wrong_peers_fail_the_handshake() {
    let m = mock(MockConfig::default()).await;
    // Ports swapped: the request channel reaches the publisher.
    let swapped = format!("tcp://127.0.0.1:{}:{}", m.sub_addr.port(), m.req_addr.port());
    let d = MockConfig::default();
    let err = Client::connect(ConnectOptions::new(swapped).credentials(d.login, d.password))
        .await
        .unwrap_err();
    assert!(matches!(err, Error::Handshake { .. }), "{err}");
    assert!(err.to_string().contains("protocol 32"), "{err}");

    // Something that is not an SP peer at all.
    let garbage = tokio::net::TcpListener::bind("127.0.0.1:0").await.unwrap();
    let port = garbage.local_addr().unwrap().port();
    tokio::spawn(async move {
        while let Ok((mut s, _)) = garbage.accept().await {
            use tokio::io::AsyncWriteExt;
            let _ = s.write_all(b"HTTP/1.1 400 Bad Request\r\n\r\n").await;
        }
    });
    let err = Client::connect(ConnectOptions::new(format!("tcp://127.0.0.1:{port}:{port}")))
        .await
        .unwrap_err();
    assert!(matches!(err, Error::Handshake { .. }), "{err}");
    let err = Client::connect(ConnectOptions::new(format!("ws://127.0.0.1:{port}:{port}")))
        .await
        .unwrap_err();
    assert!(matches!(err, Error::Handshake { .. }), "{err}");
}

#[tokio::test]
async fn oversized_replies_are_refused() {
    let m = mock(MockConfig::default()).await;
    let mut o = opts(&m);
    o.max_message_bytes = 512;
    let err = Client::connect(o).await.unwrap_err();
    assert!(err.is_connection_problem(), "{err}");
}

#[tokio::test]
async fn scheduled_estop_shows_in_frames() {
    let cfg = MockConfig {
        faults: motorcortex_mock::Faults {
            estop_after: Some(Duration::from_millis(300)),
            ..Default::default()
        },
        ..Default::default()
    };
    let m = mock(cfg).await;
    let c = connect(&m).await;
    let mut sub = c.subscribe("state", &[params::STATE], 10).await.unwrap();
    let mut frames = 0;
    loop {
        let f = sub.next_within(Duration::from_secs(2)).await.unwrap();
        if f.values[0] == Value::I32(vec![params::state::ESTOP_OFF]) {
            break;
        }
        frames += 1;
        assert!(frames < 2000, "the scheduled emergency stop never showed");
    }
}

#[tokio::test]
async fn motion_programs_are_sent_and_refused_under_estop() {
    use motorcortex::program::{move_j, program};
    let m = mock(MockConfig::default()).await;
    let c = connect(&m).await;
    let q = m.joints();
    let prog = program("p", 1, vec![move_j(1, &[q, q], 3.18, 6.37, 0.1)]);
    c.send_motion_program(&prog).await.unwrap();
    let last = m.commands().into_iter().last().unwrap();
    assert_eq!(
        (last.path.as_str(), last.values.clone(), last.accepted),
        ("motion_spec.MotionProgram", vec![1.0, 1.0], true)
    );
    m.raise_estop();
    let err = c.send_motion_program(&prog).await.unwrap_err();
    assert!(matches!(err, Error::Status { status: StatusCode::Failed, .. }), "{err}");
}

#[tokio::test]
async fn a_refused_request_answered_with_a_bare_status_is_typed() {
    let m = mock(MockConfig::default()).await;
    let c = connect(&m).await;
    let err = c.login("operator", "wrong").await.unwrap_err();
    assert!(matches!(err, Error::LoginRefused(StatusCode::WrongPassword)), "{err}");
    // The session is now logged out: the controller answers with a StatusMsg.
    let err = c.get(JOINTS).await.unwrap_err();
    assert!(matches!(err, Error::Status { status: StatusCode::UserNotLoggedIn, .. }), "{err}");
    let d = MockConfig::default();
    c.login(&d.login, &d.password).await.unwrap();
    assert_eq!(c.get(JOINTS).await.unwrap().value.len(), 6);
}
