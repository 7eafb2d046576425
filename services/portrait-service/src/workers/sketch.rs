//! Sketch workers: claim `queued` jobs, turn the face crop into a sketch, many in flight.

use std::sync::Arc;
use std::time::{Duration, Instant};

use tokio::sync::Semaphore;
use tokio_util::task::TaskTracker;
use tracing::Instrument;

use crate::app::AppState;
use crate::metrics::SketchLabel;
use crate::store::{JobRow, JobState, Lease, SketchResult, kind};

/// Claims and runs one sketch job to its end; false when the queue was empty.
pub async fn sketch_once(state: &AppState) -> anyhow::Result<bool> {
    let owner = state.lease_owner("sketch");
    match state.store.claim(JobState::Queued, JobState::Sketching, &owner, state.lease_ms()).await?
    {
        Some(job) => {
            run(state, job, owner).await;
            Ok(true)
        }
        None => Ok(false),
    }
}

pub(super) async fn sketch_loop(state: AppState, tracker: TaskTracker) {
    let permits = Arc::new(Semaphore::new(state.config.sketch_concurrency.max(1)));
    loop {
        let permit = tokio::select! {
            _ = state.shutdown.cancelled() => return,
            p = permits.clone().acquire_owned() => match p { Ok(p) => p, Err(_) => return },
        };
        let owner = state.lease_owner("sketch");
        let claimed = state
            .store
            .claim(JobState::Queued, JobState::Sketching, &owner, state.lease_ms())
            .await;
        match claimed {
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
                    _ = state.wake.sketch.notified() => {}
                    _ = tokio::time::sleep(Duration::from_millis(500)) => {}
                }
            }
            Err(e) => {
                drop(permit);
                tracing::error!(error = %e, "claiming a sketch job failed");
                tokio::time::sleep(Duration::from_secs(1)).await;
            }
        }
    }
}

async fn run(state: &AppState, job: JobRow, owner: String) {
    let lease = Lease { job_id: job.id.clone(), owner };
    let span = tracing::info_span!("job", job_id = %job.id, stage = "sketch");
    async {
        let work = sketch_job(state, &lease);
        let outcome = tokio::select! {
            r = work => Some(r),
            _ = super::keep_lease(state, &lease) => None,
        };
        match outcome {
            None => tracing::info!("lease lost (canceled or expired); sketch abandoned"),
            Some(Ok(())) => {}
            Some(Err(e)) => {
                tracing::warn!(code = %e.code, message = %e.message, "sketch failed");
                if let Err(err) = state.store.fail(&lease, &e.code, &e.message).await {
                    tracing::error!(error = %err, "recording the failure failed");
                }
            }
        }
    }
    .instrument(span)
    .await
}

async fn sketch_job(state: &AppState, lease: &Lease) -> Result<(), super::stages::StageError> {
    use super::stages::StageError;
    let internal = |e: &dyn std::fmt::Display| StageError::new("internal", format!("{e}"));
    let face = state
        .store
        .artifact(&lease.job_id, kind::FACE)
        .await
        .map_err(|e| internal(&e))?
        .ok_or_else(|| StageError::new("input_missing", "The face crop of this job is gone."))?;
    let gray = image::load_from_memory(&face.1).map_err(|e| internal(&e))?.to_luma8();
    let t = Instant::now();
    let sketch = state.stages.sketch.sketch(&gray).await?;
    let sketch_ms = t.elapsed().as_secs_f64() * 1000.0;
    let m = &state.metrics;
    m.observe_stage("sketch", sketch_ms);
    let outcome = if sketch.fallback_reason.is_some() { "fallback" } else { "ok" };
    m.sketches
        .get_or_create(&SketchLabel { backend: sketch.backend.clone(), outcome: outcome.into() })
        .inc();
    let png = tokio::task::spawn_blocking(move || {
        let mut png = Vec::new();
        sketch
            .image
            .write_to(&mut std::io::Cursor::new(&mut png), image::ImageFormat::Png)
            .map(|_| (png, sketch))
    })
    .await
    .map_err(|e| internal(&e))?
    .map_err(|e| internal(&e))?;
    let (png, sketch) = png;
    let result = SketchResult {
        png,
        sketch_ms,
        backend: sketch.backend.clone(),
        fallback_reason: sketch.fallback_reason.clone(),
        delete_inputs: state.config.photo_retention.is_zero(),
    };
    if state.store.sketch_done(lease, &result).await.map_err(|e| internal(&e))? {
        tracing::info!(sketch_ms, backend = %sketch.backend, fallback = ?sketch.fallback_reason, "sketched");
        state.wake.plan.notify_one();
    } else {
        tracing::info!("lease lost before the sketch was stored (canceled?)");
    }
    Ok(())
}
