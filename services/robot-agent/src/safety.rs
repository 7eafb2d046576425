//! Safety checks of a finished trajectory: joint position, velocity and acceleration limits
//! (finite differences on the controller-rate samples, exactly what the controller will see),
//! the tool-speed cap and the reach envelope. It refuses; it never clips. The singularity
//! thresholds used by the planner's per-point guards live here too.

// Joint loops index several parallel arrays at once; iterator zips would hide that.
#![allow(clippy::needless_range_loop)]

use crate::kinematics::UrArm;
use crate::model::{JOINTS, JointLimits, Trajectory};
use nalgebra::Vector3;

/// Singularity guard thresholds. The condition-number cap of 30 matches MoveIt Servo's hard stop.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SafetyThresholds {
    pub min_sin_wrist: f64,
    pub min_sin_elbow: f64,
    /// Minimum distance (m) of the wrist centre outside the shoulder cylinder.
    pub min_shoulder_m: f64,
    /// Maximum condition number of the tip Jacobian (m, rad units).
    pub max_condition: f64,
}

impl Default for SafetyThresholds {
    fn default() -> Self {
        SafetyThresholds {
            min_sin_wrist: 0.1,
            min_sin_elbow: 0.1,
            min_shoulder_m: 0.05,
            max_condition: 30.0,
        }
    }
}

/// The first limit a sampled trajectory breaks (sample index, 0-based joint).
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Violation {
    Position { sample: usize, joint: usize, value: f64, min: f64, max: f64 },
    Velocity { sample: usize, joint: usize, value: f64, limit: f64 },
    Acceleration { sample: usize, joint: usize, value: f64, limit: f64 },
    ToolSpeed { sample: usize, value_mm_s: f64, limit_mm_s: f64 },
    Reach { sample: usize, distance_m: f64, reach_m: f64 },
}

impl Violation {
    pub fn sample(&self) -> usize {
        match *self {
            Violation::Position { sample, .. }
            | Violation::Velocity { sample, .. }
            | Violation::Acceleration { sample, .. }
            | Violation::ToolSpeed { sample, .. }
            | Violation::Reach { sample, .. } => sample,
        }
    }
}

/// Relative slack for floating-point noise in the finite differences.
const REL_EPS: f64 = 1e-9;

/// Branch-free scan (it vectorises): true when no sample breaks a limit.
fn all_within(
    q: &[[f64; JOINTS]],
    traj: &Trajectory,
    limits: &JointLimits,
    vlim: &[f64; JOINTS],
    alim: &[f64; JOINTS],
    inv_dt: f64,
    inv_dt2: f64,
    shoulder: Vector3<f64>,
    reach2: f64,
    cap_m2: f64,
) -> bool {
    let n = q.len();
    let mut ok = true;
    for i in 1..n - 1 {
        let (a, b, c) = (&q[i - 1], &q[i], &q[i + 1]);
        for j in 0..JOINTS {
            let v = (c[j] - b[j]) * inv_dt;
            let acc = (c[j] - 2.0 * b[j] + a[j]) * inv_dt2;
            ok &= b[j] >= limits.position_min[j] && b[j] <= limits.position_max[j];
            ok &= v.abs() <= vlim[j] && acc.abs() <= alim[j];
        }
    }
    for j in 0..JOINTS {
        for row in [&q[0], &q[n - 1]] {
            ok &= row[j] >= limits.position_min[j] && row[j] <= limits.position_max[j];
        }
        ok &= ((q[1][j] - q[0][j]) * inv_dt).abs() <= vlim[j];
    }
    let tcp = &traj.tcp;
    for i in 0..tcp.len() {
        let p = Vector3::from(tcp[i]);
        ok &= (p - shoulder).norm_squared() <= reach2;
        if i + 1 < tcp.len() {
            ok &= (Vector3::from(tcp[i + 1]) - p).norm_squared() <= cap_m2;
        }
    }
    ok
}

