//! Recovery: sweep expired leases, reconcile drawings nobody follows any more, purge photos
//! and expired artifacts.
//!
//! A `drawing` job without a lease was being drawn by a process that died (or lost its
//! lease). Its robot may still be moving, or may have finished. We ask the agent: if it is
//! still on this job we abort it (the watchdog has usually stopped it already, as the
//! stream dropped), if it finished we keep the drawing and mark the job done, otherwise the
//! job goes back to `ready` for a fresh sheet, or fails after the attempt limit. The robot is
//! only handed new work after a later health check sees it idle, so a job is never drawn on
//! two arms at once.
//!
//! When instances share the database, the robot may still be drawing for an instance that
//! died (a fenced Draw outlives its caller on the agent): the surviving instance that took
//! the robot's lease *adopts* the drawing instead of aborting it, after raising the agent's
//! fencing token to its own. It holds the job's
//! lease while the agent draws on, then keeps the finished drawing, so the sheet is not
//! started again. An orphan whose robot another live instance drives is left to that one.
//! If that robot does not answer, it may still be drawing (a partition, not a dead arm): the
//! job waits for it, as long as the drawing could take, before it goes back to the queue.
//! Following an adopted drawing runs beside the sweeps, which must not stop meanwhile.

use std::sync::Arc;
use std::time::Duration;

use tokio_util::sync::CancellationToken;
use tracing::Instrument;

use super::WorkerState;
use crate::fleet::{Agent, AgentState};
use crate::model::{Attempt, ErrorCode, now_ms};
use crate::store::{DrawRetry, JobRow, Lease};

/// One sweep: expired leases back to the queue, retention purge. Returns leases swept.
pub async fn sweep_once(state: &WorkerState) -> anyhow::Result<u64> {
    let swept = state.store.sweep_leases(false).await?;
    let n = swept.sketching + swept.planning + swept.drawing;
    if n > 0 {
        tracing::warn!(?swept, "expired leases returned to the queue");
        state.wake.sketch.notify_one();
        state.wake.plan.notify_one();
    }
    let cutoff = now_ms() - state.config.photo_retention.as_millis() as i64;
    let purged = state.store.purge_inputs(cutoff).await?;
    if purged > 0 {
        tracing::info!(artifacts = purged, "photos and face crops deleted (retention)");
    }
    if let Some(keep) = state.config.artifact_retention {
        let cutoff = now_ms() - keep.as_millis().min(i64::MAX as u128) as i64;
        let expired = state.store.expire_artifacts(cutoff).await?;
        if expired > 0 {
            tracing::info!(jobs = expired, "sketches, plans and drawings deleted (expiry)");
        }
    }
    Ok(n)
}

/// Reconciles every orphaned drawing; returns how many were handled.
pub async fn reconcile_orphans(state: &WorkerState) -> anyhow::Result<usize> {
    let mut n = 0;
    while let Some(job) =
        state.store.claim_orphan_drawing(&state.lease_owner("recover"), state.lease_ms()).await?
    {
        let lease =
            Lease { job_id: job.id.clone(), owner: job.lease_owner.clone().unwrap_or_default() };
        let span = tracing::info_span!("job", job_id = %job.id, stage = "recover");
        reconcile(state, &job, &lease).instrument(span).await?;
        n += 1;
    }
    Ok(n)
}

