//! The service on an open network: fleet closed by default, clients isolated, every input
//! bounded (issue #8). In-process (`oneshot`), real pipeline, temp-file SQLite.

use std::net::SocketAddr;
use std::time::Duration;

use axum::body::Body;
use axum::extract::ConnectInfo;
use http::{Request, StatusCode, header};
use portrait_service::App;
use portrait_service::config::{Config, SketchBackendChoice};
use portrait_service::stages::real_stages;
use serde_json::Value;
use tower::ServiceExt;

const FACE: &[u8] = include_bytes!("../../../../tests/fixtures/matplotlib_grace_hopper.jpg");
const ADMIN: &str = "admin-secret";

struct T {
    _dir: tempfile::TempDir,
    app: App,
}

async fn setup(tweak: impl FnOnce(&mut Config)) -> T {
    let (dir, app) = crate::support::app_with(tweak).await;
    T { _dir: dir, app }
}

fn req(method: &str, path: &str, key: Option<&str>) -> http::request::Builder {
    let mut b = Request::builder().method(method).uri(path);
    if let Some(k) = key {
        b = b.header(header::AUTHORIZATION, format!("Bearer {k}"));
    }
    b
}

impl T {
    async fn send(&self, req: Request<Body>) -> (StatusCode, http::HeaderMap, Vec<u8>) {
        crate::support::send(&self.app, req).await
    }

    async fn json(&self, req: Request<Body>) -> (StatusCode, http::HeaderMap, Value) {
        crate::support::send_json(&self.app, req).await
    }

    async fn upload(
        &self,
        key: Option<&str>,
        idem: Option<&str>,
        photo: &[u8],
    ) -> (StatusCode, Value) {
        let mut b = req("POST", "/v1/jobs", key).header(header::CONTENT_TYPE, "image/jpeg");
        if let Some(i) = idem {
            b = b.header("idempotency-key", i);
        }
        let (s, _, v) = self.json(b.body(Body::from(photo.to_vec())).unwrap()).await;
        (s, v)
    }

    async fn get(&self, path: &str, key: Option<&str>) -> (StatusCode, Value) {
        let (s, _, v) = self.json(req("GET", path, key).body(Body::empty()).unwrap()).await;
        (s, v)
    }
}

fn from_peer(mut r: Request<Body>, ip: [u8; 4]) -> Request<Body> {
    r.extensions_mut().insert(ConnectInfo(SocketAddr::from((ip, 40000))));
    r
}

#[tokio::test]
async fn two_api_keys_never_see_each_others_jobs() {
    let t = setup(|c| {
        c.api_keys = vec!["key-a".into(), "key-b".into()];
        c.admin_key = Some(ADMIN.into());
    })
    .await;
    let (s, a) = t.upload(Some("key-a"), None, FACE).await;
    assert_eq!(s, StatusCode::ACCEPTED, "{a}");
    let id = a["id"].as_str().unwrap();
    for path in [
        format!("/v1/jobs/{id}"),
        format!("/v1/jobs/{id}/events"),
        format!("/v1/jobs/{id}/sketch.png"),
        format!("/v1/jobs/{id}/plan.json"),
    ] {
        let (s, v) = t.get(&path, Some("key-b")).await;
        assert_eq!(s, StatusCode::NOT_FOUND, "{path}: {v}");
        assert_eq!(v["error"]["code"], "not_found");
    }
    let cancel = req("POST", &format!("/v1/jobs/{id}/cancel"), Some("key-b"));
    let (s, _, _) = t.json(cancel.body(Body::empty()).unwrap()).await;
    assert_eq!(s, StatusCode::NOT_FOUND);
    let (_, list) = t.get("/v1/jobs", Some("key-b")).await;
    assert_eq!(list["jobs"].as_array().unwrap().len(), 0, "{list}");
    // The owner and the admin still see it (and the cache does not leak it afterwards).
    assert_eq!(t.get(&format!("/v1/jobs/{id}"), Some("key-a")).await.0, StatusCode::OK);
    assert_eq!(t.get(&format!("/v1/jobs/{id}"), Some("key-b")).await.0, StatusCode::NOT_FOUND);
    assert_eq!(t.get(&format!("/v1/jobs/{id}"), Some(ADMIN)).await.0, StatusCode::OK);
    let (_, list) = t.get("/v1/jobs", Some("key-a")).await;
    assert_eq!(list["jobs"].as_array().unwrap().len(), 1);
    let (_, list) = t.get("/v1/jobs", Some(ADMIN)).await;
    assert_eq!(list["jobs"].as_array().unwrap().len(), 1);
    // The same idempotency key under another client makes that client's own job.
    let (s1, j1) = t.upload(Some("key-a"), Some("k"), FACE).await;
    let (s2, j2) = t.upload(Some("key-b"), Some("k"), FACE).await;
    assert_eq!((s1, s2), (StatusCode::ACCEPTED, StatusCode::ACCEPTED));
    assert_ne!(j1["id"], j2["id"]);
}

