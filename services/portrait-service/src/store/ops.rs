//! What the operator page reads and does beyond the visitor's API: the live queue, a failed
//! job sent round again, and the day's numbers from the job table itself.

use std::collections::BTreeMap;

use super::{ArtifactKind, JobRow, JobState, Store, StoreError};
use crate::model::now_ms;

/// Outcome of [`Store::retry`].
#[derive(Debug)]
pub enum RetryOutcome {
    NotFound,
    /// Only failed or canceled jobs go round again.
    NotFinished(JobRow),
    /// Neither a plan, a sketch nor the face crop is left to start from.
    InputsGone(JobRow),
    Retried {
        from: JobState,
        job: JobRow,
    },
}

/// Medians and counts over the jobs created since a moment.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct DayStats {
    pub done: i64,
    pub failed: i64,
    pub canceled: i64,
    /// Upload to finished drawing, seconds.
    pub median_time_to_portrait_s: Option<f64>,
    /// face, sketch, strokes, planning, ik (ms) and draw (ms, first stroke to done).
    pub stage_median_ms: BTreeMap<&'static str, f64>,
    pub done_by_robot: BTreeMap<String, i64>,
}

fn median(mut v: Vec<f64>) -> Option<f64> {
    v.retain(|x| x.is_finite());
    if v.is_empty() {
        return None;
    }
    v.sort_by(f64::total_cmp);
    let n = v.len();
    Some(if n % 2 == 1 { v[n / 2] } else { (v[n / 2 - 1] + v[n / 2]) / 2.0 })
}

/// At most this many jobs enter one day's numbers (a busy venue does a few hundred).
const STATS_ROWS: i64 = 50_000;

impl Store {
    /// Jobs not yet final, oldest first (the queue as the dispatcher sees it), at most `limit`.
    pub async fn active_jobs(&self, limit: i64) -> Result<Vec<JobRow>, StoreError> {
        let sql = format!(
            "{} WHERE state IN ('queued','sketching','planning','ready','drawing') ORDER BY seq LIMIT ?",
            super::jobs::select_jobs()
        );
        Ok(sqlx::query_as(&sql).bind(limit).fetch_all(&self.read).await?)
    }

    /// Sends a failed or canceled job round again from the furthest stage whose input is
    /// still stored: the plan (straight to a robot), the sketch (planning) or the face crop
    /// (sketching). Attempts start from zero.
    pub async fn retry(&self, id: &str) -> Result<RetryOutcome, StoreError> {
        let mut tx = self.begin().await?;
        let row: Option<(String,)> = sqlx::query_as("SELECT state FROM jobs WHERE id = ?")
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
        let kinds: Vec<(String,)> = sqlx::query_as("SELECT kind FROM artifacts WHERE job_id = ?")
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
        sqlx::query(
            "UPDATE jobs SET state = ?, lease_owner = NULL, lease_until = NULL, attempts = 0, \
             robot_id = NULL, avoid_robot_id = NULL, strokes_done = 0, draw_started_at = NULL, \
             error_code = NULL, error_message = NULL, updated_at = ? WHERE id = ?",
        )
        .bind(to.as_str())
        .bind(now)
        .bind(id)
        .execute(&mut *tx)
        .await?;
        // A half-finished sheet from the failed attempt is not this job's drawing any more.
        sqlx::query("DELETE FROM artifacts WHERE job_id = ? AND kind = ?")
            .bind(id)
            .bind(ArtifactKind::Drawing.as_str())
            .execute(&mut *tx)
            .await?;
        sqlx::query(
            "INSERT INTO events (job_id, at, kind, robot_id, detail) VALUES (?, ?, 'retried', NULL, ?)",
        )
        .bind(id)
        .bind(now)
        .bind(format!("was {from}, restarts at {to}"))
        .execute(&mut *tx)
        .await?;
        tx.commit().await?;
        self.bump();
        let job = self.get_job_writer(id).await?.ok_or(sqlx::Error::RowNotFound)?;
        Ok(RetryOutcome::Retried { from, job })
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
        let rows: Vec<Row> = sqlx::query_as(
            "SELECT state, created_at, updated_at, robot_id, face_ms, sketch_ms, strokes_ms, \
             planning_ms, ik_ms, draw_started_at FROM jobs WHERE created_at >= ? \
             AND state IN ('done','failed','canceled') ORDER BY seq DESC LIMIT ?",
        )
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
        let (waiting, drawing): (i64, i64) = sqlx::query_as(
            "SELECT COALESCE(SUM(state IN ('queued','sketching','planning','ready')), 0), \
             COALESCE(SUM(state = 'drawing'), 0) FROM jobs WHERE state NOT IN ('done','failed','canceled')",
        )
        .fetch_one(&self.read)
        .await?;
        Ok((waiting, drawing))
    }
}

#[cfg(test)]
mod tests {
    use super::median;

    #[test]
    fn median_of_odd_even_and_empty() {
        assert_eq!(median(vec![3.0, 1.0, 2.0]), Some(2.0));
        assert_eq!(median(vec![4.0, 1.0, 2.0, 3.0]), Some(2.5));
        assert_eq!(median(vec![]), None);
        assert_eq!(median(vec![f64::NAN]), None);
    }
}
