//! Sketch stage: the face crop of a claimed `queued` job → a line sketch (many in flight).

use std::time::Instant;

use super::WorkerState;
use crate::metrics::SketchLabel;
use crate::model::ErrorCode;
use crate::stages::StageError;
use crate::store::{Lease, SketchResult, kind};

pub(super) async fn sketch_job(state: &WorkerState, lease: &Lease) -> Result<(), StageError> {
    let internal = |e: &dyn std::fmt::Display| StageError::internal(e);
    let face = state
        .store
        .artifact(&lease.job_id, kind::FACE)
        .await
        .map_err(|e| internal(&e))?
        .ok_or_else(|| {
            StageError::new(ErrorCode::InputMissing, "The face crop of this job is gone.")
        })?;
    let gray = image::load_from_memory(&face.1).map_err(|e| internal(&e))?.to_luma8();
    let t = Instant::now();
    let sketch = state
        .stages
        .sketch
        .sketch(&gray)
        .await
        .map_err(|e| StageError::new(e.error_code(), e.to_string()))?;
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
