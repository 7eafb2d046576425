//! The agent's state behind the gRPC service: the arm, the job that holds it, the fault, and
//! the finished drawings. A job owns the arm from the moment its Draw is accepted (before
//! planning) until its final event, through a [`Claim`]; two racing Draws can never both plan or
//! interleave motion. The drawing runs on a dedicated executor thread that owns the claim.

use std::collections::VecDeque;
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::{Arc, Mutex, MutexGuard};
use std::time::{Duration, Instant};

use painter_proto::v1 as pb;
use tokio::sync::{mpsc, watch};
use tonic::Status;
use tracing::{Span, info, warn};

use super::arm::{Arm, ArmClaim};
use super::config::{PlanLimits, SheetChange};
use super::pause::{self, HoldEnd, PauseControl, PauseSettings};
use super::status::AgentError;
use super::validation::PlanBounds;
use crate::drivers::{DriverError, DriverKind};
use crate::executor::{self, ExecSettings, Execution, Outcome, Progress, ProgressSink, StopSignal};
use crate::model::{Joints, Trajectory};
use crate::motion::{MotionError, MotionPlanner, PenOverrides, PlanBudget};
use crate::render::InkCanvas;

/// The job holding the arm, as other calls see it.
#[derive(Debug)]
pub(super) struct ActiveJob {
    pub id: String,
    pub stop: StopSignal,
    pub pause: PauseControl,
    /// Becomes true once the arm is free again.
    pub done: watch::Sender<bool>,
}

/// What a drawing needs beyond its first trajectory to be resumed part-way.
#[derive(Debug, Clone)]
pub(super) struct DrawJob {
    /// Every stroke of the plan, in the plan's numbering.
    pub strokes: Vec<Vec<[f64; 2]>>,
    pub home_mm: [f64; 2],
    pub pen: PenOverrides,
    /// The stroke the first trajectory starts with.
    pub first_stroke: u32,
}

#[derive(Debug, Clone)]
pub(super) struct StoredDrawing {
    pub job_id: String,
    pub png: Arc<Vec<u8>>,
    pub complete: bool,
}

#[derive(Debug, Default)]
pub(super) struct Inner {
    pub job: Option<Arc<ActiveJob>>,
    pub fault: Option<String>,
    pub drawings: VecDeque<StoredDrawing>,
    pub shutting_down: bool,
    /// Controller period of the last trajectory, for re-engaging on Reset.
    pub cycle_s: Option<f64>,
    /// The sheet on the board was drawn on by this job ("": not confirmed since start) and is
    /// not known to be changed (only with [`SheetChange::Operator`]).
    pub sheet_used_by: Option<String>,
}

/// How the planner runs of an agent ended, as counted so far.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct PlanningStats {
    /// Planners still running (each holds the arm).
    pub running: u64,
    pub completed: u64,
    /// Refused by the planner (unreachable, too long, …).
    pub refused: u64,
    /// Stopped early: the caller went away or the job was aborted.
    pub cancelled: u64,
}

#[derive(Debug, Default)]
pub(super) struct PlanningCounters {
    running: AtomicU64,
    completed: AtomicU64,
    refused: AtomicU64,
    cancelled: AtomicU64,
}

/// One planner run; counted as running until it is finished with an outcome.
pub(super) struct PlannerRun<'a>(&'a PlanningCounters);

#[derive(Debug, Clone, Copy)]
pub(super) enum PlanEnd {
    Completed,
    Refused,
    Cancelled,
}

impl PlanEnd {
    /// How a planner run that returned `r` ended.
    pub fn of<T>(r: &Result<T, MotionError>) -> Self {
        match r {
            Ok(_) => PlanEnd::Completed,
            Err(MotionError::Cancelled) => PlanEnd::Cancelled,
            Err(_) => PlanEnd::Refused,
        }
    }
}

impl PlanningCounters {
    pub fn start(&self) -> PlannerRun<'_> {
        self.running.fetch_add(1, Ordering::SeqCst);
        PlannerRun(self)
    }

    pub fn snapshot(&self) -> PlanningStats {
        PlanningStats {
            running: self.running.load(Ordering::SeqCst),
            completed: self.completed.load(Ordering::SeqCst),
            refused: self.refused.load(Ordering::SeqCst),
            cancelled: self.cancelled.load(Ordering::SeqCst),
        }
    }
}

