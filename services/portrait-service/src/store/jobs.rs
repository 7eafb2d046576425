//! Jobs, their leases, events and artifacts.

use serde::Serialize;
use sqlx::{Row, Sqlite, Transaction};

use super::{Store, StoreError};
use crate::model::{ErrorCode, now_ms};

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

const JOB_COLUMNS: &str = "seq, id, state, created_at, updated_at, client, idempotency_key, \
    lease_owner, lease_until, attempts, robot_id, avoid_robot_id, strokes_done, strokes_total, \
    estimated_draw_s, draw_started_at, plan_width_mm, plan_height_mm, face_ms, sketch_ms, \
    strokes_ms, planning_ms, ik_ms, sketch_backend, fallback_reason, error_code, error_message, \
    upload_sha256, first_stroke, paused_at, artifacts_expired_at";

pub(super) fn select_jobs() -> String {
    format!(
        "SELECT {JOB_COLUMNS}, (SELECT group_concat(kind) FROM artifacts a WHERE a.job_id = jobs.id) \
         AS artifacts FROM jobs"
    )
}

/// The states that have a queue position (see [`JobState::is_waiting`]).
const WAITING: &str = "'queued', 'sketching', 'planning', 'ready'";

/// A row of [`Store::list_jobs`]: the job and its 1-based place in the queue while waiting.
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

/// A drawing that did not finish, as [`Store::requeue_drawing`] writes it down.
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

/// Outcome of [`Store::insert_job`].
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

async fn event(
    tx: &mut Transaction<'_, Sqlite>,
    job_id: &str,
    kind: &str,
    robot_id: Option<&str>,
    detail: Option<&str>,
) -> Result<(), sqlx::Error> {
    sqlx::query("INSERT INTO events (job_id, at, kind, robot_id, detail) VALUES (?, ?, ?, ?, ?)")
        .bind(job_id)
        .bind(now_ms())
        .bind(kind)
        .bind(robot_id)
        .bind(detail)
        .execute(&mut **tx)
        .await?;
    Ok(())
}

async fn put_artifact(
    tx: &mut Transaction<'_, Sqlite>,
    job_id: &str,
    kind: ArtifactKind,
    content_type: &str,
    data: &[u8],
) -> Result<(), sqlx::Error> {
    sqlx::query(
        "INSERT INTO artifacts (job_id, kind, content_type, data, created_at) VALUES (?, ?, ?, ?, ?) \
         ON CONFLICT (job_id, kind) DO UPDATE SET content_type = excluded.content_type, \
         data = excluded.data, created_at = excluded.created_at",
    )
    .bind(job_id)
    .bind(kind)
    .bind(content_type)
    .bind(data)
    .bind(now_ms())
    .execute(&mut **tx)
    .await?;
    Ok(())
}

async fn delete_inputs(tx: &mut Transaction<'_, Sqlite>, job_id: &str) -> Result<(), sqlx::Error> {
    sqlx::query("DELETE FROM artifacts WHERE job_id = ? AND kind IN ('photo', 'face')")
        .bind(job_id)
        .execute(&mut **tx)
        .await?;
    Ok(())
}

