//! Gemini image-model client (`generateContent` over REST, hand-rolled on reqwest: Google ships
//! no Rust SDK for the Gemini API).
//!
//! Refusals arrive as HTTP 200 without an image, so every known refusal shape (no candidate,
//! `IMAGE_SAFETY`, `blockReason`, text only, other finish reasons) becomes its own
//! [`SketchError`] carrying the model's words. Retries follow Google's advice (exponential
//! backoff with jitter on 429/500/503/504 and transport errors), wait at least the server's
//! `RetryInfo.retryDelay` (Gemini sends no `Retry-After` header), and never retry what cannot
//! succeed: a bad or missing key, an unknown model, a malformed request, a daily quota or
//! depleted credits. One deadline bounds all attempts together.

use std::{
    fmt,
    hash::{BuildHasher, Hasher},
    io::Cursor,
    sync::{
        Arc,
        atomic::{AtomicU64, Ordering},
    },
    time::{Duration, Instant},
};

use base64::Engine;
use image::GrayImage;
use serde_json::{Value, json};

use super::{Sketch, SketchBackend, SketchError};

/// The paper's prompt, verbatim (Section "AI-Driven Sketch Generation").
pub const PAPER_PROMPT: &str = "Generate a minimalist, single-line portrait sketch of this face. Draw only essential features (eyes, nose, mouth, jawline). Use a single continuous or near-continuous line. Output should resemble a line drawing suitable for robotic drawing. Minimize the number of strokes.";

/// Google's endpoint (the official SDK's default base URL).
pub const DEFAULT_BASE_URL: &str = "https://generativelanguage.googleapis.com";
pub const DEFAULT_MODEL: &str = "gemini-2.5-flash-image";

/// Gemini client settings. `Debug` redacts the key.
#[derive(Clone)]
pub struct GeminiConfig {
    pub api_key: String,
    /// `GOOGLE_GEMINI_BASE_URL`; default [`DEFAULT_BASE_URL`].
    pub base_url: String,
    pub model: String,
    pub prompt: String,
    /// Overall deadline across all attempts and waits.
    pub timeout: Duration,
    pub max_attempts: u32,
    pub initial_backoff: Duration,
    pub max_backoff: Duration,
}

impl fmt::Debug for GeminiConfig {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.debug_struct("GeminiConfig")
            .field("api_key", &"<redacted>")
            .field("base_url", &self.base_url)
            .field("model", &self.model)
            .field("prompt", &self.prompt)
            .field("timeout", &self.timeout)
            .field("max_attempts", &self.max_attempts)
            .field("initial_backoff", &self.initial_backoff)
            .field("max_backoff", &self.max_backoff)
            .finish()
    }
}

impl GeminiConfig {
    /// Defaults (paper prompt, 2.5-flash-image, 90 s, 4 attempts from 1 s up to 20 s) for a key.
    pub fn new(api_key: impl Into<String>) -> Self {
        Self {
            api_key: api_key.into(),
            base_url: DEFAULT_BASE_URL.into(),
            model: DEFAULT_MODEL.into(),
            prompt: PAPER_PROMPT.into(),
            timeout: Duration::from_secs(90),
            max_attempts: 4,
            initial_backoff: Duration::from_secs(1),
            max_backoff: Duration::from_secs(20),
        }
    }

    /// From `GEMINI_API_KEY` (None when unset or empty), `GOOGLE_GEMINI_BASE_URL`, and the
    /// optional `GEMINI_MODEL`, `GEMINI_PROMPT`, `GEMINI_TIMEOUT_SECS`, `GEMINI_MAX_ATTEMPTS`.
    pub fn from_env() -> Option<Self> {
        let var =
            |k: &str| std::env::var(k).ok().map(|v| v.trim().to_string()).filter(|v| !v.is_empty());
        let mut cfg = Self::new(var("GEMINI_API_KEY")?);
        if let Some(u) = var("GOOGLE_GEMINI_BASE_URL") {
            cfg.base_url = u;
        }
        if let Some(m) = var("GEMINI_MODEL") {
            cfg.model = m;
        }
        if let Some(p) = var("GEMINI_PROMPT") {
            cfg.prompt = p;
        }
        if let Some(t) = var("GEMINI_TIMEOUT_SECS").and_then(|t| t.parse::<f64>().ok())
            && t.is_finite()
            && t > 0.0
        {
            cfg.timeout = Duration::from_secs_f64(t);
        }
        if let Some(n) = var("GEMINI_MAX_ATTEMPTS").and_then(|n| n.parse().ok()) {
            cfg.max_attempts = n;
        }
        Some(cfg)
    }
}

