//! Runs one planned trajectory on a driver: move to start, stream set-points at the controller
//! rate, follow the arm's feedback (stroke progress, ink), and stop in a controlled way on an
//! abort, a vanished client or a silent or faulted controller.
//!
//! Everything here runs on one dedicated thread per drawing; the gRPC side talks to it through
//! a [`StopSignal`] and a [`ProgressSink`].
//!
//! A controlled stop follows the planned path with a time scale `r` ramped from 1 to 0, so the
//! joints decelerate along the path the pen was already tracing instead of jumping; the ramp
//! rate is the fastest that keeps `|q̈|·r² + |q̇|·ṙ` within half the acceleration limit. The pen
//! is then lifted along the board normal.

use std::sync::Mutex;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

use nalgebra::{Matrix3, SMatrix, Vector3};

use crate::drivers::{Driver, DriverError, Feedback};
use crate::model::{Contact, JOINTS, JointLimits, Joints, Trajectory};
use crate::motion::{LiftError, MotionPlanner};

/// What the executor needs from the motion stack.
pub trait ArmModel: Send + Sync {
    /// Where the pen tip is relative to the board for these joints.
    fn contact(&self, q: &Joints) -> Contact;
    fn limits(&self) -> JointLimits;
    /// Joint poses moving the pen tip from `q` along the board normal until it is
    /// `clearance_mm` clear of the board (≤ 1 mm apart). Empty when it already is.
    ///
    /// The default solves the 3-D tip task (canvas x, y, depth) with damped least squares on
    /// [`ArmModel::contact`]; an implementation with full-pose IK should override it to keep the
    /// tool orientation exactly.
    fn lift_path(&self, q: &Joints, clearance_mm: f64) -> Result<Vec<Joints>, LiftError> {
        dls_lift_path(self, q, clearance_mm)
    }
}

/// The planner is the arm model of real drawings: exact lifts on the drawing's IK branch and
/// tool orientation.
impl ArmModel for MotionPlanner {
    fn contact(&self, q: &Joints) -> Contact {
        MotionPlanner::contact(self, q)
    }
    fn limits(&self) -> JointLimits {
        *MotionPlanner::limits(self)
    }
    fn lift_path(&self, q: &Joints, clearance_mm: f64) -> Result<Vec<Joints>, LiftError> {
        MotionPlanner::lift_path(self, q, clearance_mm)
    }
}

/// A stop request shared between the gRPC side and the executor thread. A stop ends the
/// drawing; a pause stops the arm the same way but keeps the drawing to be resumed.
#[derive(Debug, Default)]
pub struct StopSignal {
    requested: AtomicBool,
    reason: Mutex<Option<String>>,
    pause: AtomicBool,
}

impl StopSignal {
    /// Requests a stop; the first reason given wins. Returns false if one was already pending.
    pub fn request(&self, reason: impl Into<String>) -> bool {
        let mut r = self.reason.lock().unwrap_or_else(|e| e.into_inner());
        if r.is_some() {
            return false;
        }
        *r = Some(reason.into());
        self.requested.store(true, Ordering::Release);
        true
    }

    pub fn is_requested(&self) -> bool {
        self.requested.load(Ordering::Acquire)
    }

    pub fn reason(&self) -> Option<String> {
        self.reason.lock().unwrap_or_else(|e| e.into_inner()).clone()
    }

    /// Asks the executor to come to a controlled stop and return [`Outcome::Paused`]. A stop
    /// requested as well wins.
    pub fn request_pause(&self) {
        self.pause.store(true, Ordering::Release);
    }

    pub fn pause_requested(&self) -> bool {
        self.pause.load(Ordering::Acquire)
    }

    /// Clears a pause request (the pause is over, or it was served).
    pub fn clear_pause(&self) {
        self.pause.store(false, Ordering::Release);
    }
}

/// A move to the drawing's start at least this long (s) is announced with
/// [`Progress::Approaching`].
const APPROACH_EVENT_S: f64 = 0.5;

/// Progress the executor reports while it draws.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Progress {
    StrokeStarted {
        index: u32,
        total: u32,
        elapsed_s: f64,
    },
    StrokeFinished {
        index: u32,
        total: u32,
        elapsed_s: f64,
    },
    /// Moving to the drawing's start first, for `duration_s`, before any stroke.
    Approaching {
        duration_s: f64,
        gap_rad: f64,
    },
}

/// Where progress goes; `closed` tells the executor the client stopped listening.
pub trait ProgressSink {
    fn send(&self, p: Progress);
    fn closed(&self) -> bool;
}

#[derive(Debug, Clone, PartialEq)]
pub enum Outcome {
    Done,
    Aborted {
        reason: String,
    },
    /// Stopped on a pause request: the pen is up and the arm at rest; `strokes_done` strokes
    /// are finished, so the drawing continues with stroke `strokes_done`.
    Paused,
    /// `fault`: the driver is dead or faulted, the agent must not draw until reset.
    Failed {
        code: String,
        message: String,
        fault: bool,
    },
}

#[derive(Debug, Clone)]
pub struct Execution {
    pub outcome: Outcome,
    pub strokes_done: u32,
    /// Simulated/arm time of the whole job (approach, drawing, stop and lift), seconds.
    pub motion_s: f64,
    pub wall_s: f64,
    pub setpoints: u64,
}

