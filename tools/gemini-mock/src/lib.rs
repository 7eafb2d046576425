//! Loopback HTTP mock of the Gemini `generateContent` REST API.
//!
//! It follows Google's documented shapes (see `research-gemini.md`): the key in the
//! `x-goog-api-key` header or `?key=`, camelCase or snake_case request fields, either base64
//! alphabet, `responseModalities` checked, an image part required and decoded. The returned
//! "sketch" is computed from the uploaded image (a gradient-threshold line drawing at
//! 1024×1024, PNG, as `gemini-2.5-flash-image` returns for 1:1), never a canned file, so a
//! client cannot pass by ignoring its input. Every failure mode of §7 of the note can be
//! scripted per request; streaming (`:streamGenerateContent?alt=sse`) is served as SSE.

use std::{
    collections::VecDeque,
    net::SocketAddr,
    str::FromStr,
    sync::{
        Arc, Mutex,
        atomic::{AtomicUsize, Ordering},
    },
    time::Duration,
};

use axum::{
    Router,
    body::Bytes,
    extract::{Path, Query, State},
    http::{HeaderMap, StatusCode, header},
    response::{IntoResponse, Response},
    routing::post,
};
use base64::Engine;
use serde_json::{Value, json};

/// What the mock answers to one (valid) request.
#[derive(Debug, Clone, PartialEq)]
pub enum Scenario {
    /// 200 with one PNG part.
    Image,
    /// 200 with a text part, then the PNG part.
    TextImage,
    /// 200, finishReason NO_IMAGE, no `content` at all.
    NoImage,
    /// 200, finishReason NO_IMAGE, `content: {}`.
    NoImageEmptyContent,
    /// 200, finishReason IMAGE_SAFETY with a finishMessage.
    ImageSafety,
    /// 200, a text refusal with finishReason STOP.
    TextRefusal,
    /// 200, `promptFeedback.blockReason` and no candidates.
    Blocked,
    /// 400 INVALID_ARGUMENT, API_KEY_INVALID (as for a wrong key).
    BadKey,
    /// 403 PERMISSION_DENIED (as for a missing key).
    MissingKey,
    /// 404 NOT_FOUND (as for an unknown model).
    UnknownModel,
    /// 429 per-minute quota with `RetryInfo.retryDelay` (e.g. "0.2s").
    RateLimited { retry_delay: String },
    /// 429 on a per-day quota (QuotaFailure, no RetryInfo): not worth retrying.
    QuotaPerDay,
    /// 429 "prepayment credits are depleted", no details.
    QuotaNoDetails,
    /// 500 INTERNAL.
    Internal,
    /// 503 UNAVAILABLE ("The model is overloaded").
    Unavailable,
    /// 504 DEADLINE_EXCEEDED.
    DeadlineExceeded,
    /// Waits, then answers like `Image`.
    Slow { delay: Duration },
}

impl FromStr for Scenario {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, Self::Err> {
        Ok(match s {
            "image" => Scenario::Image,
            "text-image" | "text+image" => Scenario::TextImage,
            "no-image" => Scenario::NoImage,
            "no-image-empty" => Scenario::NoImageEmptyContent,
            "image-safety" => Scenario::ImageSafety,
            "text-refusal" => Scenario::TextRefusal,
            "blocked" => Scenario::Blocked,
            "bad-key" => Scenario::BadKey,
            "missing-key" => Scenario::MissingKey,
            "unknown-model" => Scenario::UnknownModel,
            "rate-limit" => Scenario::RateLimited { retry_delay: "1s".into() },
            "quota-day" => Scenario::QuotaPerDay,
            "quota-no-details" => Scenario::QuotaNoDetails,
            "internal" | "500" => Scenario::Internal,
            "unavailable" | "503" => Scenario::Unavailable,
            "deadline" | "504" => Scenario::DeadlineExceeded,
            "slow" => Scenario::Slow { delay: Duration::from_secs(30) },
            other => {
                if let Some(d) = other.strip_prefix("rate-limit:") {
                    Scenario::RateLimited { retry_delay: d.to_string() }
                } else if let Some(ms) = other.strip_prefix("slow:") {
                    let ms: u64 = ms.parse().map_err(|_| format!("bad delay in {other:?}"))?;
                    Scenario::Slow { delay: Duration::from_millis(ms) }
                } else {
                    return Err(format!("unknown scenario {other:?}"));
                }
            }
        })
    }
}

