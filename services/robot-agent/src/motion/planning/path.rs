//! The tool path as IK'd grid pieces: corner radii for the whole drawing's polyline (air
//! corners, touch-down and lift-off, tolerance-bounded stroke corners), gridded, solved on the
//! drawing's branch with continuity and singularity guards and appended to the plan's flat
//! buffers; plus the honest stop-and-go baseline of the raw drawing under the same timing.

use std::time::Instant;

use nalgebra::Vector3;

use super::{
    AIR_BLEND_MM, APPROACH_ZONE_MM, BLEND_BUDGET_MM, Buffers, DS_APPROACH, DS_HOP, DS_TRACE,
    DS_TRAVEL, Estimates, MAX_GRID_STEP_RAD, Piece, Polyline, Seg, StrokeMarks, TOUCH_BLEND_SHARE,
    pieces,
};
use crate::kinematics::joint_distance;
use crate::model::{Joints, Phase};
use crate::motion::budget::PlanBudget;
use crate::motion::error::blend_error;
use crate::motion::input::Settings;
use crate::motion::{MotionError, MotionPlanner, SingularityKind};
use crate::timing;
use crate::toolpath::{self, PathGrid, REVERSAL_RAD, STRAIGHT_RAD};

/// Grid spacing of a segment by what the arm does along it.
fn ds_of(seg: &Seg) -> f64 {
    match seg.phase {
        Phase::Trace => DS_TRACE,
        Phase::Lower | Phase::Lift => DS_APPROACH,
        Phase::Travel => DS_HOP,
        _ => DS_TRAVEL,
    }
}

impl MotionPlanner {
    /// How much of the straight line from `air` (above the board) to `pressed` (at the press
    /// depth) lies under the board surface (mm).
    fn under_surface_mm(&self, air: Vector3<f64>, pressed: Vector3<f64>, press_mm: f64) -> f64 {
        let (da, dp) = (self.board.depth(&air) * 1e3, self.board.depth(&pressed) * 1e3);
        if dp - da <= 1e-9 {
            return press_mm;
        }
        (pressed - air).norm() * 1e3 * (dp.max(0.0) / (dp - da))
    }

    /// The corner radii (mm) of the drawing's polyline: stroke corners pass within the blend
    /// budget of the (simplified) corner; touch-down and lift-off corners stay under the board
    /// surface; corners in the air stay at most the lift height from theirs. Reversals (a dot's
    /// lower and lift, a stroke that turns back) stop. Neighbouring corners share a segment
    /// by [`toolpath::share_segments`]: a touch-down corner (60° gliding, 90° dropping) next
    /// to a gentle stroke corner gets most of a short first chord (measured: 3–4.5 % faster
    /// portraits than half of each segment per corner, the same deviation).
    fn radii(&self, line: &Polyline, st: &Settings, buf: &mut Buffers, out: &mut Vec<f64>) {
        let pts = &line.points;
        let n = pts.len();
        let wanted = &mut buf.wanted;
        let half_tan = &mut buf.half_tan;
        wanted.clear();
        wanted.resize(n, 0.0);
        half_tan.clear();
        half_tan.resize(n, 0.0);
        let trace_tol = self.blend_tol_mm.min(BLEND_BUDGET_MM);
        for i in 1..n.saturating_sub(1) {
            let a = pts[i] - pts[i - 1];
            let b = pts[i + 1] - pts[i];
            let phi = (a.dot(&b) / (a.norm() * b.norm())).clamp(-1.0, 1.0).acos();
            if !(STRAIGHT_RAD..=REVERSAL_RAD).contains(&phi) {
                continue;
            }
            let (pa, pb) = (line.segs[i - 1].phase, line.segs[i].phase);
            let r = match (pa, pb) {
                (Phase::Trace, Phase::Trace) => st.blend_mm.min(trace_tol / (phi / 4.0).tan()),
                // The arc starts below the surface: a share of the lower's (or lift's) length
                // under it, the press depth when it is vertical, more when it glides.
                (Phase::Lower, Phase::Trace) => {
                    TOUCH_BLEND_SHARE * self.under_surface_mm(pts[i - 1], pts[i], st.press_mm)
                }
                (Phase::Trace, Phase::Lift) => {
                    TOUCH_BLEND_SHARE * self.under_surface_mm(pts[i + 1], pts[i], st.press_mm)
                }
                // In the air the arc stays above the board: no larger than the corner's
                // height above it (a hop's corner is lower than a full lift's).
                _ => {
                    let h = (-self.board.depth(&pts[i]) * 1e3).max(0.0);
                    AIR_BLEND_MM.min(h).min(h / (phi / 4.0).tan())
                }
            };
            wanted[i] = r.max(0.0);
            half_tan[i] = (phi / 2.0).tan();
        }
        toolpath::share_segments(pts, wanted, half_tan, out);
    }

