//! Arm drivers: the trait the motion executor talks to, and its implementations.
//!
//! The model is a streaming controller, as Motorcortex (`hostInJointVelocity` /
//! `jointPositionsTarget`) and UR RTDE are: the host streams one joint set-point per controller
//! cycle into a short look-ahead buffer, the controller consumes one per cycle and reports the
//! actual joints of every cycle. A full buffer blocks the host, which is what paces the executor
//! to the controller rate. Every blocking call takes a deadline, so a controller that stops
//! answering is noticed by the caller's watchdog instead of hanging it.
//!
//! The trait is synchronous on purpose: the executor runs on its own thread at the controller
//! rate, where an async runtime would only add scheduling jitter.

pub mod motorcortex;
pub mod sim;

use std::fmt;
use std::str::FromStr;
use std::time::Instant;

use crate::model::Joints;

/// Which driver the agent runs.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum DriverKind {
    /// The simulated arm (default): follows set-points, checks limits, feeds back its joints.
    Sim,
    /// The ARM-95's Motorcortex controller: joint set-points streamed over its protocol.
    Motorcortex,
}

impl DriverKind {
    pub const ALL: [DriverKind; 2] = [DriverKind::Sim, DriverKind::Motorcortex];

    /// One line for help texts.
    pub fn description(self) -> &'static str {
        match self {
            DriverKind::Sim => {
                "The simulated arm (default): follows set-points, checks limits, feeds back its joints"
            }
            DriverKind::Motorcortex => {
                "The ARM-95's Motorcortex controller (needs --config with a [motorcortex] section)"
            }
        }
    }

    pub fn as_str(self) -> &'static str {
        match self {
            DriverKind::Sim => "sim",
            DriverKind::Motorcortex => "motorcortex",
        }
    }
}

impl fmt::Display for DriverKind {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.as_str())
    }
}

impl FromStr for DriverKind {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, Self::Err> {
        match s {
            "sim" => Ok(DriverKind::Sim),
            "motorcortex" => Ok(DriverKind::Motorcortex),
            other => Err(format!("unknown driver {other:?} (expected sim or motorcortex)")),
        }
    }
}

/// A fault the controller reports; it holds the arm and needs an acknowledgement (reset).
#[derive(Debug, Clone, PartialEq)]
pub struct DriverFault {
    /// Machine-readable: `joint_fault`, `limit_violation`, …
    pub code: &'static str,
    pub message: String,
}

impl fmt::Display for DriverFault {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "{}: {}", self.code, self.message)
    }
}

/// What the controller reports about one executed cycle.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Feedback {
    /// Sequence number of the set-point this cycle executed (as given to [`Driver::command`]).
    pub seq: u64,
    /// Actual joint positions (rad) at the end of the cycle.
    pub q: Joints,
}

#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum DriverError {
    /// The controller did not accept a set-point or report a cycle before the deadline.
    #[error("the arm stopped answering: {0}")]
    Timeout(String),
    #[error("controller fault: {0}")]
    Fault(DriverFault),
    #[error("not connected to the controller: {0}")]
    Disconnected(String),
    #[error("{0}")]
    NotAvailable(String),
    #[error("driver refused: {0}")]
    Refused(String),
}

impl DriverError {
    /// Stable code for the Failed event and the agent's fault reason.
    pub fn code(&self) -> &'static str {
        match self {
            DriverError::Timeout(_) => "driver_timeout",
            DriverError::Fault(f) => f.code,
            DriverError::Disconnected(_) => "driver_disconnected",
            DriverError::NotAvailable(_) => "driver_not_available",
            DriverError::Refused(_) => "driver_refused",
        }
    }

    /// What went wrong, without the code: the Failed event carries the code beside it, and a
    /// reason that repeats it reads "joint_fault: … joint_fault: …" to the operator.
    pub fn detail(&self) -> String {
        match self {
            DriverError::Fault(f) => format!("controller fault: {}", f.message),
            e => e.to_string(),
        }
    }
}

