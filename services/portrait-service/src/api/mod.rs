//! The REST API (axum): routes, JSON errors, auth and rate-limit layers, HTTP metrics.

mod auth;
mod jobs;
mod linger;
mod operator;
mod ratelimit;
mod robots;
mod view;
mod web;

pub use auth::{Caller, client_net};
pub use linger::Linger;
pub use ratelimit::RateLimiter;
pub use view::{JobCache, job_view};

use std::sync::Arc;
use std::time::{Duration, Instant};

use axum::extract::rejection::{JsonRejection, PathRejection, QueryRejection};
use axum::extract::{DefaultBodyLimit, FromRef, MatchedPath, Request, State};
use axum::http::{HeaderValue, StatusCode};
use axum::middleware::{self, Next};
use axum::response::{IntoResponse, Response};
use axum::routing::{delete, get, post};
use axum::{Json, Router};
use serde_json::json;
use tokio_util::sync::CancellationToken;
use tower_http::cors::{AllowOrigin, CorsLayer};
use tower_http::trace::TraceLayer;

use crate::config::Config;
use crate::fleet::Fleet;
use crate::jobs::{Jobs, SubmitError};
use crate::metrics::{HttpLabel, Metrics, RouteLabel, StateLabel};
use crate::model::ErrorCode;
use crate::pipeline::sketch::GeminiStats;
use crate::robots::Robots;
use crate::stages::Rejection;
use crate::store::{Store, StoreError};

/// What the HTTP side holds. Handlers take only the parts they need (`State<Store>`,
/// `State<Jobs>`, …) through [`FromRef`].
#[derive(Clone, FromRef)]
pub struct ApiState {
    pub config: Arc<Config>,
    pub store: Store,
    pub fleet: Fleet,
    pub metrics: Arc<Metrics>,
    pub jobs: Jobs,
    pub robots: Robots,
    pub limits: Limits,
    /// Rendered job JSON, invalidated by any store write.
    pub job_cache: Arc<JobCache>,
    /// Cancelled when the service stops taking work.
    pub shutdown: CancellationToken,
    /// Gemini's call counters when Gemini is in use (exported on `/metrics`).
    pub gemini: Option<Arc<GeminiStats>>,
}

/// The per-client rate limits (uploads, other requests) and the per-address allowance of
/// wrong API keys.
#[derive(Debug, Clone)]
pub struct Limits {
    pub upload: Arc<RateLimiter>,
    pub read: Arc<RateLimiter>,
    pub auth_failures: Arc<RateLimiter>,
}

/// Wrong keys one address may send at once, and then per minute: enough for an operator who
/// mistypes, and at most 14,400 guesses a day at a key.
const WRONG_KEYS_BURST: u32 = 10;
const WRONG_KEYS_PER_MIN: u32 = 10;

impl Limits {
    pub fn from_config(config: &Config) -> Limits {
        Limits {
            upload: Arc::new(RateLimiter::per_minute(
                config.upload_rate_per_min,
                config.upload_burst,
            )),
            read: Arc::new(RateLimiter::per_second(config.read_rate_per_sec)),
            auth_failures: Arc::new(RateLimiter::per_minute(WRONG_KEYS_PER_MIN, WRONG_KEYS_BURST)),
        }
    }
}

/// The one error of the HTTP boundary: a code (which decides the status) and a message,
/// answered as `{ "error": { "code", "message" } }` (**contract**). Every rejection, axum's
/// own extractor rejections included, goes through it.
#[derive(Debug, Clone)]
pub struct ApiError {
    pub code: ErrorCode,
    pub message: String,
    pub retry_after: Option<u64>,
}

