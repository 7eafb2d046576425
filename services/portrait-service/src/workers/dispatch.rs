//! The dispatcher: matches `ready` jobs to idle, healthy robots and follows each drawing.
//!
//! Oldest job first; among the robots whose canvas fits, the one that got work least recently
//! (fair), preferring one that has not just lost this job. The robot is reserved in the fleet
//! *before* the job is claimed, so two jobs can never be sent to one robot; the agent's own
//! FAILED_PRECONDITION for a busy arm is the last guard. A drawing that does not end in
//! Done goes back to `ready` (a fresh sheet) or fails after `max_draw_attempts`.

use std::time::{Duration, Instant};

use futures::StreamExt;
use painter_proto::v1::{DrawRequest, draw_event};
use tokio_util::sync::CancellationToken;
use tokio_util::task::TaskTracker;
use tracing::Instrument;

use super::WorkerState;
use crate::fleet::{Agent, AgentError, check_one};
use crate::metrics::OutcomeLabel;
use crate::model::{Attempt, ErrorCode, MAX_FOREIGN_TEXT, clean_text};
use crate::store::{DrawRetry, JobRow, Lease, Requeue, kind};

const FIT_TOLERANCE_MM: f64 = 0.01;

/// How soon an agent whose service can no longer reach it has stopped its arm: it pings the
/// service's call every 2 s and gives up after 5 s without an answer, and the controlled stop
/// follows at once. A lost drawing starts on another arm only after this, so that one sheet is
/// never drawn on two arms at once during a network partition.
pub const LOST_ARM_STOPS_WITHIN: std::time::Duration = std::time::Duration::from_secs(8);

/// Whether robot `id`, with the sheet `sheet` names, holds the start of `job`'s drawing.
fn on_its_sheet(job: &JobRow, id: &str, sheet: Option<&str>) -> bool {
    job.robot_id.as_deref() == Some(id) || sheet == Some(job.id.as_str())
}

