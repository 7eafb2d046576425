//! The `painter.v1.RobotAgent` gRPC service, with health, reflection and bearer auth.
//!
//! One agent drives one arm, so at most one drawing exists at a time. A job owns the arm from
//! the moment its Draw is accepted (before planning) until its final event: the claim is one
//! atomic compare-and-swap, so two racing Draws can never both plan or interleave motion.
//! The drawing itself runs on a dedicated executor thread (see [`crate::executor`]); the
//! response stream is fed from there and its disappearance is the client watchdog.

use std::collections::VecDeque;
use std::future::Future;
use std::net::SocketAddr;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex, MutexGuard};
use std::time::{Duration, Instant};

use anyhow::Context as _;
use painter_proto::v1 as pb;
use painter_proto::v1::robot_agent_server::{RobotAgent, RobotAgentServer};
use tokio::net::TcpListener;
use tokio::sync::{mpsc, oneshot, watch};
use tokio_stream::wrappers::UnboundedReceiverStream;
use tonic::server::NamedService;
use tonic::service::InterceptorLayer;
use tonic::transport::server::TcpIncoming;
use tonic::{Request, Response, Status};
use tonic_health::ServingStatus;
use tracing::{Instrument as _, Span, info, info_span, warn};

use crate::auth::BearerAuth;
use crate::config::MotionArgs;
use crate::drivers::{self, ArmLimits, Driver, DriverKind, sim::SimConfig};
use crate::executor::{
    self, ArmModel, ExecSettings, Execution, Outcome, Progress, ProgressSink, StopSignal,
};
use crate::motion::{Contact, Joints, MotionError, MotionPlanner, PenOverrides, Trajectory};
use crate::render::InkCanvas;

/// Everything `robot-agent serve` is configured with.
#[derive(Debug, Clone)]
pub struct ServeConfig {
    /// Defaults to `<hostname>-<port>`.
    pub robot_id: Option<String>,
    pub driver: DriverKind,
    pub motion: MotionArgs,
    pub sim: SimOptions,
    /// Bearer token required on every call; `None` disables auth.
    pub token: Option<String>,
    /// How many finished drawings GetDrawing can return (oldest dropped first).
    pub keep_drawings: usize,
    /// No feedback from the arm for this long while moving: stop and FAULT.
    pub watchdog: Duration,
    /// Resolution of the rendered drawing.
    pub px_per_mm: f64,
}

/// The simulated arm's knobs (tests and demos).
#[derive(Debug, Clone, PartialEq)]
pub struct SimOptions {
    pub speed: f64,
    pub fail_after_s: Option<f64>,
    pub fail_after_cycles: Option<u64>,
    pub joint_fault_after_s: Option<f64>,
}

impl Default for SimOptions {
    fn default() -> Self {
        SimOptions {
            speed: 1.0,
            fail_after_s: None,
            fail_after_cycles: None,
            joint_fault_after_s: None,
        }
    }
}

impl ServeConfig {
    pub fn new(motion: MotionArgs) -> Self {
        ServeConfig {
            robot_id: None,
            driver: DriverKind::Sim,
            motion,
            sim: SimOptions::default(),
            token: None,
            keep_drawings: 16,
            watchdog: Duration::from_millis(150),
            px_per_mm: 4.0,
        }
    }
}

const VERSION: &str = env!("CARGO_PKG_VERSION");

/// The motion planner as the executor sees it (exact IK for pen lifts).
pub struct PlannerArm(pub Arc<MotionPlanner>);

impl ArmModel for PlannerArm {
    fn contact(&self, q: &Joints) -> Contact {
        self.0.contact(q)
    }
    fn limits(&self) -> ArmLimits {
        arm_limits(&self.0)
    }