#[derive(Debug, Clone, Copy)]
pub struct ExecSettings {
    /// No feedback (or no accepted set-point) for this long while motion is pending: the
    /// controller is considered dead.
    pub watchdog: Duration,
    /// Pen clearance above the board for lifts after a stop (mm).
    pub lift_clearance_mm: f64,
    /// Fraction of the joint limits used by moves the executor generates itself.
    pub limit_scale: f64,
}

impl Default for ExecSettings {
    fn default() -> Self {
        ExecSettings {
            watchdog: Duration::from_millis(150),
            lift_clearance_mm: 20.0,
            limit_scale: 0.5,
        }
    }
}

/// Share of the acceleration limit a controlled stop may use on top of nothing: the planned
/// acceleration is part of it (see [`stop_ramp`]).
const STOP_ACCEL_FRACTION: f64 = 0.9;

/// Why streaming had to stop early.
enum Interrupt {
    Stop(String),
    Pause,
    Driver(DriverError),
}

struct Run<'a> {
    driver: &'a mut dyn Driver,
    arm: &'a dyn ArmModel,
    sink: &'a dyn ProgressSink,
    stop: &'a StopSignal,
    ink: &'a mut dyn FnMut([f64; 2], [f64; 2]),
    settings: ExecSettings,
    dt: f64,
    seq: u64,
    acked: Option<u64>,
    last_feedback_at: Instant,
    fb: Vec<Feedback>,
    last_commanded: Joints,
    pen_at: Option<[f64; 2]>,
    /// Sequence number of trajectory sample 0.
    traj_seq0: Option<u64>,
    /// First sequence number after the last trajectory sample streamed (stop ramps and lifts
    /// are not trajectory samples, whatever their numbers).
    traj_seq_end: u64,
    spans: Vec<(usize, usize)>,
    next_start: usize,
    next_finish: usize,
}

impl Run<'_> {
    fn elapsed(&self, seq: u64) -> f64 {
        (seq + 1) as f64 * self.dt
    }

    /// Streams one set-point and takes whatever feedback has arrived. `interruptible` checks
    /// the stop signal and the client first.
    fn step(&mut self, q: &Joints, interruptible: bool) -> Result<(), Interrupt> {
        if interruptible {
            if let Some(reason) = self.stop.reason() {
                return Err(Interrupt::Stop(reason));
            }
            if self.stop.pause_requested() {
                return Err(Interrupt::Pause);
            }
            if self.sink.closed() {
                return Err(Interrupt::Stop("the client's Draw stream went away".into()));
            }
        }
        let deadline = Instant::now() + self.settings.watchdog;
        self.driver.command(self.seq, q, deadline).map_err(Interrupt::Driver)?;
        self.seq += 1;
        self.last_commanded = *q;
        self.pump(None)
    }

    /// Takes feedback (waiting until `deadline` if given) and enforces the watchdog.
    fn pump(&mut self, deadline: Option<Instant>) -> Result<(), Interrupt> {
        let mut fb = std::mem::take(&mut self.fb);
        fb.clear();
        let r = self.driver.feedback(&mut fb, deadline);
        let now = Instant::now();
        if !fb.is_empty() {
            self.last_feedback_at = now;
        }
        for f in &fb {
            self.on_feedback(f);
        }
        self.fb = fb;
        r.map_err(Interrupt::Driver)?;
        let pending = self.acked.map_or(self.seq > 0, |a| a + 1 < self.seq);
        if pending && now.duration_since(self.last_feedback_at) > self.settings.watchdog {
            return Err(Interrupt::Driver(DriverError::Timeout(format!(
                "no feedback from the arm for {} ms",
                now.duration_since(self.last_feedback_at).as_millis()
            ))));
        }
        Ok(())
    }

    /// Waits until the arm has executed every set-point sent.
    fn drain(&mut self) -> Result<(), Interrupt> {
        while self.acked.map_or(self.seq > 0, |a| a + 1 < self.seq) {
            self.pump(Some(Instant::now() + self.settings.watchdog / 4))?;
        }
        Ok(())
    }

    fn on_feedback(&mut self, f: &Feedback) {
        self.acked = Some(f.seq);
        let c = self.arm.contact(&f.q);
        if c.depth_mm > 0.0 {
            let from = self.pen_at.unwrap_or(c.canvas_mm);
            (self.ink)(from, c.canvas_mm);
            self.pen_at = Some(c.canvas_mm);
        } else {
            self.pen_at = None;
        }
        let Some(seq0) = self.traj_seq0 else { return };
        if f.seq < seq0 || f.seq >= self.traj_seq_end {
            return;
        }
        let idx = (f.seq - seq0) as usize;
        let total = self.spans.len() as u32;
        let elapsed_s = self.elapsed(f.seq);
        loop {
            if self.next_start < self.spans.len()
                && self.next_start == self.next_finish
                && idx >= self.spans[self.next_start].0
            {
                let index = self.next_start as u32;
                self.sink.send(Progress::StrokeStarted { index, total, elapsed_s });
                self.next_start += 1;
                continue;
            }
            if self.next_finish < self.next_start
                && idx + 1 >= self.spans[self.next_finish].1.max(self.spans[self.next_finish].0 + 1)
            {
                let index = self.next_finish as u32;
                self.sink.send(Progress::StrokeFinished { index, total, elapsed_s });
                self.next_finish += 1;
                continue;
            }
            break;
        }
    }

    fn stream(&mut self, path: &[Joints], interruptible: bool) -> Result<(), Interrupt> {
        for q in path {
            self.step(q, interruptible)?;
        }
        Ok(())
    }
}

