//! Bearer API keys for clients, an admin key for the fleet, and per-client rate limits.

use std::net::SocketAddr;

use axum::extract::{ConnectInfo, Request, State};
use axum::middleware::Next;
use axum::response::Response;
use http::header::AUTHORIZATION;

use super::ApiError;
use super::ApiState;

/// Who is calling: the identity jobs, idempotency keys and rate limits are scoped to.
#[derive(Debug, Clone)]
pub struct Client {
    /// `key:<first 16 hex digits of the key's SHA-256>` (stable when keys are reordered or
    /// added), `admin`, or `public` when keys are off.
    pub id: String,
    /// Rate-limit key: the client id, or the peer IP when nobody presents a key.
    pub bucket: String,
}

impl Client {
    pub fn is_admin(&self) -> bool {
        self.id == "admin"
    }

    /// Whether this client may see and change a job owned by `owner`.
    pub fn owns(&self, owner: &str) -> bool {
        self.is_admin() || self.id == owner
    }
}

fn key_identity(key: &str) -> String {
    use sha2::Digest;
    let d = sha2::Sha256::digest(key.as_bytes());
    let hex: String = d.iter().take(8).map(|b| format!("{b:02x}")).collect();
    format!("key:{hex}")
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

/// Whether the caller connects from this machine (in-process requests carry no peer).
fn from_loopback(req: &Request) -> bool {
    req.extensions().get::<ConnectInfo<SocketAddr>>().is_none_or(|c| c.0.ip().is_loopback())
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
    if let Some(k) = cfg.api_keys.iter().find(|k| same(token, k)) {
        let id = key_identity(k);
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

/// Fleet endpoints: the admin key when one is configured; without one only callers on this
/// machine (or anyone, with `insecure_open_fleet`). Client API keys never open them.
pub async fn admin_auth(
    State(state): State<ApiState>,
    mut req: Request,
    next: Next,
) -> Result<Response, ApiError> {
    if state.config.admin_key.is_none() {
        if state.config.insecure_open_fleet || from_loopback(&req) {
            return Ok(next.run(req).await);
        }
        return Err(ApiError::forbidden(
            "The fleet endpoints need the admin key, and none is configured.",
        ));
    }
    match identify(&state, &req)? {
        Some(c) if c.is_admin() => {
            req.extensions_mut().insert(c);
            Ok(next.run(req).await)
        }
        Some(_) => Err(ApiError::forbidden("The fleet endpoints need the admin key.")),
        None => Err(ApiError::unauthorized("The admin key is required (Authorization: Bearer …).")),
    }
}
