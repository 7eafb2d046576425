//! Planning stage: sketch → strokes → ordered canvas plan, on a CPU pool bounded to the cores.

use super::WorkerState;
use crate::model::ErrorCode;
use crate::stages::StageError;
use crate::store::{Lease, PlanResult, kind};

pub(super) async fn plan_job(state: &WorkerState, lease: &Lease) -> Result<(), StageError> {
    let internal = |e: &dyn std::fmt::Display| StageError::internal(e);
    let (_, png) = state
        .store
        .artifact(&lease.job_id, kind::SKETCH)
        .await
        .map_err(|e| internal(&e))?
        .ok_or_else(|| {
            StageError::new(ErrorCode::InputMissing, "The sketch of this job is gone.")
        })?;
    let stage = state.stages.plan.clone();
    let span = tracing::Span::current();
    let out = tokio::task::spawn_blocking(move || {
        let _g = span.enter();
        let gray = image::load_from_memory(&png).map_err(|e| internal(&e))?.to_luma8();
        let out = stage.plan(&gray)?;
        if out.plan.strokes.is_empty() {
            return Err(StageError::new(
                ErrorCode::EmptySketch,
                "The sketch has no lines to draw.",
            ));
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
