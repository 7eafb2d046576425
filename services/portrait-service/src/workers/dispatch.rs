//! The dispatcher: matches `ready` jobs to idle, healthy robots and follows each drawing.
//!
//! Oldest job first; among the robots whose canvas fits, the one that got work least recently
//! (fair), preferring one that has not just lost this job. The robot is reserved in the fleet
//! *before* the job is claimed, so two jobs can never be sent to one robot; the agent's own
//! FAILED_PRECONDITION for a busy arm is the last guard. A drawing that does not end in
//! Done goes back to `ready` (a fresh sheet) or fails after `max_draw_attempts`.

use std::time::{Duration, Instant};

use painter_proto::v1::{DrawRequest, draw_event};
use tokio_util::sync::CancellationToken;
use tokio_util::task::TaskTracker;
use tracing::Instrument;

use crate::app::AppState;
use crate::fleet::AgentError;
use crate::metrics::OutcomeLabel;
use crate::store::{JobRow, Lease, Requeue, kind};

const FIT_TOLERANCE_MM: f64 = 0.01;

/// One matching round: starts as many drawings as there are free robots for ready jobs.
/// Returns the drawings started (each runs as a task on `tracker`).
pub async fn dispatch_once(state: &AppState, tracker: &TaskTracker) -> anyhow::Result<usize> {
    let mut started = 0;
    let ready = state.store.ready_jobs(64).await?;
    for job in ready {
        let mut candidates = state.fleet.candidates();
        if candidates.is_empty() {
            break;
        }
        let (w, h) = (job.plan_width_mm.unwrap_or(0.0), job.plan_height_mm.unwrap_or(0.0));
        candidates.retain(|c| {
            c.canvas.width_mm + FIT_TOLERANCE_MM >= w && c.canvas.height_mm + FIT_TOLERANCE_MM >= h
        });
        if candidates.is_empty() {
            continue;
        }
        // A robot that just lost this job is only used when no other one fits.
        let avoid = job.avoid_robot_id.as_deref();
        candidates.sort_by_key(|c| (Some(c.id.as_str()) == avoid, c.last_dispatch_ms));
        let robot = &candidates[0];
        if !state.fleet.reserve(&robot.id, &job.id) {
            continue;
        }
        let owner = state.lease_owner("draw");
        match state.store.claim_for_robot(&job.id, &robot.id, &owner, state.lease_ms()).await {
            Ok(Some(claimed)) => {
                started += 1;
                let lease = Lease { job_id: claimed.id.clone(), owner };
                let token = state.shutdown.child_token();
                state
                    .draws
                    .lock()
                    .unwrap_or_else(|e| e.into_inner())
                    .insert(claimed.id.clone(), token.clone());
                let st = state.clone();
                let robot_id = robot.id.clone();
                let span = tracing::info_span!("job", job_id = %claimed.id, stage = "drawing", robot = %robot_id);
                tracker.spawn(
                    async move {
                        draw(&st, claimed, lease.clone(), &robot_id, token).await;
                        st.draws.lock().unwrap_or_else(|e| e.into_inner()).remove(&lease.job_id);
                        st.fleet.release(&robot_id, &lease.job_id);
                        // Look at the robot now rather than at the next health check, so
                        // the next job starts as soon as the arm is idle.
                        if let Some(c) = st.fleet.client(&robot_id) {
                            match c.info().await {
                                Ok(info) => {
                                    st.fleet.record_ok(&robot_id, &info);
                                }
                                Err(e) => {
                                    st.fleet.record_failure(&robot_id, &e.to_string());
                                }
                            }
                        }
                        st.wake.dispatch.notify_one();
                    }
                    .instrument(span),
                );
            }
            Ok(None) => state.fleet.release(&robot.id, &job.id),
            Err(e) => {
                state.fleet.release(&robot.id, &job.id);
                return Err(e.into());
            }
        }
    }
    Ok(started)
}

pub(super) async fn dispatch_loop(state: AppState, tracker: TaskTracker) {
    loop {
        if let Err(e) = dispatch_once(&state, &tracker).await {
            tracing::error!(error = %e, "dispatch round failed");
        }
        tokio::select! {
            _ = state.shutdown.cancelled() => return,
            _ = state.wake.dispatch.notified() => {}
            _ = tokio::time::sleep(Duration::from_millis(500)) => {}
        }
    }
}

/// Stops the drawing of a canceled job: the local drawing task if there is one (it aborts
/// its robot), and the robot directly (the task may be gone after a restart).
pub async fn stop_drawing(state: &AppState, job_id: &str, robot_id: Option<&str>, reason: &str) {
    let token = state.draws.lock().unwrap_or_else(|e| e.into_inner()).get(job_id).cloned();
    if let Some(t) = token {
        t.cancel();
    }
    if let Some(client) = robot_id.and_then(|r| state.fleet.client(r)) {
        match client.abort(job_id, reason).await {
            Ok(aborted) => tracing::info!(job_id, aborted, "robot told to stop"),
            Err(e) => tracing::warn!(job_id, error = %e, "could not reach the robot to stop it"),
        }
    }
}

