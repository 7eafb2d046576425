//! gRPC client of one robot agent: lazy channel, bearer token, bounded calls.

use std::sync::Arc;
use std::time::Duration;

use futures::StreamExt;
use futures::stream::BoxStream;
use painter_proto::v1::robot_agent_client::RobotAgentClient;
use painter_proto::v1::{
    AbortRequest, DrawEvent, DrawRequest, GetDrawingRequest, GetDrawingResponse, InfoRequest,
    InfoResponse, PauseRequest, PauseResponse, ResetRequest, ResetResponse, ResumeRequest,
    ResumeResponse, SheetChangedRequest, SheetChangedResponse,
};
use tonic::metadata::{AsciiMetadataValue, MetadataValue};
use tonic::service::Interceptor;
use tonic::service::interceptor::InterceptedService;
use tonic::transport::{Channel, Endpoint};

use super::dial::{Dialer, SystemResolver};
use super::{AgentState, CanvasView, InfoSummary};

#[derive(Debug, thiserror::Error)]
pub enum AgentError {
    #[error("invalid robot address {0:?}")]
    Address(String),
    #[error("robot did not answer within {0:?}")]
    Timeout(Duration),
    #[error("{}", describe_status(.0))]
    Status(tonic::Status),
}

/// A status in words that say who failed: tonic reports a broken connection as a status of
/// its own (`Unknown` "transport error", `Unavailable`, `Cancelled`), which is not something
/// the agent answered.
fn describe_status(s: &tonic::Status) -> String {
    use tonic::Code;
    let msg = s.message();
    let transport = msg.contains("transport error")
        || msg.contains("h2 protocol error")
        || msg.contains("connection")
        || msg.contains("operation was canceled");
    match s.code() {
        Code::Unavailable => format!("the robot could not be reached ({msg})"),
        Code::Cancelled | Code::Unknown if transport => {
            format!("the connection to the robot broke ({msg})")
        }
        code => format!("robot answered {code}: {msg}"),
    }
}

impl AgentError {
    pub fn status(&self) -> Option<&tonic::Status> {
        match self {
            AgentError::Status(s) => Some(s),
            _ => None,
        }
    }
}

/// Adds `authorization: Bearer <token>` when the robot has a token.
#[derive(Debug, Clone)]
pub struct Bearer(Option<AsciiMetadataValue>);

impl Interceptor for Bearer {
    fn call(&mut self, mut req: tonic::Request<()>) -> Result<tonic::Request<()>, tonic::Status> {
        if let Some(v) = &self.0 {
            req.metadata_mut().insert("authorization", v.clone());
        }
        Ok(req)
    }
}

pub type Grpc = RobotAgentClient<InterceptedService<Channel, Bearer>>;

/// The events of one drawing as the agent sends them; ends when the agent closes the stream.
pub type DrawStream = BoxStream<'static, Result<DrawEvent, tonic::Status>>;

/// What the service asks of a robot agent. [`AgentClient`] is the gRPC one; tests put fakes
/// in the fleet ([`super::Fleet::add_agent`]) to drive dispatch and recovery in-process.
#[async_trait::async_trait]
pub trait Agent: Send + Sync + std::fmt::Debug {
    /// Whether calls carry a bearer token (shown in the robot's view).
    fn has_token(&self) -> bool;
    async fn info(&self) -> Result<InfoSummary, AgentError>;
    /// Info from the holder of the robot's lease with token `fence`: the agent refuses Draws
    /// with lower tokens from then on. Agents without fencing answer as [`Agent::info`].
    async fn info_fenced(&self, fence: u64) -> Result<InfoSummary, AgentError> {
        let _ = fence;
        self.info().await
    }
    /// Stops the drawing of `job_id`; true when one was running.
    async fn abort(&self, job_id: &str, reason: &str) -> Result<bool, AgentError>;
    async fn get_drawing(&self, job_id: &str) -> Result<GetDrawingResponse, AgentError>;
    /// Acknowledges the agent's fault and re-engages the arm (the operator's Reset).
    async fn reset(&self) -> Result<ResetResponse, AgentError> {
        Err(AgentError::Status(tonic::Status::unimplemented("this agent cannot be reset")))
    }
    /// The operator put a fresh sheet on the robot's board.
    async fn sheet_changed(&self) -> Result<SheetChangedResponse, AgentError> {
        Err(AgentError::Status(tonic::Status::unimplemented("this agent has no sheet to change")))
    }
    /// Pauses the drawing of `job_id` (pen up, the arm holds); answers once it holds.
    async fn pause(&self, _job_id: &str, _reason: &str) -> Result<PauseResponse, AgentError> {
        Err(AgentError::Status(tonic::Status::unimplemented("this agent cannot pause")))
    }
    /// Resumes the paused drawing of `job_id` after the agent's start-pose check.
    async fn resume(&self, _job_id: &str) -> Result<ResumeResponse, AgentError> {
        Err(AgentError::Status(tonic::Status::unimplemented("this agent cannot resume")))
    }
    /// Starts a drawing; the agent validates and plans it before answering, so the first
    /// answer may take a while (bounded by `first_answer`).
    async fn draw(
        &self,
        req: DrawRequest,
        first_answer: Duration,
    ) -> Result<DrawStream, AgentError>;
}

