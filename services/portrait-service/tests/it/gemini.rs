//! Gemini client against the real loopback mock: every refusal and error shape, retries
//! counted on the server side, RetryInfo honoured, no retry where it cannot help, the overall
//! deadline, fallback to the local generator, and the key never leaking into errors.

use std::{
    sync::Arc,
    time::{Duration, Instant},
};

use gemini_mock::{MockConfig, MockServer, Scenario};
use image::GrayImage;
use portrait_service::pipeline::{
    decode::DecodeLimits,
    face::{FaceConfig, HaarFaceDetector, detect_face},
    sketch::{
        FallbackSketcher, GeminiConfig, GeminiSketcher, LocalSketchConfig, LocalSketcher,
        PAPER_PROMPT, SketchBackend, SketchBackendChoice, SketchError, sketch_backend,
    },
};
use serde_json::json;

const KEY: &str = "test-key-SECRET-4711";

fn face_crop(name: &str) -> GrayImage {
    let path = crate::support::fixture(name);
    let det = HaarFaceDetector::new(FaceConfig::default()).unwrap();
    detect_face(&std::fs::read(path).unwrap(), &DecodeLimits::default(), &det).unwrap().crop
}

async fn mock(default: Scenario) -> MockServer {
    gemini_mock::spawn(MockConfig {
        api_key: KEY.into(),
        default_scenario: default,
        ..MockConfig::default()
    })
    .await
    .unwrap()
}

fn config(server: &MockServer) -> GeminiConfig {
    GeminiConfig {
        base_url: server.base_url(),
        timeout: Duration::from_secs(20),
        max_attempts: 4,
        initial_backoff: Duration::from_millis(20),
        max_backoff: Duration::from_millis(100),
        ..GeminiConfig::new(KEY)
    }
}

fn client(server: &MockServer) -> GeminiSketcher {
    GeminiSketcher::new(config(server)).unwrap()
}

fn small_face() -> GrayImage {
    GrayImage::from_fn(128, 128, |x, y| {
        let d = ((x as i32 - 64).pow(2) + (y as i32 - 64).pow(2)) as f64;
        image::Luma([if d < 40.0 * 40.0 { 90 } else { 230 }])
    })
}

/// Runs one call against a mock whose next answer is `scenario`; returns the error.
async fn fails_with(scenario: Scenario) -> (SketchError, usize) {
    let server = mock(Scenario::Image).await;
    server.set_script(vec![scenario]);
    let g = client(&server);
    let err = g.sketch(&small_face()).await.unwrap_err();
    assert!(!err.to_string().contains(KEY), "key leaked: {err}");
    assert!(!format!("{err:?}").contains(KEY), "key leaked: {err:?}");
    (err, server.requests())
}

#[tokio::test]
async fn image_is_returned_and_request_follows_google() {
    let server = mock(Scenario::Image).await;
    let g = client(&server);
    let face = face_crop("matplotlib_grace_hopper.jpg");
    let s = g.sketch(&face).await.unwrap();
    assert_eq!(s.backend, "gemini");
    assert!(s.fallback_reason.is_none());
    assert_eq!(s.image.dimensions(), (1024, 1024));
    let white = s.image.pixels().filter(|p| p[0] > 128).count() as f64 / (1024.0 * 1024.0);
    assert!(white > 0.8, "mostly white, got {white}");
    assert_eq!(server.requests(), 1);

    let seen = &server.seen()[0];
    assert_eq!(seen.model, "gemini-2.5-flash-image");
    assert_eq!(seen.method, "generateContent");
    assert_eq!(seen.key_source, "header");
    let body = &seen.body;
    assert_eq!(body["generationConfig"]["responseModalities"], json!(["IMAGE"]));
    assert_eq!(body["generationConfig"]["imageConfig"]["aspectRatio"], "1:1");
    let parts = body["contents"][0]["parts"].as_array().unwrap();
    assert!(parts.iter().any(|p| p["text"] == PAPER_PROMPT));
    assert!(parts.iter().any(|p| p["inlineData"]["mimeType"] == "image/png"));
    assert!(!body.to_string().contains(KEY));

    // The drawing is computed from the upload: another face gives another drawing.
    let other = g.sketch(&face_crop("dlib_voc_2008_002506.jpg")).await.unwrap();
    assert_ne!(other.image.as_raw(), s.image.as_raw());
    let st = g.stats().snapshot();
    assert_eq!((st.calls, st.successes, st.failures, st.http_requests), (2, 2, 0, 2));
}