/// Re-checks every sample: positions within limits, |Δq/dt| ≤ v, |Δ²q/dt²| ≤ a, tip speed ≤ cap,
/// tip within reach of the shoulder.
pub fn check_samples(
    arm: &UrArm,
    limits: &JointLimits,
    traj: &Trajectory,
) -> Result<(), Violation> {
    let q = &traj.joints;
    let dt = traj.dt_s;
    let n = q.len();
    let reach = arm.max_reach_m();
    let shoulder = Vector3::new(0.0, 0.0, arm.dh.d1);
    let cap = limits.tool_speed_mm_s;
    let (inv_dt, inv_dt2) = (1.0 / dt, 1.0 / (dt * dt));
    let vlim = limits.velocity.map(|v| v * (1.0 + REL_EPS));
    let alim = limits.acceleration.map(|a| a * (1.0 + REL_EPS));
    let reach2 = reach * reach;
    let cap_m = cap * 1e-3 * (1.0 + REL_EPS) * dt;
    let cap_m2 = cap_m * cap_m;
    if n >= 3
        && all_within(q, traj, limits, &vlim, &alim, inv_dt, inv_dt2, shoulder, reach2, cap_m2)
    {
        return Ok(());
    }
    // Something is off: find the first offending sample precisely.
    for i in 0..n {
        let row = &q[i];
        for j in 0..JOINTS {
            let v = row[j];
            let (lo, hi) = (limits.position_min[j], limits.position_max[j]);
            if !(v >= lo && v <= hi) {
                return Err(Violation::Position {
                    sample: i,
                    joint: j,
                    value: v,
                    min: lo,
                    max: hi,
                });
            }
            if i + 1 < n {
                let vel = (q[i + 1][j] - v) * inv_dt;
                if vel.abs() > vlim[j] {
                    return Err(Violation::Velocity {
                        sample: i,
                        joint: j,
                        value: vel,
                        limit: limits.velocity[j],
                    });
                }
                if i > 0 {
                    let acc = (q[i + 1][j] - 2.0 * v + q[i - 1][j]) * inv_dt2;
                    if acc.abs() > alim[j] {
                        return Err(Violation::Acceleration {
                            sample: i,
                            joint: j,
                            value: acc,
                            limit: limits.acceleration[j],
                        });
                    }
                }
            }
        }
        if let Some(tip) = traj.tcp.get(i) {
            let p = Vector3::from(*tip);
            let d2 = (p - shoulder).norm_squared();
            if d2 > reach2 {
                return Err(Violation::Reach { sample: i, distance_m: d2.sqrt(), reach_m: reach });
            }
            if let Some(next) = traj.tcp.get(i + 1) {
                let step2 = (Vector3::from(*next) - p).norm_squared();
                if step2 > cap_m2 {
                    return Err(Violation::ToolSpeed {
                        sample: i,
                        value_mm_s: step2.sqrt() / dt * 1e3,
                        limit_mm_s: cap,
                    });
                }
            }
        }
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::model::BoardFrame;

    fn traj(joints: Vec<[f64; JOINTS]>, arm: &UrArm) -> Trajectory {
        let tcp = joints.iter().map(|q| arm.fk_tip(q).into()).collect();
        let n = joints.len();
        Trajectory {
            model: "test".into(),
            dt_s: 0.004,
            joints,
            tcp,
            pen_down: vec![false; n],
            stroke_spans: vec![],
            duration_s: n as f64 * 0.004,
            lower_bound_s: 0.0,
            lower_bound_full_lift_s: 0.0,
            accel_bound_s: 0.0,
            stop_and_go_s: 0.0,
            deviation_max_mm: 0.0,
            deviation_rms_mm: 0.0,
            board: BoardFrame { origin: [0.0; 3], normal: [0.0, 0.0, -1.0] },
            planning_ms: 0.0,
            ik_ms: 0.0,
            pen_down_s: 0.0,
            pen_down_mm: 0.0,
            pen_up_mm: 0.0,
            branch: 0,
        }
    }

    fn limits(arm: &UrArm) -> JointLimits {
        JointLimits { tool_speed_mm_s: 250.0, ..arm.limits }
    }

    #[test]
    fn slow_motion_passes_and_each_violation_is_located() {
        let arm = UrArm::arm95(0.15);
        let base = [0.1, 0.2, 1.2, 0.3, 1.0, 0.2];
        let slow: Vec<_> = (0..50)
            .map(|i| {
                let mut q = base;
                q[0] += 1e-4 * i as f64;
                q
            })
            .collect();
        assert_eq!(check_samples(&arm, &limits(&arm), &traj(slow.clone(), &arm)), Ok(()));
        // A 0.02 rad jump of J2 in one 4 ms sample: 5 rad/s > 3.14.
        let mut jump = slow.clone();
        for q in jump.iter_mut().skip(30) {
            q[1] += 0.02;
        }
        match check_samples(&arm, &limits(&arm), &traj(jump, &arm)) {
            Err(Violation::Velocity { sample: 29, joint: 1, .. }) => {}
            other => panic!("{other:?}"),
        }
        // J6 ramps at 1 rad/s through its 3.14 limit: refused where it crosses, not clipped.
        let mut out = slow.clone();
        for (i, q) in out.iter_mut().enumerate() {
            q[5] = 3.10 + 0.004 * i as f64;
        }
        assert!(matches!(
            check_samples(&arm, &limits(&arm), &traj(out, &arm)),
            Err(Violation::Position { sample: 11, joint: 5, .. })
        ));
        // Smooth in joints but the tip speed cap set very low.
        let lim = JointLimits { tool_speed_mm_s: 1.0, ..limits(&arm) };
        assert!(matches!(
            check_samples(&arm, &lim, &traj(slow, &arm)),
            Err(Violation::ToolSpeed { sample: 0, .. })
        ));
    }
}
