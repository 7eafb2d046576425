//! Planner integration tests: reachability of the default board, limits on the sampled
//! trajectory (finite differences), blends, refusals with stroke indices, ink vs plan.

use robot_agent::render_trajectory;
use robot_agent::{MotionConfig, RobotModel};
use robot_agent::{MotionError, MotionPlanner, PenOverrides, Phase, Trajectory};

fn planner(model: RobotModel) -> MotionPlanner {
    MotionPlanner::new(&MotionConfig { robot_model: model, ..MotionConfig::default() })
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
    // The reported tip is the commanded path; the arm's FK of the sampled joints matches it.
    let arm = p.arm();
    let mut worst: f64 = 0.0;
    for (q, tip) in t.joints.iter().zip(&t.tcp).step_by(7) {
        worst = worst.max((arm.fk_tip(q) - nalgebra::Vector3::from(*tip)).norm());
    }
    assert!(worst < 50e-6, "FK of the samples is {worst} m from the reported tcp");
    eprintln!("tcp vs FK {:.1} µm", worst * 1e6);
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
        assert!(robot_agent::joint_distance(t.joints.last().unwrap(), &p.home_joints()) < 1e-9);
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

use crate::support::portrait;

#[test]
fn portrait_scale_plan_is_drawable_within_limits() {
    let p = planner(RobotModel::Arm95);
    let [w, h] = p.canvas_mm();
    let plan = portrait::portrait(300, 10_000, w, h, 42);
    let t = match p.plan(&plan, [0.0, 0.0], &PenOverrides::default()) {
        Ok(t) => t,
        Err(e) => {
            if let Some(s) = e.stroke() {
                eprintln!("stroke {s}: {:?}", plan[s]);
            }
            panic!("{e}");
        }
    };
    eprintln!(
        "portrait: {:.1} s (pen down {:.1} s), lower bound {:.1} s, stop-and-go {:.1} s, pen-down {:.0} mm, pen-up {:.0} mm",
        t.duration_s, t.pen_down_s, t.lower_bound_s, t.stop_and_go_s, t.pen_down_mm, t.pen_up_mm
    );
    check_limits(&p, &t);
    assert!(t.stop_and_go_s >= 2.0 * t.duration_s);
}

use nalgebra::Vector3;
use robot_agent::{BlendError, PathGrid, auto_radii, blended_grid, validate_radii};

fn mm(points: &[[f64; 2]]) -> Vec<Vector3<f64>> {
    points.iter().map(|p| Vector3::new(p[0] * 1e-3, p[1] * 1e-3, 0.0)).collect()
}

#[test]
fn blend_radii_never_overlap_and_end_at_zero() {
    let pts = mm(&[[0.0, 0.0], [10.0, 0.0], [10.0, 4.0], [20.0, 4.0], [20.0, 30.0]]);
    assert!(validate_radii(&pts, &[0.0, 2.0, 2.0, 2.0, 0.0]).is_ok());
    assert!(matches!(
        validate_radii(&pts, &[0.0, -1.0, 0.0, 0.0, 0.0]),
        Err(BlendError::Negative { point: 1, .. })
    ));
    assert!(matches!(
        validate_radii(&pts, &[0.0, 1.0, 1.0, 1.0, 0.5]),
        Err(BlendError::EndNotZero { point: 4, .. })
    ));
    assert!(matches!(
        validate_radii(&pts, &[0.3, 1.0, 1.0, 1.0, 0.0]),
        Err(BlendError::EndNotZero { point: 0, .. })
    ));
    // 2.5 + 2.0 mm on a 4 mm segment overlap; 2.5 + 1.5 mm just fit (more than half of it
    // for one of them is fine when its neighbour leaves the room).
    match validate_radii(&pts, &[0.0, 2.5, 2.0, 1.0, 0.0]) {
        Err(BlendError::Overlap { point: 1, radius_mm, next_radius_mm, segment_mm }) => {
            assert_eq!((radius_mm, next_radius_mm), (2.5, 2.0));
            assert!((segment_mm - 4.0).abs() < 1e-9);
        }
        other => panic!("{other:?}"),
    }
    assert!(validate_radii(&pts, &[0.0, 2.5, 1.5, 1.0, 0.0]).is_ok());
    assert!(matches!(validate_radii(&pts, &[0.0, 1.0, 1.0],), Err(BlendError::Count { .. })));
    let e = validate_radii(&mm(&[[0.0, 0.0], [10.0, 0.0], [10.0, 10.0]]), &[0.0, 10.0, 0.0]);
    assert!(e.is_ok(), "a whole segment next to an end is allowed: {e:?}");
    let mut r = Vec::new();
    let wiggly =
        mm(&[[0.0, 0.0], [3.0, 1.0], [3.5, 1.2], [9.0, 0.0], [9.0, 0.1], [15.0, 8.0], [0.0, 8.0]]);
    auto_radii(&wiggly, 5.0, 0.5, &mut r);
    validate_radii(&wiggly, &r).expect("automatic radii obey the rules");
    for i in 1..wiggly.len() - 1 {
        let a = (wiggly[i] - wiggly[i - 1]).norm() * 1e3;
        let b = (wiggly[i + 1] - wiggly[i]).norm() * 1e3;
        assert!(
            r[i] <= a / 2.0 + 1e-12 && r[i] <= b / 2.0 + 1e-12,
            "r[{i}] = {} for {a}, {b}",
            r[i]
        );
        assert!(r[i] > 0.0);
    }
}

#[test]
fn blend_arc_stays_within_tolerance_of_the_corner() {
    let pts = mm(&[[0.0, 0.0], [10.0, 0.0], [10.0, 10.0]]);
    let mut r = Vec::new();
    auto_radii(&pts, 3.0, 0.2, &mut r);
    let mut g = PathGrid::default();
    blended_grid(&pts, &r, 0, 2, 1e-3, &mut g);
    let corner = pts[1];
    let closest = g.p.iter().map(|p| (p - corner).norm()).fold(f64::INFINITY, f64::min);
    // The arc's midpoint is exactly the tolerance away; grid points are on the arc, never closer.
    assert!((0.2e-3 - 1e-9..0.3e-3).contains(&closest), "arc passes {closest} m from the corner");
    // Curvature 1/ρ with ρ = r / tan(φ/2) = r for a right angle.
    let rho = r[1] * 1e-3;
    assert!(g.kappa.iter().any(|k| (k * rho - 1.0).abs() < 1e-9));
}

#[test]
fn ink_follows_strokes_and_not_pen_up_moves() {
    let p = planner(RobotModel::Arm95);
    let plan = vec![
        vec![[20.0, 20.0], [60.0, 20.0], [60.0, 60.0]],
        vec![[150.0, 250.0], [190.0, 280.0]],
        vec![[100.0, 150.0]],                              // a dot
        vec![[30.0, 200.0], [80.0, 200.0], [30.0, 200.0]], // there and back: a reversal
    ];
    let t = p.plan(&plan, [0.0, 0.0], &PenOverrides::default()).unwrap();
    check_limits(&p, &t);
    let ink = render_trajectory(&p, &t);
    let lerp =
        |a: [f64; 2], b: [f64; 2], f: f64| [a[0] + (b[0] - a[0]) * f, a[1] + (b[1] - a[1]) * f];
    for s in &plan {
        for w in s.windows(2) {
            for k in 0..=20 {
                let q = lerp(w[0], w[1], k as f64 / 20.0);
                assert!(ink.is_inked_near(q, 0.3), "no ink at {q:?}");
            }
        }
        assert!(ink.is_inked_near(s[0], 0.3));
    }
    // Pen-up travel (end of one stroke → start of the next) leaves the paper white.
    for (a, b) in [
        ([60.0, 60.0], [150.0, 250.0]),
        ([190.0, 280.0], [100.0, 150.0]),
        ([100.0, 150.0], [30.0, 200.0]),
    ] {
        for k in 2..=18 {
            let q = lerp(a, b, k as f64 / 20.0);
            assert!(!ink.is_inked_near(q, 0.5), "ink along the pen-up move at {q:?}");
        }
    }
    // Roughly pen width × pen-down length, nothing more.
    // (The there-and-back stroke inks its 50 mm once.)
    let expected = (40.0 + 40.0 + 50.0 + 50.0) * 0.7 / (210.0 * 297.0);
    let f = ink.ink_fraction();
    assert!(f > expected * 0.7 && f < expected * 1.4, "ink fraction {f} vs {expected}");
    // Spans cover each stroke's pen-down samples.
    for (k, &(a, z)) in t.stroke_spans.iter().enumerate() {
        assert!(a < z, "stroke {k} span empty");
        assert!(t.pen_down[a..z].iter().any(|&d| d), "stroke {k} span has no pen-down sample");
    }
    assert!(!t.pen_down[0] && !t.pen_down[t.pen_down.len() - 1]);
}

#[test]
fn unreachable_strokes_are_refused_with_their_index() {
    // A 1 m wide board running from in front of the robot far beyond its reach.
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("big.toml");
    std::fs::write(
        &path,
        "top_left = [1.30, 0.15, 0.0]\ntop_right = [1.30, -0.15, 0.0]\nbottom_right = [0.30, -0.15, 0.0]\n\
         bottom_left = [0.30, 0.15, 0.0]\ncanvas_width_mm = 300.0\ncanvas_height_mm = 1000.0\n",
    )
    .unwrap();
    let p =
        MotionPlanner::new(&MotionConfig { calibration: Some(path), ..MotionConfig::default() })
            .unwrap();
    let (ok, total) = p.canvas_coverage();
    assert!(ok < total, "the far end must be out of safe reach");
    let near = vec![[100.0, 800.0], [200.0, 850.0]];
    assert!(p.plan(std::slice::from_ref(&near), [150.0, 900.0], &PenOverrides::default()).is_ok());
    let far = vec![[150.0, 700.0], [150.0, 300.0], [150.0, 20.0]];
    let e =
        p.plan(&[near.clone(), near, far], [150.0, 900.0], &PenOverrides::default()).unwrap_err();
    eprintln!("refusal: {e}");
    assert!(!e.is_invalid_input());
    assert_eq!(e.stroke(), Some(2), "{e}");
    assert!(
        matches!(
            e,
            MotionError::Unreachable { .. }
                | MotionError::Singularity { .. }
                | MotionError::JointLimit { .. }
        ),
        "{e}"
    );
    assert!(e.to_string().contains("stroke 2"), "{e}");
}

#[test]
fn bad_overrides_and_empty_input_are_invalid() {
    let p = planner(RobotModel::Arm95);
    let s = vec![vec![[10.0, 10.0], [20.0, 10.0]]];
    for pen in [
        PenOverrides { draw_speed_mm_s: Some(400.0), ..Default::default() },
        PenOverrides { travel_speed_mm_s: Some(-1.0), ..Default::default() },
        PenOverrides { press_mm: Some(16.0), ..Default::default() },
        PenOverrides { lift_mm: Some(f64::NAN), ..Default::default() },
    ] {
        let e = p.plan(&s, [0.0, 0.0], &pen).unwrap_err();
        assert!(e.is_invalid_input(), "{e}");
    }
    assert!(p.plan(&[], [0.0, 0.0], &PenOverrides::default()).unwrap_err().is_invalid_input());
    let e = p.plan(&[vec![]], [0.0, 0.0], &PenOverrides::default()).unwrap_err();
    assert!(matches!(e, MotionError::InvalidPlan { stroke: Some(0), point: None, .. }));
    let e = p.plan(&[vec![[1.0, f64::NAN]]], [0.0, 0.0], &PenOverrides::default()).unwrap_err();
    assert!(matches!(e, MotionError::InvalidPlan { stroke: Some(0), point: Some(0), .. }));
    // Slower drawing takes longer and still respects the limits.
    let slow = p
        .plan(&s, [0.0, 0.0], &PenOverrides { draw_speed_mm_s: Some(20.0), ..Default::default() })
        .unwrap();
    let fast = p.plan(&s, [0.0, 0.0], &PenOverrides::default()).unwrap();
    // The pen no longer stops at either end of the 10 mm stroke: the fast one enters and
    // leaves it moving, joint-acceleration bound at the default limit scale, so 12.5× the speed
    // is no longer 3× the time on so short a stroke (2.9× now).
    assert!(slow.pen_down_s > fast.pen_down_s * 2.5, "{} vs {}", slow.pen_down_s, fast.pen_down_s);
    for w in slow.tcp.windows(2) {
        let v = (Vector3::from(w[1]) - Vector3::from(w[0])).norm() / slow.dt_s * 1e3;
        assert!(v <= 250.0 * (1.0 + 1e-9));
    }
}

#[test]
fn config_errors_are_config_errors() {
    for args in [
        MotionConfig { limit_scale: 1.5, ..MotionConfig::default() },
        MotionConfig { tool_speed_mm_s: 400.0, ..MotionConfig::default() },
        MotionConfig { controller_hz: 0.0, ..MotionConfig::default() },
    ] {
        let e = MotionPlanner::new(&args).unwrap_err();
        assert!(matches!(e, MotionError::Config(_)), "{e}");
    }
}

/// Largest |Δ²p/dt²| of the sampled pen tip (mm/s²).
fn peak_tool_accel(t: &Trajectory) -> f64 {
    let dt = t.dt_s;
    t.tcp
        .windows(3)
        .map(|w| {
            let a = Vector3::from(w[2]) - 2.0 * Vector3::from(w[1]) + Vector3::from(w[0]);
            a.norm() / (dt * dt) * 1e3
        })
        .fold(0.0, f64::max)
}

#[test]
fn blended_portraits_keep_every_limit_the_board_and_the_drawing() {
    let p = planner(RobotModel::Arm95);
    let [w, h] = p.canvas_mm();
    let plan = portrait::portrait(40, 1_500, w, h, 7);
    let t = p.plan(&plan, [0.0, 0.0], &PenOverrides::default()).unwrap();
    check_limits(&p, &t);
    let accel = peak_tool_accel(&t);
    eprintln!("peak tool acceleration {accel:.0} mm/s² (limit 2000)");
    assert!(accel <= 2000.0, "tool acceleration {accel} mm/s²");
    // Pen down means on the board, and never deeper than the press depth (beyond the
    // micrometres of interpolation between grid points).
    let press = p.board().press_mm;
    for (tcp, &down) in t.tcp.iter().zip(&t.pen_down) {
        let c = p.board().locate(&Vector3::from(*tcp));
        assert_eq!(down, c.1 > 0.0);
        assert!(c.1 <= press + 0.05, "pressed {} mm", c.1);
    }
    // Fidelity: every pen-down sample within 0.3 mm of its stroke, by brute force.
    let mut worst: f64 = 0.0;
    for (s, &(a, z)) in plan.iter().zip(&t.stroke_spans) {
        for i in a..z {
            if !t.pen_down[i] {
                continue;
            }
            let (mm, _) = p.board().locate(&Vector3::from(t.tcp[i]));
            let d = s
                .windows(2)
                .map(|w| {
                    let (ax, ay, bx, by) = (w[0][0], w[0][1], w[1][0], w[1][1]);
                    let (dx, dy) = (bx - ax, by - ay);
                    let l2 = dx * dx + dy * dy;
                    let u = if l2 > 0.0 {
                        (((mm[0] - ax) * dx + (mm[1] - ay) * dy) / l2).clamp(0.0, 1.0)
                    } else {
                        0.0
                    };
                    ((ax + u * dx - mm[0]).powi(2) + (ay + u * dy - mm[1]).powi(2)).sqrt()
                })
                .fold(f64::INFINITY, f64::min);
            worst = worst.max(d);
        }
    }
    eprintln!(
        "deviation {worst:.3} mm (reported {:.3} max, {:.3} RMS)",
        t.deviation_max_mm, t.deviation_rms_mm
    );
    assert!(worst <= 0.3, "drawn path {worst} mm from its stroke");
    assert!((worst - t.deviation_max_mm).abs() < 1e-9, "{worst} vs {}", t.deviation_max_mm);
    assert!(t.deviation_rms_mm > 0.0 && t.deviation_rms_mm <= t.deviation_max_mm);
    assert!(t.duration_s >= t.lower_bound_s);
}

#[test]
fn stop_and_go_stops_at_every_vertex_under_the_same_limits() {
    let p = planner(RobotModel::Arm95);
    let pen = PenOverrides::default();
    let one = vec![vec![[20.0, 20.0], [80.0, 20.0]]];
    let split = vec![(0..=12).map(|k| [20.0 + 5.0 * k as f64, 20.0]).collect::<Vec<_>>()];
    let (a, b) =
        (p.plan(&one, [0.0, 0.0], &pen).unwrap(), p.plan(&split, [0.0, 0.0], &pen).unwrap());
    // Collinear points change nothing for the blended path, and cost a stop each in the baseline.
    assert!((a.duration_s - b.duration_s).abs() < 0.02, "{} vs {}", a.duration_s, b.duration_s);
    assert!(
        b.stop_and_go_s > a.stop_and_go_s + 11.0 * 0.05,
        "{} vs {}",
        b.stop_and_go_s,
        a.stop_and_go_s
    );
    for t in [&a, &b] {
        assert!(t.stop_and_go_s > t.duration_s, "{} vs {}", t.stop_and_go_s, t.duration_s);
    }
    // Same limits: a slower arm slows the baseline as much as the drawing.
    let slow = MotionPlanner::new(&MotionConfig { limit_scale: 0.1, ..MotionConfig::default() })
        .unwrap()
        .plan(&split, [0.0, 0.0], &pen)
        .unwrap();
    assert!(slow.stop_and_go_s > b.stop_and_go_s && slow.duration_s > b.duration_s);
}
