//! The `painter.v1.RobotAgent` service: protobuf in, agent calls, protobuf and precise
//! `Status`es out (codes decided in [`super::status`]).

use std::sync::Arc;
use std::time::{Duration, Instant};

use painter_proto::v1 as pb;
use painter_proto::v1::robot_agent_server::RobotAgent;
use tokio::sync::mpsc;
use tokio_stream::wrappers::UnboundedReceiverStream;
use tokio_util::sync::CancellationToken;
use tonic::{Request, Response, Status};
use tracing::{Instrument as _, info, info_span, warn};

use super::agent::{Agent, Ahead, DrawJob, Events, PlanEnd};
use super::config::head_strokes;
use super::pause::Hold;
use super::status::AgentError;
use super::validation::{DrawInput, MAX_TEXT_CHARS, clean_text, validate_job_id, validate_request};
use crate::model::Trajectory;
use crate::motion::{Hover, MotionError, PlanBudget};

const VERSION: &str = env!("CARGO_PKG_VERSION");

/// What the Planned event says of one trajectory.
#[derive(Debug, Clone, Copy)]
struct Figures {
    duration_s: f64,
    lower_bound_s: f64,
    lower_bound_full_lift_s: f64,
    accel_bound_s: f64,
    stop_and_go_s: f64,
    samples: usize,
    planning_ms: f64,
    ik_ms: f64,
    deviation_max_mm: f64,
    deviation_rms_mm: f64,
}

impl Figures {
    fn of(t: &Trajectory) -> Self {
        Figures {
            duration_s: t.duration_s,
            lower_bound_s: t.lower_bound_s,
            lower_bound_full_lift_s: t.lower_bound_full_lift_s,
            accel_bound_s: t.accel_bound_s,
            stop_and_go_s: t.stop_and_go_s,
            samples: t.joints.len(),
            planning_ms: t.planning_ms,
            ik_ms: t.ik_ms,
            deviation_max_mm: t.deviation_max_mm,
            deviation_rms_mm: t.deviation_rms_mm,
        }
    }
}

/// The Planned event of a drawing, or of its two parts when the rest was planned ahead of the
/// arm (durations and bounds add up, the deviation is the worse one and the RMS over both
/// parts' samples).
fn planned_event(parts: &[Figures], first_stroke: u32, total: u32) -> pb::draw_event::Event {
    let sum = |f: fn(&Figures) -> f64| parts.iter().map(f).sum::<f64>();
    let samples: usize = parts.iter().map(|f| f.samples).sum();
    let sq = sum(|f| f.deviation_rms_mm.powi(2) * f.samples as f64);
    pb::draw_event::Event::Planned(pb::Planned {
        first_stroke,
        strokes_total: total,
        estimated_duration_s: sum(|f| f.duration_s),
        lower_bound_s: sum(|f| f.lower_bound_s),
        stop_and_go_s: sum(|f| f.stop_and_go_s),
        samples: samples as u32,
        planning_ms: sum(|f| f.planning_ms),
        ik_ms: sum(|f| f.ik_ms),
        deviation_max_mm: parts.iter().map(|f| f.deviation_max_mm).fold(0.0, f64::max),
        deviation_rms_mm: (sq / samples.max(1) as f64).sqrt(),
        lower_bound_full_lift_s: sum(|f| f.lower_bound_full_lift_s),
        accel_bound_s: sum(|f| f.accel_bound_s),
    })
}

