//! Attacks beyond the first hardening round, over real TCP where the network is the point:
//! header counts and sizes (our JSON 431 and what hyper answers by itself beyond its
//! buffer), and DNS rebinding of a robot registered by host name (every connection resolves
//! again and re-checks every address; a fake resolver answers differently per call).

use std::net::SocketAddr;
use std::sync::atomic::{AtomicUsize, Ordering};
use std::sync::{Arc, Mutex};
use std::time::Duration;

use painter_proto::v1 as pb;
use painter_proto::v1::robot_agent_server::{RobotAgent, RobotAgentServer};
use portrait_service::config::Network;
use portrait_service::fleet::{Fleet, Resolve, check_one};
use portrait_service::robots::{RegisterError, Robots};
use portrait_service::store::Store;
use tokio::io::{AsyncReadExt, AsyncWriteExt};

/// One raw HTTP/1.1 exchange: the whole answer (the server closes or says `close`).
async fn raw_request(addr: SocketAddr, head: &[u8]) -> String {
    let mut s = tokio::net::TcpStream::connect(addr).await.unwrap();
    s.write_all(head).await.unwrap();
    let mut out = Vec::new();
    let _ = tokio::time::timeout(Duration::from_secs(30), s.read_to_end(&mut out)).await;
    String::from_utf8_lossy(&out).into_owned()
}

fn request_with_headers(n: usize, value_len: usize) -> Vec<u8> {
    let mut r = b"GET /healthz HTTP/1.1\r\nHost: x\r\nConnection: close\r\n".to_vec();
    let v = "v".repeat(value_len);
    for i in 0..n {
        r.extend_from_slice(format!("X-H{i}: {v}\r\n").as_bytes());
    }
    r.extend_from_slice(b"\r\n");
    r
}

