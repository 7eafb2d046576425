//! The agent as a network service: `painter.v1.RobotAgent` over gRPC, with health, reflection
//! and bearer auth.
//!
//! One agent drives one arm, so at most one drawing exists at a time:
//! - `config`: what a served agent is configured with;
//! - `arm`: ownership of the driver (a claim holds it, dropping the claim gives it back);
//! - `agent`: jobs, faults and finished drawings around the arm, and the executor thread;
//! - `pause`: a drawing paused with the pen up, held, and resumed after a pose check;
//! - `validation`: bounds and structure of every client input (plan sizes, duration estimate,
//!   job ids, free text);
//! - `status`: every refusal and its `Status` code, in one place;
//! - `service`: the tonic service;
//! - `conns`: how many TCP connections the agent holds (in all, per peer) and how long a new
//!   one may stay silent;
//! - `bootstrap`: building the agent from its configuration and serving it.

mod agent;
mod arm;
mod bootstrap;
mod config;
mod conns;
mod pause;
mod service;
mod status;
mod validation;

pub use agent::PlanningStats;
pub use bootstrap::{App, RunningAgent, serve, spawn};
pub use config::{
    PLAN_AHEAD_POINTS, PlanLimits, ServeConfig, SheetChange, SimOptions, head_strokes,
};
pub use conns::{ConnLimits, PeerNet};
pub use pause::PauseSettings;
pub use service::AgentService;

use crate::drivers::{DriverError, DriverKind};
use crate::motion::MotionError;

/// Why an agent cannot be built from its configuration.
#[derive(Debug, thiserror::Error)]
pub enum BuildError {
    #[error("setting up the motion planner")]
    Motion(#[source] MotionError),
    #[error("the simulated arm's speed must be a positive number, got {0}")]
    SimSpeed(f64),
    #[error("plan limit {0} must be a positive number")]
    Limits(&'static str),
    #[error(
        "refusing to serve on {addr} without a token: anyone on that network could drive the arm. \
         Set AGENT_TOKEN (or --token), listen on a loopback address, or pass --insecure-no-token"
    )]
    NoToken { addr: std::net::SocketAddr },
    #[error("starting the {kind} driver")]
    Driver {
        kind: DriverKind,
        #[source]
        source: DriverError,
    },
}

/// Why serving stopped with an error.
#[derive(Debug, thiserror::Error)]
pub enum ServeError {
    #[error(transparent)]
    Build(#[from] BuildError),
    #[error("binding the listener")]
    Bind(#[source] std::io::Error),
    #[error("building the reflection service")]
    Reflection(#[from] tonic_reflection::server::Error),
    #[error("gRPC server")]
    Transport(#[from] tonic::transport::Error),
    #[error("agent task panicked")]
    Task(#[from] tokio::task::JoinError),
}