/// How a drawing ended, before it is written down.
enum End {
    Done {
        strokes: i64,
    },
    /// Back to the queue or failed; `count` = the attempt counts against the limit.
    Retry {
        code: &'static str,
        reason: String,
        count: bool,
        robot_lost: bool,
    },
    /// The plan itself cannot be drawn: fail now.
    Refused {
        code: &'static str,
        reason: String,
    },
    /// Canceled by the client (already written) or the lease was lost.
    Canceled,
    /// The service is stopping: hand the job back without charging an attempt.
    Shutdown,
}

async fn draw(
    state: &AppState,
    job: JobRow,
    lease: Lease,
    robot_id: &str,
    stop: CancellationToken,
) {
    let started = Instant::now();
    // The lease is renewed for as long as the drawing runs, including while the agent plans
    // it; losing it (a cancel, or a sweep after a stall) stops the arm.
    let end = tokio::select! {
        end = follow(state, &job, &lease, robot_id, &stop) => end,
        _ = super::keep_lease(state, &lease) => {
            if let Some(c) = state.fleet.client(robot_id) {
                let _ = c.abort(&job.id, "job canceled").await;
            }
            End::Canceled
        }
    };
    let m = &state.metrics;
    let max = state.config.max_draw_attempts;
    let (label, result) = match end {
        End::Done { strokes } => {
            let png = fetch_drawing(state, robot_id, &job.id).await;
            let r =
                state.store.draw_done(&lease, strokes, png.as_deref(), robot_id).await.map(|ok| {
                    if ok {
                        tracing::info!(
                            secs = started.elapsed().as_secs_f64(),
                            strokes,
                            "drawing done"
                        );
                        Requeue::Requeued
                    } else {
                        Requeue::LeaseLost
                    }
                });
            ("done", r.map(|_| ()))
        }
        End::Retry { code, reason, count, robot_lost } => {
            if robot_lost && state.fleet.record_failure(robot_id, &reason) {
                tracing::warn!(robot = %robot_id, %reason, "robot lost; unhealthy until it answers again");
            }
            let r = state.store.requeue_drawing(&lease, robot_id, code, &reason, max, count).await;
            if let Ok(outcome) = &r {
                tracing::warn!(?outcome, code, %reason, "drawing did not finish");
            }
            ("interrupted", r.map(|_| ()))
        }
        End::Refused { code, reason } => {
            tracing::warn!(code, %reason, "robot refused the plan");
            ("refused", state.store.fail(&lease, code, &reason).await.map(|_| ()))
        }
        End::Canceled => ("canceled", Ok(())),
        End::Shutdown => {
            let r = state
                .store
                .requeue_drawing(
                    &lease,
                    robot_id,
                    "interrupted",
                    "the service restarted",
                    max,
                    false,
                )
                .await;
            ("shutdown", r.map(|_| ()))
        }
    };
    m.drawings.get_or_create(&OutcomeLabel { outcome: label.into() }).inc();
    if let Err(e) = result {
        tracing::error!(error = %e, "recording the drawing's end failed; the lease sweep will retry");
    }
}

async fn fetch_drawing(state: &AppState, robot_id: &str, job_id: &str) -> Option<Vec<u8>> {
    let client = state.fleet.client(robot_id)?;
    for attempt in 0..3 {
        match client.get_drawing(job_id).await {
            Ok(d) if !d.png.is_empty() => return Some(d.png),
            Ok(_) => tracing::warn!("robot returned an empty drawing"),
            Err(e) => tracing::warn!(error = %e, attempt, "fetching drawing.png failed"),
        }
        tokio::time::sleep(Duration::from_millis(200)).await;
    }
    None
}

fn classify(e: &AgentError) -> End {
    use tonic::Code;
    match e.status().map(|s| s.code()) {
        Some(Code::InvalidArgument) => End::Refused {
            code: "plan_rejected",
            reason: format!("The robot refused the plan: {e}"),
        },
        Some(Code::OutOfRange) => End::Retry {
            code: "plan_out_of_reach",
            reason: format!("The plan does not fit this robot's workspace: {e}"),
            count: true,
            robot_lost: false,
        },
        Some(Code::FailedPrecondition) => End::Retry {
            code: "robot_busy",
            reason: format!("The robot was busy: {e}"),
            count: false,
            robot_lost: false,
        },
        Some(Code::Unauthenticated | Code::PermissionDenied) => End::Retry {
            code: "robot_auth",
            reason: format!("The robot refused our token: {e}"),
            count: false,
            robot_lost: true,
        },
        _ => End::Retry {
            code: "robot_lost",
            reason: format!("Lost contact with the robot: {e}"),
            count: true,
            robot_lost: true,
        },
    }
}