/// Plans the rest of a drawing on its own thread while the arm draws `head`; sends the
/// Planned event of the whole drawing (`numbers`: its first stroke and stroke count) once it
/// is planned, then lets the held-back events through. The trajectory (or why there is none)
/// comes on the returned channel.
#[allow(clippy::too_many_arguments)]
fn plan_rest(
    agent: &Arc<Agent>,
    job: Arc<super::agent::ActiveJob>,
    span: &tracing::Span,
    head: Figures,
    rest: Vec<Vec<[f64; 2]>>,
    hover: Hover,
    home: [f64; 2],
    pen: crate::motion::PenOverrides,
    events: &Events,
    [first_stroke, total]: [u32; 2],
) -> std::sync::mpsc::Receiver<Result<Trajectory, MotionError>> {
    let (tx, rx) = std::sync::mpsc::channel();
    let (agent, events, span) = (agent.clone(), events.clone(), span.clone());
    let spawned =
        std::thread::Builder::new().name(format!("plan-rest-{}", job.id)).spawn(move || {
            span.in_scope(|| {
                // Also once the drawing ended without it (the caller went away, a fault): the arm
                // is free and nothing would draw the rest.
                let cancelled = || job.stop.is_requested() || *job.done.borrow();
                let budget = PlanBudget {
                    max_duration_s: agent.limits.max_duration_s - head.duration_s,
                    max_samples: agent.limits.max_samples.saturating_sub(head.samples),
                    cancelled: &cancelled,
                    one_thread: true,
                };
                let run = agent.planning.start();
                let rest = agent.planner.plan_after(&rest, &hover, home, &pen, &budget);
                run.finish(PlanEnd::of(&rest));
                match &rest {
                    Ok(t) => {
                        info!(
                            samples = t.joints.len(),
                            duration_s = t.duration_s,
                            planning_ms = t.planning_ms,
                            "planned the rest while drawing"
                        );
                        events.release(Some(planned_event(
                            &[head, Figures::of(t)],
                            first_stroke,
                            total,
                        )));
                    }
                    Err(e) => {
                        info!(error = %e, "the rest of the drawing was refused");
                        events.release(None);
                    }
                }
                let _ = tx.send(rest);
            })
        });
    if let Err(e) = spawned {
        // The sender went with the closure: the executor hears of it when the head is drawn.
        warn!(error = %e, "could not start planning the rest of the drawing");
    }
    rx
}

/// The gRPC face of the agent.
#[derive(Clone)]
pub struct AgentService {
    pub(super) agent: Arc<Agent>,
}

impl AgentService {
    /// The job drawing here, which must be `job_id` (required: a pause is never "whatever is
    /// drawing").
    fn drawing_job(&self, job_id: &str) -> Result<Arc<super::agent::ActiveJob>, AgentError> {
        let wanted = job_id.trim();
        validate_job_id(wanted)?;
        let job = self.agent.lock().job.clone();
        match job {
            Some(j) if j.id == wanted => Ok(j),
            Some(j) if j.id.is_empty() => {
                Err(AgentError::NotDrawing(format!("job {wanted} is not drawing on this agent")))
            }
            Some(j) => Err(AgentError::NotDrawing(format!(
                "job {wanted} is not drawing on this agent (job {} is)",
                j.id
            ))),
            None => Err(AgentError::NotDrawing(format!(
                "job {wanted} is not drawing on this agent (nothing is)"
            ))),
        }
    }
}