#[tokio::test]
async fn text_before_image_is_fine() {
    let server = mock(Scenario::TextImage).await;
    let s = client(&server).sketch(&small_face()).await.unwrap();
    assert_eq!(s.image.dimensions(), (1024, 1024));
}

#[tokio::test]
async fn refusals_are_distinct_errors_and_not_retried() {
    let (e, n) = fails_with(Scenario::NoImage).await;
    assert!(matches!(e, SketchError::GeminiNoImage { .. }) && n == 1, "{e:?}");
    assert_eq!(e.code(), "gemini_no_image");

    let (e, n) = fails_with(Scenario::NoImageEmptyContent).await;
    assert_eq!((e.code(), n), ("gemini_no_image", 1));

    let (e, n) = fails_with(Scenario::ImageSafety).await;
    assert_eq!((e.code(), n), ("gemini_image_safety", 1));
    assert!(e.to_string().contains("You will not be charged"), "{e}");

    let (e, n) = fails_with(Scenario::TextRefusal).await;
    assert_eq!((e.code(), n), ("gemini_text_only", 1));
    assert!(e.to_string().contains("I cannot fulfill"), "{e}");

    let (e, n) = fails_with(Scenario::Blocked).await;
    assert_eq!((e.code(), n), ("gemini_blocked", 1));
    assert!(e.to_string().contains("PROHIBITED_CONTENT"), "{e}");
}

#[tokio::test]
async fn auth_and_model_errors_are_not_retried() {
    let (e, n) = fails_with(Scenario::BadKey).await;
    assert!(matches!(e, SketchError::GeminiAuth { status: 400, .. }), "{e:?}");
    assert_eq!(n, 1);
    let (e, n) = fails_with(Scenario::MissingKey).await;
    assert!(matches!(e, SketchError::GeminiAuth { status: 403, .. }), "{e:?}");
    assert_eq!(n, 1);
    let (e, n) = fails_with(Scenario::UnknownModel).await;
    assert!(matches!(e, SketchError::GeminiHttp { status: 404, .. }), "{e:?}");
    assert_eq!(n, 1);

    // The same through the mock's own checks: a wrong key, an unknown model.
    let server = mock(Scenario::Image).await;
    let wrong =
        GeminiSketcher::new(GeminiConfig { api_key: "wrong-key-0000".into(), ..config(&server) })
            .unwrap();
    let e = wrong.sketch(&small_face()).await.unwrap_err();
    assert!(matches!(e, SketchError::GeminiAuth { status: 400, .. }), "{e:?}");
    assert!(e.to_string().contains("API key not valid"), "{e}");
    assert!(!e.to_string().contains("wrong-key-0000"));
    let unknown =
        GeminiSketcher::new(GeminiConfig { model: "gemini-9-imaginary".into(), ..config(&server) })
            .unwrap();
    let e = unknown.sketch(&small_face()).await.unwrap_err();
    assert!(matches!(e, SketchError::GeminiHttp { status: 404, .. }), "{e:?}");
    assert!(e.to_string().contains("models/gemini-9-imaginary is not found"), "{e}");
    assert_eq!(server.requests(), 2);
}

#[tokio::test]
async fn rate_limit_honours_retry_delay() {
    let server = mock(Scenario::Image).await;
    server.set_script(vec![Scenario::RateLimited { retry_delay: "0.3s".into() }]);
    let g = client(&server);
    let t = Instant::now();
    let s = g.sketch(&small_face()).await.unwrap();
    // Backoff alone would wait ≤ 20 ms; the server asked for 300 ms.
    assert!(t.elapsed() >= Duration::from_millis(300), "waited only {:?}", t.elapsed());
    assert_eq!(s.backend, "gemini");
    assert_eq!(server.requests(), 2);
    assert_eq!(g.stats().snapshot().retries, 1);
}

