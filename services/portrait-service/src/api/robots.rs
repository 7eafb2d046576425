//! `/v1/robots`: the fleet (admin key when one is configured).

use std::sync::Arc;

use axum::body::Body;
use axum::extract::State;
use axum::http::{HeaderMap, StatusCode, header};
use axum::response::{IntoResponse, Response};
use serde::Deserialize;
use serde_json::json;

use super::{ApiError, ApiPath};
use crate::config::{Config, normalize_address};
use crate::fleet::Fleet;
use crate::model::ErrorCode;
use crate::model::clean_text;
use crate::robots::{RegisterError, Robots};
use crate::store::Store;

pub async fn list(State(fleet): State<Fleet>) -> Json {
    axum::Json(json!({ "robots": fleet.views() }))
}

type Json = axum::Json<serde_json::Value>;

pub async fn get(
    State(fleet): State<Fleet>,
    ApiPath(id): ApiPath<String>,
) -> Result<Json, ApiError> {
    let v = fleet.view(&id).ok_or_else(|| ApiError::not_found("No such robot."))?;
    Ok(axum::Json(serde_json::to_value(v).map_err(ApiError::internal)?))
}

/// Longest agent token accepted.
const MAX_TOKEN_BYTES: usize = 1024;

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct AddRobot {
    address: String,
    token: Option<String>,
    id: Option<String>,
}

pub async fn add(
    State(robots): State<Robots>,
    State(config): State<Arc<Config>>,
    headers: HeaderMap,
    body: Body,
) -> Result<Response, ApiError> {
    let body =
        super::read_json_body(&headers, body, super::MAX_JSON_BODY, config.body_timeout).await?;
    let req: AddRobot = serde_json::from_slice(&body).map_err(|e| {
        ApiError::new(
            ErrorCode::BadRequest,
            format!("Expected JSON {{\"address\": \"host:port\", \"token\"?: \"…\"}}: {e}"),
        )
    })?;
    let address = normalize_address(&req.address)
        .map_err(|m| ApiError::new(ErrorCode::BadAddress, sentence(&m)))?;
    // The token becomes an HTTP/2 header value of every call to the agent.
    if let Some(t) = &req.token
        && (t.len() > MAX_TOKEN_BYTES || !t.bytes().all(|b| b.is_ascii_graphic()))
    {
        return Err(ApiError::new(
            ErrorCode::BadRequest,
            format!("token must be at most {MAX_TOKEN_BYTES} visible ASCII characters."),
        ));
    }
    if let Some(id) = &req.id
        && !crate::model::valid_robot_id(id)
    {
        return Err(ApiError::new(
            ErrorCode::BadRobotId,
            "id must be 1–64 letters, digits, '-' or '_'.",
        ));
    }
    let existed = robots.fleet.id_for_address(&address);
    let id = robots
        .register(
            req.id.as_deref(),
            &address,
            req.token.as_deref().filter(|t| !t.is_empty()),
            "api",
        )
        .await
        .map_err(|e| match e {
            RegisterError::IdTaken(id) => {
                ApiError::new(ErrorCode::RobotExists, format!("A robot with id {id} exists."))
            }
            RegisterError::NotAllowed(why) => {
                // Which hosts exist, and which ports answer, is not the caller's to learn.
                tracing::warn!(address = %clean_text(&address, 200), why = %why, "robot refused");
                ApiError::new(
                    ErrorCode::BadAddress,
                    "This robot address is not allowed; the operator decides which networks \
                     robots may be on (--robot-network).",
                )
            }
            other => ApiError::internal(other),
        })?;
    let view = robots.fleet.view(&id).ok_or_else(|| ApiError::internal("robot vanished"))?;
    let status = if existed.is_some() { StatusCode::OK } else { StatusCode::CREATED };
    let mut resp = (status, axum::Json(view)).into_response();
    if let Ok(v) = header::HeaderValue::from_str(&format!("/v1/robots/{id}")) {
        resp.headers_mut().insert(header::LOCATION, v);
    }
    Ok(resp)
}

pub async fn remove(
    State(fleet): State<Fleet>,
    State(store): State<Store>,
    ApiPath(id): ApiPath<String>,
) -> Result<Response, ApiError> {
    if !fleet.contains(&id) {
        return Err(ApiError::not_found("No such robot."));
    }
    if let Some(job) = fleet.local_job(&id) {
        return Err(ApiError::new(
            ErrorCode::RobotBusy,
            format!("Robot {id} is drawing job {job}; cancel the job or wait for it to finish."),
        ));
    }
    fleet.remove(&id);
    store.delete_robot(&id).await?;
    tracing::info!(robot = %id, "robot removed");
    Ok(StatusCode::NO_CONTENT.into_response())
}

/// A command-line style message (`robot address "x" has no port`) as the API's sentences are
/// written: capital first letter, full stop.
fn sentence(m: &str) -> String {
    let mut chars = m.trim().chars();
    let mut out: String = chars.next().map(|c| c.to_uppercase().collect()).unwrap_or_default();
    out.extend(chars);
    if !out.ends_with(['.', '!', '?']) {
        out.push('.');
    }
    out
}
