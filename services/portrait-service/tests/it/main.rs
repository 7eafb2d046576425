//! The portrait-service integration tests, one binary (one link against OpenCV and tonic):
//! each module is one area, `support` holds what they share.

mod api;
mod dispatch;
mod face;
mod gemini;
mod hardening;
mod hostile;
mod models;
mod order;
/// Ignored unless asked for (`--ignored`): exports the LKH comparison instance.
mod order_lkh;
mod plan;
mod portrait;
mod props;
mod sketch;
mod store;
mod strokes;
mod support;