impl PlannerRun<'_> {
    pub fn finish(self, end: PlanEnd) {
        let c = match end {
            PlanEnd::Completed => &self.0.completed,
            PlanEnd::Refused => &self.0.refused,
            PlanEnd::Cancelled => &self.0.cancelled,
        };
        c.fetch_add(1, Ordering::SeqCst);
        // Drop does the `running` decrement, also for a run that panicked.
    }
}

impl Drop for PlannerRun<'_> {
    fn drop(&mut self) {
        self.0.running.fetch_sub(1, Ordering::SeqCst);
    }
}

pub(super) struct Agent {
    pub robot_id: String,
    pub driver_kind: DriverKind,
    pub planner: Arc<MotionPlanner>,
    arm: Arm,
    inner: Mutex<Inner>,
    pub health: watch::Sender<bool>,
    pub keep_drawings: usize,
    pub settings: ExecSettings,
    pub px_per_mm: f64,
    pub limits: PlanLimits,
    pub planning: PlanningCounters,
    pub pause: PauseSettings,
    /// See [`super::config::ServeConfig::plan_ahead_points`].
    pub plan_ahead_points: usize,
    /// The highest fencing token a Draw was accepted with (0: none yet).
    fence: std::sync::atomic::AtomicU64,
    sheet_change: SheetChange,
}

/// The arm, held by one job. Dropping it returns the driver first and then ends the job, so
/// whoever waits for the job's end finds the arm free.
pub(super) struct Claim {
    // Field order is drop order: the driver goes back before the job is marked done.
    arm: ArmClaim,
    ticket: JobTicket,
}

/// Ends the job's bookkeeping on drop.
struct JobTicket {
    agent: Arc<Agent>,
    job: Arc<ActiveJob>,
}

impl Drop for JobTicket {
    fn drop(&mut self) {
        let mut inner = self.agent.lock();
        if inner.job.as_ref().is_some_and(|j| Arc::ptr_eq(j, &self.job)) {
            inner.job = None;
        }
        drop(inner);
        self.job.done.send_replace(true);
    }
}

pub(super) type EventTx = mpsc::UnboundedSender<Result<pb::DrawEvent, Status>>;

impl Agent {
    pub fn new(
        robot_id: String,
        driver_kind: DriverKind,
        planner: Arc<MotionPlanner>,
        driver: Box<dyn crate::drivers::Driver>,
        keep_drawings: usize,
        settings: ExecSettings,
        px_per_mm: f64,
    ) -> Self {
        Agent {
            robot_id,
            driver_kind,
            planner,
            arm: Arm::new(driver),
            inner: Mutex::new(Inner::default()),
            health: watch::channel(true).0,
            keep_drawings: keep_drawings.max(1),
            settings,
            px_per_mm,
            limits: PlanLimits::default(),
            planning: PlanningCounters::default(),
            pause: PauseSettings::default(),
            plan_ahead_points: super::config::PLAN_AHEAD_POINTS,
            fence: std::sync::atomic::AtomicU64::new(0),
            sheet_change: SheetChange::Auto,
        }
    }

    /// With [`SheetChange::Operator`] the sheet on the board is not known to be fresh until the
    /// operator says so, also right after start.
    pub fn set_sheet_change(&mut self, policy: SheetChange) {
        self.sheet_change = policy;
        self.lock().sheet_used_by = (policy == SheetChange::Operator).then(String::new);
    }

    /// Whether `job_id` may be drawn from `first_stroke` on the sheet now on the board: not
    /// when another drawing used it and nobody changed it since. A restart of that drawing
    /// part-way belongs on it. Called while the Draw holds the arm, so no drawing can end (and
    /// mark the sheet) in between.
    pub fn check_sheet(&self, job_id: &str, first_stroke: u32) -> Result<(), AgentError> {
        match &self.lock().sheet_used_by {
            Some(by) if !(first_stroke > 0 && by == job_id) => {
                Err(AgentError::SheetUsed { by: (!by.is_empty()).then(|| by.clone()) })
            }
            _ => Ok(()),
        }
    }

    /// The operator put a fresh sheet on: returns the job whose drawing was taken off (`Some("")`
    /// when the sheet was not confirmed since start, `None` when it was already fresh).
    pub fn sheet_changed(self: &Arc<Self>) -> Result<Option<String>, AgentError> {
        // Holding the arm: a drawing cannot be going on, nor end and mark the sheet meanwhile.
        let claim = self.claim("", true)?;
        let previous = self.lock().sheet_used_by.take();
        drop(claim);
        Ok(previous)
    }

