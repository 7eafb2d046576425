//! How much one `plan` call may cost and when it must give up: a duration and sample bound
//! checked once the path is timed (before any sample is allocated), and a cancellation check
//! polled in the loops that grow with the plan.

use super::MotionError;

/// Bounds of one Draw, checked before any planning work (counts) or before any sampling
/// (duration, samples). A portrait is 25–300 strokes, at most ~20k points and minutes of
/// drawing; the defaults leave a wide margin above that and none for a plan meant to tie the
/// arm up for hours.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PlanLimits {
    pub max_strokes: usize,
    pub max_points_per_stroke: usize,
    /// Points over all strokes.
    pub max_points: usize,
    /// Longest drawing (s), estimated from the path length first and then as timed.
    pub max_duration_s: f64,
    /// Most controller samples of one trajectory.
    pub max_samples: usize,
}

impl Default for PlanLimits {
    fn default() -> Self {
        PlanLimits {
            max_strokes: 2_000,
            max_points_per_stroke: 10_000,
            max_points: 50_000,
            max_duration_s: 1_800.0,
            max_samples: 1_000_000,
        }
    }
}

impl PlanLimits {
    /// Every limit must be positive; returns the name of the first that is not.
    pub fn validate(&self) -> Result<(), &'static str> {
        let counts = [
            ("max_strokes", self.max_strokes),
            ("max_points_per_stroke", self.max_points_per_stroke),
            ("max_points", self.max_points),
            ("max_samples", self.max_samples),
        ];
        if let Some((name, _)) = counts.iter().find(|(_, v)| *v == 0) {
            return Err(name);
        }
        if !(self.max_duration_s.is_finite() && self.max_duration_s > 0.0) {
            return Err("max_duration_s");
        }
        Ok(())
    }
}

/// Bounds of one [`super::MotionPlanner::plan_within`] call.
#[derive(Clone, Copy)]
pub struct PlanBudget<'a> {
    /// Longest drawing accepted (s).
    pub max_duration_s: f64,
    /// Most controller samples a trajectory may have.
    pub max_samples: usize,
    /// Polled between strokes and pieces; true stops planning with [`MotionError::Cancelled`].
    pub cancelled: &'a (dyn Fn() -> bool + Sync),
    /// Plan on the calling thread only. A long drawing is otherwise planned on two threads
    /// where there are two cores. Use it for what is planned while the arm draws: nobody
    /// waits for that answer, and a second busy core would compete with the set-point loop.
    pub one_thread: bool,
}

impl std::fmt::Debug for PlanBudget<'_> {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("PlanBudget")
            .field("max_duration_s", &self.max_duration_s)
            .field("max_samples", &self.max_samples)
            .field("one_thread", &self.one_thread)
            .finish_non_exhaustive()
    }
}

fn never() -> bool {
    false
}

impl PlanBudget<'static> {
    /// No bounds and no cancellation (offline planning, tests).
    pub const UNLIMITED: PlanBudget<'static> = PlanBudget {
        max_duration_s: f64::INFINITY,
        max_samples: usize::MAX,
        cancelled: &never,
        one_thread: false,
    };
}

impl PlanBudget<'_> {
    pub(super) fn check_cancelled(&self) -> Result<(), MotionError> {
        if (self.cancelled)() { Err(MotionError::Cancelled) } else { Ok(()) }
    }

    /// The timed drawing against the bounds, before it is sampled.
    pub(super) fn check_timed(&self, duration_s: f64, dt_s: f64) -> Result<(), MotionError> {
        // A NaN duration is over any bound.
        if duration_s.is_nan() || duration_s > self.max_duration_s {
            return Err(MotionError::TooLong {
                quantity: "duration (s)",
                value: duration_s,
                limit: self.max_duration_s,
            });
        }
        let samples = (duration_s / dt_s).ceil() + 1.0;
        if samples.is_nan() || samples > self.max_samples as f64 {
            return Err(MotionError::TooLong {
                quantity: "controller samples",
                value: samples,
                limit: self.max_samples as f64,
            });
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use std::sync::atomic::{AtomicUsize, Ordering};

    use super::*;
    use crate::motion::{MotionConfig, MotionPlanner, PenOverrides};

    fn lines(n: usize) -> Vec<Vec<[f64; 2]>> {
        (0..n)
            .map(|i| vec![[30.0, 30.0 + 10.0 * i as f64], [150.0, 30.0 + 10.0 * i as f64]])
            .collect()
    }

    #[test]
    fn a_cancelled_budget_stops_planning_at_the_next_check() {
        let p = MotionPlanner::new(&MotionConfig::default()).unwrap();
        let polls = AtomicUsize::new(0);
        // Cancelled from the third poll on: planning has started and must stop there.
        let cancelled = || polls.fetch_add(1, Ordering::SeqCst) >= 2;
        let budget = PlanBudget { cancelled: &cancelled, ..PlanBudget::UNLIMITED };
        let e = p.plan_within(&lines(10), [0.0, 0.0], &PenOverrides::default(), &budget);
        assert_eq!(e.unwrap_err(), MotionError::Cancelled);
        assert_eq!(polls.load(Ordering::SeqCst), 3, "no work after the cancelling poll");
    }

    #[test]
    fn a_drawing_over_the_bounds_is_refused_before_sampling() {
        let p = MotionPlanner::new(&MotionConfig::default()).unwrap();
        let pen = PenOverrides::default();
        let t = p.plan(&lines(3), [0.0, 0.0], &pen).unwrap();
        let exact = PlanBudget {
            max_duration_s: t.duration_s + 1e-6,
            max_samples: t.joints.len(),
            ..PlanBudget::UNLIMITED
        };
        assert_eq!(p.plan_within(&lines(3), [0.0, 0.0], &pen, &exact).unwrap().joints, t.joints);
        let short = PlanBudget { max_duration_s: t.duration_s * 0.9, ..exact };
        match p.plan_within(&lines(3), [0.0, 0.0], &pen, &short).unwrap_err() {
            MotionError::TooLong { quantity: "duration (s)", value, limit } => {
                assert!(value > limit, "{value} {limit}");
            }
            other => panic!("{other}"),
        }
        let few = PlanBudget { max_samples: t.joints.len() - 1, ..exact };
        let e = p.plan_within(&lines(3), [0.0, 0.0], &pen, &few).unwrap_err();
        assert!(matches!(e, MotionError::TooLong { quantity: "controller samples", .. }), "{e}");
        assert!(e.to_string().contains(&format!("limit {}", t.joints.len() - 1)), "{e}");
    }
}
