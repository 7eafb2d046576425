//! The motion planner: canvas strokes (mm) → validated, sampled joint trajectory.
//!
//! [`MotionPlanner`] is built once per arm and board from a plain [`MotionConfig`] and is
//! immutable afterwards. The work is split by concern:
//! - `config`: the settings, per-drawing pen overrides and the built-in board;
//! - `orientation`: the fixed tool orientation and IK branch every drawing runs on;
//! - `input`: range checks of a plan before planning;
//! - `budget`: duration and sample bounds of one plan call, and its cancellation;
//! - `planning`: the path (`planning::path`), its timing and sampling ([`MotionPlanner::plan`]);
//! - `lifts`: exact pen lifts for the executor's controlled stops;
//! - `error`: [`MotionError`] and the conversions into it.
//!
//! Branch policy: each grid point is solved on the planner's branch with joints wrapped nearest
//! the previous point, so no stroke can switch branch; a joint step above 0.5 rad between
//! neighbouring grid points (a flip through a singularity) is refused as
//! `Singularity { kind: BranchSwitch }`. A trajectory starts and ends at rest above the plan's
//! `home_mm` (its first row is that pose), except the two parts of a drawing planned ahead of
//! the arm, which meet at rest at the top of one hop ([`MotionPlanner::plan_head`]).

mod bound;
mod budget;
mod config;
mod error;
mod input;
mod lifts;
mod orientation;
mod planning;

pub use budget::{PlanBudget, PlanLimits};
pub use config::{InvalidSetting, MotionConfig, PenOverrides, RobotModel, default_board};
pub use error::{MotionError, SingularityKind};
pub use lifts::LiftError;
pub use planning::Hover;

use nalgebra::{Matrix3, Vector3};

use crate::calibration::{Board, CalibrationError, TOOL_OFFSET_TOLERANCE_MM};
use crate::kinematics::{IkFailure, IkSolution, Pose, UrArm};
use crate::model::{BoardFrame, Contact, JOINTS, JointLimits, Joints, Phase};
use crate::safety::SafetyThresholds;
use crate::timing::TimingLimits;

/// Planning margins: the timing pass aims this far inside the limits the samples are checked
/// against, absorbing the discretisation of the path grid. With the spline's tangents taken
/// from the path itself, the samples' joint accelerations overshoot the timed grid's by at
/// most 0.3 % (`examples/margin_probe`: peaks at 0.9225 of the limit over 220 plans with 0.92,
/// at 0.9726 with 0.97; with tangents estimated from neighbouring grid points they reached
/// 0.988 with 0.92). A plan whose samples still break a limit is timed again once with
/// [`ACC_MARGIN_SAFE`] before it is refused, so the tighter margin costs a rare second timing
/// pass, never a drawing.
const VEL_MARGIN: f64 = 0.95;
const ACC_MARGIN: f64 = 0.97;
const ACC_MARGIN_SAFE: f64 = 0.85;
const SPEED_MARGIN: f64 = 0.98;

/// Plans drawings for one arm and board. Immutable after construction: `Send + Sync`.
#[derive(Debug, Clone)]
pub struct MotionPlanner {
    model: RobotModel,
    arm: UrArm,
    board: Board,
    calibrated: bool,
    source: String,
    limits: JointLimits,
    timing: TimingLimits,
    /// The same with [`ACC_MARGIN_SAFE`], for a plan whose samples break a limit.
    timing_safe: TimingLimits,
    thresholds: SafetyThresholds,
    /// Flange orientation held through the whole drawing (tool z = board normal).
    flange_rot: Matrix3<f64>,
    /// DH-6 orientation matching `flange_rot`.
    dh_rot: Matrix3<f64>,
    branch: u8,
    coverage: (usize, usize),
    home_q: Joints,
    dt: f64,
    tool_speed: f64,
    approach_speed: f64,
    blend_mm: f64,
    blend_tol_mm: f64,
    hop_mm: f64,
    /// The pen's best acceleration on the board (for the acceleration-aware bound).
    pen_accel: bound::PenAccel,
}

