//! What several test modules share.

use std::path::PathBuf;

use axum::body::Body;
use http::{HeaderMap, Request, StatusCode};
use http_body_util::BodyExt;
use portrait_service::App;
use portrait_service::config::{Config, SketchBackendChoice};
use portrait_service::stages::real_stages;
use portrait_service::store::Store;
use serde_json::Value;
use tower::ServiceExt;

/// A photo of `tests/fixtures/` at the workspace root (licences in its LICENSES.md).
pub fn fixture(name: &str) -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../../tests/fixtures").join(name)
}

/// One request through the app's router, in process: status, headers and the whole body.
pub async fn send(app: &App, req: Request<Body>) -> (StatusCode, HeaderMap, Vec<u8>) {
    let resp = app.router().oneshot(req).await.unwrap();
    let status = resp.status();
    let headers = resp.headers().clone();
    let body = resp.into_body().collect().await.unwrap().to_bytes().to_vec();
    (status, headers, body)
}

/// [`send`], with a body that must be JSON.
pub async fn send_json(app: &App, req: Request<Body>) -> (StatusCode, HeaderMap, Value) {
    let (s, h, b) = send(app, req).await;
    let v = serde_json::from_slice(&b)
        .unwrap_or_else(|_| panic!("{s}: not JSON: {}", String::from_utf8_lossy(&b)));
    (s, h, v)
}

/// An app in process on a temp-file SQLite with the real pipeline and the local sketcher, no
/// upload rate limit; `tweak` changes the configuration first. The directory lives as long
/// as the returned guard.
pub async fn app_with(tweak: impl FnOnce(&mut Config)) -> (tempfile::TempDir, App) {
    let dir = tempfile::tempdir().unwrap();
    let mut cfg = Config {
        database: format!("sqlite://{}", dir.path().join("t.db").display()),
        sketch_backend: SketchBackendChoice::Local,
        upload_rate_per_min: 0,
        // In-process requests all come from one address; the tests of that cap set it.
        max_uploads_per_ip: 1000,
        ..Config::default()
    };
    tweak(&mut cfg);
    let store = Store::open(&cfg.database).await.unwrap();
    let stages = real_stages(&cfg).unwrap();
    (dir, App::new(cfg, store, stages))
}