/// Configuration of a mock server.
#[derive(Debug, Clone)]
pub struct MockConfig {
    /// Address to bind; port 0 picks a free one.
    pub listen: SocketAddr,
    /// The one key the mock accepts.
    pub api_key: String,
    /// Answer when the script is empty.
    pub default_scenario: Scenario,
    /// Model names that exist.
    pub models: Vec<String>,
}

impl Default for MockConfig {
    fn default() -> Self {
        Self {
            listen: SocketAddr::from(([127, 0, 0, 1], 0)),
            api_key: "test-key".into(),
            default_scenario: Scenario::Image,
            models: vec![
                "gemini-2.5-flash-image".into(),
                "gemini-2.5-flash-image-preview".into(),
                "gemini-3-pro-image-preview".into(),
                "gemini-3.1-flash-image-preview".into(),
            ],
        }
    }
}

/// What the mock saw of one request (for assertions).
#[derive(Debug, Clone)]
pub struct SeenRequest {
    pub model: String,
    pub method: String,
    /// "header", "query" or "none".
    pub key_source: &'static str,
    pub body: Value,
}

struct Shared {
    cfg: MockConfig,
    script: Mutex<VecDeque<Scenario>>,
    requests: AtomicUsize,
    seen: Mutex<Vec<SeenRequest>>,
}

/// A running mock; stops when dropped.
pub struct MockServer {
    pub addr: SocketAddr,
    shared: Arc<Shared>,
    task: tokio::task::JoinHandle<()>,
}

impl std::fmt::Debug for MockServer {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("MockServer").field("addr", &self.addr).finish_non_exhaustive()
    }
}

impl MockServer {
    /// `http://127.0.0.1:PORT`, to use as `GOOGLE_GEMINI_BASE_URL`.
    pub fn base_url(&self) -> String {
        format!("http://{}", self.addr)
    }

    /// Requests received on the generate endpoints so far (valid or not).
    pub fn requests(&self) -> usize {
        self.shared.requests.load(Ordering::SeqCst)
    }

    /// Answers for the next requests, in order; then the default scenario again.
    pub fn set_script(&self, script: Vec<Scenario>) {
        *self.shared.script.lock().unwrap_or_else(|p| p.into_inner()) = script.into();
    }

    /// Every request seen, oldest first.
    pub fn seen(&self) -> Vec<SeenRequest> {
        self.shared.seen.lock().unwrap_or_else(|p| p.into_inner()).clone()
    }
}

impl Drop for MockServer {
    fn drop(&mut self) {
        self.task.abort();
    }
}

/// Binds and serves the mock in the background.
pub async fn spawn(cfg: MockConfig) -> anyhow::Result<MockServer> {
    let listener = tokio::net::TcpListener::bind(cfg.listen).await?;
    let addr = listener.local_addr()?;
    let shared = Arc::new(Shared {
        cfg,
        script: Mutex::new(VecDeque::new()),
        requests: AtomicUsize::new(0),
        seen: Mutex::new(Vec::new()),
    });
    let app = router(shared.clone());
    let task = tokio::spawn(async move {
        if let Err(e) = axum::serve(listener, app).await {
            tracing::error!(error = %e, "gemini mock stopped");
        }
    });
    Ok(MockServer { addr, shared, task })
}

fn router(shared: Arc<Shared>) -> Router {
    Router::new()
        .route("/v1beta/models/{model_method}", post(generate))
        .fallback(|| async {
            error(
                StatusCode::NOT_FOUND,
                "NOT_FOUND",
                "The requested URL was not found on this server.",
                json!([]),
            )
        })
        .with_state(shared)
}

fn error(status: StatusCode, api_status: &str, message: &str, details: Value) -> Response {
    let mut err = json!({ "code": status.as_u16(), "message": message, "status": api_status });
    if details.as_array().is_some_and(|d| !d.is_empty()) {
        err["details"] = details;
    }
    (
        status,
        [(header::CONTENT_TYPE, "application/json; charset=UTF-8")],
        json!({ "error": err }).to_string(),
    )
        .into_response()
}

fn invalid(message: &str) -> Response {
    error(StatusCode::BAD_REQUEST, "INVALID_ARGUMENT", message, json!([]))
}

fn bad_key() -> Response {
    error(
        StatusCode::BAD_REQUEST,
        "INVALID_ARGUMENT",
        "API key not valid. Please pass a valid API key.",
        json!([
            { "@type": "type.googleapis.com/google.rpc.ErrorInfo", "reason": "API_KEY_INVALID",
              "domain": "googleapis.com",
              "metadata": { "service": "generativelanguage.googleapis.com" } },
            { "@type": "type.googleapis.com/google.rpc.LocalizedMessage", "locale": "en-US",
              "message": "API key not valid. Please pass a valid API key." }
        ]),
    )
}