    /// The whole tool path as IK'd grid pieces, one per stop-to-stop run of the drawing's
    /// polyline.
    pub(super) fn build_path(
        &self,
        line: &Polyline,
        n_strokes: usize,
        st: &Settings,
        q_ref: &Joints,
        b: &mut Buffers,
        est: &mut Estimates,
        budget: &PlanBudget<'_>,
    ) -> Result<StrokeMarks, MotionError> {
        let home_up = line.points[0];
        let t_ik = Instant::now();
        let home_sol = self
            .solve(&home_up, q_ref)
            .map_err(|e| self.ik_error(e, &home_up, 0, 0, Phase::Home))?;
        est.ik_s += t_ik.elapsed().as_secs_f64();
        let c = self.arm.condition_number(&home_sol.q);
        if c > self.thresholds.max_condition {
            return Err(MotionError::Singularity {
                stroke: 0,
                point: 0,
                phase: Phase::Home,
                kind: SingularityKind::Condition,
                value: c,
                threshold: self.thresholds.max_condition,
            });
        }
        let mut q_prev = home_sol.q;
        let mut radii = std::mem::take(&mut b.radii);
        self.radii(line, st, b, &mut radii);
        toolpath::validate_radii(&line.points, &radii).map_err(|e| {
            let seg = line.segs[e.point().min(line.segs.len() - 1)];
            blend_error(seg.stroke as usize, &[seg.point as usize], e)
        })?;
        let mut runs = std::mem::take(&mut b.runs);
        toolpath::runs(&line.points, &radii, &mut runs);
        let mut grid = std::mem::take(&mut b.grid);
        let zone = -APPROACH_ZONE_MM * 1e-3;
        let ds = |i: usize| ds_of(&line.segs[i]);
        for &(a, z) in &runs {
            budget.check_cancelled()?;
            toolpath::blended_grid_spaced(&line.points, &radii, a, z, &ds, &mut grid);
            self.push_grid(b, &grid, line, &mut q_prev, est, |p, seg_i| {
                let seg = line.segs[seg_i];
                let depth = self.board.depth(p);
                // The touch-down arc turns from lowering into the stroke: it is part of the
                // lowering, at approach speed like every move near the board that is not
                // tracing a stroke (and never faster than drawing while the pen is down).
                let touching = seg_i > 0
                    && line.segs[seg_i - 1].phase == Phase::Lower
                    && (p - line.points[seg_i]).norm() <= radii[seg_i] * 1e-3 + 1e-9;
                let cap = if seg.phase == Phase::Trace && !touching {
                    st.draw
                } else if depth > 0.0 {
                    self.approach_speed.min(st.draw)
                } else if depth > zone {
                    self.approach_speed
                } else {
                    st.travel
                };
                (cap, if touching { Phase::Lower } else { seg.phase })
            })?;
        }
        let normal = self.board.normal;
        let mut touch = vec![usize::MAX; n_strokes];
        let mut leave = vec![0usize; n_strokes];
        for gi in 0..b.s.len() {
            let k = b.stroke[gi] as usize;
            match b.phase[gi] {
                Phase::Lower | Phase::Trace if touch[k] == usize::MAX => touch[k] = gi,
                Phase::Lift => leave[k] = gi,
                _ => {}
            }
            // Ink is what the pen covers on the board, gliding on and off included: the
            // in-plane part of every step taken with the pen down (of a step through the
            // surface, the part under it).
            let (d0, d1) = if gi > 0 {
                (self.board.depth(&b.p[gi - 1]), self.board.depth(&b.p[gi]))
            } else {
                (0.0, 0.0)
            };
            if d0 > 0.0 || d1 > 0.0 {
                let d = b.p[gi] - b.p[gi - 1];
                let under = if d0 > 0.0 && d1 > 0.0 { 1.0 } else { d0.max(d1) / (d0 - d1).abs() };
                est.pen_down_m += under * (d - normal * d.dot(&normal)).norm();
            }
        }
        for k in 0..n_strokes {
            touch[k] = touch[k].min(leave[k]);
        }
        b.grid = grid;
        b.radii = radii;
        b.runs = runs;
        Ok(StrokeMarks { touch, leave })
    }

