//! REST API tests in-process (`oneshot`), with the real pipeline (Haar + local sketcher +
//! planner) and a temp-file SQLite; workers are stepped by hand so each state is observable.

use axum::body::Body;
use http::{Request, StatusCode, header};
use portrait_service::App;
use portrait_service::config::Config;
use portrait_service::workers::{plan_once, sketch_once};
use serde_json::Value;

const FACE: &[u8] = include_bytes!("../../../../tests/fixtures/matplotlib_grace_hopper.jpg");

struct T {
    _dir: tempfile::TempDir,
    state: App,
}

async fn setup(tweak: impl FnOnce(&mut Config)) -> T {
    let (dir, app) = crate::support::app_with(tweak).await;
    T { _dir: dir, state: app }
}

fn blank_png(w: u32, h: u32) -> Vec<u8> {
    let img = image::GrayImage::from_pixel(w, h, image::Luma([200]));
    let mut out = Vec::new();
    img.write_to(&mut std::io::Cursor::new(&mut out), image::ImageFormat::Png).unwrap();
    out
}

impl T {
    async fn send(&self, req: Request<Body>) -> (StatusCode, http::HeaderMap, Vec<u8>) {
        crate::support::send(&self.state, req).await
    }

    async fn json(&self, req: Request<Body>) -> (StatusCode, http::HeaderMap, Value) {
        crate::support::send_json(&self.state, req).await
    }

    async fn upload(
        &self,
        body: Vec<u8>,
        extra: &[(&str, &str)],
    ) -> (StatusCode, http::HeaderMap, Value) {
        let mut b = Request::post("/v1/jobs").header(header::CONTENT_TYPE, "image/jpeg");
        for (k, v) in extra {
            b = b.header(*k, *v);
        }
        self.json(b.body(Body::from(body)).unwrap()).await
    }

    async fn get(&self, path: &str) -> (StatusCode, http::HeaderMap, Value) {
        self.json(Request::get(path).body(Body::empty()).unwrap()).await
    }

    /// GET with the admin key (listing jobs needs it when clients have no keys).
    async fn admin_get(&self, path: &str) -> (StatusCode, http::HeaderMap, Value) {
        let req = Request::get(path).header(header::AUTHORIZATION, format!("Bearer {ADMIN}"));
        self.json(req.body(Body::empty()).unwrap()).await
    }
}

const ADMIN: &str = "admin-secret";

fn with_admin(c: &mut Config) {
    c.admin_key = Some(ADMIN.into());
}

fn assert_error(v: &Value, code: &str) {
    assert_eq!(v["error"]["code"], code, "{v}");
    assert!(v["error"]["message"].as_str().is_some_and(|m| !m.is_empty()), "{v}");
}