fn missing_key() -> Response {
    error(
        StatusCode::FORBIDDEN,
        "PERMISSION_DENIED",
        "Method doesn't allow unregistered callers (callers without established identity). Please use API Key or other form of API consumer identity to call this API.",
        json!([]),
    )
}

fn unknown_model(model: &str) -> Response {
    error(
        StatusCode::NOT_FOUND,
        "NOT_FOUND",
        &format!(
            "models/{model} is not found for API version v1beta, or is not supported for generateContent. Call ListModels to see the list of available models and their supported methods."
        ),
        json!([]),
    )
}

/// Field by camelCase or snake_case name (the server's proto-JSON parser takes both).
fn field<'a>(v: &'a Value, camel: &str) -> Option<&'a Value> {
    if let Some(x) = v.get(camel) {
        return Some(x);
    }
    let mut snake = String::new();
    for c in camel.chars() {
        if c.is_ascii_uppercase() {
            snake.push('_');
            snake.push(c.to_ascii_lowercase());
        } else {
            snake.push(c);
        }
    }
    v.get(&snake)
}

/// Base64 in either alphabet, padded or not.
pub fn decode_base64(data: &str) -> Option<Vec<u8>> {
    use base64::engine::general_purpose::{STANDARD, STANDARD_NO_PAD, URL_SAFE, URL_SAFE_NO_PAD};
    let data = data.trim();
    [STANDARD, URL_SAFE, STANDARD_NO_PAD, URL_SAFE_NO_PAD].iter().find_map(|e| e.decode(data).ok())
}

async fn generate(
    State(shared): State<Arc<Shared>>,
    Path(model_method): Path<String>,
    Query(query): Query<std::collections::HashMap<String, String>>,
    headers: HeaderMap,
    body: Bytes,
) -> Response {
    shared.requests.fetch_add(1, Ordering::SeqCst);
    let (model, method) = model_method.split_once(':').unwrap_or((&model_method, ""));
    let header_key = headers.get("x-goog-api-key").and_then(|v| v.to_str().ok());
    let (key, key_source) = match (header_key, query.get("key")) {
        (Some(k), _) => (Some(k.to_string()), "header"),
        (None, Some(k)) => (Some(k.clone()), "query"),
        (None, None) => (None, "none"),
    };
    let parsed: Result<Value, _> = serde_json::from_slice(&body);
    shared.seen.lock().unwrap_or_else(|p| p.into_inner()).push(SeenRequest {
        model: model.to_string(),
        method: method.to_string(),
        key_source,
        body: parsed.as_ref().cloned().unwrap_or(Value::Null),
    });

    let streaming = match method {
        "generateContent" => false,
        "streamGenerateContent" => true,
        _ => {
            return error(
                StatusCode::NOT_FOUND,
                "NOT_FOUND",
                "The requested URL was not found on this server.",
                json!([]),
            );
        }
    };
    match key.as_deref() {
        None | Some("") => return missing_key(),
        Some(k) if k != shared.cfg.api_key => return bad_key(),
        _ => {}
    }
    if !shared.cfg.models.iter().any(|m| m == model) {
        return unknown_model(model);
    }
    let body = match parsed {
        Ok(v) => v,
        Err(e) => return invalid(&format!("Invalid JSON payload received. {e}")),
    };
    let photo = match validate(&body) {
        Ok(p) => p,
        Err(resp) => return resp,
    };

    let scenario = shared
        .script
        .lock()
        .unwrap_or_else(|p| p.into_inner())
        .pop_front()
        .unwrap_or_else(|| shared.cfg.default_scenario.clone());
    let reply = answer(&scenario, &photo, model).await;
    match reply {
        Reply::Ok(v) if streaming && query.get("alt").map(String::as_str) == Some("sse") => sse(v),
        Reply::Ok(v) if streaming => (StatusCode::OK, axum::Json(json!([v]))).into_response(),
        Reply::Ok(v) => (StatusCode::OK, axum::Json(v)).into_response(),
        Reply::Err(r) => r,
    }
}