#[tonic::async_trait]
impl RobotAgent for AgentService {
    async fn info(
        &self,
        req: Request<pb::InfoRequest>,
    ) -> Result<Response<pb::InfoResponse>, Status> {
        let a = &self.agent;
        a.raise_fence(req.into_inner().fence_token);
        let p = &a.planner;
        let l = p.limits();
        let [w, h] = p.canvas_mm();
        let (state, current_job_id, fault) = a.state();
        let sheet = a.lock().sheet_used_by.clone();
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
            sheet_used: sheet.is_some(),
            sheet_job_id: sheet.unwrap_or_default(),
        }))
    }

    type DrawStream = UnboundedReceiverStream<Result<pb::DrawEvent, Status>>;

    async fn draw(
        &self,
        req: Request<pb::DrawRequest>,
    ) -> Result<Response<Self::DrawStream>, Status> {
        let req = req.into_inner();
        let agent = &self.agent;
        let DrawInput { job_id, strokes, home_mm: home, pen, min_duration_s, first_stroke } =
            validate_request(&req, &agent.plan_bounds()).inspect_err(
                |e| info!(job_id = %clean_text(&req.job_id, 64), error = %e, "draw refused"),
            )?;
        let fence = req.fence_token;
        drop(req);
        let span = info_span!("draw", job_id = %job_id);
        // The fence is checked while the arm is held: dropping the claim on refusal frees it.
        let claim = agent
            .claim(&job_id, false)
            .and_then(|c| agent.accept_fence(fence).map(|()| c))
            .and_then(|c| agent.check_sheet(&job_id, first_stroke).map(|()| c))
            .map_err(Status::from)
            .inspect_err(|s| {
                span.in_scope(|| info!(code = ?s.code(), message = s.message(), "draw refused"))
            })?;
        // Tonic drops this future when the caller goes away (deadline, reset stream): the guard
        // then cancels the planner. The planner thread owns the claim, so the arm stays taken
        // until the planner has really stopped.
        let cancel = CancellationToken::new();
        let caller_gone = cancel.clone().drop_guard();
        let n_strokes = strokes.len();
        let (claim, planned, strokes) = tokio::task::spawn_blocking({
            let span = span.clone();
            let agent = agent.clone();
            move || {
                span.in_scope(|| {
                    let job = claim.job().clone();
                    let cancelled = || cancel.is_cancelled() || job.stop.is_requested();
                    let budget = PlanBudget {
                        max_duration_s: agent.limits.max_duration_s,
                        max_samples: agent.limits.max_samples,
                        cancelled: &cancelled,
                        one_thread: false,
                    };
                    let run = agent.planning.start();
                    let todo = &strokes[first_stroke as usize..];
                    let p = &agent.planner;
                    // Planned ahead: every point is range-checked before the arm moves, what
                    // only planning finds in the rest ends the drawing after the head.
                    let planned = match head_strokes(todo, agent.plan_ahead_points) {
                        None => p.plan_within(todo, home, &pen, &budget).map(|t| (t, None)),
                        Some(k) => p.check_input(todo, home).and_then(|()| {
                            p.plan_head(&todo[..k], todo[k][0], home, &pen, &budget)
                                .map(|(t, h)| (t, Some((k, h))))
                        }),
                    };
                    run.finish(PlanEnd::of(&planned));
                    if let Err(MotionError::Cancelled) = planned {
                        let why =
                            job.stop.reason().unwrap_or_else(|| "the caller went away".into());
                        info!(reason = %why, "planning cancelled; the arm is free again");
                    }
                    (claim, planned, strokes)
                })
            }
        })
        .instrument(span.clone())
        .await
        .map_err(|e| AgentError::TaskFailed { what: "planning", error: e.to_string() })?;
        caller_gone.disarm();
        let (traj, head) = match planned {
            Ok(t) => t,
            Err(e) => {
                let error = e.to_string();
                let status = match (e, claim.job().stop.reason()) {
                    (MotionError::Cancelled, Some(reason)) => {
                        AgentError::StoppedWhilePlanning(reason).into()
                    }
                    (e, _) => Status::from(AgentError::Plan(e)),
                };
                span.in_scope(|| info!(code = ?status.code(), %error, "plan refused"));
                return Err(status);
            }
        };
        span.in_scope(|| {
            info!(
                strokes = n_strokes,
                from_stroke = first_stroke,
                samples = traj.joints.len(),
                duration_s = traj.duration_s,
                min_duration_s,
                lower_bound_s = traj.lower_bound_s,
                planning_ms = traj.planning_ms,
                ik_ms = traj.ik_ms,
                ahead_from = head.as_ref().map(|(k, _)| first_stroke as usize + k),
                "planned"
            )
        });
        let (tx, rx) = mpsc::unbounded_channel();
        let total = n_strokes as u32;
        let (events, ahead) = match head {
            None => {
                let events = Events::new(tx);
                events.send(planned_event(&[Figures::of(&traj)], first_stroke, total));
                (events, None)
            }
            Some((k, hover)) => {
                let events = Events::held(tx);
                let first = first_stroke + k as u32;
                let rest = strokes[first as usize..].to_vec();
                let job = claim.job().clone();
                let rx = plan_rest(
                    agent,
                    job,
                    &span,
                    Figures::of(&traj),
                    rest,
                    hover,
                    home,
                    pen,
                    &events,
                    [first_stroke, total],
                );
                (events, Some(Ahead { first, rx }))
            }
        };
        let mut settings = agent.settings;
        if let Some(lift) = pen.lift_mm {
            settings.lift_clearance_mm = lift;
        }
        let job = DrawJob { strokes, home_mm: home, pen, first_stroke };
        // A fenced Draw comes from a shared fleet: once motion starts, the drawing outlives its
        // caller, so an instance killed mid-drawing leaves it to the one that adopts it.
        claim.start(traj, ahead, job, settings, events, span, fence > 0);
        Ok(Response::new(UnboundedReceiverStream::new(rx)))
    }

    async fn abort(
        &self,
        req: Request<pb::AbortRequest>,
    ) -> Result<Response<pb::AbortResponse>, Status> {
        let req = req.into_inner();
        let wanted = req.job_id.trim();
        if !wanted.is_empty() {
            validate_job_id(wanted)?;
        }
        let job = self.agent.lock().job.clone();
        let Some(job) = job.filter(|j| wanted.is_empty() || wanted == j.id) else {
            return Ok(Response::new(pb::AbortResponse { aborted: false }));
        };
        // The reason reaches logs and, through the Aborted event, the visitor's screen.
        let reason = clean_text(&req.reason, MAX_TEXT_CHARS);
        let reason = if reason.is_empty() { "aborted by the client".to_string() } else { reason };
        info!(job_id = %job.id, %reason, "abort requested");
        job.stop.request(reason);
        // Answer once the arm is at rest with the pen up, so the caller can rely on it.
        let mut done = job.done.subscribe();
        if tokio::time::timeout(Duration::from_secs(10), done.wait_for(|d| *d)).await.is_err() {
            warn!(job_id = %job.id, "abort: the arm did not come to rest within 10 s");
        }
        Ok(Response::new(pb::AbortResponse { aborted: true }))
    }

    async fn pause(
        &self,
        req: Request<pb::PauseRequest>,
    ) -> Result<Response<pb::PauseResponse>, Status> {
        let req = req.into_inner();
        let job = self.drawing_job(&req.job_id)?;
        let reason = clean_text(&req.reason, MAX_TEXT_CHARS);
        let mut hold = job.pause.hold.subscribe();
        // Copied out: a watch borrow held while sending on the same channel would deadlock.
        let now = *hold.borrow_and_update();
        match now {
            Hold::Paused { stroke, .. } => {
                return Ok(Response::new(pb::PauseResponse {
                    stroke_index: stroke,
                    already_paused: true,
                }));
            }
            Hold::Running => {
                info!(job_id = %job.id, %reason, "pause requested");
                job.pause.hold.send_if_modified(|h| {
                    let running = *h == Hold::Running;
                    if running {
                        *h = Hold::Pausing;
                    }
                    running
                });
                job.stop.request_pause();
            }
            Hold::Pausing => {}
        }
        // Answer once the arm holds with the pen up (or the drawing ended meanwhile).
        let mut done = job.done.subscribe();
        let wait = async {
            loop {
                let now = *hold.borrow_and_update();
                if let Hold::Paused { stroke, .. } = now {
                    return Ok(stroke);
                }
                if *done.borrow_and_update() {
                    return Err(AgentError::EndedBeforePause(format!("job {} finished", job.id)));
                }
                tokio::select! {
                    r = hold.changed() => if r.is_err() { return Err(AgentError::EndedBeforePause(format!("job {} finished", job.id))) },
                    _ = done.changed() => {}
                }
            }
        };
        const PAUSE_WAIT_S: u64 = 10;
        let stroke = tokio::time::timeout(Duration::from_secs(PAUSE_WAIT_S), wait)
            .await
            .map_err(|_| AgentError::PauseTimeout(PAUSE_WAIT_S))??;
        Ok(Response::new(pb::PauseResponse { stroke_index: stroke, already_paused: false }))
    }

    async fn resume(
        &self,
        req: Request<pb::ResumeRequest>,
    ) -> Result<Response<pb::ResumeResponse>, Status> {
        let req = req.into_inner();
        let job = self.drawing_job(&req.job_id)?;
        if !matches!(job.pause.hold(), Hold::Paused { .. }) {
            let what = if job.pause.hold() == Hold::Pausing {
                "is still coming to rest for a pause"
            } else {
                "is not paused"
            };
            return Err(AgentError::NotPaused(format!("job {} {what}", job.id)).into());
        }
        let (reply, answer) = tokio::sync::oneshot::channel();
        job.pause.submit_resume(reply)?;
        info!(job_id = %job.id, "resume requested");
        // The holding thread checks the pose and plans the rest before it answers.
        const RESUME_WAIT_S: u64 = 120;
        let ack = tokio::time::timeout(Duration::from_secs(RESUME_WAIT_S), answer)
            .await
            .map_err(|_| AgentError::TaskFailed {
                what: "resume",
                error: format!("no answer from the drawing within {RESUME_WAIT_S} s"),
            })?
            .map_err(|_| AgentError::NotPaused(format!("job {} has ended", job.id)))??;
        Ok(Response::new(pb::ResumeResponse { stroke_index: ack.stroke, paused_s: ack.paused_s }))
    }

    async fn get_drawing(
        &self,
        req: Request<pb::GetDrawingRequest>,
    ) -> Result<Response<pb::GetDrawingResponse>, Status> {
        let id = req.into_inner().job_id;
        validate_job_id(&id)?;
        let inner = self.agent.lock();
        if let Some(d) = inner.drawings.iter().rev().find(|d| d.job_id == id) {
            return Ok(Response::new(pb::GetDrawingResponse {
                job_id: d.job_id.clone(),
                png: d.png.as_ref().clone(),
                complete: d.complete,
            }));
        }
        if inner.job.as_ref().is_some_and(|j| j.id == id) {
            return Err(AgentError::StillDrawing(id).into());
        }
        Err(AgentError::NoDrawing { job: id, keep: self.agent.keep_drawings }.into())
    }

    async fn sheet_changed(
        &self,
        _req: Request<pb::SheetChangedRequest>,
    ) -> Result<Response<pb::SheetChangedResponse>, Status> {
        let previous = self.agent.sheet_changed()?;
        info!(previous_job = previous.as_deref().unwrap_or(""), "fresh sheet confirmed");
        Ok(Response::new(pb::SheetChangedResponse {
            was_used: previous.is_some(),
            previous_job_id: previous.unwrap_or_default(),
        }))
    }

    async fn reset(
        &self,
        _req: Request<pb::ResetRequest>,
    ) -> Result<Response<pb::ResetResponse>, Status> {
        let agent = self.agent.clone();
        let mut claim = agent.claim("", true)?;
        let previous = agent.lock().fault.clone().unwrap_or_default();
        let cycle_s = agent.lock().cycle_s.unwrap_or(0.002);
        let (claim, engaged) = tokio::task::spawn_blocking(move || {
            let engaged = claim.engage(cycle_s, Instant::now() + Duration::from_secs(2));
            (claim, engaged)
        })
        .await
        .map_err(|e| AgentError::TaskFailed { what: "reset", error: e.to_string() })?;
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
                Err(AgentError::EngageFailed(e).into())
            }
        };
        drop(claim);
        result
    }
}