/// Call counters for `/metrics`.
#[derive(Debug, Default)]
pub struct GeminiStats {
    /// `sketch` calls.
    pub calls: AtomicU64,
    /// Calls that returned an image.
    pub successes: AtomicU64,
    /// Calls that failed (any reason).
    pub failures: AtomicU64,
    /// HTTP attempts sent (calls + retries).
    pub http_requests: AtomicU64,
    /// Attempts repeated after a retryable failure.
    pub retries: AtomicU64,
    /// Failures by class.
    pub refusals: AtomicU64,
    pub quota_errors: AtomicU64,
    pub http_errors: AtomicU64,
    pub transport_errors: AtomicU64,
    pub timeouts: AtomicU64,
    pub bad_responses: AtomicU64,
    /// Wall time of successful calls, for a mean latency.
    pub success_millis: AtomicU64,
}

/// A plain copy of [`GeminiStats`].
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, serde::Serialize)]
pub struct GeminiStatsSnapshot {
    pub calls: u64,
    pub successes: u64,
    pub failures: u64,
    pub http_requests: u64,
    pub retries: u64,
    pub refusals: u64,
    pub quota_errors: u64,
    pub http_errors: u64,
    pub transport_errors: u64,
    pub timeouts: u64,
    pub bad_responses: u64,
    pub success_millis: u64,
}

impl GeminiStats {
    pub fn snapshot(&self) -> GeminiStatsSnapshot {
        let l = |a: &AtomicU64| a.load(Ordering::Relaxed);
        GeminiStatsSnapshot {
            calls: l(&self.calls),
            successes: l(&self.successes),
            failures: l(&self.failures),
            http_requests: l(&self.http_requests),
            retries: l(&self.retries),
            refusals: l(&self.refusals),
            quota_errors: l(&self.quota_errors),
            http_errors: l(&self.http_errors),
            transport_errors: l(&self.transport_errors),
            timeouts: l(&self.timeouts),
            bad_responses: l(&self.bad_responses),
            success_millis: l(&self.success_millis),
        }
    }

    fn count_failure(&self, e: &SketchError) {
        self.failures.fetch_add(1, Ordering::Relaxed);
        let c = match e {
            SketchError::GeminiNoImage { .. }
            | SketchError::GeminiImageSafety { .. }
            | SketchError::GeminiBlocked { .. }
            | SketchError::GeminiTextOnly { .. }
            | SketchError::GeminiFinish { .. } => &self.refusals,
            SketchError::GeminiQuota { .. } => &self.quota_errors,
            SketchError::GeminiTransport { .. } => &self.transport_errors,
            SketchError::GeminiTimeout { .. } => &self.timeouts,
            SketchError::GeminiBadResponse(_) => &self.bad_responses,
            _ => &self.http_errors,
        };
        c.fetch_add(1, Ordering::Relaxed);
    }
}

/// The Gemini backend ("gemini").
pub struct GeminiSketcher {
    cfg: GeminiConfig,
    url: reqwest::Url,
    client: reqwest::Client,
    stats: Arc<GeminiStats>,
}

impl fmt::Debug for GeminiSketcher {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.debug_struct("GeminiSketcher")
            .field("cfg", &self.cfg)
            .field("url", &self.url.as_str())
            .finish_non_exhaustive()
    }
}

/// What one HTTP attempt led to.
enum Attempt {
    Done(Result<GrayImage, SketchError>),
    /// Retry after at least this long (the server's `retryDelay`, if any).
    Retry(SketchError, Option<Duration>),
}

impl GeminiSketcher {
    pub fn new(cfg: GeminiConfig) -> Result<Self, SketchError> {
        if cfg.api_key.trim().is_empty() {
            return Err(SketchError::Config("the Gemini API key is empty".into()));
        }
        if cfg.model.trim().is_empty() || cfg.model.contains(['/', ':', '?', '#']) {
            return Err(SketchError::Config(format!("bad Gemini model name {:?}", cfg.model)));
        }
        let base = cfg.base_url.trim_end_matches('/');
        let url =
            reqwest::Url::parse(&format!("{base}/v1beta/models/{}:generateContent", cfg.model))
                .map_err(|e| {
                    SketchError::Config(format!("bad Gemini base URL {:?}: {e}", cfg.base_url))
                })?;
        let client = reqwest::Client::builder()
            .connect_timeout(Duration::from_secs(10))
            .user_agent(concat!("geminipainter-portrait-service/", env!("CARGO_PKG_VERSION")))
            .build()
            .map_err(|e| SketchError::Config(format!("HTTP client: {e}")))?;
        Ok(Self { cfg, url, client, stats: Arc::default() })
    }