    /// Accepts a Draw's fencing token, called while the Draw holds the arm (so two Draws
    /// cannot race here): a token below the highest accepted is refused; 0 (a sender without
    /// leases) is always accepted and changes nothing.
    pub fn accept_fence(&self, token: u64) -> Result<(), AgentError> {
        use std::sync::atomic::Ordering;
        if token == 0 {
            return Ok(());
        }
        // One atomic step: an Info raising the fence at the same time is never undone.
        let highest = self.fence.fetch_max(token, Ordering::AcqRel);
        if token < highest {
            return Err(AgentError::StaleFence { token, highest });
        }
        Ok(())
    }

    /// A new lease holder announces its token (Info) before it sends any Draw: from then on
    /// the old holder's Draws are refused, even while the arm is busy with its last drawing.
    pub fn raise_fence(&self, token: u64) {
        let old = self.fence.fetch_max(token, std::sync::atomic::Ordering::AcqRel);
        if token > old && old > 0 {
            info!(token, previous = old, "fencing token raised by a new lease holder");
        }
    }

    /// What a Draw is checked against before it claims the arm.
    pub fn plan_bounds(&self) -> PlanBounds {
        PlanBounds {
            canvas_mm: self.planner.canvas_mm(),
            speed_cap_mm_s: self.planner.limits().tool_speed_mm_s,
            lift_mm: self.planner.board().lift_mm,
            dt_s: self.planner.dt_s(),
            limits: self.limits,
        }
    }

    pub fn lock(&self) -> MutexGuard<'_, Inner> {
        self.inner.lock().unwrap_or_else(|e| e.into_inner())
    }

    /// Takes the arm for `job_id`; refused while busy, in FAULT (unless `reset`) or shutting
    /// down.
    pub fn claim(self: &Arc<Self>, job_id: &str, reset: bool) -> Result<Claim, AgentError> {
        let Some(arm) = self.arm.try_claim() else {
            let job = self.lock().job.as_ref().map(|j| j.id.clone());
            return Err(AgentError::Busy { job });
        };
        let mut inner = self.lock();
        if inner.shutting_down {
            return Err(AgentError::ShuttingDown);
        }
        if let (false, Some(f)) = (reset, &inner.fault) {
            return Err(AgentError::Faulted(f.clone()));
        }
        let job = Arc::new(ActiveJob {
            id: job_id.to_string(),
            stop: StopSignal::default(),
            pause: PauseControl::default(),
            done: watch::channel(false).0,
        });
        inner.job = Some(job.clone());
        drop(inner);
        Ok(Claim { arm, ticket: JobTicket { agent: self.clone(), job } })
    }

    pub fn set_fault(&self, fault: Option<String>) {
        let healthy = fault.is_none();
        self.lock().fault = fault;
        self.health.send_replace(healthy);
    }

    pub fn state(&self) -> (pb::AgentState, String, String) {
        let inner = self.lock();
        let job = inner.job.as_ref().map(|j| j.id.clone()).unwrap_or_default();
        let state = if inner.fault.is_some() {
            pb::AgentState::Fault
        } else if inner.job.is_some() {
            pb::AgentState::Busy
        } else {
            pb::AgentState::Idle
        };
        (state, job, inner.fault.clone().unwrap_or_default())
    }

    /// Stops whatever is drawing and waits (bounded) for the arm to be at rest.
    pub async fn shutdown(&self) {
        let job = {
            let mut inner = self.lock();
            inner.shutting_down = true;
            inner.job.clone()
        };
        if let Some(job) = job {
            info!(job_id = %job.id, "shutting down: stopping the current drawing");
            job.stop.request("agent shutting down");
            let mut done = job.done.subscribe();
            if tokio::time::timeout(Duration::from_secs(30), done.wait_for(|d| *d)).await.is_err() {
                warn!(job_id = %job.id, "the drawing did not stop within 30 s");
            }
        }
    }
}

/// Progress of one trajectory in the plan's stroke numbering: the trajectory starts with
/// stroke `offset` of `total`. `detached` (a fenced Draw, from a shared fleet): a caller that
/// goes away does not stop the arm, as the instance taking the robot over adopts the drawing;
/// the operator's Abort and the planner's duration bound still end it.
struct ChannelSink<'a> {
    tx: &'a Events,
    offset: u32,
    total: u32,
    detached: bool,
}