    /// Exact lift: the planner's IK branch and fixed tool orientation, 1 mm steps along the
    /// board normal.
    fn lift_path(&self, q: &Joints, clearance_mm: f64) -> Result<Vec<Joints>, String> {
        let p = &self.0;
        let c = p.contact(q);
        let target = -clearance_mm.abs();
        if c.depth_mm <= target {
            return Ok(Vec::new());
        }
        let steps = (c.depth_mm - target).ceil().max(1.0) as usize;
        let rot = p.flange_rotation();
        let solve = |depth: f64, q_ref: &Joints| {
            let tip = p.board().point(c.canvas_mm, depth);
            p.arm()
                .ik_branch(&p.arm().dh_target(&tip, &rot), p.branch(), q_ref)
                .map(|s| s.q)
                .map_err(|e| format!("no IK solution lifting the pen to {depth:.1} mm: {e:?}"))
        };
        // Offsets from the IK pose of where the tip is now, applied to the commanded pose:
        // the lift starts exactly where the arm is even if that differs from the planner's
        // exact solution by interpolation.
        let base = solve(c.depth_mm, q)?;
        let mut prev = base;
        let mut out = Vec::with_capacity(steps);
        for s in 1..=steps {
            let depth = c.depth_mm + (target - c.depth_mm) * s as f64 / steps as f64;
            let sol = solve(depth, &prev)?;
            let jump = (0..prev.len()).map(|j| (sol[j] - prev[j]).abs()).fold(0.0, f64::max);
            if jump > 0.2 {
                return Err(format!("lifting the pen would swing a joint by {jump:.2} rad"));
            }
            prev = sol;
            out.push(std::array::from_fn(|j| q[j] + sol[j] - base[j]));
        }
        Ok(out)
    }
}

fn arm_limits(p: &MotionPlanner) -> ArmLimits {
    let l = p.limits();
    ArmLimits {
        position_min: l.position_min,
        position_max: l.position_max,
        velocity: l.velocity,
        acceleration: l.acceleration,
    }
}

#[derive(Debug)]
struct ActiveJob {
    id: String,
    stop: StopSignal,
    done: watch::Sender<bool>,
}

#[derive(Debug, Clone)]
struct StoredDrawing {
    job_id: String,
    png: Arc<Vec<u8>>,
    complete: bool,
}

#[derive(Debug, Default)]
struct Inner {
    job: Option<Arc<ActiveJob>>,
    fault: Option<String>,
    drawings: VecDeque<StoredDrawing>,
    shutting_down: bool,
    /// Controller period of the last trajectory, for re-engaging on Reset.
    cycle_s: Option<f64>,
}

struct Agent {
    robot_id: String,
    driver_kind: DriverKind,
    planner: Arc<MotionPlanner>,
    arm: PlannerArm,
    /// The arm is claimed (a job is planning or drawing, or a reset runs).
    busy: AtomicBool,
    inner: Mutex<Inner>,
    /// Taken by the executor thread for the duration of a job.
    driver: Mutex<Option<Box<dyn Driver>>>,
    health: watch::Sender<bool>,
    keep_drawings: usize,
    settings: ExecSettings,
    px_per_mm: f64,
}