/// How a driver wants a drawing to begin when the arm is not at its first pose.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct StartPolicy {
    /// The largest per-joint gap (rad) between the actual joints and the drawing's first pose
    /// that counts as being there.
    pub tolerance_rad: f64,
    /// Whether the executor may move the arm there first; otherwise a larger gap refuses the job.
    pub move_to_start: bool,
    /// Share of the joint limits that move may use, on top of the executor's own scale.
    pub speed_scale: f64,
}

impl StartPolicy {
    /// Move from anywhere at the executor's own speed (the simulated arm).
    pub const FREE: StartPolicy =
        StartPolicy { tolerance_rad: f64::INFINITY, move_to_start: true, speed_scale: 1.0 };
}

/// A connection to one arm controller: what a new controller (Motorcortex, UR RTDE) implements.
///
/// The executor drives it from one thread per drawing and never concurrently: `engage` once,
/// then `command` one set-point per controller cycle interleaved with `feedback`, and `stop` on
/// any way out. Sequence numbers are the caller's: each set-point carries one, and the feedback
/// of the cycle that executed it carries it back, so the caller knows exactly how far the arm
/// has got. Joint values are controller joint angles (rad), as [`crate::model::Joints`].
///
/// Errors: [`DriverError::Timeout`] when a deadline passes, [`DriverError::Fault`] for a fault
/// the controller reports (the agent goes to FAULT until a Reset calls `engage` again),
/// [`DriverError::Disconnected`] for a lost link. Implementations enforce their own limits and
/// refuse rather than clip.
pub trait Driver: Send {
    /// `sim` or `motorcortex`.
    fn kind(&self) -> DriverKind;

    /// Connects if needed, acknowledges a pending fault and engages the arm for a set-point
    /// stream with period `cycle_s`. Returns the actual joints.
    fn engage(&mut self, cycle_s: f64, deadline: Instant) -> Result<Joints, DriverError>;

    /// Queues a set-point for the next free controller cycle. Blocks while the look-ahead buffer
    /// is full; fails with [`DriverError::Timeout`] if there is still no room at `deadline`.
    fn command(&mut self, seq: u64, q: &Joints, deadline: Instant) -> Result<(), DriverError>;

    /// Moves the reports of every cycle executed so far into `out`. With a deadline, waits until
    /// at least one report is there or the deadline passes (then returns `Ok` with nothing new:
    /// the caller's watchdog decides). A controller fault is returned as an error once the
    /// reports before it have been delivered.
    fn feedback(
        &mut self,
        out: &mut Vec<Feedback>,
        deadline: Option<Instant>,
    ) -> Result<(), DriverError>;

    /// Controller-side stop: drop queued set-points and hold. Best effort; also called when the
    /// link is dead, so it must not block.
    fn stop(&mut self);

    /// The last actual joints the controller reported, if any.
    fn last_actual(&self) -> Option<Joints>;

    /// How a drawing may begin away from its first pose.
    fn start_policy(&self) -> StartPolicy {
        StartPolicy::FREE
    }
}

/// Builds the configured driver. Fails at start for a driver that cannot work (no
/// configuration, a controller that refuses the login or the certificate), so an operator
/// learns it before the first job and the agent never falls back to another driver.
pub fn create(
    kind: DriverKind,
    sim: sim::SimConfig,
    home: Joints,
    mcx: Option<&motorcortex::McConfig>,
) -> Result<Box<dyn Driver>, DriverError> {
    match kind {
        DriverKind::Sim => Ok(Box::new(sim::SimDriver::new(sim, home))),
        DriverKind::Motorcortex => {
            let cfg = mcx.ok_or_else(|| {
                DriverError::NotAvailable(
                    "driver motorcortex needs --config FILE with a [motorcortex] section".into(),
                )
            })?;
            let d = motorcortex::MotorcortexDriver::connect(cfg.clone(), sim.limits)?;
            Ok(Box::new(d))
        }
    }
}
