//! The operator's queries, written once for both backends.

use super::{Backend, FOR_UPDATE, PG, SKIP_LOCKED, q};
use crate::model::now_ms;
use crate::store::jobs::select_jobs;
use crate::store::ops::{STATS_ROWS, median};
use crate::store::{
    ArtifactKind, DayStats, JobRow, JobState, RestartOutcome, RetryOutcome, StoreError,
};

impl Backend {
    /// Jobs not yet final, oldest first (the queue as the dispatcher sees it), at most `limit`.
    pub async fn active_jobs(&self, limit: i64) -> Result<Vec<JobRow>, StoreError> {
        let sql = format!(
            "{} WHERE state IN ('queued','sketching','planning','ready','drawing') ORDER BY seq LIMIT ?",
            select_jobs()
        );
        Ok(sqlx::query_as(q(&sql)).bind(limit).fetch_all(&self.read).await?)
    }

    /// Sends a failed or canceled job round again from the furthest stage whose input is
    /// still stored: the plan (straight to a robot), the sketch (planning) or the face crop
    /// (sketching). Attempts start from zero.
    pub async fn retry(&self, id: &str) -> Result<RetryOutcome, StoreError> {
        let mut tx = self.begin().await?;
        let row: Option<(String,)> =
            sqlx::query_as(q(&format!("SELECT state FROM jobs WHERE id = ?{FOR_UPDATE}")))
                .bind(id)
                .fetch_optional(&mut *tx)
                .await?;
        let Some((state,)) = row else {
            tx.rollback().await?;
            return Ok(RetryOutcome::NotFound);
        };
        let from = JobState::parse(&state).unwrap_or(JobState::Failed);
        if !matches!(from, JobState::Failed | JobState::Canceled) {
            tx.rollback().await?;
            let job = self.get_job_writer(id).await?.ok_or(sqlx::Error::RowNotFound)?;
            return Ok(RetryOutcome::NotFinished(job));
        }
        let kinds: Vec<(String,)> =
            sqlx::query_as(q("SELECT kind FROM artifacts WHERE job_id = ?"))
                .bind(id)
                .fetch_all(&mut *tx)
                .await?;
        let has = |k: ArtifactKind| kinds.iter().any(|(x,)| x == k.as_str());
        let to = if has(ArtifactKind::PlanJson) {
            JobState::Ready
        } else if has(ArtifactKind::Sketch) {
            JobState::Planning
        } else if has(ArtifactKind::Face) {
            JobState::Queued
        } else {
            tx.rollback().await?;
            let job = self.get_job_writer(id).await?.ok_or(sqlx::Error::RowNotFound)?;
            return Ok(RetryOutcome::InputsGone(job));
        };
        let now = now_ms();
        sqlx::query(q(
            "UPDATE jobs SET state = ?, lease_owner = NULL, lease_until = NULL, attempts = 0, \
             robot_id = NULL, avoid_robot_id = NULL, strokes_done = 0, draw_started_at = NULL, \
             error_code = NULL, error_message = NULL, updated_at = ?, first_stroke = 0, \
             paused_at = NULL WHERE id = ?",
        ))
        .bind(to.as_str())
        .bind(now)
        .bind(id)
        .execute(&mut *tx)
        .await?;
        // A half-finished sheet from the failed attempt is not this job's drawing any more.
        sqlx::query(q("DELETE FROM artifacts WHERE job_id = ? AND kind = ?"))
            .bind(id)
            .bind(ArtifactKind::Drawing.as_str())
            .execute(&mut *tx)
            .await?;
        sqlx::query(q(
            "INSERT INTO events (job_id, at, kind, robot_id, detail) VALUES (?, ?, 'retried', NULL, ?)",
        ))
        .bind(id)
        .bind(now)
        .bind(format!("was {from}, restarts at {to}"))
        .execute(&mut *tx)
        .await?;
        tx.commit().await?;
        self.bump_final();
        let job = self.get_job_writer(id).await?.ok_or(sqlx::Error::RowNotFound)?;
        Ok(RetryOutcome::Retried { from, job })
    }