#[tokio::test]
async fn with_keys_off_listing_is_for_the_admin_only() {
    let t = setup(|c| c.admin_key = Some(ADMIN.into())).await;
    let (s, a) = t.upload(None, None, FACE).await;
    assert_eq!(s, StatusCode::ACCEPTED);
    let (s, v) = t.get("/v1/jobs", None).await;
    assert_eq!(s, StatusCode::FORBIDDEN, "{v}");
    assert_eq!(v["error"]["code"], "forbidden");
    let (s, v) = t.get("/v1/jobs", Some(ADMIN)).await;
    assert_eq!(s, StatusCode::OK);
    assert_eq!(v["jobs"][0]["id"], a["id"]);
    // The job itself is reachable by its (unguessable) id.
    let id = a["id"].as_str().unwrap();
    assert_eq!(t.get(&format!("/v1/jobs/{id}"), None).await.0, StatusCode::OK);
    let uuid = uuid::Uuid::parse_str(id).unwrap();
    assert_eq!(uuid.get_version_num(), 4, "random ids, not time-ordered ones");
}

/// Without an admin key this machine is the operator (as for the keyless fleet), so the
/// operator page's list of failed drawings works here, and nowhere else.
#[tokio::test]
async fn with_no_admin_key_only_this_machine_lists_jobs() {
    let t = setup(|_| {}).await;
    let (s, a) = t.upload(None, None, FACE).await;
    assert_eq!(s, StatusCode::ACCEPTED);
    let here =
        |r: http::request::Builder| from_peer(r.body(Body::empty()).unwrap(), [127, 0, 0, 1]);
    let (s, _, v) = t.json(here(req("GET", "/v1/jobs?limit=5", None))).await;
    assert_eq!(s, StatusCode::OK, "{v}");
    assert_eq!(v["jobs"][0]["id"], a["id"]);
    // The operator page sends whatever was typed into its key box: with keys off, no key.
    let (s, _, _) = t.json(here(req("GET", "/v1/jobs", Some("anything")))).await;
    assert_eq!(s, StatusCode::OK);
    // Another machine, another site's page in a browser here, an unnamed proxy: refused.
    let far = from_peer(req("GET", "/v1/jobs", None).body(Body::empty()).unwrap(), [192, 0, 2, 7]);
    let (s, _, v) = t.json(far).await;
    assert_eq!((s, v["error"]["code"].as_str()), (StatusCode::FORBIDDEN, Some("forbidden")));
    for (name, value) in [
        ("origin", "https://evil.example"),
        ("host", "evil.example"),
        ("x-forwarded-for", "1.2.3.4"),
    ] {
        let (s, _, v) = t.json(here(req("GET", "/v1/jobs", None).header(name, value))).await;
        assert_eq!(s, StatusCode::FORBIDDEN, "{name}: {v}");
    }
}

#[tokio::test]
async fn an_idempotency_key_with_another_photo_is_a_conflict() {
    let t = setup(|_| {}).await;
    let (s, a) = t.upload(None, Some("photo-1"), FACE).await;
    assert_eq!(s, StatusCode::ACCEPTED);
    let mut other = FACE.to_vec();
    other.extend_from_slice(b"different");
    let (s, v) = t.upload(None, Some("photo-1"), &other).await;
    assert_eq!(s, StatusCode::CONFLICT, "{v}");
    assert_eq!(v["error"]["code"], "idempotency_conflict");
    let (s, b) = t.upload(None, Some("photo-1"), FACE).await;
    assert_eq!(s, StatusCode::OK);
    assert_eq!(a["id"], b["id"]);
}