    /// The honest stop-and-go time of the raw drawing: every polyline segment (every vertex of
    /// every stroke, every lift, travel and lower) from rest to rest, IK'd on the same branch,
    /// gridded like the blended path and timed by the same parameterisation under the same
    /// joint, tool-speed, tool-acceleration and approach limits. NaN when a segment cannot be
    /// solved or timed (the baseline is a comparison, never a reason to refuse a drawing);
    /// cancelled between strokes like the rest of planning.
    pub(super) fn stop_and_go(
        &self,
        raw: &Polyline,
        st: &Settings,
        q_ref: &Joints,
        lim: &timing::TimingLimits,
        b: &mut Buffers,
        est: &mut Estimates,
        budget: &PlanBudget<'_>,
    ) -> Result<f64, MotionError> {
        let t_ik = Instant::now();
        let zone = -APPROACH_ZONE_MM * 1e-3;
        let Ok(first) = self.solve_estimate(&raw.points[0], q_ref) else {
            return Ok(f64::NAN);
        };
        let mut q_prev = first.q;
        let mut total = 0.0;
        let (mut s, mut q, mut kappa, mut cap) = (Vec::new(), Vec::new(), Vec::new(), Vec::new());
        let mut ik_s = 0.0;
        for (i, seg) in raw.segs.iter().enumerate() {
            if i > 0 && seg.stroke != raw.segs[i - 1].stroke {
                budget.check_cancelled()?;
            }
            let (a, z) = (raw.points[i], raw.points[i + 1]);
            let len = (z - a).norm();
            let n = ((len / ds_of(seg)).ceil() as usize).max(2);
            if n == 2 && seg.phase == Phase::Trace {
                // Most of a traced stroke: two grid intervals at one speed cap, on which the
                // timing pass has a closed form (below), so only the far end needs IK.
                let t = Instant::now();
                let Ok(sol) = self.solve_estimate(&z, &q_prev) else { return Ok(f64::NAN) };
                ik_s += t.elapsed().as_secs_f64();
                let Some(dt) = short_segment_time(len, &q_prev, &sol.q, st.draw, lim) else {
                    return Ok(f64::NAN);
                };
                q_prev = sol.q;
                total += dt;
                continue;
            }
            s.clear();
            q.clear();
            cap.clear();
            kappa.clear();
            kappa.resize(n + 1, 0.0);
            q.push(q_prev);
            let t = Instant::now();
            for k in 0..=n {
                let f = k as f64 / n as f64;
                let p = a + (z - a) * f;
                if k > 0 {
                    match self.solve_estimate(&p, &q_prev) {
                        Ok(sol) => q_prev = sol.q,
                        Err(_) => return Ok(f64::NAN),
                    }
                    q.push(q_prev);
                }
                s.push(len * f);
                let depth = self.board.depth(&p);
                cap.push(if seg.phase == Phase::Trace {
                    st.draw
                } else if depth > 0.0 {
                    self.approach_speed.min(st.draw)
                } else if depth > zone {
                    self.approach_speed
                } else {
                    st.travel
                });
            }
            ik_s += t.elapsed().as_secs_f64();
            let dir = (z - a) / len;
            let pieces::Scratch { spline, profile } = &mut b.scratch;
            let tangents = q.iter().map(|qk| self.joint_tangent(qk, &dir));
            timing::spline_with_tangents(&s, &q, tangents, spline);
            match timing::time_piece(&s, &kappa, spline, lim, &cap, profile) {
                Ok(()) => total += profile.t.last().copied().unwrap_or(0.0),
                Err(_) => return Ok(f64::NAN),
            }
        }
        est.ik_s += ik_s;
        tracing::trace!(ms = t_ik.elapsed().as_secs_f64() * 1e3, "stop-and-go baseline");
        Ok(total)
    }

