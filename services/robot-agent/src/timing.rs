//! Time parameterisation along a fixed path: a TOPP-style backward/forward pass over the path
//! grid in x = ṡ² under joint velocity/acceleration limits (through dq/ds and d²q/ds² of the
//! joint-space Hermite spline the trajectory is sampled from), a tool-speed cap and a Cartesian
//! acceleration limit (tangential and centripetal), from rest to rest; plus the closed-form
//! trapezoid the tests compare a straight line with.

// Joint loops index several parallel arrays at once; iterator zips would hide that.
#![allow(clippy::needless_range_loop)]

use crate::model::{JOINTS, Joints};

/// Limits the timing pass works with (already including planning margins).
#[derive(Debug, Clone, Copy)]
pub struct TimingLimits {
    pub velocity: Joints,
    pub acceleration: Joints,
    /// m/s along the path.
    pub speed: f64,
    /// m/s², split evenly between tangential and centripetal so their sum stays bounded.
    pub tool_accel: f64,
}

/// Per-grid-point joint-space spline data of one piece.
#[derive(Debug, Clone, Default)]
pub struct SplineData {
    /// dq/ds at each grid point (rad/m), the Hermite tangents.
    pub m: Vec<Joints>,
    /// d²q/ds² at the start of interval k (index k) and at its end (index k+1), from the
    /// Hermite cubic of that interval.
    pub dd_start: Vec<Joints>,
    pub dd_end: Vec<Joints>,
    /// dq/ds and d²q/ds² at the middle of interval k (the cubic's q' is quadratic there, so
    /// limits checked only at the ends can be exceeded inside).
    pub m_mid: Vec<Joints>,
    pub dd_mid: Vec<Joints>,
}

/// Fills Hermite tangents (non-uniform three-point derivative; one-sided at the ends) and the
/// cubic's second derivatives at both ends of each interval.
pub fn spline(s: &[f64], q: &[Joints], out: &mut SplineData) {
    let n = s.len();
    out.m.clear();
    out.dd_start.clear();
    out.dd_end.clear();
    out.m_mid.clear();
    out.dd_mid.clear();
    out.m_mid.resize(n, [0.0; JOINTS]);
    out.dd_mid.resize(n, [0.0; JOINTS]);
    out.m.resize(n, [0.0; JOINTS]);
    out.dd_start.resize(n, [0.0; JOINTS]);
    out.dd_end.resize(n, [0.0; JOINTS]);
    if n < 2 {
        return;
    }
    for k in 0..n {
        for j in 0..JOINTS {
            out.m[k][j] = if k == 0 {
                (q[1][j] - q[0][j]) / (s[1] - s[0])
            } else if k == n - 1 {
                (q[k][j] - q[k - 1][j]) / (s[k] - s[k - 1])
            } else {
                let h0 = s[k] - s[k - 1];
                let h1 = s[k + 1] - s[k];
                let d0 = (q[k][j] - q[k - 1][j]) / h0;
                let d1 = (q[k + 1][j] - q[k][j]) / h1;
                (h1 * d0 + h0 * d1) / (h0 + h1)
            };
        }
    }
    for k in 0..n - 1 {
        let h = s[k + 1] - s[k];
        for j in 0..JOINTS {
            let d = (q[k + 1][j] - q[k][j]) / h;
            out.dd_start[k][j] = (6.0 * d - 4.0 * out.m[k][j] - 2.0 * out.m[k + 1][j]) / h;
            out.dd_end[k + 1][j] = (-6.0 * d + 2.0 * out.m[k][j] + 4.0 * out.m[k + 1][j]) / h;
            out.m_mid[k][j] = 1.5 * d - 0.25 * (out.m[k][j] + out.m[k + 1][j]);
            out.dd_mid[k][j] = (out.m[k + 1][j] - out.m[k][j]) / h;
        }
    }
}

/// Cubic Hermite weights at arc length `s` in interval k, shared by joints and tip position.
#[derive(Debug, Clone, Copy)]
pub struct HermiteBasis {
    h00: f64,
    h10: f64,
    h01: f64,
    h11: f64,
}