/// Pause answers once the arm holds and Resume once the rest of the drawing is planned: both
/// take longer than a plain call.
const HOLD_CALL_TIMEOUT: Duration = Duration::from_secs(30);

async fn bounded_by<T>(
    timeout: Duration,
    fut: impl std::future::Future<Output = Result<tonic::Response<T>, tonic::Status>>,
) -> Result<T, AgentError> {
    match tokio::time::timeout(timeout, fut).await {
        Ok(Ok(r)) => Ok(r.into_inner()),
        Ok(Err(s)) => Err(AgentError::Status(s)),
        Err(_) => Err(AgentError::Timeout(timeout)),
    }
}

/// A cloneable client: clones share one HTTP/2 connection.
#[derive(Debug, Clone)]
pub struct AgentClient {
    grpc: Grpc,
    timeout: Duration,
    has_token: bool,
}

impl AgentClient {
    /// A client reaching `address` anywhere, names resolved by the system.
    pub fn new(address: &str, token: Option<&str>, timeout: Duration) -> Result<Self, AgentError> {
        let dialer = Dialer::new(Arc::new(SystemResolver), None, timeout);
        Self::with_dialer(address, token, timeout, dialer)
    }

    /// A client whose every new connection goes through `dialer` (resolved and, for API
    /// robots, checked against the allowed networks at that moment).
    pub fn with_dialer(
        address: &str,
        token: Option<&str>,
        timeout: Duration,
        dialer: Dialer,
    ) -> Result<Self, AgentError> {
        let endpoint = Endpoint::from_shared(address.to_string())
            .map_err(|_| AgentError::Address(address.to_string()))?
            .connect_timeout(timeout)
            // Keepalives turn a cut network into a stream error instead of a silent hang.
            .http2_keep_alive_interval(Duration::from_secs(2))
            .keep_alive_timeout(Duration::from_secs(3))
            .keep_alive_while_idle(true);
        let target = address.to_string();
        let connector = tower::service_fn(move |_: http::Uri| {
            let (dialer, target) = (dialer.clone(), target.clone());
            async move { dialer.connect(&target).await }
        });
        let bearer = match token {
            Some(t) => Some(
                MetadataValue::try_from(format!("Bearer {t}"))
                    .map_err(|_| AgentError::Address(address.to_string()))?,
            ),
            None => None,
        };
        let channel = endpoint.connect_with_connector_lazy(connector);
        let grpc = RobotAgentClient::with_interceptor(channel, Bearer(bearer));
        Ok(AgentClient { grpc, timeout, has_token: token.is_some() })
    }

    async fn bounded<T>(
        &self,
        fut: impl std::future::Future<Output = Result<tonic::Response<T>, tonic::Status>>,
    ) -> Result<T, AgentError> {
        bounded_by(self.timeout, fut).await
    }

    pub async fn info_raw(&self) -> Result<InfoResponse, AgentError> {
        self.info_with(0).await
    }

