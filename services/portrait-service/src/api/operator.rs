//! Admin endpoints behind the operator page: the live queue, retrying a failed job, pausing,
//! resuming and restarting a drawing from a stroke, the day's numbers, acknowledging a
//! robot's fault, confirming a fresh sheet and the calibration test pattern.

use std::sync::Arc;

use axum::body::Body;
use axum::extract::State;
use axum::http::HeaderMap;
use axum::response::{IntoResponse, Response};
use serde::Deserialize;
use serde_json::json;

use super::{ApiError, ApiPath, ApiQuery, job_view};
use crate::config::Config;
use crate::fleet::{Fleet, check_one};
use crate::jobs::{HoldError, Jobs};
use crate::model::{ErrorCode, JobState, rfc3339};
use crate::robots::{Robots, TestError};
use crate::store::{RestartOutcome, RetryOutcome, Store};

/// At most this many jobs are listed in the queue (the page shows the head of it).
const QUEUE_LIMIT: i64 = 200;

/// `GET /v1/queue`: every job not yet final, oldest first, with its place in line.
pub async fn queue(State(store): State<Store>) -> Result<Response, ApiError> {
    let rows = store.active_jobs(QUEUE_LIMIT).await?;
    // Positions count the waiting jobs in order, as `queue_position` does one by one.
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
    State(jobs): State<Jobs>,
    State(store): State<Store>,
    ApiPath(id): ApiPath<String>,
) -> Result<Response, ApiError> {
    match jobs.retry(&id).await? {
        RetryOutcome::NotFound => Err(ApiError::not_found("No such job.")),
        RetryOutcome::NotFinished(job) => Err(ApiError::new(
            ErrorCode::JobNotFinal,
            format!("The job is {}; only failed or canceled jobs can be retried.", job.state()),
        )),
        RetryOutcome::InputsGone(_) => Err(ApiError::new(
            ErrorCode::InputsGone,
            "Nothing is left to start this job from (the photo was deleted); the visitor needs to upload again.",
        )),
        RetryOutcome::Retried { job, .. } => {
            let pos = Some(store.queue_position(job.seq).await?);
            Ok(axum::Json(job_view(&job, pos)).into_response())
        }
    }
}

fn hold_error(e: HoldError) -> ApiError {
    let code = match &e {
        HoldError::NotFound => return ApiError::not_found("No such job."),
        HoldError::Store(_) => return ApiError::internal(e),
        HoldError::NotDrawing(_) | HoldError::NoRobot(_) => ErrorCode::JobNotDrawing,
        HoldError::NotPaused => ErrorCode::JobNotPaused,
        HoldError::Refused(_) => ErrorCode::ResumeRefused,
        HoldError::Unreachable(_) => ErrorCode::RobotUnreachable,
    };
    ApiError::new(code, e.to_string())
}

/// `POST /v1/jobs/{id}/pause`: the arm stops in a controlled way, lifts the pen and holds.
pub async fn pause(
    State(jobs): State<Jobs>,
    ApiPath(id): ApiPath<String>,
) -> Result<Response, ApiError> {
    let job = jobs.pause(&id).await.map_err(|e| match e {
        // The agent's refusal of a pause means the drawing is not (any more) on the arm.
        HoldError::Refused(m) => ApiError::new(ErrorCode::JobNotDrawing, m),
        e => hold_error(e),
    })?;
    Ok(axum::Json(job_view(&job, None)).into_response())
}

