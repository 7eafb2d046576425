//! The planning orchestrator: sketch → strokes → canvas mm → order → plan + SVG preview.
//! CPU-bound and synchronous; the service runs it in `spawn_blocking`.

use super::{CanvasConfig, fit, stats, to_mm};
use crate::model::ErrorCode;
use crate::pipeline::order::{OrderConfig, order_strokes};
use crate::pipeline::strokes::{StrokeConfig, StrokeError, try_extract_strokes};
use crate::pipeline::svg::plan_svg;
use painter_proto::plan::CanvasPlan;
use std::time::Instant;

#[derive(Debug, Clone, PartialEq)]
pub struct PlanConfig {
    pub strokes: StrokeConfig,
    /// Ordering runs in canvas millimetres, so `join_tolerance` is in mm.
    pub order: OrderConfig,
    pub canvas: CanvasConfig,
}

impl Default for PlanConfig {
    fn default() -> Self {
        PlanConfig {
            strokes: StrokeConfig::default(),
            order: OrderConfig {
                // Gaps this small vanish under a marker tip; drawing through them saves a lift.
                join_tolerance: Some(0.3),
                ..OrderConfig::default()
            },
            canvas: CanvasConfig::default(),
        }
    }
}

#[derive(Debug, Clone)]
pub struct PlannedSketch {
    pub plan: CanvasPlan,
    pub svg: String,
    /// Stroke extraction wall time.
    pub strokes_ms: f64,
    /// Canvas fit + ordering + SVG wall time.
    pub planning_ms: f64,
}

#[derive(Debug, thiserror::Error)]
pub enum PlanError {
    #[error("the sketch has no drawable lines")]
    EmptySketch,
    #[error("invalid canvas: {0}")]
    InvalidCanvas(String),
    #[error("stroke extraction failed: {0}")]
    Strokes(#[from] StrokeError),
}

impl PlanError {
    /// Stable machine-readable code (job `error.code`).
    pub fn code(&self) -> &'static str {
        self.error_code().as_str()
    }

    /// The code as the typed [`ErrorCode`].
    pub fn error_code(&self) -> ErrorCode {
        match self {
            PlanError::EmptySketch => ErrorCode::EmptySketch,
            PlanError::InvalidCanvas(_) => ErrorCode::InvalidCanvas,
            PlanError::Strokes(_) => ErrorCode::StrokesFailed,
        }
    }
}

/// Sketch (dark lines on white) → canvas plan in mm, ordered for minimal pen-up travel.
pub fn plan_from_sketch(
    sketch: &image::GrayImage,
    cfg: &PlanConfig,
) -> Result<PlannedSketch, PlanError> {
    cfg.canvas.validate().map_err(PlanError::InvalidCanvas)?;
    if sketch.width() == 0 || sketch.height() == 0 {
        return Err(PlanError::EmptySketch);
    }
    let t0 = Instant::now();
    let strokes = try_extract_strokes(sketch, &cfg.strokes)?;
    let strokes_ms = t0.elapsed().as_secs_f64() * 1e3;
    if strokes.is_empty() {
        return Err(PlanError::EmptySketch);
    }
    let t1 = Instant::now();
    let frame = fit(sketch.width(), sketch.height(), &cfg.canvas);
    let mm = to_mm(&frame, &strokes);
    let ordered = order_strokes(mm, cfg.canvas.home_mm, &cfg.order);
    let plan = CanvasPlan {
        canvas: cfg.canvas.canvas(),
        home_mm: cfg.canvas.home_mm,
        sketch: frame,
        stats: stats(&ordered),
        strokes: ordered.strokes,
    };
    let svg = plan_svg(&plan);
    let planning_ms = t1.elapsed().as_secs_f64() * 1e3;
    tracing::info!(
        strokes = plan.stats.strokes,
        pen_up_mm = plan.stats.pen_up_mm,
        pen_up_mm_greedy = plan.stats.pen_up_mm_greedy,
        pen_down_mm = plan.stats.pen_down_mm,
        strokes_ms,
        planning_ms,
        "planned sketch"
    );
    Ok(PlannedSketch { plan, svg, strokes_ms, planning_ms })
}