impl ApiError {
    pub fn new(code: ErrorCode, message: impl Into<String>) -> Self {
        ApiError { code, message: message.into(), retry_after: None }
    }
    pub fn status(&self) -> StatusCode {
        StatusCode::from_u16(self.code.http_status()).unwrap_or(StatusCode::INTERNAL_SERVER_ERROR)
    }
    pub fn not_found(message: impl Into<String>) -> Self {
        Self::new(ErrorCode::NotFound, message)
    }
    pub fn unauthorized(message: impl Into<String>) -> Self {
        Self::new(ErrorCode::Unauthorized, message)
    }
    pub fn forbidden(message: impl Into<String>) -> Self {
        Self::new(ErrorCode::Forbidden, message)
    }
    pub fn rate_limited(wait_s: u64) -> Self {
        let mut e = Self::new(
            ErrorCode::RateLimited,
            format!("Too many requests; please try again in {wait_s} s."),
        );
        e.retry_after = Some(wait_s);
        e
    }
    pub fn internal(err: impl std::fmt::Display) -> Self {
        tracing::error!(error = %err, "internal error");
        Self::new(ErrorCode::Internal, "Something went wrong on our side; please try again.")
    }
}

impl From<StoreError> for ApiError {
    fn from(e: StoreError) -> Self {
        ApiError::internal(e)
    }
}

impl From<Rejection> for ApiError {
    fn from(r: Rejection) -> Self {
        let code = r.code();
        // Our own failures (the detector, encoding) are not the visitor's business.
        if code.http_status() >= 500 {
            ApiError::internal(r)
        } else {
            ApiError::new(code, r.to_string())
        }
    }
}

impl From<SubmitError> for ApiError {
    fn from(e: SubmitError) -> Self {
        match e {
            SubmitError::Empty => {
                ApiError::new(ErrorCode::EmptyUpload, "The upload was empty; send a photo.")
            }
            SubmitError::Rejected(r) => r.into(),
            SubmitError::Store(e) => e.into(),
            SubmitError::Busy(_) => {
                let mut e = ApiError::new(
                    ErrorCode::NoCapacity,
                    "Every photo checker is busy right now; please try again in a moment.",
                );
                e.retry_after = Some(5);
                e
            }
        }
    }
}

impl From<QueryRejection> for ApiError {
    fn from(e: QueryRejection) -> Self {
        ApiError::new(ErrorCode::BadRequest, format!("Bad query string: {}", e.body_text()))
    }
}

impl From<PathRejection> for ApiError {
    fn from(e: PathRejection) -> Self {
        ApiError::new(ErrorCode::BadRequest, e.body_text())
    }
}

impl From<JsonRejection> for ApiError {
    fn from(e: JsonRejection) -> Self {
        ApiError::new(ErrorCode::BadRequest, e.body_text())
    }
}

/// Largest JSON request body (a robot's registration, a restart): a few hundred bytes each.
pub const MAX_JSON_BODY: usize = 64 * 1024;

