//! Jobs, their leases, events and artifacts: the rows and outcomes both backends share.

use crate::model::ErrorCode;
use serde::Serialize;

pub use crate::model::{ArtifactKind, Attempt, JobState};

/// Artifact kinds by their old names (tests and call sites read better with `kind::SKETCH`).
pub mod kind {
    use crate::model::ArtifactKind;
    pub const PHOTO: ArtifactKind = ArtifactKind::Photo;
    pub const FACE: ArtifactKind = ArtifactKind::Face;
    pub const SKETCH: ArtifactKind = ArtifactKind::Sketch;
    pub const PLAN_SVG: ArtifactKind = ArtifactKind::PlanSvg;
    pub const PLAN_JSON: ArtifactKind = ArtifactKind::PlanJson;
    pub const DRAWING: ArtifactKind = ArtifactKind::Drawing;
}

/// One row of `jobs`, plus the kinds of artifacts it has.
#[derive(Debug, Clone, sqlx::FromRow)]
pub struct JobRow {
    pub seq: i64,
    pub id: String,
    /// Decoded strictly: a value outside [`JobState`] is a decode error, not a default.
    pub state: JobState,
    pub created_at: i64,
    pub updated_at: i64,
    pub client: String,
    pub idempotency_key: Option<String>,
    pub lease_owner: Option<String>,
    pub lease_until: Option<i64>,
    pub attempts: i64,
    pub robot_id: Option<String>,
    pub avoid_robot_id: Option<String>,
    pub strokes_done: i64,
    pub strokes_total: i64,
    pub estimated_draw_s: Option<f64>,
    pub draw_started_at: Option<i64>,
    pub plan_width_mm: Option<f64>,
    pub plan_height_mm: Option<f64>,
    pub face_ms: Option<f64>,
    pub sketch_ms: Option<f64>,
    pub strokes_ms: Option<f64>,
    pub planning_ms: Option<f64>,
    pub ik_ms: Option<f64>,
    pub sketch_backend: Option<String>,
    pub fallback_reason: Option<String>,
    pub error_code: Option<String>,
    pub error_message: Option<String>,
    /// SHA-256 (hex) of the upload (absent for jobs from before it was recorded).
    #[sqlx(default)]
    pub upload_sha256: Option<String>,
    /// The stroke the next drawing starts with (0, or where an operator restarted it).
    #[sqlx(default)]
    pub first_stroke: i64,
    /// Since when the drawing is paused (the arm holds with the pen up); None otherwise.
    #[sqlx(default)]
    pub paused_at: Option<i64>,
    /// When the expiry sweep deleted the sketch, plan and drawing.
    #[sqlx(default)]
    pub artifacts_expired_at: Option<i64>,
    /// Comma-separated artifact kinds (absent in `RETURNING` rows).
    #[sqlx(default)]
    pub artifacts: Option<String>,
}

impl JobRow {
    pub fn state(&self) -> JobState {
        self.state
    }

    pub fn has_artifact(&self, kind: ArtifactKind) -> bool {
        self.artifacts.as_deref().is_some_and(|a| a.split(',').any(|k| k == kind.as_str()))
    }
}

pub(super) const JOB_COLUMNS: &str = "seq, id, state, created_at, updated_at, client, idempotency_key, \
    lease_owner, lease_until, attempts, robot_id, avoid_robot_id, strokes_done, strokes_total, \
    estimated_draw_s, draw_started_at, plan_width_mm, plan_height_mm, face_ms, sketch_ms, \
    strokes_ms, planning_ms, ik_ms, sketch_backend, fallback_reason, error_code, error_message, \
    upload_sha256, first_stroke, paused_at, artifacts_expired_at";

pub(super) fn select_jobs() -> String {
    format!(
        "SELECT {JOB_COLUMNS}, (SELECT string_agg(kind, ',') FROM artifacts a WHERE a.job_id = jobs.id) \
         AS artifacts FROM jobs"
    )
}

/// The states that have a queue position (see [`JobState::is_waiting`]).
pub(super) const WAITING: &str = "'queued', 'sketching', 'planning', 'ready'";

/// A row of [`Store::list_jobs`](super::Store::list_jobs): the job and its 1-based place in the queue while waiting.
#[derive(Debug, Clone, sqlx::FromRow)]
pub struct ListedJob {
    #[sqlx(flatten)]
    pub job: JobRow,
    pub queue_position: Option<i64>,
}

impl std::ops::Deref for ListedJob {
    type Target = JobRow;
    fn deref(&self) -> &JobRow {
        &self.job
    }
}

/// A drawing that did not finish, as [`Store::requeue_drawing`](super::Store::requeue_drawing) writes it down.
#[derive(Debug, Clone)]
pub struct DrawRetry<'a> {
    pub robot_id: &'a str,
    pub code: ErrorCode,
    pub reason: &'a str,
    /// Drawings started for one job before it fails.
    pub max_attempts: i64,
    pub attempt: Attempt,
}

/// A job being created at upload.
#[derive(Debug, Clone)]
pub struct NewJob {
    pub id: String,
    pub client: String,
    pub idempotency_key: Option<String>,
    /// SHA-256 (hex) of the photo: the same idempotency key with another photo is a conflict.
    pub upload_sha256: String,
    pub face_ms: f64,
    pub photo: Vec<u8>,
    pub photo_content_type: String,
    pub face_png: Vec<u8>,
}

/// Outcome of [`Store::insert_job`](super::Store::insert_job).
#[derive(Debug, Clone)]
pub enum Inserted {
    Created(JobRow),
    /// The idempotency key was already used by this client: the original job.
    Existing(JobRow),
    /// The idempotency key was already used by this client for a different upload.
    KeyReused(JobRow),
}

/// A claim on a job: the fencing token every later write must present.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Lease {
    pub job_id: String,
    pub owner: String,
}

/// What the sketch stage hands back.
#[derive(Debug, Clone)]
pub struct SketchResult {
    pub png: Vec<u8>,
    pub sketch_ms: f64,
    pub backend: String,
    pub fallback_reason: Option<String>,
    /// Delete the photo and face crop now (retention 0, the default).
    pub delete_inputs: bool,
}

/// What the planning stage hands back.
#[derive(Debug, Clone)]
pub struct PlanResult {
    pub svg: String,
    pub plan_json: String,
    pub strokes_ms: f64,
    pub planning_ms: f64,
    pub width_mm: f64,
    pub height_mm: f64,
    pub strokes_total: i64,
}

/// Outcome of a cancel request.
#[derive(Debug, Clone)]
pub enum CancelOutcome {
    /// Canceled now; `previous` tells whether a robot must be told to stop.
    Canceled {
        previous: JobState,
        robot_id: Option<String>,
        job: JobRow,
    },
    /// Already final: 409.
    Final(JobRow),
    NotFound,
}

/// Outcome of a drawing that did not finish.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Requeue {
    /// Back to `ready` for another robot (or the same one on a fresh sheet).
    Requeued,
    /// Too many attempts: failed with the reason.
    Failed,
    /// The lease was gone (canceled or swept): nothing written.
    LeaseLost,
}

/// One row of `events`.
#[derive(Debug, Clone, Serialize, sqlx::FromRow)]
pub struct Event {
    pub id: i64,
    pub job_id: String,
    pub at: i64,
    pub kind: String,
    pub robot_id: Option<String>,
    pub detail: Option<String>,
}

/// Leases swept back to the queue.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct Swept {
    pub sketching: u64,
    pub planning: u64,
    pub drawing: u64,
}