async fn reconcile(state: &WorkerState, job: &JobRow, lease: &Lease) -> anyhow::Result<()> {
    let max = state.config.max_draw_attempts;
    let robot_id = job.robot_id.clone().unwrap_or_default();
    let Some(client) = state.fleet.client(&robot_id) else {
        state
            .store
            .requeue_drawing(
                lease,
                &DrawRetry {
                    robot_id: &robot_id,
                    code: ErrorCode::RobotRemoved,
                    reason: "its robot is no longer registered",
                    max_attempts: max,
                    attempt: Attempt::Counts,
                },
            )
            .await?;
        return Ok(());
    };
    // On a shared fleet this instance holds the robot's lease (see `claim_orphan_drawing`):
    // its token goes first, so the dead driver can start nothing once it is adopted.
    match client.info_fenced(state.fleet.fence(&robot_id)).await {
        Ok(info)
            if info.current_job.as_deref() == Some(&job.id) && info.state == AgentState::Busy =>
        {
            if state.store.is_shared() {
                state
                    .store
                    .add_event(
                        &job.id,
                        "adopted",
                        Some(&robot_id),
                        Some(&format!("by {}", state.instance)),
                    )
                    .await?;
                tracing::warn!(robot = %robot_id, "robot still drawing an orphaned job; adopting it");
                let deadline = tokio::time::Instant::now() + drawing_bound(state, job);
                follow(state, job, lease, &robot_id, client, deadline);
                return Ok(());
            }
            tracing::warn!(robot = %robot_id, "robot still drawing an orphaned job; aborting it");
            if let Err(e) =
                client.abort(&job.id, "service restarted; the job goes back to the queue").await
            {
                tracing::warn!(error = %e, "could not tell the robot to stop");
            }
            // Give the arm a moment to stop before anyone else looks at it.
            for _ in 0..50 {
                match client.info().await {
                    Ok(i) if i.state != AgentState::Busy => break,
                    _ => tokio::time::sleep(Duration::from_millis(100)).await,
                }
            }
            state
                .store
                .requeue_drawing(
                    lease,
                    &DrawRetry {
                        robot_id: &robot_id,
                        code: ErrorCode::Interrupted,
                        reason: "the service restarted mid-drawing",
                        max_attempts: max,
                        attempt: Attempt::Counts,
                    },
                )
                .await?;
        }
        Ok(_) => {
            // Not drawing it (any more): it may have finished while we were away.
            finish_orphan(state, job, lease, &robot_id, client.as_ref()).await?;
        }
        Err(e) if state.store.is_shared() && still_drawing_by(state, job).is_some() => {
            // A fenced drawing goes on without its caller: requeueing it now could draw the
            // plan a second time while the unreachable arm finishes the first.
            state.fleet.record_failure(&robot_id, &e.to_string());
            let detail = crate::model::clean_text(&e.to_string(), crate::model::MAX_FOREIGN_TEXT);
            state
                .store
                .add_event(&job.id, "waiting_for_robot", Some(&robot_id), Some(&detail))
                .await?;
            tracing::warn!(robot = %robot_id, error = %e, "robot unreachable while it may still be drawing an orphaned job; waiting for it");
            let deadline = still_drawing_by(state, job).unwrap_or_else(tokio::time::Instant::now);
            follow(state, job, lease, &robot_id, client, deadline);
            return Ok(());
        }
        Err(e) => {
            state.fleet.record_failure(&robot_id, &e.to_string());
            state
                .store
                .requeue_drawing(
                    lease,
                    &DrawRetry {
                        robot_id: &robot_id,
                        code: ErrorCode::RobotLost,
                        reason: &crate::model::clean_text(
                            &format!("Lost contact with the robot: {e}"),
                            crate::model::MAX_FOREIGN_TEXT,
                        ),
                        max_attempts: max,
                        attempt: Attempt::Counts,
                    },
                )
                .await?;
        }
    }
    state.wake.dispatch.notify_one();
    Ok(())
}

/// How long an orphaned drawing can go on: as long as the drawing takes, twice over, plus
/// the stall budget. An agent still busy on the job beyond that is stopped, as a stalled
/// drawing would be.
fn drawing_bound(state: &WorkerState, job: &JobRow) -> Duration {
    let expected = job.estimated_draw_s.filter(|s| s.is_finite() && *s > 0.0).unwrap_or(600.0);
    Duration::from_secs_f64(expected.min(24.0 * 3600.0) * 2.0) + state.config.draw_stall_timeout
}

/// When the orphan's drawing, begun at `draw_started_at`, may still be going on: the end of
/// [`drawing_bound`] from its start, or `None` when it has passed or motion never began.
fn still_drawing_by(state: &WorkerState, job: &JobRow) -> Option<tokio::time::Instant> {
    let started = job.draw_started_at?;
    let end_ms = started.saturating_add(drawing_bound(state, job).as_millis() as i64);
    let left = end_ms - now_ms();
    (left > 0).then(|| tokio::time::Instant::now() + Duration::from_millis(left as u64))
}

