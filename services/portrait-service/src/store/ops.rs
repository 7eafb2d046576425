//! What the operator page reads and does beyond the visitor's API: the live queue, a failed
//! job sent round again, and the day's numbers from the job table itself.

use std::collections::BTreeMap;

use super::{JobRow, JobState};

/// Outcome of [`Store::retry`](super::Store::retry).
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

/// Outcome of [`Store::restart`](super::Store::restart).
#[derive(Debug)]
pub enum RestartOutcome {
    NotFound,
    /// Only failed or canceled drawings restart part-way.
    NotRestartable(JobRow),
    /// The stroke is not in the plan (`strokes_total` strokes).
    NoSuchStroke(JobRow),
    /// The plan is gone (expired or never made).
    PlanGone(JobRow),
    Restarted(JobRow),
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

pub(super) fn median(mut v: Vec<f64>) -> Option<f64> {
    v.retain(|x| x.is_finite());
    if v.is_empty() {
        return None;
    }
    v.sort_by(f64::total_cmp);
    let n = v.len();
    Some(if n % 2 == 1 { v[n / 2] } else { (v[n / 2 - 1] + v[n / 2]) / 2.0 })
}

/// At most this many jobs enter one day's numbers (a busy venue does a few hundred).
pub(super) const STATS_ROWS: i64 = 50_000;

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