impl HermiteBasis {
    #[inline]
    pub fn new(sg: &[f64], k: usize, s: f64) -> Self {
        let h = sg[k + 1] - sg[k];
        let t = ((s - sg[k]) / h).clamp(0.0, 1.0);
        let t2 = t * t;
        let t3 = t2 * t;
        HermiteBasis {
            h00: 2.0 * t3 - 3.0 * t2 + 1.0,
            h10: (t3 - 2.0 * t2 + t) * h,
            h01: -2.0 * t3 + 3.0 * t2,
            h11: (t3 - t2) * h,
        }
    }

    #[inline]
    pub fn joints(&self, q: &[Joints], m: &[Joints], k: usize) -> Joints {
        let mut out = [0.0; JOINTS];
        for j in 0..JOINTS {
            out[j] = self.h00 * q[k][j]
                + self.h10 * m[k][j]
                + self.h01 * q[k + 1][j]
                + self.h11 * m[k + 1][j];
        }
        out
    }

    #[inline]
    pub fn point(
        &self,
        p: &[nalgebra::Vector3<f64>],
        m: &[nalgebra::Vector3<f64>],
        k: usize,
    ) -> nalgebra::Vector3<f64> {
        p[k] * self.h00 + m[k] * self.h10 + p[k + 1] * self.h01 + m[k + 1] * self.h11
    }
}

/// Result of timing one piece: ṡ² and cumulative time at each grid point.
#[derive(Debug, Clone, Default)]
pub struct Profile {
    pub x: Vec<f64>,
    pub t: Vec<f64>,
    /// The maximum velocity curve (ṡ²) the passes ran under: where x reaches it the limits,
    /// not the ramps, set the speed.
    pub mvc: Vec<f64>,
}

/// Where a piece could not be timed (zero admissible speed on an interior interval).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Stuck {
    pub grid_index: usize,
    pub joint: Option<usize>,
}

/// Admissible u = s̈ interval on interval k given the constraint rows `(coef_u, rest, limit)`
/// meaning |coef_u·u + rest| ≤ limit.
#[inline]
fn u_bounds(rows: &[(f64, f64, f64)], tang: f64) -> (f64, f64) {
    let (mut lo, mut hi) = (-tang, tang);
    for &(a, b, lim) in rows {
        // A row that holds for every |u| ≤ tang cannot bind: skip it (and its division).
        if a.abs() * tang + b.abs() <= lim || a.abs() < 1e-12 {
            continue;
        }
        let inv = 1.0 / a;
        let u1 = (-lim - b) * inv;
        let u2 = (lim - b) * inv;
        let (l, h) = if a > 0.0 { (u1, u2) } else { (u2, u1) };
        lo = lo.max(l);
        hi = hi.min(h);
    }
    (lo, hi)
}

