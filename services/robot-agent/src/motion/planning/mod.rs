//! Planning one drawing: canvas mm → board points → one polyline for the whole drawing (travel
//! at lift height from home, lower, trace, lift, a hop to the next stroke, …) → strokes simplified within the fidelity budget →
//! corner blends everywhere a stop is not needed (in the air, at touch-down and lift-off, and
//! within tolerance on the strokes) → IK on the planner's branch with singularity guards → time
//! parameterisation of each stop-to-stop run → samples at the controller rate → final safety
//! check of the samples, the honest stop-and-go baseline and the drawn deviation. All or
//! nothing.
//!
//! [`MotionPlanner::plan`] is the single entry point and runs the phases in order; the
//! per-stroke loop in `build_path` is the one place that grows with the plan, so a bound on the
//! work or a cancellation check belongs there. `path` builds the IK'd grid pieces it strings
//! together and the stop-and-go baseline.

mod path;
mod pieces;

use std::time::Instant;

use nalgebra::Vector3;

use super::bound;
use super::budget::PlanBudget;
use super::error::violation_error;
use super::input::Settings;
use super::{MotionError, MotionPlanner, PenOverrides};
use crate::model::{JOINTS, Joints, Phase, Trajectory};
use crate::safety::{self, Violation};
use crate::timing::{self, TimingLimits};
use crate::toolpath::{self, PathGrid, PolylineIndex};

/// Grid spacing of pen-down, travel and approach paths (m).
const DS_TRACE: f64 = 0.004;
const DS_TRAVEL: f64 = 0.010;
/// Grid spacing of lowering and lifting, and of travel between strokes (m). The timing pass
/// holds s̈ constant on a grid interval, so a lowering or lifting line of a few millimetres
/// on one 10 mm interval could only speed up or only slow down along it (measured: the pen
/// crossed the board surface at 20–40 mm/s with every joint at a fifth of its limit).
const DS_APPROACH: f64 = 0.001;
const DS_HOP: f64 = 0.002;
/// Largest blend radius of pen-up corners (mm).
const AIR_BLEND_MM: f64 = 15.0;
/// Within this distance above the board the pen moves at the approach speed (mm).
const APPROACH_ZONE_MM: f64 = 6.0;
/// Largest joint step (rad) allowed between neighbouring grid points before the motion is
/// treated as a branch switch.
const MAX_GRID_STEP_RAD: f64 = 0.5;
/// How far the drawn pen path may leave the plan's polylines (mm), split between stroke
/// simplification and corner blends; the rest absorbs interpolation between grid points.
const FIDELITY_MM: f64 = 0.3;
const _: () = assert!(RELAX_MM + SIMPLIFY_MM + BLEND_BUDGET_MM < FIDELITY_MM);
/// Budget of relaxing each stroke towards a smooth curve, its sub-division step and the number
/// of diffusion sweeps (the smoothing reaches about step × √sweeps along the stroke).
const RELAX_MM: f64 = 0.13;
const RELAX_STEP_MM: f64 = 1.0;
const RELAX_SWEEPS: usize = 40;
/// Budget of dropping the relaxed curve's points that a chord replaces, and of corner blends.
/// The relaxation removes the pixel staircase well within 0.13 mm; what is left of the budget
/// goes to the blends, whose radius (and so the speed through a corner at a given joint
/// acceleration) grows with it: measured on portraits, 0.2 / 0.03 / 0.03 mm traced 25 % slower.
const SIMPLIFY_MM: f64 = 0.03;
const BLEND_BUDGET_MM: f64 = 0.10;
// The three budgets leave at least 0.04 mm of the fidelity bound to the interpolation between
// grid points (the proptests of `toolpath` check the sum on random pixel staircases).
const _: () = assert!(RELAX_MM + SIMPLIFY_MM + BLEND_BUDGET_MM <= FIDELITY_MM - 0.04 + 1e-12);
/// Touch-down and lift-off corners are blended with a radius of at most this share of the
/// lower's (or lift's) length under the board surface, the press depth when it is vertical:
/// the arc then starts below the surface, so the pen lands on the stroke's first point and
/// only then turns along it (and leaves from its last point).
const TOUCH_BLEND_SHARE: f64 = 0.8;
/// The pen glides onto the board instead of dropping onto it: it comes down along the
/// stroke's first chord at 60° to the board, crosses the surface exactly at the stroke's first
/// point and reaches the press depth `GLIDE_RUN` press depths further along, so the turn into
/// the stroke is 60° instead of 90° and is taken faster (and the lift-off mirrors it). The
/// run is at most a third of the chord, and the glide starts at most [`GLIDE_BACK_MM`] behind
/// the first point, so a full lift comes down almost vertically. Steeper than 45° because a
/// sheet that is `e` higher or lower than calibrated moves where the ink starts by
/// `e × GLIDE_RUN` along the stroke (0.58 e; dropping vertically it does not move): 45° was
/// 0.3 % faster on the nine portraits. On a board whose taught corners are off their plane
/// by `r` the run shrinks to at most [`GLIDE_SHIFT_MM`] / `r` press depths, steeper down to
/// nearly vertical: a sheet that far off moves the ink's ends by at most that much.
const GLIDE_RUN: f64 = 0.577;
const GLIDE_SHIFT_MM: f64 = 0.15;
const GLIDE_BACK_MM: f64 = 4.0;
/// A hop between strokes clears the board by the configured least hop plus this share of the
/// distance travelled (mm per mm), up to the full lift: near strokes are a few millimetres
/// apart, and a lift of 25 mm and back costs more time than the stroke itself.
const HOP_PER_TRAVEL: f64 = 0.25;
/// Samples between two cancellation checks (a few ms of work).
const CANCEL_EVERY_SAMPLES: usize = 1 << 14;

/// One timed piece (stop to stop) of the path inside the planner's flat buffers.
#[derive(Debug, Clone, Copy)]
struct Piece {
    start: usize,
    end: usize, // exclusive
}

/// One segment of the drawing's polyline: what the arm does along it, and which stroke and
/// plan point an error there is about.
#[derive(Debug, Clone, Copy)]
struct Seg {
    phase: Phase,
    stroke: u32,
    point: u32,
}

/// The drawing as one polyline with a role per segment (`segs[i]` runs from `points[i]` to
/// `points[i + 1]`).
#[derive(Debug, Default)]
struct Polyline {
    points: Vec<Vector3<f64>>,
    segs: Vec<Seg>,
}

impl Polyline {
    /// Appends a segment to `p`; a zero-length one is dropped.
    fn to(&mut self, p: Vector3<f64>, seg: Seg) {
        match self.points.last() {
            Some(l) if (p - l).norm() <= 1e-9 => {}
            Some(_) => {
                self.points.push(p);
                self.segs.push(seg);
            }
            None => self.points.push(p),
        }
    }
}

/// Running totals of one `plan` call.
#[derive(Debug, Default)]
struct Estimates {
    lower_bound: f64,
    lower_bound_full_lift: f64,
    accel_bound: f64,
    /// The acceleration-aware bound's share of tracing strokes, and of the moves between them.
    accel_bound_trace: f64,
    accel_bound_moves: f64,
    stop_and_go: f64,
    pen_down_m: f64,
    pen_up_m: f64,
    ik_s: f64,
}

