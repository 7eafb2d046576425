//! GeminiPainter portrait-job service: photo → face → sketch → ordered strokes → robot.
//!
//! # Layout (bottom first; see `docs/architecture.md` and `layers.toml`)
//! - `model`, `config`: job states, artifact kinds, error codes, the clock; the configuration.
//! - [`store`] (SQLite jobs, leases, events), [`fleet`] (robot agents), [`pipeline`] (the image
//!   stages, usable offline), `openapi`.
//! - [`stages`] (the pipeline as the service runs it), `metrics`.
//! - use cases: [`jobs`] (submit, cancel), [`robots`] (register), [`offline`] (`plan`).
//! - `api` (REST, axum; reached through [`App::router`]) and [`workers`] (sketch/plan loop, dispatcher, recovery), beside
//!   each other.
//! - [`App`] and [`Service`]: the composition root; `cli`: the command line.

mod api;
mod app;
mod cli;
pub mod config;
pub mod fleet;
pub mod jobs;
mod metrics;
mod model;
pub mod offline;
mod openapi;
pub mod pipeline;
pub mod robots;
pub mod stages;
pub mod store;
pub mod workers;

pub use app::{App, Service};
pub use cli::main;
pub use config::Config;
pub use metrics::Metrics;
pub use model::{ArtifactKind, Attempt, ErrorCode, JobState, SketchBackendChoice, now_ms, rfc3339};
