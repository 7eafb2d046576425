//! Shared model types of the agent: joints and their limits, the board frame, a sampled
//! trajectory and where the pen is. Everything else in the crate builds on these; this module
//! imports nothing from the crate.

use serde::Serialize;
use std::fmt;

/// Number of joints of the supported (UR-type) arms.
pub const JOINTS: usize = 6;
pub type Joints = [f64; JOINTS];

/// Joint and tool limits of an arm: what the planner plans within, the safety check enforces
/// and a controller checks the commanded motion against. Velocity and acceleration are already
/// scaled by the configured limit scale when a planner hands them out.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct JointLimits {
    pub position_min: Joints,
    pub position_max: Joints,
    /// rad/s
    pub velocity: Joints,
    /// rad/s²
    pub acceleration: Joints,
    /// Cap on the pen-tip speed (mm/s).
    pub tool_speed_mm_s: f64,
}

impl JointLimits {
    /// Generous limits (±2 turns, π rad/s, 2π rad/s², no tool-speed cap) for a simulated arm
    /// that is not told the planner's limits.
    pub fn wide() -> Self {
        JointLimits {
            position_min: [-2.0 * std::f64::consts::TAU; JOINTS],
            position_max: [2.0 * std::f64::consts::TAU; JOINTS],
            velocity: [std::f64::consts::PI; JOINTS],
            acceleration: [std::f64::consts::TAU; JOINTS],
            tool_speed_mm_s: f64::INFINITY,
        }
    }
}

/// The board plane in the robot base frame (metres).
#[derive(Debug, Clone, Copy, Serialize)]
pub struct BoardFrame {
    /// Board point of canvas (0, 0).
    pub origin: [f64; 3],
    /// Unit normal pointing into the board (the pen's pressing direction).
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
    /// For each stroke, the sample range `[start, end)` from the start of lowering onto it to
    /// the end of lifting off it.
    pub stroke_spans: Vec<(usize, usize)>,
    pub duration_s: f64,
    /// Pen-down length / draw speed + pen-up length / travel speed + lifts / approach speed,
    /// of the drawing as planned (hops between near strokes included).
    pub lower_bound_s: f64,
    /// The same bound with every move between strokes lifting fully (what it was before the
    /// planner hopped between near strokes).
    pub lower_bound_full_lift_s: f64,
    /// A lower bound that also respects the pen's best acceleration on the board: per stroke
    /// and per hop the least time of a pen so limited, under the same speed caps.
    pub accel_bound_s: f64,
    /// The raw drawing stopping at every polyline vertex (no blending, no simplification),
    /// timed by the same parameterisation under the same joint, tool and approach limits.
    pub stop_and_go_s: f64,
    pub board: BoardFrame,
    pub planning_ms: f64,
    pub ik_ms: f64,
    /// Time spent tracing strokes (s).
    pub pen_down_s: f64,
    /// Pen-down path length (mm) including blends.
    pub pen_down_mm: f64,
    /// Pen-up path length (mm): travel, lowering and lifting.
    pub pen_up_mm: f64,
    /// The IK branch (0..8) the whole drawing runs on.
    pub branch: u8,
    /// Largest and RMS distance (mm) of the pen-down samples, projected on the canvas, from
    /// the plan's polylines.
    pub deviation_max_mm: f64,
    pub deviation_rms_mm: f64,
}

/// Where the pen tip is relative to the board, for the sim's ink rendering.
#[derive(Debug, Clone, Copy)]
pub struct Contact {
    /// Tip projected onto the board, in canvas millimetres.
    pub canvas_mm: [f64; 2],
    /// How far the tip is pushed into the board along its normal (mm); ≤ 0 is in the air.
    pub depth_mm: f64,
}

/// What the arm was doing at the failing place.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
pub enum Phase {
    /// Travelling at lift height towards the stroke.
    Travel,
    /// Lowering onto the stroke's first point.
    Lower,
    /// Tracing the stroke.
    Trace,
    /// Lifting off the stroke's last point.
    Lift,
    /// Returning to the home point after the stroke (the last one).
    Return,
    /// The rest pose above the home point.
    Home,
}

impl fmt::Display for Phase {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(match self {
            Phase::Travel => "travelling to",
            Phase::Lower => "lowering onto",
            Phase::Trace => "tracing",
            Phase::Lift => "lifting off",
            Phase::Return => "returning home after",
            Phase::Home => "resting before",
        })
    }
}
