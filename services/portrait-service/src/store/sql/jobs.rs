//! Jobs, their leases, events and artifacts, written once for both backends.

use sqlx::{Row, Transaction};

use super::{Backend, Db, FOR_UPDATE, SKIP_LOCKED, q};
use crate::model::now_ms;
use crate::store::jobs::{JOB_COLUMNS, WAITING, kind, select_jobs};
use crate::store::{
    ArtifactKind, Attempt, CancelOutcome, DrawRetry, Event, Inserted, JobRow, JobState, Lease,
    ListedJob, NewJob, PlanResult, Requeue, SketchResult, StoreError, Swept,
};

/// Takes a job's lease away, with an event of `kind`: a sketch goes back to `queued` (it is
/// made again from the photo), a plan or a drawing keeps its state for the planner or the
/// drawing reconciler to pick up.
async fn drop_lease(
    tx: &mut Transaction<'_, Db>,
    id: &str,
    state: &str,
    kind: &str,
    now: i64,
) -> Result<(), sqlx::Error> {
    let next =
        if state == JobState::Sketching.as_str() { JobState::Queued.as_str() } else { state };
    sqlx::query(q(
        "UPDATE jobs SET state = ?, lease_owner = NULL, lease_until = NULL, updated_at = ? WHERE id = ?",
    ))
    .bind(next)
    .bind(now)
    .bind(id)
    .execute(&mut **tx)
    .await?;
    event(tx, id, kind, None, Some(&format!("was {state}"))).await
}

async fn event(
    tx: &mut Transaction<'_, Db>,
    job_id: &str,
    kind: &str,
    robot_id: Option<&str>,
    detail: Option<&str>,
) -> Result<(), sqlx::Error> {
    sqlx::query(q(
        "INSERT INTO events (job_id, at, kind, robot_id, detail) VALUES (?, ?, ?, ?, ?)",
    ))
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
    tx: &mut Transaction<'_, Db>,
    job_id: &str,
    kind: ArtifactKind,
    content_type: &str,
    data: &[u8],
) -> Result<(), sqlx::Error> {
    sqlx::query(q(
        "INSERT INTO artifacts (job_id, kind, content_type, data, created_at) VALUES (?, ?, ?, ?, ?) \
         ON CONFLICT (job_id, kind) DO UPDATE SET content_type = excluded.content_type, \
         data = excluded.data, created_at = excluded.created_at",
    ))
    .bind(job_id)
    .bind(kind)
    .bind(content_type)
    .bind(data)
    .bind(now_ms())
    .execute(&mut **tx)
    .await?;
    Ok(())
}

async fn delete_inputs(tx: &mut Transaction<'_, Db>, job_id: &str) -> Result<(), sqlx::Error> {
    sqlx::query(q("DELETE FROM artifacts WHERE job_id = ? AND kind IN ('photo', 'face')"))
        .bind(job_id)
        .execute(&mut **tx)
        .await?;
    Ok(())
}

impl Backend {
    /// The job an earlier upload with this client's key created, as [`Inserted`].
    async fn keyed(&self, new: &NewJob, key: &str) -> Result<Option<Inserted>, StoreError> {
        let existing: Option<(String, Option<String>)> = sqlx::query_as(q(
            "SELECT id, upload_sha256 FROM jobs WHERE client = ? AND idempotency_key = ?",
        ))
        .bind(&new.client)
        .bind(key)
        .fetch_optional(&self.write)
        .await?;
        let Some((id, digest)) = existing else { return Ok(None) };
        let job = self.get_job_writer(&id).await?.ok_or(sqlx::Error::RowNotFound)?;
        Ok(Some(if digest.as_deref() == Some(new.upload_sha256.as_str()) {
            Inserted::Existing(job)
        } else {
            Inserted::KeyReused(job)
        }))
    }

