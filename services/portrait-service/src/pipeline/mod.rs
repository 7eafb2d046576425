//! The image pipeline: decode → face → sketch → strokes → order → canvas plan.
//!
//! Stages exchange plain `image::GrayImage`s and point lists so each can be replaced
//! (the paper asks for swappable perception, generation and planning) and so nothing
//! that is not `Send + Sync` (OpenCV `Mat`) crosses a stage boundary.

pub mod canvas;
pub mod decode;
pub mod dnn;
pub mod face;
pub mod jpeg;
pub mod landmarks;
pub mod order;
pub mod pattern;
pub mod segment;
pub mod sketch;
pub mod strokes;
pub mod svg;

/// A point in sketch pixels or canvas millimetres, depending on the stage.
pub type Point = [f64; 2];
/// An open or closed polyline (closed when first == last).
pub type Polyline = Vec<Point>;
