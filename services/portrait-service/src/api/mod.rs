//! The REST API (axum): routes, JSON errors, auth and rate-limit layers, HTTP metrics.

pub mod auth;
mod jobs;
mod operator;
pub mod ratelimit;
mod robots;
mod view;
mod web;

pub use view::{JobCache, job_view};

use std::time::{Duration, Instant};

use axum::extract::{DefaultBodyLimit, MatchedPath, Request, State};
use axum::http::{HeaderValue, StatusCode};
use axum::middleware::{self, Next};
use axum::response::{IntoResponse, Response};
use axum::routing::{delete, get, post};
use axum::{Json, Router};
use serde_json::json;
use tower_http::cors::{AllowOrigin, CorsLayer};
use tower_http::trace::TraceLayer;

use crate::app::AppState;
use crate::metrics::{HttpLabel, RouteLabel};

/// An API error: status plus `{ "error": { "code", "message" } }` (**contract**).
#[derive(Debug, Clone)]
pub struct ApiError {
    pub status: StatusCode,
    pub code: String,
    pub message: String,
    pub retry_after: Option<u64>,
}

impl ApiError {
    pub fn new(status: StatusCode, code: &str, message: impl Into<String>) -> Self {
        ApiError { status, code: code.to_string(), message: message.into(), retry_after: None }
    }
    pub fn bad_request(code: &str, message: impl Into<String>) -> Self {
        Self::new(StatusCode::BAD_REQUEST, code, message)
    }
    pub fn not_found(message: impl Into<String>) -> Self {
        Self::new(StatusCode::NOT_FOUND, "not_found", message)
    }
    pub fn unauthorized(message: impl Into<String>) -> Self {
        Self::new(StatusCode::UNAUTHORIZED, "unauthorized", message)
    }
    pub fn forbidden(message: impl Into<String>) -> Self {
        Self::new(StatusCode::FORBIDDEN, "forbidden", message)
    }
    pub fn rate_limited(wait_s: u64) -> Self {
        let mut e = Self::new(
            StatusCode::TOO_MANY_REQUESTS,
            "rate_limited",
            format!("Too many requests; please try again in {wait_s} s."),
        );
        e.retry_after = Some(wait_s);
        e
    }
    pub fn internal(err: impl std::fmt::Display) -> Self {
        tracing::error!(error = %err, "internal error");
        Self::new(
            StatusCode::INTERNAL_SERVER_ERROR,
            "internal",
            "Something went wrong on our side; please try again.",
        )
    }
}

impl From<crate::store::StoreError> for ApiError {
    fn from(e: crate::store::StoreError) -> Self {
        ApiError::internal(e)
    }
}

impl IntoResponse for ApiError {
    fn into_response(self) -> Response {
        let body = Json(json!({ "error": { "code": self.code, "message": self.message } }));
        let mut resp = (self.status, body).into_response();
        if let Some(s) = self.retry_after
            && let Ok(v) = HeaderValue::from_str(&s.to_string())
        {
            resp.headers_mut().insert(http::header::RETRY_AFTER, v);
        }
        // A refused oversize body is left unread, so the connection cannot carry another
        // request; saying so stops clients from reusing it and failing their next upload.
        if self.status == StatusCode::PAYLOAD_TOO_LARGE {
            resp.headers_mut().insert(http::header::CONNECTION, HeaderValue::from_static("close"));
        }
        resp
    }
}

/// RFC 3339 UTC timestamp of store milliseconds.
pub fn rfc3339(ms: i64) -> String {
    let t = time::OffsetDateTime::from_unix_timestamp_nanos(ms as i128 * 1_000_000)
        .unwrap_or(time::OffsetDateTime::UNIX_EPOCH);
    t.format(&time::format_description::well_known::Rfc3339).unwrap_or_default()
}

/// The whole HTTP app over `state` (no listener: tests drive it with `oneshot`).
pub fn app(state: AppState) -> Router {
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
        .route("/v1/queue", get(operator::queue))
        .route("/v1/stats", get(operator::stats))
        .route("/v1/jobs/{id}/retry", post(operator::retry))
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
        // The upload reader enforces the configured limit itself (and answers 413 JSON);
        // this only lifts axum's 2 MB default for the multipart extractor.
        .layer(DefaultBodyLimit::max(cfg.max_upload_bytes + 64 * 1024))
        .layer(middleware::from_fn_with_state(state.clone(), http_metrics))
        .layer(TraceLayer::new_for_http().make_span_with(|req: &Request| {
            let route = req
                .extensions()
                .get::<MatchedPath>()
                .map(|m| m.as_str().to_string())
                .unwrap_or_else(|| req.uri().path().to_string());
            tracing::info_span!("http", method = %req.method(), route = %route)
        }));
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

async fn http_metrics(State(state): State<AppState>, req: Request, next: Next) -> Response {
    let route = req
        .extensions()
        .get::<MatchedPath>()
        .map(|m| m.as_str().to_string())
        .unwrap_or_else(|| "unmatched".to_string());
    let method = req.method().to_string();
    let start = Instant::now();
    let resp = next.run(req).await;
    let m = &state.metrics;
    m.http_requests
        .get_or_create(&HttpLabel { method, route: route.clone(), status: resp.status().as_u16() })
        .inc();
    m.http_seconds.get_or_create(&RouteLabel { route }).observe(start.elapsed().as_secs_f64());
    resp
}

async fn healthz(State(state): State<AppState>) -> Response {
    let db_ok =
        sqlx::query_scalar::<_, i64>("SELECT 1").fetch_one(state.store.reader()).await.is_ok();
    let robots = state.fleet.views();
    let healthy = robots.iter().filter(|r| r.healthy).count();
    let body = json!({
        "status": if db_ok { "ok" } else { "degraded" },
        "database": if db_ok { "ok" } else { "unavailable" },
        "robots": { "total": robots.len(), "healthy": healthy },
        "accepting_jobs": !state.shutdown.is_cancelled(),
    });
    let status = if db_ok { StatusCode::OK } else { StatusCode::SERVICE_UNAVAILABLE };
    (status, Json(body)).into_response()
}

async fn metrics(State(state): State<AppState>) -> Result<Response, ApiError> {
    let m = &state.metrics;
    for (st, n) in state.store.count_by_state().await? {
        m.jobs.get_or_create(&crate::metrics::StateLabel { state: st.as_str().into() }).set(n);
    }
    if let Some(g) = &state.stages.gemini {
        m.sync_gemini(&g.snapshot());
    }
    for (st, n) in state.fleet.state_counts() {
        m.robots.get_or_create(&crate::metrics::StateLabel { state: st }).set(n);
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