/// Scratch buffers of one `plan` call.
#[derive(Default)]
struct Buffers {
    s: Vec<f64>,
    p: Vec<Vector3<f64>>,
    /// The path's unit tangent at each grid point: dp/ds of the tip's Hermite path.
    tan: Vec<Vector3<f64>>,
    cap: Vec<f64>,
    kappa: Vec<f64>,
    /// Plan point, phase and stroke of each grid point (for errors and the stroke spans).
    source: Vec<u32>,
    phase: Vec<Phase>,
    stroke: Vec<u32>,
    q: Vec<Joints>,
    pieces: Vec<Piece>,
    grid: PathGrid,
    pts: Vec<Vector3<f64>>,
    idx: Vec<usize>,
    keep: Vec<usize>,
    anchors: Vec<Vector3<f64>>,
    origins: Vec<usize>,
    relaxed: Vec<Vector3<f64>>,
    radii: Vec<f64>,
    /// Corner radii before neighbours share segments, and tan(φ/2) per corner.
    wanted: Vec<f64>,
    half_tan: Vec<f64>,
    runs: Vec<(usize, usize)>,
    m: Vec<Joints>,
    /// The timing pass's working memory on the planning thread.
    scratch: pieces::Scratch,
    /// The maximum velocity curve of each grid point (ṡ²).
    mvc: Vec<f64>,
    t: Vec<f64>,
    x: Vec<f64>,
}

/// Wall time of each planning stage (ms), for the `motion planned` event; a stage run twice
/// (timed again with the safe margin) counts both runs.
#[derive(Default)]
struct Stages {
    polylines_ms: f64,
    grid_ms: f64,
    timing_ms: f64,
    sampling_ms: f64,
    check_ms: f64,
    baseline_ms: f64,
}

/// Milliseconds since the last call (or `since`, the first time).
fn lap(since: &mut Instant) -> f64 {
    let now = Instant::now();
    let ms = (now - *since).as_secs_f64() * 1e3;
    *since = now;
    ms
}

/// Grid indices where lowering onto each stroke starts and lifting off it ends.
struct StrokeMarks {
    touch: Vec<usize>,
    leave: Vec<usize>,
}

/// Where a drawing's time goes, by what the arm does (s): each interval of the timed grid
/// counted in the phase of the grid point it ends at, and beside it the time the same
/// intervals would take at the maximum velocity curve (the limits' speed, no ramps), so the
/// gap between the two is what starting and stopping cost.
#[derive(Debug, Default, Clone, Copy)]
struct Breakdown {
    trace: f64,
    trace_mvc: f64,
    /// Lowering and the touch-down arc.
    lower: f64,
    lower_mvc: f64,
    lift: f64,
    lift_mvc: f64,
    /// Pen-up travel between strokes (hops) and from and to home.
    travel: f64,
    travel_mvc: f64,
    /// Stops inside the drawing (rest-to-rest piece boundaries), and those on the board.
    stops: usize,
    stops_down: usize,
}

impl Breakdown {
    fn add(&mut self, phase: Phase, t: f64, t_mvc: f64) {
        let (a, b) = match phase {
            Phase::Trace => (&mut self.trace, &mut self.trace_mvc),
            Phase::Lower => (&mut self.lower, &mut self.lower_mvc),
            Phase::Lift => (&mut self.lift, &mut self.lift_mvc),
            _ => (&mut self.travel, &mut self.travel_mvc),
        };
        *a += t;
        *b += t_mvc;
    }
}

/// Where a plan starts: at rest above home, at rest at a pen tip position (a paused arm), or
/// at rest where the first part of a drawing planned ahead of the arm ended.
enum Start {
    Home,
    At(Vector3<f64>),
    Hover { p: Vector3<f64>, q: Joints, clearance_mm: f64 },
}

/// Where [`MotionPlanner::plan_head`] leaves the arm at rest: above the last stroke's end
/// (canvas mm) at the hop clearance (mm), in these joints.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Hover {
    pub canvas_mm: [f64; 2],
    pub clearance_mm: f64,
    pub q: Joints,
}

/// Start time of every piece (one more entry: the end of the last), and the totals.
struct Timeline {
    piece_t0: Vec<f64>,
    duration_s: f64,
    pen_down_s: f64,
    breakdown: Breakdown,
}

impl MotionPlanner {
    /// Plans a drawing: all strokes or nothing.
    pub fn plan(
        &self,
        strokes: &[Vec<[f64; 2]>],
        home_mm: [f64; 2],
        pen: &PenOverrides,
    ) -> Result<Trajectory, MotionError> {
        self.plan_within(strokes, home_mm, pen, &PlanBudget::UNLIMITED)
    }

    /// [`Self::plan`] within a budget: refused as [`MotionError::TooLong`] once timed and before
    /// sampling when over it, stopped as [`MotionError::Cancelled`] between strokes and pieces.
    pub fn plan_within(
        &self,
        strokes: &[Vec<[f64; 2]>],
        home_mm: [f64; 2],
        pen: &PenOverrides,
        budget: &PlanBudget<'_>,
    ) -> Result<Trajectory, MotionError> {
        self.plan_inner(strokes, Start::Home, None, home_mm, pen, budget)
    }

    /// [`Self::plan_within`] starting at rest from a pen tip position other than above home:
    /// canvas `start_mm` at `start_depth_mm` (negative: above the board), where a paused arm
    /// holds. Ends above home like every plan.
    pub fn plan_from(
        &self,
        strokes: &[Vec<[f64; 2]>],
        start_mm: [f64; 2],
        start_depth_mm: f64,
        home_mm: [f64; 2],
        pen: &PenOverrides,
        budget: &PlanBudget<'_>,
    ) -> Result<Trajectory, MotionError> {
        if !(start_mm.iter().all(|v| v.is_finite()) && start_depth_mm.is_finite()) {
            return Err(MotionError::InvalidPlan {
                stroke: None,
                point: None,
                reason: "the start position is not finite".into(),
            });
        }
        let start = Start::At(self.board.point(start_mm, start_depth_mm));
        self.plan_inner(strokes, start, None, home_mm, pen, budget)
    }

    /// The first strokes of a drawing whose rest is planned while the arm draws these: like
    /// [`Self::plan_within`] but ending at rest above the last stroke's end at the hop
    /// clearance towards `next_mm` (the first point of the rest), where [`Self::plan_after`]
    /// goes on. The arm stops there once, at the top of that hop.
    pub fn plan_head(
        &self,
        strokes: &[Vec<[f64; 2]>],
        next_mm: [f64; 2],
        home_mm: [f64; 2],
        pen: &PenOverrides,
        budget: &PlanBudget<'_>,
    ) -> Result<(Trajectory, Hover), MotionError> {
        let settings = self.settings(pen)?;
        let last = strokes.last().and_then(|s| s.last()).copied().ok_or_else(|| {
            MotionError::InvalidPlan { stroke: None, point: None, reason: "no strokes".into() }
        })?;
        let clearance_mm = hop_clearance(&settings, dist_mm(last, next_mm));
        let t = self.plan_inner(strokes, Start::Home, Some(clearance_mm), home_mm, pen, budget)?;
        let q = *t.joints.last().expect("a planned trajectory has samples");
        Ok((t, Hover { canvas_mm: last, clearance_mm, q }))
    }

    /// The rest of a drawing after [`Self::plan_head`]: from rest at its `hover` pose (the
    /// hop to the first stroke at the same clearance, joints continuous with the head's last
    /// sample) to rest above home.
    pub fn plan_after(
        &self,
        strokes: &[Vec<[f64; 2]>],
        hover: &Hover,
        home_mm: [f64; 2],
        pen: &PenOverrides,
        budget: &PlanBudget<'_>,
    ) -> Result<Trajectory, MotionError> {
        let p = self.board.point(hover.canvas_mm, -hover.clearance_mm);
        let start = Start::Hover { p, q: hover.q, clearance_mm: hover.clearance_mm };
        self.plan_inner(strokes, start, None, home_mm, pen, budget)
    }

    /// Range checks of a whole plan without planning it (what every plan call checks first).
    pub fn check_input(
        &self,
        strokes: &[Vec<[f64; 2]>],
        home_mm: [f64; 2],
    ) -> Result<(), MotionError> {
        self.validate_input(strokes, home_mm)
    }

