//! Time parameterisation along a fixed path: a TOPP-style backward/forward pass over the path
//! grid in x = ṡ² under joint velocity/acceleration limits (through dq/ds and d²q/ds² of the
//! joint-space Hermite spline the trajectory is sampled from, whose tangents are the joint
//! path's own dq/ds), a tool-speed cap and a Cartesian acceleration limit (tangential and
//! centripetal), from rest to rest; plus the closed-form trapezoid the tests compare a
//! straight line with.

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

/// The Hermite spline through `q` with `tangents`, one per grid point: the joint path's own
/// dq/ds, from the tool path's geometry. Fills the tangents, the cubic's second derivatives at
/// both ends and the middle of each interval, and its dq/ds at the middle.
pub fn spline_with_tangents(
    s: &[f64],
    q: &[Joints],
    tangents: impl IntoIterator<Item = Joints>,
    out: &mut SplineData,
) {
    let n = s.len();
    out.m.clear();
    out.m.extend(tangents);
    debug_assert_eq!(out.m.len(), n);
    for v in [&mut out.dd_start, &mut out.dd_end, &mut out.m_mid, &mut out.dd_mid] {
        v.clear();
        v.resize(n, [0.0; JOINTS]);
    }
    for k in 0..n.saturating_sub(1) {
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

/// [`spline_with_tangents`] with tangents estimated from neighbouring points (non-uniform
/// three-point, one-sided at the ends), for joint paths with no tool path behind them.
#[cfg(test)]
pub fn spline(s: &[f64], q: &[Joints], out: &mut SplineData) {
    let n = s.len();
    let tangent = |k: usize| -> Joints {
        std::array::from_fn(|j| {
            if k == 0 {
                (q[1][j] - q[0][j]) / (s[1] - s[0])
            } else if k == n - 1 {
                (q[k][j] - q[k - 1][j]) / (s[k] - s[k - 1])
            } else {
                let h0 = s[k] - s[k - 1];
                let h1 = s[k + 1] - s[k];
                let d0 = (q[k][j] - q[k - 1][j]) / h0;
                let d1 = (q[k + 1][j] - q[k][j]) / h1;
                (h1 * d0 + h0 * d1) / (h0 + h1)
            }
        })
    };
    let tangents = (0..n).map(|k| if n >= 2 { tangent(k) } else { [0.0; JOINTS] });
    spline_with_tangents(s, q, tangents, out);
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
            controllable(sp, lim, a_tan, k, n, xa_min, x)
        };
    }
    xmax[0] = 0.0;
    xmax[n - 1] = 0.0;
    let mut settled = false;
    let mut passes = Passes::new(s, sp, lim, a_tan, &at_rest);
    passes.run(&xmax, &mut out.x);
    let mut broken = broken_intervals(s, sp, &out.x, lim, a_tan);
    // Each round settles the intervals the last one broke; three are enough on portraits. A
    // round changes the profile near the broken intervals only, so only that is recomputed
    // and re-checked (with the intervals still broken).
    for round in 0..3 {
        if broken.is_empty() {
            settled = true;
            break;
        }
        if round == 2 {
            break;
        }
        let mut lowered: Option<(usize, usize)> = None;
        for &k in &broken {
            for i in [k, k + 1] {
                if at_rest[i] < xmax[i] {
                    xmax[i] = at_rest[i];
                    lowered = Some(lowered.map_or((i, i), |(a, b)| (a.min(i), b.max(i))));
                }
            }
        }
        let Some((lo, hi)) = lowered else { continue };
        if let Some((a, z)) = passes.rerun(&xmax, lo, hi, &mut out.x) {
            let mut recheck: Vec<usize> = broken.clone();
            recheck.extend(a.saturating_sub(1)..=z.min(n - 2));
            recheck.sort_unstable();
            recheck.dedup();
            broken = recheck
                .into_iter()
                .filter(|&k| interval_broken(s, sp, &out.x, lim, a_tan, k))
                .collect();
        }
    }
    if !settled {
        // The s̈ = 0 curve everywhere: what the passes always keep.
        xmax.copy_from_slice(&at_rest);
        xmax[0] = 0.0;
        xmax[n - 1] = 0.0;
        passes.run(&xmax, &mut out.x);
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
/// `lo` (the s̈ = 0 bound) is known to be feasible.
///
/// Closed form: row r, |a·s̈ + d·ṡ²| ≤ A, is the strip s̈ ∈ [c·x − w, c·x + w] with
/// c = −d/a, w = A/|a| (a > 0 after flipping the row's sign), x = ṡ². Some s̈ lies in every
/// strip and in |s̈| ≤ a_tan exactly when every pair of strips overlaps and each meets the
/// tangential band: |c_i − c_j|·x ≤ w_i + w_j and |c_i|·x ≤ w_i + a_tan. Each is an upper bound
/// on x, so the answer is the least of them (a row with a ≈ 0 bounds x by A/|d| directly).
///
/// The answer is then rounded down to the dyadic grid of `[lo, hi]` in 1/1024 steps (what a
/// ten-step bisection of the feasible set finds): that sliver of slack below the exact bound
/// keeps the passes off a knife edge, where the row check would break intervals and fall back
/// to the slower s̈ = 0 curve.
fn controllable(
    sp: &SplineData,
    lim: &TimingLimits,
    a_tan: f64,
    k: usize,
    n: usize,
    lo: f64,
    hi: f64,
) -> f64 {
    let exact = controllable_exact(sp, lim, a_tan, k, n, hi);
    if exact >= hi {
        return hi;
    }
    let (mut good, mut bad) = (lo, hi);
    for _ in 0..10 {
        let mid = 0.5 * (good + bad);
        if mid <= exact {
            good = mid;
        } else {
            bad = mid;
        }
    }
    good
}

/// The exact largest feasible ṡ² of [`controllable`], at most `hi`.
fn controllable_exact(
    sp: &SplineData,
    lim: &TimingLimits,
    a_tan: f64,
    k: usize,
    n: usize,
    hi: f64,
) -> f64 {
    let mut c = [0.0; 4 * JOINTS + 1];
    let mut w = [0.0; 4 * JOINTS + 1];
    let mut nr = 0;
    let mut x = hi;
    let mut row = |a: f64, d: f64, acc: f64, x: &mut f64| {
        if a.abs() < 1e-12 {
            if d != 0.0 {
                *x = x.min(acc / d.abs());
            }
            return;
        }
        let (a, d) = if a < 0.0 { (-a, -d) } else { (a, d) };
        c[nr] = -d / a;
        w[nr] = acc / a;
        nr += 1;
    };
    for j in 0..JOINTS {
        let acc = lim.acceleration[j];
        if k + 1 < n {
            row(sp.m[k][j], sp.dd_start[k][j], acc, &mut x);
            row(sp.m_mid[k][j], sp.dd_mid[k][j], acc, &mut x);
        }
        if k > 0 {
            row(sp.m[k][j], sp.dd_end[k][j], acc, &mut x);
            row(sp.m_mid[k - 1][j], sp.dd_mid[k - 1][j], acc, &mut x);
        }
    }
    // The tangential band is one more strip, s̈ ∈ [−a_tan, a_tan].
    c[nr] = 0.0;
    w[nr] = a_tan;
    let (c, w) = (&c[..=nr], &w[..=nr]);
    strips_bound(c, w, x)
}

/// The largest ṡ² ≤ `x` at which the strips s̈ ∈ [cᵢ·ṡ² − wᵢ, cᵢ·ṡ² + wᵢ] (all wᵢ > 0) share a
/// point.
fn strips_bound(c: &[f64], w: &[f64], mut x: f64) -> f64 {
    // Some s̈ lies in every strip at x exactly when the highest lower edge is below the lowest
    // upper edge. That gap is convex in x and negative at 0, so Newton's steps from above land
    // on its root, one linear piece at a time: each step is the bound of the pair of strips
    // that is furthest apart at the current x, and the root is where that pair's bound is the
    // least of all pairs' (what checking every pair finds, in a few passes over the rows
    // instead of one per pair).
    for _ in 0..4 * c.len() {
        let (mut lo_i, mut lo_v, mut up_i, mut up_v) = (0, f64::NEG_INFINITY, 0, f64::INFINITY);
        for i in 0..c.len() {
            let (l, u) = (c[i] * x - w[i], c[i] * x + w[i]);
            if l > lo_v {
                (lo_i, lo_v) = (i, l);
            }
            if u < up_v {
                (up_i, up_v) = (i, u);
            }
        }
        if lo_v <= up_v {
            return x;
        }
        let dc = c[lo_i] - c[up_i];
        let next = (w[lo_i] + w[up_i]) / dc;
        if next >= x || next.is_nan() {
            return x;
        }
        x = next;
    }
    pairwise_bound(c, w, x)
}

/// The least bound of every pair of strips `(c, w)`, at most `x`: what
/// [`strips_bound`]'s steps converge to, should they ever not have in their step budget.
fn pairwise_bound(c: &[f64], w: &[f64], mut x: f64) -> f64 {
    for i in 0..c.len() {
        for j in 0..i {
            let dc = (c[i] - c[j]).abs();
            let ww = w[i] + w[j];
            if dc * x > ww {
                x = ww / dc;
            }
        }
    }
    x
}

/// The backward and forward passes under a maximum velocity curve `xmax` (`at_rest` is the
/// s̈ = 0 curve, tried first when an interval cannot be entered), keeping what a later run
/// needs: after `xmax` was lowered at a few points, [`Passes::rerun`] recomputes only the
/// steps those points change and gives exactly what a full run would.
struct Passes<'a> {
    s: &'a [f64],
    sp: &'a SplineData,
    lim: &'a TimingLimits,
    a_tan: f64,
    at_rest: &'a [f64],
    /// The backward curve, the x_{k+1} each backward step k started from and the one it kept
    /// (it may lower it): a step given the same start and `xmax[k]` ends the same way.
    bx: Vec<f64>,
    b_in: Vec<f64>,
    b_keep: Vec<f64>,
    rows: [(f64, f64, f64); 3 * JOINTS],
}

impl<'a> Passes<'a> {
    fn new(
        s: &'a [f64],
        sp: &'a SplineData,
        lim: &'a TimingLimits,
        a_tan: f64,
        at_rest: &'a [f64],
    ) -> Self {
        let n = s.len();
        Passes {
            s,
            sp,
            lim,
            a_tan,
            at_rest,
            bx: vec![0.0; n],
            b_in: vec![0.0; n],
            b_keep: vec![0.0; n],
            rows: [(0.0, 0.0, 0.0); 3 * JOINTS],
        }
    }

    /// The largest x_k reachable backwards from x1, or None when no s̈ connects any x_k ≥ 0
    /// to x1 (x1 is too fast to be entered at all).
    fn back(&mut self, k: usize, x1: f64) -> Option<f64> {
        let (s, sp, lim) = (self.s, self.sp, self.lim);
        let h = s[k + 1] - s[k];
        for j in 0..JOINTS {
            let (m0, d0) = (sp.m[k][j], sp.dd_start[k][j]);
            let (m1, d1) = (sp.m[k + 1][j], sp.dd_end[k + 1][j]);
            // x_k = x1 − 2hu at the start; x1 at the end.
            let (mm, dm) = (sp.m_mid[k][j], sp.dd_mid[k][j]);
            let a = lim.acceleration[j];
            self.rows[3 * j] = (m0 - 2.0 * h * d0, d0 * x1, a);
            self.rows[3 * j + 1] = (m1, d1 * x1, a);
            self.rows[3 * j + 2] = (mm - h * dm, dm * x1, a);
        }
        let (lo, hi) = u_bounds(&self.rows, self.a_tan);
        // x_k ≥ 0 needs u ≤ x1 / 2h.
        if lo > hi.min(x1 / (2.0 * h)) { None } else { Some(x1 - 2.0 * h * lo) }
    }

    /// The largest x_{k+1} that [`Self::back`] can enter, in closed form: each of its rows
    /// |a·s̈ + d·x| ≤ A (rows with a ≈ 0 do not count there) is the strip s̈ ∈ [c·x − w, c·x + w],
    /// and some s̈ ≤ x / 2h with |s̈| ≤ a_tan lies in all of them exactly when every pair of strips
    /// overlaps, each meets the tangential band and each starts below x / 2h.
    fn enterable(&mut self, k: usize) -> f64 {
        let (s, sp, lim) = (self.s, self.sp, self.lim);
        let h = s[k + 1] - s[k];
        let mut c = [0.0; 3 * JOINTS];
        let mut w = [0.0; 3 * JOINTS];
        let mut nr = 0;
        for j in 0..JOINTS {
            let acc = lim.acceleration[j];
            let (m0, d0) = (sp.m[k][j], sp.dd_start[k][j]);
            let (m1, d1) = (sp.m[k + 1][j], sp.dd_end[k + 1][j]);
            let (mm, dm) = (sp.m_mid[k][j], sp.dd_mid[k][j]);
            for (a, d) in [(m0 - 2.0 * h * d0, d0), (m1, d1), (mm - h * dm, dm)] {
                if a.abs() < 1e-12 {
                    continue;
                }
                let (a, d) = if a < 0.0 { (-a, -d) } else { (a, d) };
                c[nr] = -d / a;
                w[nr] = acc / a;
                nr += 1;
            }
        }
        let inv_2h = 1.0 / (2.0 * h);
        let mut y = f64::INFINITY;
        let bound = |alpha: f64, beta: f64, y: &mut f64| {
            if alpha * *y > beta {
                *y = beta / alpha;
            }
        };
        for i in 0..nr {
            bound(c[i].abs(), w[i] + self.a_tan, &mut y);
            bound(c[i] - inv_2h, w[i], &mut y);
            for jj in 0..i {
                bound((c[i] - c[jj]).abs(), w[i] + w[jj], &mut y);
            }
        }
        y
    }

    /// Backward step k from x_{k+1} = `x1`: the x_{k+1} it keeps and x_k.
    fn back_step(&mut self, k: usize, x1: f64, xmax_k: f64) -> (f64, f64) {
        let (x1, xk) = match self.back(k, x1) {
            Some(v) => (x1, v),
            None => {
                // Lower x_{k+1} (bisection) until it can be entered; x = 0 always can, and so
                // can the s̈ = 0 bound of the point, which is tried first.
                // The set of enterable x_{k+1} is [0, top] (convex, and 0 is), so the search
                // runs on the closed form of `top`; the same search on the rows themselves
                // is the fallback should rounding put its answer a hair outside.
                let rest = x1.min(self.at_rest[k]);
                let top = self.enterable(k);
                let good = bisect_below(rest, x1, |y| y <= top);
                match self.back(k, good) {
                    Some(xk) => (good, xk),
                    None => {
                        let good = bisect_below(rest, x1, |y| self.back(k, y).is_some());
                        (good, self.back(k, good).unwrap_or(0.0))
                    }
                }
            }
        };
        (x1, xmax_k.min(xk.max(0.0)))
    }

    /// Forward step k: accelerate from x_k as hard as allowed.
    fn fwd(&mut self, k: usize, x0: f64) -> f64 {
        let (s, sp, lim) = (self.s, self.sp, self.lim);
        let h = s[k + 1] - s[k];
        for j in 0..JOINTS {
            let (m0, d0) = (sp.m[k][j], sp.dd_start[k][j]);
            let (m1, d1) = (sp.m[k + 1][j], sp.dd_end[k + 1][j]);
            let (mm, dm) = (sp.m_mid[k][j], sp.dd_mid[k][j]);
            let a = lim.acceleration[j];
            self.rows[3 * j] = (m0, d0 * x0, a);
            self.rows[3 * j + 1] = (m1 + 2.0 * h * d1, d1 * x0, a);
            self.rows[3 * j + 2] = (mm + h * dm, dm * x0, a);
        }
        let (_, hi) = u_bounds(&self.rows, self.a_tan);
        (x0 + 2.0 * h * hi.max(0.0)).max(0.0)
    }

    /// Both passes in full; the profile goes to `x`.
    fn run(&mut self, xmax: &[f64], x: &mut [f64]) {
        let n = self.s.len();
        // Backward: the largest x_k from which x_{k+1} can still be reached decelerating.
        self.bx[n - 1] = 0.0;
        for k in (0..n - 1).rev() {
            let x1 = self.bx[k + 1];
            self.b_in[k] = x1;
            (self.bx[k + 1], self.bx[k]) = self.back_step(k, x1, xmax[k]);
            self.b_keep[k] = self.bx[k + 1];
        }
        // Forward: accelerate as hard as allowed, never above the backward curve.
        x[0] = 0.0;
        for k in 0..n - 1 {
            let f = self.fwd(k, x[k]);
            x[k + 1] = self.bx[k + 1].min(f);
        }
    }

    /// The passes again after `xmax` was lowered only at points in `[lo, hi]`; `x` holds the
    /// last run's profile. Returns the range of points whose profile changed.
    fn rerun(
        &mut self,
        xmax: &[f64],
        lo: usize,
        hi: usize,
        x: &mut [f64],
    ) -> Option<(usize, usize)> {
        let n = self.s.len();
        // Backward steps above `hi` see what they saw before; below `lo` they repeat the last
        // run as soon as one starts from the same x_{k+1}.
        let mut b_changed: Option<(usize, usize)> = None;
        let mark = |r: &mut Option<(usize, usize)>, i: usize| {
            *r = Some(r.map_or((i, i), |(a, b)| (a.min(i), b.max(i))));
        };
        for k in (0..=hi.min(n - 2)).rev() {
            let x1 = self.bx[k + 1];
            if k < lo && x1 == self.b_in[k] {
                // Step k and every one below it end as they did.
                self.bx[k + 1] = self.b_keep[k];
                break;
            }
            self.b_in[k] = x1;
            let (x1_new, xk) = self.back_step(k, x1, xmax[k]);
            self.b_keep[k] = x1_new;
            if x1_new != self.bx[k + 1] {
                mark(&mut b_changed, k + 1);
                self.bx[k + 1] = x1_new;
            }
            if xk != self.bx[k] {
                mark(&mut b_changed, k);
                self.bx[k] = xk;
            }
        }
        let (b_lo, b_hi) = b_changed?;
        // Forward steps before the first changed point repeat the last run; after the last
        // one they do as soon as one lands where it landed before.
        let mut f_changed = None;
        // (x_0 stays 0 whatever the backward curve says.)
        let mut k = b_lo.saturating_sub(1);
        while k + 1 < n {
            let f = self.fwd(k, x[k]);
            let v = self.bx[k + 1].min(f);
            if v == x[k + 1] {
                if k + 1 > b_hi {
                    break;
                }
            } else {
                mark(&mut f_changed, k + 1);
                x[k + 1] = v;
            }
            k += 1;
        }
        f_changed
    }
}

/// The backward pass's search for an enterable x_{k+1} below `x1`: from `rest` if `ok` there
/// (else 0) up towards `x1`, 12 halvings or to a thousandth of `x1`.
fn bisect_below(rest: f64, x1: f64, mut ok: impl FnMut(f64) -> bool) -> f64 {
    let mut good = if ok(rest) { rest } else { 0.0 };
    let mut bad = x1;
    for _ in 0..12 {
        let mid = 0.5 * (good + bad);
        if ok(mid) {
            good = mid;
        } else {
            bad = mid;
        }
        if bad - good <= 1e-3 * x1 {
            break;
        }
    }
    good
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
    (0..s.len().saturating_sub(1)).filter(|&k| interval_broken(s, sp, x, lim, a_tan, k)).collect()
}

/// Whether interval k breaks a row of [`broken_intervals`].
fn interval_broken(
    s: &[f64],
    sp: &SplineData,
    x: &[f64],
    lim: &TimingLimits,
    a_tan: f64,
    k: usize,
) -> bool {
    const SLACK: f64 = 1.0 + 1e-9;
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
    !ok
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
    fn exact_tangents_keep_a_curvature_jump_to_its_own_side() {
        // A joint path that is straight up to s = 0 and bends after it, on a grid that is finer
        // before the bend than after it (an arc's steps next to a line's).
        let mut s: Vec<f64> = (0..=40).map(|k| -0.010 + k as f64 * 0.00025).collect();
        s.extend((1..=10).map(|k| k as f64 * 0.001));
        let (a, c) = (0.7, 30.0);
        let q: Vec<Joints> =
            s.iter().map(|&v| [a * v + if v > 0.0 { c * v * v } else { 0.0 }; JOINTS]).collect();
        let mut exact = SplineData::default();
        let tangents = s.iter().map(|&v| [a + if v > 0.0 { 2.0 * c * v } else { 0.0 }; JOINTS]);
        spline_with_tangents(&s, &q, tangents, &mut exact);
        let mut estimated = SplineData::default();
        spline(&s, &q, &mut estimated);
        let bend = 40;
        for k in 0..s.len() - 1 {
            let want = if k < bend { 0.0 } else { 2.0 * c };
            for dd in [exact.dd_start[k][0], exact.dd_end[k + 1][0], exact.dd_mid[k][0]] {
                assert!((dd - want).abs() < 1e-6, "interval {k}: {dd} for {want}");
            }
        }
        // Estimated from the neighbours, the tangent at the bend mixes both sides, and the
        // cubics on either side of it bend by more than the path does.
        let worst = (bend - 1..=bend)
            .flat_map(|k| [estimated.dd_start[k][0], estimated.dd_end[k + 1][0]])
            .map(f64::abs)
            .fold(0.0, f64::max);
        assert!(worst > 1.5 * 2.0 * c, "{worst}");
    }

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
        let mut above = 0;
        for k in 1..n - 1 {
            // The s̈ = 0 bound over the rows `controllable` looks at.
            let mut dd: f64 = 0.0;
            for j in 0..JOINTS {
                dd = dd.max(sp.dd_start[k][j].abs()).max(sp.dd_end[k][j].abs());
                dd = dd.max(sp.dd_mid[k][j].abs()).max(sp.dd_mid[k - 1][j].abs());
            }
            let rest = (1.0 / dd).min(1.0);
            let x = controllable(&sp, &lim, 100.0, k, n, rest, 1.0);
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

    /// Whether one s̈ with |s̈| ≤ a_tan keeps every row `controllable` looks at, at ṡ² = x
    /// (rows scaled by `slack`).
    fn rows_feasible(
        sp: &SplineData,
        lim: &TimingLimits,
        a_tan: f64,
        k: usize,
        x: f64,
        slack: f64,
    ) -> bool {
        let n = sp.m.len();
        let mut rows = Vec::new();
        for j in 0..JOINTS {
            let acc = lim.acceleration[j] * slack;
            if k + 1 < n {
                rows.push((sp.m[k][j], sp.dd_start[k][j] * x, acc));
                rows.push((sp.m_mid[k][j], sp.dd_mid[k][j] * x, acc));
            }
            if k > 0 {
                rows.push((sp.m[k][j], sp.dd_end[k][j] * x, acc));
                rows.push((sp.m_mid[k - 1][j], sp.dd_mid[k - 1][j] * x, acc));
            }
        }
        let (lo, hi) = rows.iter().fold((-a_tan * slack, a_tan * slack), |(lo, hi), &(a, b, l)| {
            if a.abs() < 1e-12 {
                return if b.abs() <= l { (lo, hi) } else { (1.0, -1.0) };
            }
            let (u1, u2) = ((-l - b) / a, (l - b) / a);
            (lo.max(u1.min(u2)), hi.min(u1.max(u2)))
        });
        lo <= hi
    }

    #[test]
    fn the_strips_bound_is_the_least_pairwise_bound() {
        // Scattered strips (a cheap LCG, fixed seed), many of which cross below `hi` and some
        // not at all: Newton's steps must find what checking every pair finds.
        let mut seed = 0x2545_f491_4f6c_dd1du64;
        let mut next = || {
            seed = seed.wrapping_mul(6364136223846793005).wrapping_add(1442695040888963407);
            (seed >> 11) as f64 / (1u64 << 53) as f64
        };
        let mut binding = 0;
        for _ in 0..2000 {
            let n = 1 + (next() * 24.0) as usize;
            let c: Vec<f64> = (0..n).map(|_| (next() - 0.5) * 40.0).collect();
            let w: Vec<f64> = (0..n).map(|_| 0.01 + next() * 5.0).collect();
            let hi = 0.1 + next() * 3.0;
            let (newton, pairs) = (strips_bound(&c, &w, hi), pairwise_bound(&c, &w, hi));
            assert!((newton - pairs).abs() <= 1e-12 * pairs.max(1e-300), "{newton} vs {pairs}");
            binding += usize::from(pairs < hi);
        }
        assert!(binding > 500, "too few strips bind ({binding})");
    }

    #[test]
    fn the_closed_form_bound_is_the_largest_feasible_speed() {
        // Uneven curvature on every joint, a tangential limit that binds at some points: the
        // closed form must be feasible, and a hair above it must not be (unless it is `hi`).
        let mut s = vec![0.0];
        for k in 1..120 {
            s.push(s[k - 1] + 0.001 + 0.002 * ((k * 5) % 7) as f64 / 6.0);
        }
        let q: Vec<Joints> = s
            .iter()
            .map(|&v| {
                std::array::from_fn(|j| {
                    (v * (30.0 + 11.0 * j as f64)).sin() * 0.04 + v * (0.2 - 0.05 * j as f64)
                })
            })
            .collect();
        let mut sp = SplineData::default();
        spline(&s, &q, &mut sp);
        let n = s.len();
        let mut binding = 0;
        for a_tan in [0.05, 0.5, 50.0] {
            let lim = TimingLimits {
                velocity: [10.0; 6],
                acceleration: [0.8, 1.0, 1.2, 1.0, 0.9, 1.1],
                speed: 1.0,
                tool_accel: a_tan / std::f64::consts::FRAC_1_SQRT_2,
            };
            for k in 1..n - 1 {
                let hi = 4.0;
                let x = controllable_exact(&sp, &lim, a_tan, k, n, hi);
                assert!(rows_feasible(&sp, &lim, a_tan, k, x, 1.0 + 1e-9), "k {k}: {x} infeasible");
                if x < hi {
                    binding += 1;
                    assert!(
                        !rows_feasible(&sp, &lim, a_tan, k, x * (1.0 + 1e-6), 1.0),
                        "k {k}: {x} is not the largest"
                    );
                }
                // What the planner uses: feasible, on the 1/1024 grid of [lo, hi] just below.
                let q = controllable(&sp, &lim, a_tan, k, n, 0.0, hi);
                assert!(q <= x && (q == hi || x - q <= hi / 1024.0 + 1e-15), "k {k}: {q} vs {x}");
            }
        }
        assert!(binding > 100, "the bound should bind at most points ({binding})");
    }

    #[test]
    fn rerunning_the_passes_after_lowering_a_few_points_equals_a_full_run() {
        let mut s = vec![0.0];
        for k in 1..400 {
            s.push(s[k - 1] + 0.0008 + 0.0016 * ((k * 3) % 5) as f64 / 4.0);
        }
        let q: Vec<Joints> = s
            .iter()
            .map(|&v| {
                std::array::from_fn(|j| (v * (25.0 + 9.0 * j as f64)).sin() * 0.06 + v * 0.25)
            })
            .collect();
        let mut sp = SplineData::default();
        spline(&s, &q, &mut sp);
        let n = s.len();
        let mut changed = 0;
        // Tight limits (the passes bind and some intervals cannot be entered) and loose ones
        // (the velocity curve binds, so lowering it changes the profile).
        for acc in [1.0, 40.0] {
            let lim = TimingLimits {
                velocity: [10.0; 6],
                acceleration: [acc; 6],
                speed: 1.0,
                tool_accel: 3.0,
            };
            let a_tan = lim.tool_accel * std::f64::consts::FRAC_1_SQRT_2;
            let mut xmax: Vec<f64> = (0..n).map(|k| 0.02 + 0.01 * ((k * 7) % 11) as f64).collect();
            let at_rest: Vec<f64> = xmax.iter().map(|x| x * 0.3).collect();
            xmax[0] = 0.0;
            xmax[n - 1] = 0.0;
            let mut inc = Passes::new(&s, &sp, &lim, a_tan, &at_rest);
            let mut x = vec![0.0; n];
            inc.run(&xmax, &mut x);
            let lowered = [[17usize, 18, 19], [200, 201, 330], [5, 6, 390], [100, 250, 251]];
            for (round, points) in lowered.iter().enumerate() {
                for &i in points {
                    xmax[i] = xmax[i].min(at_rest[i]);
                }
                let (lo, hi) = (points[0], points[2]);
                let before = x.clone();
                let range = inc.rerun(&xmax, lo, hi, &mut x);
                let mut full = Passes::new(&s, &sp, &lim, a_tan, &at_rest);
                let mut x_full = vec![0.0; n];
                full.run(&xmax, &mut x_full);
                assert_eq!(x, x_full, "a {acc}, round {round}: the rerun differs from a full run");
                assert_eq!(inc.bx, full.bx, "a {acc}, round {round}: backward curves differ");
                for k in 0..n {
                    if x[k] != before[k] {
                        let (a, z) = range.expect("a change outside the reported range");
                        assert!((a..=z).contains(&k), "point {k} changed outside {a}..={z}");
                        changed += 1;
                    }
                }
            }
        }
        assert!(changed > 0, "lowering the curve should change the profile");
    }

    #[test]
    fn the_closed_form_entry_speed_is_where_the_rows_stop_admitting_one() {
        let mut s = vec![0.0];
        for k in 1..300 {
            s.push(s[k - 1] + 0.0006 + 0.002 * ((k * 5) % 7) as f64 / 6.0);
        }
        let q: Vec<Joints> = s
            .iter()
            .map(|&v| std::array::from_fn(|j| (v * (35.0 + 7.0 * j as f64)).cos() * 0.05 + v * 0.3))
            .collect();
        let mut sp = SplineData::default();
        spline(&s, &q, &mut sp);
        let lim = TimingLimits {
            velocity: [10.0; 6],
            acceleration: [0.7, 1.0, 1.3, 0.9, 1.1, 1.0],
            speed: 1.0,
            tool_accel: 2.0,
        };
        let at_rest = vec![0.0; s.len()];
        let mut p = Passes::new(&s, &sp, &lim, 0.5, &at_rest);
        let mut finite = 0;
        for k in 0..s.len() - 1 {
            let y = p.enterable(k);
            assert!(y > 0.0, "k {k}: {y}");
            if y.is_finite() {
                finite += 1;
                assert!(p.back(k, y * (1.0 - 1e-7)).is_some(), "k {k}: {y} cannot be entered");
                assert!(p.back(k, y * (1.0 + 1e-6)).is_none(), "k {k}: {y} is not the largest");
            } else {
                assert!(p.back(k, 1e6).is_some(), "k {k}: unbounded but 1e6 cannot be entered");
            }
        }
        assert!(finite > 100, "the entry speed should be bounded at most points ({finite})");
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