impl Agent {
    fn lock(&self) -> MutexGuard<'_, Inner> {
        self.inner.lock().unwrap_or_else(|e| e.into_inner())
    }

    /// Atomically takes the arm for `job_id`; refused while busy, in FAULT (unless `reset`) or
    /// shutting down.
    fn claim(self: &Arc<Self>, job_id: &str, reset: bool) -> Result<Claim, Status> {
        if self.busy.compare_exchange(false, true, Ordering::AcqRel, Ordering::Acquire).is_err() {
            let current = self.lock().job.as_ref().map(|j| j.id.clone());
            return Err(Status::failed_precondition(match current {
                Some(id) => format!("agent is busy drawing job {id}; one drawing at a time"),
                None => "agent is busy; one drawing at a time".to_string(),
            }));
        }
        let mut inner = self.lock();
        let refusal = if inner.shutting_down {
            Some(Status::unavailable("agent is shutting down"))
        } else if let (false, Some(f)) = (reset, &inner.fault) {
            Some(Status::failed_precondition(format!(
                "agent is in FAULT ({f}); call Reset once the arm is safe"
            )))
        } else {
            None
        };
        if let Some(s) = refusal {
            drop(inner);
            self.busy.store(false, Ordering::Release);
            return Err(s);
        }
        let job = Arc::new(ActiveJob {
            id: job_id.to_string(),
            stop: StopSignal::default(),
            done: watch::channel(false).0,
        });
        inner.job = Some(job.clone());
        drop(inner);
        Ok(Claim { agent: self.clone(), job, armed: true })
    }

    fn release(&self, job: &ActiveJob) {
        let mut inner = self.lock();
        if inner.job.as_ref().is_some_and(|j| std::ptr::eq(&**j, job)) {
            inner.job = None;
        }
        drop(inner);
        self.busy.store(false, Ordering::Release);
        job.done.send_replace(true);
    }

    fn set_fault(&self, fault: Option<String>) {
        let healthy = fault.is_none();
        self.lock().fault = fault;
        self.health.send_replace(healthy);
    }

    fn state(&self) -> (pb::AgentState, String, String) {
        let inner = self.lock();
        let job = inner.job.as_ref().map(|j| j.id.clone()).unwrap_or_default();
        let state = if inner.fault.is_some() {
            pb::AgentState::Fault
        } else if inner.job.is_some() || self.busy.load(Ordering::Acquire) {
            pb::AgentState::Busy
        } else {
            pb::AgentState::Idle
        };
        (state, job, inner.fault.clone().unwrap_or_default())
    }

    /// Stops whatever is drawing and waits (bounded) for the arm to be at rest.
    async fn shutdown(&self) {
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

/// The arm, held by one job. Dropping an unstarted claim (planning failed, or the client went
/// away while planning) gives the arm back.
struct Claim {
    agent: Arc<Agent>,
    job: Arc<ActiveJob>,
    armed: bool,
}

impl Drop for Claim {
    fn drop(&mut self) {
        if self.armed {
            self.agent.release(&self.job);
        }
    }
}

type EventTx = mpsc::UnboundedSender<Result<pb::DrawEvent, Status>>;

struct ChannelSink<'a>(&'a EventTx);

impl ProgressSink for ChannelSink<'_> {
    fn send(&self, p: Progress) {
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
        };
        let _ = self.0.send(Ok(pb::DrawEvent { event: Some(event) }));
    }
    fn closed(&self) -> bool {
        self.0.is_closed()
    }
}

impl Claim {
    /// Hands the arm to an executor thread that draws `traj` and ends the stream.
    fn start(mut self, traj: Trajectory, settings: ExecSettings, tx: EventTx, span: Span) {
        self.armed = false;
        let agent = self.agent.clone();
        let job = self.job.clone();
        agent.lock().cycle_s = Some(traj.dt_s);
        let spawned = std::thread::Builder::new().name(format!("draw-{}", job.id)).spawn({
            let (agent, job) = (agent.clone(), job.clone());
            move || span.in_scope(|| run_job(&agent, &job, &traj, settings, &tx))
        });
        if let Err(e) = spawned {
            warn!(error = %e, "could not start the executor thread");
            agent.release(&job);
        }
    }
}

