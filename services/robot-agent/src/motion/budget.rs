//! How much one `plan` call may cost and when it must give up: a duration and sample bound
//! checked once the path is timed (before any sample is allocated), and a cancellation check
//! polled in the loops that grow with the plan.

use super::MotionError;

/// Bounds of one [`super::MotionPlanner::plan_within`] call.
#[derive(Clone, Copy)]
pub struct PlanBudget<'a> {
    /// Longest drawing accepted (s).
    pub max_duration_s: f64,
    /// Most controller samples a trajectory may have.
    pub max_samples: usize,
    /// Polled between strokes and pieces; true stops planning with [`MotionError::Cancelled`].
    pub cancelled: &'a (dyn Fn() -> bool + Sync),
}

impl std::fmt::Debug for PlanBudget<'_> {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("PlanBudget")
            .field("max_duration_s", &self.max_duration_s)
            .field("max_samples", &self.max_samples)
            .finish_non_exhaustive()
    }
}

fn never() -> bool {
    false
}

impl PlanBudget<'static> {
    /// No bounds and no cancellation (offline planning, tests).
    pub const UNLIMITED: PlanBudget<'static> =
        PlanBudget { max_duration_s: f64::INFINITY, max_samples: usize::MAX, cancelled: &never };
}

impl PlanBudget<'_> {
    pub(super) fn check_cancelled(&self) -> Result<(), MotionError> {
        if (self.cancelled)() { Err(MotionError::Cancelled) } else { Ok(()) }
    }

    /// The timed drawing against the bounds, before it is sampled.
    pub(super) fn check_timed(&self, duration_s: f64, dt_s: f64) -> Result<(), MotionError> {
        if !(duration_s <= self.max_duration_s) {
            return Err(MotionError::TooLong {
                quantity: "duration (s)",
                value: duration_s,
                limit: self.max_duration_s,
            });
        }
        let samples = (duration_s / dt_s).ceil() + 1.0;
        if !(samples <= self.max_samples as f64) {
            return Err(MotionError::TooLong {
                quantity: "controller samples",
                value: samples,
                limit: self.max_samples as f64,
            });
        }
        Ok(())
    }
}