/// Times a piece from rest to rest. `kappa` is the path curvature (1/m), `speed_cap` the speed
/// limit at each grid point (m/s, further capped by `lim.speed`).
///
/// The maximum velocity curve takes, at each grid point, the largest ṡ² at which some s̈ keeps
/// every joint-acceleration row of both neighbouring intervals (TOPP-RA's per-point bound),
/// not only the ṡ² at which s̈ = 0 does: on a curved joint path the latter is several times
/// lower. The passes are then checked against every row on the grid; where one is broken the
/// curve falls back locally to the s̈ = 0 bound (always feasible) and the passes run again.
pub fn time_piece(
    s: &[f64],
    kappa: &[f64],
    sp: &SplineData,
    lim: &TimingLimits,
    speed_cap: &[f64],
    out: &mut Profile,
) -> Result<(), Stuck> {
    let n = s.len();
    out.x.clear();
    out.t.clear();
    out.x.resize(n, 0.0);
    out.t.resize(n, 0.0);
    out.mvc.clear();
    if n < 2 {
        return Ok(());
    }
    let a_tan = lim.tool_accel * std::f64::consts::FRAC_1_SQRT_2;
    let a_cen = a_tan;
    // Maximum velocity curve: speed caps, joint velocity, centripetal, and the joint
    // accelerations (`at_rest`: with s̈ = 0, which keeps a feasible s̈ at every grid point).
    let mut xmax = vec![0.0; n];
    let mut at_rest = vec![0.0; n];
    let mut bind = vec![None; n];
    let mut rows = [(0.0, 0.0, 0.0); 5 * JOINTS];
    for k in 0..n {
        let cap = speed_cap[k].min(lim.speed);
        let mut x = cap * cap;
        if kappa[k] > 0.0 {
            x = x.min(a_cen / kappa[k]);
        }
        let mut xa_min = f64::INFINITY;
        let mut xa_joint = None;
        for j in 0..JOINTS {
            let mj = sp.m[k][j].abs();
            if mj > 0.0 {
                let v = lim.velocity[j] / mj;
                if v * v < x {
                    x = v * v;
                    bind[k] = Some(j);
                }
            }
            // Every row of both neighbouring intervals.
            let mut dd = sp.dd_start[k][j].abs().max(sp.dd_end[k][j].abs());
            if k > 0 {
                dd = dd.max(sp.dd_start[k - 1][j].abs());
            }
            if k + 1 < n {
                dd = dd.max(sp.dd_end[k + 1][j].abs());
            }
            for i in [k.saturating_sub(1), k] {
                if i + 1 < n {
                    dd = dd.max(sp.dd_mid[i][j].abs());
                    let mm = sp.m_mid[i][j].abs();
                    if mm > 0.0 {
                        let v = lim.velocity[j] / mm;
                        if v * v < x {
                            x = v * v;
                            bind[k] = Some(j);
                        }
                    }
                }
            }
            if dd > 0.0 {
                let xa = lim.acceleration[j] / dd;
                if xa < xa_min {
                    xa_min = xa;
                    xa_joint = Some(j);
                }
            }
        }
        at_rest[k] = x.min(xa_min);
        xmax[k] = if xa_min >= x {
            x
        } else {
            if xa_joint.is_some() {
                bind[k] = xa_joint;
            }
            controllable(sp, lim, a_tan, k, n, xa_min, x, &mut rows)
        };
    }
    xmax[0] = 0.0;
    xmax[n - 1] = 0.0;
    let mut settled = false;
    // Each round settles the intervals the last one broke; three are enough on portraits.
    for _ in 0..3 {
        passes(s, sp, lim, a_tan, &xmax, &at_rest, &mut out.x);
        let broken = broken_intervals(s, sp, &out.x, lim, a_tan);
        if broken.is_empty() {
            settled = true;
            break;
        }
        for k in broken {
            xmax[k] = xmax[k].min(at_rest[k]);
            xmax[k + 1] = xmax[k + 1].min(at_rest[k + 1]);
        }
    }
    if !settled {
        // The s̈ = 0 curve everywhere: what the passes always keep.
        xmax.copy_from_slice(&at_rest);
        xmax[0] = 0.0;
        xmax[n - 1] = 0.0;
        passes(s, sp, lim, a_tan, &xmax, &at_rest, &mut out.x);
    }
    out.mvc.clear();
    out.mvc.extend_from_slice(&xmax);
    let x = &out.x;
    out.t[0] = 0.0;
    for k in 0..n - 1 {
        let h = s[k + 1] - s[k];
        let v = x[k].sqrt() + x[k + 1].sqrt();
        if v <= 1e-9 {
            let gi = if x[k] <= x[k + 1] { k } else { k + 1 };
            return Err(Stuck { grid_index: gi, joint: bind[gi] });
        }
        out.t[k + 1] = out.t[k] + 2.0 * h / v;
    }
    Ok(())
}

/// The largest ṡ² in `[lo, hi]` at grid point k at which one s̈ keeps every joint-acceleration
/// row of both neighbouring intervals (evaluated at that ṡ²) and the tangential limit;
/// `lo` (the s̈ = 0 bound) is known to be feasible. Bisection on the (convex) feasible set.
#[allow(clippy::too_many_arguments)]
fn controllable(
    sp: &SplineData,
    lim: &TimingLimits,
    a_tan: f64,
    k: usize,
    n: usize,
    lo: f64,
    hi: f64,
    rows: &mut [(f64, f64, f64); 5 * JOINTS],
) -> f64 {
    // (coefficient of s̈, coefficient of ṡ²) of each row at point k.
    let mut coef = [(0.0, 0.0); 5 * JOINTS];
    let mut nr = 0;
    for j in 0..JOINTS {
        if k + 1 < n {
            coef[nr] = (sp.m[k][j], sp.dd_start[k][j]);
            coef[nr + 1] = (sp.m_mid[k][j], sp.dd_mid[k][j]);
            nr += 2;
        }
        if k > 0 {
            coef[nr] = (sp.m[k][j], sp.dd_end[k][j]);
            coef[nr + 1] = (sp.m_mid[k - 1][j], sp.dd_mid[k - 1][j]);
            nr += 2;
        }
    }
    let feasible = |x: f64, rows: &mut [(f64, f64, f64); 5 * JOINTS]| {
        for (r, &(a, d)) in coef[..nr].iter().enumerate() {
            let j = joint_of_row(r, k, n);
            rows[r] = (a, d * x, lim.acceleration[j]);
        }
        let (l, h) = u_bounds(&rows[..nr], a_tan);
        l <= h
    };
    if feasible(hi, rows) {
        return hi;
    }
    let (mut good, mut bad) = (lo, hi);
    for _ in 0..10 {
        let mid = 0.5 * (good + bad);
        if feasible(mid, rows) {
            good = mid;
        } else {
            bad = mid;
        }
    }
    good
}