#[tokio::test]
async fn upload_sketch_plan_ready_with_artifacts() {
    let t = setup(|_| {}).await;
    let (s, h, job) = t.upload(FACE.to_vec(), &[]).await;
    assert_eq!(s, StatusCode::ACCEPTED, "{job}");
    let id = job["id"].as_str().unwrap().to_string();
    assert_eq!(h[header::LOCATION], format!("/v1/jobs/{id}"));
    assert_eq!(job["state"], "queued");
    assert_eq!(job["queue_position"], 1);
    for k in ["created_at", "updated_at", "timings_ms", "robot_id", "progress", "error", "links"] {
        assert!(job.get(k).is_some(), "missing {k}: {job}");
    }
    assert!(job["timings_ms"]["face"].as_f64().unwrap() > 0.0);
    assert!(job["timings_ms"]["sketch"].is_null());
    assert_eq!(job["progress"]["strokes_done"], 0);

    // Read twice (the second from the cache), then a worker moves it: the next read sees it.
    for _ in 0..2 {
        assert_eq!(t.get(&format!("/v1/jobs/{id}")).await.2["state"], "queued");
    }
    assert!(sketch_once(t.state.workers()).await.unwrap());
    let (_, _, job) = t.get(&format!("/v1/jobs/{id}")).await;
    assert_eq!(job["state"], "planning", "{job}");
    assert_eq!(job["sketch_backend"], "local");
    assert!(job["links"]["sketch"].is_string());
    // Privacy: the photo and the face crop are gone once the sketch exists.
    let kinds: Vec<String> = sqlx::query_scalar("SELECT kind FROM artifacts WHERE job_id = ?")
        .bind(&id)
        .fetch_all(t.state.store().sqlite_reader().unwrap())
        .await
        .unwrap();
    assert!(!kinds.iter().any(|k| k == "photo" || k == "face"), "{kinds:?}");

    assert!(plan_once(t.state.workers()).await.unwrap());
    let (_, _, job) = t.get(&format!("/v1/jobs/{id}")).await;
    assert_eq!(job["state"], "ready", "{job}");
    assert!(job["progress"]["strokes_total"].as_i64().unwrap() > 0);
    assert!(job["timings_ms"]["strokes"].as_f64().is_some());
    assert!(job["timings_ms"]["planning"].as_f64().is_some());
    let (s, h, png) = t
        .send(Request::get(format!("/v1/jobs/{id}/sketch.png")).body(Body::empty()).unwrap())
        .await;
    assert_eq!(s, StatusCode::OK);
    assert_eq!(h[header::CONTENT_TYPE], "image/png");
    assert!(png.starts_with(b"\x89PNG"));
    let (s, _, svg) =
        t.send(Request::get(format!("/v1/jobs/{id}/plan.svg")).body(Body::empty()).unwrap()).await;
    assert_eq!(s, StatusCode::OK);
    assert!(String::from_utf8_lossy(&svg).contains("<svg"));
    let (s, _, v) = t.get(&format!("/v1/jobs/{id}/drawing.png")).await;
    assert_eq!(s, StatusCode::NOT_FOUND);
    assert_error(&v, "not_found");
    let (s, _, ev) = t.get(&format!("/v1/jobs/{id}/events")).await;
    assert_eq!(s, StatusCode::OK);
    let kinds: Vec<&str> =
        ev["events"].as_array().unwrap().iter().map(|e| e["kind"].as_str().unwrap()).collect();
    assert_eq!(kinds, ["created", "sketched", "planned"]);
}

#[tokio::test]
async fn multipart_upload_is_accepted_and_missing_field_is_400() {
    let t = setup(|_| {}).await;
    let boundary = "XyZ123";
    let mut body = Vec::new();
    body.extend_from_slice(
        format!("--{boundary}\r\nContent-Disposition: form-data; name=\"note\"\r\n\r\nhi\r\n")
            .as_bytes(),
    );
    body.extend_from_slice(
        format!("--{boundary}\r\nContent-Disposition: form-data; name=\"image\"; filename=\"me.jpg\"\r\nContent-Type: image/jpeg\r\n\r\n").as_bytes(),
    );
    body.extend_from_slice(FACE);
    body.extend_from_slice(format!("\r\n--{boundary}--\r\n").as_bytes());
    let req = Request::post("/v1/jobs")
        .header(header::CONTENT_TYPE, format!("multipart/form-data; boundary={boundary}"))
        .body(Body::from(body))
        .unwrap();
    let (s, _, job) = t.json(req).await;
    assert_eq!(s, StatusCode::ACCEPTED, "{job}");
    let only_note = format!(
        "--{boundary}\r\nContent-Disposition: form-data; name=\"note\"\r\n\r\nhi\r\n--{boundary}--\r\n"
    );
    let req = Request::post("/v1/jobs")
        .header(header::CONTENT_TYPE, format!("multipart/form-data; boundary={boundary}"))
        .body(Body::from(only_note))
        .unwrap();
    let (s, _, v) = t.json(req).await;
    assert_eq!(s, StatusCode::BAD_REQUEST);
    assert_error(&v, "missing_image");
}