    pub fn config(&self) -> &GeminiConfig {
        &self.cfg
    }

    pub fn stats(&self) -> &GeminiStats {
        &self.stats
    }

    /// Shared handle to the counters (outlives the sketcher; for the metrics endpoint).
    pub fn stats_handle(&self) -> Arc<GeminiStats> {
        self.stats.clone()
    }

    /// Anything the server or the transport says passes through here before it reaches an error
    /// or a log, in case it echoes the key.
    fn redact(&self, s: impl Into<String>) -> String {
        let s = s.into();
        if self.cfg.api_key.len() >= 4 { s.replace(&self.cfg.api_key, "<redacted>") } else { s }
    }

    fn request_body(&self, face: &GrayImage) -> Result<Value, SketchError> {
        let mut png = Vec::new();
        face.write_to(&mut Cursor::new(&mut png), image::ImageFormat::Png)
            .map_err(|e| SketchError::Config(format!("encoding the face crop: {e}")))?;
        Ok(json!({
            "contents": [{ "role": "user", "parts": [
                { "inlineData": { "mimeType": "image/png",
                                  "data": base64::engine::general_purpose::STANDARD.encode(&png) } },
                { "text": self.cfg.prompt }
            ]}],
            "generationConfig": {
                "responseModalities": ["IMAGE"],
                "imageConfig": { "aspectRatio": "1:1" }
            }
        }))
    }

    async fn attempt(&self, body: &Value, remaining: Duration, attempts: u32) -> Attempt {
        self.stats.http_requests.fetch_add(1, Ordering::Relaxed);
        let mut key = match reqwest::header::HeaderValue::from_str(&self.cfg.api_key) {
            Ok(k) => k,
            Err(_) => {
                return Attempt::Done(Err(SketchError::Config(
                    "the Gemini API key contains characters not allowed in a header".into(),
                )));
            }
        };
        key.set_sensitive(true);
        let sent = self
            .client
            .post(self.url.clone())
            .header("x-goog-api-key", key)
            .json(body)
            .timeout(remaining)
            .send()
            .await;
        let resp = match sent {
            Ok(r) => r,
            Err(e) => return Attempt::Retry(self.transport_error(&e, attempts), None),
        };
        let status = resp.status();
        let bytes = match resp.bytes().await {
            Ok(b) => b,
            Err(e) => return Attempt::Retry(self.transport_error(&e, attempts), None),
        };
        if status.is_success() {
            return Attempt::Done(self.parse_success(&bytes));
        }
        self.classify_http_error(status.as_u16(), &bytes, attempts)
    }

    fn transport_error(&self, e: &reqwest::Error, attempts: u32) -> SketchError {
        // Strip the URL (no key in it, but keep messages short and safe anyway).
        let mut msg = e.to_string();
        if let Some(u) = e.url() {
            msg = msg.replace(u.as_str(), self.url.path());
        }
        let kind = if e.is_timeout() {
            "timed out"
        } else if e.is_connect() {
            "connection failed"
        } else {
            "transport error"
        };
        SketchError::GeminiTransport { message: self.redact(format!("{kind}: {msg}")), attempts }
    }