/// The joint of row r in [`controllable`]'s layout (two or four rows per joint).
#[inline]
fn joint_of_row(r: usize, k: usize, n: usize) -> usize {
    let per = 2 * usize::from(k + 1 < n) + 2 * usize::from(k > 0);
    r / per
}

/// The backward and forward passes under the maximum velocity curve `xmax` (`at_rest` is the
/// s̈ = 0 curve, tried first when an interval cannot be entered).
fn passes(
    s: &[f64],
    sp: &SplineData,
    lim: &TimingLimits,
    a_tan: f64,
    xmax: &[f64],
    at_rest: &[f64],
    x: &mut [f64],
) {
    let n = s.len();
    let mut rows = [(0.0, 0.0, 0.0); 3 * JOINTS];
    // Backward: the largest x_k from which x_{k+1} can still be reached decelerating.
    x[n - 1] = 0.0;
    // The largest x_k reachable backwards from x1, or None when no s̈ connects any x_k ≥ 0 to
    // x1 (x1 is too fast to be entered at all).
    let back = |k: usize, x1: f64, rows: &mut [(f64, f64, f64); 3 * JOINTS]| -> Option<f64> {
        let h = s[k + 1] - s[k];
        for j in 0..JOINTS {
            let (m0, d0) = (sp.m[k][j], sp.dd_start[k][j]);
            let (m1, d1) = (sp.m[k + 1][j], sp.dd_end[k + 1][j]);
            // x_k = x1 − 2hu at the start; x1 at the end.
            let (mm, dm) = (sp.m_mid[k][j], sp.dd_mid[k][j]);
            let a = lim.acceleration[j];
            rows[3 * j] = (m0 - 2.0 * h * d0, d0 * x1, a);
            rows[3 * j + 1] = (m1, d1 * x1, a);
            rows[3 * j + 2] = (mm - h * dm, dm * x1, a);
        }
        let (lo, hi) = u_bounds(rows, a_tan);
        // x_k ≥ 0 needs u ≤ x1 / 2h.
        if lo > hi.min(x1 / (2.0 * h)) { None } else { Some(x1 - 2.0 * h * lo) }
    };
    for k in (0..n - 1).rev() {
        let x1 = x[k + 1];
        let xk = match back(k, x1, &mut rows) {
            Some(v) => v,
            None => {
                // Lower x_{k+1} (bisection) until it can be entered; x = 0 always can, and so
                // can the s̈ = 0 bound of the point, which is tried first.
                let rest = x1.min(at_rest[k]);
                let mut good = if back(k, rest, &mut rows).is_some() { rest } else { 0.0 };
                let mut bad = x1;
                for _ in 0..12 {
                    let mid = 0.5 * (good + bad);
                    if back(k, mid, &mut rows).is_some() {
                        good = mid;
                    } else {
                        bad = mid;
                    }
                    if bad - good <= 1e-3 * x1 {
                        break;
                    }
                }
                x[k + 1] = good;
                back(k, good, &mut rows).unwrap_or(0.0)
            }
        };
        x[k] = xmax[k].min(xk.max(0.0));
    }
    // Forward: accelerate as hard as allowed, never above the backward curve.
    x[0] = 0.0;
    for k in 0..n - 1 {
        let h = s[k + 1] - s[k];
        let x0 = x[k];
        for j in 0..JOINTS {
            let (m0, d0) = (sp.m[k][j], sp.dd_start[k][j]);
            let (m1, d1) = (sp.m[k + 1][j], sp.dd_end[k + 1][j]);
            let (mm, dm) = (sp.m_mid[k][j], sp.dd_mid[k][j]);
            let a = lim.acceleration[j];
            rows[3 * j] = (m0, d0 * x0, a);
            rows[3 * j + 1] = (m1 + 2.0 * h * d1, d1 * x0, a);
            rows[3 * j + 2] = (mm + h * dm, dm * x0, a);
        }
        let (_, hi) = u_bounds(&rows, a_tan);
        let fwd = (x0 + 2.0 * h * hi.max(0.0)).max(0.0);
        x[k + 1] = x[k + 1].min(fwd);
    }
}