    /// `end_hover`: end at rest this high (mm) above the last stroke's end instead of above
    /// home.
    fn plan_inner(
        &self,
        strokes: &[Vec<[f64; 2]>],
        start: Start,
        end_hover: Option<f64>,
        home_mm: [f64; 2],
        pen: &PenOverrides,
        budget: &PlanBudget<'_>,
    ) -> Result<Trajectory, MotionError> {
        let t0 = Instant::now();
        let settings = self.settings(pen)?;
        self.validate_input(strokes, home_mm)?;
        let mut b = Buffers::default();
        let mut est = Estimates::default();
        let (path, raw) = self
            .polylines(strokes, &start, end_hover, home_mm, &settings, &mut b, &mut est, budget)?;
        let q_ref = match start {
            Start::Hover { q, .. } => q,
            _ => self.home_q,
        };
        let (mut stages, mut last) = (Stages::default(), t0);
        stages.polylines_ms = lap(&mut last);
        let marks =
            self.build_path(&path, strokes.len(), &settings, &q_ref, &mut b, &mut est, budget)?;
        stages.grid_ms = lap(&mut last);
        // Whether this drawing is long enough for a second thread: timing, sampling, and the
        // baseline beside the deviation all go by the same answer.
        let two = pieces::two_threads(b.s.len(), budget);
        // Timed with the planning margin, and once more with the safe one if the samples
        // still break a joint limit (what the margin is there to absorb).
        let mut timing = &self.timing;
        let mut traj = loop {
            let timeline = self.time_pieces(&mut b, timing, budget, two)?;
            stages.timing_ms += lap(&mut last);
            budget.check_timed(timeline.duration_s, self.dt)?;
            let bd = &timeline.breakdown;
            tracing::debug!(
                trace_s = bd.trace,
                trace_mvc_s = bd.trace_mvc,
                lower_s = bd.lower,
                lower_mvc_s = bd.lower_mvc,
                lift_s = bd.lift,
                lift_mvc_s = bd.lift_mvc,
                travel_s = bd.travel,
                travel_mvc_s = bd.travel_mvc,
                stops = bd.stops,
                stops_down = bd.stops_down,
                accel_bound_trace_s = est.accel_bound_trace,
                accel_bound_moves_s = est.accel_bound_moves,
                "time breakdown"
            );
            let traj = self.sample(&b, &marks, &timeline, &est, budget, two)?;
            stages.sampling_ms += lap(&mut last);
            budget.check_cancelled()?;
            let checked = safety::check_samples(&self.arm, &self.limits, &traj);
            stages.check_ms += lap(&mut last);
            match checked {
                Ok(()) => break traj,
                Err(v @ (Violation::Velocity { .. } | Violation::Acceleration { .. }))
                    if !std::ptr::eq(timing, &self.timing_safe) =>
                {
                    tracing::info!(violation = ?v, "samples over a joint limit: timed again with the safe margin");
                    timing = &self.timing_safe;
                }
                Err(v) => {
                    // The grid point the arm passes at the failing sample's time.
                    let t = v.sample() as f64 * self.dt;
                    let gi =
                        b.t.partition_point(|&tg| tg <= t).saturating_sub(1).min(b.t.len() - 1);
                    return Err(violation_error(v, b.stroke[gi] as usize, b.phase[gi], self.dt));
                }
            }
        };
        // The baseline and the deviation need nothing from each other.
        let (stop_and_go, deviation) = if two {
            pieces::both(
                || self.stop_and_go(&raw, &settings, &q_ref, timing, &mut b, &mut est, budget),
                || self.deviation(strokes, &traj),
            )
        } else {
            let sng = self.stop_and_go(&raw, &settings, &q_ref, timing, &mut b, &mut est, budget);
            (sng, self.deviation(strokes, &traj))
        };
        traj.stop_and_go_s = stop_and_go?;
        (traj.deviation_max_mm, traj.deviation_rms_mm) = deviation;
        stages.baseline_ms = lap(&mut last);
        traj.ik_ms = est.ik_s * 1e3;
        traj.planning_ms = t0.elapsed().as_secs_f64() * 1e3;
        tracing::debug!(
            strokes = strokes.len(),
            samples = traj.joints.len(),
            grid = b.s.len(),
            duration_s = traj.duration_s,
            lower_bound_s = traj.lower_bound_s,
            stop_and_go_s = traj.stop_and_go_s,
            deviation_max_mm = traj.deviation_max_mm,
            planning_ms = traj.planning_ms,
            ik_ms = traj.ik_ms,
            polylines_ms = stages.polylines_ms,
            grid_ms = stages.grid_ms,
            timing_ms = stages.timing_ms,
            sampling_ms = stages.sampling_ms,
            check_ms = stages.check_ms,
            baseline_and_deviation_ms = stages.baseline_ms,
            two_threads = two,
            "motion planned"
        );
        Ok(traj)
    }