    /// IK on every grid point on the drawing's branch, with continuity and singularity guards,
    /// appended to the flat buffers as one timed piece. `cap(p, segment)` is the speed limit at
    /// a grid point and the phase it belongs to.
    fn push_grid(
        &self,
        b: &mut Buffers,
        grid: &PathGrid,
        line: &Polyline,
        q_prev: &mut Joints,
        est: &mut Estimates,
        cap: impl Fn(&Vector3<f64>, usize) -> (f64, Phase),
    ) -> Result<(), MotionError> {
        let start = b.s.len();
        let th = &self.thresholds;
        let t = Instant::now();
        for k in 0..grid.len() {
            let p = grid.p[k];
            let seg_i = grid.source[k] as usize;
            let seg = line.segs[seg_i];
            let fail = |make: &dyn Fn(Phase, usize, usize) -> MotionError| {
                make(seg.phase, seg.stroke as usize, seg.point as usize)
            };
            let sol = match self.solve(&p, q_prev) {
                Ok(s) => s,
                Err(e) => return Err(fail(&|ph, s, pt| self.ik_error(e, &p, s, pt, ph))),
            };
            let step = joint_distance(&sol.q, q_prev);
            let sing = |kind: SingularityKind, value: f64, threshold: f64| {
                fail(&|phase, stroke, point| MotionError::Singularity {
                    stroke,
                    point,
                    phase,
                    kind,
                    value,
                    threshold,
                })
            };
            if step > MAX_GRID_STEP_RAD {
                return Err(sing(SingularityKind::BranchSwitch, step, MAX_GRID_STEP_RAD));
            }
            if sol.sin5 < th.min_sin_wrist {
                return Err(sing(SingularityKind::Wrist, sol.sin5, th.min_sin_wrist));
            }
            if sol.sin3 < th.min_sin_elbow {
                return Err(sing(SingularityKind::Elbow, sol.sin3, th.min_sin_elbow));
            }
            if sol.shoulder_m < th.min_shoulder_m {
                return Err(sing(SingularityKind::Shoulder, sol.shoulder_m, th.min_shoulder_m));
            }
            // The Jacobian determinant of a UR-type arm factors into exactly these three
            // margins, so the (costly) condition number is only evaluated where one of them
            // is within twice its threshold, and once for the home pose.
            if sol.sin5 < 2.0 * th.min_sin_wrist
                || sol.sin3 < 2.0 * th.min_sin_elbow
                || sol.shoulder_m < 2.0 * th.min_shoulder_m
            {
                let c = self.arm.condition_number(&sol.q);
                if c > th.max_condition {
                    return Err(sing(SingularityKind::Condition, c, th.max_condition));
                }
            }
            *q_prev = sol.q;
            b.tan.push(grid.tangent[k]);
            b.q.push(sol.q);
            b.s.push(grid.s[k]);
            b.kappa.push(grid.kappa[k]);
            b.source.push(seg.point);
            let (v, phase) = cap(&p, seg_i);
            b.phase.push(phase);
            b.stroke.push(seg.stroke);
            b.cap.push(v);
            b.p.push(p);
        }
        est.ik_s += t.elapsed().as_secs_f64();
        b.pieces.push(Piece { start, end: b.s.len() });
        Ok(())
    }
}

/// What [`timing::time_piece`] gives a straight segment of `len` (m) on a grid of two equal
/// intervals with the joints moving linearly from `q0` to `q1` and speed cap `cap` at rest at
/// both ends: the middle point's ṡ² is the smallest of the speed cap's, the joint velocity
/// limits' and what the tangential and joint acceleration limits reach over one interval
/// (the joint path has no curvature, so no other row binds), and the time is 4h / √x.
fn short_segment_time(
    len: f64,
    q0: &Joints,
    q1: &Joints,
    cap: f64,
    lim: &timing::TimingLimits,
) -> Option<f64> {
    let h = 0.5 * len;
    let v = cap.min(lim.speed);
    let mut x = v * v;
    let mut a = lim.tool_accel * std::f64::consts::FRAC_1_SQRT_2;
    for j in 0..q0.len() {
        let m = ((q1[j] - q0[j]) / len).abs();
        if m > 0.0 {
            x = x.min((lim.velocity[j] / m).powi(2));
            a = a.min(lim.acceleration[j] / m);
        }
    }
    x = x.min(2.0 * h * a);
    (x > 0.0).then(|| 4.0 * h / x.sqrt())
}
