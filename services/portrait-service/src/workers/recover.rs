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

use std::time::Duration;

use tracing::Instrument;

use super::WorkerState;
use crate::fleet::AgentState;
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
                return adopt(state, job, lease, &robot_id, client.as_ref()).await;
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

/// Keeps the drawing of the orphan the robot is still working on: waits (holding the job's
/// lease) until the agent is no longer drawing it, then records how it ended.
async fn adopt(
    state: &WorkerState,
    job: &JobRow,
    lease: &Lease,
    robot_id: &str,
    client: &dyn crate::fleet::Agent,
) -> anyhow::Result<()> {
    tracing::warn!(robot = %robot_id, "robot still drawing an orphaned job; adopting it");
    state
        .store
        .add_event(&job.id, "adopted", Some(robot_id), Some(&format!("by {}", state.instance)))
        .await?;
    // As long as the drawing can take, plus the stall budget: an agent that stays busy on the
    // job beyond that is stopped as a stalled drawing would be.
    let expected = job.estimated_draw_s.filter(|s| s.is_finite() && *s > 0.0).unwrap_or(600.0);
    let bound = Duration::from_secs_f64(expected.min(24.0 * 3600.0) * 2.0)
        + state.config.draw_stall_timeout;
    let started = std::time::Instant::now();
    let watch = async {
        loop {
            match client.info().await {
                Ok(i)
                    if i.state == AgentState::Busy && i.current_job.as_deref() == Some(&job.id) => {
                }
                Ok(_) => return true,
                // A missed answer is no end: asking for the drawing now would requeue a job
                // the arm may still be drawing (the bound still applies).
                Err(e) => tracing::debug!(error = %e, "adopted drawing: robot did not answer"),
            }
            if started.elapsed() > bound {
                return false;
            }
            tokio::time::sleep(Duration::from_millis(300)).await;
        }
    };
    let ended = tokio::select! {
        ended = watch => Some(ended),
        _ = super::keep_lease(state, lease) => None,
    };
    match ended {
        None => {
            tracing::info!("adopted drawing's lease lost (canceled); leaving it");
            return Ok(());
        }
        Some(false) => {
            let _ = client.abort(&job.id, "no end of the adopted drawing in sight").await;
        }
        Some(true) => {}
    }
    finish_orphan(state, job, lease, robot_id, client).await?;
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

pub(super) async fn recover_loop(state: WorkerState) {
    loop {
        if let Err(e) = sweep_once(&state).await {
            tracing::error!(error = %e, "lease sweep failed");
        }
        if let Err(e) = reconcile_orphans(&state).await {
            tracing::error!(error = %e, "reconciling orphaned drawings failed");
        }
        tokio::select! {
            _ = state.shutdown.cancelled() => return,
            _ = tokio::time::sleep(state.config.sweep_interval) => {}
        }
    }
}
