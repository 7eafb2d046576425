//! Planning workers: sketch → strokes → ordered canvas plan, on a CPU pool bounded to the cores.

use std::sync::Arc;
use std::time::Duration;

use tokio::sync::Semaphore;
use tokio_util::task::TaskTracker;
use tracing::Instrument;

use super::stages::StageError;
use crate::app::AppState;
use crate::store::{JobRow, JobState, Lease, PlanResult, kind};

/// Claims and plans one job; false when none was waiting.
pub async fn plan_once(state: &AppState) -> anyhow::Result<bool> {
    let owner = state.lease_owner("plan");
    match state
        .store
        .claim(JobState::Planning, JobState::Planning, &owner, state.lease_ms())
        .await?
    {
        Some(job) => {
            run(state, job, owner).await;
            Ok(true)
        }
        None => Ok(false),
    }
}

pub(super) async fn plan_loop(state: AppState, tracker: TaskTracker) {
    let permits = Arc::new(Semaphore::new(state.config.plan_concurrency.max(1)));
    loop {
        let permit = tokio::select! {
            _ = state.shutdown.cancelled() => return,
            p = permits.clone().acquire_owned() => match p { Ok(p) => p, Err(_) => return },
        };
        let owner = state.lease_owner("plan");
        match state
            .store
            .claim(JobState::Planning, JobState::Planning, &owner, state.lease_ms())
            .await
        {
            Ok(Some(job)) => {
                let st = state.clone();
                tracker.spawn(async move {
                    run(&st, job, owner).await;
                    drop(permit);
                });
            }
            Ok(None) => {
                drop(permit);
                tokio::select! {
                    _ = state.shutdown.cancelled() => return,
                    _ = state.wake.plan.notified() => {}
                    _ = tokio::time::sleep(Duration::from_millis(500)) => {}
                }
            }
            Err(e) => {
                drop(permit);
                tracing::error!(error = %e, "claiming a planning job failed");
                tokio::time::sleep(Duration::from_secs(1)).await;
            }
        }
    }
}

async fn run(state: &AppState, job: JobRow, owner: String) {
    let lease = Lease { job_id: job.id.clone(), owner };
    let span = tracing::info_span!("job", job_id = %job.id, stage = "planning");
    async {
        let outcome = tokio::select! {
            r = plan_job(state, &lease) => Some(r),
            _ = super::keep_lease(state, &lease) => None,
        };
        match outcome {
            None => tracing::info!("lease lost (canceled or expired); plan abandoned"),
            Some(Ok(())) => {}
            Some(Err(e)) => {
                tracing::warn!(code = %e.code, message = %e.message, "planning failed");
                if let Err(err) = state.store.fail(&lease, &e.code, &e.message).await {
                    tracing::error!(error = %err, "recording the failure failed");
                }
            }
        }
    }
    .instrument(span)
    .await
}

async fn plan_job(state: &AppState, lease: &Lease) -> Result<(), StageError> {
    let internal = |e: &dyn std::fmt::Display| StageError::new("internal", format!("{e}"));
    let (_, png) = state
        .store
        .artifact(&lease.job_id, kind::SKETCH)
        .await
        .map_err(|e| internal(&e))?
        .ok_or_else(|| StageError::new("input_missing", "The sketch of this job is gone."))?;
    let stage = state.stages.plan.clone();
    let span = tracing::Span::current();
    let out = tokio::task::spawn_blocking(move || {
        let _g = span.enter();
        let gray = image::load_from_memory(&png).map_err(|e| internal(&e))?.to_luma8();
        let out = stage.plan(&gray)?;
        if out.plan.strokes.is_empty() {
            return Err(StageError::new("empty_sketch", "The sketch has no lines to draw."));
        }
        let json = serde_json::to_string(&out.plan).map_err(|e| internal(&e))?;
        Ok::<_, StageError>((out, json))
    })
    .await
    .map_err(|e| internal(&e))??;
    let (out, plan_json) = out;
    let m = &state.metrics;
    m.observe_stage("strokes", out.strokes_ms);
    m.observe_stage("planning", out.planning_ms);
    let result = PlanResult {
        svg: out.svg,
        plan_json,
        strokes_ms: out.strokes_ms,
        planning_ms: out.planning_ms,
        width_mm: out.plan.canvas.width_mm,
        height_mm: out.plan.canvas.height_mm,
        strokes_total: out.plan.strokes.len() as i64,
    };
    if state.store.plan_done(lease, &result).await.map_err(|e| internal(&e))? {
        tracing::info!(
            strokes = result.strokes_total,
            strokes_ms = result.strokes_ms,
            planning_ms = result.planning_ms,
            "planned"
        );
        state.wake.dispatch.notify_one();
    } else {
        tracing::info!("lease lost before the plan was stored (canceled?)");
    }
    Ok(())
}
