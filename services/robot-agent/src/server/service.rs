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

use super::agent::{Agent, DrawJob, PlanEnd};
use super::pause::Hold;
use super::status::AgentError;
use super::validation::{DrawInput, MAX_TEXT_CHARS, clean_text, validate_job_id, validate_request};
use crate::model::Trajectory;
use crate::motion::{MotionError, PlanBudget};

const VERSION: &str = env!("CARGO_PKG_VERSION");

fn planned_event(t: &Trajectory, first_stroke: u32, total: u32) -> pb::DrawEvent {
    pb::DrawEvent {
        event: Some(pb::draw_event::Event::Planned(pb::Planned {
            first_stroke,
            strokes_total: total,
            estimated_duration_s: t.duration_s,
            lower_bound_s: t.lower_bound_s,
            stop_and_go_s: t.stop_and_go_s,
            samples: t.joints.len() as u32,
            planning_ms: t.planning_ms,
            ik_ms: t.ik_ms,
            deviation_max_mm: t.deviation_max_mm,
            deviation_rms_mm: t.deviation_rms_mm,
            lower_bound_full_lift_s: t.lower_bound_full_lift_s,
            accel_bound_s: t.accel_bound_s,
        })),
    }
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
                    };
                    let run = agent.planning.start();
                    let planned = agent.planner.plan_within(
                        &strokes[first_stroke as usize..],
                        home,
                        &pen,
                        &budget,
                    );
                    match &planned {
                        Ok(_) => run.finish(PlanEnd::Completed),
                        Err(MotionError::Cancelled) => {
                            run.finish(PlanEnd::Cancelled);
                            let why =
                                job.stop.reason().unwrap_or_else(|| "the caller went away".into());
                            info!(reason = %why, "planning cancelled; the arm is free again");
                        }
                        Err(_) => run.finish(PlanEnd::Refused),
                    }
                    (claim, planned, strokes)
                })
            }
        })
        .instrument(span.clone())
        .await
        .map_err(|e| AgentError::TaskFailed { what: "planning", error: e.to_string() })?;
        caller_gone.disarm();
        let traj = match planned {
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
                "planned"
            )
        });
        let (tx, rx) = mpsc::unbounded_channel();
        let _ = tx.send(Ok(planned_event(&traj, first_stroke, n_strokes as u32)));
        let mut settings = agent.settings;
        if let Some(lift) = pen.lift_mm {
            settings.lift_clearance_mm = lift;
        }
        let job = DrawJob { strokes, home_mm: home, pen, first_stroke };
        // A fenced Draw comes from a shared fleet: once motion starts, the drawing outlives its
        // caller, so an instance killed mid-drawing leaves it to the one that adopts it.
        claim.start(traj, job, settings, tx, span, fence > 0);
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
