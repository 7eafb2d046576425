//! Sketch raster → stroke polylines (sketch pixel coordinates, x right, y down).
//!
//! - [`StrokeMode::Centerline`] (default): binarise, thin to a one-pixel skeleton
//!   ([`thin`]), trace the skeleton graph ([`graph`]), smooth, drop specks, RDP. A line
//!   of any width becomes one stroke along its middle.
//! - [`StrokeMode::Contour`]: the paper's Algorithm 1 (outline tracing), kept as the
//!   baseline it is measured against.

mod contour;
pub mod geom;
pub mod graph;
pub mod synth;
pub mod thin;

use crate::pipeline::Polyline;

#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum StrokeMode {
    #[default]
    Centerline,
    Contour,
}

impl std::str::FromStr for StrokeMode {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, Self::Err> {
        match s {
            "centerline" => Ok(StrokeMode::Centerline),
            "contour" => Ok(StrokeMode::Contour),
            other => Err(format!("unknown stroke mode {other:?} (expected centerline or contour)")),
        }
    }
}

#[derive(Debug, Clone, PartialEq)]
pub struct StrokeConfig {
    pub mode: StrokeMode,
    /// Pixels darker than this are ink.
    pub threshold: u8,
    /// RDP tolerance in sketch pixels.
    pub rdp_epsilon_px: f64,
    /// Strokes shorter than this (pen-down length) are specks and dropped.
    pub min_stroke_len_px: f64,
    /// Stroke ends closer than this that point at each other are joined (centreline).
    pub join_gap_px: f64,
    /// Branches ending at a junction shorter than `max(min_spur_px, spur_widths × line
    /// width)` are thinning artefacts and pruned (centreline).
    pub spur_widths: f64,
    pub min_spur_px: f64,
    /// Two branches continue through a junction when they turn by less than this.
    pub max_turn_deg: f64,
    /// [1 2 1] smoothing passes before RDP (centreline; 0 keeps pixel centres).
    pub smooth_passes: usize,
    /// Contour mode: outlines enclosing no more than this area are dropped (the paper's A_min).
    pub min_area_px: f64,
}

impl Default for StrokeConfig {
    fn default() -> Self {
        StrokeConfig {
            mode: StrokeMode::Centerline,
            threshold: 128,
            rdp_epsilon_px: 0.7,
            min_stroke_len_px: 4.0,
            join_gap_px: 4.0,
            spur_widths: 1.5,
            min_spur_px: 3.0,
            max_turn_deg: 45.0,
            smooth_passes: 3,
            min_area_px: 4.0,
        }
    }
}

#[derive(Debug, thiserror::Error)]
pub enum StrokeError {
    #[error("opencv: {0}")]
    OpenCv(#[from] opencv::Error),
}

/// Extracts strokes; on an OpenCV failure (contour mode only) logs it and returns none.
pub fn extract_strokes(sketch: &image::GrayImage, cfg: &StrokeConfig) -> Vec<Polyline> {
    match try_extract_strokes(sketch, cfg) {
        Ok(s) => s,
        Err(e) => {
            tracing::error!(error = %e, "stroke extraction failed");
            Vec::new()
        }
    }
}

pub fn try_extract_strokes(
    sketch: &image::GrayImage,
    cfg: &StrokeConfig,
) -> Result<Vec<Polyline>, StrokeError> {
    if sketch.width() == 0 || sketch.height() == 0 {
        return Ok(Vec::new());
    }
    match cfg.mode {
        StrokeMode::Contour => {
            contour::contours(sketch, cfg.threshold, cfg.min_area_px, cfg.rdp_epsilon_px)
        }
        StrokeMode::Centerline => Ok(centerline(sketch, cfg)),
    }
}

fn centerline(sketch: &image::GrayImage, cfg: &StrokeConfig) -> Vec<Polyline> {
    let mut img = thin::Padded::from_gray(sketch, cfg.threshold);
    let (ink, skeleton) = thin::thin(&mut img);
    if skeleton.is_empty() {
        return Vec::new();
    }
    // Ink area / skeleton length ≈ mean line width.
    let width = ink as f64 / skeleton.len() as f64;
    let gcfg = graph::GraphConfig {
        width,
        spur_widths: cfg.spur_widths,
        min_spur_px: cfg.min_spur_px,
        max_turn_deg: cfg.max_turn_deg,
        join_gap_px: cfg.join_gap_px,
    };
    let chains = graph::trace(&mut img, &skeleton, &gcfg);
    let mut out = Vec::with_capacity(chains.len());
    for mut c in chains {
        if c.len() < 2 || geom::length(&c) < cfg.min_stroke_len_px {
            continue;
        }
        geom::smooth(&mut c, cfg.smooth_passes);
        let p = geom::rdp(&c, cfg.rdp_epsilon_px);
        // Smoothing shrinks tiny loops (junction knots) to near points: still specks.
        if geom::length(&p) >= cfg.min_stroke_len_px {
            out.push(p);
        }
    }
    out
}