#[tokio::test]
async fn the_fleet_is_closed_to_the_network_without_an_admin_key() {
    let t = setup(|c| c.api_keys = vec!["client".into()]).await;
    let add = || {
        req("POST", "/v1/robots", Some("client"))
            .header(header::CONTENT_TYPE, "application/json")
            .body(Body::from(r#"{"address": "127.0.0.1:9"}"#))
            .unwrap()
    };
    // A client key from another machine never opens the fleet.
    let (s, _, v) = t.json(from_peer(add(), [192, 168, 1, 20])).await;
    assert_eq!(s, StatusCode::FORBIDDEN, "{v}");
    let del = req("DELETE", "/v1/robots/x", Some("client")).body(Body::empty()).unwrap();
    assert_eq!(t.json(from_peer(del, [192, 168, 1, 20])).await.0, StatusCode::FORBIDDEN);
    // The operator on this machine may.
    let (s, _, v) = t.json(from_peer(add(), [127, 0, 0, 1])).await;
    assert_eq!(s, StatusCode::CREATED, "{v}");
}

#[tokio::test]
async fn a_reachable_listen_address_needs_an_admin_key_to_start() {
    let dir = tempfile::tempdir().unwrap();
    let cfg = Config {
        listen: "0.0.0.0:0".parse().unwrap(),
        database: format!("sqlite://{}", dir.path().join("s.db").display()),
        sketch_backend: SketchBackendChoice::Local,
        ..Config::default()
    };
    let stages = real_stages(&cfg).unwrap();
    let err = portrait_service::Service::build_with(cfg.clone(), stages.clone()).await.unwrap_err();
    assert!(format!("{err:#}").contains("admin key"), "{err:#}");
    // Each on its own file: a service holds its database's lock while its workers run.
    let db = |name: &str| format!("sqlite://{}", dir.path().join(name).display());
    let open = Config { insecure_open_fleet: true, database: db("open.db"), ..cfg.clone() };
    assert!(portrait_service::Service::build_with(open, stages.clone()).await.is_ok());
    let keyed = Config { admin_key: Some(ADMIN.into()), database: db("keyed.db"), ..cfg };
    assert!(portrait_service::Service::build_with(keyed, stages).await.is_ok());
}

#[tokio::test]
async fn robot_registration_is_restricted_and_duplicates_are_a_clean_409() {
    let t = setup(|_| {}).await;
    let post = |body: &str| {
        req("POST", "/v1/robots", None)
            .header(header::CONTENT_TYPE, "application/json")
            .body(Body::from(body.to_string()))
            .unwrap()
    };
    for addr in ["http://user:pw@127.0.0.1:9", "ftp://127.0.0.1:21", "file:///etc/passwd"] {
        let (s, _, v) = t.json(post(&format!(r#"{{"address": "{addr}"}}"#))).await;
        assert_eq!(s, StatusCode::BAD_REQUEST, "{addr}: {v}");
        assert_eq!(v["error"]["code"], "bad_address");
        assert!(!v.to_string().contains("pw"), "credentials are not echoed: {v}");
        let msg = v["error"]["message"].as_str().unwrap();
        assert!(msg.starts_with(char::is_uppercase) && msg.ends_with('.'), "a sentence: {msg}");
    }
    // Outside the allowed networks: refused before any connection, with a generic message.
    for addr in ["10.9.8.7:50051", "203.0.113.5:22", "[2001:db8::1]:80"] {
        let (s, _, v) = t.json(post(&format!(r#"{{"address": "{addr}"}}"#))).await;
        assert_eq!(s, StatusCode::BAD_REQUEST, "{addr}: {v}");
        let msg = v["error"]["message"].as_str().unwrap();
        assert!(!msg.contains("refused") && !msg.contains("timed out"), "{msg}");
    }
    assert_eq!(t.get("/v1/robots", None).await.1["robots"].as_array().unwrap().len(), 0);
    let (s, _, v) = t.json(post(r#"{"address": "127.0.0.1:9", "id": "arm-1"}"#)).await;
    assert_eq!(s, StatusCode::CREATED, "{v}");
    let (s, _, v) = t.json(post(r#"{"address": "127.0.0.1:10", "id": "arm-1"}"#)).await;
    assert_eq!(s, StatusCode::CONFLICT, "{v}");
    assert_eq!(v["error"]["code"], "robot_exists");
    assert!(!v.to_string().to_lowercase().contains("unique"), "{v}");
    // An operator-named network is allowed.
    let t = setup(|c| c.robot_networks.push("10.9.8.0/24".parse_net())).await;
    let (s, _, v) = t.json(post(r#"{"address": "10.9.8.7:1", "id": "lan"}"#)).await;
    assert!(s == StatusCode::CREATED, "{v}");
}

trait ParseNet {
    fn parse_net(&self) -> portrait_service::config::Network;
}

impl ParseNet for str {
    fn parse_net(&self) -> portrait_service::config::Network {
        portrait_service::config::Network::parse(self).unwrap()
    }
}

#[tokio::test]
async fn metrics_labels_stay_bounded() {
    let t = setup(|_| {}).await;
    for i in 0..50 {
        let r = Request::builder().method(format!("X{i}").as_str()).uri(format!("/nope/{i}"));
        t.send(r.body(Body::empty()).unwrap()).await;
    }
    let (_, _, body) = t.send(req("GET", "/metrics", None).body(Body::empty()).unwrap()).await;
    let text = String::from_utf8(body).unwrap();
    assert!(!text.contains("X17"), "a method became a label");
    assert!(!text.contains("/nope/"), "a path became a label");
    assert!(text.contains("method=\"other\""), "{text}");
}

#[tokio::test]
async fn every_answer_is_json_nosniff_and_the_page_has_a_csp() {
    let t = setup(|c| c.admin_key = Some(ADMIN.into())).await;
    let (s, h, v) = t
        .json(
            req("GET", "/v1/jobs?limit=99999999999999999999", Some(ADMIN))
                .body(Body::empty())
                .unwrap(),
        )
        .await;
    assert_eq!(s, StatusCode::BAD_REQUEST);
    assert_eq!(v["error"]["code"], "bad_limit");
    assert_eq!(h["x-content-type-options"], "nosniff");
    let (_, h, _) = t.send(req("GET", "/", None).body(Body::empty()).unwrap()).await;
    assert_eq!(h["x-content-type-options"], "nosniff");
    let csp = h[header::CONTENT_SECURITY_POLICY].to_str().unwrap();
    assert!(csp.contains("default-src 'self'") && csp.contains("frame-ancestors 'none'"), "{csp}");
    let (_, h, _) = t.send(req("GET", "/nope", None).body(Body::empty()).unwrap()).await;
    assert_eq!(h["x-content-type-options"], "nosniff");
}

#[tokio::test]
async fn the_backlog_is_reserved_before_the_photo_is_read() {
    let t = setup(|c| c.max_backlog = 5).await;
    let router = t.app.router();
    let uploads = (0..40).map(|_| {
        let r = router.clone();
        tokio::spawn(async move {
            let req = Request::post("/v1/jobs")
                .header(header::CONTENT_TYPE, "image/jpeg")
                .body(Body::from(FACE.to_vec()))
                .unwrap();
            let resp = r.oneshot(req).await.unwrap();
            (resp.status(), resp.headers().get(header::RETRY_AFTER).is_some())
        })
    });
    let mut accepted = 0;
    for u in futures::future::join_all(uploads).await {
        let (s, retry) = u.unwrap();
        match s {
            StatusCode::ACCEPTED => accepted += 1,
            StatusCode::SERVICE_UNAVAILABLE => assert!(retry, "503 says when to retry"),
            other => panic!("unexpected {other}"),
        }
    }
    assert!((1..=5).contains(&accepted), "{accepted} accepted with a backlog of 5");
    assert_eq!(t.app.store().backlog().await.unwrap(), accepted);
}

#[tokio::test]
async fn a_wait_for_a_face_slot_is_bounded() {
    let t = setup(|c| c.face_wait = Duration::from_millis(1)).await;
    let router = t.app.router();
    let uploads = (0..12).map(|_| {
        let r = router.clone();
        tokio::spawn(async move {
            let req = Request::post("/v1/jobs")
                .header(header::CONTENT_TYPE, "image/jpeg")
                .body(Body::from(FACE.to_vec()))
                .unwrap();
            let resp = r.oneshot(req).await.unwrap();
            (resp.status(), resp.headers().get(header::RETRY_AFTER).cloned())
        })
    });
    let mut busy = 0;
    for u in futures::future::join_all(uploads).await {
        let (s, retry) = u.unwrap();
        assert!(s == StatusCode::ACCEPTED || s == StatusCode::SERVICE_UNAVAILABLE, "{s}");
        if s == StatusCode::SERVICE_UNAVAILABLE {
            assert!(retry.is_some());
            busy += 1;
        }
    }
    assert!(busy > 0, "12 uploads at once on a few slots with a 1 ms wait: some are refused");
}

/// A real listener on 127.0.0.1:0 with these settings; returns its address and stop token.
pub(crate) async fn serve(
    tweak: impl FnOnce(&mut Config),
) -> (tempfile::TempDir, SocketAddr, tokio_util::sync::CancellationToken) {
    let dir = tempfile::tempdir().unwrap();
    let mut cfg = Config {
        listen: "127.0.0.1:0".parse().unwrap(),
        database: format!("sqlite://{}", dir.path().join("net.db").display()),
        sketch_backend: SketchBackendChoice::Local,
        ..Config::default()
    };
    tweak(&mut cfg);
    let stages = real_stages(&cfg).unwrap();
    let svc = portrait_service::Service::build_with(cfg, stages).await.unwrap();
    let addr = svc.local_addr();
    let stop = svc.shutdown_token();
    tokio::spawn(svc.run_until_stopped());
    (dir, addr, stop)
}

/// Waits (bounded) until the server closes `s`; true when it did.
async fn closed_by_server(s: &mut tokio::net::TcpStream, within: Duration) -> bool {
    use tokio::io::AsyncReadExt;
    let mut buf = [0u8; 4096];
    let deadline = tokio::time::Instant::now() + within;
    loop {
        match tokio::time::timeout_at(deadline, s.read(&mut buf)).await {
            Ok(Ok(0)) | Ok(Err(_)) => return true,
            Ok(Ok(_)) => continue, // a 408/400 answer before the close is fine
            Err(_) => return false,
        }
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn two_hundred_slow_connections_are_closed_by_the_timeouts() {
    use tokio::io::AsyncWriteExt;
    let (_dir, addr, stop) = serve(|c| {
        c.header_timeout = Duration::from_secs(1);
        c.body_timeout = Duration::from_secs(1);
        c.max_conns_per_ip = 1000;
    })
    .await;
    let mut conns = Vec::new();
    for i in 0..200 {
        let mut s = tokio::net::TcpStream::connect(addr).await.unwrap();
        if i % 2 == 0 {
            // Slow headers: never finished.
            s.write_all(b"GET /healthz HTTP/1.1\r\nHost: x\r\nX-Slow: ").await.unwrap();
        } else {
            // Slow body: 10 of 1000 announced bytes.
            s.write_all(b"POST /v1/jobs HTTP/1.1\r\nHost: x\r\nContent-Type: image/jpeg\r\nContent-Length: 1000\r\n\r\n0123456789").await.unwrap();
        }
        conns.push(s);
    }
    // Idle keep-alive: one full request, then silence.
    let mut idle = tokio::net::TcpStream::connect(addr).await.unwrap();
    idle.write_all(b"GET /healthz HTTP/1.1\r\nHost: x\r\n\r\n").await.unwrap();
    conns.push(idle);
    let mut open = 0;
    for s in &mut conns {
        if !closed_by_server(s, Duration::from_secs(20)).await {
            open += 1;
        }
    }
    assert_eq!(open, 0, "{open} of {} connections still open", conns.len());
    stop.cancel();
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn connections_per_client_ip_are_capped() {
    let (_dir, addr, stop) = serve(|c| {
        c.header_timeout = Duration::from_secs(120);
        c.max_conns_per_ip = 3;
    })
    .await;
    let mut held = Vec::new();
    for _ in 0..3 {
        held.push(tokio::net::TcpStream::connect(addr).await.unwrap());
    }
    // Let the server accept the first three before the fourth arrives.
    let ok = reqwest_like_get(addr).await;
    assert!(!ok, "a fourth connection from the same address is refused");
    drop(held);
    let mut tries = 0;
    while !reqwest_like_get(addr).await {
        tries += 1;
        assert!(tries < 100, "places are given back when connections close");
        tokio::time::sleep(Duration::from_millis(50)).await;
    }
    stop.cancel();
}

/// One `GET /healthz` on a new connection; true when it was answered 200.
async fn reqwest_like_get(addr: SocketAddr) -> bool {
    use tokio::io::{AsyncReadExt, AsyncWriteExt};
    let Ok(mut s) = tokio::net::TcpStream::connect(addr).await else { return false };
    if s.write_all(b"GET /healthz HTTP/1.1\r\nHost: x\r\nConnection: close\r\n\r\n").await.is_err()
    {
        return false;
    }
    let mut out = Vec::new();
    match tokio::time::timeout(Duration::from_secs(10), s.read_to_end(&mut out)).await {
        Ok(Ok(_)) => out.starts_with(b"HTTP/1.1 200"),
        _ => false,
    }
}

/// A keyless fleet trusts callers on this machine; a browser here showing another site's page
/// is on this machine too, and must not be taken for the operator.
#[tokio::test]
async fn a_page_of_another_site_cannot_use_the_keyless_fleet() {
    let t = setup(|_| {}).await;
    let add = |id: &str, headers: &[(&str, &str)], content_type: &str| {
        let mut b = req("POST", "/v1/robots", None).header(header::CONTENT_TYPE, content_type);
        for (k, v) in headers {
            b = b.header(*k, *v);
        }
        let port = 9000 + id.bytes().map(u16::from).sum::<u16>();
        let body = format!(r#"{{"address": "127.0.0.1:{port}", "id": "{id}"}}"#);
        from_peer(b.body(Body::from(body)).unwrap(), [127, 0, 0, 1])
    };
    let json = "application/json";
    let refused: &[(&str, &[(&str, &str)])] = &[
        ("origin", &[("host", "127.0.0.1:8080"), ("origin", "http://evil.example")]),
        ("port", &[("host", "127.0.0.1:8080"), ("origin", "http://127.0.0.1:8081")]),
        ("null", &[("host", "127.0.0.1:8080"), ("origin", "null")]),
        ("rebound", &[("host", "evil.example:8080"), ("origin", "http://evil.example:8080")]),
        ("rebound-ip", &[("host", "192.0.2.7:8080")]),
        ("fetch-site", &[("host", "localhost:8080"), ("sec-fetch-site", "cross-site")]),
    ];
    for (id, headers) in refused {
        let (s, _, v) = t.json(add(id, headers, json)).await;
        assert_eq!(s, StatusCode::FORBIDDEN, "{id}: {v}");
        assert_eq!(v["error"]["code"], "forbidden", "{id}");
        assert!(v["error"]["message"].as_str().unwrap().contains("--admin-key"), "{v}");
    }
    // Reading the fleet through a rebound name is refused as well, and so is a body-less POST.
    let get = req("GET", "/v1/robots", None).header("host", "evil.example").body(Body::empty());
    let (s, _, _) = t.json(from_peer(get.unwrap(), [127, 0, 0, 1])).await;
    assert_eq!(s, StatusCode::FORBIDDEN);
    let reset = req("POST", "/v1/robots/x/reset", None)
        .header("host", "127.0.0.1:8080")
        .header("origin", "http://evil.example")
        .body(Body::empty());
    let (s, _, _) = t.json(from_peer(reset.unwrap(), [127, 0, 0, 1])).await;
    assert_eq!(s, StatusCode::FORBIDDEN);
    assert_eq!(t.get("/v1/robots", None).await.1["robots"].as_array().unwrap().len(), 0);
    // A JSON body that says it is something else is refused even from the service's page:
    // a form or `text/plain` is what another site's page can send without asking.
    let own = [("host", "127.0.0.1:8080"), ("origin", "http://127.0.0.1:8080")];
    for ct in ["text/plain", "application/x-www-form-urlencoded", "multipart/form-data; boundary=x"]
    {
        let (s, _, v) = t.json(add("plain", &own, ct)).await;
        assert_eq!(s, StatusCode::UNSUPPORTED_MEDIA_TYPE, "{ct}: {v}");
        assert_eq!(v["error"]["code"], "not_json");
    }
    // The service's own page, a local tool by name or by address, and curl all may.
    let allowed: &[(&str, &[(&str, &str)], &str)] = &[
        ("page", &own, "application/json; charset=utf-8"),
        ("by-name", &[("host", "localhost:8080"), ("origin", "http://localhost:8080")], json),
        ("v6", &[("host", "[::1]:8080"), ("sec-fetch-site", "same-origin")], json),
        ("curl", &[("host", "127.0.0.1:8080")], json),
        ("alias", &[("host", "painter:8080"), ("origin", "http://painter:8080")], json),
        ("in-process", &[], json),
    ];
    for (id, headers, ct) in allowed {
        let (s, _, v) = t.json(add(id, headers, ct)).await;
        assert_eq!(s, StatusCode::CREATED, "{id}: {v}");
    }
}

#[tokio::test]
async fn wrong_keys_are_limited_per_address_and_a_right_one_cannot_be_told_apart() {
    let t = setup(|c| {
        c.api_keys = vec!["client-key-0123456789".into()];
        c.admin_key = Some(ADMIN.into());
    })
    .await;
    let robots = |key: &str, ip: [u8; 4]| {
        from_peer(req("GET", "/v1/robots", Some(key)).body(Body::empty()).unwrap(), ip)
    };
    let mut refused = 0;
    let mut first_429 = None;
    for i in 0..30 {
        let (s, h, v) = t.json(robots(&format!("guess-{i}"), [192, 168, 1, 50])).await;
        match s {
            StatusCode::UNAUTHORIZED => refused += 1,
            StatusCode::TOO_MANY_REQUESTS => {
                assert!(h.contains_key(header::RETRY_AFTER), "{v}");
                assert!(v["error"]["message"].as_str().unwrap().contains("wrong API keys"), "{v}");
                first_429.get_or_insert(i);
            }
            other => panic!("guess {i}: {other} {v}"),
        }
    }
    assert_eq!(first_429, Some(10), "ten wrong keys are answered 401 first");
    assert_eq!(refused, 10);
    // The right key from that address is answered the same as a wrong one now.
    let (s, _, _) = t.json(robots(ADMIN, [192, 168, 1, 50])).await;
    assert_eq!(s, StatusCode::TOO_MANY_REQUESTS);
    // Another address is not held back, and a client endpoint counts wrong keys the same way.
    let (s, _, v) = t.json(robots(ADMIN, [192, 168, 1, 51])).await;
    assert_eq!(s, StatusCode::OK, "{v}");
    let job = |key: &str| {
        from_peer(req("GET", "/v1/jobs/x", Some(key)).body(Body::empty()).unwrap(), [10, 0, 0, 9])
    };
    for _ in 0..10 {
        assert_eq!(t.json(job("nope")).await.0, StatusCode::UNAUTHORIZED);
    }
    assert_eq!(t.json(job("client-key-0123456789")).await.0, StatusCode::TOO_MANY_REQUESTS);
    // No key at all is not a guess.
    for _ in 0..20 {
        let r =
            from_peer(req("GET", "/v1/jobs/x", None).body(Body::empty()).unwrap(), [10, 0, 0, 8]);
        assert_eq!(t.json(r).await.0, StatusCode::UNAUTHORIZED);
    }
}

#[test]
fn keys_that_cannot_be_sent_are_refused_at_start_and_short_ones_warned_of() {
    let with = |admin: Option<&str>, clients: &[&str]| Config {
        admin_key: admin.map(str::to_string),
        api_keys: clients.iter().map(|k| k.to_string()).collect(),
        ..Config::default()
    };
    for (admin, clients) in [
        (Some(" "), &[][..]),
        (Some(""), &[]),
        (Some("admin key with spaces"), &[]),
        (None, &["caf\u{e9}-key-0123456789"]),
        (Some("same-key-0123456789"), &["same-key-0123456789"]),
    ] {
        assert!(with(admin, clients).check_secure().is_err(), "{admin:?} {clients:?}");
    }
    let ok = with(Some("a-long-random-admin-key"), &["client-key-0123456789"]);
    assert!(ok.check_secure().is_ok());
    assert!(ok.weak_keys().is_empty());
    assert_eq!(with(Some("short"), &["tiny"]).weak_keys(), ["--admin-key", "--api-key"]);
}

/// A request body that never ends: one byte, then nothing.
fn stalled_body(first: &'static [u8]) -> Body {
    let once =
        futures::stream::once(async move { Ok::<_, std::io::Error>(bytes::Bytes::from(first)) });
    Body::from_stream(futures::StreamExt::chain(once, futures::stream::pending()))
}

#[tokio::test]
async fn one_address_holds_only_its_share_of_the_uploads_in_progress() {
    let t = setup(|c| c.max_uploads_per_ip = 2).await;
    let router = t.app.router();
    let upload = |body: Body, ip: [u8; 4]| {
        from_peer(
            Request::post("/v1/jobs")
                .header(header::CONTENT_TYPE, "image/jpeg")
                .body(body)
                .unwrap(),
            ip,
        )
    };
    // Two uploads from one address whose bodies stall hold their two places.
    let stalled: Vec<_> = (0..2)
        .map(|_| {
            let r = router.clone();
            let req = upload(stalled_body(b"\xff"), [192, 168, 7, 7]);
            tokio::spawn(async move { r.oneshot(req).await })
        })
        .collect();
    // The stalled uploads take their places while this task sleeps; a probe from the same
    // address that came first is accepted and gives its place back.
    let mut tries = 0;
    let v = loop {
        tokio::time::sleep(Duration::from_millis(20)).await;
        let (s, h, v) = t.json(upload(Body::from(FACE.to_vec()), [192, 168, 7, 7])).await;
        if s == StatusCode::TOO_MANY_REQUESTS {
            assert!(h.contains_key(header::RETRY_AFTER));
            break v;
        }
        assert_eq!(s, StatusCode::ACCEPTED, "{v}");
        tries += 1;
        assert!(tries < 200, "the stalled uploads never took their places");
    };
    assert!(stalled.iter().all(|h| !h.is_finished()), "both stalled uploads still wait");
    assert_eq!(v["error"]["code"], "rate_limited");
    assert!(v["error"]["message"].as_str().unwrap().contains("already sending 2 photos"), "{v}");
    // Another visitor is not turned away.
    let (s, _, v) = t.json(upload(Body::from(FACE.to_vec()), [192, 168, 7, 8])).await;
    assert_eq!(s, StatusCode::ACCEPTED, "{v}");
    // Once the stalled uploads end, their address may send again.
    for h in stalled {
        h.abort();
        let _ = h.await;
    }
    let (s, _, v) = t.json(upload(Body::from(FACE.to_vec()), [192, 168, 7, 7])).await;
    assert_eq!(s, StatusCode::ACCEPTED, "{v}");
}

#[tokio::test]
async fn a_json_body_trickled_in_is_cut_off_at_the_body_deadline() {
    let t = setup(|c| c.body_timeout = Duration::from_millis(600)).await;
    // A byte every 100 ms: each chunk would restart a per-chunk timer.
    let drip = futures::stream::unfold((), |()| async {
        tokio::time::sleep(Duration::from_millis(100)).await;
        Some((Ok::<_, std::io::Error>(bytes::Bytes::from_static(b" ")), ()))
    });
    let r = req("POST", "/v1/robots", None)
        .header(header::CONTENT_TYPE, "application/json")
        .body(Body::from_stream(drip))
        .unwrap();
    let (s, _, v) = tokio::time::timeout(Duration::from_secs(30), t.json(r))
        .await
        .expect("the body deadline ends the request");
    assert_eq!(s, StatusCode::REQUEST_TIMEOUT, "{v}");
    assert_eq!(v["error"]["code"], "request_timeout");
}

/// Behind a reverse proxy named by `--trusted-proxy`, callers are told apart by the address
/// the proxy forwards: one visitor guessing keys does not lock the operator out, and the
/// proxy is never taken for this machine's own tool.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn behind_a_trusted_proxy_each_forwarded_client_is_its_own_caller() {
    let (_dir, addr, stop) = serve(|c| {
        c.admin_key = Some(ADMIN.into());
        c.trusted_proxies = vec![portrait_service::config::Network::parse("127.0.0.1/32").unwrap()];
        c.max_conns_per_ip = 2;
    })
    .await;
    let http = reqwest::Client::builder().pool_max_idle_per_host(0).build().unwrap();
    let robots = |key: &str, client: &str| {
        http.get(format!("http://{addr}/v1/robots"))
            .bearer_auth(key)
            .header("x-forwarded-for", format!("6.6.6.6, {client}"))
            .send()
    };
    for i in 0..12 {
        let r = robots(&format!("guess-{i}"), "192.0.2.66").await.unwrap();
        let want = if i < 10 { 401 } else { 429 };
        assert_eq!(r.status().as_u16(), want, "guess {i}");
    }
    // The guesser is held back; the operator behind the same proxy is not.
    assert_eq!(robots(ADMIN, "192.0.2.66").await.unwrap().status().as_u16(), 429);
    assert_eq!(robots(ADMIN, "192.0.2.10").await.unwrap().status().as_u16(), 200);
    // What a client writes before the proxy's entry is not believed: a new left-most
    // address does not give the guesser a fresh allowance.
    let spoof = http
        .get(format!("http://{addr}/v1/robots"))
        .bearer_auth(ADMIN)
        .header("x-forwarded-for", "192.0.2.99, 192.0.2.66")
        .send()
        .await
        .unwrap();
    assert_eq!(spoof.status().as_u16(), 429);
    // The proxy carries many visitors' connections: the per-address cap is not its to hold.
    let mut held = Vec::new();
    for _ in 0..4 {
        held.push(tokio::net::TcpStream::connect(addr).await.unwrap());
    }
    assert!(reqwest_like_get(addr).await, "a trusted proxy's connections are not capped");
    drop(held);
    stop.cancel();

    // Without an admin key, a proxied call is never this machine's own tool.
    let (_dir, addr, stop) = serve(|c| {
        c.trusted_proxies = vec![portrait_service::config::Network::parse("127.0.0.1/32").unwrap()];
    })
    .await;
    let via = |fwd: Option<&str>| {
        let mut b = http.get(format!("http://{addr}/v1/robots"));
        if let Some(f) = fwd {
            b = b.header("x-forwarded-for", f);
        }
        b.send()
    };
    let r = via(Some("192.0.2.7")).await.unwrap();
    assert_eq!(r.status().as_u16(), 403);
    let v: Value = r.json().await.unwrap();
    assert!(v["error"]["message"].as_str().unwrap().contains("admin key"), "{v}");
    assert_eq!(via(None).await.unwrap().status().as_u16(), 403, "a proxy naming nobody");
    stop.cancel();

    // A proxy on this machine that nobody named is refused the keyless fleet, with the fix.
    let (_dir, addr, stop) = serve(|_| {}).await;
    let r = http
        .get(format!("http://{addr}/v1/robots"))
        .header("x-real-ip", "192.0.2.7")
        .send()
        .await
        .unwrap();
    assert_eq!(r.status().as_u16(), 403);
    let v: Value = r.json().await.unwrap();
    assert!(v["error"]["message"].as_str().unwrap().contains("--trusted-proxy"), "{v}");
    let plain = http.get(format!("http://{addr}/v1/robots")).send().await.unwrap();
    assert_eq!(plain.status().as_u16(), 200);
    stop.cancel();
}

/// Writes a whole upload of `len` bytes on a new connection, then reads the answer: the way a
/// reverse proxy that buffers the body sends it. `None` when the connection broke first.
async fn upload_whole(addr: SocketAddr, len: usize, extra: &str) -> Option<String> {
    use tokio::io::{AsyncReadExt, AsyncWriteExt};
    let mut s = tokio::net::TcpStream::connect(addr).await.ok()?;
    let head = format!(
        "POST /v1/jobs HTTP/1.1\r\nHost: x\r\nContent-Type: image/jpeg\r\n\
         Content-Length: {len}\r\n{extra}Connection: close\r\n\r\n"
    );
    s.write_all(head.as_bytes()).await.ok()?;
    let body = vec![0xA5u8; len];
    s.write_all(&body).await.ok()?;
    let mut out = Vec::new();
    tokio::time::timeout(Duration::from_secs(30), s.read_to_end(&mut out)).await.ok()?.ok()?;
    Some(String::from_utf8_lossy(&out).into_owned())
}

/// A refusal decided before the photo is read (rate limit, backlog, wrong key) still reaches a
/// client that sends the whole body before it reads: the service reads and drops the body,
/// within the upload limit and the body deadline, instead of resetting the connection under
/// the answer (which a proxy turns into its own 502 page).
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn an_early_refusal_reaches_a_client_that_sends_the_whole_body_first() {
    let (_dir, addr, stop) = serve(|c| {
        c.upload_rate_per_min = 1;
        c.upload_burst = 1;
        c.max_upload_bytes = 4 * 1024 * 1024;
    })
    .await;
    let first = upload_whole(addr, 1000, "").await.expect("first answer");
    // Not a photo, but it takes the one upload the minute allows.
    assert!(first.starts_with("HTTP/1.1 415"), "{first}");
    for round in 0..3 {
        let answer = upload_whole(addr, 3 * 1024 * 1024, "").await;
        let answer = answer.unwrap_or_else(|| panic!("round {round}: the connection was reset"));
        assert!(answer.starts_with("HTTP/1.1 429"), "{answer}");
        assert!(answer.contains("\"rate_limited\""), "{answer}");
    }
    // Read to its end, the connection carries the next request as well.
    {
        use tokio::io::{AsyncReadExt, AsyncWriteExt};
        let mut s = tokio::net::TcpStream::connect(addr).await.unwrap();
        let body = vec![0x5Au8; 512 * 1024];
        for last in [false, true] {
            let close = if last { "Connection: close\r\n" } else { "" };
            let head = format!(
                "POST /v1/jobs HTTP/1.1\r\nHost: x\r\nContent-Type: image/jpeg\r\n\
                 Content-Length: {}\r\n{close}\r\n",
                body.len()
            );
            s.write_all(head.as_bytes()).await.unwrap();
            s.write_all(&body).await.unwrap();
        }
        let mut out = Vec::new();
        tokio::time::timeout(Duration::from_secs(30), s.read_to_end(&mut out))
            .await
            .unwrap()
            .unwrap();
        let out = String::from_utf8_lossy(&out);
        assert_eq!(out.matches("HTTP/1.1 429").count(), 2, "{out}");
    }
    // A client that waits for `100 Continue` is answered without sending the photo at all.
    {
        use tokio::io::{AsyncReadExt, AsyncWriteExt};
        let mut s = tokio::net::TcpStream::connect(addr).await.unwrap();
        s.write_all(
            b"POST /v1/jobs HTTP/1.1\r\nHost: x\r\nContent-Type: image/jpeg\r\n\
              Content-Length: 3000000\r\nExpect: 100-continue\r\n\r\n",
        )
        .await
        .unwrap();
        let mut buf = vec![0u8; 4096];
        let n =
            tokio::time::timeout(Duration::from_secs(10), s.read(&mut buf)).await.unwrap().unwrap();
        let head = String::from_utf8_lossy(&buf[..n]);
        assert!(head.starts_with("HTTP/1.1 429"), "{head}");
    }
    stop.cancel();
}
