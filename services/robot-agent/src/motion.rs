//! The motion planner's public face: canvas strokes (mm) → validated, sampled joint trajectory.
//!
//! INTERFACE CONTRACT between the motion stack and the server/drivers. The signatures
//! below are what the server and the sim driver rely on; the bodies are filled in by the
//! motion work (kinematics, calibration, tool path, time parameterisation, safety).

use serde::Serialize;

/// Number of joints of the supported (UR-type) arms.
pub const JOINTS: usize = 6;
pub type Joints = [f64; JOINTS];

/// Pen settings of one drawing; `None` means the planner's default.
#[derive(Debug, Clone, Copy, Default)]
pub struct PenOverrides {
    pub draw_speed_mm_s: Option<f64>,
    pub travel_speed_mm_s: Option<f64>,
    pub lift_mm: Option<f64>,
    pub press_mm: Option<f64>,
}

/// The board plane in the robot base frame (metres).
#[derive(Debug, Clone, Copy, Serialize)]
pub struct BoardFrame {
    pub origin: [f64; 3],
    pub normal: [f64; 3],
}

/// A sampled, time-parameterised joint trajectory at the controller rate.
#[derive(Debug, Clone)]
pub struct Trajectory {
    pub model: String,
    pub dt_s: f64,
    /// Joint positions (rad, the controller's convention), one row per sample.
    pub joints: Vec<Joints>,
    /// Pen-tip position in the base frame (m), one per sample.
    pub tcp: Vec<[f64; 3]>,
    /// Whether the pen is meant to touch the board at this sample.
    pub pen_down: Vec<bool>,
    /// For each stroke, the sample range `[start, end)` during which it is traced.
    pub stroke_spans: Vec<(usize, usize)>,
    pub duration_s: f64,
    /// Pen-down length / tool-speed cap + pen-up length / travel speed + lifts.
    pub lower_bound_s: f64,
    /// The same path stopping at every waypoint (no blending).
    pub stop_and_go_s: f64,
    pub board: BoardFrame,
    pub planning_ms: f64,
    pub ik_ms: f64,
}

/// Where the pen tip is relative to the board, for the sim's ink rendering.
#[derive(Debug, Clone, Copy)]
pub struct Contact {
    /// Tip projected onto the board, in canvas millimetres.
    pub canvas_mm: [f64; 2],
    /// How far the tip is pushed into the board along its normal (mm); ≤ 0 is in the air.
    pub depth_mm: f64,
}