impl ProgressSink for ChannelSink<'_> {
    fn send(&self, p: Progress) {
        let p = match p {
            Progress::StrokeStarted { index, elapsed_s, .. } => {
                Progress::StrokeStarted { index: index + self.offset, total: self.total, elapsed_s }
            }
            Progress::StrokeFinished { index, elapsed_s, .. } => Progress::StrokeFinished {
                index: index + self.offset,
                total: self.total,
                elapsed_s,
            },
            other @ Progress::Approaching { .. } => other,
        };
        let event = match p {
            Progress::StrokeStarted { index, total, elapsed_s } => {
                pb::draw_event::Event::StrokeStarted(pb::StrokeStarted { index, total, elapsed_s })
            }
            Progress::StrokeFinished { index, total, elapsed_s } => {
                pb::draw_event::Event::StrokeFinished(pb::StrokeFinished {
                    index,
                    total,
                    elapsed_s,
                })
            }
            Progress::Approaching { duration_s, gap_rad } => {
                pb::draw_event::Event::Approaching(pb::Approaching { duration_s, gap_rad })
            }
        };
        self.tx.send(event);
    }
    fn closed(&self) -> bool {
        !self.detached && self.tx.is_closed()
    }
}

/// The Draw stream's sender. While the rest of a drawing planned ahead of the arm is still
/// being planned, the executor's events are held back, so that the Planned event of the whole
/// drawing still comes first.
#[derive(Debug, Clone)]
pub(super) struct Events {
    tx: EventTx,
    held: Arc<Mutex<Option<Vec<pb::draw_event::Event>>>>,
}

impl Events {
    pub fn new(tx: EventTx) -> Self {
        Events { tx, held: Arc::new(Mutex::new(None)) }
    }

    /// Holds events back until [`Self::release`].
    pub fn held(tx: EventTx) -> Self {
        Events { tx, held: Arc::new(Mutex::new(Some(Vec::new()))) }
    }

    pub fn send(&self, event: pb::draw_event::Event) {
        let mut held = self.held.lock().unwrap_or_else(|e| e.into_inner());
        match held.as_mut() {
            Some(queue) => queue.push(event),
            None => {
                let _ = self.tx.send(Ok(pb::DrawEvent { event: Some(event) }));
            }
        }
    }

    /// Sends `first`, then what was held back, and stops holding. Once released (the drawing
    /// may have ended first), `first` comes too late to be first and is dropped.
    pub fn release(&self, first: Option<pb::draw_event::Event>) {
        let mut held = self.held.lock().unwrap_or_else(|e| e.into_inner());
        let Some(queue) = held.take() else { return };
        for event in first.into_iter().chain(queue) {
            let _ = self.tx.send(Ok(pb::DrawEvent { event: Some(event) }));
        }
    }

    pub fn is_closed(&self) -> bool {
        self.tx.is_closed()
    }
}

/// The rest of a drawing, planned on its own thread while the arm draws the first strokes.
pub(super) struct Ahead {
    /// The plan's stroke the rest starts with.
    pub first: u32,
    pub rx: std::sync::mpsc::Receiver<Result<Trajectory, MotionError>>,
}

/// How often the executor thread looks at the stop signal and the controller while it waits
/// for the rest of a drawing.
const AHEAD_POLL: Duration = Duration::from_millis(5);

impl Claim {
    pub fn agent(&self) -> &Arc<Agent> {
        &self.ticket.agent
    }

    pub fn job(&self) -> &Arc<ActiveJob> {
        &self.ticket.job
    }

    /// Re-engages the arm (Reset): connects if needed and acknowledges a pending fault.
    pub fn engage(&mut self, cycle_s: f64, deadline: Instant) -> Result<Joints, DriverError> {
        self.arm.driver().engage(cycle_s, deadline)
    }

    /// Hands the arm to an executor thread that draws `traj` (then `ahead`'s trajectory when
    /// it was planned ahead of the arm, and after pauses the rest of `job`) and ends the
    /// stream. If the thread cannot start, the claim is dropped with it and
    /// the arm is free again. `detached`: the drawing goes on if the caller goes away (see
    /// [`ChannelSink`]).
    pub fn start(
        self,
        traj: Trajectory,
        ahead: Option<Ahead>,
        job: DrawJob,
        settings: ExecSettings,
        tx: Events,
        span: Span,
        detached: bool,
    ) {
        self.agent().lock().cycle_s = Some(traj.dt_s);
        let name = format!("draw-{}", self.ticket.job.id);
        let spawned = std::thread::Builder::new()
            .name(name)
            .spawn(move || span.in_scope(|| self.run(traj, ahead, &job, settings, &tx, detached)));
        if let Err(e) = spawned {
            warn!(error = %e, "could not start the executor thread");
        }
    }