/// Intervals on which the profile breaks a joint-acceleration row (at either end or the
/// middle) or the tangential limit, beyond rounding.
fn broken_intervals(
    s: &[f64],
    sp: &SplineData,
    x: &[f64],
    lim: &TimingLimits,
    a_tan: f64,
) -> Vec<usize> {
    let mut out = Vec::new();
    const SLACK: f64 = 1.0 + 1e-9;
    for k in 0..s.len().saturating_sub(1) {
        let h = s[k + 1] - s[k];
        let u = (x[k + 1] - x[k]) / (2.0 * h);
        let xm = 0.5 * (x[k] + x[k + 1]);
        let mut ok = u.abs() <= a_tan * SLACK;
        for j in 0..JOINTS {
            let a0 = sp.m[k][j] * u + sp.dd_start[k][j] * x[k];
            let a1 = sp.m[k + 1][j] * u + sp.dd_end[k + 1][j] * x[k + 1];
            let am = sp.m_mid[k][j] * u + sp.dd_mid[k][j] * xm;
            ok &= a0.abs().max(a1.abs()).max(am.abs()) <= lim.acceleration[j] * SLACK;
        }
        if !ok {
            out.push(k);
        }
    }
    out
}

#[cfg(test)]
/// The largest |q̈_j| / limit_j the profile asks for at the ends and middle of any interval
/// (≤ 1 when the passes kept every constraint on the grid).
pub fn worst_accel_ratio(s: &[f64], sp: &SplineData, x: &[f64], lim: &TimingLimits) -> f64 {
    let mut worst: f64 = 0.0;
    for k in 0..s.len().saturating_sub(1) {
        let h = s[k + 1] - s[k];
        let u = (x[k + 1] - x[k]) / (2.0 * h);
        let xm = 0.5 * (x[k] + x[k + 1]);
        for j in 0..JOINTS {
            let a0 = sp.m[k][j] * u + sp.dd_start[k][j] * x[k];
            let a1 = sp.m[k + 1][j] * u + sp.dd_end[k + 1][j] * x[k + 1];
            let am = sp.m_mid[k][j] * u + sp.dd_mid[k][j] * xm;
            worst = worst.max(a0.abs().max(a1.abs()).max(am.abs()) / lim.acceleration[j]);
        }
    }
    worst
}

/// Arc length and speed at time `tau` after grid point k (constant s̈ on the interval).
#[inline]
pub fn s_at(s: &[f64], x: &[f64], k: usize, tau: f64) -> f64 {
    let h = s[k + 1] - s[k];
    let v0 = x[k].sqrt();
    let u = (x[k + 1] - x[k]) / (2.0 * h);
    (s[k] + v0 * tau + 0.5 * u * tau * tau).clamp(s[k], s[k + 1])
}