#[tokio::test]
async fn bad_uploads_get_clear_errors_and_create_nothing() {
    let t = setup(|c| {
        c.max_upload_bytes = 1024 * 1024;
        with_admin(c);
    })
    .await;
    let (s, _, v) = t.upload(blank_png(400, 400), &[]).await;
    assert_eq!(s, StatusCode::UNPROCESSABLE_ENTITY, "{v}");
    assert_error(&v, "no_face");
    assert!(v["error"]["message"].as_str().unwrap().contains("face"));
    // A sliver: too thin to hold a face, and reduced by its long side it would have no pixels.
    let (s, _, v) = t.upload(blank_png(1, 20_000), &[]).await;
    assert_eq!(s, StatusCode::UNPROCESSABLE_ENTITY, "{v}");
    assert_error(&v, "image_too_small");
    assert!(v["error"]["message"].as_str().unwrap().contains("1×20000"), "{v}");
    let (s, _, v) = t.upload(b"hello, this is not a picture at all".to_vec(), &[]).await;
    assert_eq!(s, StatusCode::UNSUPPORTED_MEDIA_TYPE, "{v}");
    assert_error(&v, "not_an_image");
    let (s, _, v) = t.upload(vec![0xFF; 2 * 1024 * 1024], &[]).await;
    assert_eq!(s, StatusCode::PAYLOAD_TOO_LARGE, "{v}");
    assert_error(&v, "image_too_large");
    // Without a Content-Length the limit still holds (streamed body).
    let stream = futures::stream::iter(
        (0..40).map(|_| Ok::<_, std::io::Error>(bytes::Bytes::from(vec![0u8; 64 * 1024]))),
    );
    let req = Request::post("/v1/jobs").body(Body::from_stream(stream)).unwrap();
    let (s, _, v) = t.json(req).await;
    assert_eq!(s, StatusCode::PAYLOAD_TOO_LARGE, "{v}");
    let (s, _, v) = t.upload(Vec::new(), &[]).await;
    assert_eq!(s, StatusCode::BAD_REQUEST);
    assert_error(&v, "empty_upload");
    let (_, _, list) = t.admin_get("/v1/jobs").await;
    assert_eq!(list["jobs"].as_array().unwrap().len(), 0);
}

#[tokio::test]
async fn idempotent_retry_returns_the_same_job() {
    let t = setup(with_admin).await;
    let (s1, _, a) = t.upload(FACE.to_vec(), &[("idempotency-key", "phone-42-photo-1")]).await;
    let (s2, h2, b) = t.upload(FACE.to_vec(), &[("idempotency-key", "phone-42-photo-1")]).await;
    assert_eq!(s1, StatusCode::ACCEPTED);
    assert_eq!(s2, StatusCode::OK);
    assert_eq!(a["id"], b["id"]);
    assert_eq!(h2[header::LOCATION], format!("/v1/jobs/{}", a["id"].as_str().unwrap()));
    let (s3, _, c) = t.upload(FACE.to_vec(), &[("idempotency-key", "phone-42-photo-2")]).await;
    assert_eq!(s3, StatusCode::ACCEPTED);
    assert_ne!(a["id"], c["id"]);
    let (_, _, list) = t.admin_get("/v1/jobs").await;
    assert_eq!(list["jobs"].as_array().unwrap().len(), 2);
}

#[tokio::test]
async fn cancel_then_conflict_and_worker_loses_the_job() {
    let t = setup(|_| {}).await;
    let (_, _, a) = t.upload(FACE.to_vec(), &[]).await;
    let id = a["id"].as_str().unwrap();
    let cancel =
        |id: &str| Request::post(format!("/v1/jobs/{id}/cancel")).body(Body::empty()).unwrap();
    let (s, _, v) = t.json(cancel(id)).await;
    assert_eq!(s, StatusCode::OK);
    assert_eq!(v["state"], "canceled");
    assert_eq!(v["error"]["code"], "canceled");
    assert!(!sketch_once(t.state.workers()).await.unwrap(), "a canceled job is not sketched");
    let (s, _, v) = t.json(cancel(id)).await;
    assert_eq!(s, StatusCode::CONFLICT);
    assert_error(&v, "job_final");
    let (s, _, v) = t.json(cancel("nope")).await;
    assert_eq!(s, StatusCode::NOT_FOUND);
    assert_error(&v, "not_found");

    // Canceled in `ready`: nothing will dispatch it.
    let (_, _, b) = t.upload(FACE.to_vec(), &[]).await;
    let id = b["id"].as_str().unwrap();
    sketch_once(t.state.workers()).await.unwrap();
    plan_once(t.state.workers()).await.unwrap();
    assert_eq!(t.get(&format!("/v1/jobs/{id}")).await.2["state"], "ready");
    let (s, _, v) = t.json(cancel(id)).await;
    assert_eq!(s, StatusCode::OK);
    assert_eq!(v["state"], "canceled");
    assert!(t.state.store().ready_jobs(10).await.unwrap().is_empty());
}

