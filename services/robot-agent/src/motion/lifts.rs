//! Exact pen lifts for the executor's controlled stops: from wherever the arm is, straight up
//! along the board normal, on the drawing's IK branch and fixed tool orientation.

use super::MotionPlanner;
use crate::kinematics::IkFailure;
use crate::model::Joints;

/// Largest joint change (rad) allowed between two 1 mm lift steps; more is a branch flip.
const MAX_LIFT_STEP_RAD: f64 = 0.2;

/// Why the pen cannot be lifted from a pose.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum LiftError {
    #[error("no IK solution lifting the pen to {depth_mm:.1} mm: {failure:?}")]
    NoSolution { depth_mm: f64, failure: IkFailure },
    #[error("lifting the pen would swing a joint by {jump_rad:.2} rad")]
    Swing { jump_rad: f64 },
    #[error("no joint solution lifting the pen to {depth_mm:.1} mm")]
    Diverged { depth_mm: f64 },
}

impl MotionPlanner {
    /// Joint poses moving the pen tip from `q` along the board normal in 1 mm steps until it
    /// is `clearance_mm` clear of the board; empty when it already is.
    ///
    /// The steps are offsets from the IK pose of where the tip is now, applied to `q` itself:
    /// the lift starts exactly where the arm is, even if that differs from the planner's exact
    /// solution by interpolation.
    pub fn lift_path(&self, q: &Joints, clearance_mm: f64) -> Result<Vec<Joints>, LiftError> {
        let c = self.contact(q);
        let target = -clearance_mm.abs();
        if c.depth_mm <= target {
            return Ok(Vec::new());
        }
        let steps = (c.depth_mm - target).ceil().max(1.0) as usize;
        let solve = |depth_mm: f64, q_ref: &Joints| {
            let tip = self.board.point(c.canvas_mm, depth_mm);
            self.arm
                .ik_branch(&self.arm.dh_target(&tip, &self.flange_rot), self.branch, q_ref)
                .map(|s| s.q)
                .map_err(|failure| LiftError::NoSolution { depth_mm, failure })
        };
        let base = solve(c.depth_mm, q)?;
        let mut prev = base;
        let mut out = Vec::with_capacity(steps);
        for s in 1..=steps {
            let depth = c.depth_mm + (target - c.depth_mm) * s as f64 / steps as f64;
            let sol = solve(depth, &prev)?;
            let jump = (0..prev.len()).map(|j| (sol[j] - prev[j]).abs()).fold(0.0, f64::max);
            if jump > MAX_LIFT_STEP_RAD {
                return Err(LiftError::Swing { jump_rad: jump });
            }
            prev = sol;
            out.push(std::array::from_fn(|j| q[j] + sol[j] - base[j]));
        }
        Ok(out)
    }
}

#[cfg(test)]
mod tests {
    use crate::motion::{MotionConfig, MotionPlanner};

    fn planner() -> MotionPlanner {
        MotionPlanner::new(&MotionConfig::default()).unwrap()
    }

    #[test]
    fn a_pressed_pen_is_lifted_straight_up_to_the_clearance() {
        let p = planner();
        let tip = p.board.point([100.0, 150.0], 2.0);
        let pressed = p.solve(&tip, &p.home_joints()).unwrap().q;
        let before = p.contact(&pressed);
        let path = p.lift_path(&pressed, 10.0).unwrap();
        let mut depth = before.depth_mm;
        for q in &path {
            let c = p.contact(q);
            assert!(depth - c.depth_mm <= 1.0 + 1e-6, "steps of at most 1 mm upwards");
            depth = c.depth_mm;
            assert!((c.canvas_mm[0] - before.canvas_mm[0]).abs() < 1e-3);
            assert!((c.canvas_mm[1] - before.canvas_mm[1]).abs() < 1e-3);
        }
        let end = p.contact(path.last().unwrap());
        assert!((end.depth_mm + 10.0).abs() < 1e-3, "{}", end.depth_mm);
    }

    #[test]
    fn a_pen_already_clear_needs_no_lift() {
        let p = planner();
        assert!(p.lift_path(&p.home_joints(), 5.0).unwrap().is_empty());
    }
}