#[tokio::test]
async fn daily_quota_and_depleted_credits_are_not_retried() {
    let (e, n) = fails_with(Scenario::QuotaPerDay).await;
    assert_eq!((e.code(), n), ("gemini_quota", 1));
    let (e, n) = fails_with(Scenario::QuotaNoDetails).await;
    assert_eq!((e.code(), n), ("gemini_quota", 1));
    assert!(e.to_string().contains("prepayment credits are depleted"), "{e}");
}

#[tokio::test]
async fn retry_delay_past_the_deadline_fails_at_once() {
    let server = mock(Scenario::Image).await;
    server.set_script(vec![Scenario::RateLimited { retry_delay: "30s".into() }]);
    let g =
        GeminiSketcher::new(GeminiConfig { timeout: Duration::from_secs(3), ..config(&server) })
            .unwrap();
    let t = Instant::now();
    let e = g.sketch(&small_face()).await.unwrap_err();
    assert_eq!(e.code(), "gemini_quota");
    assert!(t.elapsed() < Duration::from_secs(2));
    assert_eq!(server.requests(), 1);
}

#[tokio::test]
async fn server_errors_are_retried_with_backoff() {
    let server = mock(Scenario::Image).await;
    server.set_script(vec![Scenario::Internal, Scenario::Unavailable, Scenario::DeadlineExceeded]);
    let g = client(&server);
    let s = g.sketch(&small_face()).await.unwrap();
    assert_eq!(s.image.dimensions(), (1024, 1024));
    assert_eq!(server.requests(), 4);
    let st = g.stats().snapshot();
    assert_eq!((st.retries, st.http_requests, st.successes), (3, 4, 1));

    // Overloaded for good: gives up after max_attempts with the last status.
    let server = mock(Scenario::Unavailable).await;
    let g = client(&server);
    let e = g.sketch(&small_face()).await.unwrap_err();
    assert!(matches!(e, SketchError::GeminiHttp { status: 503, attempts: 4, .. }), "{e:?}");
    assert!(e.to_string().contains("overloaded"), "{e}");
    assert_eq!(server.requests(), 4);
    assert_eq!(g.stats().snapshot().http_errors, 1);
}

#[tokio::test]
async fn slow_answer_hits_the_overall_deadline() {
    let server = mock(Scenario::Slow { delay: Duration::from_secs(10) }).await;
    let g = GeminiSketcher::new(GeminiConfig {
        timeout: Duration::from_millis(600),
        ..config(&server)
    })
    .unwrap();
    let t = Instant::now();
    let e = g.sketch(&small_face()).await.unwrap_err();
    assert!(matches!(e, SketchError::GeminiTimeout { .. }), "{e:?}");
    assert!(t.elapsed() < Duration::from_secs(3), "{:?}", t.elapsed());
    assert_eq!(g.stats().snapshot().timeouts, 1);

    // A slow answer within the deadline is fine.
    let server = mock(Scenario::Slow { delay: Duration::from_millis(200) }).await;
    assert!(client(&server).sketch(&small_face()).await.is_ok());
}

#[tokio::test]
async fn unreachable_server_is_a_transport_error_after_retries() {
    let listener = std::net::TcpListener::bind("127.0.0.1:0").unwrap();
    let addr = listener.local_addr().unwrap();
    drop(listener);
    let g = GeminiSketcher::new(GeminiConfig {
        base_url: format!("http://{addr}"),
        max_attempts: 3,
        initial_backoff: Duration::from_millis(10),
        max_backoff: Duration::from_millis(20),
        ..GeminiConfig::new(KEY)
    })
    .unwrap();
    let e = g.sketch(&small_face()).await.unwrap_err();
    assert!(matches!(e, SketchError::GeminiTransport { attempts: 3, .. }), "{e:?}");
    assert_eq!(g.stats().snapshot().http_requests, 3);
    assert!(!e.to_string().contains(KEY));
}