#[tokio::test]
async fn list_is_paginated_and_filtered() {
    let t = setup(with_admin).await;
    let mut ids = Vec::new();
    for _ in 0..3 {
        ids.push(t.upload(FACE.to_vec(), &[]).await.2["id"].as_str().unwrap().to_string());
    }
    let (_, _, p1) = t.admin_get("/v1/jobs?limit=2").await;
    let got: Vec<&str> =
        p1["jobs"].as_array().unwrap().iter().map(|j| j["id"].as_str().unwrap()).collect();
    assert_eq!(got, [ids[2].as_str(), ids[1].as_str()]);
    let cursor = p1["next_cursor"].as_str().unwrap();
    let (_, _, p2) = t.admin_get(&format!("/v1/jobs?limit=2&cursor={cursor}")).await;
    assert_eq!(p2["jobs"][0]["id"], ids[0].as_str());
    assert!(p2["next_cursor"].is_null());
    sketch_once(t.state.workers()).await.unwrap();
    let (_, _, f) = t.admin_get("/v1/jobs?state=planning").await;
    assert_eq!(f["jobs"].as_array().unwrap().len(), 1);
    assert_eq!(f["jobs"][0]["id"], ids[0].as_str());
    let (s, _, v) = t.admin_get("/v1/jobs?state=bogus").await;
    assert_eq!(s, StatusCode::BAD_REQUEST);
    assert_error(&v, "bad_state");
}

#[tokio::test]
async fn list_positions_match_the_single_job_view() {
    let t = setup(with_admin).await;
    let mut ids = Vec::new();
    for _ in 0..3 {
        ids.push(t.upload(FACE.to_vec(), &[]).await.2["id"].as_str().unwrap().to_string());
    }
    sketch_once(t.state.workers()).await.unwrap();
    let (_, _, list) = t.admin_get("/v1/jobs").await;
    let listed = list["jobs"].as_array().unwrap();
    assert_eq!(listed.len(), 3);
    for j in listed {
        let (_, _, one) = t.get(&format!("/v1/jobs/{}", j["id"].as_str().unwrap())).await;
        assert_eq!(j["queue_position"], one["queue_position"], "{j} vs {one}");
    }
    // Newest first; the oldest (now planning) is still first in line.
    let positions: Vec<i64> =
        listed.iter().map(|j| j["queue_position"].as_i64().unwrap()).collect();
    assert_eq!(positions, [3, 2, 1]);
}

#[tokio::test]
async fn malformed_query_strings_and_paths_get_the_json_error() {
    let t = setup(with_admin).await;
    for path in ["/v1/jobs?limit=x", "/v1/jobs?limit=-", "/v1/jobs?cursor=1&limit=1.5"] {
        let (s, h, v) = t.admin_get(path).await;
        assert_eq!(s, StatusCode::BAD_REQUEST, "{path}");
        assert_eq!(h[header::CONTENT_TYPE], "application/json", "{path}");
        assert_error(&v, "bad_request");
    }
    let (s, _, v) = t.admin_get("/v1/jobs?limit=0").await;
    assert_eq!(s, StatusCode::BAD_REQUEST);
    assert_error(&v, "bad_limit");
}