    fn run(
        mut self,
        traj: Trajectory,
        mut ahead: Option<Ahead>,
        plan: &DrawJob,
        settings: ExecSettings,
        tx: &Events,
        detached: bool,
    ) {
        let t0 = Instant::now();
        let agent = self.ticket.agent.clone();
        let job = self.ticket.job.clone();
        let [w, h] = agent.planner.canvas_mm();
        let mut canvas = InkCanvas::new(w, h, agent.px_per_mm);
        let total = plan.strokes.len() as u32;
        let mut traj = traj;
        let mut offset = plan.first_stroke;
        let mut motion_s = 0.0;
        let mut setpoints = 0;
        let mut inked = false;
        // With "drawing done/aborted/failed" below, one line per drawing begun and ended: the
        // record that no plan was drawn twice.
        info!(strokes = total - plan.first_stroke, detached, "drawing started");
        // One trajectory per stretch between pauses; the ink canvas spans them all.
        let (outcome, strokes_done) = loop {
            let sink = ChannelSink { tx, offset, total, detached };
            let run = std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| {
                executor::execute(
                    self.arm.driver(),
                    &*agent.planner,
                    &traj,
                    &job.stop,
                    &sink,
                    &mut |a, b| {
                        inked = true;
                        canvas.ink_segment(a, b)
                    },
                    settings,
                )
            }));
            let exec = run.unwrap_or_else(|_| Execution {
                outcome: Outcome::Failed {
                    code: "internal".into(),
                    message: "the executor panicked; the arm state is unknown".into(),
                    fault: true,
                },
                strokes_done: 0,
                motion_s: 0.0,
                wall_s: t0.elapsed().as_secs_f64(),
                setpoints: 0,
            });
            motion_s += exec.motion_s;
            setpoints += exec.setpoints;
            let done = offset + exec.strokes_done;
            if exec.outcome == Outcome::Done
                && let Some(next) = ahead.take()
            {
                // The arm is at rest at the top of the hop where the rest begins.
                match self.wait_ahead(next.rx, detached, tx) {
                    Ok(t) => {
                        traj = t;
                        offset = next.first;
                        continue;
                    }
                    Err(outcome) => break (outcome, done),
                }
            }
            if exec.outcome != Outcome::Paused {
                break (exec.outcome, done);
            }
            // A resume plans the rest from where the arm holds, whatever was planned ahead.
            ahead = None;
            job.stop.clear_pause();
            match self.hold(plan, done, motion_s, tx) {
                Ok((next, ack)) => {
                    info!(stroke = ack.stroke, paused_s = ack.paused_s, "drawing resumed");
                    tx.send(pb::draw_event::Event::Resumed(pb::Resumed {
                        stroke_index: ack.stroke,
                        paused_s: ack.paused_s,
                    }));
                    traj = next;
                    offset = done;
                }
                Err(outcome) => break (outcome, done),
            }
        };
        job.pause.hold.send_replace(pause::Hold::Running);
        job.pause.refuse_pending("the drawing has ended");
        let exec = Execution {
            outcome,
            strokes_done,
            motion_s,
            wall_s: t0.elapsed().as_secs_f64(),
            setpoints,
        };
        let png = canvas.to_png();
        let complete = exec.outcome == Outcome::Done;
        {
            let mut inner = agent.lock();
            // Still holding the arm: the next Draw sees the sheet used.
            if agent.sheet_change == SheetChange::Operator && inked {
                inner.sheet_used_by = Some(job.id.clone());
            }
            inner.drawings.retain(|d| d.job_id != job.id);
            inner.drawings.push_back(StoredDrawing {
                job_id: job.id.clone(),
                png: Arc::new(png),
                complete,
            });
            while inner.drawings.len() > agent.keep_drawings {
                inner.drawings.pop_front();
            }
        }
        let strokes_done = exec.strokes_done;
        let event = match &exec.outcome {
            Outcome::Done => {
                info!(strokes_done, motion_s = exec.motion_s, wall_s = exec.wall_s, "drawing done");
                pb::draw_event::Event::Done(pb::Done { duration_s: exec.motion_s, strokes_done })
            }
            Outcome::Aborted { reason } => {
                info!(strokes_done, %reason, "drawing aborted");
                pb::draw_event::Event::Aborted(pb::Aborted { reason: reason.clone(), strokes_done })
            }
            Outcome::Paused => {
                // Not reached: a pause either resumes or ends as one of the others.
                pb::draw_event::Event::Aborted(pb::Aborted {
                    reason: "paused".into(),
                    strokes_done,
                })
            }
            Outcome::Failed { code, message, fault } => {
                warn!(strokes_done, %code, %message, "drawing failed");
                if *fault {
                    agent.set_fault(Some(format!("{code}: {message}")));
                }
                pb::draw_event::Event::Failed(pb::Failed {
                    code: code.clone(),
                    message: message.clone(),
                    strokes_done,
                })
            }
        };
        // The arm is free before the client hears the end, so a follow-up call sees IDLE.
        drop(self);
        tx.release(None);
        tx.send(event);
    }

    /// Waits at rest for the rest of the drawing planned ahead of the arm, watching the stop
    /// signal, the caller and the controller meanwhile.
    fn wait_ahead(
        &mut self,
        rx: std::sync::mpsc::Receiver<Result<Trajectory, MotionError>>,
        detached: bool,
        tx: &Events,
    ) -> Result<Trajectory, Outcome> {
        use std::sync::mpsc::RecvTimeoutError;
        let job = self.ticket.job.clone();
        let waited = Instant::now();
        let mut fb = Vec::new();
        loop {
            match rx.recv_timeout(AHEAD_POLL) {
                Ok(Ok(t)) => {
                    let waited_ms = waited.elapsed().as_secs_f64() * 1e3;
                    tracing::debug!(waited_ms, samples = t.joints.len(), "going on with the rest");
                    return Ok(t);
                }
                Ok(Err(MotionError::Cancelled)) if job.stop.is_requested() => {
                    let reason = job.stop.reason().unwrap_or_default();
                    return Err(Outcome::Aborted { reason });
                }
                Ok(Err(e)) => {
                    return Err(Outcome::Failed {
                        code: "plan_refused".into(),
                        message: format!(
                            "the rest of the drawing cannot be drawn ({e}); the arm stopped \
                             with the pen up after the strokes before it"
                        ),
                        fault: false,
                    });
                }
                Err(RecvTimeoutError::Disconnected) => {
                    return Err(Outcome::Failed {
                        code: "internal".into(),
                        message: "planning the rest of the drawing stopped without an answer"
                            .into(),
                        fault: false,
                    });
                }
                Err(RecvTimeoutError::Timeout) => {}
            }
            if let Some(reason) = job.stop.reason() {
                return Err(Outcome::Aborted { reason });
            }
            if !detached && tx.is_closed() {
                return Err(Outcome::Aborted { reason: "the client went away".into() });
            }
            fb.clear();
            if let Err(e) = self.arm.driver().feedback(&mut fb, Some(Instant::now() + AHEAD_POLL)) {
                self.arm.driver().stop();
                return Err(executor::driver_failure(e));
            }
        }
    }

    /// The arm holds after a pause with `done` strokes finished: reports Paused, then waits
    /// for a Resume (answered with the trajectory of the rest, planned from where the arm
    /// holds) or for the end of the drawing.
    fn hold(
        &mut self,
        plan: &DrawJob,
        done: u32,
        motion_s: f64,
        tx: &Events,
    ) -> Result<(Trajectory, pause::ResumeAck), Outcome> {
        let agent = self.ticket.agent.clone();
        let job = self.ticket.job.clone();
        let driver = self.arm.driver();
        let Some(pose) = driver.last_actual() else {
            return Err(Outcome::Failed {
                code: "driver_no_pose".into(),
                message: "the controller reports no joint positions after the pause".into(),
                fault: true,
            });
        };
        let settings = agent.pause;
        info!(stroke = done, "paused: the pen is up and the arm holds");
        tx.send(pb::draw_event::Event::Paused(pb::Paused {
            stroke_index: done,
            strokes_done: done,
            reason: "paused by the client".into(),
            max_pause_s: settings.max_pause.as_secs_f64(),
            elapsed_s: motion_s,
        }));
        let planner = &agent.planner;
        let mut prepare = || -> Result<Trajectory, AgentError> {
            let rest = &plan.strokes[done as usize..];
            let here = planner.contact(&pose);
            if rest.is_empty() {
                // Every stroke is on the sheet: only the way home is left.
                let home = planner.home_joints_at(plan.home_mm)?;
                return Ok(rest_at(home, planner));
            }
            let cancelled = || job.stop.is_requested();
            let budget = PlanBudget {
                max_duration_s: agent.limits.max_duration_s,
                max_samples: agent.limits.max_samples,
                cancelled: &cancelled,
                one_thread: false,
            };
            let run = agent.planning.start();
            let t = planner.plan_from(
                rest,
                here.canvas_mm,
                here.depth_mm,
                plan.home_mm,
                &plan.pen,
                &budget,
            );
            run.finish(PlanEnd::of(&t));
            t.map_err(AgentError::from)
        };
        let end = pause::hold(
            driver,
            &job.pause,
            done,
            pose,
            settings,
            &|| job.stop.reason(),
            &|| tx.is_closed(),
            &mut prepare,
        );
        match end {
            HoldEnd::Resume(t, ack) => Ok((t, ack)),
            HoldEnd::Aborted(reason) => {
                info!(%reason, "paused drawing ends");
                Err(Outcome::Aborted { reason })
            }
            HoldEnd::Failed(e) => {
                self.arm.driver().stop();
                warn!(error = %e, "the controller failed while the drawing was paused");
                Err(Outcome::Failed {
                    code: e.code().to_string(),
                    message: e.to_string(),
                    fault: true,
                })
            }
        }
    }
}

