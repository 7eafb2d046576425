//! Every refusal the gRPC service can give, and the one place that decides its `Status` code.

use tonic::Status;

use crate::drivers::DriverError;
use crate::motion::MotionError;

/// Why a call was refused or failed.
#[derive(Debug, thiserror::Error)]
pub(super) enum AgentError {
    /// The request is malformed (empty job id, odd coordinates, negative pen values…).
    #[error("{0}")]
    BadRequest(String),
    /// The plan's canvas is bigger than this robot's.
    #[error("{0}")]
    CanvasTooBig(String),
    /// The drawing would last longer (or need more samples) than this agent allows.
    #[error("{0}")]
    TooLong(String),
    /// Abort (or shutdown) stopped the drawing while it was still being planned.
    #[error("the drawing was stopped while planning: {0}")]
    StoppedWhilePlanning(String),
    #[error("{}", match .job {
        Some(id) => format!("agent is busy drawing job {id}; one drawing at a time"),
        None => "agent is busy; one drawing at a time".to_string(),
    })]
    Busy { job: Option<String> },
    #[error("{}", match by {
        Some(job) => format!("the sheet on the board has job {job}'s drawing on it; put a fresh sheet on and confirm it (SheetChanged)"),
        None => "no fresh sheet confirmed since the agent started; put one on and confirm it (SheetChanged)".to_string(),
    })]
    SheetUsed { by: Option<String> },
    #[error("agent is shutting down")]
    ShuttingDown,
    #[error("agent is in FAULT ({0}); call Reset once the arm is safe")]
    Faulted(String),
    /// The planner refused the drawing.
    #[error(transparent)]
    Plan(#[from] MotionError),
    #[error("job {0} is still drawing")]
    StillDrawing(String),
    #[error("no drawing for job {job:?} on this agent (it keeps the last {keep})")]
    NoDrawing { job: String, keep: usize },
    /// Pause or Resume of a job that is not the one drawing here.
    #[error("{0}")]
    NotDrawing(String),
    /// Resume of a drawing that is not paused (or a second Resume at once).
    #[error("{0}")]
    NotPaused(String),
    /// The start-pose check of a Resume failed; the drawing stays paused.
    #[error("cannot resume: {0}")]
    MovedWhilePaused(String),
    /// The drawing ended before the pause took hold.
    #[error("the drawing ended before it could pause: {0}")]
    EndedBeforePause(String),
    #[error("the arm did not come to rest within {0} s")]
    PauseTimeout(u64),
    #[error("the arm could not be engaged: {0}")]
    EngageFailed(DriverError),
    /// The Draw's fencing token is older than one already accepted: its sender lost the
    /// robot's lease to another service instance.
    #[error(
        "stale fencing token {token}: this robot has accepted token {highest} from a newer \
         lease holder"
    )]
    StaleFence { token: u64, highest: u64 },
    /// A blocking task of the service itself died.
    #[error("{what} task failed: {error}")]
    TaskFailed { what: &'static str, error: String },
}

impl From<AgentError> for Status {
    fn from(e: AgentError) -> Status {
        let msg = e.to_string();
        match e {
            AgentError::BadRequest(_) => Status::invalid_argument(msg),
            AgentError::CanvasTooBig(_) | AgentError::TooLong(_) => Status::out_of_range(msg),
            AgentError::StoppedWhilePlanning(_) | AgentError::StaleFence { .. } => {
                Status::aborted(msg)
            }
            AgentError::Busy { .. }
            | AgentError::SheetUsed { .. }
            | AgentError::Faulted(_)
            | AgentError::StillDrawing(_)
            | AgentError::NotDrawing(_)
            | AgentError::NotPaused(_)
            | AgentError::MovedWhilePaused(_)
            | AgentError::EndedBeforePause(_) => Status::failed_precondition(msg),
            AgentError::PauseTimeout(_) => Status::deadline_exceeded(msg),
            AgentError::ShuttingDown | AgentError::EngageFailed(_) => Status::unavailable(msg),
            AgentError::Plan(p) => match p {
                MotionError::Calibration(_)
                | MotionError::BoardOutOfReach { .. }
                | MotionError::Config(_) => Status::failed_precondition(msg),
                MotionError::Cancelled => Status::cancelled(msg),
                p if p.is_invalid_input() => Status::invalid_argument(msg),
                _ => Status::out_of_range(msg),
            },
            AgentError::NoDrawing { .. } => Status::not_found(msg),
            AgentError::TaskFailed { .. } => Status::internal(msg),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::calibration::CalibrationError;
    use crate::model::Phase;

    fn motion_status(e: &MotionError) -> Status {
        AgentError::Plan(e.clone()).into()
    }

    #[test]
    fn planner_errors_map_to_the_contract_codes() {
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
            motion_status(&MotionError::Calibration(CalibrationError::Invalid("off plane".into())))
                .code(),
            tonic::Code::FailedPrecondition
        );
    }

    #[test]
    fn arm_refusals_keep_their_codes_and_messages() {
        let s: Status = AgentError::Busy { job: Some("j7".into()) }.into();
        assert_eq!(s.code(), tonic::Code::FailedPrecondition);
        assert_eq!(s.message(), "agent is busy drawing job j7; one drawing at a time");
        let s: Status = AgentError::ShuttingDown.into();
        assert_eq!(s.code(), tonic::Code::Unavailable);
        let s: Status = AgentError::Faulted("driver_timeout: silent".into()).into();
        assert_eq!(s.code(), tonic::Code::FailedPrecondition);
        assert!(s.message().contains("call Reset"), "{}", s.message());
        let s: Status = AgentError::StaleFence { token: 3, highest: 5 }.into();
        assert_eq!(s.code(), tonic::Code::Aborted);
        assert!(s.message().contains("stale fencing token 3"), "{}", s.message());
        let s: Status = AgentError::NoDrawing { job: "x".into(), keep: 16 }.into();
        assert_eq!(s.code(), tonic::Code::NotFound);
    }
}