    /// The drawing as polylines: the path that is drawn (strokes simplified within the
    /// fidelity budget) and the raw one the stop-and-go baseline stops at every vertex of.
    /// Both run home (or `start`) → (travel, lower, trace, lift) per stroke → home. Also the
    /// lower bound.
    fn polylines(
        &self,
        strokes: &[Vec<[f64; 2]>],
        start: &Start,
        end_hover: Option<f64>,
        home_mm: [f64; 2],
        settings: &Settings,
        b: &mut Buffers,
        est: &mut Estimates,
        budget: &PlanBudget<'_>,
    ) -> Result<(Polyline, Polyline), MotionError> {
        let lift = settings.lift_mm;
        let press = settings.press_mm;
        let home_up = self.board.point(home_mm, -lift);
        let mut path = Polyline::default();
        let mut raw = Polyline::default();
        let first = match *start {
            Start::Home => home_up,
            Start::At(p) | Start::Hover { p, .. } => p,
        };
        path.to(first, Seg { phase: Phase::Home, stroke: 0, point: 0 });
        raw.to(first, Seg { phase: Phase::Home, stroke: 0, point: 0 });
        let mut last: Option<(u32, u32, [f64; 2], Glide)> = None;
        let off_plane = self.board.plane_residual_mm.iter().fold(0.0_f64, |m, r| m.max(r.abs()));
        let glide_run =
            if off_plane > 0.0 { GLIDE_RUN.min(GLIDE_SHIFT_MM / off_plane) } else { GLIDE_RUN };
        for (si, stroke) in strokes.iter().enumerate() {
            budget.check_cancelled()?;
            let st = si as u32;
            b.pts.clear();
            b.idx.clear();
            for (pi, mm) in stroke.iter().enumerate() {
                let p = self.board.point(*mm, press);
                if b.pts.last().is_none_or(|l: &Vector3<f64>| (p - l).norm() > 1e-9) {
                    b.pts.push(p);
                    b.idx.push(pi);
                }
            }
            toolpath::relax(
                &b.pts,
                RELAX_MM * 1e-3,
                RELAX_STEP_MM * 1e-3,
                RELAX_SWEEPS,
                &mut b.anchors,
                &mut b.origins,
                &mut b.relaxed,
            );
            toolpath::simplify(&b.relaxed, SIMPLIFY_MM * 1e-3, &mut b.keep);
            // Errors name the plan point at or before a relaxed point's anchor.
            let plan_point = |k: usize, b: &Buffers| b.idx[b.origins[k]] as u32;
            // From home the pen comes at the lift height; between strokes it hops, higher the
            // further it travels.
            // (A drawing planned ahead of the arm goes on at the clearance its first part
            // stopped at.)
            let clearance = match (last, start) {
                (Some((_, _, end_mm, _)), _) => hop_clearance(settings, dist_mm(end_mm, stroke[0])),
                (None, Start::Hover { clearance_mm, .. }) => *clearance_mm,
                (None, _) => lift,
            };
            let from_mm = last.map_or(home_mm, |l| l.2);
            let hop_m = (self.board.point(stroke[0], 0.0) - self.board.point(from_mm, 0.0)).norm();
            let move_bound = if last.is_some() {
                self.hop_bound(hop_m, clearance, press, settings)
            } else if matches!(start, Start::Home) {
                self.rest_move_bound(hop_m, lift, press, settings)
            } else {
                // From where a paused arm holds (or the first part of a drawing ended) the
                // first move can be arbitrarily short: counting none keeps the bound a bound.
                0.0
            };
            let trace_m: f64 = b.pts.windows(2).map(|w| (w[1] - w[0]).norm()).sum();
            let trace_bound = bound::line_time(
                trace_m,
                self.approach_speed.min(settings.draw),
                settings.draw,
                self.pen_accel.plane,
            );
            est.accel_bound += move_bound + trace_bound;
            est.accel_bound_moves += move_bound;
            est.accel_bound_trace += trace_bound;
            // The drawn path glides on and off (the raw one, the stop-and-go baseline's, drops
            // and lifts vertically); a head planned ahead ends straight above its last point,
            // where the rest starts.
            let off_clearance = match strokes.get(si + 1) {
                Some(next) => {
                    Some(hop_clearance(settings, dist_mm(stroke[stroke.len() - 1], next[0])))
                }
                None if end_hover.is_some() => None,
                None => Some(lift),
            };
            let n_keep = b.keep.len();
            let (k0, j1) = (b.relaxed[b.keep[0]], b.relaxed[b.keep[n_keep - 1]]);
            let (on, off) = if n_keep >= 2 {
                let (k1, j0) = (b.relaxed[b.keep[1]], b.relaxed[b.keep[n_keep - 2]]);
                let room = |at: Vector3<f64>, ahead: Vector3<f64>| self.room_behind(&at, &ahead);
                (
                    glide(k0, k1, press, glide_run, Some(clearance), n_keep == 2, room(k0, k1)),
                    glide(j1, j0, press, glide_run, off_clearance, n_keep == 2, room(j1, j0)),
                )
            } else {
                (Glide::straight(k0, press), Glide::straight(j1, press))
            };
            let n = self.board.normal;
            if let Some((ps, pp, end_mm, off)) = last {
                let seg = Seg { phase: Phase::Lift, stroke: ps, point: pp };
                path.to(off.top(&n, clearance), seg);
                raw.to(self.board.point(end_mm, -clearance), seg);
            }
            let travel = Seg { phase: Phase::Travel, stroke: st, point: 0 };
            let lower = Seg { phase: Phase::Lower, stroke: st, point: 0 };
            path.to(on.top(&n, clearance), travel);
            path.to(on.down(), lower);
            raw.to(self.board.point(stroke[0], -clearance), travel);
            raw.to(b.pts[0], lower);
            for (wi, w) in b.keep.windows(2).enumerate() {
                let seg = Seg { phase: Phase::Trace, stroke: st, point: plan_point(w[0], b) };
                let to = if wi + 2 == n_keep { off.down() } else { b.relaxed[w[1]] };
                path.to(to, seg);
            }
            for k in 1..b.pts.len() {
                let seg = Seg { phase: Phase::Trace, stroke: st, point: b.idx[k - 1] as u32 };
                raw.to(b.pts[k], seg);
            }
            let last_idx = stroke.len() - 1;
            last = Some((st, last_idx as u32, stroke[last_idx], off));
        }
        let (ps, pp, end_mm, off) = last.expect("validated: at least one stroke");
        if let Some(clearance) = end_hover {
            // Ends at the top of the hop to the strokes planned next: the lift is counted
            // here, the travel and the lower with them.
            let up = self.board.point(end_mm, -clearance);
            for line in [&mut path, &mut raw] {
                line.to(up, Seg { phase: Phase::Lift, stroke: ps, point: pp });
            }
        } else {
            let up = self.board.point(end_mm, -lift);
            let back_m = (self.board.point(home_mm, 0.0) - self.board.point(end_mm, 0.0)).norm();
            let back_bound = self.rest_move_bound(back_m, lift, press, settings);
            est.accel_bound += back_bound;
            est.accel_bound_moves += back_bound;
            let (lift_seg, ret) = (
                Seg { phase: Phase::Lift, stroke: ps, point: pp },
                Seg { phase: Phase::Return, stroke: ps, point: pp },
            );
            path.to(off.top(&self.board.normal, lift), lift_seg);
            raw.to(up, lift_seg);
            for line in [&mut path, &mut raw] {
                line.to(home_up, ret);
            }
        }
        // The lower bound is of the raw drawing, whatever the planner makes of it; the
        // full-lift one has every lift and lower as long as the lift height.
        let vertical = |len: f64| {
            let near = (APPROACH_ZONE_MM * 1e-3).min(len);
            near / self.approach_speed + (len - near) / settings.travel
        };
        let full = (lift + press) * 1e-3;
        for (w, seg) in raw.points.windows(2).zip(&raw.segs) {
            let len = (w[1] - w[0]).norm();
            match seg.phase {
                Phase::Trace => {
                    est.lower_bound += len / settings.draw;
                    est.lower_bound_full_lift += len / settings.draw;
                }
                Phase::Lift | Phase::Lower => {
                    est.pen_up_m += len;
                    est.lower_bound += vertical(len);
                    est.lower_bound_full_lift += vertical(full);
                }
                _ => {
                    est.pen_up_m += len;
                    est.lower_bound += len / settings.travel;
                    est.lower_bound_full_lift += len / settings.travel;
                }
            }
        }
        Ok((path, raw))
    }

    /// Times every piece rest to rest and lays them end to end.
    fn time_pieces(
        &self,
        b: &mut Buffers,
        timing: &TimingLimits,
        budget: &PlanBudget<'_>,
        two: bool,
    ) -> Result<Timeline, MotionError> {
        let total_grid = b.s.len();
        b.t.clear();
        b.t.resize(total_grid, 0.0);
        b.x.clear();
        b.x.resize(total_grid, 0.0);
        b.m.clear();
        b.m.resize(total_grid, [0.0; JOINTS]);
        b.mvc.clear();
        b.mvc.resize(total_grid, 0.0);
        let grid = pieces::Grid {
            s: &b.s,
            q: &b.q,
            joint_tangent: &|k| self.joint_tangent(&b.q[k], &b.tan[k]),
            kappa: &b.kappa,
            cap: &b.cap,
        };
        let out = pieces::Out { offset: 0, t: &mut b.t, x: &mut b.x, m: &mut b.m, mvc: &mut b.mvc };
        // Each piece's times start at 0 here; the clock at a piece's start is the sum of the
        // pieces before it, in order.
        let piece_len = |t: &[f64], pc: &Piece| if pc.end > pc.start { t[pc.end - 1] } else { 0.0 };
        if let Err(e) = pieces::time_all(&b.pieces, &grid, out, timing, budget, &mut b.scratch, two)
        {
            let pieces::PiecesError::Stuck { piece, stuck: st } = e else {
                return Err(MotionError::Cancelled);
            };
            let clock = b.pieces[..piece].iter().fold(0.0, |c, pc| c + piece_len(&b.t, pc));
            let gi = b.pieces[piece].start + st.grid_index;
            return Err(MotionError::VelocityLimit {
                stroke: b.stroke[gi] as usize,
                phase: b.phase[gi],
                quantity: "joint velocity",
                what: match st.joint {
                    Some(j) => {
                        format!("admissible path speed near point {} (J{})", b.source[gi], j + 1)
                    }
                    None => format!("admissible path speed near point {}", b.source[gi]),
                },
                value: 0.0,
                limit: 0.0,
                time_s: clock,
            });
        }
        let mut piece_t0 = Vec::with_capacity(b.pieces.len() + 1);
        let mut clock = 0.0;
        let mut pen_down_s = 0.0;
        let mut breakdown = Breakdown::default();
        for pc in &b.pieces {
            piece_t0.push(clock);
            let len = piece_len(&b.t, pc);
            for i in pc.start..pc.end {
                b.t[i] += clock;
            }
            // An interval belongs to the phase of the grid point it ends at.
            for i in pc.start + 1..pc.end {
                let dt = b.t[i] - b.t[i - 1];
                if b.phase[i] == Phase::Trace {
                    pen_down_s += dt;
                }
                let (m0, m1) = (b.mvc[i - 1].sqrt(), b.mvc[i].sqrt());
                let at_mvc =
                    if m0 > 0.0 && m1 > 0.0 { 2.0 * (b.s[i] - b.s[i - 1]) / (m0 + m1) } else { dt };
                breakdown.add(b.phase[i], dt, at_mvc.min(dt));
            }
            if pc.end < total_grid {
                breakdown.stops += 1;
                let depth = self.board.depth(&b.p[pc.end - 1]);
                breakdown.stops_down += usize::from(depth > 0.0);
            }
            clock += len;
        }
        piece_t0.push(clock);
        Ok(Timeline { piece_t0, duration_s: clock, pen_down_s, breakdown })
    }