/// `POST /v1/jobs/{id}/resume`: continues with the interrupted stroke after the agent checked
/// that the arm is where it held.
pub async fn resume(
    State(jobs): State<Jobs>,
    ApiPath(id): ApiPath<String>,
) -> Result<Response, ApiError> {
    let job = jobs.resume(&id).await.map_err(hold_error)?;
    Ok(axum::Json(job_view(&job, None)).into_response())
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct RestartBody {
    from_stroke: i64,
}

/// `POST /v1/jobs/{id}/restart` with `{"from_stroke": N}`: a failed or canceled drawing
/// continues on its robot from stroke N (0-based).
pub async fn restart(
    State(jobs): State<Jobs>,
    State(store): State<Store>,
    State(config): State<Arc<Config>>,
    ApiPath(id): ApiPath<String>,
    headers: HeaderMap,
    body: Body,
) -> Result<Response, ApiError> {
    let body =
        super::read_json_body(&headers, body, super::MAX_JSON_BODY, config.body_timeout).await?;
    let RestartBody { from_stroke } = serde_json::from_slice(&body).map_err(|e| {
        ApiError::new(ErrorCode::BadRequest, format!("Expected JSON {{\"from_stroke\": N}}: {e}"))
    })?;
    match jobs.restart(&id, from_stroke).await? {
        RestartOutcome::NotFound => Err(ApiError::not_found("No such job.")),
        RestartOutcome::NotRestartable(job) => Err(ApiError::new(
            ErrorCode::JobNotRestartable,
            format!(
                "The job is {}; only failed or canceled drawings can restart from a stroke.",
                job.state()
            ),
        )),
        RestartOutcome::PlanGone(_) => Err(ApiError::new(
            ErrorCode::InputsGone,
            "The plan of this job is gone; nothing is left to restart from.",
        )),
        RestartOutcome::NoSuchStroke(job) => Err(ApiError::new(
            ErrorCode::BadStroke,
            format!(
                "from_stroke must be 0 to {} (the plan has {} strokes).",
                (job.strokes_total - 1).max(0),
                job.strokes_total
            ),
        )),
        RestartOutcome::Restarted(job) => {
            let pos = Some(store.queue_position(job.seq).await?);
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
    State(store): State<Store>,
    ApiQuery(q): ApiQuery<StatsQuery>,
) -> Result<Response, ApiError> {
    let since = match q.since.as_deref() {
        None | Some("") => time::OffsetDateTime::now_utc().replace_time(time::Time::MIDNIGHT),
        Some(s) => time::OffsetDateTime::parse(s, &time::format_description::well_known::Rfc3339)
            .map_err(|_| {
            ApiError::new(
                ErrorCode::BadRequest,
                "since must be an RFC 3339 time, e.g. 2026-05-01T00:00:00Z.",
            )
        })?,
    };
    let since_ms = (since.unix_timestamp_nanos() / 1_000_000) as i64;
    let s = store.day_stats(since_ms).await?;
    let (waiting, drawing) = store.active_counts().await?;
    Ok(axum::Json(json!({
        "since": rfc3339(since_ms),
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

/// `POST /v1/robots/{id}/sheet`: the operator put a fresh sheet on the robot's board, so it
/// takes new jobs again.
pub async fn sheet_changed(
    State(fleet): State<Fleet>,
    ApiPath(id): ApiPath<String>,
) -> Result<Response, ApiError> {
    let client = fleet.client(&id).ok_or_else(|| ApiError::not_found("No such robot."))?;
    match client.sheet_changed().await {
        Ok(r) => {
            tracing::info!(robot = %id, previous_job = %r.previous_job_id, "fresh sheet confirmed");
            check_one(&fleet, &id).await;
            let view = fleet.view(&id).ok_or_else(|| ApiError::not_found("No such robot."))?;
            let previous = (!r.previous_job_id.is_empty()).then_some(r.previous_job_id);
            Ok(axum::Json(
                json!({ "robot": view, "was_used": r.was_used, "previous_job": previous }),
            )
            .into_response())
        }
        Err(e) => {
            let code = match e.status().map(|s| s.code()) {
                Some(tonic::Code::FailedPrecondition) => ErrorCode::RobotBusy,
                _ => ErrorCode::RobotUnreachable,
            };
            Err(ApiError::new(code, format!("Robot {id}'s sheet was not confirmed: {e}")))
        }
    }
}

/// `POST /v1/robots/{id}/test`: draws the calibration test pattern on a free robot with a
/// fresh sheet; answers at once, the robot's `test` record follows the drawing.
pub async fn start_test(
    State(robots): State<Robots>,
    State(config): State<std::sync::Arc<crate::config::Config>>,
    ApiPath(id): ApiPath<String>,
) -> Result<Response, ApiError> {
    match robots.start_test_pattern(&id, config.draw_stall_timeout) {
        Ok(test) => {
            tracing::info!(robot = %id, test = %test.id, "test pattern started");
            Ok((axum::http::StatusCode::ACCEPTED, axum::Json(json!({ "test": test })))
                .into_response())
        }
        Err(TestError::NotFound) => Err(ApiError::not_found("No such robot.")),
        Err(TestError::NotFree(why)) => Err(ApiError::new(ErrorCode::RobotBusy, why)),
    }
}

/// `GET /v1/robots/{id}/test.png`: the robot's rendering of its last test pattern.
pub async fn test_png(
    State(fleet): State<Fleet>,
    ApiPath(id): ApiPath<String>,
) -> Result<Response, ApiError> {
    let view = fleet.view(&id).ok_or_else(|| ApiError::not_found("No such robot."))?;
    let test = view.test.ok_or_else(|| ApiError::not_found("This robot drew no test pattern."))?;
    let client = fleet.client(&id).ok_or_else(|| ApiError::not_found("No such robot."))?;
    let drawing =
        client.get_drawing(&test.id).await.map_err(|e| match e.status().map(|s| s.code()) {
            Some(tonic::Code::NotFound) => {
                ApiError::not_found("The robot has no drawing of it (yet).")
            }
            // The agent answered: the picture is ready once the pattern is drawn.
            Some(tonic::Code::FailedPrecondition) => ApiError::new(
                ErrorCode::RobotBusy,
                format!("Robot {id} is still drawing the test pattern; its picture follows."),
            ),
            _ => ApiError::new(ErrorCode::RobotUnreachable, format!("Robot {id}: {e}")),
        })?;
    crate::fleet::check_drawing_png(&drawing.png).map_err(|why| {
        ApiError::new(ErrorCode::RobotUnreachable, format!("Robot {id} sent no PNG: {why}"))
    })?;
    Ok((
        [
            (axum::http::header::CONTENT_TYPE, "image/png"),
            (axum::http::header::CACHE_CONTROL, "no-store"),
        ],
        drawing.png,
    )
        .into_response())
}

/// `POST /v1/robots/{id}/reset`: acknowledges a robot's fault and re-engages its arm.
pub async fn reset_robot(
    State(fleet): State<Fleet>,
    ApiPath(id): ApiPath<String>,
) -> Result<Response, ApiError> {
    let client = fleet.client(&id).ok_or_else(|| ApiError::not_found("No such robot."))?;
    match client.reset().await {
        Ok(r) => {
            tracing::info!(robot = %id, previous_fault = %r.previous_fault, "robot reset");
            // Look again now, so the fleet shows the new state without waiting a round.
            check_one(&fleet, &id).await;
            let view = fleet.view(&id).ok_or_else(|| ApiError::not_found("No such robot."))?;
            Ok(axum::Json(json!({
                "robot": view,
                "previous_fault": (!r.previous_fault.is_empty()).then_some(r.previous_fault),
            }))
            .into_response())
        }
        Err(e) => {
            // The agent answers UNAVAILABLE when its arm cannot be engaged; tonic says the
            // same of a connection that failed, but with the transport error as its source.
            let code = match e.status() {
                Some(s) if s.code() == tonic::Code::FailedPrecondition => ErrorCode::RobotBusy,
                Some(s)
                    if s.code() == tonic::Code::Unavailable
                        && std::error::Error::source(s).is_none() =>
                {
                    ErrorCode::RobotStillFaulted
                }
                _ => ErrorCode::RobotUnreachable,
            };
            Err(ApiError::new(code, format!("Robot {id} was not reset: {e}")))
        }
    }
}