/// Rest-to-rest time over `len` with speed cap `v` and acceleration `a` (trapezoid/triangle).
#[cfg(test)]
pub fn trapezoid_time(len: f64, v: f64, a: f64) -> f64 {
    if len <= 0.0 {
        return 0.0;
    }
    if len >= v * v / a { len / v + v / a } else { 2.0 * (len / a).sqrt() }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn straight_line_reaches_cap_and_matches_trapezoid() {
        // 1-joint-like linear map q = s on every joint.
        let n = 201;
        let s: Vec<f64> = (0..n).map(|k| k as f64 * 0.001).collect();
        let q: Vec<Joints> = s.iter().map(|&v| [v * 0.1; 6]).collect();
        let kappa = vec![0.0; n];
        let mut sp = SplineData::default();
        spline(&s, &q, &mut sp);
        let lim = TimingLimits {
            velocity: [10.0; 6],
            acceleration: [100.0; 6],
            speed: 0.25,
            tool_accel: 2.0,
        };
        let mut pr = Profile::default();
        time_piece(&s, &kappa, &sp, &lim, &vec![0.25; n], &mut pr).unwrap();
        let t = *pr.t.last().unwrap();
        let ideal = trapezoid_time(0.2, 0.25, 2.0 * std::f64::consts::FRAC_1_SQRT_2);
        assert!(t >= ideal * 0.999 && t < ideal * 1.05, "t {t} ideal {ideal}");
        assert!(pr.x.iter().all(|&x| x.sqrt() <= 0.25 + 1e-12));
    }

    #[test]
    fn the_controllable_bound_keeps_the_rows_and_rises_above_the_at_rest_bound() {
        // One joint curving hard, another moving linearly: s̈ = 0 is not needed to keep the
        // first within its limit when the path speed may change.
        let n = 50;
        let s: Vec<f64> = (0..n).map(|k| k as f64 * 0.002).collect();
        let q: Vec<Joints> =
            s.iter().map(|&v| [v * 0.2, (v * 60.0).sin() * 0.01 + v, 0.0, 0.0, 0.0, 0.0]).collect();
        let mut sp = SplineData::default();
        spline(&s, &q, &mut sp);
        let lim = TimingLimits {
            velocity: [10.0; 6],
            acceleration: [1.0; 6],
            speed: 1.0,
            tool_accel: 100.0,
        };
        let mut rows = [(0.0, 0.0, 0.0); 5 * JOINTS];
        let mut above = 0;
        for k in 1..n - 1 {
            // The s̈ = 0 bound over the rows `controllable` looks at.
            let mut dd: f64 = 0.0;
            for j in 0..JOINTS {
                dd = dd.max(sp.dd_start[k][j].abs()).max(sp.dd_end[k][j].abs());
                dd = dd.max(sp.dd_mid[k][j].abs()).max(sp.dd_mid[k - 1][j].abs());
            }
            let rest = (1.0 / dd).min(1.0);
            let x = controllable(&sp, &lim, 100.0, k, n, rest, 1.0, &mut rows);
            assert!(x >= rest, "{x} < {rest}");
            // Some s̈ keeps every row at the answer.
            let u_ok = (-2000..=2000).any(|i| {
                let u = i as f64 * 0.05;
                (0..JOINTS).all(|j| {
                    let rows = [
                        (sp.m[k][j], sp.dd_start[k][j]),
                        (sp.m[k][j], sp.dd_end[k][j]),
                        (sp.m_mid[k][j], sp.dd_mid[k][j]),
                        (sp.m_mid[k - 1][j], sp.dd_mid[k - 1][j]),
                    ];
                    rows.iter().all(|&(a, d)| (a * u + d * x).abs() <= 1.0 + 0.05 * a.abs())
                })
            });
            assert!(u_ok, "no s̈ keeps the rows at x = {x} (k = {k})");
            if x > 1.2 * rest {
                above += 1;
            }
        }
        assert!(above > 0, "the bound never rose above s̈ = 0's");
    }

    #[test]
    fn curved_joint_path_keeps_accelerations_on_the_grid() {
        // A joint path with strong, uneven curvature on a non-uniform grid.
        let mut s = vec![0.0];
        for k in 1..300 {
            s.push(s[k - 1] + 0.0005 + 0.0015 * ((k * 7) % 5) as f64 / 4.0);
        }
        let q: Vec<Joints> = s
            .iter()
            .map(|&v| {
                let mut r = [0.0; 6];
                for (j, x) in r.iter_mut().enumerate() {
                    *x = (v * (40.0 + 13.0 * j as f64)).sin() * 0.05 + v * 0.3;
                }
                r
            })
            .collect();
        let kappa = vec![20.0; s.len()];
        let mut sp = SplineData::default();
        spline(&s, &q, &mut sp);
        let lim = TimingLimits {
            velocity: [1.0; 6],
            acceleration: [1.5; 6],
            speed: 0.25,
            tool_accel: 2.0,
        };
        let mut pr = Profile::default();
        time_piece(&s, &kappa, &sp, &lim, &vec![0.25; s.len()], &mut pr).unwrap();
        let r = worst_accel_ratio(&s, &sp, &pr.x, &lim);
        assert!(r <= 1.0 + 1e-9, "grid acceleration ratio {r}");
        assert!(
            broken_intervals(&s, &sp, &pr.x, &lim, 2.0 * std::f64::consts::FRAC_1_SQRT_2)
                .is_empty()
        );
        assert!(r > 0.5, "the limit should be active somewhere ({r})");
        assert!(pr.t.last().unwrap() > &0.0);
    }
}