    /// Samples the timed path at the controller rate.
    fn sample(
        &self,
        b: &Buffers,
        marks: &StrokeMarks,
        timeline: &Timeline,
        est: &Estimates,
        budget: &PlanBudget<'_>,
        two: bool,
    ) -> Result<Trajectory, MotionError> {
        let clock = timeline.duration_s;
        let piece_t0 = &timeline.piece_t0;
        let n_samples = (clock / self.dt).ceil() as usize + 1;
        let mut joints = vec![[0.0; JOINTS]; n_samples];
        let mut tcp = vec![[0.0; 3]; n_samples];
        let mut pen_down = vec![false; n_samples];
        // Samples `from..` into the slices. Each sample depends only on its time, so two
        // halves of the drawing can be sampled at once; the walk over pieces and grid intervals
        // only moves forwards, so it starts where it would stand at sample `from`.
        let fill = |from: usize,
                    joints: &mut [Joints],
                    tcp: &mut [[f64; 3]],
                    pen_down: &mut [bool]|
         -> Result<(), MotionError> {
            let t_from = from as f64 * self.dt;
            let mut pi = piece_t0[1..b.pieces.len()].partition_point(|&t0| t_from >= t0);
            let mut k = b.pieces[pi].start;
            let pc = b.pieces[pi];
            if pc.end >= pc.start + 3 {
                k += b.t[pc.start + 1..pc.end - 1].partition_point(|&tg| t_from >= tg);
            }
            for (i, n) in (from..from + joints.len()).enumerate() {
                if n % CANCEL_EVERY_SAMPLES == 0 {
                    budget.check_cancelled()?;
                }
                let t = n as f64 * self.dt;
                while pi + 1 < b.pieces.len() && t >= piece_t0[pi + 1] {
                    pi += 1;
                    k = b.pieces[pi].start;
                }
                let pc = b.pieces[pi];
                while k + 2 < pc.end && t >= b.t[k + 1] {
                    k += 1;
                }
                // The tip follows the commanded path: cubic Hermite of the grid positions in s
                // (the FK of the sampled joints agrees to micrometres; the tests check it).
                let (q, p) = if t >= clock {
                    (b.q[pc.end - 1], b.p[pc.end - 1])
                } else {
                    let tau = (t - b.t[k]).max(0.0);
                    let s = timing::s_at(&b.s, &b.x, k, tau);
                    let w = timing::HermiteBasis::new(&b.s, k, s);
                    (w.joints(&b.q, &b.m, k), w.point(&b.p, &b.tan, k))
                };
                joints[i] = q;
                tcp[i] = [p.x, p.y, p.z];
                pen_down[i] = self.board.depth(&p) > 0.0;
            }
            Ok(())
        };
        if two {
            let half = n_samples / 2;
            let (j0, j1) = joints.split_at_mut(half);
            let (t0, t1) = tcp.split_at_mut(half);
            let (p0, p1) = pen_down.split_at_mut(half);
            let (first, second) = pieces::both(|| fill(0, j0, t0, p0), || fill(half, j1, t1, p1));
            first.and(second)?;
        } else {
            fill(0, &mut joints, &mut tcp, &mut pen_down)?;
        }
        let sample_at = |gi: usize| ((b.t[gi] / self.dt).round() as usize).min(n_samples);
        let stroke_spans: Vec<(usize, usize)> = (0..marks.touch.len())
            .map(|k| {
                let (a, z) = (sample_at(marks.touch[k]), sample_at(marks.leave[k]));
                (a.min(z), z)
            })
            .collect();
        Ok(Trajectory {
            model: self.model_name().to_string(),
            dt_s: self.dt,
            joints,
            tcp,
            pen_down,
            stroke_spans,
            duration_s: (n_samples - 1) as f64 * self.dt,
            lower_bound_s: est.lower_bound,
            lower_bound_full_lift_s: est.lower_bound_full_lift,
            accel_bound_s: est.accel_bound,
            stop_and_go_s: est.stop_and_go,
            board: self.board_frame(),
            planning_ms: 0.0,
            ik_ms: est.ik_s * 1e3,
            pen_down_s: timeline.pen_down_s,
            pen_down_mm: est.pen_down_m * 1e3,
            pen_up_mm: est.pen_up_m * 1e3,
            branch: self.branch,
            deviation_max_mm: 0.0,
            deviation_rms_mm: 0.0,
        })
    }

    /// Max and RMS distance (mm) of the pen-down samples, projected on the canvas, from their
    /// stroke's polyline as planned.
    fn deviation(&self, strokes: &[Vec<[f64; 2]>], t: &Trajectory) -> (f64, f64) {
        let (mut worst, mut sum2, mut n) = (0.0f64, 0.0, 0usize);
        let mut index = PolylineIndex::default();
        for (stroke, &(a, z)) in strokes.iter().zip(&t.stroke_spans) {
            index.reset(stroke);
            for i in a..z.min(t.tcp.len()) {
                if !t.pen_down[i] {
                    continue;
                }
                let (mm, _) = self.board.locate(&Vector3::from(t.tcp[i]));
                let d = index.distance_mm(stroke, mm);
                worst = worst.max(d);
                sum2 += d * d;
                n += 1;
            }
        }
        (worst, if n > 0 { (sum2 / n as f64).sqrt() } else { 0.0 })
    }
}

impl MotionPlanner {
    /// How far (mm, in the board plane) the canvas reaches from `at` backwards, away from
    /// `ahead`; infinite when `ahead` is `at`.
    fn room_behind(&self, at: &Vector3<f64>, ahead: &Vector3<f64>) -> f64 {
        let (p, _) = self.board.locate(at);
        let (q, _) = self.board.locate(ahead);
        let d = [q[0] - p[0], q[1] - p[1]];
        let len = d[0].hypot(d[1]);
        if len <= 1e-9 {
            return f64::INFINITY;
        }
        let size = [self.board.width_mm, self.board.height_mm];
        (0..2).fold(f64::INFINITY, |room, k| {
            // Going backwards is along -d.
            let back = -d[k] / len;
            let to_edge = if back > 1e-12 {
                (size[k] - p[k]) / back
            } else if back < -1e-12 {
                p[k] / -back
            } else {
                f64::INFINITY
            };
            room.min(to_edge)
        })
    }

    /// Least time of a hop `d` (m) across the board clearing it by `clearance_mm`: up and down
    /// along the normal from the press depth, at rest along it at both ends and at the
    /// approach speed near the board, while crossing `d` no faster than the approach speed at
    /// lift-off and touch-down (and throughout when the hop stays in the approach zone).
    fn hop_bound(&self, d: f64, clearance_mm: f64, press_mm: f64, st: &Settings) -> f64 {
        let a = &self.pen_accel;
        let h = (press_mm + clearance_mm) * 1e-3;
        let zone = (press_mm + clearance_mm.min(APPROACH_ZONE_MM)) * 1e-3;
        let v_air = if clearance_mm <= APPROACH_ZONE_MM { self.approach_speed } else { st.travel };
        bound::hop_time(h, zone, self.approach_speed, a.normal).max(bound::line_time(
            d,
            self.approach_speed,
            v_air,
            a.plane,
        ))
    }

