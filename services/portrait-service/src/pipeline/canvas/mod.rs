//! Fitting the sketch onto the robot's canvas (millimetres, origin top-left, y down) and
//! the planning orchestrator ([`plan_from_sketch`]) that turns a sketch into a plan.

mod plan;

pub use plan::{PlanConfig, PlanError, PlannedSketch, plan_from_sketch};

use crate::pipeline::{Point, Polyline};
use painter_proto::plan::{Canvas, PlanStats, SketchFrame};

#[derive(Debug, Clone, Copy, PartialEq)]
pub struct CanvasConfig {
    pub width_mm: f64,
    pub height_mm: f64,
    /// Kept blank on every side.
    pub margin_mm: f64,
    /// Where the pen rests before drawing (the ordering starts here).
    pub home_mm: Point,
}

impl Default for CanvasConfig {
    fn default() -> Self {
        // A4 portrait.
        CanvasConfig { width_mm: 210.0, height_mm: 297.0, margin_mm: 15.0, home_mm: [0.0, 0.0] }
    }
}

impl CanvasConfig {
    pub fn canvas(&self) -> Canvas {
        Canvas { width_mm: self.width_mm, height_mm: self.height_mm }
    }

    /// Why this canvas cannot hold a drawing, if it cannot.
    pub fn validate(&self) -> Result<(), String> {
        let all = [self.width_mm, self.height_mm, self.margin_mm, self.home_mm[0], self.home_mm[1]];
        if all.iter().any(|v| !v.is_finite()) {
            return Err("canvas dimensions must be finite numbers".into());
        }
        if self.width_mm <= 0.0 || self.height_mm <= 0.0 {
            return Err(format!(
                "canvas must have a positive size, got {} × {} mm",
                self.width_mm, self.height_mm
            ));
        }
        if self.margin_mm < 0.0 || 2.0 * self.margin_mm >= self.width_mm.min(self.height_mm) {
            return Err(format!(
                "margin {} mm leaves no drawing area on a {} × {} mm canvas",
                self.margin_mm, self.width_mm, self.height_mm
            ));
        }
        Ok(())
    }
}

/// Uniform scale that fits a `width_px × height_px` sketch inside the margins, centred.
/// Panics only on an invalid canvas (check [`CanvasConfig::validate`]) or an empty sketch.
pub fn fit(width_px: u32, height_px: u32, cfg: &CanvasConfig) -> SketchFrame {
    assert!(width_px > 0 && height_px > 0, "empty sketch");
    let (aw, ah) = (cfg.width_mm - 2.0 * cfg.margin_mm, cfg.height_mm - 2.0 * cfg.margin_mm);
    let s = (aw / f64::from(width_px)).min(ah / f64::from(height_px));
    SketchFrame {
        width_px,
        height_px,
        mm_per_px: s,
        offset_mm: [
            cfg.margin_mm + 0.5 * (aw - s * f64::from(width_px)),
            cfg.margin_mm + 0.5 * (ah - s * f64::from(height_px)),
        ],
    }
}

/// Sketch pixels → canvas millimetres.
pub fn to_mm(frame: &SketchFrame, strokes: &[Polyline]) -> Vec<Polyline> {
    let (s, o) = (frame.mm_per_px, frame.offset_mm);
    strokes.iter().map(|p| p.iter().map(|q| [o[0] + s * q[0], o[1] + s * q[1]]).collect()).collect()
}

/// Total length of the polylines.
pub fn pen_down(strokes: &[Polyline]) -> f64 {
    strokes.iter().map(|p| crate::pipeline::strokes::geom::length(p)).sum()
}

/// Plan statistics from ordered strokes (all in mm).
pub fn stats(ordered: &crate::pipeline::order::Ordered) -> PlanStats {
    PlanStats {
        strokes: ordered.strokes.len(),
        pen_lifts: ordered.pen_lifts,
        pen_down_mm: pen_down(&ordered.strokes),
        pen_up_mm: ordered.pen_up,
        pen_up_mm_greedy: ordered.pen_up_greedy,
        pen_up_mm_input: ordered.pen_up_input,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn wide_sketch_is_limited_by_width_and_centred_vertically() {
        let f = fit(1000, 500, &CanvasConfig::default());
        assert!((f.mm_per_px - 0.18).abs() < 1e-12);
        assert!((f.offset_mm[0] - 15.0).abs() < 1e-12);
        assert!((f.offset_mm[1] - (297.0 - 90.0) / 2.0).abs() < 1e-12);
    }

    #[test]
    fn invalid_canvases_are_refused() {
        let bad = CanvasConfig { margin_mm: 120.0, ..CanvasConfig::default() };
        assert!(bad.validate().is_err());
        let bad = CanvasConfig { width_mm: f64::NAN, ..CanvasConfig::default() };
        assert!(bad.validate().is_err());
        assert!(CanvasConfig::default().validate().is_ok());
    }
}