impl MotionPlanner {
    /// Builds the planner for one arm and board: loads (or fits the default) board, picks the
    /// drawing orientation and branch, and the rest pose.
    pub fn new(args: &MotionConfig) -> Result<Self, MotionError> {
        args.validate()?;
        let arm = args.robot_model.arm(args.tool_offset_mm * 1e-3);
        let shoulder = Vector3::new(0.0, 0.0, arm.dh.d1);
        let (board, calibrated, source) = match &args.calibration {
            Some(path) => (Board::load(path, shoulder)?, true, path.display().to_string()),
            None => (
                Board::fit(&default_board(args.robot_model), shoulder)?,
                false,
                format!("built-in default board ({})", args.robot_model.name()),
            ),
        };
        if let Some(taught_mm) = board.taught_tool_offset_mm
            && (taught_mm - args.tool_offset_mm).abs() > TOOL_OFFSET_TOLERANCE_MM
        {
            let running_mm = args.tool_offset_mm;
            return Err(CalibrationError::ToolOffset { taught_mm, running_mm }.into());
        }
        let sc = args.limit_scale;
        let limits = JointLimits {
            position_min: arm.limits.position_min,
            position_max: arm.limits.position_max,
            velocity: arm.limits.velocity.map(|v| v * sc),
            acceleration: arm.limits.acceleration.map(|a| a * sc),
            tool_speed_mm_s: args.tool_speed_mm_s,
        };
        let timing = TimingLimits {
            velocity: limits.velocity.map(|v| v * VEL_MARGIN),
            acceleration: limits.acceleration.map(|a| a * ACC_MARGIN),
            speed: args.tool_speed_mm_s * 1e-3 * SPEED_MARGIN,
            tool_accel: args.tool_accel_mm_s2 * 1e-3,
        };
        let mut planner = MotionPlanner {
            model: args.robot_model,
            arm,
            board,
            calibrated,
            source,
            limits,
            timing_safe: TimingLimits {
                acceleration: limits.acceleration.map(|a| a * ACC_MARGIN_SAFE),
                ..timing
            },
            timing,
            thresholds: SafetyThresholds::default(),
            flange_rot: Matrix3::identity(),
            dh_rot: Matrix3::identity(),
            branch: 0,
            coverage: (0, 0),
            home_q: [0.0; JOINTS],
            dt: 1.0 / args.controller_hz,
            tool_speed: args.tool_speed_mm_s * 1e-3,
            approach_speed: args.approach_speed_mm_s.min(args.tool_speed_mm_s) * 1e-3,
            blend_mm: args.blend_mm,
            blend_tol_mm: args.blend_tolerance_mm,
            hop_mm: args.hop_mm,
            pen_accel: bound::PenAccel { plane: 0.0, normal: 0.0 },
        };
        let o =
            orientation::choose(&planner.arm, &planner.board, &planner.limits, planner.thresholds)?;
        planner.flange_rot = o.flange_rot;
        planner.dh_rot = o.dh_rot;
        planner.branch = o.branch;
        planner.coverage = o.coverage;
        // Canvas (0, 0) is the rest point; a board whose corner is out of reach rests above its
        // centre instead (always reachable once an orientation was chosen).
        planner.home_q = match planner.home_joints_at([0.0, 0.0]) {
            Ok(q) => q,
            Err(_) => {
                let [w, h] = planner.canvas_mm();
                planner.home_joints_at([w / 2.0, h / 2.0])?
            }
        };
        planner.pen_accel = planner.pen_accel();
        tracing::info!(
            model = planner.model_name(),
            pen_accel_plane = planner.pen_accel.plane,
            pen_accel_normal = planner.pen_accel.normal,
            calibrated,
            source = %planner.source,
            branch = planner.branch,
            "motion planner ready"
        );
        Ok(planner)
    }

    pub fn model_name(&self) -> &str {
        self.model.name()
    }

    pub fn canvas_mm(&self) -> [f64; 2] {
        [self.board.width_mm, self.board.height_mm]
    }