    fn classify_http_error(&self, status: u16, bytes: &[u8], attempts: u32) -> Attempt {
        let body: Value = serde_json::from_slice(bytes).unwrap_or(Value::Null);
        let err = body.get("error").cloned().unwrap_or(Value::Null);
        let message = self.redact(
            err.get("message").and_then(Value::as_str).map(str::to_string).unwrap_or_else(|| {
                String::from_utf8_lossy(&bytes[..bytes.len().min(300)]).into_owned()
            }),
        );
        let api_status = err.get("status").and_then(Value::as_str).unwrap_or("").to_string();
        let details: Vec<Value> =
            err.get("details").and_then(Value::as_array).cloned().unwrap_or_default();
        let retry_delay =
            details.iter().filter(|d| type_is(d, "google.rpc.RetryInfo")).find_map(|d| {
                d.get("retryDelay").and_then(Value::as_str).and_then(parse_proto_duration)
            });
        let reason = details
            .iter()
            .filter(|d| type_is(d, "google.rpc.ErrorInfo"))
            .find_map(|d| d.get("reason").and_then(Value::as_str))
            .unwrap_or("");

        match status {
            429 => {
                let quota_ids: Vec<&str> = details
                    .iter()
                    .filter(|d| type_is(d, "google.rpc.QuotaFailure"))
                    .flat_map(|d| {
                        d.get("violations").and_then(Value::as_array).into_iter().flatten()
                    })
                    .filter_map(|v| v.get("quotaId").and_then(Value::as_str))
                    .collect();
                let per_day = quota_ids.iter().any(|q| q.contains("PerDay"));
                let depleted = message.to_ascii_lowercase().contains("credits are depleted");
                let short_term =
                    retry_delay.is_some() || quota_ids.iter().any(|q| q.contains("PerMinute"));
                let e = SketchError::GeminiQuota { message };
                if per_day || depleted || !short_term {
                    Attempt::Done(Err(e))
                } else {
                    Attempt::Retry(e, retry_delay)
                }
            }
            500 | 502 | 503 | 504 | 408 => Attempt::Retry(
                SketchError::GeminiHttp { status, api_status, message, attempts },
                retry_delay,
            ),
            401 | 403 => {
                Attempt::Done(Err(SketchError::GeminiAuth { status, api_status, message }))
            }
            400 if reason == "API_KEY_INVALID" => {
                Attempt::Done(Err(SketchError::GeminiAuth { status, api_status, message }))
            }
            _ => Attempt::Done(Err(SketchError::GeminiHttp {
                status,
                api_status,
                message,
                attempts,
            })),
        }
    }

    fn parse_success(&self, bytes: &[u8]) -> Result<GrayImage, SketchError> {
        let v: Value = serde_json::from_slice(bytes)
            .map_err(|e| SketchError::GeminiBadResponse(format!("response is not JSON: {e}")))?;
        parse_generate_response(&v).map_err(|e| match e {
            SketchError::GeminiTextOnly { text } => {
                SketchError::GeminiTextOnly { text: self.redact(text) }
            }
            other => other,
        })
    }

    fn backoff(&self, retry_no: u32) -> Duration {
        let exp =
            self.cfg.initial_backoff.as_secs_f64() * 2f64.powi(retry_no.saturating_sub(1) as i32);
        let capped = exp.min(self.cfg.max_backoff.as_secs_f64());
        // "Equal jitter": half fixed, half random, so retries from many jobs spread out but
        // never collapse to zero.
        let r = std::collections::hash_map::RandomState::new().build_hasher().finish();
        let unit = (r >> 11) as f64 / (1u64 << 53) as f64;
        Duration::from_secs_f64(capped * (0.5 + 0.5 * unit))
    }
}

fn type_is(detail: &Value, suffix: &str) -> bool {
    detail.get("@type").and_then(Value::as_str).is_some_and(|t| t.ends_with(suffix))
}

/// Protobuf JSON `Duration` ("15s", "45.837906927s", "0.2s").
pub fn parse_proto_duration(s: &str) -> Option<Duration> {
    let secs: f64 = s.trim().strip_suffix('s')?.parse().ok()?;
    (secs.is_finite() && secs >= 0.0).then(|| Duration::from_secs_f64(secs))
}

/// Base64 in either alphabet, padded or not.
fn decode_base64(data: &str) -> Option<Vec<u8>> {
    use base64::engine::general_purpose::{STANDARD, STANDARD_NO_PAD, URL_SAFE, URL_SAFE_NO_PAD};
    let data = data.trim();
    [STANDARD, URL_SAFE, STANDARD_NO_PAD, URL_SAFE_NO_PAD].iter().find_map(|e| e.decode(data).ok())
}

fn field<'a>(v: &'a Value, camel: &str, snake: &str) -> Option<&'a Value> {
    v.get(camel).or_else(|| v.get(snake))
}

