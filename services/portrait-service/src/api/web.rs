//! The web client's files, embedded in the binary, and the public settings the pages show.
//!
//! The pages load no inline script or style, so every HTML answer carries a strict
//! Content-Security-Policy: a page that needed anything from elsewhere would break in tests.

use axum::extract::State;
use axum::http::header;
use axum::response::{IntoResponse, Response};
use serde_json::json;

use super::ApiState;

/// What the pages may load: only this origin, plus the `data:`/`blob:` images and camera
/// stream the visitor's own photo and downloads become.
pub const PAGE_CSP: &str = "default-src 'self'; img-src 'self' data: blob:; media-src 'self' blob:; \
     style-src 'self'; script-src 'self'; object-src 'none'; base-uri 'none'; frame-ancestors 'none'; \
     form-action 'self'";

fn page(html: &'static str) -> Response {
    (
        [
            (header::CONTENT_TYPE, "text/html; charset=utf-8"),
            (header::CONTENT_SECURITY_POLICY, PAGE_CSP),
            (header::X_CONTENT_TYPE_OPTIONS, "nosniff"),
            (header::CACHE_CONTROL, "no-cache"),
            (header::REFERRER_POLICY, "same-origin"),
        ],
        html,
    )
        .into_response()
}

fn asset(content_type: &'static str, body: &'static str) -> Response {
    (
        [
            (header::CONTENT_TYPE, content_type),
            (header::X_CONTENT_TYPE_OPTIONS, "nosniff"),
            // Revalidated on each load, so a new release never runs with a stale script.
            (header::CACHE_CONTROL, "no-cache"),
        ],
        body,
    )
        .into_response()
}

/// `/` and `/jobs/{id}`: the visitor page (it reads the job id from its own URL).
pub async fn index() -> Response {
    page(include_str!("../web/index.html"))
}

/// `/operator`: the fleet and queue page (it asks for the admin key itself).
pub async fn operator() -> Response {
    page(include_str!("../web/operator.html"))
}

pub async fn app_js() -> Response {
    asset("text/javascript; charset=utf-8", include_str!("../web/app.js"))
}

pub async fn operator_js() -> Response {
    asset("text/javascript; charset=utf-8", include_str!("../web/operator.js"))
}

pub async fn app_css() -> Response {
    asset("text/css; charset=utf-8", include_str!("../web/app.css"))
}

pub async fn favicon() -> Response {
    asset("image/svg+xml", include_str!("../web/favicon.svg"))
}

/// `GET /v1/config`: what the consent text needs (public: it is shown before any key).
pub async fn config(State(state): State<ApiState>) -> axum::Json<serde_json::Value> {
    let cfg = &state.config;
    axum::Json(json!({
        "sketch_backend": if state.gemini.is_some() { "gemini" } else { "local" },
        "photo_retention_s": cfg.photo_retention.as_secs(),
        // null: sketches, plans and drawings are kept until the operators clear them.
        "artifact_retention_s": cfg.artifact_retention.map(|d| d.as_secs()),
        "max_upload_bytes": cfg.max_upload_bytes,
        "max_draw_attempts": cfg.max_draw_attempts,
        "api_key_required": !cfg.api_keys.is_empty(),
        // Whether the operator page asks for a key (it cannot tell otherwise without a refusal).
        "admin_key_required": cfg.admin_key.is_some(),
    }))
}
