//! `/v1/jobs`: upload (multipart or raw), read, list, cancel, artifacts, events.

use std::time::Instant;

use axum::Extension;
use axum::body::Body;
use axum::extract::{FromRequest, Multipart, Path, Query, Request, State};
use axum::http::{HeaderMap, StatusCode, header};
use axum::response::{IntoResponse, Response};
use bytes::Bytes;
use serde::Deserialize;
use serde_json::json;
use tracing::Instrument;

use super::auth::Client;
use super::{ApiError, job_view};
use crate::app::AppState;
use crate::store::{CancelOutcome, Inserted, JobRow, JobState, NewJob, kind};

fn too_large(limit: usize) -> ApiError {
    ApiError::new(
        StatusCode::PAYLOAD_TOO_LARGE,
        "image_too_large",
        format!("The photo is too large; the limit is {} MB.", limit / (1024 * 1024)),
    )
}

fn is_length_limit(e: &(dyn std::error::Error + 'static)) -> bool {
    let mut cur: Option<&(dyn std::error::Error + 'static)> = Some(e);
    while let Some(err) = cur {
        if err.is::<http_body_util::LengthLimitError>() {
            return true;
        }
        cur = err.source();
    }
    false
}

/// Reads the photo from a multipart field `image` or from the raw body, within `limit`.
async fn read_photo(req: Request, limit: usize) -> Result<Bytes, ApiError> {
    let declared = req
        .headers()
        .get(header::CONTENT_LENGTH)
        .and_then(|v| v.to_str().ok())
        .and_then(|v| v.parse::<usize>().ok());
    let is_multipart = req
        .headers()
        .get(header::CONTENT_TYPE)
        .and_then(|v| v.to_str().ok())
        .is_some_and(|ct| ct.to_ascii_lowercase().starts_with("multipart/form-data"));
    if is_multipart {
        // The multipart envelope adds a little; the image itself is checked below.
        if declared.is_some_and(|n| n > limit + 64 * 1024) {
            return Err(too_large(limit));
        }
        let mut mp = Multipart::from_request(req, &())
            .await
            .map_err(|e| ApiError::bad_request("bad_multipart", e.body_text()))?;
        loop {
            let field = match mp.next_field().await {
                Ok(Some(f)) => f,
                Ok(None) => {
                    return Err(ApiError::bad_request(
                        "missing_image",
                        "Send the photo in a multipart field named \"image\".",
                    ));
                }
                Err(e) if e.status() == StatusCode::PAYLOAD_TOO_LARGE => {
                    return Err(too_large(limit));
                }
                Err(e) => return Err(ApiError::bad_request("bad_multipart", e.body_text())),
            };
            if field.name() != Some("image") {
                continue;
            }
            let data = match field.bytes().await {
                Ok(d) => d,
                Err(e) if e.status() == StatusCode::PAYLOAD_TOO_LARGE => {
                    return Err(too_large(limit));
                }
                Err(e) => return Err(ApiError::bad_request("bad_multipart", e.body_text())),
            };
            if data.len() > limit {
                return Err(too_large(limit));
            }
            return Ok(data);
        }
    }
    if declared.is_some_and(|n| n > limit) {
        return Err(too_large(limit));
    }
    match axum::body::to_bytes(req.into_body(), limit).await {
        Ok(b) => Ok(b),
        Err(e) if is_length_limit(&e) => Err(too_large(limit)),
        Err(e) => Err(ApiError::bad_request(
            "upload_interrupted",
            format!("The upload did not arrive completely ({e}); please try again."),
        )),
    }
}

fn idempotency_key(headers: &HeaderMap) -> Result<Option<String>, ApiError> {
    let Some(v) = headers.get("idempotency-key") else { return Ok(None) };
    let s = v.to_str().map_err(|_| {
        ApiError::bad_request("bad_idempotency_key", "Idempotency-Key must be visible ASCII.")
    })?;
    let s = s.trim();
    if s.is_empty() || s.len() > 200 {
        return Err(ApiError::bad_request(
            "bad_idempotency_key",
            "Idempotency-Key must be 1 to 200 characters.",
        ));
    }
    Ok(Some(s.to_string()))
}

fn job_response(
    state: &AppState,
    status: StatusCode,
    job: &JobRow,
    position: Option<i64>,
) -> Response {
    let _ = state;
    let location = format!("/v1/jobs/{}", job.id);
    let mut resp = (status, axum::Json(job_view(job, position))).into_response();
    if let Ok(v) = header::HeaderValue::from_str(&location) {
        resp.headers_mut().insert(header::LOCATION, v);
    }
    resp
}

async fn position(state: &AppState, job: &JobRow) -> Result<Option<i64>, ApiError> {
    Ok(match job.state() {
        JobState::Queued | JobState::Sketching | JobState::Planning | JobState::Ready => {
            Some(state.store.queue_position(job.seq).await?)
        }
        _ => None,
    })
}

pub async fn create(
    State(state): State<AppState>,
    Extension(client): Extension<Client>,
    headers: HeaderMap,
    req: Request,
) -> Result<Response, ApiError> {
    if state.shutdown.is_cancelled() {
        return Err(ApiError::new(
            StatusCode::SERVICE_UNAVAILABLE,
            "shutting_down",
            "The service is restarting; please try again in a moment.",
        ));
    }
    let key = idempotency_key(&headers)?;
    if let Some(k) = &key
        && let Some(job) = state.store.find_idempotent(&client.id, k).await?
    {
        let pos = position(&state, &job).await?;
        return Ok(job_response(&state, StatusCode::OK, &job, pos));
    }
    if state.store.backlog().await? >= state.config.max_backlog {
        return Err(ApiError::new(
            StatusCode::SERVICE_UNAVAILABLE,
            "no_capacity",
            "Too many portraits are waiting right now; please try again in a few minutes.",
        ));
    }
    let photo = read_photo(req, state.config.max_upload_bytes).await?;
    if photo.is_empty() {
        return Err(ApiError::bad_request("empty_upload", "The upload was empty; send a photo."));
    }
    let id = uuid::Uuid::now_v7().to_string();
    let span = tracing::info_span!("job", job_id = %id, stage = "face");
    let stages = state.stages.clone();
    let content_type = stages.face.sniff(&photo).map_err(|r| {
        let status = StatusCode::from_u16(r.status).unwrap_or(StatusCode::UNSUPPORTED_MEDIA_TYPE);
        ApiError::new(status, &r.code, r.message)
    })?;
    let photo_for_detect = photo.clone();
    let permit = state.face_permits.acquire().await.map_err(ApiError::internal)?;
    let detected = tokio::task::spawn_blocking({
        let span = span.clone();
        move || {
            let _g = span.enter();
            let t = Instant::now();
            let found = stages.face.detect(&photo_for_detect)?;
            let ms = t.elapsed().as_secs_f64() * 1000.0;
            let mut png = Vec::new();
            found
                .crop
                .write_to(&mut std::io::Cursor::new(&mut png), image::ImageFormat::Png)
                .map_err(|e| {
                    crate::workers::stages::Rejection::new(500, "internal", e.to_string())
                })?;
            Ok::<_, crate::workers::stages::Rejection>((png, ms))
        }
    })
    .await
    .map_err(ApiError::internal)?;
    drop(permit);
    let (face_png, face_ms) = match detected {
        Ok(v) => v,
        Err(r) => {
            let _g = span.enter();
            tracing::info!(code = %r.code, "upload refused");
            let status = StatusCode::from_u16(r.status).unwrap_or(StatusCode::UNPROCESSABLE_ENTITY);
            if status.is_server_error() {
                return Err(ApiError::internal(r));
            }
            return Err(ApiError::new(status, &r.code, r.message));
        }
    };
    state.metrics.observe_stage("face", face_ms);
    let inserted = state
        .store
        .insert_job(NewJob {
            id,
            client: client.id.clone(),
            idempotency_key: key,
            face_ms,
            photo: photo.to_vec(),
            photo_content_type: content_type,
            face_png,
        })
        .instrument(span.clone())
        .await?;
    match inserted {
        Inserted::Created(job) => {
            span.in_scope(|| tracing::info!(face_ms, "job queued"));
            state.wake.sketch.notify_one();
            let pos = position(&state, &job).await?;
            Ok(job_response(&state, StatusCode::ACCEPTED, &job, pos))
        }
        Inserted::Existing(job) => {
            let pos = position(&state, &job).await?;
            Ok(job_response(&state, StatusCode::OK, &job, pos))
        }
    }
}

pub async fn get(
    State(state): State<AppState>,
    Path(id): Path<String>,
) -> Result<Response, ApiError> {
    let generation = state.store.generation();
    if let Some(json) = state.job_cache.get(&id, generation) {
        return Ok(([(header::CONTENT_TYPE, "application/json")], json).into_response());
    }
    let job = state.store.get_job(&id).await?.ok_or_else(|| ApiError::not_found("No such job."))?;
    let pos = position(&state, &job).await?;
    let body = serde_json::to_vec(&job_view(&job, pos)).map_err(ApiError::internal)?;
    let body = Bytes::from(body);
    // An ETA counts down with the clock, not with writes: never cache a drawing job.
    if job.state() != JobState::Drawing {
        state.job_cache.put(&id, generation, job.state().is_final(), body.clone());
    }
    Ok(([(header::CONTENT_TYPE, "application/json")], body).into_response())
}

#[derive(Debug, Deserialize)]
pub struct ListQuery {
    state: Option<String>,
    limit: Option<i64>,
    cursor: Option<String>,
}

pub async fn list(
    State(state): State<AppState>,
    Query(q): Query<ListQuery>,
) -> Result<Response, ApiError> {
    let filter = match q.state.as_deref() {
        None | Some("") => None,
        Some(s) => Some(JobState::parse(s).ok_or_else(|| {
            ApiError::bad_request(
                "bad_state",
                format!(
                    "Unknown state {s:?}; use one of queued, sketching, planning, ready, drawing, done, failed, canceled."
                ),
            )
        })?),
    };
    let limit = q.limit.unwrap_or(20);
    if !(1..=100).contains(&limit) {
        return Err(ApiError::bad_request("bad_limit", "limit must be between 1 and 100."));
    }
    let before =
        match q.cursor.as_deref() {
            None | Some("") => None,
            Some(c) => Some(c.parse::<i64>().map_err(|_| {
                ApiError::bad_request("bad_cursor", "cursor is not one we gave out.")
            })?),
        };
    let rows = state.store.list_jobs(filter, before, limit + 1).await?;
    let more = rows.len() as i64 > limit;
    let rows = &rows[..rows.len().min(limit as usize)];
    let mut jobs = Vec::with_capacity(rows.len());
    for r in rows {
        jobs.push(job_view(r, position(&state, r).await?));
    }
    let next = if more { rows.last().map(|r| r.seq.to_string()) } else { None };
    Ok(axum::Json(json!({ "jobs": jobs, "next_cursor": next })).into_response())
}

pub async fn cancel(
    State(state): State<AppState>,
    Path(id): Path<String>,
) -> Result<Response, ApiError> {
    match state.store.cancel(&id).await? {
        CancelOutcome::NotFound => Err(ApiError::not_found("No such job.")),
        CancelOutcome::Final(job) => Err(ApiError::new(
            StatusCode::CONFLICT,
            "job_final",
            format!("The job is already {} and cannot be canceled.", job.state()),
        )),
        CancelOutcome::Canceled { previous, robot_id, job } => {
            tracing::info!(job_id = %id, was = %previous, "job canceled");
            if previous == JobState::Drawing {
                crate::workers::stop_drawing(
                    &state,
                    &id,
                    robot_id.as_deref(),
                    "canceled by the client",
                )
                .await;
            }
            Ok(job_response(&state, StatusCode::OK, &job, None))
        }
    }
}

pub async fn events(
    State(state): State<AppState>,
    Path(id): Path<String>,
) -> Result<Response, ApiError> {
    if state.store.get_job(&id).await?.is_none() {
        return Err(ApiError::not_found("No such job."));
    }
    let events = state.store.events(&id).await?;
    let events: Vec<_> = events
        .into_iter()
        .map(|e| {
            json!({ "at": super::rfc3339(e.at), "kind": e.kind, "robot_id": e.robot_id, "detail": e.detail })
        })
        .collect();
    Ok(axum::Json(json!({ "events": events })).into_response())
}

async fn artifact(state: &AppState, id: &str, k: &str, what: &str) -> Result<Response, ApiError> {
    match state.store.artifact(id, k).await? {
        Some((ct, data)) => Ok((
            [
                (header::CONTENT_TYPE, ct),
                (header::CACHE_CONTROL, "private, max-age=60".to_string()),
            ],
            Body::from(data),
        )
            .into_response()),
        None => {
            if state.store.get_job(id).await?.is_none() {
                Err(ApiError::not_found("No such job."))
            } else {
                Err(ApiError::not_found(format!("This job has no {what} (yet).")))
            }
        }
    }
}

pub async fn sketch_png(
    State(s): State<AppState>,
    Path(id): Path<String>,
) -> Result<Response, ApiError> {
    artifact(&s, &id, kind::SKETCH, "sketch").await
}

pub async fn plan_svg(
    State(s): State<AppState>,
    Path(id): Path<String>,
) -> Result<Response, ApiError> {
    artifact(&s, &id, kind::PLAN_SVG, "plan").await
}

pub async fn plan_json(
    State(s): State<AppState>,
    Path(id): Path<String>,
) -> Result<Response, ApiError> {
    artifact(&s, &id, kind::PLAN_JSON, "plan").await
}

pub async fn drawing_png(
    State(s): State<AppState>,
    Path(id): Path<String>,
) -> Result<Response, ApiError> {
    artifact(&s, &id, kind::DRAWING, "drawing").await
}
