//! GeminiPainter portrait-job service: photo → face → sketch → ordered strokes → robot.
//!
//! # Layout
//! - [`pipeline`]: the image stages, each behind a small trait, usable offline (`plan`).
//! - [`store`]: the SQLite job store (leases, fencing, events, artifacts).
//! - [`api`]: the REST API (axum), [`workers`]: sketch/plan workers and the dispatcher,
//!   [`fleet`]: the robot agents (gRPC clients, health).

pub mod cli;
pub mod pipeline;
pub mod store;