/// Turns a 200 `GenerateContentResponse` into the sketch image or the refusal it carries.
pub fn parse_generate_response(v: &Value) -> Result<GrayImage, SketchError> {
    let candidates =
        v.get("candidates").and_then(Value::as_array).map(Vec::as_slice).unwrap_or(&[]);
    let feedback = field(v, "promptFeedback", "prompt_feedback");
    let Some(cand) = candidates.first() else {
        if let Some(reason) =
            feedback.and_then(|f| field(f, "blockReason", "block_reason")).and_then(Value::as_str)
        {
            let message = feedback
                .and_then(|f| field(f, "blockReasonMessage", "block_reason_message"))
                .and_then(Value::as_str)
                .map(str::to_string);
            return Err(SketchError::GeminiBlocked { reason: reason.to_string(), message });
        }
        return Err(SketchError::GeminiBadResponse("no candidates and no blockReason".into()));
    };
    let finish = field(cand, "finishReason", "finish_reason").and_then(Value::as_str).unwrap_or("");
    let finish_message =
        field(cand, "finishMessage", "finish_message").and_then(Value::as_str).map(str::to_string);
    let parts =
        cand.pointer("/content/parts").and_then(Value::as_array).map(Vec::as_slice).unwrap_or(&[]);
    let mut texts = Vec::new();
    let mut undecodable = None;
    for p in parts {
        // Thinking models (Gemini 3) add draft images marked as thoughts.
        if p.get("thought").and_then(Value::as_bool) == Some(true) {
            continue;
        }
        if let Some(t) = p.get("text").and_then(Value::as_str) {
            texts.push(t.trim().to_string());
        }
        let Some(inline) = field(p, "inlineData", "inline_data") else { continue };
        let mime = field(inline, "mimeType", "mime_type").and_then(Value::as_str).unwrap_or("");
        if !mime.starts_with("image/") {
            continue;
        }
        let data = inline.get("data").and_then(Value::as_str).unwrap_or("");
        let decoded =
            decode_base64(data).ok_or_else(|| "image data is not base64".to_string()).and_then(
                |b| image::load_from_memory(&b).map_err(|e| format!("image does not decode: {e}")),
            );
        match decoded {
            Ok(img) => return Ok(normalise_sketch(img.to_luma8())),
            Err(e) => undecodable = Some(e),
        }
    }
    if let Some(e) = undecodable {
        return Err(SketchError::GeminiBadResponse(e));
    }
    let text = texts.into_iter().filter(|t| !t.is_empty()).collect::<Vec<_>>().join(" ");
    match finish {
        "NO_IMAGE" => Err(SketchError::GeminiNoImage {
            finish_reason: finish.into(),
            message: finish_message.or((!text.is_empty()).then_some(text)),
        }),
        "IMAGE_SAFETY" => Err(SketchError::GeminiImageSafety { message: finish_message }),
        "STOP" | "" if !text.is_empty() => Err(SketchError::GeminiTextOnly { text }),
        "STOP" | "" => Err(SketchError::GeminiNoImage {
            finish_reason: if finish.is_empty() { "none".into() } else { finish.into() },
            message: finish_message,
        }),
        other => Err(SketchError::GeminiFinish {
            reason: other.into(),
            message: finish_message.or((!text.is_empty()).then_some(text)),
        }),
    }
}

/// The contract is dark lines on white; a model that draws white on black gets inverted.
fn normalise_sketch(mut img: GrayImage) -> GrayImage {
    let n = u64::from(img.width()) * u64::from(img.height());
    let sum: u64 = img.as_raw().iter().map(|&v| u64::from(v)).sum();
    if n > 0 && sum / n < 128 {
        image::imageops::invert(&mut img);
    }
    img
}

#[async_trait::async_trait]
impl SketchBackend for GeminiSketcher {
    fn name(&self) -> &'static str {
        "gemini"
    }

    async fn sketch(&self, face: &GrayImage) -> Result<Sketch, SketchError> {
        self.stats.calls.fetch_add(1, Ordering::Relaxed);
        let start = Instant::now();
        let result = self.sketch_inner(face, start).await;
        match &result {
            Ok(_) => {
                self.stats.successes.fetch_add(1, Ordering::Relaxed);
                self.stats
                    .success_millis
                    .fetch_add(start.elapsed().as_millis() as u64, Ordering::Relaxed);
            }
            Err(e) => {
                self.stats.count_failure(e);
                tracing::warn!(code = %e.code(), error = %e, "gemini sketch failed");
            }
        }
        result.map(|image| Sketch { image, backend: "gemini".into(), fallback_reason: None })
    }
}