    async fn info_with(&self, fence_token: u64) -> Result<InfoResponse, AgentError> {
        let mut g = self.grpc.clone();
        self.bounded(g.info(InfoRequest { fence_token })).await
    }
}

#[async_trait::async_trait]
impl Agent for AgentClient {
    fn has_token(&self) -> bool {
        self.has_token
    }

    async fn info(&self) -> Result<InfoSummary, AgentError> {
        self.info_fenced(0).await
    }

    async fn info_fenced(&self, fence: u64) -> Result<InfoSummary, AgentError> {
        let i = self.info_with(fence).await?;
        let state = match i.state() {
            painter_proto::v1::AgentState::Idle => AgentState::Idle,
            painter_proto::v1::AgentState::Busy => AgentState::Busy,
            painter_proto::v1::AgentState::Fault => AgentState::Fault,
            painter_proto::v1::AgentState::Unspecified => AgentState::Unknown,
        };
        Ok(InfoSummary {
            state,
            current_job: (!i.current_job_id.is_empty()).then(|| i.current_job_id.clone()),
            canvas: CanvasView { width_mm: i.canvas_width_mm, height_mm: i.canvas_height_mm },
            model: i.model,
            driver: i.driver,
            robot_id: i.robot_id,
            calibrated: i.calibrated,
            calibration_source: i.calibration_source,
            fault: (!i.fault.is_empty()).then_some(i.fault),
            sheet_used_by: i.sheet_used.then_some(i.sheet_job_id),
        })
    }

    async fn abort(&self, job_id: &str, reason: &str) -> Result<bool, AgentError> {
        let mut g = self.grpc.clone();
        let r = self
            .bounded(
                g.abort(AbortRequest { job_id: job_id.to_string(), reason: reason.to_string() }),
            )
            .await?;
        Ok(r.aborted)
    }

    async fn reset(&self) -> Result<ResetResponse, AgentError> {
        let mut g = self.grpc.clone();
        self.bounded(g.reset(ResetRequest {})).await
    }

    async fn sheet_changed(&self) -> Result<SheetChangedResponse, AgentError> {
        let mut g = self.grpc.clone();
        self.bounded(g.sheet_changed(SheetChangedRequest {})).await
    }

    async fn pause(&self, job_id: &str, reason: &str) -> Result<PauseResponse, AgentError> {
        let mut g = self.grpc.clone();
        let req = PauseRequest { job_id: job_id.to_string(), reason: reason.to_string() };
        bounded_by(self.timeout.max(HOLD_CALL_TIMEOUT), g.pause(req)).await
    }

    async fn resume(&self, job_id: &str) -> Result<ResumeResponse, AgentError> {
        let mut g = self.grpc.clone();
        let req = ResumeRequest { job_id: job_id.to_string() };
        bounded_by(self.timeout.max(HOLD_CALL_TIMEOUT), g.resume(req)).await
    }

    async fn get_drawing(&self, job_id: &str) -> Result<GetDrawingResponse, AgentError> {
        let mut g = self.grpc.clone();
        self.bounded(g.get_drawing(GetDrawingRequest { job_id: job_id.to_string() })).await
    }

    async fn draw(
        &self,
        req: DrawRequest,
        first_answer: Duration,
    ) -> Result<DrawStream, AgentError> {
        let mut g = self.grpc.clone();
        match tokio::time::timeout(first_answer, g.draw(req)).await {
            Ok(Ok(r)) => Ok(r.into_inner().boxed()),
            Ok(Err(s)) => Err(AgentError::Status(s)),
            Err(_) => Err(AgentError::Timeout(first_answer)),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_broken_connection_is_not_told_as_the_robots_answer() {
        let said = |s: tonic::Status| AgentError::Status(s).to_string();
        let broke = said(tonic::Status::unknown("h2 protocol error: error reading a body"));
        assert!(broke.starts_with("the connection to the robot broke"), "{broke}");
        let gone = said(tonic::Status::unavailable("tcp connect error"));
        assert!(gone.starts_with("the robot could not be reached"), "{gone}");
        let answer = said(tonic::Status::invalid_argument("stroke 3 has no points"));
        assert!(answer.starts_with("robot answered") && answer.contains("stroke 3"), "{answer}");
    }
}
