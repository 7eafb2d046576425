//! Recovery: sweep expired leases, reconcile drawings nobody follows any more, purge photos.
//!
//! A `drawing` job without a lease was being drawn by a process that died (or lost its
//! lease). Its robot may still be moving, or may have finished. We ask the agent: if it is
//! still on this job we abort it (the watchdog has usually stopped it already, as the
//! stream dropped), if it finished we keep the drawing and mark the job done, otherwise the
//! job goes back to `ready` for a fresh sheet, or fails after the attempt limit. The robot is
//! only handed new work after a later health check sees it idle, so a job is never drawn on
//! two arms at once.

use std::time::Duration;

use tokio_util::task::TaskTracker;
use tracing::Instrument;

use crate::app::AppState;
use crate::fleet::AgentState;
use crate::store::{JobRow, Lease, now_ms};

/// One sweep: expired leases back to the queue, retention purge. Returns leases swept.
pub async fn sweep_once(state: &AppState) -> anyhow::Result<u64> {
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
    Ok(n)
}

/// Reconciles every orphaned drawing; returns how many were handled.
pub async fn reconcile_orphans(state: &AppState) -> anyhow::Result<usize> {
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

async fn reconcile(state: &AppState, job: &JobRow, lease: &Lease) -> anyhow::Result<()> {
    let max = state.config.max_draw_attempts;
    let robot_id = job.robot_id.clone().unwrap_or_default();
    let Some(client) = state.fleet.client(&robot_id) else {
        state
            .store
            .requeue_drawing(
                lease,
                &robot_id,
                "robot_removed",
                "its robot is no longer registered",
                max,
                true,
            )
            .await?;
        return Ok(());
    };
    match client.info().await {
        Ok(info)
            if info.current_job.as_deref() == Some(&job.id) && info.state == AgentState::Busy =>
        {
            tracing::warn!(robot = %robot_id, "robot still drawing an orphaned job; aborting it");
            let _ =
                client.abort(&job.id, "service restarted; the job goes back to the queue").await;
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
                    &robot_id,
                    "interrupted",
                    "the service restarted mid-drawing",
                    max,
                    true,
                )
                .await?;
        }
        Ok(_) => {
            // Not drawing it (any more): it may have finished while we were away.
            match client.get_drawing(&job.id).await {
                Ok(d) if d.complete && !d.png.is_empty() => {
                    let total = job.strokes_total;
                    if state.store.draw_done(lease, total, Some(&d.png), &robot_id).await? {
                        tracing::info!(robot = %robot_id, "orphaned drawing had finished; job done");
                    }
                }
                _ => {
                    state
                        .store
                        .requeue_drawing(
                            lease,
                            &robot_id,
                            "interrupted",
                            "the drawing was interrupted by a service restart",
                            max,
                            true,
                        )
                        .await?;
                }
            }
        }
        Err(e) => {
            state.fleet.record_failure(&robot_id, &e.to_string());
            state
                .store
                .requeue_drawing(
                    lease,
                    &robot_id,
                    "robot_lost",
                    &format!("Lost contact with the robot: {e}"),
                    max,
                    true,
                )
                .await?;
        }
    }
    state.wake.dispatch.notify_one();
    Ok(())
}

pub(super) async fn recover_loop(state: AppState, _tracker: TaskTracker) {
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
