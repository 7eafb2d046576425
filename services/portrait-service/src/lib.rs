//! GeminiPainter portrait-job service: photo → face → sketch → ordered strokes → robot.
//!
//! # Layout
//! - [`pipeline`]: the image stages, each behind a small trait, usable offline (`plan`).
//! - [`store`]: the SQLite job store (leases, fencing, events, artifacts).
//! - [`api`]: the REST API (axum); [`workers`]: sketch/plan workers, dispatcher, recovery;
//!   [`fleet`]: the robot agents (gRPC clients, health); [`app`]: wiring and [`app::Service`].

pub mod api;
pub mod app;
pub mod cli;
pub mod config;
pub mod fleet;
pub mod metrics;
pub mod offline;
pub mod openapi;
pub mod pipeline;
pub mod store;
pub mod workers;

pub use api::app;
pub use app::{AppState, Service};
pub use config::Config;
