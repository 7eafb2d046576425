//! `/v1/jobs`: upload (multipart or raw), read, list, cancel, artifacts, events.

use std::sync::Arc;

use axum::Extension;
use axum::body::Body;
use axum::extract::{FromRequest, Multipart, Request, State};
use axum::http::{HeaderMap, StatusCode, header};
use axum::response::{IntoResponse, Response};
use bytes::Bytes;
use serde::Deserialize;
use serde_json::json;
use tokio_util::sync::CancellationToken;

use super::auth::{Client, LocalOperator};
use super::{ApiError, ApiPath, ApiQuery, JobCache, job_view};
use crate::config::Config;
use crate::jobs::{Admitted, Jobs};
use crate::model::{ArtifactKind, ErrorCode, JobState, rfc3339};
use crate::store::{CancelOutcome, Inserted, JobRow, Store};

fn too_large(limit: usize) -> ApiError {
    ApiError::new(
        ErrorCode::ImageTooLarge,
        format!("The photo is too large; the limit is {}.", byte_size(limit)),
    )
}

/// `15 MiB`, `512 KiB`, `900 bytes`: a limit as an operator would have written it.
fn byte_size(n: usize) -> String {
    const MIB: usize = 1024 * 1024;
    match n {
        n if n >= MIB && n % MIB == 0 => format!("{} MiB", n / MIB),
        n if n >= MIB => format!("{:.1} MiB", n as f64 / MIB as f64),
        n if n >= 1024 => format!("{} KiB", n / 1024),
        n => format!("{n} bytes"),
    }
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
            .map_err(|e| ApiError::new(ErrorCode::BadMultipart, e.body_text()))?;
        loop {
            let field = match mp.next_field().await {
                Ok(Some(f)) => f,
                Ok(None) => {
                    return Err(ApiError::new(
                        ErrorCode::MissingImage,
                        "Send the photo in a multipart field named \"image\".",
                    ));
                }
                Err(e) if e.status() == StatusCode::PAYLOAD_TOO_LARGE => {
                    return Err(too_large(limit));
                }
                Err(e) => return Err(ApiError::new(ErrorCode::BadMultipart, e.body_text())),
            };
            if field.name() != Some("image") {
                continue;
            }
            let data = match field.bytes().await {
                Ok(d) => d,
                Err(e) if e.status() == StatusCode::PAYLOAD_TOO_LARGE => {
                    return Err(too_large(limit));
                }
                Err(e) => return Err(ApiError::new(ErrorCode::BadMultipart, e.body_text())),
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
        Err(e) => Err(ApiError::new(
            ErrorCode::UploadInterrupted,
            format!("The upload did not arrive completely ({e}); please try again."),
        )),
    }
}

fn idempotency_key(headers: &HeaderMap) -> Result<Option<String>, ApiError> {
    let Some(v) = headers.get("idempotency-key") else { return Ok(None) };
    let s = v.to_str().map_err(|_| {
        ApiError::new(ErrorCode::BadIdempotencyKey, "Idempotency-Key must be visible ASCII.")
    })?;
    let s = s.trim();
    if s.is_empty() || s.len() > 200 {
        return Err(ApiError::new(
            ErrorCode::BadIdempotencyKey,
            "Idempotency-Key must be 1 to 200 characters.",
        ));
    }
    Ok(Some(s.to_string()))
}

fn job_response(status: StatusCode, job: &JobRow, position: Option<i64>) -> Response {
    let location = format!("/v1/jobs/{}", job.id);
    let mut resp = (status, axum::Json(job_view(job, position))).into_response();
    if let Ok(v) = header::HeaderValue::from_str(&location) {
        resp.headers_mut().insert(header::LOCATION, v);
    }
    resp
}

async fn position(store: &Store, job: &JobRow) -> Result<Option<i64>, ApiError> {
    Ok(if job.state().is_waiting() { Some(store.queue_position(job.seq).await?) } else { None })
}

fn no_capacity() -> ApiError {
    let mut e = ApiError::new(
        ErrorCode::NoCapacity,
        "Too many portraits are waiting right now; please try again in a few minutes.",
    );
    e.retry_after = Some(30);
    e
}

fn busy() -> ApiError {
    let mut e = ApiError::new(
        ErrorCode::NoCapacity,
        "Many photos are arriving at once; please try again in a few seconds.",
    );
    e.retry_after = Some(5);
    e
}

fn address_busy(max: usize) -> ApiError {
    let mut e = ApiError::new(
        ErrorCode::RateLimited,
        format!(
            "Your address is already sending {max} photos; please wait until one has arrived \
             and try again."
        ),
    );
    e.retry_after = Some(10);
    e
}

fn key_reused() -> ApiError {
    ApiError::new(
        ErrorCode::IdempotencyConflict,
        "This Idempotency-Key was already used with a different photo; use a new key.",
    )
}

/// The job `id` when `client` may see it; someone else's job is "not found", the same answer
/// as a job that does not exist, so ids of other clients cannot be probed.
async fn owned_job(store: &Store, client: &Client, id: &str) -> Result<JobRow, ApiError> {
    match store.get_job(id).await? {
        Some(job) if client.owns(&job.client) => Ok(job),
        _ => Err(ApiError::not_found("No such job.")),
    }
}

pub async fn create(
    State(jobs): State<Jobs>,
    State(config): State<Arc<Config>>,
    State(shutdown): State<CancellationToken>,
    Extension(client): Extension<Client>,
    headers: HeaderMap,
    req: Request,
) -> Result<Response, ApiError> {
    if shutdown.is_cancelled() {
        return Err(ApiError::new(
            ErrorCode::ShuttingDown,
            "The service is restarting; please try again in a moment.",
        ));
    }
    let store = &jobs.store;
    let key = idempotency_key(&headers)?;
    // The place in the backlog is taken before a byte of the photo is read, and handed back
    // (dropped) on every refusal below.
    let reservation = match jobs.admission.reserve(store, &super::auth::peer(&req)).await? {
        Admitted::Yes(r) => r,
        Admitted::Full => return Err(no_capacity()),
        Admitted::Busy => return Err(busy()),
        Admitted::AddressBusy => return Err(address_busy(config.max_uploads_per_ip)),
    };
    let photo =
        match tokio::time::timeout(config.body_timeout, read_photo(req, config.max_upload_bytes))
            .await
        {
            Ok(r) => r?,
            Err(_) => {
                return Err(ApiError::new(
                    ErrorCode::RequestTimeout,
                    "The upload took too long to arrive; please try again.",
                ));
            }
        };
    if let Some(k) = &key
        && let Some(job) = store.find_idempotent(&client.id, k).await?
    {
        if job.upload_sha256.as_deref() != Some(crate::jobs::upload_digest(&photo).as_str()) {
            return Err(key_reused());
        }
        let pos = position(store, &job).await?;
        return Ok(job_response(StatusCode::OK, &job, pos));
    }
    let (status, job) = match jobs.submit(&client.id, key, photo).await? {
        Inserted::Created(job) => (StatusCode::ACCEPTED, job),
        Inserted::Existing(job) => (StatusCode::OK, job),
        Inserted::KeyReused(_) => return Err(key_reused()),
    };
    drop(reservation);
    let pos = position(store, &job).await?;
    Ok(job_response(status, &job, pos))
}

pub async fn get(
    State(store): State<Store>,
    State(cache): State<Arc<JobCache>>,
    Extension(client): Extension<Client>,
    ApiPath(id): ApiPath<String>,
) -> Result<Response, ApiError> {
    let generation = store.generation();
    let final_epoch = store.final_epoch();
    if let Some((owner, json)) = cache.get(&id, generation, final_epoch) {
        if !client.owns(&owner) {
            return Err(ApiError::not_found("No such job."));
        }
        return Ok(([(header::CONTENT_TYPE, "application/json")], json).into_response());
    }
    let job = owned_job(&store, &client, &id).await?;
    let pos = position(&store, &job).await?;
    let body = serde_json::to_vec(&job_view(&job, pos)).map_err(ApiError::internal)?;
    let body = Bytes::from(body);
    // An ETA counts down with the clock, not with writes: never cache a drawing job.
    if job.state() != JobState::Drawing {
        let final_epoch = job.state().is_final().then_some(final_epoch);
        cache.put(&id, &job.client, generation, final_epoch, body.clone());
    }
    Ok(([(header::CONTENT_TYPE, "application/json")], body).into_response())
}

#[derive(Debug, Deserialize)]
pub struct ListQuery {
    state: Option<String>,
    /// Text, so an out-of-range number is our `bad_limit`, not a deserializer's message.
    limit: Option<String>,
    cursor: Option<String>,
}

pub async fn list(
    State(store): State<Store>,
    Extension(client): Extension<Client>,
    local: Option<Extension<LocalOperator>>,
    ApiQuery(q): ApiQuery<ListQuery>,
) -> Result<Response, ApiError> {
    // With keys off everybody is `public`: a shared listing would hand out everyone's ids.
    // Without an admin key this machine is the operator, as for the fleet endpoints.
    let owner = if client.is_admin() || (client.id == "public" && local.is_some()) {
        None
    } else if client.id == "public" {
        return Err(ApiError::forbidden(
            "Listing jobs needs the admin key when clients have no API keys (without one, \
             only from this machine).",
        ));
    } else {
        Some(client.id.as_str())
    };
    let filter = match q.state.as_deref() {
        None | Some("") => None,
        Some(s) => Some(JobState::parse(s).ok_or_else(|| {
            ApiError::new(
                ErrorCode::BadState,
                format!(
                    "Unknown state {s:?}; use one of queued, sketching, planning, ready, drawing, done, failed, canceled."
                ),
            )
        })?),
    };
    let limit = match q.limit.as_deref() {
        None | Some("") => 20,
        Some(l)
            if l.strip_prefix('-').unwrap_or(l).bytes().all(|b| b.is_ascii_digit())
                && !l.trim_start_matches('-').is_empty() =>
        {
            // Digits beyond i64 are out of range like any other large number.
            l.parse::<i64>().unwrap_or(i64::MAX)
        }
        Some(_) => {
            return Err(ApiError::new(
                ErrorCode::BadRequest,
                "Bad query string: limit is a number.",
            ));
        }
    };
    if !(1..=100).contains(&limit) {
        return Err(ApiError::new(ErrorCode::BadLimit, "limit must be between 1 and 100."));
    }
    let before =
        match q.cursor.as_deref() {
            None | Some("") => None,
            Some(c) => Some(c.parse::<i64>().map_err(|_| {
                ApiError::new(ErrorCode::BadCursor, "cursor is not one we gave out.")
            })?),
        };
    let rows = store.list_jobs_of(owner, filter, before, limit + 1).await?;
    let more = rows.len() as i64 > limit;
    let rows = &rows[..rows.len().min(limit as usize)];
    let jobs: Vec<_> = rows.iter().map(|r| job_view(&r.job, r.queue_position)).collect();
    let next = if more { rows.last().map(|r| r.seq.to_string()) } else { None };
    Ok(axum::Json(json!({ "jobs": jobs, "next_cursor": next })).into_response())
}

pub async fn cancel(
    State(jobs): State<Jobs>,
    Extension(client): Extension<Client>,
    ApiPath(id): ApiPath<String>,
) -> Result<Response, ApiError> {
    owned_job(&jobs.store, &client, &id).await?;
    match jobs.cancel(&id).await? {
        CancelOutcome::NotFound => Err(ApiError::not_found("No such job.")),
        CancelOutcome::Final(job) => Err(ApiError::new(
            ErrorCode::JobFinal,
            format!("The job is already {} and cannot be canceled.", job.state()),
        )),
        CancelOutcome::Canceled { job, .. } => Ok(job_response(StatusCode::OK, &job, None)),
    }
}

pub async fn events(
    State(store): State<Store>,
    Extension(client): Extension<Client>,
    ApiPath(id): ApiPath<String>,
) -> Result<Response, ApiError> {
    owned_job(&store, &client, &id).await?;
    let events = store.events(&id).await?;
    let events: Vec<_> = events
        .into_iter()
        .map(|e| {
            json!({ "at": rfc3339(e.at), "kind": e.kind, "robot_id": e.robot_id, "detail": e.detail })
        })
        .collect();
    Ok(axum::Json(json!({ "events": events })).into_response())
}

async fn artifact(
    store: &Store,
    client: &Client,
    id: &str,
    k: ArtifactKind,
    what: &str,
) -> Result<Response, ApiError> {
    let job = owned_job(store, client, id).await?;
    match store.artifact(id, k).await? {
        Some((ct, data)) => Ok((
            [
                (header::CONTENT_TYPE, ct),
                (header::CACHE_CONTROL, "private, max-age=60".to_string()),
            ],
            Body::from(data),
        )
            .into_response()),
        None if job.artifacts_expired_at.is_some() => Err(ApiError::new(
            ErrorCode::ArtifactsExpired,
            format!(
                "The {what} of this job was deleted on {} (this service keeps them for a set time).",
                rfc3339(job.artifacts_expired_at.unwrap_or_default())
            ),
        )),
        None => Err(ApiError::not_found(format!("This job has no {what} (yet)."))),
    }
}

pub async fn sketch_png(
    State(s): State<Store>,
    Extension(c): Extension<Client>,
    ApiPath(id): ApiPath<String>,
) -> Result<Response, ApiError> {
    artifact(&s, &c, &id, ArtifactKind::Sketch, "sketch").await
}

pub async fn plan_svg(
    State(s): State<Store>,
    Extension(c): Extension<Client>,
    ApiPath(id): ApiPath<String>,
) -> Result<Response, ApiError> {
    artifact(&s, &c, &id, ArtifactKind::PlanSvg, "plan").await
}

pub async fn plan_json(
    State(s): State<Store>,
    Extension(c): Extension<Client>,
    ApiPath(id): ApiPath<String>,
) -> Result<Response, ApiError> {
    artifact(&s, &c, &id, ArtifactKind::PlanJson, "plan").await
}

pub async fn drawing_png(
    State(s): State<Store>,
    Extension(c): Extension<Client>,
    ApiPath(id): ApiPath<String>,
) -> Result<Response, ApiError> {
    artifact(&s, &c, &id, ArtifactKind::Drawing, "drawing").await
}
