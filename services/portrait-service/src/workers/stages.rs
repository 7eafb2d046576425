//! The pipeline as the service sees it: three swappable stages behind small traits.
//!
//! The service only needs "photo → face crop", "face crop → sketch" and "sketch → plan"; the
//! real implementations (OpenCV Haar, Gemini/local, strokes planner) live in
//! [`crate::pipeline`] and are wired in [`super::pipeline`], tests may plug their own.

use std::sync::Arc;

use image::GrayImage;

/// Why an upload is refused: an HTTP status, a stable code and a message for the visitor.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("{code}: {message}")]
pub struct Rejection {
    pub status: u16,
    pub code: String,
    pub message: String,
}

impl Rejection {
    pub fn new(status: u16, code: &str, message: impl Into<String>) -> Self {
        Rejection { status, code: code.to_string(), message: message.into() }
    }
}

/// A stage failing on a job that was accepted.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("{code}: {message}")]
pub struct StageError {
    pub code: String,
    pub message: String,
}

impl StageError {
    pub fn new(code: &str, message: impl Into<String>) -> Self {
        StageError { code: code.to_string(), message: message.into() }
    }
}

/// What the face stage found in an upload.
#[derive(Debug, Clone)]
pub struct FaceFound {
    /// The margin crop the sketch is drawn from.
    pub crop: GrayImage,
    /// MIME type of the uploaded photo (`image/jpeg`, …).
    pub content_type: String,
}

/// Photo bytes → face crop. Blocking (OpenCV): called inside `spawn_blocking`.
pub trait FaceStage: Send + Sync {
    /// The MIME type when the bytes look like a supported image, else why not (415).
    fn sniff(&self, bytes: &[u8]) -> Result<String, Rejection>;
    fn detect(&self, bytes: &[u8]) -> Result<FaceFound, Rejection>;
}

/// A generated sketch.
#[derive(Debug, Clone)]
pub struct SketchOut {
    pub image: GrayImage,
    pub backend: String,
    pub fallback_reason: Option<String>,
}

/// Face crop → line sketch. Async: the remote generator takes seconds.
#[async_trait::async_trait]
pub trait SketchStage: Send + Sync {
    async fn sketch(&self, face: &GrayImage) -> Result<SketchOut, StageError>;
}

/// A canvas plan ready for a robot.
#[derive(Debug, Clone)]
pub struct PlanOut {
    pub plan: painter_proto::plan::CanvasPlan,
    pub svg: String,
    pub strokes_ms: f64,
    pub planning_ms: f64,
}

/// Sketch → ordered strokes on the canvas. Blocking (CPU): run on the bounded planning pool.
pub trait PlanStage: Send + Sync {
    fn plan(&self, sketch: &GrayImage) -> Result<PlanOut, StageError>;
}

/// The three stages the workers run.
#[derive(Clone)]
pub struct Stages {
    pub face: Arc<dyn FaceStage>,
    pub sketch: Arc<dyn SketchStage>,
    pub plan: Arc<dyn PlanStage>,
    /// Gemini's call counters when Gemini is in use (exported on `/metrics`).
    pub gemini: Option<Arc<crate::pipeline::sketch::GeminiStats>>,
}

impl std::fmt::Debug for Stages {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str("Stages")
    }
}