/// Checks the request like Google does and returns the decoded input photo.
#[allow(clippy::result_large_err)]
fn validate(body: &Value) -> Result<image::DynamicImage, Response> {
    if let Some(cfg) = field(body, "generationConfig") {
        if let Some(mods) = field(cfg, "responseModalities") {
            let Some(mods) = mods.as_array() else {
                return Err(invalid(
                    "Invalid value at 'generation_config.response_modalities', expected a list",
                ));
            };
            for (i, m) in mods.iter().enumerate() {
                let ok = m
                    .as_str()
                    .is_some_and(|s| matches!(s.to_ascii_uppercase().as_str(), "TEXT" | "IMAGE"));
                if !ok {
                    return Err(invalid(&format!(
                        "Invalid value at 'generation_config.response_modalities[{i}]' (type.googleapis.com/google.ai.generativelanguage.v1beta.GenerationConfig.Modality), {m}"
                    )));
                }
            }
        }
        if let Some(ar) = field(cfg, "imageConfig").and_then(|c| field(c, "aspectRatio")) {
            let ok = ar.as_str().is_some_and(|s| {
                ["1:1", "2:3", "3:2", "3:4", "4:3", "4:5", "5:4", "9:16", "16:9", "21:9"]
                    .contains(&s)
            });
            if !ok {
                return Err(invalid(&format!(
                    "Aspect ratio {ar} is not supported for this model."
                )));
            }
        }
    }
    let Some(contents) = field(body, "contents").and_then(Value::as_array) else {
        return Err(invalid("* GenerateContentRequest.contents: contents is not specified"));
    };
    let mut image_part = None;
    for c in contents {
        for p in field(c, "parts").and_then(Value::as_array).into_iter().flatten() {
            if let Some(d) = field(p, "inlineData") {
                image_part = Some(d);
            }
        }
    }
    let Some(inline) = image_part else {
        return Err(invalid("This mock needs an image part (inlineData) to draw from."));
    };
    let mime = field(inline, "mimeType").and_then(Value::as_str).unwrap_or("");
    if !mime.starts_with("image/") {
        return Err(invalid(&format!("Unsupported MIME type: {mime}")));
    }
    let data = field(inline, "data").and_then(Value::as_str).unwrap_or("");
    let Some(bytes) = decode_base64(data) else {
        return Err(invalid(
            "Invalid value at 'contents[0].parts[0].inline_data.data' (TYPE_BYTES), Base64 decoding failed",
        ));
    };
    image::load_from_memory(&bytes).map_err(|_| {
        invalid("Unable to process input image. Please retry or report in https://developers.generativeai.google/guide/troubleshooting")
    })
}

enum Reply {
    Ok(Value),
    Err(Response),
}

fn usage(out_tokens: u32) -> Value {
    json!({ "promptTokenCount": 274, "candidatesTokenCount": out_tokens,
            "totalTokenCount": 274 + out_tokens,
            "promptTokensDetails": [{"modality":"TEXT","tokenCount":16},{"modality":"IMAGE","tokenCount":258}] })
}

fn image_part(photo: &image::DynamicImage) -> Value {
    let png = line_drawing_png(photo);
    json!({ "inlineData": { "mimeType": "image/png",
        "data": base64::engine::general_purpose::STANDARD.encode(png) } })
}