#[tokio::test]
async fn api_keys_admin_key_and_rate_limit() {
    let t = setup(|c| {
        c.api_keys = vec!["client-secret".into()];
        c.admin_key = Some("admin-secret".into());
        c.upload_rate_per_min = 1;
        c.upload_burst = 1;
    })
    .await;
    let (s, _, v) = t.get("/v1/jobs").await;
    assert_eq!(s, StatusCode::UNAUTHORIZED);
    assert_error(&v, "unauthorized");
    let req = |path: &str, key: &str| {
        Request::get(path)
            .header("authorization", format!("Bearer {key}"))
            .body(Body::empty())
            .unwrap()
    };
    assert_eq!(t.json(req("/v1/jobs", "wrong")).await.0, StatusCode::UNAUTHORIZED);
    assert_eq!(t.json(req("/v1/jobs", "client-secret")).await.0, StatusCode::OK);
    let (s, _, v) = t.json(req("/v1/robots", "client-secret")).await;
    assert_eq!(s, StatusCode::FORBIDDEN);
    assert_error(&v, "forbidden");
    assert_eq!(t.json(req("/v1/robots", "admin-secret")).await.0, StatusCode::OK);
    assert_eq!(t.get("/v1/robots").await.0, StatusCode::UNAUTHORIZED);
    // Open endpoints stay open.
    assert_eq!(t.get("/healthz").await.0, StatusCode::OK);

    let (s, _, _) = t.upload(FACE.to_vec(), &[("authorization", "Bearer client-secret")]).await;
    assert_eq!(s, StatusCode::ACCEPTED);
    let (s, h, v) = t.upload(FACE.to_vec(), &[("authorization", "Bearer client-secret")]).await;
    assert_eq!(s, StatusCode::TOO_MANY_REQUESTS);
    assert_error(&v, "rate_limited");
    let wait: u64 = h[header::RETRY_AFTER].to_str().unwrap().parse().unwrap();
    assert!((1..=60).contains(&wait), "{wait}");
}

#[tokio::test]
async fn service_endpoints_healthz_metrics_openapi_web() {
    let t = setup(|_| {}).await;
    t.upload(FACE.to_vec(), &[]).await;
    let (s, _, h) = t.get("/healthz").await;
    assert_eq!(s, StatusCode::OK);
    assert_eq!(h["status"], "ok");
    let (s, hd, m) = t.send(Request::get("/metrics").body(Body::empty()).unwrap()).await;
    assert_eq!(s, StatusCode::OK);
    assert!(hd[header::CONTENT_TYPE].to_str().unwrap().contains("openmetrics"));
    let m = String::from_utf8(m).unwrap();
    assert!(m.contains("painter_jobs{state=\"queued\"} 1"), "{m}");
    assert!(m.contains("painter_stage_duration_seconds_count{stage=\"face\"} 1"), "{m}");
    assert!(m.contains("painter_http_requests_total{"), "{m}");
    let (s, _, doc) = t.get("/openapi.json").await;
    assert_eq!(s, StatusCode::OK);
    assert!(doc["openapi"].as_str().unwrap().starts_with("3."));
    for (path, method) in [
        ("/v1/jobs", "post"),
        ("/v1/jobs", "get"),
        ("/v1/jobs/{id}", "get"),
        ("/v1/jobs/{id}/cancel", "post"),
        ("/v1/jobs/{id}/sketch.png", "get"),
        ("/v1/jobs/{id}/plan.svg", "get"),
        ("/v1/jobs/{id}/drawing.png", "get"),
        ("/v1/robots", "get"),
        ("/v1/robots", "post"),
        ("/v1/robots/{id}", "delete"),
        ("/healthz", "get"),
        ("/metrics", "get"),
        ("/openapi.json", "get"),
        ("/v1/config", "get"),
        ("/", "get"),
        ("/jobs/{id}", "get"),
        ("/operator", "get"),
    ] {
        assert!(
            doc["paths"][path][method].is_object(),
            "{method} {path} missing from openapi.json"
        );
    }
    // Every $ref resolves.
    let text = doc.to_string();
    for r in text.split("\"$ref\":\"#/components/schemas/").skip(1) {
        let name = &r[..r.find('"').unwrap()];
        assert!(doc["components"]["schemas"][name].is_object(), "dangling $ref {name}");
    }
    // The pages: HTML with a strict CSP, and the script and style files they name.
    for page in ["/", "/jobs/0190aaaa-bbbb-7ccc-8ddd-eeeeeeeeeeee", "/operator"] {
        let (s, hd, html) = t.send(Request::get(page).body(Body::empty()).unwrap()).await;
        assert_eq!(s, StatusCode::OK, "{page}");
        assert!(hd[header::CONTENT_TYPE].to_str().unwrap().starts_with("text/html"), "{page}");
        let csp = hd[header::CONTENT_SECURITY_POLICY].to_str().unwrap();
        assert!(csp.contains("script-src 'self'") && !csp.contains("unsafe-inline"), "{csp}");
        let html = String::from_utf8_lossy(&html).to_string();
        assert!(!html.contains("<style") && !html.contains("style=\""), "{page}: inline style");
        for tag in html.split("<script").skip(1) {
            assert!(tag.trim_start().starts_with("src="), "{page}: inline script");
        }
    }
    for (path, ct, needle) in [
        ("/app.js", "text/javascript", "/v1/jobs"),
        ("/operator.js", "text/javascript", "use strict"),
        ("/app.css", "text/css", "body"),
        ("/favicon.svg", "image/svg+xml", "<svg"),
        ("/favicon.ico", "image/svg+xml", "<svg"),
    ] {
        let (s, hd, body) = t.send(Request::get(path).body(Body::empty()).unwrap()).await;
        assert_eq!(s, StatusCode::OK, "{path}");
        assert!(hd[header::CONTENT_TYPE].to_str().unwrap().starts_with(ct), "{path}");
        assert!(String::from_utf8_lossy(&body).contains(needle), "{path}");
    }
    let (s, _, c) = t.get("/v1/config").await;
    assert_eq!(s, StatusCode::OK);
    assert_eq!(c["photo_retention_s"], 0);
    assert_eq!(c["sketch_backend"], "local", "{c}");
    assert!(c["max_draw_attempts"].as_i64().unwrap() >= 1, "{c}");
    assert_eq!(c["admin_key_required"], t.state.config().admin_key.is_some(), "{c}");
    let (s, _, v) = t.get("/nope").await;
    assert_eq!(s, StatusCode::NOT_FOUND);
    assert_error(&v, "not_found");
}