/// A small JSON request body, whole, within `limit` and `deadline`: JSON errors for another
/// content type (415), too large (413), too slow (408) and cut off (400), where axum's
/// extractors answer plain text. The content type is required so that a page on another site
/// cannot send these bodies as a form or `text/plain`, which browsers do without asking the
/// service first. The deadline is for the whole body: the router's body timeout restarts at
/// every chunk, so a body trickled a byte at a time would otherwise hold its connection.
pub async fn read_json_body(
    headers: &http::HeaderMap,
    body: axum::body::Body,
    limit: usize,
    deadline: Duration,
) -> Result<bytes::Bytes, ApiError> {
    let json = headers
        .get(http::header::CONTENT_TYPE)
        .and_then(|v| v.to_str().ok())
        .and_then(|v| v.split(';').next())
        .map(|m| m.trim().to_ascii_lowercase())
        .is_some_and(|m| {
            m == "application/json" || (m.starts_with("application/") && m.ends_with("+json"))
        });
    if !json {
        return Err(ApiError::new(
            ErrorCode::NotJson,
            "Send the body as JSON, with Content-Type: application/json.",
        ));
    }
    let slow =
        || ApiError::new(ErrorCode::RequestTimeout, "The request body took too long to arrive.");
    match tokio::time::timeout(deadline, axum::body::to_bytes(body, limit)).await {
        Err(_) => Err(slow()),
        Ok(Ok(b)) => Ok(b),
        Ok(Err(e)) => {
            let mut cur: Option<&(dyn std::error::Error + 'static)> = Some(&e);
            while let Some(err) = cur {
                if err.is::<http_body_util::LengthLimitError>() {
                    return Err(ApiError::new(
                        ErrorCode::BodyTooLarge,
                        format!("The request body is over {limit} bytes."),
                    ));
                }
                if err.is::<tower_http::timeout::TimeoutError>() {
                    return Err(slow());
                }
                cur = err.source();
            }
            Err(ApiError::new(ErrorCode::BadRequest, "The request body did not arrive completely."))
        }
    }
}

/// `Query` whose rejection is an [`ApiError`] (JSON), not axum's plain text.
#[derive(Debug, axum::extract::FromRequestParts)]
#[from_request(via(axum::extract::Query), rejection(ApiError))]
pub struct ApiQuery<T>(pub T);

/// `Path` whose rejection is an [`ApiError`] (JSON), not axum's plain text.
#[derive(Debug, axum::extract::FromRequestParts)]
#[from_request(via(axum::extract::Path), rejection(ApiError))]
pub struct ApiPath<T>(pub T);

impl IntoResponse for ApiError {
    fn into_response(self) -> Response {
        let status = self.status();
        let body = Json(json!({ "error": { "code": self.code, "message": self.message } }));
        let mut resp = (status, body).into_response();
        if let Some(s) = self.retry_after
            && let Ok(v) = HeaderValue::from_str(&s.to_string())
        {
            resp.headers_mut().insert(http::header::RETRY_AFTER, v);
        }
        // A refused oversize body is left unread, so the connection cannot carry another
        // request; saying so stops clients from reusing it and failing their next upload.
        if status == StatusCode::PAYLOAD_TOO_LARGE {
            resp.headers_mut().insert(http::header::CONNECTION, HeaderValue::from_static("close"));
        }
        resp
    }
}

/// A 5xx answer in the log: a 503 is the service shedding load as it should (the count is in
/// `/metrics`), so it is not logged as an error the way a 500 is.
fn log_failure(
    class: tower_http::classify::ServerErrorsFailureClass,
    latency: Duration,
    _span: &tracing::Span,
) {
    use tower_http::classify::ServerErrorsFailureClass::StatusCode as Status;
    let ms = latency.as_secs_f64() * 1e3;
    match class {
        Status(s) if s == StatusCode::SERVICE_UNAVAILABLE => {
            tracing::info!(latency_ms = ms, "answered 503: the service is busy or stopping")
        }
        other => tracing::error!(latency_ms = ms, classification = %other, "response failed"),
    }
}

/// The whole HTTP app over `state` (no listener: tests drive it with `oneshot`).
pub fn router(state: ApiState) -> Router {
    let cfg = state.config.clone();
    let client_routes = Router::new()
        .route("/v1/jobs", post(jobs::create).get(jobs::list))
        .route("/v1/jobs/{id}", get(jobs::get))
        .route("/v1/jobs/{id}/cancel", post(jobs::cancel))
        .route("/v1/jobs/{id}/events", get(jobs::events))
        .route("/v1/jobs/{id}/sketch.png", get(jobs::sketch_png))
        .route("/v1/jobs/{id}/plan.svg", get(jobs::plan_svg))
        .route("/v1/jobs/{id}/plan.json", get(jobs::plan_json))
        .route("/v1/jobs/{id}/drawing.png", get(jobs::drawing_png))
        .route_layer(middleware::from_fn_with_state(state.clone(), auth::client_auth));
    let fleet_routes = Router::new()
        .route("/v1/robots", get(robots::list).post(robots::add))
        .route("/v1/robots/{id}", delete(robots::remove).get(robots::get))
        .route("/v1/robots/{id}/reset", post(operator::reset_robot))
        .route("/v1/robots/{id}/sheet", post(operator::sheet_changed))
        .route("/v1/robots/{id}/test", post(operator::start_test))
        .route("/v1/robots/{id}/test.png", get(operator::test_png))
        .route("/v1/queue", get(operator::queue))
        .route("/v1/stats", get(operator::stats))
        .route("/v1/jobs/{id}/retry", post(operator::retry))
        .route("/v1/jobs/{id}/pause", post(operator::pause))
        .route("/v1/jobs/{id}/resume", post(operator::resume))
        .route("/v1/jobs/{id}/restart", post(operator::restart))
        .route_layer(middleware::from_fn_with_state(state.clone(), auth::admin_auth));
    let mut router = Router::new()
        .route("/", get(web::index))
        .route("/jobs/{id}", get(web::index))
        .route("/operator", get(web::operator))
        .route("/app.js", get(web::app_js))
        .route("/operator.js", get(web::operator_js))
        .route("/app.css", get(web::app_css))
        .route("/favicon.svg", get(web::favicon))
        .route("/favicon.ico", get(web::favicon))
        .route("/v1/config", get(web::config))
        .route("/healthz", get(healthz))
        .route("/metrics", get(metrics))
        .route("/openapi.json", get(openapi))
        .merge(client_routes)
        .merge(fleet_routes)
        .fallback(|| async { ApiError::not_found("No such endpoint.") })
        .method_not_allowed_fallback(|| async {
            ApiError::new(ErrorCode::MethodNotAllowed, "This endpoint does not take that method.")
        })
        // The upload reader enforces the configured limit itself (and answers 413 JSON);
        // this only lifts axum's 2 MB default for the multipart extractor.
        .layer(DefaultBodyLimit::max(cfg.max_upload_bytes + 64 * 1024))
        // A body trickled in byte by byte ends with an error after this long (uploads answer
        // 408 themselves a little earlier; this bounds every other body too).
        .layer(tower_http::timeout::RequestBodyTimeoutLayer::new(cfg.body_timeout))
        .layer(middleware::from_fn_with_state(state.clone(), http_metrics))
        .layer(middleware::from_fn(security_headers))
        .layer(
            TraceLayer::new_for_http()
                .make_span_with(|req: &Request| {
                    let route = req
                        .extensions()
                        .get::<MatchedPath>()
                        .map(|m| m.as_str().to_string())
                        .unwrap_or_else(|| req.uri().path().to_string());
                    tracing::info_span!("http", method = %req.method(), route = %route)
                })
                .on_failure(log_failure),
        );
    if !cfg.cors_origins.is_empty() {
        let origin = if cfg.cors_origins.iter().any(|o| o == "*") {
            AllowOrigin::any()
        } else {
            AllowOrigin::list(cfg.cors_origins.iter().filter_map(|o| HeaderValue::from_str(o).ok()))
        };
        router = router.layer(
            CorsLayer::new()
                .allow_origin(origin)
                .allow_methods([http::Method::GET, http::Method::POST, http::Method::DELETE])
                .allow_headers([
                    http::header::AUTHORIZATION,
                    http::header::CONTENT_TYPE,
                    http::HeaderName::from_static("idempotency-key"),
                ])
                .expose_headers([http::header::LOCATION, http::header::RETRY_AFTER])
                .max_age(Duration::from_secs(600)),
        );
    }
    router.with_state(state)
}

/// Most headers a request may carry, and their total size, before it gets 431 (JSON); hyper
/// itself refuses far beyond this, with a plain answer, so the JSON one is what clients see.
const MAX_HEADERS: usize = 100;
const MAX_HEADER_BYTES: usize = 16 * 1024;

/// A page without its own policy (the embedded visitor page) still may not be framed or
/// load from elsewhere; everything else (JSON, PNG, SVG) may load nothing at all, so an SVG
/// or an artifact opened directly cannot run script.
const HTML_CSP: &str = "default-src 'self'; img-src 'self' data: blob:; media-src 'self' blob:; \
    style-src 'self' 'unsafe-inline'; script-src 'self' 'unsafe-inline'; object-src 'none'; \
    base-uri 'none'; form-action 'self'; frame-ancestors 'none'";
const OTHER_CSP: &str = "default-src 'none'; base-uri 'none'; frame-ancestors 'none'";

async fn security_headers(req: Request, next: Next) -> Response {
    let headers = req.headers();
    let bytes: usize = headers.iter().map(|(k, v)| k.as_str().len() + v.len() + 4).sum();
    let mut resp = if headers.len() > MAX_HEADERS || bytes > MAX_HEADER_BYTES {
        ApiError::new(
            ErrorCode::HeadersTooLarge,
            format!(
                "The request headers are too large (at most {MAX_HEADERS} headers, \
                 {MAX_HEADER_BYTES} bytes)."
            ),
        )
        .into_response()
    } else {
        next.run(req).await
    };
    let h = resp.headers_mut();
    h.insert("x-content-type-options", HeaderValue::from_static("nosniff"));
    if !h.contains_key(http::header::CONTENT_SECURITY_POLICY) {
        let html = h
            .get(http::header::CONTENT_TYPE)
            .and_then(|v| v.to_str().ok())
            .is_some_and(|ct| ct.starts_with("text/html"));
        let csp = if html { HTML_CSP } else { OTHER_CSP };
        h.insert(http::header::CONTENT_SECURITY_POLICY, HeaderValue::from_static(csp));
    }
    h.entry(http::header::REFERRER_POLICY).or_insert(HeaderValue::from_static("no-referrer"));
    resp
}

async fn http_metrics(State(metrics): State<Arc<Metrics>>, req: Request, next: Next) -> Response {
    let route = req
        .extensions()
        .get::<MatchedPath>()
        .map(|m| m.as_str().to_string())
        .unwrap_or_else(|| "unmatched".to_string());
    // Labels come from fixed sets only: any other method is "other", any unmatched path is
    // "unmatched", so a client cannot grow the registry.
    let method = match req.method().as_str() {
        m @ ("GET" | "POST" | "DELETE" | "PUT" | "PATCH" | "HEAD" | "OPTIONS") => m.to_string(),
        _ => "other".to_string(),
    };
    let start = Instant::now();
    let resp = next.run(req).await;
    let m = &metrics;
    m.http_requests
        .get_or_create(&HttpLabel { method, route: route.clone(), status: resp.status().as_u16() })
        .inc();
    m.http_seconds.get_or_create(&RouteLabel { route }).observe(start.elapsed().as_secs_f64());
    resp
}

async fn healthz(State(state): State<ApiState>) -> Response {
    let db_ok = state.store.ping().await;
    let robots = state.fleet.views();
    let healthy = robots.iter().filter(|r| r.healthy).count();
    // Answering is not drawing: a faulted arm or one waiting for fresh paper answers health
    // checks, but takes no job until the operator sees to it.
    let idle = robots.iter().filter(|r| r.state == "idle").count();
    let drawing = robots.iter().filter(|r| r.state == "drawing").count();
    let body = json!({
        "status": if db_ok { "ok" } else { "degraded" },
        "database": if db_ok { "ok" } else { "unavailable" },
        "robots": { "total": robots.len(), "healthy": healthy, "idle": idle, "drawing": drawing },
        "accepting_jobs": !state.shutdown.is_cancelled(),
    });
    let status = if db_ok { StatusCode::OK } else { StatusCode::SERVICE_UNAVAILABLE };
    (status, Json(body)).into_response()
}

async fn metrics(State(state): State<ApiState>) -> Result<Response, ApiError> {
    let m = &state.metrics;
    for (st, n) in state.store.count_by_state().await? {
        m.jobs.get_or_create(&StateLabel { state: st.as_str().into() }).set(n);
    }
    if let Some(g) = &state.gemini {
        m.sync_gemini(&g.snapshot());
    }
    for (st, n) in state.fleet.state_counts() {
        m.robots.get_or_create(&StateLabel { state: st }).set(n);
    }
    Ok((
        [(
            http::header::CONTENT_TYPE,
            "application/openmetrics-text; version=1.0.0; charset=utf-8",
        )],
        m.encode(),
    )
        .into_response())
}

async fn openapi() -> Json<serde_json::Value> {
    Json(crate::openapi::document())
}