#[tokio::test]
async fn fallback_gives_a_local_sketch_with_the_reason() {
    let server = mock(Scenario::ImageSafety).await;
    let gemini: Arc<dyn SketchBackend> = Arc::new(client(&server));
    let local: Arc<dyn SketchBackend> = Arc::new(LocalSketcher::new(LocalSketchConfig::default()));
    let fb = FallbackSketcher::new(gemini.clone(), local.clone());
    let face = face_crop("dlib_voc_2008_002506.jpg");
    let s = fb.sketch(&face).await.unwrap();
    assert_eq!(s.backend, "local");
    let reason = s.fallback_reason.expect("reason");
    assert!(reason.starts_with("gemini_image_safety"), "{reason}");
    assert_eq!(s.image.as_raw(), local.sketch(&face).await.unwrap().image.as_raw());

    // Only some failures may fall back.
    let picky = FallbackSketcher::new(gemini, local)
        .with_filter(|e| !matches!(e, SketchError::GeminiImageSafety { .. }));
    assert_eq!(picky.sketch(&face).await.unwrap_err().code(), "gemini_image_safety");
}

#[tokio::test]
async fn backend_choice() {
    let server = mock(Scenario::Image).await;
    let auto_none =
        sketch_backend(SketchBackendChoice::Auto, None, LocalSketchConfig::default()).unwrap();
    assert_eq!(auto_none.backend.name(), "local");
    assert!(auto_none.gemini_stats.is_none());
    let forced_local = sketch_backend(
        SketchBackendChoice::Local,
        Some(config(&server)),
        LocalSketchConfig::default(),
    )
    .unwrap();
    assert_eq!(forced_local.backend.name(), "local");
    assert!(
        sketch_backend(SketchBackendChoice::Gemini, None, LocalSketchConfig::default()).is_err()
    );

    let auto = sketch_backend(
        SketchBackendChoice::Auto,
        Some(config(&server)),
        LocalSketchConfig::default(),
    )
    .unwrap();
    assert_eq!(auto.backend.name(), "gemini");
    let s = auto.backend.sketch(&small_face()).await.unwrap();
    assert_eq!(s.backend, "gemini");
    assert_eq!(auto.gemini_stats.as_ref().unwrap().snapshot().successes, 1);
    // Auto falls back, and so does forced gemini (it only differs by needing the key).
    server.set_script(vec![Scenario::NoImage, Scenario::NoImage]);
    assert_eq!(auto.backend.sketch(&small_face()).await.unwrap().backend, "local");
    let forced = sketch_backend(
        SketchBackendChoice::Gemini,
        Some(config(&server)),
        LocalSketchConfig::default(),
    )
    .unwrap();
    assert_eq!(forced.backend.name(), "gemini");
    server.set_script(vec![Scenario::NoImage, Scenario::NoImage]);
    let s = forced.backend.sketch(&small_face()).await.unwrap();
    assert_eq!(s.backend, "local");
    assert!(
        s.fallback_reason.as_deref().is_some_and(|r| r.starts_with("gemini_no_image")),
        "{s:?}"
    );
    assert_eq!("LOCAL".parse::<SketchBackendChoice>().unwrap(), SketchBackendChoice::Local);
    assert!("banana".parse::<SketchBackendChoice>().is_err());
}

fn png_b64(img: &GrayImage, url_safe: bool) -> String {
    use base64::Engine;
    let mut png = Vec::new();
    img.write_to(&mut std::io::Cursor::new(&mut png), image::ImageFormat::Png).unwrap();
    if url_safe {
        base64::engine::general_purpose::URL_SAFE_NO_PAD.encode(png)
    } else {
        base64::engine::general_purpose::STANDARD.encode(png)
    }
}