    /// Stores a new `queued` job with its photo and face crop, or returns the job an earlier
    /// upload with the same idempotency key created.
    pub async fn insert_job(&self, new: NewJob) -> Result<Inserted, StoreError> {
        if let Some(key) = &new.idempotency_key
            && let Some(earlier) = self.keyed(&new, key).await?
        {
            return Ok(earlier);
        }
        let mut tx = self.begin().await?;
        let now = now_ms();
        let inserted = sqlx::query(q(
            "INSERT INTO jobs (id, state, created_at, updated_at, client, idempotency_key, face_ms, \
             upload_sha256) VALUES (?, 'queued', ?, ?, ?, ?, ?, ?)",
        ))
        .bind(&new.id)
        .bind(now)
        .bind(now)
        .bind(&new.client)
        .bind(&new.idempotency_key)
        .bind(new.face_ms)
        .bind(&new.upload_sha256)
        .execute(&mut *tx)
        .await;
        match inserted {
            Ok(_) => {}
            // Another upload with the same key committed between the look-up and this insert
            // (another instance, or another connection): the unique index decided, and the
            // job it kept is the answer.
            Err(sqlx::Error::Database(d)) if d.is_unique_violation() => {
                tx.rollback().await?;
                if let Some(key) = &new.idempotency_key
                    && let Some(earlier) = self.keyed(&new, key).await?
                {
                    return Ok(earlier);
                }
                return Err(StoreError::Conflict);
            }
            Err(e) => return Err(e.into()),
        }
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
        Ok(sqlx::query_as(q(&sql)).bind(client).bind(key).fetch_optional(&self.read).await?)
    }

    pub async fn get_job(&self, id: &str) -> Result<Option<JobRow>, StoreError> {
        let sql = format!("{} WHERE id = ?", select_jobs());
        Ok(sqlx::query_as(q(&sql)).bind(id).fetch_optional(&self.read).await?)
    }