/// A trajectory that only brings the arm to rest at `q` (the executor's approach does the
/// move): what a resume draws when no stroke is left.
fn rest_at(q: Joints, planner: &MotionPlanner) -> Trajectory {
    Trajectory {
        model: planner.model_name().to_string(),
        dt_s: planner.dt_s(),
        joints: vec![q],
        tcp: vec![planner.fk_tip(&q)],
        pen_down: vec![false],
        stroke_spans: Vec::new(),
        duration_s: 0.0,
        lower_bound_s: 0.0,
        lower_bound_full_lift_s: 0.0,
        accel_bound_s: 0.0,
        stop_and_go_s: 0.0,
        board: planner.board_frame(),
        planning_ms: 0.0,
        ik_ms: 0.0,
        pen_down_s: 0.0,
        pen_down_mm: 0.0,
        pen_up_mm: 0.0,
        branch: planner.branch(),
        deviation_max_mm: 0.0,
        deviation_rms_mm: 0.0,
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::drivers::sim::{SimConfig, SimDriver};
    use crate::motion::MotionConfig;

    fn agent() -> Arc<Agent> {
        let planner = Arc::new(MotionPlanner::new(&MotionConfig::default()).unwrap());
        let driver = Box::new(SimDriver::new(SimConfig::default(), planner.home_joints()));
        Arc::new(Agent::new(
            "r1".into(),
            DriverKind::Sim,
            planner,
            driver,
            4,
            ExecSettings::default(),
            1.0,
        ))
    }

    #[test]
    fn a_claim_makes_the_agent_busy_and_dropping_it_frees_the_arm_before_the_job_ends() {
        let a = agent();
        let claim = a.claim("j1", false).unwrap();
        assert_eq!(a.state().0, pb::AgentState::Busy);
        assert_eq!(a.state().1, "j1");
        match a.claim("j2", false) {
            Err(AgentError::Busy { job }) => assert_eq!(job.as_deref(), Some("j1")),
            other => panic!("expected busy, got {:?}", other.err()),
        }
        let mut done = claim.ticket.job.done.subscribe();
        drop(claim);
        assert!(*done.borrow_and_update(), "the job is marked done");
        assert_eq!(a.state().0, pb::AgentState::Idle);
        assert!(a.claim("j2", false).is_ok(), "the arm is free again");
    }

    #[test]
    fn fault_refuses_drawing_but_not_reset_and_shutdown_refuses_both() {
        let a = agent();
        a.set_fault(Some("driver_timeout: silent".into()));
        assert!(matches!(a.claim("j1", false), Err(AgentError::Faulted(_))));
        assert!(a.arm.try_claim().is_some(), "a refused claim gives the arm back");
        let reset = a.claim("", true).unwrap();
        drop(reset);
        a.lock().shutting_down = true;
        assert!(matches!(a.claim("", true), Err(AgentError::ShuttingDown)));
    }
}
