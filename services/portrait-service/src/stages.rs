//! The pipeline as the service runs it: three swappable stages and the errors they return.
//!
//! The service only needs "photo → face crop", "face crop → sketch" and "sketch → plan"; the
//! real implementations (OpenCV Haar, Gemini/local, the strokes planner) live in
//! [`crate::pipeline`] and are put together by [`real_stages`]; tests may plug their own.
//! Each stage has one adapter at most: the face stage is the pipeline's [`FaceDetector`] with
//! the decode limits (and [`Stages::sniff`]/[`Stages::find_face`] turn its errors into a
//! [`Rejection`]), the sketch stage *is* a [`SketchBackend`], the plan stage returns the
//! planner's own [`PlannedSketch`].

use std::sync::Arc;

use anyhow::Context;
use image::GrayImage;

use crate::config::Config;
use crate::model::ErrorCode;
use crate::pipeline::canvas::{PlanConfig, PlannedSketch, plan_from_sketch};
use crate::pipeline::decode::{DecodeLimits, ImageError, decode_image, sniff_image};
use crate::pipeline::face::{FaceConfig, FaceDetector, FaceError, HaarFaceDetector, detect_face};
use crate::pipeline::sketch::{
    GeminiStats, LocalSketchConfig, SketchBackend, sketch_backend_from_env,
};

/// Why an upload is refused. The API turns it into a status through its [`ErrorCode`].
#[derive(Debug, thiserror::Error)]
pub enum Rejection {
    /// The bytes are not an image we decode, or too large, or corrupt.
    #[error(transparent)]
    Image(ImageError),
    /// Decoded, but no usable face (or the detector failed).
    #[error(transparent)]
    Face(FaceError),
    /// Our side failed (encoding the crop, a task panicked).
    #[error("{0}")]
    Internal(String),
}

impl Rejection {
    pub fn code(&self) -> ErrorCode {
        match self {
            Rejection::Image(e) => e.error_code(),
            Rejection::Face(e) => e.error_code(),
            Rejection::Internal(_) => ErrorCode::Internal,
        }
    }
}

/// A stage failing on a job that was accepted: the job fails with this code and message.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("{code}: {message}")]
pub struct StageError {
    pub code: ErrorCode,
    pub message: String,
}

impl StageError {
    pub fn new(code: ErrorCode, message: impl Into<String>) -> Self {
        StageError { code, message: message.into() }
    }

    pub fn internal(e: impl std::fmt::Display) -> Self {
        StageError::new(ErrorCode::Internal, e.to_string())
    }
}

/// Sketch → ordered strokes on the canvas. Blocking (CPU): run on the bounded planning pool.
pub trait PlanStage: Send + Sync {
    fn plan(&self, sketch: &GrayImage) -> Result<PlannedSketch, StageError>;
}

/// The three stages the workers run.
#[derive(Clone)]
pub struct Stages {
    /// Finds the face in a decoded photo. Blocking (OpenCV): called inside `spawn_blocking`.
    pub face: Arc<dyn FaceDetector>,
    /// What an upload may be (bytes, pixels) before it is decoded.
    pub limits: DecodeLimits,
    pub sketch: Arc<dyn SketchBackend>,
    pub plan: Arc<dyn PlanStage>,
    /// Gemini's call counters when Gemini is in use (exported on `/metrics`).
    pub gemini: Option<Arc<GeminiStats>>,
}

impl std::fmt::Debug for Stages {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Stages").field("sketch", &self.sketch.name()).finish_non_exhaustive()
    }
}

impl Stages {
    /// The MIME type when the bytes look like a supported image, else why not.
    pub fn sniff(&self, bytes: &[u8]) -> Result<&'static str, Rejection> {
        if let Some(mime) = sniff_image(bytes) {
            return Ok(mime);
        }
        // Not a format we decode: the decoder names what it is (HEIC, GIF, …) for the message.
        Err(Rejection::Image(
            decode_image(bytes, &self.limits).err().unwrap_or(ImageError::NotAnImage),
        ))
    }

    /// Decodes the (EXIF-oriented) photo and finds its face: the margin crop the sketch is
    /// drawn from. Blocking.
    pub fn find_face(&self, bytes: &[u8]) -> Result<GrayImage, Rejection> {
        let face = detect_face(bytes, &self.limits, self.face.as_ref()).map_err(|e| match e {
            FaceError::Image(img) => Rejection::Image(img),
            other => Rejection::Face(other),
        })?;
        Ok(face.crop)
    }
}

/// Strokes → order → canvas fit, with the planner's defaults.
pub struct PlannerStage(pub PlanConfig);

impl PlanStage for PlannerStage {
    fn plan(&self, sketch: &GrayImage) -> Result<PlannedSketch, StageError> {
        plan_from_sketch(sketch, &self.0)
            .map_err(|e| StageError::new(e.error_code(), e.to_string()))
    }
}

/// Builds the production stages from the configuration.
pub fn real_stages(config: &Config) -> anyhow::Result<Stages> {
    let limits = DecodeLimits { max_bytes: config.max_upload_bytes, ..DecodeLimits::default() };
    let detector =
        HaarFaceDetector::new(FaceConfig::default()).context("loading the Haar face cascade")?;
    let setup = sketch_backend_from_env(config.sketch_backend, LocalSketchConfig::default())
        .context("setting up the sketch backend")?;
    tracing::info!(backend = setup.backend.name(), "sketch backend");
    let mut plan = PlanConfig::default();
    if let Some((w, h)) = config.canvas_mm {
        plan.canvas.width_mm = w;
        plan.canvas.height_mm = h;
    }
    plan.canvas.validate().map_err(|e| anyhow::anyhow!("invalid canvas: {e}"))?;
    Ok(Stages {
        face: Arc::new(detector),
        limits,
        sketch: setup.backend,
        plan: Arc::new(PlannerStage(plan)),
        gemini: setup.gemini_stats,
    })
}