/// Draws `traj` on `driver`. Never panics on driver trouble; the outcome says what happened.
pub fn execute(
    driver: &mut dyn Driver,
    arm: &dyn ArmModel,
    traj: &Trajectory,
    stop: &StopSignal,
    sink: &dyn ProgressSink,
    ink: &mut dyn FnMut([f64; 2], [f64; 2]),
    settings: ExecSettings,
) -> Execution {
    let wall0 = Instant::now();
    let limits = arm.limits();
    let dt = traj.dt_s;
    let finish = |outcome: Outcome, run: Option<&Run<'_>>| Execution {
        outcome,
        strokes_done: run.map_or(0, |r| r.next_finish as u32),
        motion_s: run.map_or(0.0, |r| r.seq as f64 * dt),
        wall_s: wall0.elapsed().as_secs_f64(),
        setpoints: run.map_or(0, |r| r.seq),
    };
    if traj.joints.is_empty() || !(dt.is_finite() && dt > 0.0) {
        return finish(
            Outcome::Failed {
                code: "empty_trajectory".into(),
                message: "the planner returned no samples".into(),
                fault: false,
            },
            None,
        );
    }
    if let Some(reason) = stop.reason() {
        return finish(Outcome::Aborted { reason }, None);
    }

    let start = match driver.engage(dt, Instant::now() + Duration::from_secs(2)) {
        Ok(q) => q,
        Err(e) => return finish(driver_failure(e), None),
    };

    // A driver of a real arm may refuse to move it to the start unless asked to, and then
    // only slowly.
    let policy = driver.start_policy();
    let gap = (0..JOINTS).map(|j| (start[j] - traj.joints[0][j]).abs()).fold(0.0, f64::max);
    if gap > policy.tolerance_rad && !policy.move_to_start {
        return finish(
            Outcome::Failed {
                code: "start_mismatch".into(),
                message: format!(
                    "the arm is {gap:.3} rad from the drawing's start pose (tolerance {} rad) \
                     and moving there is not enabled",
                    policy.tolerance_rad
                ),
                fault: false,
            },
            None,
        );
    }
    let approach_settings = ExecSettings {
        limit_scale: settings.limit_scale * policy.speed_scale.clamp(1e-3, 1.0),
        ..settings
    };
    let approach =
        match approach_path(arm, &start, &traj.joints[0], dt, &approach_settings, &limits) {
            Ok(p) => p,
            Err(message) => {
                return finish(
                    Outcome::Failed { code: "approach_blocked".into(), message, fault: false },
                    None,
                );
            }
        };

    // At a driver's slow start speed this can take longer than the service waits for news;
    // a short settling move is not worth an event.
    let approach_s = approach.len() as f64 * dt;
    if approach_s >= APPROACH_EVENT_S {
        tracing::info!(
            duration_s = approach_s,
            gap_rad = gap,
            "moving the arm to the drawing's start"
        );
        sink.send(Progress::Approaching { duration_s: approach_s, gap_rad: gap });
    }
    let mut run = Run {
        driver,
        arm,
        sink,
        stop,
        ink,
        settings,
        dt,
        seq: 0,
        acked: None,
        last_feedback_at: Instant::now(),
        fb: Vec::with_capacity(64),
        last_commanded: start,
        pen_at: None,
        traj_seq0: None,
        traj_seq_end: u64::MAX,
        spans: traj.stroke_spans.clone(),
        next_start: 0,
        next_finish: 0,
    };

    // Where an interruption caught the arm: the path being streamed and its last commanded
    // sample (None when the path had not started, i.e. the arm is at rest).
    tracing::debug!(approach = approach.len(), samples = traj.joints.len(), "streaming");
    let mut result = Ok(());
    let mut stopped_on: Option<(&[Joints], usize)> = None;
    for (path, is_traj) in [(&approach[..], false), (&traj.joints[..], true)] {
        if is_traj {
            run.traj_seq0 = Some(run.seq);
        }
        let mut last = None;
        for (i, q) in path.iter().enumerate() {
            if let Err(e) = run.step(q, true) {
                result = Err(e);
                break;
            }
            last = Some(i);
        }
        if result.is_err() {
            stopped_on = last.map(|i| (path, i));
            break;
        }
    }
    if result.is_ok() {
        result = run.drain();
    }

    let outcome = match result {
        Ok(()) => Outcome::Done,
        Err(Interrupt::Driver(e)) => {
            // The link is dead or faulted: nothing we stream would be executed. Ask the
            // controller to hold (best effort) and report; the agent goes to FAULT.
            run.driver.stop();
            tracing::error!(error = %e, "driver failure while drawing");
            driver_failure(e)
        }
        Err(Interrupt::Stop(reason)) => {
            tracing::info!(%reason, "controlled stop");
            run.traj_seq_end = run.seq;
            match controlled_stop(&mut run, stopped_on, &limits) {
                Ok(()) => Outcome::Aborted { reason },
                Err(Interrupt::Driver(e)) => {
                    run.driver.stop();
                    driver_failure(e)
                }
                Err(Interrupt::Stop(_) | Interrupt::Pause) => Outcome::Aborted { reason },
            }
        }
        Err(Interrupt::Pause) => {
            tracing::info!(strokes_done = run.next_finish, "controlled stop for a pause");
            // Progress made during the ramp is not reported: the interrupted stroke is drawn
            // again in full on resume.
            run.traj_seq_end = run.seq;
            match controlled_stop(&mut run, stopped_on, &limits) {
                Ok(()) => match run.stop.reason() {
                    Some(reason) => Outcome::Aborted { reason },
                    None => Outcome::Paused,
                },
                Err(Interrupt::Driver(e)) => {
                    run.driver.stop();
                    driver_failure(e)
                }
                Err(Interrupt::Stop(reason)) => Outcome::Aborted { reason },
                Err(Interrupt::Pause) => Outcome::Paused,
            }
        }
    };
    finish(outcome, Some(&run))
}