    /// Least time of the move between home and a stroke: `d` (m) at the lift height from or
    /// to rest, and the lift or lower of the lift height plus the press depth.
    fn rest_move_bound(&self, d: f64, lift_mm: f64, press_mm: f64, st: &Settings) -> f64 {
        let a = &self.pen_accel;
        let h = (press_mm + lift_mm) * 1e-3;
        let zone = (press_mm + lift_mm.min(APPROACH_ZONE_MM)) * 1e-3;
        let vertical = (2.0 * (h / a.normal).sqrt()).max(zone / self.approach_speed);
        vertical.max(bound::line_time(d, 0.0, st.travel, a.plane))
    }
}

/// How the pen comes onto (or leaves) the board at one end of a stroke: it crosses the
/// surface at the stroke's end point `at` (at press depth; the surface is `press_mm` above it)
/// moving along `dir` (unit, in the board plane, pointing into the stroke) and reaches the
/// press depth `run_mm` further on. A zero run is straight down.
#[derive(Debug, Clone, Copy)]
struct Glide {
    at: Vector3<f64>,
    dir: Vector3<f64>,
    run_mm: f64,
    press_mm: f64,
}

impl Glide {
    fn straight(at: Vector3<f64>, press_mm: f64) -> Glide {
        Glide { at, dir: Vector3::zeros(), run_mm: 0.0, press_mm }
    }

    /// Where the glide line is `clearance_mm` above the board: behind the end point.
    fn top(&self, normal: &Vector3<f64>, clearance_mm: f64) -> Vector3<f64> {
        let back = if self.run_mm > 0.0 { self.run_mm * clearance_mm / self.press_mm } else { 0.0 };
        self.at - normal * ((self.press_mm + clearance_mm) * 1e-3) - self.dir * (back * 1e-3)
    }

    /// Where it reaches the press depth, on the stroke's first chord.
    fn down(&self) -> Vector3<f64> {
        self.at + self.dir * (self.run_mm * 1e-3)
    }
}

/// The glide onto a stroke's end `p0` (at press depth) whose first chord runs to `p1`, for a
/// pen coming from `clearance_mm` above the board and reaching the press depth `run_per_press`
/// press depths on (`None`: straight down, as where a head planned ahead stops). A one-chord
/// stroke shares its chord between both ends. `room_mm` is how far the canvas reaches behind
/// `p0`: the glide starts no further back, so the pen stays above the canvas the board was
/// checked for and a stroke at its edge comes down steeper.
fn glide(
    p0: Vector3<f64>,
    p1: Vector3<f64>,
    press_mm: f64,
    run_per_press: f64,
    clearance_mm: Option<f64>,
    one_chord: bool,
    room_mm: f64,
) -> Glide {
    let chord_mm = (p1 - p0).norm() * 1e3;
    let Some(clearance_mm) = clearance_mm else { return Glide::straight(p0, press_mm) };
    if !(press_mm > 0.0 && clearance_mm > 0.0 && chord_mm > 1e-6) {
        return Glide::straight(p0, press_mm);
    }
    let share = if one_chord { 0.25 } else { 1.0 / 3.0 };
    let run_mm = (run_per_press * press_mm)
        .min(share * chord_mm)
        .min(GLIDE_BACK_MM.min(room_mm.max(0.0)) * press_mm / clearance_mm);
    Glide { at: p0, dir: (p1 - p0) / (chord_mm * 1e-3), run_mm, press_mm }
}

/// Pen clearance (mm) of the hop between two strokes `travel_mm` apart.
fn hop_clearance(st: &Settings, travel_mm: f64) -> f64 {
    st.hop_mm.max(travel_mm * HOP_PER_TRAVEL).min(st.lift_mm)
}