fn run_job(
    agent: &Agent,
    job: &ActiveJob,
    traj: &Trajectory,
    settings: ExecSettings,
    tx: &EventTx,
) {
    let t0 = Instant::now();
    let mut driver = agent
        .driver
        .lock()
        .unwrap_or_else(|e| e.into_inner())
        .take()
        .expect("the driver is in its slot whenever the arm is not claimed");
    let [w, h] = agent.planner.canvas_mm();
    let mut canvas = InkCanvas::new(w, h, agent.px_per_mm);
    let sink = ChannelSink(tx);
    let run = std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| {
        executor::execute(
            driver.as_mut(),
            &agent.arm,
            traj,
            &job.stop,
            &sink,
            &mut |a, b| canvas.ink_segment(a, b),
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
    let png = canvas.to_png();
    let complete = exec.outcome == Outcome::Done;
    {
        let mut inner = agent.lock();
        inner.drawings.retain(|d| d.job_id != job.id);
        inner.drawings.push_back(StoredDrawing {
            job_id: job.id.clone(),
            png: Arc::new(png),
            complete,
        });
        while inner.drawings.len() > agent.keep_drawings.max(1) {
            inner.drawings.pop_front();
        }
    }
    *agent.driver.lock().unwrap_or_else(|e| e.into_inner()) = Some(driver);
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
    agent.release(job);
    let _ = tx.send(Ok(pb::DrawEvent { event: Some(event) }));
}

/// Maps a planner refusal to the status the contract promises.
fn motion_status(e: &MotionError) -> Status {
    let msg = e.to_string();
    if matches!(e, MotionError::Calibration(_) | MotionError::Config(_)) {
        Status::failed_precondition(msg)
    } else if e.is_invalid_input() {
        Status::invalid_argument(msg)
    } else {
        Status::out_of_range(msg)
    }
}

fn planned_event(t: &Trajectory) -> pb::DrawEvent {
    pb::DrawEvent {
        event: Some(pb::draw_event::Event::Planned(pb::Planned {
            strokes_total: t.stroke_spans.len() as u32,
            estimated_duration_s: t.duration_s,
            lower_bound_s: t.lower_bound_s,
            stop_and_go_s: t.stop_and_go_s,
            samples: t.joints.len() as u32,
            planning_ms: t.planning_ms,
            ik_ms: t.ik_ms,
        })),
    }
}

/// Structural checks the planner would otherwise see as garbage; the planner does the rest.
fn validate_request(
    req: &pb::DrawRequest,
    canvas: [f64; 2],
) -> Result<(Vec<Vec<[f64; 2]>>, [f64; 2], PenOverrides), Status> {
    let id = &req.job_id;
    if id.trim().is_empty() {
        return Err(Status::invalid_argument("job_id is empty"));
    }
    if id.len() > 200 || id.chars().any(|c| c.is_control()) {
        return Err(Status::invalid_argument("job_id must be at most 200 printable characters"));
    }
    let plan = req.plan.as_ref().ok_or_else(|| Status::invalid_argument("plan is missing"))?;
    for (name, v) in [("width_mm", plan.width_mm), ("height_mm", plan.height_mm)] {
        if !v.is_finite() || v < 0.0 {
            return Err(Status::invalid_argument(format!(
                "plan {name} is {v}; expected a size in mm"
            )));
        }
    }
    // A plan made for a bigger sheet than this robot's would be drawn cropped or scaled:
    // neither is what the sender asked for.
    if plan.width_mm > canvas[0] + 1e-6 || plan.height_mm > canvas[1] + 1e-6 {
        return Err(Status::out_of_range(format!(
            "plan canvas {:.1}×{:.1} mm does not fit this robot's canvas {:.1}×{:.1} mm",
            plan.width_mm, plan.height_mm, canvas[0], canvas[1]
        )));
    }
    for (i, s) in plan.strokes.iter().enumerate() {
        if s.xy_mm.len() % 2 != 0 {
            return Err(Status::invalid_argument(format!(
                "stroke {i} has an odd number of coordinates ({}); expected x,y pairs",
                s.xy_mm.len()
            )));
        }
        if let Some(k) = s.xy_mm.iter().position(|v| !v.is_finite()) {
            return Err(Status::invalid_argument(format!(
                "stroke {i} point {} has a non-finite coordinate",
                k / 2
            )));
        }
    }
    let home = [plan.home_x_mm, plan.home_y_mm];
    if home.iter().any(|v| !v.is_finite()) {
        return Err(Status::invalid_argument("home position is not finite"));
    }
    let pen = req.pen.unwrap_or_default();
    let field = |name: &str, v: f64| -> Result<Option<f64>, Status> {
        if !v.is_finite() || v < 0.0 {
            return Err(Status::invalid_argument(format!(
                "pen {name} is {v}; expected a positive value or 0 for the default"
            )));
        }
        Ok((v > 0.0).then_some(v))
    };
    let pen = PenOverrides {
        draw_speed_mm_s: field("draw_speed_mm_s", pen.draw_speed_mm_s)?,
        travel_speed_mm_s: field("travel_speed_mm_s", pen.travel_speed_mm_s)?,
        lift_mm: field("lift_mm", pen.lift_mm)?,
        press_mm: field("press_mm", pen.press_mm)?,
    };
    Ok((plan.stroke_points(), home, pen))
}

/// The gRPC face of the agent.
#[derive(Clone)]
pub struct AgentService {
    agent: Arc<Agent>,
}

#[tonic::async_trait]
impl RobotAgent for AgentService {
    async fn info(
        &self,
        _req: Request<pb::InfoRequest>,
    ) -> Result<Response<pb::InfoResponse>, Status> {
        let a = &self.agent;
        let p = &a.planner;
        let l = p.limits();
        let [w, h] = p.canvas_mm();
        let (state, current_job_id, fault) = a.state();
        Ok(Response::new(pb::InfoResponse {
            robot_id: a.robot_id.clone(),
            model: p.model_name().to_string(),
            canvas_width_mm: w,
            canvas_height_mm: h,
            calibrated: p.calibrated(),
            calibration_source: p.calibration_source(),
            limits: Some(pb::JointLimits {
                position_min_rad: l.position_min.to_vec(),
                position_max_rad: l.position_max.to_vec(),
                velocity_rad_s: l.velocity.to_vec(),
                acceleration_rad_s2: l.acceleration.to_vec(),
                tool_speed_mm_s: l.tool_speed_mm_s,
            }),
            driver: a.driver_kind.as_str().to_string(),
            state: state as i32,
            current_job_id,
            version: VERSION.to_string(),
            fault,
        }))
    }

    type DrawStream = UnboundedReceiverStream<Result<pb::DrawEvent, Status>>;

    async fn draw(
        &self,
        req: Request<pb::DrawRequest>,
    ) -> Result<Response<Self::DrawStream>, Status> {
        let req = req.into_inner();
        let agent = &self.agent;
        let (strokes, home, pen) = validate_request(&req, agent.planner.canvas_mm())?;
        let job_id = req.job_id.trim().to_string();
        let span = info_span!("draw", job_id = %job_id);
        let claim = agent.claim(&job_id, false).inspect_err(|s| {
            span.in_scope(|| info!(code = ?s.code(), message = s.message(), "draw refused"))
        })?;
        let planner = agent.planner.clone();
        let n_strokes = strokes.len();
        let planned = tokio::task::spawn_blocking({
            let span = span.clone();
            move || span.in_scope(|| planner.plan(&strokes, home, &pen))
        })
        .instrument(span.clone())
        .await
        .map_err(|e| Status::internal(format!("planning task failed: {e}")))?;
        let traj = match planned {
            Ok(t) => t,
            Err(e) => {
                let status = motion_status(&e);
                span.in_scope(|| info!(code = ?status.code(), error = %e, "plan refused"));
                return Err(status);
            }
        };
        span.in_scope(|| {
            info!(
                strokes = n_strokes,
                samples = traj.joints.len(),
                duration_s = traj.duration_s,
                lower_bound_s = traj.lower_bound_s,
                planning_ms = traj.planning_ms,
                ik_ms = traj.ik_ms,
                "planned"
            )
        });
        let (tx, rx) = mpsc::unbounded_channel();
        let _ = tx.send(Ok(planned_event(&traj)));
        let mut settings = agent.settings;
        if let Some(lift) = pen.lift_mm {
            settings.lift_clearance_mm = lift;
        }
        claim.start(traj, settings, tx, span);
        Ok(Response::new(UnboundedReceiverStream::new(rx)))
    }

    async fn abort(
        &self,
        req: Request<pb::AbortRequest>,
    ) -> Result<Response<pb::AbortResponse>, Status> {
        let req = req.into_inner();
        let job = self.agent.lock().job.clone();
        let Some(job) = job.filter(|j| req.job_id.is_empty() || req.job_id == j.id) else {
            return Ok(Response::new(pb::AbortResponse { aborted: false }));
        };
        let reason = if req.reason.trim().is_empty() {
            "aborted by the client".to_string()
        } else {
            req.reason
        };
        info!(job_id = %job.id, %reason, "abort requested");
        job.stop.request(reason);
        // Answer once the arm is at rest with the pen up, so the caller can rely on it.
        let mut done = job.done.subscribe();
        if tokio::time::timeout(Duration::from_secs(10), done.wait_for(|d| *d)).await.is_err() {
            warn!(job_id = %job.id, "abort: the arm did not come to rest within 10 s");
        }
        Ok(Response::new(pb::AbortResponse { aborted: true }))
    }

    async fn get_drawing(
        &self,
        req: Request<pb::GetDrawingRequest>,
    ) -> Result<Response<pb::GetDrawingResponse>, Status> {
        let id = req.into_inner().job_id;
        let inner = self.agent.lock();
        if let Some(d) = inner.drawings.iter().rev().find(|d| d.job_id == id) {
            return Ok(Response::new(pb::GetDrawingResponse {
                job_id: d.job_id.clone(),
                png: d.png.as_ref().clone(),
                complete: d.complete,
            }));
        }
        if inner.job.as_ref().is_some_and(|j| j.id == id) {
            return Err(Status::failed_precondition(format!("job {id} is still drawing")));
        }
        Err(Status::not_found(format!(
            "no drawing for job {id:?} on this agent (it keeps the last {})",
            self.agent.keep_drawings
        )))
    }

    async fn reset(
        &self,
        _req: Request<pb::ResetRequest>,
    ) -> Result<Response<pb::ResetResponse>, Status> {
        let agent = self.agent.clone();
        let claim = agent.claim("", true)?;
        let previous = agent.lock().fault.clone().unwrap_or_default();
        let cycle_s = agent.lock().cycle_s.unwrap_or(0.002);
        let engaged = tokio::task::spawn_blocking({
            let agent = agent.clone();
            move || {
                let mut slot = agent.driver.lock().unwrap_or_else(|e| e.into_inner());
                let driver = slot.as_mut().expect("driver present while claimed");
                driver.engage(cycle_s, Instant::now() + Duration::from_secs(2))
            }
        })
        .await
        .map_err(|e| Status::internal(format!("reset task failed: {e}")))?;
        let result = match engaged {
            Ok(_) => {
                if !previous.is_empty() {
                    info!(fault = %previous, "fault acknowledged, arm re-engaged");
                }
                agent.set_fault(None);
                Ok(Response::new(pb::ResetResponse {
                    state: pb::AgentState::Idle as i32,
                    previous_fault: previous,
                }))
            }
            Err(e) => {
                agent.set_fault(Some(format!("{}: {e}", e.code())));
                Err(Status::unavailable(format!("the arm could not be engaged: {e}")))
            }
        };
        drop(claim);
        result
    }
}

/// A configured agent, ready to serve on a listener.
pub struct App {
    agent: Arc<Agent>,
    auth: BearerAuth,
    addr: SocketAddr,
}

impl std::fmt::Debug for App {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("App")
            .field("robot_id", &self.agent.robot_id)
            .field("addr", &self.addr)
            .finish()
    }
}

fn default_robot_id(port: u16) -> String {
    let host = std::fs::read_to_string("/proc/sys/kernel/hostname")
        .or_else(|_| std::fs::read_to_string("/etc/hostname"))
        .ok()
        .map(|h| h.trim().to_string())
        .filter(|h| !h.is_empty())
        .or_else(|| std::env::var("HOSTNAME").ok().filter(|h| !h.is_empty()));
    match host {
        Some(h) => format!("{h}-{port}"),
        None => format!("robot-{}", &uuid::Uuid::new_v4().simple().to_string()[..8]),
    }
}

impl App {
    /// Loads the motion planner and connects the driver; fails with the reason when either
    /// cannot work (bad calibration, a driver this build lacks).
    pub fn build(cfg: &ServeConfig, addr: SocketAddr) -> anyhow::Result<App> {
        let planner =
            MotionPlanner::from_args(&cfg.motion).context("setting up the motion planner")?;
        let planner = Arc::new(planner);
        if !(cfg.sim.speed.is_finite() && cfg.sim.speed > 0.0) {
            anyhow::bail!("--sim-speed must be a positive number, got {}", cfg.sim.speed);
        }
        let sim = SimConfig {
            speed: cfg.sim.speed,
            limits: arm_limits(&planner),
            fail_after_s: cfg.sim.fail_after_s,
            fail_after_cycles: cfg.sim.fail_after_cycles,
            joint_fault_after_s: cfg.sim.joint_fault_after_s,
            ..SimConfig::default()
        };
        let driver = drivers::create(cfg.driver, sim, planner.home_joints())
            .with_context(|| format!("starting the {} driver", cfg.driver))?;
        let robot_id = cfg
            .robot_id
            .clone()
            .filter(|s| !s.trim().is_empty())
            .unwrap_or_else(|| default_robot_id(addr.port()));
        let lift_mm = planner.board().lift_mm;
        let agent = Arc::new(Agent {
            robot_id,
            driver_kind: cfg.driver,
            arm: PlannerArm(planner.clone()),
            planner,
            busy: AtomicBool::new(false),
            inner: Mutex::new(Inner::default()),
            driver: Mutex::new(Some(driver)),
            health: watch::channel(true).0,
            keep_drawings: cfg.keep_drawings.max(1),
            settings: ExecSettings {
                watchdog: cfg.watchdog,
                lift_clearance_mm: lift_mm,
                ..ExecSettings::default()
            },
            px_per_mm: cfg.px_per_mm,
        });
        Ok(App { agent, auth: BearerAuth::new(cfg.token.as_deref()), addr })
    }

    pub fn robot_id(&self) -> &str {
        &self.agent.robot_id
    }

    /// Serves until `shutdown` resolves; then stops any drawing (controlled) before draining.
    pub async fn run(
        self,
        listener: TcpListener,
        shutdown: impl Future<Output = ()> + Send + 'static,
    ) -> anyhow::Result<()> {
        let (reporter, health_service) = tonic_health::server::health_reporter();
        let agent_name = <RobotAgentServer<AgentService> as NamedService>::NAME;
        let mut healthy = self.agent.health.subscribe();
        tokio::spawn(async move {
            loop {
                let status = if *healthy.borrow_and_update() {
                    ServingStatus::Serving
                } else {
                    ServingStatus::NotServing
                };
                reporter.set_service_status("", status).await;
                reporter.set_service_status(agent_name, status).await;
                if healthy.changed().await.is_err() {
                    break;
                }
            }
        });
        let reflection = tonic_reflection::server::Builder::configure()
            .register_encoded_file_descriptor_set(pb::FILE_DESCRIPTOR_SET)
            .register_encoded_file_descriptor_set(tonic_health::pb::FILE_DESCRIPTOR_SET)
            .build_v1()
            .context("building the reflection service")?;
        // Older grpcurl and IDE plugins still ask the v1alpha service.
        let reflection_alpha = tonic_reflection::server::Builder::configure()
            .register_encoded_file_descriptor_set(pb::FILE_DESCRIPTOR_SET)
            .register_encoded_file_descriptor_set(tonic_health::pb::FILE_DESCRIPTOR_SET)
            .build_v1alpha()
            .context("building the v1alpha reflection service")?;
        let agent = self.agent.clone();
        info!(
            robot_id = %agent.robot_id,
            addr = %self.addr,
            driver = %agent.driver_kind,
            model = %agent.planner.model_name(),
            auth = self.auth.enabled(),
            "robot agent serving"
        );
        let incoming = TcpIncoming::from(listener).with_nodelay(Some(true));
        tonic::transport::Server::builder()
            // Detects a client whose host vanished without closing the connection.
            .http2_keepalive_interval(Some(Duration::from_secs(2)))
            .http2_keepalive_timeout(Some(Duration::from_secs(5)))
            .layer(InterceptorLayer::new(self.auth.clone()))
            .add_service(health_service)
            .add_service(reflection)
            .add_service(reflection_alpha)
            .add_service(RobotAgentServer::new(AgentService { agent: agent.clone() }))
            .serve_with_incoming_shutdown(incoming, async move {
                shutdown.await;
                agent.shutdown().await;
            })
            .await
            .context("gRPC server")?;
        info!("robot agent stopped");
        Ok(())
    }
}

/// Builds and serves the agent on `listener` until `shutdown` resolves.
pub async fn serve(
    cfg: ServeConfig,
    listener: TcpListener,
    shutdown: impl Future<Output = ()> + Send + 'static,
) -> anyhow::Result<()> {
    let addr = listener.local_addr().context("reading the listener's address")?;
    App::build(&cfg, addr)?.run(listener, shutdown).await
}

/// An agent running in this process (tests, tools).
#[derive(Debug)]
pub struct RunningAgent {
    pub addr: SocketAddr,
    pub robot_id: String,
    stop: Option<oneshot::Sender<()>>,
    task: tokio::task::JoinHandle<anyhow::Result<()>>,
}

impl RunningAgent {
    /// `http://127.0.0.1:PORT`, what a tonic client connects to.
    pub fn url(&self) -> String {
        format!("http://{}", self.addr)
    }

    /// Graceful shutdown (stops any drawing first) and waits for the server to end.
    pub async fn shutdown(mut self) -> anyhow::Result<()> {
        if let Some(s) = self.stop.take() {
            let _ = s.send(());
        }
        (&mut self.task).await.context("agent task panicked")?
    }
}

/// Starts an agent on 127.0.0.1 with an OS-chosen port.
pub async fn spawn(cfg: ServeConfig) -> anyhow::Result<RunningAgent> {
    let listener = TcpListener::bind("127.0.0.1:0").await.context("binding 127.0.0.1:0")?;
    let addr = listener.local_addr()?;
    let app = App::build(&cfg, addr)?;
    let robot_id = app.robot_id().to_string();
    let (stop, stopped) = oneshot::channel::<()>();
    let task = tokio::spawn(app.run(listener, async move {
        let _ = stopped.await;
    }));
    Ok(RunningAgent { addr, robot_id, stop: Some(stop), task })
}

#[cfg(test)]
mod tests {
    use super::*;

    fn req(strokes: Vec<Vec<f64>>) -> pb::DrawRequest {
        pb::DrawRequest {
            job_id: "j1".into(),
            plan: Some(pb::CanvasPlan {
                width_mm: 100.0,
                height_mm: 100.0,
                strokes: strokes.into_iter().map(|xy_mm| pb::Stroke { xy_mm }).collect(),
                home_x_mm: 0.0,
                home_y_mm: 0.0,
            }),
            pen: None,
        }
    }

    #[test]
    fn validation_names_the_bad_stroke() {
        let e = validate_request(&req(vec![vec![1.0, 2.0], vec![1.0, 2.0, 3.0]]), [200.0, 200.0])
            .unwrap_err();
        assert_eq!(e.code(), tonic::Code::InvalidArgument);
        assert!(e.message().contains("stroke 1"), "{}", e.message());
        let e = validate_request(&req(vec![vec![1.0, f64::NAN]]), [200.0, 200.0]).unwrap_err();
        assert!(e.message().contains("stroke 0 point 0"), "{}", e.message());
    }

    #[test]
    fn planner_errors_map_to_the_contract_codes() {
        use crate::motion::Phase;
        let unreachable = MotionError::Unreachable {
            stroke: 4,
            point: 7,
            phase: Phase::Trace,
            reason: "beyond reach".into(),
        };
        let s = motion_status(&unreachable);
        assert_eq!(s.code(), tonic::Code::OutOfRange);
        assert!(s.message().contains("stroke 4 point 7"), "{}", s.message());
        let joint = MotionError::JointLimit {
            stroke: 1,
            point: 2,
            phase: Phase::Lower,
            joint: 3,
            value: 3.5,
            min: -3.0,
            max: 3.0,
        };
        let s = motion_status(&joint);
        assert_eq!(s.code(), tonic::Code::OutOfRange);
        assert!(s.message().contains("J3"), "{}", s.message());
        let bad = MotionError::InvalidPlan { stroke: Some(0), point: None, reason: "empty".into() };
        assert_eq!(motion_status(&bad).code(), tonic::Code::InvalidArgument);
        assert_eq!(
            motion_status(&MotionError::Calibration("off plane".into())).code(),
            tonic::Code::FailedPrecondition
        );
    }

    #[test]
    fn a_bigger_canvas_is_out_of_range() {
        let e = validate_request(&req(vec![]), [50.0, 200.0]).unwrap_err();
        assert_eq!(e.code(), tonic::Code::OutOfRange);
    }

    #[test]
    fn zero_pen_fields_mean_default_and_negative_is_refused() {
        let (_, _, pen) = validate_request(&req(vec![]), [200.0, 200.0]).unwrap();
        assert!(pen.lift_mm.is_none() && pen.draw_speed_mm_s.is_none());
        let mut r = req(vec![]);
        r.pen = Some(pb::PenSettings { draw_speed_mm_s: -1.0, ..Default::default() });
        assert_eq!(
            validate_request(&r, [200.0, 200.0]).unwrap_err().code(),
            tonic::Code::InvalidArgument
        );
        let mut r = req(vec![]);
        r.job_id = " ".into();
        assert_eq!(
            validate_request(&r, [200.0, 200.0]).unwrap_err().code(),
            tonic::Code::InvalidArgument
        );
    }
}