/// How a drawing ends when the controller link or the arm failed (the agent goes to FAULT).
pub(crate) fn driver_failure(e: DriverError) -> Outcome {
    Outcome::Failed { code: e.code().to_string(), message: e.detail(), fault: true }
}

/// Decelerates along the path being streamed (from its last commanded sample), then lifts
/// the pen and waits for the arm to settle.
fn controlled_stop(
    run: &mut Run<'_>,
    stopped_on: Option<(&[Joints], usize)>,
    limits: &JointLimits,
) -> Result<(), Interrupt> {
    let dt = run.dt;
    let ramp = match stopped_on {
        Some((path, i)) => stop_ramp(path, i, dt, limits, STOP_ACCEL_FRACTION),
        None => Vec::new(),
    };
    tracing::debug!(
        ramp = ramp.len(),
        at_seq = run.seq,
        path_len = stopped_on.map_or(0, |(p, _)| p.len()),
        from = stopped_on.map_or(0, |(_, i)| i),
        "stop ramp"
    );
    run.stream(&ramp, false)?;
    let q = run.last_commanded;
    match run.arm.lift_path(&q, run.settings.lift_clearance_mm) {
        Ok(waypoints) if !waypoints.is_empty() => {
            let mut path = vec![q];
            path.extend(waypoints);
            let lift = time_path(&path, dt, limits, run.settings.limit_scale);
            tracing::debug!(
                waypoints = path.len(),
                samples = lift.len(),
                at_seq = run.seq,
                "pen lift"
            );
            run.stream(&lift, false)?;
        }
        Ok(_) => {}
        Err(e) => tracing::warn!(error = %e, "could not lift the pen after the stop"),
    }
    run.drain()
}

/// Set-points that bring the motion of `joints` (sampled every `dt`) from sample `from` to
/// rest along the same path, with every joint's acceleration within `scale` of its limit.
///
/// With path time `u` advancing at rate `r` (1 = as planned) the joint acceleration is
/// `q''(u)·r² − q'(u)·ṙ`, where `ṙ ≥ 0` is the deceleration of `r`. Each joint bounds `ṙ` to an
/// interval (`q''·r²` is the planned acceleration, already within the limit, so `ṙ = 0` is
/// always feasible); the ramp takes the fastest `ṙ` all joints allow.
pub fn stop_ramp(
    joints: &[Joints],
    from: usize,
    dt: f64,
    limits: &JointLimits,
    scale: f64,
) -> Vec<Joints> {
    let n = joints.len();
    if n < 2 || from + 1 >= n {
        return Vec::new();
    }
    // No faster than 20 ms: quicker would be a jolt even within the acceleration limit.
    let rdot_max: f64 = 1.0 / 0.02;
    let mut u = from as f64;
    let mut r = 1.0_f64;
    let mut out = Vec::new();
    while r > 0.0 {
        let k = (u.floor() as usize).min(n - 2);
        let k2 = (k + 2).min(n - 1);
        let km = k.saturating_sub(1);
        let (qm, q0, q1, q2) = (&joints[km], &joints[k], &joints[k + 1], &joints[k2]);
        let (mut lo, mut hi) = (0.0_f64, rdot_max);
        for j in 0..JOINTS {
            let qd = (q1[j] - q0[j]) / dt;
            if qd.abs() < 1e-9 {
                continue;
            }
            // The velocity kinks of linear interpolation at the samples either side of `u`.
            let kink_prev = if k > 0 { (q1[j] - 2.0 * q0[j] + qm[j]) / (dt * dt) } else { 0.0 };
            let kink_next = (q2[j] - 2.0 * q1[j] + q0[j]) / (dt * dt);
            let a_max = scale * limits.acceleration[j];
            // Interpolating between samples concentrates the planned velocity change in the
            // ticks that cross a sample: a tick carries anything from none of it to q''·r of
            // the kink just passed or the one ahead, so the deceleration term must fit with
            // each extreme.
            for planned in [0.0, kink_prev * r, kink_next * r] {
                let (b0, b1) = ((planned - a_max) / qd, (planned + a_max) / qd);
                lo = lo.max(b0.min(b1));
                hi = hi.min(b0.max(b1));
            }
        }
        // Infeasible (the plan itself uses more than `scale` of a limit here): keep following
        // the plan unchanged, which is within the limits, until the ramp can resume.
        let rdot = if lo > hi { 0.0 } else { hi.max(0.0) };
        r = (r - rdot * dt).max(0.0);
        u += r;
        if u >= (n - 1) as f64 {
            out.push(joints[n - 1]);
            break;
        }
        out.push(interp(joints, u));
        if out.len() > 100_000 {
            // A guard against a degenerate (NaN) trajectory looping forever.
            break;
        }
    }
    out
}

