//! `/v1/robots`: the fleet (admin key when one is configured).

use axum::body::Bytes;
use axum::extract::{Path, State};
use axum::http::{StatusCode, header};
use axum::response::{IntoResponse, Response};
use serde::Deserialize;
use serde_json::json;

use super::ApiError;
use crate::app::AppState;
use crate::config::normalize_address;

pub async fn list(State(state): State<AppState>) -> Json {
    axum::Json(json!({ "robots": state.fleet.views() }))
}

type Json = axum::Json<serde_json::Value>;

pub async fn get(State(state): State<AppState>, Path(id): Path<String>) -> Result<Json, ApiError> {
    let v = state.fleet.view(&id).ok_or_else(|| ApiError::not_found("No such robot."))?;
    Ok(axum::Json(serde_json::to_value(v).map_err(ApiError::internal)?))
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct AddRobot {
    address: String,
    token: Option<String>,
    id: Option<String>,
}

pub async fn add(State(state): State<AppState>, body: Bytes) -> Result<Response, ApiError> {
    let req: AddRobot = serde_json::from_slice(&body).map_err(|e| {
        ApiError::bad_request(
            "bad_request",
            format!("Expected JSON {{\"address\": \"host:port\", \"token\"?: \"…\"}}: {e}"),
        )
    })?;
    let address =
        normalize_address(&req.address).map_err(|m| ApiError::bad_request("bad_address", m))?;
    if let Some(id) = &req.id
        && (id.is_empty()
            || id.len() > 64
            || !id.chars().all(|c| c.is_ascii_alphanumeric() || c == '-' || c == '_'))
    {
        return Err(ApiError::bad_request(
            "bad_robot_id",
            "id must be 1–64 letters, digits, '-' or '_'.",
        ));
    }
    let existed = state.fleet.id_for_address(&address);
    let id = crate::workers::register_robot(
        &state,
        req.id.as_deref(),
        &address,
        req.token.as_deref().filter(|t| !t.is_empty()),
        "api",
    )
    .await
    .map_err(|e| ApiError::bad_request("bad_address", e.to_string()))?;
    let view = state.fleet.view(&id).ok_or_else(|| ApiError::internal("robot vanished"))?;
    let status = if existed.is_some() { StatusCode::OK } else { StatusCode::CREATED };
    let mut resp = (status, axum::Json(view)).into_response();
    if let Ok(v) = header::HeaderValue::from_str(&format!("/v1/robots/{id}")) {
        resp.headers_mut().insert(header::LOCATION, v);
    }
    Ok(resp)
}

pub async fn remove(
    State(state): State<AppState>,
    Path(id): Path<String>,
) -> Result<Response, ApiError> {
    if !state.fleet.contains(&id) {
        return Err(ApiError::not_found("No such robot."));
    }
    if let Some(job) = state.fleet.local_job(&id) {
        return Err(ApiError::new(
            StatusCode::CONFLICT,
            "robot_busy",
            format!("Robot {id} is drawing job {job}; cancel the job or wait for it to finish."),
        ));
    }
    state.fleet.remove(&id);
    state.store.delete_robot(&id).await?;
    tracing::info!(robot = %id, "robot removed");
    Ok(StatusCode::NO_CONTENT.into_response())
}
