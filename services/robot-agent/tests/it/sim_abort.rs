//! Controlled stops on real planned trajectories: aborting anywhere (approach, travel, lowering,
//! tracing, lifting) never makes the simulated controller see a limit violation, and always
//! ends with the pen lifted clear of the board.

use std::cell::Cell;
use std::sync::Arc;

use robot_agent::Driver as _;
use robot_agent::MotionConfig;
use robot_agent::{ArmModel, ExecSettings, Outcome, Progress, ProgressSink, StopSignal, execute};
use robot_agent::{MotionPlanner, PenOverrides};
use robot_agent::{SimConfig, SimDriver};

/// Reports the client gone after `n` checks (one per streamed set-point).
struct GoneAfter(Cell<usize>, usize);
impl ProgressSink for GoneAfter {
    fn send(&self, _: Progress) {}
    fn closed(&self) -> bool {
        self.0.set(self.0.get() + 1);
        self.0.get() > self.1
    }
}

fn waves() -> Vec<Vec<[f64; 2]>> {
    (0..6)
        .map(|i| {
            (0..40)
                .map(|k| {
                    let x = 30.0 + 3.5 * k as f64;
                    [x, 40.0 + 35.0 * i as f64 + 4.0 * (x / 25.0 * std::f64::consts::TAU).sin()]
                })
                .collect()
        })
        .collect()
}

#[test]
fn aborting_anywhere_stays_within_limits_and_lifts_the_pen() {
    for model in [robot_agent::RobotModel::Arm95, robot_agent::RobotModel::Ur5e] {
        let args = MotionConfig { robot_model: model, ..MotionConfig::default() };
        let planner = Arc::new(MotionPlanner::new(&args).unwrap());
        let traj = planner.plan(&waves(), [105.0, 150.0], &PenOverrides::default()).unwrap();
        let arm: &dyn ArmModel = &*planner;
        let lift = planner.board().lift_mm;
        // Tight tolerances: the controlled stop must respect the limits the planner promised.
        let cfg = SimConfig {
            speed: 1e6,
            limits: arm.limits(),
            velocity_tolerance: 0.01,
            acceleration_tolerance: 0.02,
            ..SimConfig::default()
        };
        let mut sim = SimDriver::new(cfg, planner.home_joints());
        let settings = ExecSettings { lift_clearance_mm: lift, ..ExecSettings::default() };
        let n = traj.joints.len();
        let mut pressed_stops = 0;
        for i in 0..60 {
            let at = 1 + i * n / 60;
            let ex = execute(
                &mut sim,
                arm,
                &traj,
                &StopSignal::default(),
                &GoneAfter(Cell::new(0), at),
                &mut |_, _| {},
                settings,
            );
            assert!(
                matches!(ex.outcome, Outcome::Aborted { .. }),
                "{model:?} stop {i} at {at}: {:?}",
                ex.outcome
            );
            let q = sim.last_actual().unwrap();
            let c = planner.contact(&q);
            assert!(c.depth_mm < -lift + 0.5, "{model:?} stop {i}: pen not lifted: {c:?}");
            if ex.setpoints > 0 && traj.pen_down.get(at.saturating_sub(1)).copied().unwrap_or(false)
            {
                pressed_stops += 1;
            }
        }
        // The sweep did stop while the pen was drawing, not only in the air.
        assert!(pressed_stops > 5, "{model:?}: {pressed_stops}");
    }
}