/// One matching round: starts as many drawings as there are free robots for ready jobs.
/// Returns the drawings started (each runs as a task on `tracker`).
pub async fn dispatch_once(state: &WorkerState, tracker: &TaskTracker) -> anyhow::Result<usize> {
    let mut started = 0;
    let ready = state.store.ready_jobs(64).await?;
    for job in ready {
        if state.draws.held(&job.id) {
            continue;
        }
        let mut candidates = state.fleet.candidates();
        if candidates.is_empty() {
            break;
        }
        let (w, h) = (job.plan_width_mm.unwrap_or(0.0), job.plan_height_mm.unwrap_or(0.0));
        let fits = |c: &crate::fleet::CanvasView| {
            c.width_mm + FIT_TOLERANCE_MM >= w && c.height_mm + FIT_TOLERANCE_MM >= h
        };
        candidates.retain(|c| fits(&c.canvas));
        if candidates.is_empty() {
            no_robot_fits(state, &job.id, (w, h), &fits).await;
        }
        // A drawing restarted part-way is finished on the sheet it began on: its robot's,
        // or the one an agent reports this job's ink on. When no robot in the fleet can be
        // that one any more (removed with its sheet), it is drawn whole, since another robot
        // would ink only the rest on fresh paper.
        let mut job = job;
        if job.first_stroke > 0
            && !state
                .fleet
                .views()
                .iter()
                .any(|v| on_its_sheet(&job, &v.id, v.sheet_job.as_deref()))
        {
            let robot = job.robot_id.clone().unwrap_or_else(|| "its robot".into());
            let reason = format!(
                "{robot} was removed with the sheet that had strokes 1–{} on it; drawn again \
                 from the first stroke",
                job.first_stroke
            );
            match state.store.draw_from_start(&job.id, &reason).await {
                Ok(true) => {
                    tracing::info!(job_id = %job.id, %robot, "restart's sheet gone: drawn whole");
                    job.first_stroke = 0;
                    job.strokes_done = 0;
                    job.robot_id = None;
                }
                Ok(false) => continue,
                Err(e) => {
                    tracing::warn!(job_id = %job.id, error = %e, "could not restart the drawing whole");
                    continue;
                }
            }
        }
        // A sheet drawn on takes nothing new until the operator changes it.
        if job.first_stroke > 0 {
            candidates.retain(|c| on_its_sheet(&job, &c.id, c.sheet_used_by.as_deref()));
        } else {
            candidates.retain(|c| c.sheet_used_by.is_none());
        }
        if candidates.is_empty() {
            // For a restart: its robot is busy or unhealthy; wait for it.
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
                state.draws.insert(&claimed.id, token.clone());
                let st = state.clone();
                let robot_id = robot.id.clone();
                let fence = robot.fence;
                let span = tracing::info_span!("job", job_id = %claimed.id, stage = "drawing", robot = %robot_id);
                tracker.spawn(
                    async move {
                        draw(&st, claimed, lease.clone(), &robot_id, fence, token).await;
                        st.draws.remove(&lease.job_id);
                        st.fleet.release(&robot_id, &lease.job_id);
                        // Look at the robot now rather than at the next health check, so
                        // the next job starts as soon as the arm is idle.
                        check_one(&st.fleet, &robot_id).await;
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

/// Starts once `recovered` is cancelled: a drawing the previous process left is put back in
/// the queue first, so that it keeps its place ahead of the jobs that came after it.
pub(super) async fn dispatch_loop(
    state: WorkerState,
    tracker: TaskTracker,
    recovered: tokio_util::sync::CancellationToken,
) {
    tokio::select! {
        _ = state.shutdown.cancelled() => return,
        _ = recovered.cancelled() => {}
    }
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

/// How a drawing ended, before it is written down.
enum End {
    Done {
        strokes: i64,
    },
    /// Back to the queue, or failed once the attempts are used up.
    Retry {
        code: ErrorCode,
        reason: String,
        attempt: Attempt,
        robot: Robot,
    },
    /// The plan itself cannot be drawn: fail now.
    Refused {
        code: ErrorCode,
        reason: String,
    },
    /// Canceled by the client (already written) or the lease was lost.
    Canceled,
    /// The service is stopping: hand the job back without charging an attempt.
    Shutdown,
}

impl End {
    /// Reasons carry agent text (gRPC messages, Abort reasons): bounded and without control
    /// characters before they reach a log line or a visitor's error.
    fn cleaned(self) -> End {
        let clean = |r: String| clean_text(&r, MAX_FOREIGN_TEXT);
        match self {
            End::Retry { code, reason, attempt, robot } => {
                End::Retry { code, reason: clean(reason), attempt, robot }
            }
            End::Refused { code, reason } => End::Refused { code, reason: clean(reason) },
            other => other,
        }
    }
}

/// An agent that reports what cannot be: the drawing is stopped and the robot marked lost.
fn impossible(what: String) -> End {
    End::Retry {
        code: ErrorCode::RobotFailed,
        reason: format!("The robot reported impossible progress ({what})"),
        attempt: Attempt::Counts,
        robot: Robot::Lost,
    }
}

/// What a failed drawing says about its robot.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Robot {
    /// The robot answered; the failure was about this drawing.
    Fine,
    /// No (valid) answer: mark it unhealthy until a health check sees it again.
    Lost,
}

/// How long a stopped drawing's partial picture is waited for while the arm comes to rest.
const PARTIAL_DRAWING_WAIT: Duration = Duration::from_secs(5);

/// The longest move to a drawing's start the dispatcher waits for without news (s): an
/// agent claiming more is waited for this long.
const MAX_APPROACH_S: f64 = 600.0;

async fn draw(
    state: &WorkerState,
    job: JobRow,
    lease: Lease,
    robot_id: &str,
    fence: u64,
    stop: CancellationToken,
) {
    let started = Instant::now();
    // The lease is renewed for as long as the drawing runs, including while the agent plans
    // it; losing it (a cancel, or a sweep after a stall) stops the arm.
    let end = tokio::select! {
        end = follow(state, &job, &lease, robot_id, fence, &stop) => end,
        _ = super::keep_lease(state, &lease) => {
            if let Some(c) = state.fleet.client(robot_id)
                && let Err(e) = c.abort(&job.id, "job canceled").await
            {
                tracing::warn!(error = %e, "could not tell the robot to stop");
            }
            End::Canceled
        }
    };
    let end = end.cleaned();
    // What the pen drew before it stopped is kept with the job (before the job can start
    // again), so that a restart on this sheet finishes with the whole sheet's drawing.
    if matches!(end, End::Canceled | End::Retry { robot: Robot::Fine, .. }) {
        keep_partial_drawing(state, robot_id, &job).await;
    }
    let m = &state.metrics;
    let max = state.config.max_draw_attempts;
    let (label, result) = match end {
        End::Done { strokes } => {
            let mut png = fetch_drawing(state, robot_id, &job.id).await;
            if let Some(new) = &png {
                png = Some(with_earlier_drawing(state, &job, new).await);
            }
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
        End::Retry { code, reason, attempt, robot } => {
            if robot == Robot::Lost {
                // An arm cut off by the network draws on until its agent notices the call is
                // gone; the job waits that long before another arm starts it.
                state.draws.hold(&job.id, std::time::Instant::now() + LOST_ARM_STOPS_WITHIN);
                if state.fleet.record_failure(robot_id, &reason) {
                    tracing::warn!(robot = %robot_id, %reason, "robot lost; unhealthy until it answers again");
                }
            }
            let retry = DrawRetry { robot_id, code, reason: &reason, max_attempts: max, attempt };
            let r = state.store.requeue_drawing(&lease, &retry).await;
            if let Ok(outcome) = &r {
                tracing::warn!(?outcome, %code, %reason, "drawing did not finish");
            }
            ("interrupted", r.map(|_| ()))
        }
        End::Refused { code, reason } => {
            tracing::warn!(%code, %reason, "robot refused the plan");
            ("refused", state.store.fail(&lease, code.as_str(), &reason).await.map(|_| ()))
        }
        End::Canceled => ("canceled", Ok(())),
        End::Shutdown => {
            let retry = DrawRetry {
                robot_id,
                code: ErrorCode::Interrupted,
                reason: "the service restarted",
                max_attempts: max,
                attempt: Attempt::Free,
            };
            let r = state.store.requeue_drawing(&lease, &retry).await;
            ("shutdown", r.map(|_| ()))
        }
    };
    m.drawings.get_or_create(&OutcomeLabel { outcome: label.into() }).inc();
    if let Err(e) = result {
        tracing::error!(error = %e, "recording the drawing's end failed; the lease sweep will retry");
    }
}

/// Tells the operator, once per job, when no robot in the fleet (busy or not) has a canvas
/// that holds the job's drawing: it would wait in `ready` for ever without a word.
async fn no_robot_fits(
    state: &WorkerState,
    job_id: &str,
    (w, h): (f64, f64),
    fits: &(dyn Fn(&crate::fleet::CanvasView) -> bool + Sync),
) {
    let views = state.fleet.views();
    let some_fits = views.iter().any(|v| v.canvas.as_ref().is_none_or(fits));
    if some_fits || !state.draws.first_unfit(job_id) {
        return;
    }
    let known: Vec<String> = views
        .iter()
        .filter_map(|v| v.canvas.as_ref().map(|c| (v, c)))
        .map(|(v, c)| format!("{} {:.0} × {:.0} mm", v.id, c.width_mm, c.height_mm))
        .collect();
    let detail = format!(
        "no robot's canvas holds this {w:.0} × {h:.0} mm drawing ({}); it waits for one that \
         does (the service's --canvas, or a robot with a larger board)",
        known.join(", ")
    );
    tracing::warn!(job_id, %detail, "job fits no robot");
    if let Err(e) = state.store.add_event(job_id, "no_robot_fits", None, Some(&detail)).await {
        tracing::warn!(job_id, error = %e, "recording that no robot fits failed");
    }
}

/// `new` over what the sheet already held when this drawing continued an earlier one: the
/// agent renders only the strokes it drew since the restart.
async fn with_earlier_drawing(state: &WorkerState, job: &JobRow, new: &[u8]) -> Vec<u8> {
    if job.first_stroke == 0 {
        return new.to_vec();
    }
    match state.store.artifact(&job.id, kind::DRAWING).await {
        Ok(Some((_, old))) => overlay_drawings(&old, new),
        Ok(None) => new.to_vec(),
        Err(e) => {
            tracing::warn!(error = %e, "reading the earlier partial drawing failed");
            new.to_vec()
        }
    }
}

/// Stores what the agent drew of an unfinished drawing as the job's drawing. The robot
/// answered a moment ago, so it is asked again only while the arm is still coming to its
/// controlled stop (the agent hands out a drawing once it has ended), for a few seconds.
async fn keep_partial_drawing(state: &WorkerState, robot_id: &str, job: &JobRow) {
    let Some(client) = state.fleet.client(robot_id) else { return };
    let until = Instant::now() + PARTIAL_DRAWING_WAIT;
    let png = loop {
        match client.get_drawing(&job.id).await {
            Ok(d) if !d.png.is_empty() => break d.png,
            Ok(_) => return,
            Err(e)
                if e.status().is_some_and(|s| s.code() == tonic::Code::FailedPrecondition)
                    && Instant::now() < until =>
            {
                tokio::time::sleep(Duration::from_millis(250)).await;
            }
            Err(e) => {
                tracing::debug!(error = %e, "no partial drawing from the robot");
                return;
            }
        }
    };
    if let Err(why) = crate::fleet::check_drawing_png(&png) {
        tracing::warn!(why = %why, "robot returned something that is not a drawing");
        return;
    }
    let png = with_earlier_drawing(state, job, &png).await;
    match state.store.put_artifact(&job.id, kind::DRAWING, "image/png", &png).await {
        Ok(()) => tracing::info!("partial drawing kept"),
        Err(e) => tracing::warn!(error = %e, "storing the partial drawing failed"),
    }
}

/// The darker of two drawings of one sheet, pixel by pixel (`new` when they do not match).
fn overlay_drawings(old: &[u8], new: &[u8]) -> Vec<u8> {
    let decode = |b: &[u8]| {
        crate::fleet::check_drawing_png(b).ok()?;
        image::load_from_memory_with_format(b, image::ImageFormat::Png).ok().map(|i| i.to_luma8())
    };
    let (Some(a), Some(mut b)) = (decode(old), decode(new)) else { return new.to_vec() };
    if a.dimensions() != b.dimensions() {
        return new.to_vec();
    }
    for (pb, pa) in b.pixels_mut().zip(a.pixels()) {
        pb[0] = pb[0].min(pa[0]);
    }
    let mut out = Vec::new();
    match b.write_to(&mut std::io::Cursor::new(&mut out), image::ImageFormat::Png) {
        Ok(()) => out,
        Err(_) => new.to_vec(),
    }
}

async fn fetch_drawing(state: &WorkerState, robot_id: &str, job_id: &str) -> Option<Vec<u8>> {
    let client = state.fleet.client(robot_id)?;
    for attempt in 0..3 {
        match client.get_drawing(job_id).await {
            Ok(d) if !d.png.is_empty() => match crate::fleet::check_drawing_png(&d.png) {
                Ok(_) => return Some(d.png),
                Err(why) => {
                    // Not retried: the agent answered, and what it answered is not a drawing.
                    tracing::warn!(why = %why, "robot returned something that is not a drawing");
                    return None;
                }
            },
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
            code: ErrorCode::PlanRejected,
            reason: format!("The robot refused the plan: {e}"),
        },
        Some(Code::OutOfRange) => End::Retry {
            code: ErrorCode::PlanOutOfReach,
            reason: format!("The plan does not fit this robot's workspace: {e}"),
            attempt: Attempt::Counts,
            robot: Robot::Fine,
        },
        Some(Code::FailedPrecondition) => End::Retry {
            code: ErrorCode::RobotBusy,
            reason: format!("The robot was busy: {e}"),
            attempt: Attempt::Free,
            robot: Robot::Fine,
        },
        // The agent accepted a newer lease holder's token: this instance lost the robot.
        Some(Code::Aborted)
            if e.status().is_some_and(|s| s.message().contains("fencing token")) =>
        {
            End::Retry {
                code: ErrorCode::RobotBusy,
                reason: format!("Another service instance drives this robot now: {e}"),
                attempt: Attempt::Free,
                robot: Robot::Fine,
            }
        }
        Some(Code::Unauthenticated | Code::PermissionDenied) => End::Retry {
            code: ErrorCode::RobotAuth,
            reason: format!("The robot refused our token: {e}"),
            attempt: Attempt::Free,
            robot: Robot::Lost,
        },
        _ => End::Retry {
            code: ErrorCode::RobotLost,
            reason: format!("Lost contact with the robot: {e}"),
            attempt: Attempt::Counts,
            robot: Robot::Lost,
        },
    }
}

async fn follow(
    state: &WorkerState,
    job: &JobRow,
    lease: &Lease,
    robot_id: &str,
    fence: u64,
    stop: &CancellationToken,
) -> End {
    let Some(client) = state.fleet.client(robot_id) else {
        return End::Retry {
            code: ErrorCode::RobotRemoved,
            reason: "the robot was removed".into(),
            attempt: Attempt::Free,
            robot: Robot::Fine,
        };
    };
    let plan = match state.store.artifact(&job.id, kind::PLAN_JSON).await {
        Ok(Some((_, bytes))) => bytes,
        Ok(None) => {
            return End::Refused {
                code: ErrorCode::InputMissing,
                reason: "The plan of this job is gone.".into(),
            };
        }
        Err(e) => {
            return End::Retry {
                code: ErrorCode::Internal,
                reason: e.to_string(),
                attempt: Attempt::Free,
                robot: Robot::Fine,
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
                code: ErrorCode::Internal,
                reason: format!("stored plan unreadable: {e}"),
            };
        }
    };
    let expected = plan.strokes.len() as i64;
    let first = job.first_stroke.clamp(0, (expected - 1).max(0));
    let req = DrawRequest {
        job_id: job.id.clone(),
        plan: Some((&plan).into()),
        pen: None,
        first_stroke: first as u32,
        fence_token: fence,
    };
    // The agent plans the whole drawing before answering: allow it the stall budget.
    let mut stream = tokio::select! {
        r = client.draw(req, state.config.draw_stall_timeout) => match r {
            Ok(s) => s,
            Err(e) => return classify(&e),
        },
        _ = stop.cancelled() => return stopped(state, client.as_ref(), job, stop).await,
    };
    tracing::info!(attempt = job.attempts, "drawing started");
    let mut done: i64 = first;
    let mut total: Option<i64> = None;
    let mut last_write = Instant::now();
    // While the arm holds for a pause nothing arrives until the agent's own pause limit, and
    // while it moves to the start nothing arrives until the move is over.
    let mut stall = state.config.draw_stall_timeout;
    let mut approaching = false;
    let mut planned_s: Option<f64> = None;
    loop {
        let msg = tokio::select! {
            _ = stop.cancelled() => return stopped(state, client.as_ref(), job, stop).await,
            m = tokio::time::timeout(stall, stream.next()) => m,
        };
        let event = match msg {
            Err(_) => {
                if let Err(e) = client.abort(&job.id, "no progress from the robot").await {
                    tracing::warn!(error = %e, "could not tell the stalled robot to stop");
                }
                return End::Retry {
                    code: ErrorCode::RobotStalled,
                    reason: format!("The robot sent nothing for {stall:?}"),
                    attempt: Attempt::Counts,
                    robot: Robot::Lost,
                };
            }
            Ok(Some(Err(status))) => {
                stop_detached(client.as_ref(), job, fence).await;
                return classify(&AgentError::Status(status));
            }
            Ok(None) => {
                stop_detached(client.as_ref(), job, fence).await;
                return End::Retry {
                    code: ErrorCode::RobotLost,
                    reason: "The robot closed the drawing stream without finishing".into(),
                    attempt: Attempt::Counts,
                    robot: Robot::Lost,
                };
            }
            Ok(Some(Ok(ev))) => ev,
        };
        match event.event {
            Some(draw_event::Event::Planned(p)) => {
                if i64::from(p.strokes_total) != expected
                    || i64::from(p.first_stroke) != first
                    || !(p.estimated_duration_s.is_finite() && p.estimated_duration_s >= 0.0)
                    || !(p.ik_ms.is_finite() && p.ik_ms >= 0.0)
                {
                    let _ = client.abort(&job.id, "impossible progress").await;
                    return impossible(format!(
                        "planned {} strokes of {expected}, {} s",
                        p.strokes_total, p.estimated_duration_s
                    ));
                }
                total = Some(p.strokes_total as i64);
                planned_s = Some(p.estimated_duration_s);
                tracing::info!(
                    strokes = p.strokes_total,
                    estimated_s = p.estimated_duration_s,
                    ik_ms = p.ik_ms,
                    "robot planned the drawing"
                );
                state.metrics.observe_stage("ik", p.ik_ms);
                if let Err(e) = state
                    .store
                    .draw_progress(lease, first, total, Some(p.estimated_duration_s), Some(p.ik_ms))
                    .await
                {
                    // Progress is informational: the drawing goes on, the next write retries.
                    tracing::warn!(error = %e, "recording the robot's plan failed");
                }
                last_write = Instant::now();
            }
            Some(draw_event::Event::Approaching(a)) => {
                if !(a.duration_s.is_finite() && a.duration_s >= 0.0) {
                    let _ = client.abort(&job.id, "impossible progress").await;
                    return impossible(format!("approaching for {} s", a.duration_s));
                }
                let approach_s = a.duration_s.min(MAX_APPROACH_S);
                approaching = true;
                stall = state.config.draw_stall_timeout + Duration::from_secs_f64(approach_s);
                tracing::info!(
                    approach_s,
                    gap_rad = a.gap_rad,
                    "the arm moves to the drawing's start"
                );
                // The estimate's clock starts again now, with the move counted.
                let est = planned_s.map(|p| p + approach_s);
                if let Err(e) = state.store.draw_progress(lease, done, total, est, None).await {
                    tracing::warn!(error = %e, "recording the move to the start failed");
                }
                last_write = Instant::now();
            }
            Some(draw_event::Event::StrokeStarted(_)) if std::mem::take(&mut approaching) => {
                stall = state.config.draw_stall_timeout;
            }
            Some(draw_event::Event::StrokeStarted(_)) => {}
            Some(draw_event::Event::Paused(p)) => {
                if i64::from(p.stroke_index) >= expected {
                    let _ = client.abort(&job.id, "impossible progress").await;
                    return impossible(format!(
                        "paused at stroke {} of {expected}",
                        p.stroke_index
                    ));
                }
                let limit = if p.max_pause_s.is_finite() {
                    p.max_pause_s.clamp(0.0, 86_400.0)
                } else {
                    86_400.0
                };
                stall = state.config.draw_stall_timeout + Duration::from_secs_f64(limit);
                tracing::info!(stroke = p.stroke_index, "drawing paused; the arm holds");
                done = i64::from(p.stroke_index);
                let detail = format!("at stroke {}", p.stroke_index);
                if let Err(e) = state.store.set_paused(&job.id, Some(done), &detail).await {
                    tracing::warn!(error = %e, "recording the pause failed");
                }
            }
            Some(draw_event::Event::Resumed(r)) => {
                stall = state.config.draw_stall_timeout;
                tracing::info!(stroke = r.stroke_index, paused_s = r.paused_s, "drawing resumed");
                let detail = format!("from stroke {} after {:.0} s", r.stroke_index, r.paused_s);
                if let Err(e) = state.store.set_paused(&job.id, None, &detail).await {
                    tracing::warn!(error = %e, "recording the resume failed");
                }
            }
            Some(draw_event::Event::StrokeFinished(f)) => {
                if std::mem::take(&mut approaching) {
                    stall = state.config.draw_stall_timeout;
                }
                if i64::from(f.index) >= expected || i64::from(f.total) != expected {
                    let _ = client.abort(&job.id, "impossible progress").await;
                    return impossible(format!("stroke {}/{} of {expected}", f.index, f.total));
                }
                done = done.max(f.index as i64 + 1);
                if total.is_none() {
                    total = Some(f.total as i64);
                }
                // Progress is for people watching a phone: a few writes a second are plenty.
                if last_write.elapsed() >= Duration::from_millis(200) {
                    if let Err(e) = state.store.draw_progress(lease, done, total, None, None).await
                    {
                        tracing::warn!(error = %e, done, "recording drawing progress failed");
                    }
                    last_write = Instant::now();
                }
            }
            Some(draw_event::Event::Done(d)) => {
                if i64::from(d.strokes_done) > expected {
                    return impossible(format!("done {} of {expected}", d.strokes_done));
                }
                return End::Done { strokes: (d.strokes_done as i64).max(done) };
            }
            Some(draw_event::Event::Aborted(a)) => {
                if stop.is_cancelled() {
                    return End::Canceled;
                }
                return End::Retry {
                    code: ErrorCode::DrawingAborted,
                    reason: format!("The robot aborted the drawing: {}", a.reason),
                    attempt: Attempt::Counts,
                    robot: Robot::Fine,
                };
            }
            Some(draw_event::Event::Failed(f)) => {
                return End::Retry {
                    code: ErrorCode::RobotFailed,
                    reason: format!("The robot failed ({}): {}", f.code, f.message),
                    attempt: Attempt::Counts,
                    robot: Robot::Fine,
                };
            }
            None => {}
        }
    }
}

/// A fenced drawing outlives its Draw stream on the agent (for adoption after this instance
/// dies); this instance is alive and requeues the job, so the arm is told to stop first.
async fn stop_detached(client: &dyn Agent, job: &JobRow, fence: u64) {
    if fence > 0
        && let Err(e) = client.abort(&job.id, "the drawing stream was lost").await
    {
        tracing::warn!(error = %e, "could not tell the robot to stop after losing the stream");
    }
}

/// The drawing task was told to stop: by a cancel (the job is already `canceled`) or by
/// shutdown. Either way the arm is stopped before the robot is handed back.
async fn stopped(
    state: &WorkerState,
    client: &dyn Agent,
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