fn interp(joints: &[Joints], u: f64) -> Joints {
    let k = (u.floor() as usize).min(joints.len() - 2);
    let f = u - k as f64;
    let mut q = [0.0; JOINTS];
    for j in 0..JOINTS {
        q[j] = joints[k][j] + f * (joints[k + 1][j] - joints[k][j]);
    }
    q
}

/// Samples a rest-to-rest move along the joint-space polyline `path` with a cosine speed
/// profile whose peak joint velocity and acceleration stay within `scale` of the limits.
pub fn time_path(path: &[Joints], dt: f64, limits: &JointLimits, scale: f64) -> Vec<Joints> {
    if path.len() < 2 {
        return Vec::new();
    }
    // Arc length per joint of the whole path bounds what each joint travels.
    let mut travel = [0.0; JOINTS];
    for w in path.windows(2) {
        for j in 0..JOINTS {
            travel[j] += (w[1][j] - w[0][j]).abs();
        }
    }
    // q(s) = d·(1 − cos πs)/2: peak velocity π d / 2T, peak acceleration π² d / 2T².
    let pi = std::f64::consts::PI;
    let mut t: f64 = 0.0;
    for (j, &d) in travel.iter().enumerate() {
        t = t.max(pi * d / (2.0 * scale * limits.velocity[j]));
        t = t.max((pi * pi * d / (2.0 * scale * limits.acceleration[j])).sqrt());
    }
    let steps = ((t / dt).ceil() as usize).max(2);
    // Parameterised by joint-space arc length, so unevenly spaced waypoints do not turn into
    // speed jumps.
    let mut cum = Vec::with_capacity(path.len());
    let mut total = 0.0;
    cum.push(0.0);
    for w in path.windows(2) {
        total += (0..JOINTS).map(|j| (w[1][j] - w[0][j]).powi(2)).sum::<f64>().sqrt();
        cum.push(total);
    }
    (1..=steps)
        .map(|i| {
            let s = 0.5 * (1.0 - (pi * i as f64 / steps as f64).cos());
            let target = s * total;
            let k = cum.partition_point(|&c| c <= target).clamp(1, path.len() - 1) - 1;
            let seg = cum[k + 1] - cum[k];
            let f = if seg > 0.0 { ((target - cum[k]) / seg).clamp(0.0, 1.0) } else { 1.0 };
            std::array::from_fn(|j| path[k][j] + f * (path[k + 1][j] - path[k][j]))
        })
        .collect()
}

/// The move from where the arm is to the trajectory's first sample: nothing if it is already
/// there; otherwise lift clear of the board first, then a joint move, checked to never touch it.
fn approach_path(
    arm: &dyn ArmModel,
    from: &Joints,
    to: &Joints,
    dt: f64,
    settings: &ExecSettings,
    limits: &JointLimits,
) -> Result<Vec<Joints>, String> {
    let far = (0..JOINTS).map(|j| (from[j] - to[j]).abs()).fold(0.0, f64::max);
    if far < 1e-6 {
        return Ok(Vec::new());
    }
    let mut path = Vec::new();
    let mut lifted = *from;
    if arm.contact(from).depth_mm > -1.0 {
        let mut waypoints = vec![*from];
        waypoints
            .extend(arm.lift_path(from, settings.lift_clearance_mm).map_err(|e| e.to_string())?);
        lifted = *waypoints.last().unwrap_or(from);
        path.extend(time_path(&waypoints, dt, limits, settings.limit_scale));
    }
    let travel = time_path(&[lifted, *to], dt, limits, settings.limit_scale);
    // The trajectory's start may itself touch the board; everything before it must not.
    for q in travel.iter().take(travel.len().saturating_sub(1)) {
        let c = arm.contact(q);
        if c.depth_mm > 0.0 {
            return Err(format!(
                "moving to the drawing's start pose would touch the board at canvas \
                 ({:.1}, {:.1}) mm",
                c.canvas_mm[0], c.canvas_mm[1]
            ));
        }
    }
    path.extend(travel);
    Ok(path)
}

