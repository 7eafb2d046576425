//! The tool path as IK'd grid pieces: pen-up moves (lift, travel, lower) and pen-down traces,
//! each blended, gridded, solved on the drawing's branch with continuity and singularity guards,
//! and appended to the plan's flat buffers; plus the stop-and-go baseline of the same path.

use std::time::Instant;

use nalgebra::Vector3;

use super::{
    AIR_BLEND_MM, APPROACH_ZONE_MM, AirMove, Buffers, DS_TRACE, DS_TRAVEL, Estimates,
    MAX_GRID_STEP_RAD, Piece,
};
use crate::kinematics::joint_distance;
use crate::model::{JOINTS, Joints, Phase};
use crate::motion::error::blend_error;
use crate::motion::input::Settings;
use crate::motion::{MotionError, MotionPlanner, SingularityKind};
use crate::timing;
use crate::toolpath::{self, PathGrid};

impl MotionPlanner {
    /// A pen-up move (lift, travel at lift height, lower) as one blended polyline: corners in
    /// the air are rounded (radius ≤ half of each neighbouring segment), the ends on the board
    /// are at rest. Returns the grid index where lowering starts and where lifting ends.
    pub(super) fn push_air(
        &self,
        b: &mut Buffers,
        air: &AirMove,
        prev: Option<(usize, usize)>,
        next: Option<usize>,
        st: &Settings,
        q_prev: &mut Joints,
        est: &mut Estimates,
    ) -> Result<(usize, Option<usize>), MotionError> {
        // Drop zero-length segments (a stroke starting where the last ended).
        let mut pts: Vec<Vector3<f64>> = Vec::with_capacity(4);
        let mut roles: Vec<Phase> = Vec::with_capacity(3);
        pts.push(air.points[0]);
        for (i, p) in air.points.iter().enumerate().skip(1) {
            if (p - pts[pts.len() - 1]).norm() > 1e-9 {
                pts.push(*p);
                roles.push(air.roles[i - 1]);
            }
        }
        let locate = |source: usize| -> (Phase, usize, usize) {
            let role = roles.get(source).copied().unwrap_or(Phase::Travel);
            match (role, prev, next) {
                (Phase::Lift | Phase::Return, Some((s, p)), _) => (role, s, p),
                (_, _, Some(s)) => (role, s, 0),
                (_, Some((s, p)), None) => (role, s, p),
                _ => (role, 0, 0),
            }
        };
        let stroke_of_piece = next.or(prev.map(|p| p.0)).unwrap_or(0);
        if pts.len() < 2 {
            return Ok((b.s.len().saturating_sub(1), Some(b.s.len().saturating_sub(1))));
        }
        let mut radii = std::mem::take(&mut b.radii);
        toolpath::auto_radii(&pts, AIR_BLEND_MM.min(st.lift_mm), st.lift_mm, &mut radii);
        toolpath::validate_radii(&pts, &radii).map_err(|e| {
            let (_, s, p) = locate(e.point());
            blend_error(s, &[p], e)
        })?;
        let mut runs = std::mem::take(&mut b.runs);
        toolpath::runs(&pts, &radii, &mut runs);
        let mut grid = std::mem::take(&mut b.grid);
        let zone = -APPROACH_ZONE_MM * 1e-3;
        let mut touch = None;
        let mut leave = None;
        for &(a, z) in &runs {
            toolpath::blended_grid(&pts, &radii, a, z, DS_TRAVEL, &mut grid);
            let start = b.s.len();
            let phase = locate(grid.source[grid.len() / 2] as usize).0;
            self.push_grid(b, &grid, phase, stroke_of_piece, &locate, q_prev, est, |p| {
                if (p - self.board.origin).dot(&self.board.normal) > zone {
                    self.approach_speed
                } else {
                    st.travel
                }
            })?;
            for gi in start..b.s.len() {
                let role = roles.get(b.source[gi] as usize).copied();
                if role == Some(Phase::Lower) && touch.is_none() {
                    touch = Some(gi);
                }
                if role == Some(Phase::Lift) {
                    leave = Some(gi);
                }
            }
            // Stop-and-go at travel speed even near the board: an optimistic baseline.
            self.stop_and_go_estimate(b, start, &pts, |_| st.travel, est);
        }
        for (i, w) in pts.windows(2).enumerate() {
            let len = (w[1] - w[0]).norm();
            est.pen_up_m += len;
            est.lower_bound += if roles[i] == Phase::Travel || roles[i] == Phase::Return {
                len / st.travel
            } else {
                let near = (APPROACH_ZONE_MM * 1e-3).min(len);
                near / self.approach_speed + (len - near) / st.travel
            };
        }
        b.grid = grid;
        b.radii = radii;
        b.runs = runs;
        Ok((touch.unwrap_or(b.s.len() - 1), leave))
    }