async fn answer(scenario: &Scenario, photo: &image::DynamicImage, model: &str) -> Reply {
    let ok = |candidates: Value, out_tokens: u32| {
        Reply::Ok(json!({ "candidates": candidates, "usageMetadata": usage(out_tokens),
                          "modelVersion": model, "responseId": "mock-response" }))
    };
    match scenario {
        Scenario::Image => ok(
            json!([{ "content": { "role": "model", "parts": [image_part(photo)] },
                                        "finishReason": "STOP", "index": 0 }]),
            1290,
        ),
        Scenario::Slow { delay } => {
            tokio::time::sleep(*delay).await;
            ok(
                json!([{ "content": { "role": "model", "parts": [image_part(photo)] },
                        "finishReason": "STOP", "index": 0 }]),
                1290,
            )
        }
        Scenario::TextImage => ok(
            json!([{ "content": { "role": "model", "parts": [
                { "text": "Here is your minimalist line portrait: " }, image_part(photo)] },
                "finishReason": "STOP", "index": 0 }]),
            1300,
        ),
        Scenario::NoImage => ok(json!([{ "finishReason": "NO_IMAGE", "index": 0 }]), 0),
        Scenario::NoImageEmptyContent => {
            ok(json!([{ "content": {}, "finishReason": "NO_IMAGE", "index": 0 }]), 0)
        }
        Scenario::ImageSafety => ok(
            json!([{ "content": {}, "finishReason": "IMAGE_SAFETY",
                "finishMessage": "Unable to show the generated image. The image was filtered out because it violated Google's Generative AI Prohibited Use policy. You will not be charged for blocked images. Try rephrasing the prompt.",
                "index": 0 }]),
            0,
        ),
        Scenario::TextRefusal => ok(
            json!([{ "content": { "role": "model", "parts": [
                { "text": "I cannot fulfill this request. I can't create images of real people in this style." }] },
                "finishReason": "STOP", "index": 0 }]),
            24,
        ),
        Scenario::Blocked => {
            Reply::Ok(json!({ "promptFeedback": { "blockReason": "PROHIBITED_CONTENT" },
                "usageMetadata": { "promptTokenCount": 12, "totalTokenCount": 12 }, "modelVersion": model }))
        }
        Scenario::BadKey => Reply::Err(bad_key()),
        Scenario::MissingKey => Reply::Err(missing_key()),
        Scenario::UnknownModel => Reply::Err(unknown_model(model)),
        Scenario::RateLimited { retry_delay } => Reply::Err(error(
            StatusCode::TOO_MANY_REQUESTS,
            "RESOURCE_EXHAUSTED",
            &format!(
                "You exceeded your current quota, please check your plan and billing details. For more information on this error, head to: https://ai.google.dev/gemini-api/docs/rate-limits. Please retry in {retry_delay}."
            ),
            json!([
                { "@type": "type.googleapis.com/google.rpc.QuotaFailure", "violations": [{
                    "quotaMetric": "generativelanguage.googleapis.com/generate_content_free_tier_requests",
                    "quotaId": "GenerateRequestsPerMinutePerProjectPerModel-FreeTier",
                    "quotaDimensions": { "location": "global", "model": model }, "quotaValue": "10" }] },
                { "@type": "type.googleapis.com/google.rpc.Help", "links": [{
                    "description": "Learn more about Gemini API quotas",
                    "url": "https://ai.google.dev/gemini-api/docs/rate-limits" }] },
                { "@type": "type.googleapis.com/google.rpc.RetryInfo", "retryDelay": retry_delay }
            ]),
        )),
        Scenario::QuotaPerDay => Reply::Err(error(
            StatusCode::TOO_MANY_REQUESTS,
            "RESOURCE_EXHAUSTED",
            "You exceeded your current quota, please check your plan and billing details.",
            json!([
                { "@type": "type.googleapis.com/google.rpc.QuotaFailure", "violations": [{
                    "quotaMetric": "generativelanguage.googleapis.com/generate_content_free_tier_requests",
                    "quotaId": "GenerateRequestsPerDayPerProjectPerModel-FreeTier",
                    "quotaDimensions": { "location": "global", "model": model }, "quotaValue": "100" }] }
            ]),
        )),
        Scenario::QuotaNoDetails => Reply::Err(error(
            StatusCode::TOO_MANY_REQUESTS,
            "RESOURCE_EXHAUSTED",
            "Your prepayment credits are depleted. Please go to AI Studio at https://ai.studio/projects to manage your project and billing.",
            json!([]),
        )),
        Scenario::Internal => Reply::Err(error(
            StatusCode::INTERNAL_SERVER_ERROR,
            "INTERNAL",
            "An internal error has occurred. Please retry or report in https://developers.generativeai.google/guide/troubleshooting",
            json!([]),
        )),
        Scenario::Unavailable => Reply::Err(error(
            StatusCode::SERVICE_UNAVAILABLE,
            "UNAVAILABLE",
            "The model is overloaded. Please try again later.",
            json!([]),
        )),
        Scenario::DeadlineExceeded => Reply::Err(error(
            StatusCode::GATEWAY_TIMEOUT,
            "DEADLINE_EXCEEDED",
            "Deadline expired before operation could complete.",
            json!([]),
        )),
    }
}

