//! An acceleration-aware lower bound of a drawing's duration, next to the speed-only one: the
//! pen's best acceleration anywhere on the board (joint accelerations at the configured limit
//! scale through the Jacobian with the orientation held, and the tool-acceleration cap), and
//! per stroke and per hop the least time a pen so limited needs. No planner obeying the limits
//! can beat it (up to the velocity-product terms of the arm's acceleration, which are small at
//! these speeds), so the gap between it and a trajectory is the planner's.

// Joint loops index several parallel arrays at once; iterator zips would hide that.
#![allow(clippy::needless_range_loop)]

use nalgebra::{Vector3, Vector6};

use super::MotionPlanner;
use crate::model::JOINTS;

/// The pen's best acceleration (m/s²) on the board: along any direction in its plane, and
/// along its normal.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(super) struct PenAccel {
    pub plane: f64,
    pub normal: f64,
}

/// Canvas probes per side and in-plane directions tried at each probe.
const PROBES: usize = 7;
const DIRECTIONS: usize = 36;

impl MotionPlanner {
    /// The largest pen acceleration over probe poses of the canvas (at press depth and lift
    /// height), ignoring the velocity-product terms: the joint accelerations are `J⁻¹·[a·u; 0]`
    /// for a pen accelerating at `a` along `u` with its orientation held.
    pub(super) fn pen_accel(&self) -> PenAccel {
        let b = &self.board;
        let (ex, ey) = (b.ex.normalize(), b.ey.normalize());
        let cap = self.timing.tool_accel;
        let mut best = PenAccel { plane: 0.0, normal: 0.0 };
        // Per probe pose: along the normal, and the best and worst direction in the plane
        // (for the log: how far the typical pose is from the best one the bound assumes).
        let (mut normal, mut plane_best, mut plane_worst) = (vec![], vec![], vec![]);
        let along = |jinv: &nalgebra::Matrix6<f64>, u: Vector3<f64>| -> f64 {
            let w = jinv * Vector6::new(u.x, u.y, u.z, 0.0, 0.0, 0.0);
            let mut a = cap;
            for j in 0..JOINTS {
                if w[j].abs() > 1e-12 {
                    a = a.min(self.limits.acceleration[j] / w[j].abs());
                }
            }
            a
        };
        for iu in 0..PROBES {
            for iv in 0..PROBES {
                let mm = [
                    b.width_mm * iu as f64 / (PROBES - 1) as f64,
                    b.height_mm * iv as f64 / (PROBES - 1) as f64,
                ];
                for depth in [b.press_mm, -b.lift_mm] {
                    let p = b.point(mm, depth);
                    let Ok(sol) = self.solve(&p, &self.home_q) else { continue };
                    let Some(jinv) = self.arm.jacobian(&sol.q).try_inverse() else { continue };
                    let an = along(&jinv, b.normal);
                    best.normal = best.normal.max(an);
                    normal.push(an);
                    let (mut hi, mut lo) = (0.0f64, f64::INFINITY);
                    for k in 0..DIRECTIONS {
                        let th = std::f64::consts::PI * k as f64 / DIRECTIONS as f64;
                        let a = along(&jinv, ex * th.cos() + ey * th.sin());
                        (hi, lo) = (hi.max(a), lo.min(a));
                    }
                    best.plane = best.plane.max(hi);
                    plane_best.push(hi);
                    plane_worst.push(lo);
                }
            }
        }
        tracing::debug!(
            normal_median = median(&mut normal),
            plane_best_median = median(&mut plane_best),
            plane_worst_median = median(&mut plane_worst),
            normal_best = best.normal,
            plane_best = best.plane,
            "pen acceleration over the board's probe poses (m/s²)"
        );
        best
    }
}

fn median(v: &mut [f64]) -> f64 {
    if v.is_empty() {
        return f64::NAN;
    }
    v.sort_by(f64::total_cmp);
    v[v.len() / 2]
}

/// Least time (s) to cover `len` (m) along a line starting and ending no faster than `v_end`,
/// never faster than `v_max`, accelerating at most `a`.
pub(super) fn line_time(len: f64, v_end: f64, v_max: f64, a: f64) -> f64 {
    if len <= 0.0 {
        return 0.0;
    }
    let v0 = v_end.min(v_max);
    let peak2 = v0 * v0 + a * len;
    if peak2 <= v_max * v_max {
        2.0 * (peak2.sqrt() - v0) / a
    } else {
        2.0 * (v_max - v0) / a + (len - (v_max * v_max - v0 * v0) / a) / v_max
    }
}

/// Least time (s) to move `h` (m) along the board normal and back, at rest (along the normal)
/// at both ends, accelerating at most `a`, with the `zone` (m) of it nearest the board at most
/// `v_zone`.
pub(super) fn hop_time(h: f64, zone: f64, v_zone: f64, a: f64) -> f64 {
    if h <= 0.0 {
        return 0.0;
    }
    (4.0 * (h / a).sqrt()).max(2.0 * zone.min(h) / v_zone)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn line_time_is_a_triangle_or_a_trapezoid() {
        // From rest: 2·√(L/a) below the cap.
        assert!((line_time(0.02, 0.0, 1.0, 0.5) - 2.0 * (0.02f64 / 0.5).sqrt()).abs() < 1e-12);
        // Long line: L/v + v/a from rest.
        let t = line_time(1.0, 0.0, 0.25, 1.0);
        assert!((t - (1.0 / 0.25 + 0.25)).abs() < 1e-12, "{t}");
        // Already at the cap at both ends: L / v.
        assert!((line_time(0.1, 0.25, 0.25, 1.0) - 0.4).abs() < 1e-12);
    }

    #[test]
    fn hop_time_is_bounded_by_acceleration_and_the_approach_zone() {
        assert!((hop_time(0.028, 0.0, 0.1, 0.5) - 4.0 * (0.028f64 / 0.5).sqrt()).abs() < 1e-12);
        assert!((hop_time(0.009, 0.009, 0.01, 10.0) - 1.8).abs() < 1e-12);
    }
}