fn dist_mm(a: [f64; 2], b: [f64; 2]) -> f64 {
    ((a[0] - b[0]).powi(2) + (a[1] - b[1]).powi(2)).sqrt()
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::kinematics::joint_distance;
    use crate::motion::MotionConfig;

    #[test]
    fn a_long_drawing_planned_on_two_threads_is_the_one_planned_on_one() {
        // 40 wavy strokes across the canvas: enough grid points for two threads, and pieces of
        // many lengths.
        let p = MotionPlanner::new(&MotionConfig::default()).unwrap();
        let [w, h] = p.canvas_mm();
        let strokes: Vec<Vec<[f64; 2]>> = (0..40)
            .map(|i| {
                let y = 12.0 + (h - 24.0) * i as f64 / 39.0;
                (0..=160)
                    .map(|k| {
                        let x = 10.0 + (w - 20.0) * k as f64 / 160.0;
                        [x, y + 2.5 * (x * (0.05 + 0.01 * (i % 5) as f64)).sin()]
                    })
                    .collect()
            })
            .collect();
        let pen = PenOverrides::default();
        // What is planned while the arm draws stays on one thread.
        let alone = PlanBudget { one_thread: true, ..PlanBudget::UNLIMITED };
        let one = p.plan_within(&strokes, [0.0, 0.0], &pen, &alone).unwrap();
        assert!(!pieces::USED_TWO.with(std::cell::Cell::get), "a second thread was used");
        let two = p.plan(&strokes, [0.0, 0.0], &pen).unwrap();
        assert!(
            pieces::threads() < 2 || pieces::USED_TWO.with(std::cell::Cell::get),
            "the drawing must be long enough for two threads"
        );
        assert!(two.joints.len() > 10_000, "{} samples", two.joints.len());
        assert_eq!(one.joints, two.joints);
        assert_eq!(one.tcp, two.tcp);
        assert_eq!(one.pen_down, two.pen_down);
        assert_eq!(one.stroke_spans, two.stroke_spans);
        for (a, b) in [
            (one.duration_s, two.duration_s),
            (one.pen_down_s, two.pen_down_s),
            (one.stop_and_go_s, two.stop_and_go_s),
            (one.deviation_max_mm, two.deviation_max_mm),
            (one.deviation_rms_mm, two.deviation_rms_mm),
        ] {
            assert_eq!(a.to_bits(), b.to_bits());
        }
    }

    #[test]
    fn joint_tangents_are_the_derivative_of_the_ik_along_the_tip_path() {
        let p = MotionPlanner::new(&MotionConfig::default()).unwrap();
        let q_ref = p.home_joints();
        let b = &p.board;
        for (mm, depth) in [([30.0, 40.0], 3.0), ([105.0, 150.0], -4.0), ([180.0, 260.0], 0.0)] {
            let at = b.point(mm, depth);
            for t in [b.ex.normalize(), (b.ex + b.ey).normalize(), b.normal] {
                let q = p.solve(&at, &q_ref).unwrap().q;
                let m = p.joint_tangent(&q, &t);
                let eps = 1e-6;
                let ahead = p.solve(&(at + t * eps), &q).unwrap().q;
                let behind = p.solve(&(at - t * eps), &q).unwrap().q;
                for j in 0..JOINTS {
                    let fd = (ahead[j] - behind[j]) / (2.0 * eps);
                    assert!((fd - m[j]).abs() < 1e-5 * (1.0 + fd.abs()), "J{j}: {fd} {}", m[j]);
                }
            }
        }
    }

    #[test]
    fn a_plan_starts_and_ends_at_rest_above_home_and_spans_every_stroke() {
        let p = MotionPlanner::new(&MotionConfig::default()).unwrap();
        let strokes = vec![
            vec![[50.0, 50.0], [80.0, 50.0], [80.0, 80.0]],
            vec![[120.0, 100.0]],
            vec![[100.0, 200.0], [60.0, 220.0]],
        ];
        let t = p.plan(&strokes, [0.0, 0.0], &PenOverrides::default()).unwrap();
        assert_eq!(t.stroke_spans.len(), 3);
        assert!(t.stroke_spans.windows(2).all(|w| w[0].1 <= w[1].0));
        assert_eq!(t.joints.first(), Some(&p.home_joints()));
        assert!(joint_distance(t.joints.last().unwrap(), &p.home_joints()) < 1e-6);
        assert!(!t.pen_down[0] && !t.pen_down[t.pen_down.len() - 1]);
        assert!(t.duration_s >= t.lower_bound_s && t.stop_and_go_s > t.lower_bound_s);
        let expected = ((t.joints.len() - 1) as f64 * t.dt_s - t.duration_s).abs();
        assert!(expected < 1e-9);
    }

    #[test]
    fn samples_over_a_joint_limit_are_timed_again_with_the_safe_margin() {
        let p = MotionPlanner::new(&MotionConfig::default()).unwrap();
        // Tight curves, where joint acceleration binds along most of the path.
        let strokes: Vec<Vec<[f64; 2]>> = (0..4)
            .map(|k| {
                (0..=60)
                    .map(|i| {
                        let a = std::f64::consts::TAU * i as f64 / 60.0;
                        [50.0 + 30.0 * k as f64 + 6.0 * a.cos(), 120.0 + 6.0 * a.sin()]
                    })
                    .collect()
            })
            .collect();
        let pen = PenOverrides::default();
        let timed = |margin: f64| {
            let mut q = p.clone();
            q.timing.acceleration = p.limits.acceleration.map(|a| a * margin);
            q.plan(&strokes, [0.0, 0.0], &pen)
        };
        let tight = timed(super::super::ACC_MARGIN).unwrap();
        let safe = timed(super::super::ACC_MARGIN_SAFE).unwrap();
        assert!(tight.duration_s < safe.duration_s, "{} {}", tight.duration_s, safe.duration_s);
        // Timed above the limit, the samples break it, so the plan is the safe margin's.
        let over = timed(1.15).unwrap();
        assert_eq!(over.duration_s, safe.duration_s);
        assert_eq!(over.joints, safe.joints);
        assert!(safety::check_samples(&p.arm, &p.limits, &over).is_ok());
    }

    #[test]
    fn a_head_ends_at_rest_at_the_top_of_the_hop_where_the_rest_starts() {
        let p = MotionPlanner::new(&MotionConfig::default()).unwrap();
        let strokes = vec![
            vec![[50.0, 50.0], [80.0, 50.0], [80.0, 80.0]],
            vec![[90.0, 90.0], [120.0, 100.0]],
            vec![[125.0, 110.0], [100.0, 200.0], [60.0, 220.0]],
            vec![[70.0, 230.0], [40.0, 260.0]],
        ];
        let (home, pen, budget) = ([0.0, 0.0], PenOverrides::default(), PlanBudget::UNLIMITED);
        let whole = p.plan(&strokes, home, &pen).unwrap();
        let (head, hover) = p.plan_head(&strokes[..2], strokes[2][0], home, &pen, &budget).unwrap();
        let rest = p.plan_after(&strokes[2..], &hover, home, &pen, &budget).unwrap();
        // The head stops above its last point at the hop's clearance, where the rest starts
        // in the same joints; the rest ends at home like every plan.
        assert_eq!(head.joints.first(), Some(&p.home_joints()));
        assert_eq!(head.joints.last(), Some(&hover.q));
        let c = p.contact(&hover.q);
        assert!((c.canvas_mm[0] - 120.0).abs() < 1e-6 && (c.canvas_mm[1] - 100.0).abs() < 1e-6);
        assert!((c.depth_mm + hover.clearance_mm).abs() < 1e-6, "{c:?} {hover:?}");
        assert!(hover.clearance_mm >= 4.0 && hover.clearance_mm < 25.0, "{hover:?}");
        assert!(joint_distance(&rest.joints[0], &hover.q) < 1e-9);
        assert!(joint_distance(rest.joints.last().unwrap(), &p.home_joints()) < 1e-6);
        // At rest where they meet: the last and first steps are what stopping at the joint
        // acceleration limits leaves (a·dt²/2, micro-radians), not a moving arm's.
        let n = head.joints.len();
        assert!(joint_distance(&head.joints[n - 1], &head.joints[n - 2]) < 1e-4);
        assert!(joint_distance(&rest.joints[1], &rest.joints[0]) < 1e-4);
        assert_eq!((head.stroke_spans.len(), rest.stroke_spans.len()), (2, 2));
        // Two parts cost one stop more than the whole, never less than it.
        let split = head.duration_s + rest.duration_s;
        assert!(
            split >= whole.duration_s - 0.05 && split <= whole.duration_s + 1.0,
            "{split} vs {}",
            whole.duration_s
        );
        for t in [&head, &rest] {
            assert!(t.deviation_max_mm <= FIDELITY_MM, "{}", t.deviation_max_mm);
        }
        let bound = head.lower_bound_s + rest.lower_bound_s;
        assert!((bound - whole.lower_bound_s).abs() < 1e-6, "{bound} vs {}", whole.lower_bound_s);
    }

    /// Highest pen clearance above the board (mm) between the end of stroke k and the start
    /// of stroke k + 1.
    fn clearance_between(p: &MotionPlanner, t: &Trajectory, k: usize) -> f64 {
        let (from, to) = (t.stroke_spans[k].1, t.stroke_spans[k + 1].0);
        (from..to.max(from))
            .map(|i| -p.board().locate(&Vector3::from(t.tcp[i])).1)
            .fold(f64::NEG_INFINITY, f64::max)
    }

    #[test]
    fn near_strokes_are_joined_by_a_low_hop_and_far_ones_by_the_full_lift() {
        let p = MotionPlanner::new(&MotionConfig::default()).unwrap();
        let strokes = vec![
            vec![[50.0, 50.0], [70.0, 50.0]],
            vec![[75.0, 50.0], [95.0, 55.0]],
            vec![[180.0, 250.0], [190.0, 260.0]],
        ];
        let t = p.plan(&strokes, [0.0, 0.0], &PenOverrides::default()).unwrap();
        let near = clearance_between(&p, &t, 0);
        let far = clearance_between(&p, &t, 1);
        let hop = MotionConfig::default().hop_mm;
        // Above the hop by no more than the micrometres the tip's interpolation between grid
        // points overshoots where a corner arc meets a line.
        assert!(near > hop - 0.5 && near <= hop + 0.01, "near hop {near} mm");
        assert!((far - p.board().lift_mm).abs() < 0.5, "far hop {far} mm");
        // Every bound is below the trajectory, the acceleration-aware one the closest.
        assert!(t.lower_bound_s < t.lower_bound_full_lift_s);
        assert!(t.lower_bound_s <= t.accel_bound_s && t.accel_bound_s <= t.duration_s);
        // A hop as high as the lift is the full lift everywhere.
        let full = MotionPlanner::new(&MotionConfig { hop_mm: 25.0, ..MotionConfig::default() })
            .unwrap()
            .plan(&strokes, [0.0, 0.0], &PenOverrides::default())
            .unwrap();
        assert!((clearance_between(&p, &full, 0) - p.board().lift_mm).abs() < 0.5);
        assert!((full.lower_bound_s - full.lower_bound_full_lift_s).abs() < 1e-9);
        assert!(t.duration_s < full.duration_s, "{} vs {}", t.duration_s, full.duration_s);
    }

    /// Two straight strokes along x, 5 mm apart: (60, 100)–(120, 100), (125, 100)–(180, 100).
    fn two_strokes_in_line() -> Vec<Vec<[f64; 2]>> {
        vec![vec![[60.0, 100.0], [120.0, 100.0]], vec![[125.0, 100.0], [180.0, 100.0]]]
    }

    /// How far behind the second of [`two_strokes_in_line`] (mm along x) the tip is when it
    /// is last 1 mm above the board before touching down.
    fn behind_at_1mm(p: &MotionPlanner, t: &Trajectory) -> f64 {
        let (a1, _) = t.stroke_spans[1];
        let down = (a1..t.tcp.len()).find(|&i| t.pen_down[i]).unwrap();
        let at = |i: usize| p.board().locate(&Vector3::from(t.tcp[i]));
        let above = (a1..down).rev().find(|&i| at(i).1 < -1.0).unwrap();
        125.0 - at(above).0[0]
    }

    #[test]
    fn the_pen_glides_onto_the_first_point_and_off_the_last_one() {
        let p = MotionPlanner::new(&MotionConfig::default()).unwrap();
        let t = p.plan(&two_strokes_in_line(), [0.0, 0.0], &PenOverrides::default()).unwrap();
        let at = |i: usize| p.board().locate(&Vector3::from(t.tcp[i]));
        // Where the sampled tip crosses the surface between samples `i` and `i + 1`.
        let crossing = |i: usize| {
            let ((a, da), (b, db)) = (at(i), at(i + 1));
            let f = da / (da - db);
            [a[0] + f * (b[0] - a[0]), a[1] + f * (b[1] - a[1])]
        };
        let near =
            |c: [f64; 2], q: [f64; 2]| ((c[0] - q[0]).powi(2) + (c[1] - q[1]).powi(2)).sqrt();
        let (a1, _) = t.stroke_spans[1];
        let first_down = (a1..t.tcp.len()).find(|&i| t.pen_down[i]).unwrap();
        let c = crossing(first_down - 1);
        assert!(near(c, [125.0, 100.0]) < 0.05, "ink starts at {c:?}");
        // Coming down along the stroke, not straight down: 1 mm above the board the tip is
        // still behind the first point.
        let behind = behind_at_1mm(&p, &t);
        assert!(125.0 - behind < 124.6, "1 mm up {behind} mm behind");
        let (_, z0) = t.stroke_spans[0];
        let last_down = (0..z0.max(1)).rev().find(|&i| t.pen_down[i]).unwrap();
        let c = crossing(last_down);
        assert!(near(c, [120.0, 100.0]) < 0.05, "ink ends at {c:?}");
        let up = (last_down..t.tcp.len()).find(|&i| at(i).1 < -1.0).unwrap();
        assert!(at(up).0[0] > 120.4, "1 mm up at {:?}", at(up).0);
        // The ink is the strokes' length, ramps included; the glides cost no fidelity.
        assert!((t.pen_down_mm - 115.0).abs() < 0.5, "{}", t.pen_down_mm);
        assert!(t.deviation_max_mm < 0.3, "{}", t.deviation_max_mm);
    }

    #[test]
    fn a_stroke_at_the_canvas_edge_glides_from_above_the_canvas_only() {
        let p = MotionPlanner::new(&MotionConfig::default()).unwrap();
        let (w, h) = (p.board().width_mm, p.board().height_mm);
        // Strokes from each edge and corner, heading into the canvas and ending on an edge,
        // so every glide would start behind the edge.
        let strokes = vec![
            vec![[0.0, 150.0], [30.0, 150.0]],
            vec![[w, 160.0], [w - 30.0, 160.0]],
            vec![[100.0, 0.0], [100.0, 30.0]],
            vec![[110.0, h], [110.0, h - 30.0], [110.0, h]],
            vec![[0.0, 0.0], [20.0, 20.0], [0.0, 0.0]],
            vec![[w, h], [w - 20.0, h - 20.0]],
        ];
        let t = p.plan(&strokes, [0.0, 0.0], &PenOverrides::default()).unwrap();
        let mut worst = 0.0_f64;
        for q in &t.tcp {
            let ([x, y], _) = p.board().locate(&Vector3::from(*q));
            worst = worst.max(-x).max(x - w).max(-y).max(y - h);
        }
        // Micrometres of interpolation between grid points, not the 4 mm of a whole glide.
        assert!(worst < 0.05, "the tip passed {worst} mm outside the canvas");
        assert!(t.deviation_max_mm < 0.3, "{}", t.deviation_max_mm);
        // Inside the canvas a stroke still glides.
        let inside = p.plan(&two_strokes_in_line(), [0.0, 0.0], &PenOverrides::default()).unwrap();
        assert!(behind_at_1mm(&p, &inside) > 0.4);
    }

    #[test]
    fn a_board_taught_off_its_plane_gets_a_steeper_glide() {
        // The built-in board, its corners twisted 0.75 mm off their plane either way.
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("twisted.toml");
        let b = MotionPlanner::new(&MotionConfig::default()).unwrap().board().clone();
        let corner = |mm: [f64; 2], off: f64| {
            let p = b.point(mm, off);
            format!("[{}, {}, {}]", p[0], p[1], p[2])
        };
        let (w, h) = (b.width_mm, b.height_mm);
        std::fs::write(
            &path,
            format!(
                "top_left = {}\ntop_right = {}\nbottom_right = {}\nbottom_left = {}\n\
                 canvas_width_mm = {w}\ncanvas_height_mm = {h}\nlift_mm = {}\npress_mm = {}\n\
                 plane_tolerance_mm = 2.0\nshape_tolerance_mm = 3.0\n",
                corner([0.0, 0.0], 0.75),
                corner([w, 0.0], -0.75),
                corner([w, h], 0.75),
                corner([0.0, h], -0.75),
                b.lift_mm,
                b.press_mm,
            ),
        )
        .unwrap();
        let twisted = MotionPlanner::new(&MotionConfig {
            calibration: Some(path),
            ..MotionConfig::default()
        })
        .unwrap();
        let r = twisted.board().plane_residual_mm;
        assert!(r.iter().all(|r| (r.abs() - 0.75).abs() < 0.01), "{r:?}");
        let back = |p: &MotionPlanner| {
            let t = p.plan(&two_strokes_in_line(), [0.0, 0.0], &PenOverrides::default()).unwrap();
            behind_at_1mm(p, &t)
        };
        let flat = MotionPlanner::new(&MotionConfig::default()).unwrap();
        let (on_flat, on_twisted) = (back(&flat), back(&twisted));
        // 1 mm × tan 30° on the flat board; 1 mm × 0.15 / 0.75 on the twisted one.
        assert!((on_flat - 0.577).abs() < 0.1, "{on_flat} mm");
        assert!((on_twisted - 0.2).abs() < 0.1, "{on_twisted} mm");
    }

    #[test]
    fn a_single_point_stroke_is_a_dot_with_no_trace_piece() {
        let p = MotionPlanner::new(&MotionConfig::default()).unwrap();
        let t = p.plan(&[vec![[100.0, 100.0]]], [0.0, 0.0], &PenOverrides::default()).unwrap();
        assert!(t.pen_down.iter().any(|d| *d), "the pen touches the board for a dot");
        assert!(t.pen_down_mm < 1e-9, "{}", t.pen_down_mm);
        // Between strokes a dot is hopped to and from like any stroke, straight down and up.
        let strokes = vec![
            vec![[50.0, 50.0], [70.0, 50.0]],
            vec![[72.0, 50.0]],
            vec![[74.0, 50.0], [94.0, 50.0]],
        ];
        let t = p.plan(&strokes, [0.0, 0.0], &PenOverrides::default()).unwrap();
        let hop = MotionConfig::default().hop_mm;
        for k in 0..2 {
            let c = clearance_between(&p, &t, k);
            assert!(c > hop - 0.5 && c <= hop + 0.6, "hop {k}: {c} mm");
        }
    }
}
