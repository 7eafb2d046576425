//! The job JSON (**contract**, docs/api.md) and a cache of final jobs' rendered JSON.

use std::collections::HashMap;
use std::sync::RwLock;

use bytes::Bytes;
use serde::Serialize;

use crate::model::{ArtifactKind, JobState, now_ms, rfc3339};
use crate::store::JobRow;

#[derive(Debug, Serialize)]
pub struct Timings {
    pub face: Option<f64>,
    pub sketch: Option<f64>,
    pub strokes: Option<f64>,
    pub planning: Option<f64>,
    pub ik: Option<f64>,
}

#[derive(Debug, Serialize)]
pub struct Progress {
    pub strokes_done: i64,
    pub strokes_total: i64,
}

/// A drawing paused by the operator: the arm holds with the pen up.
#[derive(Debug, Serialize)]
pub struct PausedView {
    pub since: String,
    /// The stroke the drawing continues with (0-based).
    pub stroke: i64,
}

#[derive(Debug, Serialize)]
pub struct ErrorView {
    pub code: String,
    pub message: String,
}

#[derive(Debug, Serialize)]
pub struct Links {
    #[serde(rename = "self")]
    pub this: String,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub cancel: Option<String>,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub sketch: Option<String>,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub plan: Option<String>,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub plan_json: Option<String>,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub drawing: Option<String>,
}

#[derive(Debug, Serialize)]
pub struct JobView {
    pub id: String,
    pub state: JobState,
    pub created_at: String,
    pub updated_at: String,
    pub timings_ms: Timings,
    pub robot_id: Option<String>,
    pub progress: Progress,
    /// 1-based place among jobs waiting (queued … ready); null once drawing or final.
    pub queue_position: Option<i64>,
    /// Seconds of drawing left (from the agent's estimate); null when unknown.
    pub eta_s: Option<f64>,
    pub attempts: i64,
    pub sketch_backend: Option<String>,
    pub fallback_reason: Option<String>,
    pub error: Option<ErrorView>,
    /// Set while the drawing is paused; null otherwise.
    pub paused: Option<PausedView>,
    /// The stroke this drawing started from (0, or where an operator restarted it).
    pub first_stroke: i64,
    /// When the sketch, plan and drawing were deleted by the expiry setting; null while kept.
    pub artifacts_expired_at: Option<String>,
    pub links: Links,
}

/// `x` to the nearest `1 / per` (0.1 s, 1 µs): a reader wants 28.8 s, not 28.796999999999997.
fn round_to(x: f64, per: f64) -> f64 {
    (x * per).round() / per
}

fn ms(x: f64) -> f64 {
    round_to(x, 1000.0)
}

/// The JSON of `job`; `queue_position` comes from the store for waiting jobs.
pub fn job_view(job: &JobRow, queue_position: Option<i64>) -> JobView {
    let state = job.state();
    let base = format!("/v1/jobs/{}", job.id);
    let link = |k: ArtifactKind, file: &str| job.has_artifact(k).then(|| format!("{base}/{file}"));
    let paused_at = job.paused_at.filter(|_| state == JobState::Drawing);
    let eta_s = match (state, job.estimated_draw_s, job.draw_started_at) {
        (JobState::Drawing, Some(est), Some(start)) => {
            // The clock stands still while the arm holds.
            let now = paused_at.unwrap_or_else(now_ms);
            Some(round_to((est - (now - start) as f64 / 1000.0).max(0.0), 10.0))
        }
        _ => None,
    };
    let error = match (&job.error_code, &job.error_message) {
        (Some(code), msg) if state == JobState::Failed || state == JobState::Canceled => {
            Some(ErrorView { code: code.clone(), message: msg.clone().unwrap_or_default() })
        }
        _ => None,
    };
    JobView {
        id: job.id.clone(),
        state,
        created_at: rfc3339(job.created_at),
        updated_at: rfc3339(job.updated_at),
        timings_ms: Timings {
            face: job.face_ms.map(ms),
            sketch: job.sketch_ms.map(ms),
            strokes: job.strokes_ms.map(ms),
            planning: job.planning_ms.map(ms),
            ik: job.ik_ms.map(ms),
        },
        robot_id: job.robot_id.clone(),
        progress: Progress { strokes_done: job.strokes_done, strokes_total: job.strokes_total },
        queue_position,
        eta_s,
        attempts: job.attempts,
        sketch_backend: job.sketch_backend.clone(),
        fallback_reason: job.fallback_reason.clone(),
        error,
        paused: paused_at.map(|at| PausedView { since: rfc3339(at), stroke: job.strokes_done }),
        first_stroke: job.first_stroke,
        artifacts_expired_at: job.artifacts_expired_at.map(rfc3339),
        links: Links {
            cancel: (!state.is_final()).then(|| format!("{base}/cancel")),
            sketch: link(ArtifactKind::Sketch, "sketch.png"),
            plan: link(ArtifactKind::PlanSvg, "plan.svg"),
            plan_json: link(ArtifactKind::PlanJson, "plan.json"),
            drawing: link(ArtifactKind::Drawing, "drawing.png"),
            this: base,
        },
    }
}

/// Rendered job JSON keyed by id, valid while the store's generation is unchanged (no write
/// happened since) — or forever for final jobs, which never change. Polling phones and
/// dashboards then cost a map lookup instead of two queries.
#[derive(Debug, Default)]
pub struct JobCache {
    /// id → (generation, or the final epoch for a final job, owner, JSON): the owner is
    /// checked before a cached job is served.
    map: RwLock<HashMap<String, (Stamp, String, Bytes)>>,
}

/// What a cached JSON was rendered at.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Stamp {
    Generation(u64),
    /// A final job: fresh until a final job changes (retry, restart, expiry).
    Final(u64),
}

impl JobCache {
    const MAX: usize = 20_000;

    /// `generation` and `final_epoch` are the store's, read before this lookup.
    pub fn get(&self, id: &str, generation: u64, final_epoch: u64) -> Option<(String, Bytes)> {
        let m = self.map.read().unwrap_or_else(|e| e.into_inner());
        match m.get(id) {
            Some((stamp, owner, json))
                if *stamp == Stamp::Final(final_epoch)
                    || *stamp == Stamp::Generation(generation) =>
            {
                Some((owner.clone(), json.clone()))
            }
            _ => None,
        }
    }

    /// Stores `json` rendered from data read at `generation` / `final_epoch` (read before the
    /// query); `final_epoch` is `Some` for a final job.
    pub fn put(
        &self,
        id: &str,
        owner: &str,
        generation: u64,
        final_epoch: Option<u64>,
        json: Bytes,
    ) {
        let mut m = self.map.write().unwrap_or_else(|e| e.into_inner());
        if m.len() >= Self::MAX {
            m.retain(|_, (s, _, _)| matches!(s, Stamp::Final(_)));
            if m.len() >= Self::MAX {
                m.clear();
            }
        }
        let stamp = match final_epoch {
            Some(e) => Stamp::Final(e),
            None => Stamp::Generation(generation),
        };
        m.insert(id.to_string(), (stamp, owner.to_string(), json));
    }
}