/// Follows an orphan the robot is (or may be) still drawing, on a task of its own: holds the
/// job's lease until the agent answers and is no longer drawing it, then records how it ended.
/// Past `deadline` the agent is told to stop and the job goes back to the queue.
fn follow(
    state: &WorkerState,
    job: &JobRow,
    lease: &Lease,
    robot_id: &str,
    client: Arc<dyn Agent>,
    deadline: tokio::time::Instant,
) {
    let (state, job, lease, robot_id) =
        (state.clone(), job.clone(), lease.clone(), robot_id.to_string());
    let span = tracing::Span::current();
    tokio::spawn(
        async move {
            if let Err(e) = follow_until(&state, &job, &lease, &robot_id, client, deadline).await {
                tracing::error!(error = %e, "following an orphaned drawing failed");
            }
        }
        .instrument(span),
    );
}

async fn follow_until(
    state: &WorkerState,
    job: &JobRow,
    lease: &Lease,
    robot_id: &str,
    client: Arc<dyn Agent>,
    deadline: tokio::time::Instant,
) -> anyhow::Result<()> {
    let watch = async {
        loop {
            match client.info().await {
                Ok(i)
                    if i.state == AgentState::Busy && i.current_job.as_deref() == Some(&job.id) => {
                }
                Ok(_) => return true,
                // A missed answer is no end: asking for the drawing now would requeue a job
                // the arm may still be drawing (the deadline still applies).
                Err(e) => tracing::debug!(error = %e, "orphaned drawing: robot did not answer"),
            }
            if tokio::time::Instant::now() >= deadline {
                return false;
            }
            tokio::time::sleep(Duration::from_millis(300)).await;
        }
    };
    let ended = tokio::select! {
        ended = watch => Some(ended),
        _ = super::keep_lease(state, lease) => None,
        _ = state.shutdown.cancelled() => {
            tracing::info!("shutting down: the orphaned drawing's lease is left to expire");
            return Ok(());
        }
    };
    match ended {
        None => {
            tracing::info!("orphaned drawing's lease lost (canceled); leaving it");
            return Ok(());
        }
        Some(false) => {
            let _ = client.abort(&job.id, "no end of the orphaned drawing in sight").await;
        }
        Some(true) => {}
    }
    finish_orphan(state, job, lease, robot_id, client.as_ref()).await?;
    state.wake.dispatch.notify_one();
    Ok(())
}

/// An orphan its robot is not drawing (any more): done when the agent has its finished
/// drawing, else back to the queue.
async fn finish_orphan(
    state: &WorkerState,
    job: &JobRow,
    lease: &Lease,
    robot_id: &str,
    client: &dyn crate::fleet::Agent,
) -> anyhow::Result<()> {
    match client.get_drawing(&job.id).await {
        Ok(d)
            if d.complete
                && !d.png.is_empty()
                && crate::fleet::check_drawing_png(&d.png).is_ok() =>
        {
            let total = job.strokes_total;
            if state.store.draw_done(lease, total, Some(&d.png), robot_id).await? {
                tracing::info!(robot = %robot_id, "orphaned drawing had finished; job done");
            }
        }
        _ => {
            state
                .store
                .requeue_drawing(
                    lease,
                    &DrawRetry {
                        robot_id,
                        code: ErrorCode::Interrupted,
                        reason: "the drawing was interrupted by a service restart",
                        max_attempts: state.config.max_draw_attempts,
                        attempt: Attempt::Counts,
                    },
                )
                .await?;
        }
    }
    Ok(())
}

/// Sweeps and reconciles every `sweep_interval`; `first_pass` is cancelled once the first
/// round has ended (well or not), which the dispatcher waits for.
pub(super) async fn recover_loop(state: WorkerState, first_pass: CancellationToken) {
    loop {
        if let Err(e) = sweep_once(&state).await {
            tracing::error!(error = %e, "lease sweep failed");
        }
        if let Err(e) = reconcile_orphans(&state).await {
            tracing::error!(error = %e, "reconciling orphaned drawings failed");
        }
        first_pass.cancel();
        tokio::select! {
            _ = state.shutdown.cancelled() => return,
            _ = tokio::time::sleep(state.config.sweep_interval) => {}
        }
    }
}