#[tokio::test]
async fn robots_are_validated_and_unknown_ones_404() {
    let t = setup(|_| {}).await;
    let post = |body: &str| {
        Request::post("/v1/robots")
            .header(header::CONTENT_TYPE, "application/json")
            .body(Body::from(body.to_string()))
            .unwrap()
    };
    let (s, _, v) = t.json(post("{\"address\": \"not a url\"}")).await;
    assert_eq!(s, StatusCode::BAD_REQUEST, "{v}");
    assert_error(&v, "bad_address");
    let (s, _, v) = t.json(post("{nope")).await;
    assert_eq!(s, StatusCode::BAD_REQUEST);
    assert_error(&v, "bad_request");
    // Nobody listens there: registered, but unhealthy.
    let (s, h, v) = t.json(post("{\"address\": \"127.0.0.1:9\", \"id\": \"arm-1\"}")).await;
    assert_eq!(s, StatusCode::CREATED, "{v}");
    assert_eq!(h[header::LOCATION], "/v1/robots/arm-1");
    assert_eq!(v["state"], "unhealthy");
    assert_eq!(v["healthy"], false);
    let (_, _, list) = t.get("/v1/robots").await;
    assert_eq!(list["robots"].as_array().unwrap().len(), 1);
    let del = |id: &str| Request::delete(format!("/v1/robots/{id}")).body(Body::empty()).unwrap();
    assert_eq!(t.send(del("arm-1")).await.0, StatusCode::NO_CONTENT);
    let (s, _, v) = t.json(del("arm-1")).await;
    assert_eq!(s, StatusCode::NOT_FOUND);
    assert_error(&v, "not_found");
}

