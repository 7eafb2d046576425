//! The canvas plan (`plan.json`): what the portrait-service produces and a robot draws.
//!
//! This is a **contract** read by scripts and by `robot-agent plan`; fields may be added,
//! never renamed. Unknown fields are ignored when reading so newer writers stay readable.

use serde::{Deserialize, Serialize};

/// A point in canvas millimetres: origin top-left, x right, y down.
pub type PointMm = [f64; 2];

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct CanvasPlan {
    pub canvas: Canvas,
    /// Where the pen rests before and after drawing.
    pub home_mm: PointMm,
    pub sketch: SketchFrame,
    /// Polylines in drawing order and direction.
    pub strokes: Vec<Vec<PointMm>>,
    pub stats: PlanStats,
}

#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Canvas {
    pub width_mm: f64,
    pub height_mm: f64,
}

/// How sketch pixels map to canvas millimetres: `mm = offset_mm + px * mm_per_px`.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct SketchFrame {
    pub width_px: u32,
    pub height_px: u32,
    pub mm_per_px: f64,
    pub offset_mm: PointMm,
}

#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
pub struct PlanStats {
    pub strokes: usize,
    /// Pen lifts between strokes (strokes − 1 for a non-empty plan, fewer after joining).
    pub pen_lifts: usize,
    pub pen_down_mm: f64,
    /// Pen-up travel from home through every stroke (final order).
    pub pen_up_mm: f64,
    /// Pen-up travel of greedy nearest neighbour with reversal alone.
    pub pen_up_mm_greedy: f64,
    /// Pen-up travel of the strokes in extraction order.
    pub pen_up_mm_input: f64,
}

impl CanvasPlan {
    pub fn from_json(text: &str) -> Result<Self, serde_json::Error> {
        serde_json::from_str(text)
    }
}