    /// False when the built-in default board is in use.
    pub fn calibrated(&self) -> bool {
        self.calibrated
    }

    pub fn calibration_source(&self) -> String {
        self.source.clone()
    }

    /// Joint limits in force (velocity and acceleration already scaled by the configured limit scale).
    pub fn limits(&self) -> &JointLimits {
        &self.limits
    }

    /// The rest pose: pen lifted above canvas (0, 0) (above the centre if (0, 0) is out of reach).
    pub fn home_joints(&self) -> Joints {
        self.home_q
    }

    /// The rest pose above any canvas point (what a plan with that `home_mm` starts and ends at).
    pub fn home_joints_at(&self, home_mm: [f64; 2]) -> Result<Joints, MotionError> {
        let p = self.board.point(home_mm, -self.board.lift_mm);
        let q_ref = if self.home_q == [0.0; JOINTS] { self.neutral() } else { self.home_q };
        self.solve(&p, &q_ref).map(|s| s.q).map_err(|e| self.ik_error(e, &p, 0, 0, Phase::Home))
    }

    pub fn board(&self) -> &Board {
        &self.board
    }

    pub fn arm(&self) -> &UrArm {
        &self.arm
    }

    pub fn board_frame(&self) -> BoardFrame {
        BoardFrame { origin: self.board.origin.into(), normal: self.board.normal.into() }
    }

    pub fn dt_s(&self) -> f64 {
        self.dt
    }

    pub fn thresholds(&self) -> &SafetyThresholds {
        &self.thresholds
    }

    /// The IK branch and flange orientation used for every drawing.
    pub fn branch(&self) -> u8 {
        self.branch
    }

    /// (safe, total) probe points of the canvas (corners, edge midpoints, centre; at press
    /// depth and lift height) at planner construction.
    pub fn canvas_coverage(&self) -> (usize, usize) {
        self.coverage
    }

    pub fn flange_rotation(&self) -> Matrix3<f64> {
        self.flange_rot
    }

    /// FK → tip projected on the board (canvas mm) and its depth into the board (mm).
    pub fn contact(&self, q: &Joints) -> Contact {
        let (canvas_mm, depth_mm) = self.board.locate(&self.arm.fk_tip(q));
        Contact { canvas_mm, depth_mm }
    }

    /// Pen-tip position in the base frame (m).
    pub fn fk_tip(&self, q: &Joints) -> [f64; 3] {
        self.arm.fk_tip(q).into()
    }

    fn neutral(&self) -> Joints {
        [0.0; JOINTS]
    }

    #[inline]
    fn dh_target(&self, tip: &Vector3<f64>) -> Pose {
        let z: Vector3<f64> = self.flange_rot.column(2).into();
        Pose { rot: self.dh_rot, pos: tip - z * self.arm.tool_m }
    }

    #[inline]
    fn solve(&self, tip: &Vector3<f64>, q_ref: &Joints) -> Result<IkSolution, IkFailure> {
        self.arm.ik_branch(&self.dh_target(tip), self.branch, q_ref)
    }

    /// dq/ds at joints `q` when the pen tip moves along the unit tangent `t` with the tool's
    /// orientation held: J⁻¹ · (t, 0). The timing pass's Hermite spline takes these as its
    /// tangents: estimated from neighbouring grid points instead, they mix the curvature of an
    /// arc into the line after it, and the spline's second derivative overshoots both.
    fn joint_tangent(&self, q: &Joints, t: &Vector3<f64>) -> Joints {
        let v = nalgebra::Vector6::new(t.x, t.y, t.z, 0.0, 0.0, 0.0);
        self.arm.jacobian(q).lu().solve(&v).map_or([0.0; JOINTS], |m| std::array::from_fn(|j| m[j]))
    }

    /// [`Self::solve`] without the FK check, for the stop-and-go estimate.
    #[inline]
    fn solve_estimate(&self, tip: &Vector3<f64>, q_ref: &Joints) -> Result<IkSolution, IkFailure> {
        self.arm.ik_branch_unverified(&self.dh_target(tip), self.branch, q_ref)
    }
}