fn json_431(answer: &str) -> bool {
    let Some((head, body)) = answer.split_once("\r\n\r\n") else { return false };
    let v: serde_json::Value = serde_json::from_str(body).unwrap_or_default();
    head.starts_with("HTTP/1.1 431")
        && head.to_ascii_lowercase().contains("content-type: application/json")
        && v["error"]["code"] == "headers_too_large"
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn too_many_or_too_large_headers_get_a_json_431_and_hyper_refuses_beyond_its_buffer() {
    let (_dir, addr, stop) = crate::hardening::serve(|_| {}).await;
    // Within bounds: answered.
    let ok = raw_request(addr, &request_with_headers(90, 10)).await;
    assert!(ok.starts_with("HTTP/1.1 200"), "{ok}");
    // More than 100 headers (hyper parses up to 200): our JSON answer.
    let many = raw_request(addr, &request_with_headers(150, 10)).await;
    assert!(json_431(&many), "{many}");
    // Few headers, 20 KiB of them: our JSON answer. (Between hyper's 64 KiB read buffer and
    // about 100 KiB, whose answer it is depends on how the bytes arrive.)
    let big = raw_request(addr, &request_with_headers(4, 5 * 1024)).await;
    assert!(json_431(&big), "{big}");
    // Beyond what hyper parses at all (over 200 headers, or 400 KiB of them) hyper
    // answers itself, before any of our code runs: a bare 431 without a body, then it closes.
    for r in [request_with_headers(250, 10), request_with_headers(100, 4 * 1024)] {
        let a = raw_request(addr, &r).await;
        assert!(a.starts_with("HTTP/1.1 431"), "{a}");
        assert!(!a.contains('{'), "hyper's own answer has no JSON body: {a}");
    }
    // The service is still there.
    let ok = raw_request(addr, &request_with_headers(1, 1)).await;
    assert!(ok.starts_with("HTTP/1.1 200"), "{ok}");
    stop.cancel();
}

/// An agent that only answers Info, counting the TCP connections it accepts; connections
/// are closed after `max_age`, so each later call needs a new one.
#[derive(Debug, Default)]
struct InfoOnly;

#[tonic::async_trait]
impl RobotAgent for InfoOnly {
    async fn info(
        &self,
        _: tonic::Request<pb::InfoRequest>,
    ) -> Result<tonic::Response<pb::InfoResponse>, tonic::Status> {
        Ok(tonic::Response::new(pb::InfoResponse {
            robot_id: "dns-arm".into(),
            model: "arm95".into(),
            driver: "sim".into(),
            canvas_width_mm: 210.0,
            canvas_height_mm: 297.0,
            calibrated: true,
            state: pb::AgentState::Idle as i32,
            ..Default::default()
        }))
    }

    type DrawStream = futures::stream::BoxStream<'static, Result<pb::DrawEvent, tonic::Status>>;

    async fn draw(
        &self,
        _: tonic::Request<pb::DrawRequest>,
    ) -> Result<tonic::Response<Self::DrawStream>, tonic::Status> {
        Err(tonic::Status::unimplemented("info only"))
    }

    async fn abort(
        &self,
        _: tonic::Request<pb::AbortRequest>,
    ) -> Result<tonic::Response<pb::AbortResponse>, tonic::Status> {
        Err(tonic::Status::unimplemented("info only"))
    }

    async fn get_drawing(
        &self,
        _: tonic::Request<pb::GetDrawingRequest>,
    ) -> Result<tonic::Response<pb::GetDrawingResponse>, tonic::Status> {
        Err(tonic::Status::unimplemented("info only"))
    }

    async fn reset(
        &self,
        _: tonic::Request<pb::ResetRequest>,
    ) -> Result<tonic::Response<pb::ResetResponse>, tonic::Status> {
        Err(tonic::Status::unimplemented("info only"))
    }

    async fn pause(
        &self,
        _: tonic::Request<pb::PauseRequest>,
    ) -> Result<tonic::Response<pb::PauseResponse>, tonic::Status> {
        Err(tonic::Status::unimplemented("info only"))
    }

    async fn resume(
        &self,
        _: tonic::Request<pb::ResumeRequest>,
    ) -> Result<tonic::Response<pb::ResumeResponse>, tonic::Status> {
        Err(tonic::Status::unimplemented("info only"))
    }

    async fn sheet_changed(
        &self,
        _: tonic::Request<pb::SheetChangedRequest>,
    ) -> Result<tonic::Response<pb::SheetChangedResponse>, tonic::Status> {
        Err(tonic::Status::unimplemented("info only"))
    }
}

/// Serves [`InfoOnly`] on `ip:0`; its address and the count of accepted connections.
async fn fake_agent(ip: [u8; 4], max_age: Duration) -> (SocketAddr, Arc<AtomicUsize>) {
    use futures::StreamExt;
    let listener = tokio::net::TcpListener::bind(SocketAddr::from((ip, 0))).await.unwrap();
    let addr = listener.local_addr().unwrap();
    let accepted = Arc::new(AtomicUsize::new(0));
    let n = accepted.clone();
    let incoming = tokio_stream::wrappers::TcpListenerStream::new(listener).inspect(move |c| {
        if c.is_ok() {
            n.fetch_add(1, Ordering::SeqCst);
        }
    });
    tokio::spawn(
        tonic::transport::Server::builder()
            .max_connection_age(max_age)
            .add_service(RobotAgentServer::new(InfoOnly))
            .serve_with_incoming(incoming),
    );
    (addr, accepted)
}

/// Answers every lookup with the addresses set last, counting lookups.
#[derive(Debug, Default)]
struct Scripted {
    answer: Mutex<Vec<SocketAddr>>,
    lookups: AtomicUsize,
}

impl Scripted {
    fn set(&self, addrs: &[SocketAddr]) {
        *self.answer.lock().unwrap() = addrs.to_vec();
    }
}

#[async_trait::async_trait]
impl Resolve for Scripted {
    async fn resolve(&self, _host: &str, _port: u16) -> std::io::Result<Vec<SocketAddr>> {
        self.lookups.fetch_add(1, Ordering::SeqCst);
        Ok(self.answer.lock().unwrap().clone())
    }
}

async fn robots_over(fleet: Fleet) -> (tempfile::TempDir, Robots) {
    let dir = tempfile::tempdir().unwrap();
    let store =
        Store::open(&format!("sqlite://{}", dir.path().join("r.db").display())).await.unwrap();
    let robots =
        Robots { store, fleet, rpc_timeout: Duration::from_secs(2), wake_dispatch: Arc::default() };
    (dir, robots)
}

/// Health polls until one needs a new connection (the resolver is asked again); its result.
async fn poll_until_resolved_again(fleet: &Fleet, id: &str, resolver: &Scripted) -> bool {
    let before = resolver.lookups.load(Ordering::SeqCst);
    for _ in 0..200 {
        let ok = check_one(fleet, id).await;
        if resolver.lookups.load(Ordering::SeqCst) > before {
            return ok;
        }
        tokio::time::sleep(Duration::from_millis(20)).await;
    }
    panic!("no health poll made a new connection");
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_robot_name_that_rebinds_outside_the_networks_is_refused_at_the_next_connection() {
    // The allowed network is 127.0.0.1 alone; 127.0.0.2 stands for a venue host outside it,
    // and runs an agent too, so a connection that went there would answer.
    let (inside, inside_conns) = fake_agent([127, 0, 0, 1], Duration::from_millis(50)).await;
    let (outside, outside_conns) = fake_agent([127, 0, 0, 2], Duration::from_secs(600)).await;
    let outside = SocketAddr::from(([127, 0, 0, 2], outside.port()));
    let resolver = Arc::new(Scripted::default());
    resolver.set(&[inside]);
    let fleet = Fleet::new(Duration::from_secs(2))
        .with_networks(vec![Network::parse("127.0.0.1/32").unwrap()])
        .with_resolver(resolver.clone());
    let (_dir, robots) = robots_over(fleet.clone()).await;
    let address = format!("http://arm.venue.test:{}", inside.port());
    let id = robots.register(Some("dns-arm"), &address, None, "api").await.unwrap();
    assert!(check_one(&fleet, &id).await, "healthy while the name resolves inside");
    assert!(inside_conns.load(Ordering::SeqCst) >= 1);

    // The name now points outside: the next connection is refused before it is made.
    resolver.set(&[outside]);
    assert!(!poll_until_resolved_again(&fleet, &id, &resolver).await);
    // One address outside among several is as bad as all of them.
    resolver.set(&[inside, outside]);
    assert!(!poll_until_resolved_again(&fleet, &id, &resolver).await);
    assert_eq!(outside_conns.load(Ordering::SeqCst), 0, "a connection reached the outside host");
    let view = fleet.view(&id).unwrap();
    assert!(!view.healthy);

    // Back inside: healthy again, through a fresh lookup.
    resolver.set(&[inside]);
    let mut healthy = false;
    for _ in 0..200 {
        if poll_until_resolved_again(&fleet, &id, &resolver).await {
            healthy = true;
            break;
        }
    }
    assert!(healthy, "a name that resolves inside again is used again");
    assert_eq!(outside_conns.load(Ordering::SeqCst), 0);

    // A registration while the name points outside is refused outright.
    resolver.set(&[outside]);
    let other = format!("http://other.venue.test:{}", inside.port());
    let e = robots.register(None, &other, None, "api").await.unwrap_err();
    assert!(matches!(e, RegisterError::NotAllowed(_)), "{e}");
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_robot_registered_as_localhost_resolves_through_the_system_and_is_checked() {
    let (agent, _) = fake_agent([127, 0, 0, 1], Duration::from_secs(600)).await;
    let address = format!("http://localhost:{}", agent.port());
    // Loopback is allowed by default: `localhost` (127.0.0.1 and perhaps ::1) passes.
    let fleet = Fleet::new(Duration::from_secs(2));
    let (_dir, robots) = robots_over(fleet.clone()).await;
    let id = robots.register(None, &address, None, "api").await.unwrap();
    assert_eq!(id, "dns-arm", "the agent's own id: it was reached");
    assert!(check_one(&fleet, &id).await);
    // With loopback left out of the networks, the same name is refused.
    let fleet = Fleet::new(Duration::from_secs(2))
        .with_networks(vec![Network::parse("10.0.0.0/8").unwrap()]);
    let (_dir2, robots) = robots_over(fleet.clone()).await;
    let e = robots.register(None, &address, None, "api").await.unwrap_err();
    assert!(matches!(e, RegisterError::NotAllowed(_)), "{e}");
    // A robot of this fleet added anyway (as a stored API robot would be on start) cannot
    // reach it either: the connection itself is checked.
    fleet.add("stored", &address, None, "api").unwrap();
    assert!(!check_one(&fleet, "stored").await);
}

/// The app in process over a temp database, fleet open to loopback callers (no admin key).
async fn app() -> (tempfile::TempDir, portrait_service::App) {
    use portrait_service::config::{Config, SketchBackendChoice};
    let dir = tempfile::tempdir().unwrap();
    let cfg = Config {
        database: format!("sqlite://{}", dir.path().join("a.db").display()),
        sketch_backend: SketchBackendChoice::Local,
        upload_rate_per_min: 0,
        ..Config::default()
    };
    let store = Store::open(&cfg.database).await.unwrap();
    let stages = portrait_service::stages::real_stages(&cfg).unwrap();
    (dir, portrait_service::App::new(cfg, store, stages))
}

fn post_json(path: &str, body: serde_json::Value) -> http::Request<axum::body::Body> {
    http::Request::post(path)
        .header(http::header::CONTENT_TYPE, "application/json")
        .body(axum::body::Body::from(body.to_string()))
        .unwrap()
}

/// What Schemathesis found: a token that cannot be a header value was a 500, and a reset of
/// a robot whose agent is not there was `robot_still_faulted`, as if the arm had refused.
#[tokio::test]
async fn a_token_that_is_no_header_value_is_a_400_and_an_absent_agent_is_unreachable() {
    let (_dir, app) = app().await;
    for token in ["line\nbreak", "ünïcode", "tab\there"] {
        let body = serde_json::json!({ "address": "127.0.0.1:9", "token": token });
        let (s, _, v) = crate::support::send_json(&app, post_json("/v1/robots", body)).await;
        assert_eq!(s, http::StatusCode::BAD_REQUEST, "{token:?}: {v}");
        assert_eq!(v["error"]["code"], "bad_request");
    }
    let long = "t".repeat(5000);
    let body = serde_json::json!({ "address": "127.0.0.1:9", "token": long });
    let (s, _, _) = crate::support::send_json(&app, post_json("/v1/robots", body)).await;
    assert_eq!(s, http::StatusCode::BAD_REQUEST);
    // Nothing listens on the discard port: the reset cannot reach the agent.
    let body = serde_json::json!({ "address": "127.0.0.1:9", "id": "gone", "token": "ok-token" });
    let (s, _, v) = crate::support::send_json(&app, post_json("/v1/robots", body)).await;
    assert_eq!(s, http::StatusCode::CREATED, "{v}");
    let reset =
        http::Request::post("/v1/robots/gone/reset").body(axum::body::Body::empty()).unwrap();
    let (s, _, v) = crate::support::send_json(&app, reset).await;
    assert_eq!(s, http::StatusCode::BAD_GATEWAY, "{v}");
    assert_eq!(v["error"]["code"], "robot_unreachable", "{v}");
}

/// Attacks tried on the binaries beyond the list, each answered in JSON: a wrong
/// method (axum answered an empty 405), a 15 MB JSON body on the robots endpoint (it was read
/// whole, up to the upload limit, and refused in plain text) and a body that never finishes.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn wrong_methods_huge_and_slow_json_bodies_get_json_errors() {
    let (_dir, addr, stop) = crate::hardening::serve(|c| {
        c.body_timeout = Duration::from_secs(1);
    })
    .await;
    let a = raw_request(
        addr,
        b"PUT /healthz HTTP/1.1\r\nHost: x\r\nConnection: close\r\nContent-Length: 0\r\n\r\n",
    )
    .await;
    assert!(a.starts_with("HTTP/1.1 405"), "{a}");
    assert!(a.to_ascii_lowercase().contains("allow: get"), "{a}");
    assert!(a.contains("\"method_not_allowed\""), "{a}");
    let a = raw_request(
        addr,
        b"PATCH /v1/robots HTTP/1.1\r\nHost: x\r\nConnection: close\r\nContent-Length: 0\r\n\r\n",
    )
    .await;
    assert!(a.starts_with("HTTP/1.1 405") && a.contains("\"method_not_allowed\""), "{a}");

    // 15 MB of JSON: refused after 64 KiB, not buffered whole.
    let body = format!("{{\"address\": \"127.0.0.1:9\", \"token\": \"{}\"}}", "t".repeat(15 << 20));
    let head = format!(
        "POST /v1/robots HTTP/1.1\r\nHost: x\r\nContent-Type: application/json\r\nContent-Length: {}\r\n\r\n",
        body.len()
    );
    let mut s = tokio::net::TcpStream::connect(addr).await.unwrap();
    s.write_all(head.as_bytes()).await.unwrap();
    // The server answers and closes before all of it is sent: a failed write is fine.
    let _ = s.write_all(body.as_bytes()).await;
    let mut out = Vec::new();
    let _ = tokio::time::timeout(Duration::from_secs(30), s.read_to_end(&mut out)).await;
    let a = String::from_utf8_lossy(&out);
    assert!(a.starts_with("HTTP/1.1 413") && a.contains("\"body_too_large\""), "{a}");

    // 10 of 100 announced bytes, then silence: 408 in JSON once the body timeout passes.
    let a = raw_request(
        addr,
        b"POST /v1/robots HTTP/1.1\r\nHost: x\r\nContent-Type: application/json\r\nContent-Length: 100\r\n\r\n{\"address\"",
    )
    .await;
    assert!(a.starts_with("HTTP/1.1 408") && a.contains("\"request_timeout\""), "{a}");
    stop.cancel();
}