    /// The pen-down part of a stroke (b.pts / b.idx hold its deduplicated board points).
    pub(super) fn push_trace(
        &self,
        b: &mut Buffers,
        si: usize,
        st: &Settings,
        q_prev: &mut Joints,
        est: &mut Estimates,
    ) -> Result<(), MotionError> {
        let mut radii = std::mem::take(&mut b.radii);
        toolpath::auto_radii(&b.pts, st.blend_mm, self.blend_tol_mm, &mut radii);
        toolpath::validate_radii(&b.pts, &radii).map_err(|e| blend_error(si, &b.idx, e))?;
        let mut runs = std::mem::take(&mut b.runs);
        toolpath::runs(&b.pts, &radii, &mut runs);
        let pts = std::mem::take(&mut b.pts);
        let idx = std::mem::take(&mut b.idx);
        let mut grid = std::mem::take(&mut b.grid);
        let locate = |source: usize| (Phase::Trace, si, source);
        for &(a, z) in &runs {
            toolpath::blended_grid(&pts, &radii, a, z, DS_TRACE, &mut grid);
            for s in grid.source.iter_mut() {
                *s = idx[*s as usize] as u32;
            }
            est.pen_down_m += grid.length();
            let start = b.s.len();
            self.push_grid(b, &grid, Phase::Trace, si, &locate, q_prev, est, |_| st.draw)?;
            // Stop-and-go segments in deduplicated indices: map back through `idx`.
            for g in &mut b.source[start..] {
                *g = idx.partition_point(|&v| v < *g as usize) as u32;
            }
            self.stop_and_go_estimate(b, start, &pts, |_| st.draw, est);
            for (g, v) in b.source[start..].iter_mut().zip(grid.source.iter()) {
                *g = *v;
            }
        }
        est.lower_bound += pts.windows(2).map(|w| (w[1] - w[0]).norm()).sum::<f64>() / st.draw;
        b.pts = pts;
        b.idx = idx;
        b.grid = grid;
        b.radii = radii;
        b.runs = runs;
        Ok(())
    }

    /// Adds the stop-and-go time of the polyline segments covered by the grid points from
    /// `start` (their `source` = segment index into `pts`): each segment rest to rest, as slow as
    /// the slower of its Cartesian trapezoid and the slowest joint's trapezoid over the joint
    /// displacement the segment needs.
    pub(super) fn stop_and_go_estimate(
        &self,
        b: &Buffers,
        start: usize,
        pts: &[Vector3<f64>],
        cap: impl Fn(usize) -> f64,
        est: &mut Estimates,
    ) {
        let a_tan = self.timing.tool_accel * std::f64::consts::FRAC_1_SQRT_2;
        let end = b.s.len();
        let mut seg_start = start;
        for gi in start + 1..=end {
            if gi < end && b.source[gi] == b.source[seg_start] {
                continue;
            }
            let last = (gi).min(end - 1);
            let seg = b.source[seg_start] as usize;
            let len = if seg + 1 < pts.len() { (pts[seg + 1] - pts[seg]).norm() } else { 0.0 };
            let mut t = timing::trapezoid_time(len, cap(seg), a_tan);
            for j in 0..JOINTS {
                let dq = (b.q[last][j] - b.q[seg_start][j]).abs();
                t = t.max(timing::trapezoid_time(
                    dq,
                    self.limits.velocity[j],
                    self.limits.acceleration[j],
                ));
            }
            est.stop_and_go += t;
            seg_start = gi;
        }
    }

    /// IK on every grid point on the drawing's branch, with continuity and singularity guards,
    /// appended to the flat buffers as one timed piece.
    pub(super) fn push_grid(
        &self,
        b: &mut Buffers,
        grid: &PathGrid,
        phase: Phase,
        stroke: usize,
        locate: &dyn Fn(usize) -> (Phase, usize, usize),
        q_prev: &mut Joints,
        est: &mut Estimates,
        cap: impl Fn(&Vector3<f64>) -> f64,
    ) -> Result<(), MotionError> {
        let start = b.s.len();
        let th = &self.thresholds;
        let t = Instant::now();
        for k in 0..grid.len() {
            let p = grid.p[k];
            let fail = |make: &dyn Fn(Phase, usize, usize) -> MotionError| {
                let (ph, s, pt) = locate(grid.source[k] as usize);
                make(ph, s, pt)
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
            b.q.push(sol.q);
            b.s.push(grid.s[k]);
            b.kappa.push(grid.kappa[k]);
            b.source.push(grid.source[k]);
            b.cap.push(cap(&p));
            b.p.push(p);
        }
        est.ik_s += t.elapsed().as_secs_f64();
        b.pieces.push(Piece { start, end: b.s.len(), phase, stroke });
        Ok(())
    }
}