impl GeminiSketcher {
    async fn sketch_inner(
        &self,
        face: &GrayImage,
        start: Instant,
    ) -> Result<GrayImage, SketchError> {
        let deadline = start + self.cfg.timeout;
        let timeout_err = || SketchError::GeminiTimeout { seconds: start.elapsed().as_secs_f64() };
        let body = self.request_body(face)?;
        let mut attempt_no = 0u32;
        loop {
            attempt_no += 1;
            let remaining = deadline.saturating_duration_since(Instant::now());
            if remaining.is_zero() {
                return Err(timeout_err());
            }
            let outcome = self.attempt(&body, remaining, attempt_no).await;
            let (err, server_delay) = match outcome {
                Attempt::Done(r) => return r,
                Attempt::Retry(e, d) => (e, d),
            };
            if Instant::now() >= deadline {
                return Err(timeout_err());
            }
            if attempt_no >= self.cfg.max_attempts.max(1) {
                return Err(err);
            }
            let wait = server_delay
                .map_or_else(|| self.backoff(attempt_no), |d| d.max(self.backoff(attempt_no) / 4));
            if Instant::now() + wait >= deadline {
                // Waiting would only end in a timeout: report what actually went wrong.
                tracing::warn!(
                    code = %err.code(),
                    wait_ms = wait.as_millis() as u64,
                    "gemini retry would pass the deadline"
                );
                return Err(err);
            }
            tracing::info!(attempt = attempt_no, code = %err.code(), error = %err, wait_ms = wait.as_millis() as u64, "retrying gemini");
            self.stats.retries.fetch_add(1, Ordering::Relaxed);
            tokio::time::sleep(wait).await;
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn proto_durations() {
        assert_eq!(parse_proto_duration("15s"), Some(Duration::from_secs(15)));
        assert_eq!(parse_proto_duration("45.8s"), Some(Duration::from_millis(45_800)));
        assert_eq!(parse_proto_duration("0.2s"), Some(Duration::from_millis(200)));
        assert_eq!(parse_proto_duration("15"), None);
        assert_eq!(parse_proto_duration("-1s"), None);
    }

    #[test]
    fn debug_redacts_the_key() {
        let cfg = GeminiConfig::new("AIzaSecretKey123");
        let s = format!("{cfg:?}");
        assert!(!s.contains("AIzaSecretKey123"), "{s}");
        let g = GeminiSketcher::new(cfg).unwrap();
        assert!(!format!("{g:?}").contains("AIzaSecretKey123"));
    }

    #[test]
    fn prompt_is_the_papers() {
        assert!(PAPER_PROMPT.starts_with("Generate a minimalist, single-line portrait sketch"));
        assert!(PAPER_PROMPT.ends_with("Minimize the number of strokes."));
    }

    #[test]
    fn refusal_shapes_are_distinct() {
        let cases = [
            (
                json!({"candidates":[{"content":{},"finishReason":"NO_IMAGE","index":0}]}),
                "gemini_no_image",
            ),
            (json!({"candidates":[{"finishReason":"NO_IMAGE","index":0}]}), "gemini_no_image"),
            (
                json!({"candidates":[{"content":{},"finishReason":"IMAGE_SAFETY","finishMessage":"Unable to show"}]}),
                "gemini_image_safety",
            ),
            (
                json!({"candidates":[{"content":{"parts":[{"text":"I cannot"}],"role":"model"},"finishReason":"STOP"}]}),
                "gemini_text_only",
            ),
            (json!({"promptFeedback":{"blockReason":"PROHIBITED_CONTENT"}}), "gemini_blocked"),
            (json!({"candidates":[{"content":{},"finishReason":"IMAGE_OTHER"}]}), "gemini_finish"),
            (json!({}), "gemini_bad_response"),
        ];
        for (v, code) in cases {
            assert_eq!(parse_generate_response(&v).unwrap_err().code(), code, "{v}");
        }
        let e = parse_generate_response(&json!({"candidates":[{"content":{},"finishReason":"IMAGE_SAFETY","finishMessage":"Unable to show"}]})).unwrap_err();
        assert!(e.to_string().contains("Unable to show"));
    }

    #[test]
    fn thought_images_are_skipped_and_url_safe_base64_accepted() {
        let img = GrayImage::from_fn(8, 8, |x, _| image::Luma([if x < 2 { 0 } else { 255 }]));
        let mut png = Vec::new();
        img.write_to(&mut Cursor::new(&mut png), image::ImageFormat::Png).unwrap();
        let url = base64::engine::general_purpose::URL_SAFE_NO_PAD.encode(&png);
        let v = json!({"candidates":[{"content":{"parts":[
            {"inlineData":{"mimeType":"image/png","data":"not an image"},"thought":true},
            {"inline_data":{"mime_type":"image/png","data":url}}]},"finishReason":"STOP"}]});
        let out = parse_generate_response(&v).unwrap();
        assert_eq!(out.dimensions(), (8, 8));
        assert_eq!(out.get_pixel(0, 0)[0], 0);
    }
}