impl Store {
    pub(super) async fn begin(&self) -> Result<Transaction<'static, Sqlite>, sqlx::Error> {
        // IMMEDIATE: take the write lock up front instead of failing a read→write upgrade.
        self.write.begin_with("BEGIN IMMEDIATE").await
    }

    /// Stores a new `queued` job with its photo and face crop, or returns the job an earlier
    /// upload with the same idempotency key created.
    pub async fn insert_job(&self, new: NewJob) -> Result<Inserted, StoreError> {
        let mut tx = self.begin().await?;
        if let Some(key) = &new.idempotency_key {
            let existing: Option<(String, Option<String>)> = sqlx::query_as(
                "SELECT id, upload_sha256 FROM jobs WHERE client = ? AND idempotency_key = ?",
            )
            .bind(&new.client)
            .bind(key)
            .fetch_optional(&mut *tx)
            .await?;
            if let Some((id, digest)) = existing {
                tx.rollback().await?;
                let job = self.get_job_writer(&id).await?.ok_or(sqlx::Error::RowNotFound)?;
                return Ok(if digest.as_deref() == Some(new.upload_sha256.as_str()) {
                    Inserted::Existing(job)
                } else {
                    Inserted::KeyReused(job)
                });
            }
        }
        let now = now_ms();
        sqlx::query(
            "INSERT INTO jobs (id, state, created_at, updated_at, client, idempotency_key, face_ms, \
             upload_sha256) VALUES (?, 'queued', ?, ?, ?, ?, ?, ?)",
        )
        .bind(&new.id)
        .bind(now)
        .bind(now)
        .bind(&new.client)
        .bind(&new.idempotency_key)
        .bind(new.face_ms)
        .bind(&new.upload_sha256)
        .execute(&mut *tx)
        .await?;
        put_artifact(&mut tx, &new.id, kind::PHOTO, &new.photo_content_type, &new.photo).await?;
        put_artifact(&mut tx, &new.id, kind::FACE, "image/png", &new.face_png).await?;
        event(&mut tx, &new.id, "created", None, None).await?;
        tx.commit().await?;
        self.bump();
        let job = self.get_job_writer(&new.id).await?.ok_or(sqlx::Error::RowNotFound)?;
        Ok(Inserted::Created(job))
    }

    /// The job with this client's idempotency key, if any.
    pub async fn find_idempotent(
        &self,
        client: &str,
        key: &str,
    ) -> Result<Option<JobRow>, StoreError> {
        let sql = format!("{} WHERE client = ? AND idempotency_key = ?", select_jobs());
        Ok(sqlx::query_as(&sql).bind(client).bind(key).fetch_optional(&self.read).await?)
    }

    pub async fn get_job(&self, id: &str) -> Result<Option<JobRow>, StoreError> {
        let sql = format!("{} WHERE id = ?", select_jobs());
        Ok(sqlx::query_as(&sql).bind(id).fetch_optional(&self.read).await?)
    }

    /// Reads through the writer: sees its own just-committed rows without WAL lag.
    pub(super) async fn get_job_writer(&self, id: &str) -> Result<Option<JobRow>, sqlx::Error> {
        let sql = format!("{} WHERE id = ?", select_jobs());
        sqlx::query_as(&sql).bind(id).fetch_optional(&self.write).await
    }

    /// Newest first, each with its queue position, in one query; `before_seq` is the cursor
    /// (the last `seq` of the previous page).
    pub async fn list_jobs(
        &self,
        state: Option<JobState>,
        before_seq: Option<i64>,
        limit: i64,
    ) -> Result<Vec<ListedJob>, StoreError> {
        self.list_jobs_of(None, state, before_seq, limit).await
    }

    /// [`Store::list_jobs`] of one owner (`Some(client)`) or of everyone (`None`).
    pub async fn list_jobs_of(
        &self,
        client: Option<&str>,
        state: Option<JobState>,
        before_seq: Option<i64>,
        limit: i64,
    ) -> Result<Vec<ListedJob>, StoreError> {
        let sql = format!(
            "SELECT {JOB_COLUMNS}, \
             (SELECT group_concat(kind) FROM artifacts a WHERE a.job_id = jobs.id) AS artifacts, \
             CASE WHEN state IN ({WAITING}) THEN 1 + \
               (SELECT COUNT(*) FROM jobs w WHERE w.state IN ({WAITING}) AND w.seq < jobs.seq) \
             END AS queue_position \
             FROM jobs WHERE (?1 IS NULL OR state = ?1) AND (?2 IS NULL OR seq < ?2) \
             AND (?4 IS NULL OR client = ?4) ORDER BY seq DESC LIMIT ?3"
        );
        Ok(sqlx::query_as(&sql)
            .bind(state)
            .bind(before_seq)
            .bind(limit)
            .bind(client)
            .fetch_all(&self.read)
            .await?)
    }

    /// 1-based place among the jobs not yet drawing (queued … ready), oldest first.
    pub async fn queue_position(&self, seq: i64) -> Result<i64, StoreError> {
        let n: i64 = sqlx::query_scalar(
            "SELECT (SELECT COUNT(*) FROM jobs WHERE state = 'queued' AND seq < ?1) \
             + (SELECT COUNT(*) FROM jobs WHERE state = 'sketching' AND seq < ?1) \
             + (SELECT COUNT(*) FROM jobs WHERE state = 'planning' AND seq < ?1) \
             + (SELECT COUNT(*) FROM jobs WHERE state = 'ready' AND seq < ?1)",
        )
        .bind(seq)
        .fetch_one(&self.read)
        .await?;
        Ok(n + 1)
    }

    /// Jobs per state (every state present, zero when empty), for metrics.
    pub async fn count_by_state(&self) -> Result<Vec<(JobState, i64)>, StoreError> {
        let rows = sqlx::query("SELECT state, COUNT(*) AS n FROM jobs GROUP BY state")
            .fetch_all(&self.read)
            .await?;
        let mut out: Vec<(JobState, i64)> = JobState::ALL.iter().map(|s| (*s, 0)).collect();
        for r in rows {
            let st: JobState = r.try_get("state")?;
            let n: i64 = r.try_get("n")?;
            if let Some(slot) = out.iter_mut().find(|(s, _)| *s == st) {
                slot.1 = n;
            }
        }
        Ok(out)
    }

    /// Jobs not yet drawing (queued … ready): the backlog for admission control.
    pub async fn backlog(&self) -> Result<i64, StoreError> {
        Ok(sqlx::query_scalar(
            "SELECT COUNT(*) FROM jobs WHERE state IN ('queued','sketching','planning','ready')",
        )
        .fetch_one(&self.read)
        .await?)
    }

    /// Claims the oldest unleased job in `from`, moving it to `to` under a lease.
    pub async fn claim(
        &self,
        from: JobState,
        to: JobState,
        owner: &str,
        lease_ms: i64,
    ) -> Result<Option<JobRow>, StoreError> {
        let now = now_ms();
        let job: Option<JobRow> = sqlx::query_as(&format!(
            "UPDATE jobs SET state = ?2, lease_owner = ?3, lease_until = ?4, updated_at = ?5 \
             WHERE seq = (SELECT seq FROM jobs WHERE state = ?1 AND lease_owner IS NULL ORDER BY seq LIMIT 1) \
             AND state = ?1 AND lease_owner IS NULL RETURNING {JOB_COLUMNS}"
        ))
        .bind(from)
        .bind(to)
        .bind(owner)
        .bind(now + lease_ms)
        .bind(now)
        .fetch_optional(&self.write)
        .await?;
        if job.is_some() {
            self.bump();
        }
        Ok(job)
    }

    /// Claims one specific `ready` job for a robot: `drawing`, one more attempt, an event.
    pub async fn claim_for_robot(
        &self,
        job_id: &str,
        robot_id: &str,
        owner: &str,
        lease_ms: i64,
    ) -> Result<Option<JobRow>, StoreError> {
        let mut tx = self.begin().await?;
        let now = now_ms();
        let job: Option<JobRow> = sqlx::query_as(&format!(
            "UPDATE jobs SET state = 'drawing', robot_id = ?2, lease_owner = ?3, lease_until = ?4, \
             updated_at = ?5, attempts = attempts + 1, strokes_done = first_stroke, \
             draw_started_at = NULL, estimated_draw_s = NULL, paused_at = NULL \
             WHERE id = ?1 AND state = 'ready' AND lease_owner IS NULL RETURNING {JOB_COLUMNS}"
        ))
        .bind(job_id)
        .bind(robot_id)
        .bind(owner)
        .bind(now + lease_ms)
        .bind(now)
        .fetch_optional(&mut *tx)
        .await?;
        if let Some(j) = &job {
            event(
                &mut tx,
                job_id,
                "dispatched",
                Some(robot_id),
                Some(&format!("attempt {}", j.attempts)),
            )
            .await?;
        }
        tx.commit().await?;
        self.bump();
        Ok(job)
    }

    /// `ready` jobs waiting for a robot, oldest first.
    pub async fn ready_jobs(&self, limit: i64) -> Result<Vec<JobRow>, StoreError> {
        let sql = format!(
            "{} WHERE state = 'ready' AND lease_owner IS NULL ORDER BY seq LIMIT ?",
            select_jobs()
        );
        Ok(sqlx::query_as(&sql).bind(limit).fetch_all(&self.write).await?)
    }

    /// Extends a lease; false when it is no longer held (swept, canceled, finished).
    pub async fn renew(&self, lease: &Lease, lease_ms: i64) -> Result<bool, StoreError> {
        let r = sqlx::query("UPDATE jobs SET lease_until = ? WHERE id = ? AND lease_owner = ?")
            .bind(now_ms() + lease_ms)
            .bind(&lease.job_id)
            .bind(&lease.owner)
            .execute(&self.write)
            .await?;
        Ok(r.rows_affected() == 1)
    }

    /// sketching → planning with the sketch stored; false when the lease was lost.
    pub async fn sketch_done(&self, lease: &Lease, s: &SketchResult) -> Result<bool, StoreError> {
        let mut tx = self.begin().await?;
        let r = sqlx::query(
            "UPDATE jobs SET state = 'planning', lease_owner = NULL, lease_until = NULL, \
             sketch_ms = ?, sketch_backend = ?, fallback_reason = ?, updated_at = ? \
             WHERE id = ? AND lease_owner = ? AND state = 'sketching'",
        )
        .bind(s.sketch_ms)
        .bind(&s.backend)
        .bind(&s.fallback_reason)
        .bind(now_ms())
        .bind(&lease.job_id)
        .bind(&lease.owner)
        .execute(&mut *tx)
        .await?;
        if r.rows_affected() != 1 {
            tx.rollback().await?;
            return Ok(false);
        }
        put_artifact(&mut tx, &lease.job_id, kind::SKETCH, "image/png", &s.png).await?;
        if s.delete_inputs {
            delete_inputs(&mut tx, &lease.job_id).await?;
        }
        let detail = match &s.fallback_reason {
            Some(why) => format!("backend {} (fallback: {why})", s.backend),
            None => format!("backend {}", s.backend),
        };
        event(&mut tx, &lease.job_id, "sketched", None, Some(&detail)).await?;
        tx.commit().await?;
        self.bump();
        if s.delete_inputs {
            self.incremental_vacuum().await?;
        }
        Ok(true)
    }

    /// planning → ready with the plan stored; false when the lease was lost.
    pub async fn plan_done(&self, lease: &Lease, p: &PlanResult) -> Result<bool, StoreError> {
        let mut tx = self.begin().await?;
        let r = sqlx::query(
            "UPDATE jobs SET state = 'ready', lease_owner = NULL, lease_until = NULL, \
             strokes_ms = ?, planning_ms = ?, plan_width_mm = ?, plan_height_mm = ?, \
             strokes_total = ?, updated_at = ? \
             WHERE id = ? AND lease_owner = ? AND state = 'planning'",
        )
        .bind(p.strokes_ms)
        .bind(p.planning_ms)
        .bind(p.width_mm)
        .bind(p.height_mm)
        .bind(p.strokes_total)
        .bind(now_ms())
        .bind(&lease.job_id)
        .bind(&lease.owner)
        .execute(&mut *tx)
        .await?;
        if r.rows_affected() != 1 {
            tx.rollback().await?;
            return Ok(false);
        }
        put_artifact(&mut tx, &lease.job_id, kind::PLAN_SVG, "image/svg+xml", p.svg.as_bytes())
            .await?;
        put_artifact(
            &mut tx,
            &lease.job_id,
            kind::PLAN_JSON,
            "application/json",
            p.plan_json.as_bytes(),
        )
        .await?;
        event(
            &mut tx,
            &lease.job_id,
            "planned",
            None,
            Some(&format!("{} strokes", p.strokes_total)),
        )
        .await?;
        tx.commit().await?;
        self.bump();
        Ok(true)
    }

    /// Fails the job this lease holds; false when the lease was lost.
    pub async fn fail(&self, lease: &Lease, code: &str, message: &str) -> Result<bool, StoreError> {
        let mut tx = self.begin().await?;
        let r = sqlx::query(
            "UPDATE jobs SET state = 'failed', lease_owner = NULL, lease_until = NULL, \
             error_code = ?, error_message = ?, updated_at = ? WHERE id = ? AND lease_owner = ?",
        )
        .bind(code)
        .bind(message)
        .bind(now_ms())
        .bind(&lease.job_id)
        .bind(&lease.owner)
        .execute(&mut *tx)
        .await?;
        if r.rows_affected() != 1 {
            tx.rollback().await?;
            return Ok(false);
        }
        event(&mut tx, &lease.job_id, "failed", None, Some(&format!("{code}: {message}"))).await?;
        tx.commit().await?;
        self.bump();
        Ok(true)
    }

    /// Hands a sketching/planning job back unleased (shutdown): sketching returns to `queued`.
    pub async fn release(&self, lease: &Lease) -> Result<bool, StoreError> {
        let r = sqlx::query(
            "UPDATE jobs SET state = CASE state WHEN 'sketching' THEN 'queued' ELSE state END, \
             lease_owner = NULL, lease_until = NULL, updated_at = ? \
             WHERE id = ? AND lease_owner = ? AND state IN ('sketching', 'planning')",
        )
        .bind(now_ms())
        .bind(&lease.job_id)
        .bind(&lease.owner)
        .execute(&self.write)
        .await?;
        self.bump();
        Ok(r.rows_affected() == 1)
    }

    /// Progress of a drawing (fenced): strokes done/total, the agent's estimate, IK time.
    pub async fn draw_progress(
        &self,
        lease: &Lease,
        strokes_done: i64,
        strokes_total: Option<i64>,
        estimated_s: Option<f64>,
        ik_ms: Option<f64>,
    ) -> Result<bool, StoreError> {
        let now = now_ms();
        let r = sqlx::query(
            "UPDATE jobs SET strokes_done = ?, strokes_total = COALESCE(?, strokes_total), \
             estimated_draw_s = COALESCE(?, estimated_draw_s), ik_ms = COALESCE(?, ik_ms), \
             draw_started_at = CASE WHEN ? IS NOT NULL THEN ? ELSE draw_started_at END, \
             updated_at = ? WHERE id = ? AND lease_owner = ? AND state = 'drawing'",
        )
        .bind(strokes_done)
        .bind(strokes_total)
        .bind(estimated_s)
        .bind(ik_ms)
        .bind(estimated_s)
        .bind(now)
        .bind(now)
        .bind(&lease.job_id)
        .bind(&lease.owner)
        .execute(&self.write)
        .await?;
        self.bump();
        Ok(r.rows_affected() == 1)
    }

    /// drawing → done with the drawing stored (fenced).
    pub async fn draw_done(
        &self,
        lease: &Lease,
        strokes_done: i64,
        drawing_png: Option<&[u8]>,
        robot_id: &str,
    ) -> Result<bool, StoreError> {
        let mut tx = self.begin().await?;
        let r = sqlx::query(
            "UPDATE jobs SET state = 'done', lease_owner = NULL, lease_until = NULL, \
             strokes_done = ?, updated_at = ?, paused_at = NULL \
             WHERE id = ? AND lease_owner = ? AND state = 'drawing'",
        )
        .bind(strokes_done)
        .bind(now_ms())
        .bind(&lease.job_id)
        .bind(&lease.owner)
        .execute(&mut *tx)
        .await?;
        if r.rows_affected() != 1 {
            tx.rollback().await?;
            return Ok(false);
        }
        if let Some(png) = drawing_png {
            put_artifact(&mut tx, &lease.job_id, kind::DRAWING, "image/png", png).await?;
        }
        event(&mut tx, &lease.job_id, "drawn", Some(robot_id), None).await?;
        tx.commit().await?;
        self.bump();
        Ok(true)
    }

    /// A drawing that did not finish (robot lost, refused, faulted, service stopping): back to
    /// `ready` for a fresh sheet, or `failed` once `max_attempts` drawings were started.
    /// [`Attempt::Free`] gives the attempt back (the robot never started, or a graceful
    /// shutdown interrupted it).
    pub async fn requeue_drawing(
        &self,
        lease: &Lease,
        retry: &DrawRetry<'_>,
    ) -> Result<Requeue, StoreError> {
        let DrawRetry { robot_id, code, reason, max_attempts, attempt } = *retry;
        let code = code.as_str();
        let mut tx = self.begin().await?;
        let row: Option<(i64,)> = sqlx::query_as(
            "SELECT attempts FROM jobs WHERE id = ? AND lease_owner = ? AND state = 'drawing'",
        )
        .bind(&lease.job_id)
        .bind(&lease.owner)
        .fetch_optional(&mut *tx)
        .await?;
        let Some((mut attempts,)) = row else {
            tx.rollback().await?;
            return Ok(Requeue::LeaseLost);
        };
        if attempt == Attempt::Free {
            attempts -= 1;
        }
        let now = now_ms();
        let outcome = if attempts >= max_attempts {
            let message = format!("{reason} (gave up after {attempts} drawing attempts)");
            sqlx::query(
                "UPDATE jobs SET state = 'failed', lease_owner = NULL, lease_until = NULL, attempts = ?, \
                 error_code = ?, error_message = ?, updated_at = ?, paused_at = NULL WHERE id = ?",
            )
            .bind(attempts)
            .bind(code)
            .bind(&message)
            .bind(now)
            .bind(&lease.job_id)
            .execute(&mut *tx)
            .await?;
            event(
                &mut tx,
                &lease.job_id,
                "failed",
                Some(robot_id),
                Some(&format!("{code}: {message}")),
            )
            .await?;
            Requeue::Failed
        } else {
            sqlx::query(
                "UPDATE jobs SET state = 'ready', lease_owner = NULL, lease_until = NULL, attempts = ?, \
                 robot_id = NULL, avoid_robot_id = ?, strokes_done = 0, draw_started_at = NULL, \
                 estimated_draw_s = NULL, updated_at = ?, first_stroke = 0, paused_at = NULL \
                 WHERE id = ?",
            )
            .bind(attempts)
            .bind(robot_id)
            .bind(now)
            .bind(&lease.job_id)
            .execute(&mut *tx)
            .await?;
            event(
                &mut tx,
                &lease.job_id,
                "requeued",
                Some(robot_id),
                Some(&format!("{code}: {reason}")),
            )
            .await?;
            Requeue::Requeued
        };
        tx.commit().await?;
        self.bump();
        Ok(outcome)
    }

    /// Cancels a job in any non-final state. Workers holding its lease lose it (fencing).
    pub async fn cancel(&self, id: &str) -> Result<CancelOutcome, StoreError> {
        let mut tx = self.begin().await?;
        let row: Option<(JobState, Option<String>)> =
            sqlx::query_as("SELECT state, robot_id FROM jobs WHERE id = ?")
                .bind(id)
                .fetch_optional(&mut *tx)
                .await?;
        let Some((previous, robot_id)) = row else {
            tx.rollback().await?;
            return Ok(CancelOutcome::NotFound);
        };
        if previous.is_final() {
            tx.rollback().await?;
            let job = self.get_job_writer(id).await?.ok_or(sqlx::Error::RowNotFound)?;
            return Ok(CancelOutcome::Final(job));
        }
        sqlx::query(
            "UPDATE jobs SET state = 'canceled', lease_owner = NULL, lease_until = NULL, \
             error_code = 'canceled', error_message = 'The job was canceled.', updated_at = ? WHERE id = ?",
        )
        .bind(now_ms())
        .bind(id)
        .execute(&mut *tx)
        .await?;
        event(&mut tx, id, "canceled", robot_id.as_deref(), Some(&format!("was {previous}")))
            .await?;
        tx.commit().await?;
        self.bump();
        let job = self.get_job_writer(id).await?.ok_or(sqlx::Error::RowNotFound)?;
        Ok(CancelOutcome::Canceled { previous, robot_id, job })
    }

    /// Returns expired leases to the queue (`all: true` at start-up: every lease belongs to a
    /// dead process). Sketching goes back to `queued`; planning and drawing lose their lease
    /// so a planner or the drawing reconciler picks them up again.
    pub async fn sweep_leases(&self, all: bool) -> Result<Swept, StoreError> {
        let now = now_ms();
        let cutoff = if all { i64::MAX } else { now };
        let mut tx = self.begin().await?;
        let mut swept = Swept::default();
        for (state, slot) in [
            ("sketching", &mut swept.sketching),
            ("planning", &mut swept.planning),
            ("drawing", &mut swept.drawing),
        ] {
            let ids: Vec<(String,)> = sqlx::query_as(
                "SELECT id FROM jobs WHERE state = ? AND lease_owner IS NOT NULL AND lease_until < ?",
            )
            .bind(state)
            .bind(cutoff)
            .fetch_all(&mut *tx)
            .await?;
            for (id,) in &ids {
                let next = if state == "sketching" { "queued" } else { state };
                sqlx::query(
                    "UPDATE jobs SET state = ?, lease_owner = NULL, lease_until = NULL, updated_at = ? WHERE id = ?",
                )
                .bind(next)
                .bind(now)
                .bind(id)
                .execute(&mut *tx)
                .await?;
                event(&mut tx, id, "lease_expired", None, Some(&format!("was {state}"))).await?;
            }
            *slot = ids.len() as u64;
        }
        tx.commit().await?;
        self.bump();
        Ok(swept)
    }

    /// Hands back every lease whose owner starts with `owner_prefix` (a stopping process):
    /// sketches go back to `queued`, plans and drawings keep their state without a lease (a
    /// planner or the reconciler of the next start picks them up), each with an event.
    pub async fn release_leases_of(&self, owner_prefix: &str) -> Result<u64, StoreError> {
        let now = now_ms();
        let pattern = format!("{}%", owner_prefix.replace('%', "").replace('_', "\\_"));
        let mut tx = self.begin().await?;
        let rows: Vec<(String, JobState)> = sqlx::query_as(
            "SELECT id, state FROM jobs WHERE lease_owner LIKE ? ESCAPE '\\' \
             AND state IN ('sketching', 'planning', 'drawing')",
        )
        .bind(&pattern)
        .fetch_all(&mut *tx)
        .await?;
        for (id, state) in &rows {
            let next = if *state == JobState::Sketching { JobState::Queued } else { *state };
            sqlx::query(
                "UPDATE jobs SET state = ?, lease_owner = NULL, lease_until = NULL, updated_at = ? WHERE id = ?",
            )
            .bind(next)
            .bind(now)
            .bind(id)
            .execute(&mut *tx)
            .await?;
            event(&mut tx, id, "lease_released", None, Some(&format!("was {state}"))).await?;
        }
        tx.commit().await?;
        self.bump();
        Ok(rows.len() as u64)
    }

    /// Claims a `drawing` job nobody holds (its service died mid-drawing) for reconciliation.
    pub async fn claim_orphan_drawing(
        &self,
        owner: &str,
        lease_ms: i64,
    ) -> Result<Option<JobRow>, StoreError> {
        self.claim(JobState::Drawing, JobState::Drawing, owner, lease_ms).await
    }

    /// Deletes photos and face crops that retention no longer allows: of jobs that have a
    /// sketch or are final, last changed before `cutoff_ms`.
    pub async fn purge_inputs(&self, cutoff_ms: i64) -> Result<u64, StoreError> {
        let r = sqlx::query(
            "DELETE FROM artifacts WHERE kind IN ('photo', 'face') AND job_id IN \
             (SELECT id FROM jobs WHERE updated_at < ? AND (state IN ('done','failed','canceled') \
              OR EXISTS (SELECT 1 FROM artifacts s WHERE s.job_id = jobs.id AND s.kind = 'sketch')))",
        )
        .bind(cutoff_ms)
        .execute(&self.write)
        .await?;
        if r.rows_affected() > 0 {
            self.incremental_vacuum().await?;
        }
        Ok(r.rows_affected())
    }

    pub async fn artifact(
        &self,
        job_id: &str,
        kind: ArtifactKind,
    ) -> Result<Option<(String, Vec<u8>)>, StoreError> {
        Ok(sqlx::query_as("SELECT content_type, data FROM artifacts WHERE job_id = ? AND kind = ?")
            .bind(job_id)
            .bind(kind)
            .fetch_optional(&self.read)
            .await?)
    }

    /// Stores an artifact outside a transition (e.g. a drawing fetched during recovery).
    pub async fn put_artifact(
        &self,
        job_id: &str,
        kind: ArtifactKind,
        content_type: &str,
        data: &[u8],
    ) -> Result<(), StoreError> {
        let mut tx = self.begin().await?;
        put_artifact(&mut tx, job_id, kind, content_type, data).await?;
        tx.commit().await?;
        self.bump();
        Ok(())
    }

    pub async fn add_event(
        &self,
        job_id: &str,
        kind: &str,
        robot_id: Option<&str>,
        detail: Option<&str>,
    ) -> Result<(), StoreError> {
        let mut tx = self.begin().await?;
        event(&mut tx, job_id, kind, robot_id, detail).await?;
        tx.commit().await?;
        self.bump();
        Ok(())
    }

    /// A job's history, oldest first.
    pub async fn events(&self, job_id: &str) -> Result<Vec<Event>, StoreError> {
        Ok(sqlx::query_as(
            "SELECT id, job_id, at, kind, robot_id, detail FROM events WHERE job_id = ? ORDER BY id",
        )
        .bind(job_id)
        .fetch_all(&self.read)
        .await?)
    }
}