    /// Records that the drawing of `id` is paused with `stroke` next (`Some`) or resumed
    /// (`None`), with an event; only a drawing job, and only a change (the dispatcher and the
    /// operator's call may both report the same pause). True when something changed.
    pub async fn set_paused(
        &self,
        id: &str,
        paused: Option<i64>,
        detail: &str,
    ) -> Result<bool, StoreError> {
        let mut tx = self.begin().await?;
        let now = now_ms();
        let r = match paused {
            Some(stroke) => {
                let sql = format!(
                    "UPDATE jobs SET paused_at = ?, strokes_done = {}(strokes_done, ?), \
                     updated_at = ? WHERE id = ? AND state = 'drawing' AND paused_at IS NULL",
                    if PG { "GREATEST" } else { "MAX" }
                );
                sqlx::query(q(&sql))
                    .bind(now)
                    .bind(stroke)
                    .bind(now)
                    .bind(id)
                    .execute(&mut *tx)
                    .await?
            }
            None => {
                sqlx::query(q(
                    // The drawing's clock (for the time left) does not count the pause.
                    "UPDATE jobs SET draw_started_at = draw_started_at + (? - paused_at), \
                     paused_at = NULL, updated_at = ? \
                     WHERE id = ? AND state = 'drawing' AND paused_at IS NOT NULL",
                ))
                .bind(now)
                .bind(now)
                .bind(id)
                .execute(&mut *tx)
                .await?
            }
        };
        let kind = if paused.is_some() { "paused" } else { "resumed" };
        let event = sqlx::query(q("INSERT INTO events (job_id, at, kind, robot_id, detail) \
             SELECT id, ?, ?, robot_id, ? FROM jobs WHERE id = ?"))
        .bind(now)
        .bind(kind)
        .bind(detail)
        .bind(id);
        self.one_row_then(tx, r.rows_affected(), event).await
    }

    pub async fn draw_from_start(&self, id: &str, reason: &str) -> Result<bool, StoreError> {
        let mut tx = self.begin().await?;
        let now = now_ms();
        let r = sqlx::query(q(
            "UPDATE jobs SET first_stroke = 0, strokes_done = 0, robot_id = NULL, updated_at = ? \
             WHERE id = ? AND state = 'ready' AND first_stroke > 0",
        ))
        .bind(now)
        .bind(id)
        .execute(&mut *tx)
        .await?;
        let event = sqlx::query(q(
            "INSERT INTO events (job_id, at, kind, robot_id, detail) VALUES (?, ?, 'requeued', NULL, ?)",
        ))
        .bind(id)
        .bind(now)
        .bind(reason);
        self.one_row_then(tx, r.rows_affected(), event).await
    }