#[tokio::test]
async fn operator_queue_retry_stats_and_reset() {
    let t = setup(|c| c.admin_key = Some("root".into())).await;
    let admin = |r: http::request::Builder| r.header(header::AUTHORIZATION, "Bearer root");
    let post = |path: &str| admin(Request::post(path)).body(Body::empty()).unwrap();
    let get = |path: &str| admin(Request::get(path)).body(Body::empty()).unwrap();
    // The operator endpoints need the admin key.
    for path in ["/v1/queue", "/v1/stats"] {
        let (s, _, v) = t.get(path).await;
        assert_eq!(s, StatusCode::UNAUTHORIZED, "{path}: {v}");
    }

    let (_, _, a) = t.upload(FACE.to_vec(), &[]).await;
    let (_, _, b) = t.upload(FACE.to_vec(), &[]).await;
    let (a, b) = (a["id"].as_str().unwrap().to_string(), b["id"].as_str().unwrap().to_string());
    sketch_once(t.state.workers()).await.unwrap();
    plan_once(t.state.workers()).await.unwrap();
    let (s, _, q) = t.json(get("/v1/queue")).await;
    assert_eq!(s, StatusCode::OK, "{q}");
    let ids: Vec<&str> =
        q["jobs"].as_array().unwrap().iter().map(|j| j["id"].as_str().unwrap()).collect();
    assert_eq!(ids, [a.as_str(), b.as_str()], "oldest first: {q}");
    assert_eq!(q["jobs"][0]["queue_position"], 1);
    assert_eq!(q["jobs"][1]["queue_position"], 2);
    assert_eq!(q["jobs"][0]["state"], "ready");

    // Retry: only ended jobs; a canceled one goes back to `ready` (its plan is kept).
    let (s, _, v) = t.json(post(&format!("/v1/jobs/{a}/retry"))).await;
    assert_eq!(s, StatusCode::CONFLICT);
    assert_error(&v, "job_not_final");
    t.json(post(&format!("/v1/jobs/{a}/cancel"))).await;
    let (s, _, v) = t.json(post(&format!("/v1/jobs/{a}/retry"))).await;
    assert_eq!(s, StatusCode::OK, "{v}");
    assert_eq!(v["state"], "ready");
    assert!(v["error"].is_null(), "{v}");
    assert_eq!(v["attempts"], 0);
    let (_, _, ev) = t.get(&format!("/v1/jobs/{a}/events")).await;
    let kinds: Vec<&str> =
        ev["events"].as_array().unwrap().iter().map(|e| e["kind"].as_str().unwrap()).collect();
    assert_eq!(kinds.last(), Some(&"retried"), "{kinds:?}");
    // A job canceled before its sketch lost its photo (retention 0 deletes it only once
    // sketched, so the face crop is still there): it restarts at the sketch.
    let (_, _, c) = t.upload(FACE.to_vec(), &[]).await;
    let c = c["id"].as_str().unwrap().to_string();
    t.json(post(&format!("/v1/jobs/{c}/cancel"))).await;
    let (s, _, v) = t.json(post(&format!("/v1/jobs/{c}/retry"))).await;
    assert_eq!((s, v["state"].as_str()), (StatusCode::OK, Some("queued")), "{v}");
    let (s, _, v) = t.json(post("/v1/jobs/nope/retry")).await;
    assert_eq!(s, StatusCode::NOT_FOUND, "{v}");

    // The day's numbers count the ended jobs; stage times come from every ended job that has
    // them (b was canceled after its face was found, before its sketch).
    t.json(post(&format!("/v1/jobs/{b}/cancel"))).await;
    let (s, _, st) = t.json(get("/v1/stats")).await;
    assert_eq!(s, StatusCode::OK, "{st}");
    assert_eq!(st["canceled"], 1, "{st}");
    assert_eq!(st["portraits_done"], 0);
    assert!(st["median_time_to_portrait_s"].is_null());
    assert!(st["stage_median_ms"]["face"].as_f64().unwrap() > 0.0, "{st}");
    assert_eq!(st["waiting"], 2, "a (ready) and c (queued): {st}");
    let (s, _, st) = t.json(get("/v1/stats?since=2999-01-01T00:00:00Z")).await;
    assert_eq!((s, st["canceled"].as_i64()), (StatusCode::OK, Some(0)), "{st}");
    let (s, _, v) = t.json(get("/v1/stats?since=yesterday")).await;
    assert_eq!(s, StatusCode::BAD_REQUEST);
    assert_error(&v, "bad_request");

    let (s, _, v) = t.json(post("/v1/robots/nope/reset")).await;
    assert_eq!(s, StatusCode::NOT_FOUND);
    assert_error(&v, "not_found");
    let (s, _, v) = t.json(post("/v1/robots/nope/sheet")).await;
    assert_eq!(s, StatusCode::NOT_FOUND);
    assert_error(&v, "not_found");
    // Confirming a sheet is the operator's, like a reset.
    for path in ["/v1/robots/nope/sheet", "/v1/robots/nope/reset"] {
        let (s, _, v) = t.json(Request::post(path).body(Body::empty()).unwrap()).await;
        assert_eq!(s, StatusCode::UNAUTHORIZED, "{path}: {v}");
    }
}
