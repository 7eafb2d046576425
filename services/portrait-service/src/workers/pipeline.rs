//! The real stages: OpenCV Haar face detection, Gemini/local sketching, the strokes planner.

use std::sync::Arc;

use anyhow::Context;
use image::GrayImage;

use super::stages::{
    FaceFound, FaceStage, PlanOut, PlanStage, Rejection, SketchOut, SketchStage, StageError, Stages,
};
use crate::config::{Config, FaceDetectorChoice, SketchBackendChoice};
use crate::pipeline::canvas::{PlanConfig, plan_from_sketch};
use crate::pipeline::decode::{DecodeLimits, ImageError, decode_image, sniff_image};
use crate::pipeline::face::{
    DetectorChoice, FaceConfig, FaceDetector, FaceError, detect_face, face_detector,
};
use crate::pipeline::sketch::{
    BackendChoice, LocalSketchConfig, SketchBackend, sketch_backend_from_env,
};

/// HTTP status of an upload the image decoder refused.
fn image_status(e: &ImageError) -> u16 {
    match e {
        ImageError::NotAnImage | ImageError::Unsupported { .. } => 415,
        ImageError::TooLarge { .. } | ImageError::TooManyBytes { .. } => 413,
        ImageError::Corrupt(_) => 422,
    }
}

fn face_rejection(e: FaceError) -> Rejection {
    let status = match &e {
        FaceError::Image(img) => image_status(img),
        FaceError::NoFace | FaceError::FaceTooSmall { .. } => 422,
        FaceError::Cascade(_) | FaceError::Model(_) => 503,
        FaceError::Opencv(_) => 500,
    };
    Rejection::new(status, e.code(), e.to_string())
}

/// Face detector (learned or Haar) over the decoded, EXIF-oriented photo.
pub struct HaarStage {
    detector: Box<dyn FaceDetector>,
    limits: DecodeLimits,
}

impl FaceStage for HaarStage {
    fn sniff(&self, bytes: &[u8]) -> Result<String, Rejection> {
        if let Some(mime) = sniff_image(bytes) {
            return Ok(mime.to_string());
        }
        // Not a format we decode: the decoder names what it is (HEIC, GIF, …) for the message.
        let err = decode_image(bytes, &self.limits).err().unwrap_or(ImageError::NotAnImage);
        Err(Rejection::new(415, err.code(), err.to_string()))
    }

    fn detect(&self, bytes: &[u8]) -> Result<FaceFound, Rejection> {
        let mime = sniff_image(bytes).unwrap_or("application/octet-stream").to_string();
        let face =
            detect_face(bytes, &self.limits, self.detector.as_ref()).map_err(face_rejection)?;
        Ok(FaceFound { crop: face.crop, content_type: mime })
    }
}

/// Any [`SketchBackend`] (Gemini with local fallback, or local).
pub struct BackendStage(pub Arc<dyn SketchBackend>);

#[async_trait::async_trait]
impl SketchStage for BackendStage {
    async fn sketch(&self, face: &GrayImage) -> Result<SketchOut, StageError> {
        let s = self.0.sketch(face).await.map_err(|e| StageError::new(e.code(), e.to_string()))?;
        Ok(SketchOut { image: s.image, backend: s.backend, fallback_reason: s.fallback_reason })
    }
}

/// Strokes → order → canvas fit, with the strokes team's defaults.
pub struct PlannerStage(pub PlanConfig);

impl PlanStage for PlannerStage {
    fn plan(&self, sketch: &GrayImage) -> Result<PlanOut, StageError> {
        let p = plan_from_sketch(sketch, &self.0)
            .map_err(|e| StageError::new(e.code(), e.to_string()))?;
        Ok(PlanOut {
            plan: p.plan,
            svg: p.svg,
            strokes_ms: p.strokes_ms,
            planning_ms: p.planning_ms,
        })
    }
}

/// Builds the production stages from the configuration.
pub fn real_stages(config: &Config) -> anyhow::Result<Stages> {
    let limits = DecodeLimits { max_bytes: config.max_upload_bytes, ..DecodeLimits::default() };
    let choice = match config.face_detector {
        FaceDetectorChoice::Learned => DetectorChoice::Learned,
        FaceDetectorChoice::Haar => DetectorChoice::Haar,
    };
    let detector =
        face_detector(choice, FaceConfig::default()).context("loading the face detector")?;
    let choice = match config.sketch_backend {
        SketchBackendChoice::Auto => BackendChoice::Auto,
        SketchBackendChoice::Local => BackendChoice::Local,
        SketchBackendChoice::Gemini => BackendChoice::Gemini,
    };
    let setup = sketch_backend_from_env(choice, LocalSketchConfig::default())
        .context("setting up the sketch backend")?;
    tracing::info!(backend = setup.backend.name(), "sketch backend");
    let mut plan = PlanConfig::default();
    if let Some((w, h)) = config.canvas_mm {
        plan.canvas.width_mm = w;
        plan.canvas.height_mm = h;
    }
    plan.canvas.validate().map_err(|e| anyhow::anyhow!("invalid canvas: {e}"))?;
    Ok(Stages {
        face: Arc::new(HaarStage { detector, limits }),
        sketch: Arc::new(BackendStage(setup.backend)),
        plan: Arc::new(PlannerStage(plan)),
        gemini: setup.gemini_stats,
    })
}
