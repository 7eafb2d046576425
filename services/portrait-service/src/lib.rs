//! GeminiPainter portrait-job service: photo → face → sketch → ordered strokes → robot.
//!
//! # Layout
//! - [`pipeline`]: the image stages, each behind a small trait, usable offline (`plan`).
//! - `api`, `store`, `workers`, `fleet`: the service (`serve`).

pub mod cli;
pub mod offline;
pub mod pipeline;
