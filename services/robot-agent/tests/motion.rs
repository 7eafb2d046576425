//! Planner integration tests: reachability of the default board, limits on the sampled
//! trajectory (finite differences), blends, refusals with stroke indices, ink vs plan.

use robot_agent::config::{MotionArgs, RobotModel};
use robot_agent::motion::{MotionError, MotionPlanner, PenOverrides, Phase, Trajectory};
use robot_agent::render::render_trajectory;

fn planner(model: RobotModel) -> MotionPlanner {
    MotionPlanner::from_args(&MotionArgs { robot_model: model, ..MotionArgs::default() })
        .expect("planner")
}

/// A wavy stroke family covering the canvas.
fn curvy_plan(n_strokes: usize, pts: usize, w: f64, h: f64) -> Vec<Vec<[f64; 2]>> {
    (0..n_strokes)
        .map(|i| {
            let y0 = 15.0 + (h - 30.0) * i as f64 / n_strokes.max(2) as f64;
            (0..pts)
                .map(|k| {
                    let t = k as f64 / (pts - 1) as f64;
                    let x = 15.0 + (w - 30.0) * t;
                    let y = y0 + 6.0 * (t * 12.0 + i as f64).sin();
                    [x, y.clamp(0.0, h)]
                })
                .collect()
        })
        .collect()
}

fn check_limits(p: &MotionPlanner, t: &Trajectory) {
    let lim = p.limits();
    let dt = t.dt_s;
    let q = &t.joints;
    let mut vmax: f64 = 0.0;
    let mut amax: f64 = 0.0;
    for i in 0..q.len() {
        for j in 0..6 {
            assert!(q[i][j] >= lim.position_min[j] && q[i][j] <= lim.position_max[j]);
            if i + 1 < q.len() {
                let v = (q[i + 1][j] - q[i][j]).abs() / dt;
                assert!(
                    v <= lim.velocity[j] * (1.0 + 1e-9),
                    "J{} velocity {v} at sample {i}",
                    j + 1
                );
                vmax = vmax.max(v / lim.velocity[j]);
            }
            if i > 0 && i + 1 < q.len() {
                let a = (q[i + 1][j] - 2.0 * q[i][j] + q[i - 1][j]).abs() / (dt * dt);
                assert!(
                    a <= lim.acceleration[j] * (1.0 + 1e-9),
                    "J{} accel {a} at sample {i}",
                    j + 1
                );
                amax = amax.max(a / lim.acceleration[j]);
            }
        }
    }
    for i in 0..t.tcp.len() - 1 {
        let d: f64 = (0..3).map(|k| (t.tcp[i + 1][k] - t.tcp[i][k]).powi(2)).sum::<f64>().sqrt();
        assert!(
            d / dt * 1e3 <= lim.tool_speed_mm_s * (1.0 + 1e-9),
            "tool speed {} at {i}",
            d / dt * 1e3
        );
    }
    eprintln!("peak velocity ratio {vmax:.3}, peak acceleration ratio {amax:.3}");
}

#[test]
fn default_boards_are_reachable_and_plans_respect_limits() {
    for model in [RobotModel::Arm95, RobotModel::Ur5e] {
        let p = planner(model);
        assert!(!p.calibrated());
        let [w, h] = p.canvas_mm();
        let plan = curvy_plan(8, 60, w, h);
        let t = p.plan(&plan, [0.0, 0.0], &PenOverrides::default()).expect("plan");
        eprintln!(
            "{}: {} samples, {:.2} s (lower bound {:.2}, stop-and-go {:.2}), planning {:.1} ms",
            p.model_name(),
            t.joints.len(),
            t.duration_s,
            t.lower_bound_s,
            t.stop_and_go_s,
            t.planning_ms
        );
        check_limits(&p, &t);
        assert!(t.duration_s >= t.lower_bound_s);
        if model == RobotModel::Arm95 {
            assert!(
                t.stop_and_go_s >= 2.0 * t.duration_s,
                "{} vs {}",
                t.stop_and_go_s,
                t.duration_s
            );
        }
        assert_eq!(t.stroke_spans.len(), plan.len());
        // Starts and ends at rest above home.
        assert_eq!(t.joints[0], p.home_joints());
        assert!(
            robot_agent::kinematics::joint_distance(t.joints.last().unwrap(), &p.home_joints())
                < 1e-9
        );
        let ink = render_trajectory(&p, &t);
        for s in &plan {
            for pt in s {
                assert!(ink.is_inked_near(*pt, 0.3), "no ink at {pt:?}");
            }
        }
    }
}

#[test]
fn outside_canvas_is_invalid_input_with_indices() {
    let p = planner(RobotModel::Arm95);
    let plan = vec![vec![[10.0, 10.0], [20.0, 20.0]], vec![[10.0, 10.0], [500.0, 20.0]]];
    let e = p.plan(&plan, [0.0, 0.0], &PenOverrides::default()).unwrap_err();
    assert!(e.is_invalid_input());
    assert!(matches!(e, MotionError::InvalidPlan { stroke: Some(1), point: Some(1), .. }), "{e}");
    let _ = Phase::Trace;
}