    /// Reads through the writer: sees its own just-committed rows without WAL lag.
    pub(super) async fn get_job_writer(&self, id: &str) -> Result<Option<JobRow>, sqlx::Error> {
        let sql = format!("{} WHERE id = ?", select_jobs());
        sqlx::query_as(q(&sql)).bind(id).fetch_optional(&self.write).await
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
             (SELECT string_agg(kind, ',') FROM artifacts a WHERE a.job_id = jobs.id) AS artifacts, \
             CASE WHEN state IN ({WAITING}) THEN 1 + \
               (SELECT COUNT(*) FROM jobs w WHERE w.state IN ({WAITING}) AND w.seq < jobs.seq) \
             END AS queue_position \
             FROM jobs WHERE (?1 IS NULL OR state = ?1) AND (?2 IS NULL OR seq < ?2) \
             AND (?4 IS NULL OR client = ?4) ORDER BY seq DESC LIMIT ?3"
        );
        Ok(sqlx::query_as(q(&sql))
            .bind(state)
            .bind(before_seq)
            .bind(limit)
            .bind(client)
            .fetch_all(&self.read)
            .await?)
    }

    /// 1-based place among the jobs not yet drawing (queued … ready), oldest first.
    pub async fn queue_position(&self, seq: i64) -> Result<i64, StoreError> {
        let n: i64 = sqlx::query_scalar(q(
            "SELECT (SELECT COUNT(*) FROM jobs WHERE state = 'queued' AND seq < ?1) \
             + (SELECT COUNT(*) FROM jobs WHERE state = 'sketching' AND seq < ?1) \
             + (SELECT COUNT(*) FROM jobs WHERE state = 'planning' AND seq < ?1) \
             + (SELECT COUNT(*) FROM jobs WHERE state = 'ready' AND seq < ?1)",
        ))
        .bind(seq)
        .fetch_one(&self.read)
        .await?;
        Ok(n + 1)
    }

    /// Jobs per state (every state present, zero when empty), for metrics.
    pub async fn count_by_state(&self) -> Result<Vec<(JobState, i64)>, StoreError> {
        let rows = sqlx::query(q("SELECT state, COUNT(*) AS n FROM jobs GROUP BY state"))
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
        Ok(sqlx::query_scalar(q(
            "SELECT COUNT(*) FROM jobs WHERE state IN ('queued','sketching','planning','ready')",
        ))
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
        // One statement: the subquery's row lock (PostgreSQL) skips a row another instance
        // is claiming right now, so concurrent claimers take different jobs.
        let job: Option<JobRow> = sqlx::query_as(q(&format!(
            "UPDATE jobs SET state = ?2, lease_owner = ?3, lease_until = ?4, updated_at = ?5 \
             WHERE seq = (SELECT seq FROM jobs WHERE state = ?1 AND lease_owner IS NULL ORDER BY seq LIMIT 1{SKIP_LOCKED}) \
             AND state = ?1 AND lease_owner IS NULL RETURNING {JOB_COLUMNS}"
        )))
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
        let job: Option<JobRow> = sqlx::query_as(q(&format!(
            "UPDATE jobs SET state = 'drawing', robot_id = ?2, lease_owner = ?3, lease_until = ?4, \
             updated_at = ?5, attempts = attempts + 1, strokes_done = first_stroke, \
             draw_started_at = NULL, estimated_draw_s = NULL, paused_at = NULL \
             WHERE id = ?1 AND state = 'ready' AND lease_owner IS NULL RETURNING {JOB_COLUMNS}"
        )))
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
        Ok(sqlx::query_as(q(&sql)).bind(limit).fetch_all(&self.write).await?)
    }

    /// Extends a lease; false when it is no longer held (swept, canceled, finished).
    pub async fn renew(&self, lease: &Lease, lease_ms: i64) -> Result<bool, StoreError> {
        let r = sqlx::query(q("UPDATE jobs SET lease_until = ? WHERE id = ? AND lease_owner = ?"))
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
        let r = sqlx::query(q(
            "UPDATE jobs SET state = 'planning', lease_owner = NULL, lease_until = NULL, \
             sketch_ms = ?, sketch_backend = ?, fallback_reason = ?, updated_at = ? \
             WHERE id = ? AND lease_owner = ? AND state = 'sketching'",
        ))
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
        let r = sqlx::query(q(
            "UPDATE jobs SET state = 'ready', lease_owner = NULL, lease_until = NULL, \
             strokes_ms = ?, planning_ms = ?, plan_width_mm = ?, plan_height_mm = ?, \
             strokes_total = ?, updated_at = ? \
             WHERE id = ? AND lease_owner = ? AND state = 'planning'",
        ))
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
        let r = sqlx::query(q(
            "UPDATE jobs SET state = 'failed', lease_owner = NULL, lease_until = NULL, \
             error_code = ?, error_message = ?, updated_at = ? WHERE id = ? AND lease_owner = ?",
        ))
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
        let r = sqlx::query(q(
            "UPDATE jobs SET state = CASE state WHEN 'sketching' THEN 'queued' ELSE state END, \
             lease_owner = NULL, lease_until = NULL, updated_at = ? \
             WHERE id = ? AND lease_owner = ? AND state IN ('sketching', 'planning')",
        ))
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
        let r = sqlx::query(q(
            "UPDATE jobs SET strokes_done = ?, strokes_total = COALESCE(?, strokes_total), \
             estimated_draw_s = COALESCE(?, estimated_draw_s), ik_ms = COALESCE(?, ik_ms), \
             draw_started_at = CASE WHEN ? IS NOT NULL THEN ? ELSE draw_started_at END, \
             updated_at = ? WHERE id = ? AND lease_owner = ? AND state = 'drawing'",
        ))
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
        let r = sqlx::query(q(
            "UPDATE jobs SET state = 'done', lease_owner = NULL, lease_until = NULL, \
             strokes_done = ?, updated_at = ?, paused_at = NULL \
             WHERE id = ? AND lease_owner = ? AND state = 'drawing'",
        ))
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
        let row: Option<(i64,)> = sqlx::query_as(q(&format!(
            "SELECT attempts FROM jobs WHERE id = ? AND lease_owner = ? AND state = 'drawing'{FOR_UPDATE}",
        )))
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
            let tries = if attempts == 1 { "attempt" } else { "attempts" };
            let message = format!("{reason} (gave up after {attempts} drawing {tries})");
            sqlx::query(q(
                "UPDATE jobs SET state = 'failed', lease_owner = NULL, lease_until = NULL, attempts = ?, \
                 error_code = ?, error_message = ?, updated_at = ?, paused_at = NULL WHERE id = ?",
            ))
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
            sqlx::query(q(
                "UPDATE jobs SET state = 'ready', lease_owner = NULL, lease_until = NULL, attempts = ?, \
                 robot_id = NULL, avoid_robot_id = ?, strokes_done = 0, draw_started_at = NULL, \
                 estimated_draw_s = NULL, updated_at = ?, first_stroke = 0, paused_at = NULL \
                 WHERE id = ?",
            ))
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
        let row: Option<(JobState, Option<String>)> = sqlx::query_as(q(&format!(
            "SELECT state, robot_id FROM jobs WHERE id = ?{FOR_UPDATE}"
        )))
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
        sqlx::query(q(
            "UPDATE jobs SET state = 'canceled', lease_owner = NULL, lease_until = NULL, \
             error_code = 'canceled', error_message = 'The job was canceled.', updated_at = ? WHERE id = ?",
        ))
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
            // Many sweepers (one per instance) at once: each locks the rows it sweeps and
            // passes over the ones another is sweeping; a row another sweeper has already
            // returned no longer matches once it is locked, so a lease is returned, and its
            // event written, exactly once.
            let ids: Vec<(String,)> = sqlx::query_as(q(&format!(
                "SELECT id FROM jobs WHERE state = ? AND lease_owner IS NOT NULL AND lease_until < ? \
                 ORDER BY seq{SKIP_LOCKED}",
            )))
            .bind(state)
            .bind(cutoff)
            .fetch_all(&mut *tx)
            .await?;
            for (id,) in &ids {
                drop_lease(&mut tx, id, state, "lease_expired", now).await?;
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
        let rows: Vec<(String, JobState)> = sqlx::query_as(q(&format!(
            "SELECT id, state FROM jobs WHERE lease_owner LIKE ? ESCAPE '\\' \
             AND state IN ('sketching', 'planning', 'drawing'){FOR_UPDATE}",
        )))
        .bind(&pattern)
        .fetch_all(&mut *tx)
        .await?;
        for (id, state) in &rows {
            drop_lease(&mut tx, id, state.as_str(), "lease_released", now).await?;
        }
        tx.commit().await?;
        self.bump();
        Ok(rows.len() as u64)
    }

    /// Claims a `drawing` job nobody holds (its service died mid-drawing) for reconciliation.
    /// A job whose robot has a lease is left to the lease's live holder (`owner` starts with
    /// this instance's name and a `/`): only it may adopt the drawing, having fenced the dead
    /// driver out first; while nobody holds the robot the job waits for the next holder.
    pub async fn claim_orphan_drawing(
        &self,
        owner: &str,
        lease_ms: i64,
    ) -> Result<Option<JobRow>, StoreError> {
        let now = now_ms();
        let instance = owner.split('/').next().unwrap_or(owner);
        let job: Option<JobRow> = sqlx::query_as(q(&format!(
            "UPDATE jobs SET lease_owner = ?1, lease_until = ?2, updated_at = ?3 \
             WHERE seq = (SELECT seq FROM jobs WHERE state = 'drawing' AND lease_owner IS NULL \
               AND NOT EXISTS (SELECT 1 FROM robot_leases r WHERE r.robot_id = jobs.robot_id \
                 AND (COALESCE(r.owner, '') <> ?4 OR COALESCE(r.lease_until, 0) < ?3) \
                 AND EXISTS (SELECT 1 FROM robots b WHERE b.id = jobs.robot_id)) \
               ORDER BY seq LIMIT 1{SKIP_LOCKED}) \
             AND state = 'drawing' AND lease_owner IS NULL RETURNING {JOB_COLUMNS}"
        )))
        .bind(owner)
        .bind(now + lease_ms)
        .bind(now)
        .bind(instance)
        .fetch_optional(&self.write)
        .await?;
        if job.is_some() {
            self.bump();
        }
        Ok(job)
    }

    /// Deletes photos and face crops that retention no longer allows: of jobs that have a
    /// sketch or are final, last changed before `cutoff_ms`.
    pub async fn purge_inputs(&self, cutoff_ms: i64) -> Result<u64, StoreError> {
        let r = sqlx::query(q(
            "DELETE FROM artifacts WHERE kind IN ('photo', 'face') AND job_id IN \
             (SELECT id FROM jobs WHERE updated_at < ? AND (state IN ('done','failed','canceled') \
              OR EXISTS (SELECT 1 FROM artifacts s WHERE s.job_id = jobs.id AND s.kind = 'sketch')))",
        ))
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
        Ok(sqlx::query_as(q(
            "SELECT content_type, data FROM artifacts WHERE job_id = ? AND kind = ?",
        ))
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
        Ok(sqlx::query_as(q(
            "SELECT id, job_id, at, kind, robot_id, detail FROM events WHERE job_id = ? ORDER BY id",
        ))
        .bind(job_id)
        .fetch_all(&self.read)
        .await?)
    }
}
