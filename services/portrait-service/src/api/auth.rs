//! Bearer API keys for clients, an admin key for the fleet, and per-client rate limits.

use std::net::SocketAddr;

use axum::extract::{ConnectInfo, Request, State};
use axum::middleware::Next;
use axum::response::Response;
use http::header::AUTHORIZATION;

use super::ApiError;
use super::ApiState;

/// Who is calling: the identity idempotency keys and rate limits are scoped to.
#[derive(Debug, Clone)]
pub struct Client {
    /// `key<N>` (the N-th configured API key), `admin`, or `public` when keys are off.
    pub id: String,
    /// Rate-limit key: the client id, or the peer IP when nobody presents a key.
    pub bucket: String,
}

fn bearer(req: &Request) -> Option<&str> {
    let v = req.headers().get(AUTHORIZATION)?.to_str().ok()?;
    let (scheme, token) = v.split_once(' ')?;
    scheme.eq_ignore_ascii_case("bearer").then_some(token.trim())
}

/// Constant-time comparison, so a key cannot be guessed byte by byte from timings.
fn same(a: &str, b: &str) -> bool {
    let (a, b) = (a.as_bytes(), b.as_bytes());
    if a.len() != b.len() {
        return false;
    }
    a.iter().zip(b).fold(0u8, |acc, (x, y)| acc | (x ^ y)) == 0
}

fn peer(req: &Request) -> String {
    req.extensions()
        .get::<ConnectInfo<SocketAddr>>()
        .map(|c| format!("ip:{}", c.0.ip()))
        .unwrap_or_else(|| "ip:local".to_string())
}

fn identify(state: &ApiState, req: &Request) -> Result<Option<Client>, ApiError> {
    let cfg = &state.config;
    let Some(token) = bearer(req) else {
        return Ok(None);
    };
    if let Some(admin) = &cfg.admin_key
        && same(token, admin)
    {
        return Ok(Some(Client { id: "admin".into(), bucket: "admin".into() }));
    }
    if let Some(i) = cfg.api_keys.iter().position(|k| same(token, k)) {
        let id = format!("key{i}");
        return Ok(Some(Client { bucket: id.clone(), id }));
    }
    if cfg.api_keys.is_empty() && cfg.admin_key.is_none() {
        // Auth is off: a stray header is not an error.
        return Ok(None);
    }
    Err(ApiError::unauthorized("The API key is not valid."))
}

/// Client endpoints: a valid key when keys are configured; rate limits always.
pub async fn client_auth(
    State(state): State<ApiState>,
    mut req: Request,
    next: Next,
) -> Result<Response, ApiError> {
    let client = match identify(&state, &req)? {
        Some(c) => c,
        None if state.config.api_keys.is_empty() => {
            Client { id: "public".into(), bucket: peer(&req) }
        }
        None => {
            return Err(ApiError::unauthorized(
                "An API key is required (Authorization: Bearer …).",
            ));
        }
    };
    let upload = req.method() == http::Method::POST && req.uri().path() == "/v1/jobs";
    let limiter = if upload { &state.limits.upload } else { &state.limits.read };
    if let Err(wait) = limiter.check(&client.bucket) {
        return Err(ApiError::rate_limited(wait));
    }
    req.extensions_mut().insert(client);
    Ok(next.run(req).await)
}

/// Fleet endpoints: the admin key when one is configured, else the client rules.
pub async fn admin_auth(
    State(state): State<ApiState>,
    mut req: Request,
    next: Next,
) -> Result<Response, ApiError> {
    let Some(_) = &state.config.admin_key else {
        return client_auth(State(state), req, next).await;
    };
    match identify(&state, &req)? {
        Some(c) if c.id == "admin" => {
            req.extensions_mut().insert(c);
            Ok(next.run(req).await)
        }
        Some(_) => Err(ApiError::forbidden("The fleet endpoints need the admin key.")),
        None => Err(ApiError::unauthorized("The admin key is required (Authorization: Bearer …).")),
    }
}