#[tokio::test]
async fn mock_validates_like_google() {
    let server = mock(Scenario::Image).await;
    let http = reqwest::Client::new();
    let url = format!("{}/v1beta/models/gemini-2.5-flash-image:generateContent", server.base_url());
    // snake_case, URL-safe base64, key in the query: accepted.
    let body = json!({ "contents": [{ "parts": [
        { "inline_data": { "mime_type": "image/png", "data": png_b64(&small_face(), true) } },
        { "text": "draw" } ] }],
        "generation_config": { "response_modalities": ["Text", "Image"] } });
    let r = http.post(format!("{url}?key={KEY}")).json(&body).send().await.unwrap();
    assert_eq!(r.status(), 200);
    let v: serde_json::Value = r.json().await.unwrap();
    assert!(v["candidates"][0]["content"]["parts"][0]["inlineData"]["data"].is_string());
    assert_eq!(server.seen()[0].key_source, "query");

    let post = |body: serde_json::Value, key: Option<&'static str>| {
        let mut rq = http.post(&url).json(&body);
        if let Some(k) = key {
            rq = rq.header("x-goog-api-key", k);
        }
        async move {
            let r = rq.send().await.unwrap();
            let status = r.status().as_u16();
            let v: serde_json::Value = r.json().await.unwrap();
            (status, v)
        }
    };
    let good = |modality: &str| {
        json!({ "contents": [{ "parts": [
        { "inlineData": { "mimeType": "image/png", "data": png_b64(&small_face(), false) } }] }],
        "generationConfig": { "responseModalities": [modality] } })
    };

    let (s, v) = post(good("IMAGE"), None).await;
    assert_eq!((s, v["error"]["status"].as_str()), (403, Some("PERMISSION_DENIED")));
    let (s, v) = post(good("IMAGE"), Some("nope")).await;
    assert_eq!(s, 400);
    assert_eq!(v["error"]["details"][0]["reason"], "API_KEY_INVALID");
    let (s, v) = post(good("PICTURE"), Some(KEY)).await;
    assert_eq!(s, 400);
    assert!(v["error"]["message"].as_str().unwrap().contains("response_modalities[0]"));
    let (s, _) = post(json!({ "contents": [{ "parts": [{ "text": "hi" }] }] }), Some(KEY)).await;
    assert_eq!(s, 400, "an image part is required");
    let junk = json!({ "contents": [{ "parts": [
        { "inlineData": { "mimeType": "image/png", "data": "bm90IGFuIGltYWdl" } }] }] });
    let (s, v) = post(junk, Some(KEY)).await;
    assert_eq!(s, 400);
    assert!(v["error"]["message"].as_str().unwrap().contains("Unable to process input image"));
    let (s, v) = post(good("IMAGE"), Some(KEY)).await;
    assert_eq!((s, v["candidates"][0]["finishReason"].as_str()), (200, Some("STOP")));
}

#[tokio::test]
async fn mock_streams_sse() {
    let server = mock(Scenario::TextImage).await;
    let url = format!(
        "{}/v1beta/models/gemini-2.5-flash-image:streamGenerateContent?alt=sse",
        server.base_url()
    );
    let body = json!({ "contents": [{ "parts": [
        { "inlineData": { "mimeType": "image/png", "data": png_b64(&small_face(), false) } },
        { "text": PAPER_PROMPT } ] }] });
    let r = reqwest::Client::new()
        .post(url)
        .header("x-goog-api-key", KEY)
        .json(&body)
        .send()
        .await
        .unwrap();
    assert_eq!(r.status(), 200);
    assert_eq!(r.headers()["content-type"], "text/event-stream");
    let text = r.text().await.unwrap();
    let chunks: Vec<serde_json::Value> = text
        .split("\r\n\r\n")
        .filter_map(|e| e.strip_prefix("data: "))
        .map(|d| serde_json::from_str(d).unwrap())
        .collect();
    assert_eq!(chunks.len(), 2, "text chunk then image chunk");
    assert!(chunks[0]["candidates"][0]["content"]["parts"][0]["text"].is_string());
    let last = chunks.last().unwrap();
    assert_eq!(last["candidates"][0]["finishReason"], "STOP");
    assert!(last["usageMetadata"]["totalTokenCount"].is_number());
    assert!(last["candidates"][0]["content"]["parts"][0]["inlineData"]["data"].is_string());
}