async fn follow(
    state: &AppState,
    job: &JobRow,
    lease: &Lease,
    robot_id: &str,
    stop: &CancellationToken,
) -> End {
    let Some(client) = state.fleet.client(robot_id) else {
        return End::Retry {
            code: "robot_removed",
            reason: "the robot was removed".into(),
            count: false,
            robot_lost: false,
        };
    };
    let plan = match state.store.artifact(&job.id, kind::PLAN_JSON).await {
        Ok(Some((_, bytes))) => bytes,
        Ok(None) => {
            return End::Refused {
                code: "input_missing",
                reason: "The plan of this job is gone.".into(),
            };
        }
        Err(e) => {
            return End::Retry {
                code: "internal",
                reason: e.to_string(),
                count: false,
                robot_lost: false,
            };
        }
    };
    let plan = match std::str::from_utf8(&plan)
        .map_err(|e| e.to_string())
        .and_then(|t| painter_proto::plan::CanvasPlan::from_json(t).map_err(|e| e.to_string()))
    {
        Ok(p) => p,
        Err(e) => {
            return End::Refused {
                code: "internal",
                reason: format!("stored plan unreadable: {e}"),
            };
        }
    };
    let req = DrawRequest { job_id: job.id.clone(), plan: Some((&plan).into()), pen: None };
    // The agent plans the whole drawing before answering: allow it the stall budget.
    let mut stream = tokio::select! {
        r = client.draw(req, state.config.draw_stall_timeout) => match r {
            Ok(s) => s,
            Err(e) => return classify(&e),
        },
        _ = stop.cancelled() => return stopped(state, &client, job, stop).await,
    };
    tracing::info!(attempt = job.attempts, "drawing started");
    let mut done: i64 = 0;
    let mut total: Option<i64> = None;
    let mut last_write = Instant::now();
    loop {
        let msg = tokio::select! {
            _ = stop.cancelled() => return stopped(state, &client, job, stop).await,
            m = tokio::time::timeout(state.config.draw_stall_timeout, stream.message()) => m,
        };
        let event = match msg {
            Err(_) => {
                let _ = client.abort(&job.id, "no progress from the robot").await;
                return End::Retry {
                    code: "robot_stalled",
                    reason: format!(
                        "The robot sent nothing for {:?}",
                        state.config.draw_stall_timeout
                    ),
                    count: true,
                    robot_lost: true,
                };
            }
            Ok(Err(status)) => return classify(&AgentError::Status(status)),
            Ok(Ok(None)) => {
                return End::Retry {
                    code: "robot_lost",
                    reason: "The robot closed the drawing stream without finishing".into(),
                    count: true,
                    robot_lost: true,
                };
            }
            Ok(Ok(Some(ev))) => ev,
        };
        match event.event {
            Some(draw_event::Event::Planned(p)) => {
                total = Some(p.strokes_total as i64);
                tracing::info!(
                    strokes = p.strokes_total,
                    estimated_s = p.estimated_duration_s,
                    ik_ms = p.ik_ms,
                    "robot planned the drawing"
                );
                state.metrics.observe_stage("ik", p.ik_ms);
                let _ = state
                    .store
                    .draw_progress(lease, 0, total, Some(p.estimated_duration_s), Some(p.ik_ms))
                    .await;
                last_write = Instant::now();
            }
            Some(draw_event::Event::StrokeStarted(_)) => {}
            Some(draw_event::Event::StrokeFinished(f)) => {
                done = f.index as i64 + 1;
                if total.is_none() {
                    total = Some(f.total as i64);
                }
                // Progress is for people watching a phone: a few writes a second are plenty.
                if last_write.elapsed() >= Duration::from_millis(200) {
                    let _ = state.store.draw_progress(lease, done, total, None, None).await;
                    last_write = Instant::now();
                }
            }
            Some(draw_event::Event::Done(d)) => {
                return End::Done { strokes: (d.strokes_done as i64).max(done) };
            }
            Some(draw_event::Event::Aborted(a)) => {
                if stop.is_cancelled() {
                    return End::Canceled;
                }
                return End::Retry {
                    code: "drawing_aborted",
                    reason: format!("The robot aborted the drawing: {}", a.reason),
                    count: true,
                    robot_lost: false,
                };
            }
            Some(draw_event::Event::Failed(f)) => {
                return End::Retry {
                    code: "robot_failed",
                    reason: format!("The robot failed ({}): {}", f.code, f.message),
                    count: true,
                    robot_lost: false,
                };
            }
            None => {}
        }
    }
}

/// The drawing task was told to stop: by a cancel (the job is already `canceled`) or by
/// shutdown. Either way the arm is stopped before the robot is handed back.
async fn stopped(
    state: &AppState,
    client: &crate::fleet::AgentClient,
    job: &JobRow,
    _stop: &CancellationToken,
) -> End {
    let shutting_down = state.shutdown.is_cancelled();
    let reason = if shutting_down { "service shutting down" } else { "job canceled" };
    if let Err(e) = client.abort(&job.id, reason).await {
        tracing::warn!(error = %e, "could not tell the robot to stop");
    }
    if shutting_down { End::Shutdown } else { End::Canceled }
}