    /// Ends a transaction whose update changed `changed` rows: when that was the one row, with
    /// `event` written and committed; otherwise rolled back. Whether it was.
    async fn one_row_then<'q>(
        &self,
        mut tx: sqlx::Transaction<'static, super::Db>,
        changed: u64,
        event: sqlx::query::Query<'q, super::Db, <super::Db as sqlx::Database>::Arguments<'q>>,
    ) -> Result<bool, StoreError> {
        if changed != 1 {
            tx.rollback().await?;
            return Ok(false);
        }
        event.execute(&mut *tx).await?;
        tx.commit().await?;
        self.bump();
        Ok(true)
    }

    /// Sends a failed or canceled drawing back to its robot to continue from stroke
    /// `from_stroke` (the strokes before it stay on the sheet): `ready`, attempts from zero,
    /// the partial drawing kept to be completed.
    pub async fn restart(&self, id: &str, from_stroke: i64) -> Result<RestartOutcome, StoreError> {
        let Some(job) = self.get_job_writer(id).await? else {
            return Ok(RestartOutcome::NotFound);
        };
        if !matches!(job.state(), JobState::Failed | JobState::Canceled) {
            return Ok(RestartOutcome::NotRestartable(job));
        }
        if !job.has_artifact(ArtifactKind::PlanJson) {
            return Ok(RestartOutcome::PlanGone(job));
        }
        if from_stroke < 0 || from_stroke >= job.strokes_total {
            return Ok(RestartOutcome::NoSuchStroke(job));
        }
        // The update re-checks the state: a concurrent retry or restart wins once.
        let mut tx = self.begin().await?;
        let now = now_ms();
        let r = sqlx::query(q(
            "UPDATE jobs SET state = 'ready', lease_owner = NULL, lease_until = NULL, attempts = 0, \
             avoid_robot_id = NULL, strokes_done = ?, first_stroke = ?, draw_started_at = NULL, \
             paused_at = NULL, error_code = NULL, error_message = NULL, updated_at = ? \
             WHERE id = ? AND state IN ('failed', 'canceled')",
        ))
        .bind(from_stroke)
        .bind(from_stroke)
        .bind(now)
        .bind(id)
        .execute(&mut *tx)
        .await?;
        if r.rows_affected() != 1 {
            tx.rollback().await?;
            return Ok(RestartOutcome::NotRestartable(job));
        }
        sqlx::query(q(
            "INSERT INTO events (job_id, at, kind, robot_id, detail) VALUES (?, ?, 'restarted', ?, ?)",
        ))
        .bind(id)
        .bind(now)
        .bind(job.robot_id.as_deref())
        .bind(format!("was {}, continues from stroke {from_stroke}", job.state()))
        .execute(&mut *tx)
        .await?;
        tx.commit().await?;
        self.bump_final();
        let job = self.get_job_writer(id).await?.ok_or(sqlx::Error::RowNotFound)?;
        Ok(RestartOutcome::Restarted(job))
    }

    /// Deletes every artifact (sketch, plan, drawing, and any photo left) of the final jobs
    /// last changed before `cutoff_ms`, and marks them expired. The jobs themselves stay.
    pub async fn expire_artifacts(&self, cutoff_ms: i64) -> Result<u64, StoreError> {
        let mut tx = self.begin().await?;
        let ids: Vec<(String,)> = sqlx::query_as(q(&format!(
            "SELECT id FROM jobs WHERE updated_at < ? AND state IN ('done','failed','canceled') \
             AND artifacts_expired_at IS NULL LIMIT 1000{SKIP_LOCKED}"
        )))
        .bind(cutoff_ms)
        .fetch_all(&mut *tx)
        .await?;
        let now = now_ms();
        for (id,) in &ids {
            sqlx::query(q("DELETE FROM artifacts WHERE job_id = ?"))
                .bind(id)
                .execute(&mut *tx)
                .await?;
            // updated_at stays: expiry is not a change a client waits for.
            sqlx::query(q("UPDATE jobs SET artifacts_expired_at = ? WHERE id = ?"))
                .bind(now)
                .bind(id)
                .execute(&mut *tx)
                .await?;
            sqlx::query(q("INSERT INTO events (job_id, at, kind, robot_id, detail) \
                 VALUES (?, ?, 'artifacts_expired', NULL, NULL)"))
            .bind(id)
            .bind(now)
            .execute(&mut *tx)
            .await?;
        }
        tx.commit().await?;
        if !ids.is_empty() {
            self.bump_final();
            self.incremental_vacuum().await?;
        }
        Ok(ids.len() as u64)
    }

    /// The numbers of the jobs created at or after `since_ms`.
    pub async fn day_stats(&self, since_ms: i64) -> Result<DayStats, StoreError> {
        type Row = (
            String,
            i64,
            i64,
            Option<String>,
            Option<f64>,
            Option<f64>,
            Option<f64>,
            Option<f64>,
            Option<f64>,
            Option<i64>,
        );
        let rows: Vec<Row> = sqlx::query_as(q(
            "SELECT state, created_at, updated_at, robot_id, face_ms, sketch_ms, strokes_ms, \
             planning_ms, ik_ms, draw_started_at FROM jobs WHERE created_at >= ? \
             AND state IN ('done','failed','canceled') ORDER BY seq DESC LIMIT ?",
        ))
        .bind(since_ms)
        .bind(STATS_ROWS)
        .fetch_all(&self.read)
        .await?;
        let mut s = DayStats::default();
        let mut total = Vec::new();
        let mut stages: [(&'static str, Vec<f64>); 6] = [
            ("face", vec![]),
            ("sketch", vec![]),
            ("strokes", vec![]),
            ("planning", vec![]),
            ("ik", vec![]),
            ("draw", vec![]),
        ];
        for (state, created, updated, robot, face, sketch, strokes, planning, ik, started) in rows {
            // Every stage a job went through counts; the drawing and the whole portrait
            // only when it was finished.
            let done = state == "done";
            match state.as_str() {
                "done" => s.done += 1,
                "failed" => s.failed += 1,
                _ => s.canceled += 1,
            }
            let mut draw = None;
            if done {
                total.push((updated - created) as f64 / 1000.0);
                if let Some(r) = robot {
                    *s.done_by_robot.entry(r).or_default() += 1;
                }
                draw = started.map(|t| (updated - t) as f64);
            }
            for (slot, v) in stages.iter_mut().zip([face, sketch, strokes, planning, ik, draw]) {
                if let Some(v) = v {
                    slot.1.push(v);
                }
            }
        }
        s.median_time_to_portrait_s = median(total);
        for (name, v) in stages {
            if let Some(m) = median(v) {
                s.stage_median_ms.insert(name, m);
            }
        }
        Ok(s)
    }

    /// Jobs waiting (queued … ready) and drawing right now.
    pub async fn active_counts(&self) -> Result<(i64, i64), StoreError> {
        let (waiting, drawing): (i64, i64) = sqlx::query_as(q(
            "SELECT COUNT(CASE WHEN state IN ('queued','sketching','planning','ready') THEN 1 END), \
             COUNT(CASE WHEN state = 'drawing' THEN 1 END) FROM jobs WHERE state NOT IN ('done','failed','canceled')",
        ))
        .fetch_one(&self.read)
        .await?;
        Ok((waiting, drawing))
    }
}
