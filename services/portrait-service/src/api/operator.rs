//! Admin endpoints behind the operator page: the live queue, retrying a failed job, the day's
//! numbers, and acknowledging a robot's fault.

use axum::extract::{Path, Query, State};
use axum::http::StatusCode;
use axum::response::{IntoResponse, Response};
use serde::Deserialize;
use serde_json::json;

use super::{ApiError, job_view};
use crate::app::AppState;
use crate::store::{JobState, RetryOutcome};

/// At most this many jobs are listed in the queue (the page shows the head of it).
const QUEUE_LIMIT: i64 = 200;

/// `GET /v1/queue`: every job not yet final, oldest first, with its place in line.
pub async fn queue(State(state): State<AppState>) -> Result<Response, ApiError> {
    let rows = state.store.active_jobs(QUEUE_LIMIT).await?;
    // Positions count the waiting jobs in order, exactly as `queue_position` does one by one.
    let mut place = 0;
    let jobs: Vec<_> = rows
        .iter()
        .map(|r| {
            let pos = (r.state() != JobState::Drawing).then(|| {
                place += 1;
                place
            });
            job_view(r, pos)
        })
        .collect();
    Ok(axum::Json(json!({ "jobs": jobs })).into_response())
}

/// `POST /v1/jobs/{id}/retry`: a failed or canceled job goes round again.
pub async fn retry(
    State(state): State<AppState>,
    Path(id): Path<String>,
) -> Result<Response, ApiError> {
    match state.store.retry(&id).await? {
        RetryOutcome::NotFound => Err(ApiError::not_found("No such job.")),
        RetryOutcome::NotFinished(job) => Err(ApiError::new(
            StatusCode::CONFLICT,
            "job_not_final",
            format!("The job is {}; only failed or canceled jobs can be retried.", job.state()),
        )),
        RetryOutcome::InputsGone(_) => Err(ApiError::new(
            StatusCode::CONFLICT,
            "inputs_gone",
            "Nothing is left to start this job from (the photo was deleted); the visitor needs to upload again.",
        )),
        RetryOutcome::Retried { from, job } => {
            tracing::info!(job_id = %id, was = %from, now = %job.state(), "job retried");
            match job.state() {
                JobState::Queued => state.wake.sketch.notify_one(),
                JobState::Planning => state.wake.plan.notify_one(),
                _ => state.wake.dispatch.notify_one(),
            }
            let pos = Some(state.store.queue_position(job.seq).await?);
            Ok(axum::Json(job_view(&job, pos)).into_response())
        }
    }
}

#[derive(Debug, Deserialize)]
pub struct StatsQuery {
    /// RFC 3339; default: midnight UTC today.
    since: Option<String>,
}

/// `GET /v1/stats`: portraits done, median time to portrait and per stage, per robot.
pub async fn stats(
    State(state): State<AppState>,
    Query(q): Query<StatsQuery>,
) -> Result<Response, ApiError> {
    let since = match q.since.as_deref() {
        None | Some("") => {
            let now = time::OffsetDateTime::now_utc();
            now.replace_time(time::Time::MIDNIGHT)
        }
        Some(s) => time::OffsetDateTime::parse(s, &time::format_description::well_known::Rfc3339)
            .map_err(|_| {
            ApiError::bad_request(
                "bad_since",
                "since must be an RFC 3339 time, e.g. 2026-05-01T00:00:00Z.",
            )
        })?,
    };
    let since_ms = (since.unix_timestamp_nanos() / 1_000_000) as i64;
    let s = state.store.day_stats(since_ms).await?;
    let (waiting, drawing) = state.store.active_counts().await?;
    Ok(axum::Json(json!({
        "since": super::rfc3339(since_ms),
        "portraits_done": s.done,
        "failed": s.failed,
        "canceled": s.canceled,
        "waiting": waiting,
        "drawing": drawing,
        "median_time_to_portrait_s": s.median_time_to_portrait_s,
        "stage_median_ms": s.stage_median_ms,
        "drawings_by_robot": s.done_by_robot,
    }))
    .into_response())
}

/// `POST /v1/robots/{id}/reset`: acknowledges a robot's fault and re-engages its arm.
pub async fn reset_robot(
    State(state): State<AppState>,
    Path(id): Path<String>,
) -> Result<Response, ApiError> {
    let client = state.fleet.client(&id).ok_or_else(|| ApiError::not_found("No such robot."))?;
    match client.reset().await {
        Ok(r) => {
            tracing::info!(robot = %id, previous_fault = %r.previous_fault, "robot reset");
            // Look again now, so the fleet shows the new state without waiting a round.
            crate::fleet::check_one(&state.fleet, &id).await;
            let view =
                state.fleet.view(&id).ok_or_else(|| ApiError::not_found("No such robot."))?;
            Ok(axum::Json(json!({
                "robot": view,
                "previous_fault": (!r.previous_fault.is_empty()).then_some(r.previous_fault),
            }))
            .into_response())
        }
        Err(e) => {
            let (status, code) = match e.status().map(|s| s.code()) {
                Some(tonic::Code::FailedPrecondition) => (StatusCode::CONFLICT, "robot_busy"),
                Some(tonic::Code::Unavailable) => (StatusCode::BAD_GATEWAY, "robot_still_faulted"),
                _ => (StatusCode::BAD_GATEWAY, "robot_unreachable"),
            };
            Err(ApiError::new(status, code, format!("Robot {id} was not reset: {e}")))
        }
    }
}