/// The SSE form of a response: for images the whole image comes in one chunk; the final chunk
/// carries finishReason and usage, as the SDK expects.
fn sse(v: Value) -> Response {
    let mut out = String::new();
    let candidates = v.get("candidates").and_then(Value::as_array).cloned().unwrap_or_default();
    if let Some(c) = candidates.first() {
        let parts =
            c.pointer("/content/parts").and_then(Value::as_array).cloned().unwrap_or_default();
        let n = parts.len();
        for (i, p) in parts.into_iter().enumerate() {
            let mut chunk = json!({ "candidates": [{ "content": { "role": "model", "parts": [p] }, "index": 0 }],
                                    "modelVersion": v["modelVersion"] });
            if i + 1 == n {
                chunk["candidates"][0]["finishReason"] = c["finishReason"].clone();
                chunk["usageMetadata"] = v["usageMetadata"].clone();
            }
            out.push_str(&format!("data: {chunk}\r\n\r\n"));
        }
        if n == 0 {
            out.push_str(&format!("data: {v}\r\n\r\n"));
        }
    } else {
        out.push_str(&format!("data: {v}\r\n\r\n"));
    }
    (StatusCode::OK, [(header::CONTENT_TYPE, "text/event-stream")], out).into_response()
}

/// A black-on-white line drawing of `photo`: gradient magnitude of the blurred grey image,
/// thresholded at its 92nd percentile, at 1024×1024 (what 2.5-flash returns for 1:1), RGB PNG.
pub fn line_drawing_png(photo: &image::DynamicImage) -> Vec<u8> {
    const N: u32 = 1024;
    let gray =
        image::imageops::resize(&photo.to_luma8(), N, N, image::imageops::FilterType::Triangle);
    let gray = image::imageops::blur(&gray, 2.0);
    let n = N as usize;
    let px = gray.as_raw();
    let mut mag = vec![0u32; n * n];
    for y in 1..n - 1 {
        for x in 1..n - 1 {
            let at = |dx: isize, dy: isize| {
                i32::from(px[(y as isize + dy) as usize * n + (x as isize + dx) as usize])
            };
            let gx = at(1, -1) + 2 * at(1, 0) + at(1, 1) - at(-1, -1) - 2 * at(-1, 0) - at(-1, 1);
            let gy = at(-1, 1) + 2 * at(0, 1) + at(1, 1) - at(-1, -1) - 2 * at(0, -1) - at(1, -1);
            mag[y * n + x] = gx.unsigned_abs() + gy.unsigned_abs();
        }
    }
    let mut sorted = mag.clone();
    let k = n * n * 92 / 100;
    let (_, t, _) = sorted.select_nth_unstable(k);
    let t = (*t).max(40);
    let rgb = image::RgbImage::from_fn(N, N, |x, y| {
        let v = if mag[y as usize * n + x as usize] > t { 0 } else { 255 };
        image::Rgb([v, v, v])
    });
    let mut out = Vec::new();
    rgb.write_to(&mut std::io::Cursor::new(&mut out), image::ImageFormat::Png)
        .expect("PNG encoding to memory cannot fail");
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn scenario_names_parse() {
        assert_eq!("image".parse::<Scenario>().unwrap(), Scenario::Image);
        assert_eq!(
            "rate-limit:0.2s".parse::<Scenario>().unwrap(),
            Scenario::RateLimited { retry_delay: "0.2s".into() }
        );
        assert_eq!(
            "slow:250".parse::<Scenario>().unwrap(),
            Scenario::Slow { delay: Duration::from_millis(250) }
        );
        assert!("nonsense".parse::<Scenario>().is_err());
    }

    #[test]
    fn both_base64_alphabets_decode() {
        let bytes: Vec<u8> = (0u8..=255).collect();
        let std = base64::engine::general_purpose::STANDARD.encode(&bytes);
        let url = base64::engine::general_purpose::URL_SAFE_NO_PAD.encode(&bytes);
        assert_ne!(std, url);
        assert_eq!(decode_base64(&std).unwrap(), bytes);
        assert_eq!(decode_base64(&url).unwrap(), bytes);
    }

    #[test]
    fn drawing_depends_on_the_photo() {
        let a = image::DynamicImage::ImageLuma8(image::GrayImage::from_fn(64, 64, |x, _| {
            image::Luma([if x < 32 { 0 } else { 255 }])
        }));
        let b = image::DynamicImage::ImageLuma8(image::GrayImage::from_fn(64, 64, |_, y| {
            image::Luma([if y < 32 { 0 } else { 255 }])
        }));
        let da = image::load_from_memory(&line_drawing_png(&a)).unwrap().to_luma8();
        let db = image::load_from_memory(&line_drawing_png(&b)).unwrap().to_luma8();
        assert_eq!(da.dimensions(), (1024, 1024));
        // A vertical edge gives a vertical line in the middle column, a horizontal one a row.
        assert_eq!(da.get_pixel(512, 200)[0], 0);
        assert_eq!(da.get_pixel(200, 512)[0], 255);
        assert_eq!(db.get_pixel(200, 512)[0], 0);
    }
}