/// Damped-least-squares lift on the tip task `(canvas x, canvas y, depth)`.
fn dls_lift_path<A: ArmModel + ?Sized>(
    arm: &A,
    q: &Joints,
    clearance_mm: f64,
) -> Result<Vec<Joints>, LiftError> {
    let tip = |q: &Joints| {
        let c = arm.contact(q);
        Vector3::new(c.canvas_mm[0], c.canvas_mm[1], c.depth_mm)
    };
    let start = tip(q);
    let target_depth = -clearance_mm.abs();
    if start.z <= target_depth {
        return Ok(Vec::new());
    }
    let steps = ((start.z - target_depth) / 1.0).ceil().max(1.0) as usize;
    let mut cur = *q;
    let mut out = Vec::with_capacity(steps);
    for s in 1..=steps {
        let depth = start.z + (target_depth - start.z) * s as f64 / steps as f64;
        let goal = Vector3::new(start.x, start.y, depth);
        let mut ok = false;
        for _ in 0..20 {
            let x = tip(&cur);
            let e = goal - x;
            if e.norm() < 1e-4 {
                ok = true;
                break;
            }
            let h = 1e-6;
            let mut jac = SMatrix::<f64, 3, JOINTS>::zeros();
            for j in 0..JOINTS {
                let mut qp = cur;
                let mut qm = cur;
                qp[j] += h;
                qm[j] -= h;
                let d = (tip(&qp) - tip(&qm)) / (2.0 * h);
                jac.set_column(j, &d);
            }
            let lambda2 = 1e-4;
            let jjt = jac * jac.transpose() + Matrix3::identity() * lambda2;
            let Some(inv) = jjt.try_inverse() else { break };
            let dq = jac.transpose() * (inv * e);
            for j in 0..JOINTS {
                cur[j] += dq[j];
            }
        }
        if !ok && (goal - tip(&cur)).norm() > 1e-2 {
            return Err(LiftError::Diverged { depth_mm: depth });
        }
        out.push(cur);
    }
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::drivers::sim::{SimConfig, SimDriver};
    use crate::model::BoardFrame;
    use std::cell::RefCell;

    /// A toy arm: joint 1 and 2 move the tip in canvas x/y, joint 3 pushes it into the board
    /// (100 mm per rad each, pressed when positive).
    struct ToyArm;
    impl ArmModel for ToyArm {
        fn contact(&self, q: &Joints) -> Contact {
            Contact { canvas_mm: [100.0 * q[0], 100.0 * q[1]], depth_mm: 100.0 * q[2] }
        }
        fn limits(&self) -> JointLimits {
            JointLimits::wide()
        }
    }

    #[derive(Default)]
    struct Sink {
        events: RefCell<Vec<Progress>>,
        closed_after: Option<usize>,
    }
    impl ProgressSink for Sink {
        fn send(&self, p: Progress) {
            self.events.borrow_mut().push(p);
        }
        fn closed(&self) -> bool {
            self.closed_after.is_some_and(|n| self.events.borrow().len() >= n)
        }
    }

    const DT: f64 = 0.002;
    const START: Joints = [0.1, 0.1, -0.02, 0.0, 0.0, 0.0];

    /// Rest-to-rest cosine move between two poses.
    fn seg(a: Joints, b: Joints, t: f64) -> Vec<Joints> {
        let n = (t / DT).round() as usize;
        (1..=n)
            .map(|i| {
                let s = 0.5 * (1.0 - (std::f64::consts::PI * i as f64 / n as f64).cos());
                let mut q = [0.0; JOINTS];
                for j in 0..JOINTS {
                    q[j] = a[j] + s * (b[j] - a[j]);
                }
                q
            })
            .collect()
    }

    /// Two horizontal strokes: lower, trace, lift — with x in rad (100 mm/rad).
    fn toy_traj() -> Trajectory {
        let up = -0.02; // 2 mm above
        let down = 0.03; // 3 mm pressed
        let mut joints = vec![START];
        let mut spans = Vec::new();
        let mut pen_down = vec![false];
        for (y, x0, x1) in [(0.1, 0.1, 0.6), (0.5, 0.6, 0.1)] {
            let last = *joints.last().unwrap();
            joints.extend(seg(last, [x0, y, up, 0.0, 0.0, 0.0], 1.0));
            let last = *joints.last().unwrap();
            joints.extend(seg(last, [x0, y, down, 0.0, 0.0, 0.0], 0.3));
            let s = joints.len();
            let last = *joints.last().unwrap();
            joints.extend(seg(last, [x1, y, down, 0.0, 0.0, 0.0], 1.0));
            spans.push((s, joints.len()));
            let last = *joints.last().unwrap();
            joints.extend(seg(last, [x1, y, up, 0.0, 0.0, 0.0], 0.3));
        }
        pen_down.resize(joints.len(), false);
        let n = joints.len();
        Trajectory {
            model: "toy".into(),
            dt_s: DT,
            tcp: vec![[0.0; 3]; n],
            pen_down,
            stroke_spans: spans,
            duration_s: n as f64 * DT,
            lower_bound_s: 0.0,
            lower_bound_full_lift_s: 0.0,
            accel_bound_s: 0.0,
            stop_and_go_s: 0.0,
            deviation_max_mm: 0.0,
            deviation_rms_mm: 0.0,
            board: BoardFrame { origin: [0.0; 3], normal: [0.0, 0.0, 1.0] },
            planning_ms: 0.0,
            ik_ms: 0.0,
            pen_down_s: 0.0,
            pen_down_mm: 0.0,
            pen_up_mm: 0.0,
            branch: 0,
            joints,
        }
    }

    fn sim(cfg: SimConfig) -> SimDriver {
        SimDriver::new(SimConfig { speed: 200.0, ..cfg }, START)
    }

    fn run(
        driver: &mut SimDriver,
        stop: &StopSignal,
        sink: &Sink,
    ) -> (Execution, Vec<([f64; 2], [f64; 2])>) {
        let mut ink = Vec::new();
        let traj = toy_traj();
        let ex = execute(
            driver,
            &ToyArm,
            &traj,
            stop,
            sink,
            &mut |a, b| ink.push((a, b)),
            ExecSettings { lift_clearance_mm: 5.0, ..ExecSettings::default() },
        );
        (ex, ink)
    }

    #[test]
    fn draws_every_stroke_and_inks_only_pressed_segments() {
        let mut d = sim(SimConfig::default());
        let sink = Sink::default();
        let (ex, ink) = run(&mut d, &StopSignal::default(), &sink);
        assert_eq!(ex.outcome, Outcome::Done);
        assert_eq!(ex.strokes_done, 2);
        let ev = sink.events.borrow();
        assert_eq!(ev.len(), 4);
        assert!(matches!(ev[0], Progress::StrokeStarted { index: 0, total: 2, .. }));
        assert!(matches!(ev[1], Progress::StrokeFinished { index: 0, total: 2, .. }));
        assert!(matches!(ev[3], Progress::StrokeFinished { index: 1, total: 2, .. }));
        // Ink lies on the two stroke lines (y = 10 and 50 mm) and spans them.
        assert!(!ink.is_empty());
        for (a, b) in &ink {
            for p in [a, b] {
                assert!((p[1] - 10.0).abs() < 0.5 || (p[1] - 50.0).abs() < 0.5, "{p:?}");
            }
        }
        let max_x = ink.iter().map(|(_, b)| b[0]).fold(0.0, f64::max);
        assert!(max_x > 59.0, "{max_x}");
    }

    #[test]
    fn abort_ramps_down_within_limits_then_lifts() {
        let mut d = sim(SimConfig::default());
        let stop = StopSignal::default();
        let sink = Sink::default();
        // Stop once the pen has inked 20 mm of stroke 0 (x from 10 to 60 mm).
        let ex = execute(
            &mut d,
            &ToyArm,
            &toy_traj(),
            &stop,
            &sink,
            &mut |_, b| {
                if b[0] > 30.0 {
                    stop.request("test abort");
                }
            },
            ExecSettings { lift_clearance_mm: 5.0, ..ExecSettings::default() },
        );
        // The sim checks every commanded acceleration: an instant stop would fault it.
        assert_eq!(ex.outcome, Outcome::Aborted { reason: "test abort".into() });
        let q = d.last_actual().unwrap();
        assert_eq!(ex.strokes_done, 0);
        let c = ToyArm.contact(&q);
        assert!(c.depth_mm < -4.9, "pen lifted: {c:?}");
        // Decelerated along the stroke: past the stop point, well before the stroke's end.
        assert!(c.canvas_mm[0] > 30.5 && c.canvas_mm[0] < 55.0, "{c:?}");
        assert!((c.canvas_mm[1] - 10.0).abs() < 0.1, "lift is along the normal: {c:?}");
    }

    #[test]
    fn a_pause_stops_like_an_abort_but_reports_paused_with_the_finished_strokes() {
        let mut d = sim(SimConfig::default());
        let stop = StopSignal::default();
        let sink = Sink::default();
        // Pause part-way through stroke 1 (y = 50 mm, x from 60 down to 10 mm).
        let ex = execute(
            &mut d,
            &ToyArm,
            &toy_traj(),
            &stop,
            &sink,
            &mut |_, b| {
                if (b[1] - 50.0).abs() < 0.5 && b[0] < 40.0 {
                    stop.request_pause();
                }
            },
            ExecSettings { lift_clearance_mm: 5.0, ..ExecSettings::default() },
        );
        assert_eq!(ex.outcome, Outcome::Paused);
        assert_eq!(ex.strokes_done, 1, "stroke 0 finished, stroke 1 interrupted");
        let c = ToyArm.contact(&d.last_actual().unwrap());
        assert!(c.depth_mm < -4.9, "pen lifted: {c:?}");
        assert!((c.canvas_mm[1] - 50.0).abs() < 0.1 && c.canvas_mm[0] > 10.5, "{c:?}");
        // An abort during the pause's own stop ramp wins over the pause.
        let mut d = sim(SimConfig::default());
        let stop = StopSignal::default();
        let ex = execute(
            &mut d,
            &ToyArm,
            &toy_traj(),
            &stop,
            &Sink::default(),
            &mut |_, b| {
                if b[0] > 30.0 {
                    stop.request_pause();
                    stop.request("aborted while pausing");
                }
            },
            ExecSettings { lift_clearance_mm: 5.0, ..ExecSettings::default() },
        );
        assert_eq!(ex.outcome, Outcome::Aborted { reason: "aborted while pausing".into() });
    }

    #[test]
    fn a_closed_client_stops_the_arm() {
        let mut d = sim(SimConfig::default());
        let sink = Sink { closed_after: Some(1), ..Sink::default() };
        let (ex, _) = run(&mut d, &StopSignal::default(), &sink);
        assert!(
            matches!(ex.outcome, Outcome::Aborted { ref reason } if reason.contains("went away"))
        );
        assert!(ex.strokes_done < 2);
    }

    #[test]
    fn a_silent_controller_fails_with_driver_timeout() {
        let mut d = sim(SimConfig { fail_after_s: Some(0.4), ..SimConfig::default() });
        let sink = Sink::default();
        let t0 = Instant::now();
        let (ex, _) = run(&mut d, &StopSignal::default(), &sink);
        match ex.outcome {
            Outcome::Failed { code, fault, .. } => {
                assert_eq!(code, "driver_timeout");
                assert!(fault);
            }
            other => panic!("{other:?}"),
        }
        assert!(t0.elapsed() < Duration::from_secs(2));
    }

    #[test]
    fn a_joint_fault_fails_the_job() {
        let mut d = sim(SimConfig { joint_fault_after_s: Some(0.7), ..SimConfig::default() });
        let (ex, _) = run(&mut d, &StopSignal::default(), &Sink::default());
        assert!(
            matches!(ex.outcome, Outcome::Failed { ref code, fault: true, .. } if code == "joint_fault")
        );
    }

    #[test]
    fn approach_moves_from_a_pressed_pose_by_lifting_first() {
        // The arm rests pressed on the board somewhere else (after a fault, say).
        let mut d = SimDriver::new(
            SimConfig { speed: 200.0, ..SimConfig::default() },
            [0.4, 0.4, 0.02, 0.0, 0.0, 0.0],
        );
        let sink = Sink::default();
        let (ex, ink) = run(&mut d, &StopSignal::default(), &sink);
        assert_eq!(ex.outcome, Outcome::Done);
        // No ink dragged from (40, 40) to the start: ink only on stroke lines.
        for (a, _) in &ink {
            assert!((a[1] - 10.0).abs() < 0.5 || (a[1] - 50.0).abs() < 0.5 || a[0] > 39.0, "{a:?}");
        }
    }

    #[test]
    fn a_stop_during_the_approach_decelerates_too() {
        struct CloseAfter(std::cell::Cell<usize>);
        impl ProgressSink for CloseAfter {
            fn send(&self, _: Progress) {}
            fn closed(&self) -> bool {
                self.0.set(self.0.get() + 1);
                self.0.get() > 300
            }
        }
        let mut d = SimDriver::new(
            SimConfig { speed: 200.0, ..SimConfig::default() },
            [0.4, 0.4, 0.02, 0.0, 0.0, 0.0],
        );
        let ex = execute(
            &mut d,
            &ToyArm,
            &toy_traj(),
            &StopSignal::default(),
            &CloseAfter(std::cell::Cell::new(0)),
            &mut |_, _| {},
            ExecSettings { lift_clearance_mm: 5.0, ..ExecSettings::default() },
        );
        // An instant halt mid-move would be an acceleration violation in the sim.
        assert!(matches!(ex.outcome, Outcome::Aborted { .. }), "{:?}", ex.outcome);
        let q = d.last_actual().unwrap();
        assert!(q[0] < 0.4 - 0.01 && q[0] > 0.1 + 0.01, "stopped part-way: {q:?}");
    }

    #[test]
    fn stop_ramp_stays_within_the_limit_while_the_plan_is_accelerating_hard() {
        let lim = JointLimits::wide();
        // Peak planned acceleration at 85 % of the limit; stop at T/4, where the plan is still
        // speeding up at 60 % of the limit with most of its speed.
        let a_peak = 0.85 * lim.acceleration[0];
        let d = a_peak * 2.0 / (std::f64::consts::PI * std::f64::consts::PI);
        let path = seg([0.0; JOINTS], [d, 0.0, 0.0, 0.0, 0.0, 0.0], 1.0);
        let from = path.len() / 4;
        let ramp = stop_ramp(&path, from, DT, &lim, STOP_ACCEL_FRACTION);
        let mut all = path[from - 2..=from].to_vec();
        all.extend(&ramp);
        let mut worst: f64 = 0.0;
        for w in all.windows(3) {
            let a = ((w[2][0] - 2.0 * w[1][0] + w[0][0]) / (DT * DT)).abs();
            worst = worst.max(a);
        }
        assert!(worst <= STOP_ACCEL_FRACTION * lim.acceleration[0] * 1.02, "{worst}");
        let n = all.len();
        assert!(((all[n - 1][0] - all[n - 2][0]) / DT).abs() < 1e-9);
        assert!(ramp.len() < 500, "{}", ramp.len());
    }

    #[test]
    fn stop_ramp_respects_acceleration() {
        let traj = toy_traj();
        let lim = JointLimits::wide();
        let from = traj.stroke_spans[0].0 + 100;
        let ramp = stop_ramp(&traj.joints, from, DT, &lim, 0.5);
        let n_ramp = ramp.len();
        assert!(ramp.len() > 5);
        let mut all = traj.joints[from - 2..=from].to_vec();
        all.extend(ramp);
        for w in all.windows(3) {
            for (j, ((a0, a1), a2)) in w[0].iter().zip(&w[1]).zip(&w[2]).enumerate() {
                let a = (a2 - 2.0 * a1 + a0) / (DT * DT);
                assert!(a.abs() <= 0.5 * lim.acceleration[j] + 0.5, "joint {j}: {a}");
            }
        }
        assert!(n_ramp < 500, "stops within a second: {n_ramp}");
        let n = all.len();
        let v_end = (all[n - 1][0] - all[n - 2][0]) / DT;
        assert!(v_end.abs() < 1e-9, "comes to rest: {v_end}");
    }
}
