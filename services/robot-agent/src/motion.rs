//! The motion planner's public face: canvas strokes (mm) → validated, sampled joint trajectory.
//!
//! INTERFACE CONTRACT between the motion stack and the server/drivers: `MotionPlanner`,
//! `Trajectory`, `Contact`, `MotionError`. Pipeline of `plan`: canvas mm → board points
//! (calibration) → stroke-by-stroke tool path (travel at lift height, lower, trace with corner
//! blends, lift) → IK on one branch (fixed tool orientation along the board normal) →
//! singularity guards → time parameterisation (joint v/a, tool speed, Cartesian acceleration) →
//! sampling at the controller rate → final safety check of the samples. All or nothing.
//!
//! Branch policy: the pen axis is fixed along the board normal, which leaves one free rotation
//! about it. At construction the planner picks that rotation (10° steps) and one of the 8 IK
//! branches for the best worst-case margin (singularities, joint limits, Jacobian condition)
//! over probe points of the canvas, and keeps both for every drawing: each grid point is solved
//! on that branch with joints wrapped nearest the previous point, so no stroke can switch branch;
//! a joint step above 0.5 rad between neighbouring grid points (a flip through a singularity) is
//! refused as `Singularity { kind: BranchSwitch }`.
//!
//! A trajectory starts and ends at rest above the plan's `home_mm` (its first row is that pose).

use crate::calibration::{Board, CalibrationError};
use crate::config::{MotionArgs, RobotModel, default_board};
use crate::kinematics::{IkFailure, IkSolution, Pose, UrArm, joint_distance};
use crate::safety::{self, SafetyThresholds, Violation};
use crate::timing::{self, Profile, SplineData, TimingLimits};
use crate::toolpath::{self, BlendError, PathGrid};
use nalgebra::{Matrix3, Vector3};
use serde::Serialize;
use std::fmt;
use std::time::Instant;

pub use crate::kinematics::JointLimits;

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
    /// Pen-down length / draw speed + pen-up length / travel speed + lifts / approach speed.
    pub lower_bound_s: f64,
    /// The same path stopping at every waypoint (no blending), Cartesian limits only.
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

#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
pub enum SingularityKind {
    /// |sin θ5| small: J4 and J6 axes align.
    Wrist,
    /// |sin θ3| small: elbow stretched or folded.
    Elbow,
    /// Wrist centre near the J1 axis.
    Shoulder,
    /// Jacobian condition number above the threshold.
    Condition,
    /// The IK branch would switch (a joint jumps between neighbouring path points).
    BranchSwitch,
}

impl fmt::Display for SingularityKind {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(match self {
            SingularityKind::Wrist => "wrist singularity (|sin θ5|)",
            SingularityKind::Elbow => "elbow singularity (|sin θ3|)",
            SingularityKind::Shoulder => {
                "shoulder singularity (wrist-centre distance from the J1 axis beyond d4, m)"
            }
            SingularityKind::Condition => "Jacobian condition number",
            SingularityKind::BranchSwitch => {
                "IK branch switch (largest joint step between path points, rad)"
            }
        })
    }
}

/// Why a plan cannot be drawn. Stroke and point indices are 0-based; joints are 1-based (J1..J6).
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum MotionError {
    #[error("invalid plan: {}{reason}", locate(*stroke, *point))]
    InvalidPlan { stroke: Option<usize>, point: Option<usize>, reason: String },
    #[error("unreachable: {phase} stroke {stroke} point {point}: {reason}")]
    Unreachable { stroke: usize, point: usize, phase: Phase, reason: String },
    #[error(
        "joint limit: {phase} stroke {stroke} point {point}: J{joint} would be {value:.4} rad, outside [{min:.4}, {max:.4}]"
    )]
    JointLimit {
        stroke: usize,
        point: usize,
        phase: Phase,
        joint: usize,
        value: f64,
        min: f64,
        max: f64,
    },
    #[error(
        "{quantity} limit: {phase} stroke {stroke} at t = {time_s:.3} s: {what} is {value:.4}, limit {limit:.4}"
    )]
    VelocityLimit {
        stroke: usize,
        phase: Phase,
        /// "joint velocity", "joint acceleration" or "tool speed".
        quantity: &'static str,
        /// "J3" or "pen tip (mm/s)".
        what: String,
        value: f64,
        limit: f64,
        time_s: f64,
    },
    #[error(
        "singularity: {phase} stroke {stroke} point {point}: {kind} is {value:.4}, threshold {threshold:.4}"
    )]
    Singularity {
        stroke: usize,
        point: usize,
        phase: Phase,
        kind: SingularityKind,
        value: f64,
        threshold: f64,
    },
    #[error(
        "blend: stroke {stroke} point {point}: {rule} (radius {radius_mm:.4} mm, limit {limit_mm:.4} mm)"
    )]
    BlendOverlap { stroke: usize, point: usize, rule: String, radius_mm: f64, limit_mm: f64 },
    #[error("calibration: {0}")]
    Calibration(String),
    #[error("motion config: {0}")]
    Config(String),
}

fn locate(stroke: Option<usize>, point: Option<usize>) -> String {
    match (stroke, point) {
        (Some(s), Some(p)) => format!("stroke {s} point {p}: "),
        (Some(s), None) => format!("stroke {s}: "),
        _ => String::new(),
    }
}

impl MotionError {
    /// The plan itself is malformed (→ INVALID_ARGUMENT); other variants are OUT_OF_RANGE
    /// (Calibration/Config: FAILED_PRECONDITION).
    pub fn is_invalid_input(&self) -> bool {
        matches!(self, MotionError::InvalidPlan { .. })
    }

    /// The 0-based stroke the error is about, if any.
    pub fn stroke(&self) -> Option<usize> {
        match self {
            MotionError::InvalidPlan { stroke, .. } => *stroke,
            MotionError::Unreachable { stroke, .. }
            | MotionError::JointLimit { stroke, .. }
            | MotionError::VelocityLimit { stroke, .. }
            | MotionError::Singularity { stroke, .. }
            | MotionError::BlendOverlap { stroke, .. } => Some(*stroke),
            MotionError::Calibration(_) | MotionError::Config(_) => None,
        }
    }
}

impl From<CalibrationError> for MotionError {
    fn from(e: CalibrationError) -> Self {
        MotionError::Calibration(e.to_string().trim_start_matches("calibration: ").to_string())
    }
}

/// Grid spacing of pen-down, travel and approach paths (m).
const DS_TRACE: f64 = 0.004;
const DS_TRAVEL: f64 = 0.010;
/// Largest blend radius of pen-up corners (mm).
const AIR_BLEND_MM: f64 = 15.0;
/// Within this distance above the board the pen moves at the approach speed (mm).
const APPROACH_ZONE_MM: f64 = 6.0;
/// Planning margins: the timing pass aims this far inside the limits the samples are checked
/// against, absorbing the discretisation of the path grid.
const VEL_MARGIN: f64 = 0.95;
const ACC_MARGIN: f64 = 0.85;
const SPEED_MARGIN: f64 = 0.98;
/// Largest joint step (rad) allowed between neighbouring grid points before the motion is
/// treated as a branch switch.
const MAX_GRID_STEP_RAD: f64 = 0.5;
/// Points may lie this far outside the canvas (mm) before they are refused (rounding).
const CANVAS_SLACK_MM: f64 = 1e-6;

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
}

/// One timed piece of the path inside the planner's flat buffers.
#[derive(Debug, Clone, Copy)]
struct Piece {
    start: usize,
    end: usize, // exclusive
    phase: Phase,
    stroke: usize,
}

/// A pen-up polyline and the role of each of its segments.
struct AirMove {
    points: Vec<Vector3<f64>>,
    roles: Vec<Phase>,
}

/// Running totals of one `plan` call.
#[derive(Debug, Default)]
struct Estimates {
    lower_bound: f64,
    stop_and_go: f64,
    pen_down_m: f64,
    pen_up_m: f64,
    ik_s: f64,
}

/// Reusable scratch buffers of one `plan` call.
#[derive(Default)]
struct Buffers {
    s: Vec<f64>,
    p: Vec<Vector3<f64>>,
    /// dp/ds at each grid point (Hermite tangents of the tip path).
    pt: Vec<Vector3<f64>>,
    cap: Vec<f64>,
    kappa: Vec<f64>,
    source: Vec<u32>,
    q: Vec<Joints>,
    pieces: Vec<Piece>,
    grid: PathGrid,
    pts: Vec<Vector3<f64>>,
    idx: Vec<usize>,
    radii: Vec<f64>,
    runs: Vec<(usize, usize)>,
    spline: SplineData,
    m: Vec<Joints>,
    profile: Profile,
    t: Vec<f64>,
    x: Vec<f64>,
}

impl MotionPlanner {
    pub fn from_args(args: &MotionArgs) -> Result<Self, MotionError> {
        args.validate().map_err(MotionError::Config)?;
        let tool_m = args.tool_offset_mm * 1e-3;
        let arm = match args.robot_model {
            RobotModel::Arm95 => UrArm::arm95(tool_m),
            RobotModel::Ur5e => UrArm::ur5e(tool_m),
        };
        let shoulder = Vector3::new(0.0, 0.0, arm.dh.d1);
        let (board, calibrated, source) = match &args.calibration {
            Some(path) => (Board::load(path, shoulder)?, true, path.display().to_string()),
            None => (
                Board::fit(&default_board(args.robot_model), shoulder)?,
                false,
                format!("built-in default board ({})", args.robot_model.name()),
            ),
        };
        if args.tool_speed_mm_s > arm.limits.tool_speed_mm_s {
            return Err(MotionError::Config(format!(
                "--tool-speed-mm-s {} exceeds the {} safety cap of {} mm/s",
                args.tool_speed_mm_s, arm.name, arm.limits.tool_speed_mm_s
            )));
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
        };
        planner.choose_orientation()?;
        // Canvas (0, 0) is the rest point; a board whose corner is out of reach rests above its
        // centre instead (always reachable after `choose_orientation`).
        planner.home_q = match planner.home_joints_at([0.0, 0.0]) {
            Ok(q) => q,
            Err(_) => {
                let [w, h] = planner.canvas_mm();
                planner.home_joints_at([w / 2.0, h / 2.0])?
            }
        };
        tracing::info!(
            model = planner.model_name(),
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

    /// Joint limits in force (velocity and acceleration already scaled by `--limit-scale`).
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

    fn ik_error(
        &self,
        e: IkFailure,
        tip: &Vector3<f64>,
        stroke: usize,
        point: usize,
        phase: Phase,
    ) -> MotionError {
        let shoulder = Vector3::new(0.0, 0.0, self.arm.dh.d1);
        let dist = (tip - shoulder).norm();
        let (mm, depth) = self.board.locate(tip);
        let at = format!("pen tip ({:.1}, {:.1}) mm, depth {:.1} mm", mm[0], mm[1], depth);
        match e {
            IkFailure::JointLimit { joint, value } => MotionError::JointLimit {
                stroke,
                point,
                phase,
                joint: joint + 1,
                value,
                min: self.limits.position_min[joint],
                max: self.limits.position_max[joint],
            },
            IkFailure::ShoulderCylinder { radius_m } => MotionError::Unreachable {
                stroke,
                point,
                phase,
                reason: format!(
                    "{at}: the wrist centre is {:.1} mm from the J1 axis, inside the {:.1} mm shoulder cylinder",
                    radius_m * 1e3,
                    self.arm.dh.d4.abs() * 1e3
                ),
            },
            IkFailure::ElbowReach { cos_theta3 } => MotionError::Unreachable {
                stroke,
                point,
                phase,
                reason: format!(
                    "{at} is {:.1} mm from the shoulder (reach {:.1} mm with the pen along the board normal; cos θ3 = {cos_theta3:.3})",
                    dist * 1e3,
                    self.arm.max_reach_m() * 1e3
                ),
            },
            IkFailure::FkMismatch { error_m } => MotionError::Unreachable {
                stroke,
                point,
                phase,
                reason: format!("{at}: IK answer failed its FK check by {:.3e} m", error_m),
            },
        }
    }

    /// Picks the tool rotation about the board normal and the IK branch with the best worst-case
    /// singularity and joint-limit margins over the canvas (corners, edge midpoints, centre; at
    /// press depth and lift height).
    fn choose_orientation(&mut self) -> Result<(), MotionError> {
        let n = self.board.normal;
        let e1 = (self.board.ex - n * n.dot(&self.board.ex)).normalize();
        let e2 = n.cross(&e1);
        let [w, h] = self.canvas_mm();
        let mut probes = vec![
            self.board.point([0.5 * w, 0.5 * h], self.board.press_mm),
            self.board.point([0.5 * w, 0.5 * h], -self.board.lift_mm),
        ];
        for &depth in &[self.board.press_mm, -self.board.lift_mm] {
            for &(u, v) in &[
                (0.0, 0.0),
                (0.5, 0.0),
                (1.0, 0.0),
                (1.0, 0.5),
                (1.0, 1.0),
                (0.5, 1.0),
                (0.0, 1.0),
                (0.0, 0.5),
            ] {
                probes.push(self.board.point([u * w, v * h], depth));
            }
        }
        let th = self.thresholds;
        // Candidates are ranked by how many probes they serve safely, then by the worst margin
        // among those; a board partly out of reach still loads (plans touching that part are
        // refused with the stroke index), but its centre must be drawable.
        let mut best: Option<((usize, f64), Matrix3<f64>, u8)> = None;
        for step in 0..36 {
            let phi = step as f64 * std::f64::consts::PI / 18.0;
            let x = e1 * phi.cos() + e2 * phi.sin();
            let y = n.cross(&x);
            let rot = Matrix3::from_columns(&[x, y, n]);
            let dh_rot =
                if self.arm.flange_flip { Matrix3::from_columns(&[x, -y, -n]) } else { rot };
            for branch in 0..8u8 {
                let mut q_ref = self.neutral();
                let mut count = 0usize;
                let mut worst = f64::INFINITY;
                for (pi, p) in probes.iter().enumerate() {
                    let target = Pose { rot: dh_rot, pos: p - n * self.arm.tool_m };
                    let m = match self.arm.ik_branch(&target, branch, &q_ref) {
                        Ok(sol) => {
                            let mut jl = f64::INFINITY;
                            for j in 0..JOINTS {
                                jl = jl
                                    .min(sol.q[j] - self.limits.position_min[j])
                                    .min(self.limits.position_max[j] - sol.q[j]);
                            }
                            let m = (sol.sin5 / th.min_sin_wrist)
                                .min(sol.sin3 / th.min_sin_elbow)
                                .min(sol.shoulder_m / th.min_shoulder_m)
                                .min(jl / 0.3);
                            let m = if m > 1.0 {
                                m.min(th.max_condition / self.arm.condition_number(&sol.q))
                            } else {
                                m
                            };
                            if pi == 0 || m > 1.0 {
                                q_ref = sol.q;
                            }
                            m
                        }
                        Err(_) => 0.0,
                    };
                    // Probes 0 and 1 are the centre (press depth, lift height).
                    if pi < 2 && m <= 1.0 {
                        count = 0;
                        break;
                    }
                    if m > 1.0 {
                        count += 1;
                        worst = worst.min(m);
                    }
                }
                let key = (count, if count > 0 { worst } else { 0.0 });
                if best.as_ref().is_none_or(|b| key.0 > b.0.0 || (key.0 == b.0.0 && key.1 > b.0.1))
                {
                    best = Some((key, rot, branch));
                }
            }
        }
        let ((count, score), rot, branch) = best.expect("36×8 candidates");
        if count == 0 {
            return Err(MotionError::Calibration(format!(
                "the {} cannot hold the pen along the board normal at the canvas centre with safe margins \
                 (unreachable, near a singularity or a joint limit); move the board into the robot's workspace",
                self.arm.name
            )));
        }
        if count < probes.len() {
            tracing::warn!(
                reachable = count,
                probes = probes.len(),
                "part of the board is out of safe reach; plans using it will be refused"
            );
        }
        self.coverage = (count, probes.len());
        self.flange_rot = rot;
        self.dh_rot = if self.arm.flange_flip {
            Matrix3::from_columns(&[
                rot.column(0).into(),
                -Vector3::from(rot.column(1)),
                -Vector3::from(rot.column(2)),
            ])
        } else {
            rot
        };
        self.branch = branch;
        tracing::debug!(score, branch, "tool orientation chosen");
        Ok(())
    }

    /// Plans a drawing: all strokes or nothing.
    pub fn plan(
        &self,
        strokes: &[Vec<[f64; 2]>],
        home_mm: [f64; 2],
        pen: &PenOverrides,
    ) -> Result<Trajectory, MotionError> {
        let t0 = Instant::now();
        let settings = self.settings(pen)?;
        self.validate_input(strokes, home_mm)?;
        let mut b = Buffers::default();
        let mut est = Estimates::default();
        let lift = settings.lift_mm;
        let press = settings.press_mm;
        let n_strokes = strokes.len();

        let home_up = self.board.point(home_mm, -lift);
        let t_ik = Instant::now();
        let home_sol = self
            .solve(&home_up, &self.home_q)
            .map_err(|e| self.ik_error(e, &home_up, 0, 0, Phase::Home))?;
        est.ik_s += t_ik.elapsed().as_secs_f64();
        let c = self.arm.condition_number(&home_sol.q);
        if c > self.thresholds.max_condition {
            return Err(MotionError::Singularity {
                stroke: 0,
                point: 0,
                phase: Phase::Home,
                kind: SingularityKind::Condition,
                value: c,
                threshold: self.thresholds.max_condition,
            });
        }
        let mut q_prev = home_sol.q;
        // Grid indices where lowering onto each stroke starts and lifting off it ends.
        let mut touch = vec![0usize; n_strokes];
        let mut leave = vec![0usize; n_strokes];
        let mut prev: Option<(usize, usize, Vector3<f64>, Vector3<f64>)> = None;
        for (si, stroke) in strokes.iter().enumerate() {
            b.pts.clear();
            b.idx.clear();
            for (pi, mm) in stroke.iter().enumerate() {
                let p = self.board.point(*mm, press);
                if b.pts.last().is_none_or(|l: &Vector3<f64>| (p - l).norm() > 1e-9) {
                    b.pts.push(p);
                    b.idx.push(pi);
                }
            }
            let first_up = self.board.point(stroke[0], -lift);
            let first_down = b.pts[0];
            let air = match prev {
                None => AirMove {
                    points: vec![home_up, first_up, first_down],
                    roles: vec![Phase::Travel, Phase::Lower],
                },
                Some((_, _, down, up)) => AirMove {
                    points: vec![down, up, first_up, first_down],
                    roles: vec![Phase::Lift, Phase::Travel, Phase::Lower],
                },
            };
            let prev_stroke = prev.map(|p| (p.0, p.1));
            let (t_idx, l_idx) = self.push_air(
                &mut b,
                &air,
                prev_stroke,
                Some(si),
                &settings,
                &mut q_prev,
                &mut est,
            )?;
            touch[si] = t_idx;
            if let (Some((pk, _, _, _)), Some(l)) = (prev, l_idx) {
                leave[pk] = l;
            }
            if b.pts.len() > 1 {
                self.push_trace(&mut b, si, &settings, &mut q_prev, &mut est)?;
            }
            let last_idx = stroke.len() - 1;
            let last_down = *b.pts.last().expect("non-empty stroke");
            let last_up = self.board.point(stroke[last_idx], -lift);
            prev = Some((si, last_idx, last_down, last_up));
        }
        let (pk, plast, down, up) = prev.expect("validated: at least one stroke");
        let air =
            AirMove { points: vec![down, up, home_up], roles: vec![Phase::Lift, Phase::Return] };
        let (_, l_idx) =
            self.push_air(&mut b, &air, Some((pk, plast)), None, &settings, &mut q_prev, &mut est)?;
        leave[pk] = l_idx.unwrap_or(b.s.len() - 1);

        // Time every piece, then sample the whole drawing at the controller rate.
        let total_grid = b.s.len();
        b.t.clear();
        b.t.resize(total_grid, 0.0);
        b.x.clear();
        b.x.resize(total_grid, 0.0);
        b.m.clear();
        b.m.resize(total_grid, [0.0; JOINTS]);
        b.pt.clear();
        b.pt.resize(total_grid, Vector3::zeros());
        let mut piece_t0 = Vec::with_capacity(b.pieces.len() + 1);
        let mut clock = 0.0;
        let mut pen_down_s = 0.0;
        for pc in &b.pieces {
            let r = pc.start..pc.end;
            timing::spline(&b.s[r.clone()], &b.q[r.clone()], &mut b.spline);
            timing::time_piece(
                &b.s[r.clone()],
                &b.kappa[r.clone()],
                &b.spline,
                &self.timing,
                &b.cap[r.clone()],
                &mut b.profile,
            )
            .map_err(|st| {
                let gi = pc.start + st.grid_index;
                MotionError::VelocityLimit {
                    stroke: pc.stroke,
                    phase: pc.phase,
                    quantity: "joint velocity",
                    what: match st.joint {
                        Some(j) => format!(
                            "admissible path speed near point {} (J{})",
                            b.source[gi],
                            j + 1
                        ),
                        None => format!("admissible path speed near point {}", b.source[gi]),
                    },
                    value: 0.0,
                    limit: 0.0,
                    time_s: clock,
                }
            })?;
            piece_t0.push(clock);
            path_tangents(&b.s[r.clone()], &b.p[r.clone()], &mut b.pt[r.clone()]);
            for (k, i) in r.clone().enumerate() {
                b.t[i] = clock + b.profile.t[k];
                b.x[i] = b.profile.x[k];
                b.m[i] = b.spline.m[k];
            }
            let dur = *b.profile.t.last().unwrap_or(&0.0);
            if pc.phase == Phase::Trace {
                pen_down_s += dur;
            }
            clock += dur;
        }
        piece_t0.push(clock);

        let n_samples = (clock / self.dt).ceil() as usize + 1;
        let mut joints = Vec::with_capacity(n_samples);
        let mut tcp = Vec::with_capacity(n_samples);
        let mut pen_down = Vec::with_capacity(n_samples);
        let mut pi = 0usize;
        let mut k = b.pieces.first().map(|p| p.start).unwrap_or(0);
        for n in 0..n_samples {
            let t = n as f64 * self.dt;
            while pi + 1 < b.pieces.len() && t >= piece_t0[pi + 1] {
                pi += 1;
                k = b.pieces[pi].start;
            }
            let pc = b.pieces[pi];
            while k + 2 < pc.end && t >= b.t[k + 1] {
                k += 1;
            }
            // The tip follows the commanded path: cubic Hermite of the grid positions in s (the
            // FK of the sampled joints agrees to micrometres; the tests check it).
            let (q, p) = if t >= clock {
                (b.q[pc.end - 1], b.p[pc.end - 1])
            } else {
                let tau = (t - b.t[k]).max(0.0);
                let s = timing::s_at(&b.s, &b.x, k, tau);
                let w = timing::HermiteBasis::new(&b.s, k, s);
                (w.joints(&b.q, &b.m, k), w.point(&b.p, &b.pt, k))
            };
            let depth = (p - self.board.origin).dot(&self.board.normal);
            joints.push(q);
            tcp.push([p.x, p.y, p.z]);
            pen_down.push(depth > 0.0);
        }
        let sample_at = |gi: usize| ((b.t[gi] / self.dt).round() as usize).min(n_samples);
        let stroke_spans: Vec<(usize, usize)> = (0..n_strokes)
            .map(|k| {
                let (a, z) = (sample_at(touch[k]), sample_at(leave[k]));
                (a.min(z), z)
            })
            .collect();
        let traj = Trajectory {
            model: self.model_name().to_string(),
            dt_s: self.dt,
            joints,
            tcp,
            pen_down,
            stroke_spans,
            duration_s: (n_samples - 1) as f64 * self.dt,
            lower_bound_s: est.lower_bound,
            stop_and_go_s: est.stop_and_go,
            board: self.board_frame(),
            planning_ms: 0.0,
            ik_ms: est.ik_s * 1e3,
            pen_down_s,
            pen_down_mm: est.pen_down_m * 1e3,
            pen_up_mm: est.pen_up_m * 1e3,
            branch: self.branch,
        };
        safety::check_samples(&self.arm, &self.limits, &traj).map_err(|v| {
            // The piece running at the failing sample's time.
            let t = v.sample() as f64 * self.dt;
            let idx =
                piece_t0.partition_point(|&t0| t0 <= t).saturating_sub(1).min(b.pieces.len() - 1);
            let pc = b.pieces[idx];
            violation_error(v, pc.stroke, pc.phase, self.dt)
        })?;
        let mut traj = traj;
        traj.planning_ms = t0.elapsed().as_secs_f64() * 1e3;
        tracing::debug!(
            strokes = n_strokes,
            samples = traj.joints.len(),
            grid = total_grid,
            duration_s = traj.duration_s,
            lower_bound_s = traj.lower_bound_s,
            stop_and_go_s = traj.stop_and_go_s,
            planning_ms = traj.planning_ms,
            ik_ms = traj.ik_ms,
            "motion planned"
        );
        Ok(traj)
    }

    /// A pen-up move (lift, travel at lift height, lower) as one blended polyline: corners in
    /// the air are rounded (radius ≤ half of each neighbouring segment), the ends on the board
    /// are at rest. Returns the grid index where lowering starts and where lifting ends.
    fn push_air(
        &self,
        b: &mut Buffers,
        air: &AirMove,
        prev: Option<(usize, usize)>,
        next: Option<usize>,
        st: &Settings,
        q_prev: &mut Joints,
        est: &mut Estimates,
    ) -> Result<(usize, Option<usize>), MotionError> {
        // Drop zero-length segments (a stroke starting where the last ended).
        let mut pts: Vec<Vector3<f64>> = Vec::with_capacity(4);
        let mut roles: Vec<Phase> = Vec::with_capacity(3);
        pts.push(air.points[0]);
        for (i, p) in air.points.iter().enumerate().skip(1) {
            if (p - pts[pts.len() - 1]).norm() > 1e-9 {
                pts.push(*p);
                roles.push(air.roles[i - 1]);
            }
        }
        let locate = |source: usize| -> (Phase, usize, usize) {
            let role = roles.get(source).copied().unwrap_or(Phase::Travel);
            match (role, prev, next) {
                (Phase::Lift | Phase::Return, Some((s, p)), _) => (role, s, p),
                (_, _, Some(s)) => (role, s, 0),
                (_, Some((s, p)), None) => (role, s, p),
                _ => (role, 0, 0),
            }
        };
        let stroke_of_piece = next.or(prev.map(|p| p.0)).unwrap_or(0);
        if pts.len() < 2 {
            return Ok((b.s.len().saturating_sub(1), Some(b.s.len().saturating_sub(1))));
        }
        let mut radii = std::mem::take(&mut b.radii);
        toolpath::auto_radii(&pts, AIR_BLEND_MM.min(st.lift_mm), st.lift_mm, &mut radii);
        toolpath::validate_radii(&pts, &radii).map_err(|e| {
            let (_, s, p) = locate(e.point());
            blend_error(s, &[p], e)
        })?;
        let mut runs = std::mem::take(&mut b.runs);
        toolpath::runs(&pts, &radii, &mut runs);
        let mut grid = std::mem::take(&mut b.grid);
        let zone = -APPROACH_ZONE_MM * 1e-3;
        let mut touch = None;
        let mut leave = None;
        for &(a, z) in &runs {
            toolpath::blended_grid(&pts, &radii, a, z, DS_TRAVEL, &mut grid);
            let start = b.s.len();
            let phase = locate(grid.source[grid.len() / 2] as usize).0;
            self.push_grid(b, &grid, phase, stroke_of_piece, &locate, q_prev, est, |p| {
                if (p - self.board.origin).dot(&self.board.normal) > zone {
                    self.approach_speed
                } else {
                    st.travel
                }
            })?;
            for gi in start..b.s.len() {
                let role = roles.get(b.source[gi] as usize).copied();
                if role == Some(Phase::Lower) && touch.is_none() {
                    touch = Some(gi);
                }
                if role == Some(Phase::Lift) {
                    leave = Some(gi);
                }
            }
            // Stop-and-go at travel speed even near the board: an optimistic baseline.
            self.stop_and_go_estimate(b, start, &pts, |_| st.travel, est);
        }
        for (i, w) in pts.windows(2).enumerate() {
            let len = (w[1] - w[0]).norm();
            est.pen_up_m += len;
            est.lower_bound += if roles[i] == Phase::Travel || roles[i] == Phase::Return {
                len / st.travel
            } else {
                let near = (APPROACH_ZONE_MM * 1e-3).min(len);
                near / self.approach_speed + (len - near) / st.travel
            };
        }
        b.grid = grid;
        b.radii = radii;
        b.runs = runs;
        Ok((touch.unwrap_or(b.s.len() - 1), leave))
    }

    /// The pen-down part of a stroke (b.pts / b.idx hold its deduplicated board points).
    fn push_trace(
        &self,
        b: &mut Buffers,
        si: usize,
        st: &Settings,
        q_prev: &mut Joints,
        est: &mut Estimates,
    ) -> Result<(), MotionError> {
        let mut radii = std::mem::take(&mut b.radii);
        toolpath::auto_radii(&b.pts, st.blend_mm, self.blend_tol_mm, &mut radii);
        toolpath::validate_radii(&b.pts, &radii).map_err(|e| blend_error(si, &b.idx, e))?;
        let mut runs = std::mem::take(&mut b.runs);
        toolpath::runs(&b.pts, &radii, &mut runs);
        let pts = std::mem::take(&mut b.pts);
        let idx = std::mem::take(&mut b.idx);
        let mut grid = std::mem::take(&mut b.grid);
        let locate = |source: usize| (Phase::Trace, si, source);
        for &(a, z) in &runs {
            toolpath::blended_grid(&pts, &radii, a, z, DS_TRACE, &mut grid);
            for s in grid.source.iter_mut() {
                *s = idx[*s as usize] as u32;
            }
            est.pen_down_m += grid.length();
            let start = b.s.len();
            self.push_grid(b, &grid, Phase::Trace, si, &locate, q_prev, est, |_| st.draw)?;
            // Stop-and-go segments in deduplicated indices: map back through `idx`.
            for g in &mut b.source[start..] {
                *g = idx.partition_point(|&v| v < *g as usize) as u32;
            }
            self.stop_and_go_estimate(b, start, &pts, |_| st.draw, est);
            for (g, v) in b.source[start..].iter_mut().zip(grid.source.iter()) {
                *g = *v;
            }
        }
        est.lower_bound += pts.windows(2).map(|w| (w[1] - w[0]).norm()).sum::<f64>() / st.draw;
        b.pts = pts;
        b.idx = idx;
        b.grid = grid;
        b.radii = radii;
        b.runs = runs;
        Ok(())
    }

    /// Adds the stop-and-go time of the polyline segments covered by the grid points from
    /// `start` (their `source` = segment index into `pts`): each segment rest to rest, as slow as
    /// the slower of its Cartesian trapezoid and the slowest joint's trapezoid over the joint
    /// displacement the segment needs.
    fn stop_and_go_estimate(
        &self,
        b: &Buffers,
        start: usize,
        pts: &[Vector3<f64>],
        cap: impl Fn(usize) -> f64,
        est: &mut Estimates,
    ) {
        let a_tan = self.timing.tool_accel * std::f64::consts::FRAC_1_SQRT_2;
        let end = b.s.len();
        let mut seg_start = start;
        for gi in start + 1..=end {
            if gi < end && b.source[gi] == b.source[seg_start] {
                continue;
            }
            let last = (gi).min(end - 1);
            let seg = b.source[seg_start] as usize;
            let len = if seg + 1 < pts.len() { (pts[seg + 1] - pts[seg]).norm() } else { 0.0 };
            let mut t = timing::trapezoid_time(len, cap(seg), a_tan);
            for j in 0..JOINTS {
                let dq = (b.q[last][j] - b.q[seg_start][j]).abs();
                t = t.max(timing::trapezoid_time(
                    dq,
                    self.limits.velocity[j],
                    self.limits.acceleration[j],
                ));
            }
            est.stop_and_go += t;
            seg_start = gi;
        }
    }

    /// IK on every grid point on the drawing's branch, with continuity and singularity guards,
    /// appended to the flat buffers as one timed piece.
    fn push_grid(
        &self,
        b: &mut Buffers,
        grid: &PathGrid,
        phase: Phase,
        stroke: usize,
        locate: &dyn Fn(usize) -> (Phase, usize, usize),
        q_prev: &mut Joints,
        est: &mut Estimates,
        cap: impl Fn(&Vector3<f64>) -> f64,
    ) -> Result<(), MotionError> {
        let start = b.s.len();
        let th = &self.thresholds;
        let t = Instant::now();
        for k in 0..grid.len() {
            let p = grid.p[k];
            let fail = |make: &dyn Fn(Phase, usize, usize) -> MotionError| {
                let (ph, s, pt) = locate(grid.source[k] as usize);
                make(ph, s, pt)
            };
            let sol = match self.solve(&p, q_prev) {
                Ok(s) => s,
                Err(e) => return Err(fail(&|ph, s, pt| self.ik_error(e, &p, s, pt, ph))),
            };
            let step = joint_distance(&sol.q, q_prev);
            let sing = |kind: SingularityKind, value: f64, threshold: f64| {
                fail(&|phase, stroke, point| MotionError::Singularity {
                    stroke,
                    point,
                    phase,
                    kind,
                    value,
                    threshold,
                })
            };
            if step > MAX_GRID_STEP_RAD {
                return Err(sing(SingularityKind::BranchSwitch, step, MAX_GRID_STEP_RAD));
            }
            if sol.sin5 < th.min_sin_wrist {
                return Err(sing(SingularityKind::Wrist, sol.sin5, th.min_sin_wrist));
            }
            if sol.sin3 < th.min_sin_elbow {
                return Err(sing(SingularityKind::Elbow, sol.sin3, th.min_sin_elbow));
            }
            if sol.shoulder_m < th.min_shoulder_m {
                return Err(sing(SingularityKind::Shoulder, sol.shoulder_m, th.min_shoulder_m));
            }
            // The Jacobian determinant of a UR-type arm factors into exactly these three
            // margins, so the (costly) condition number is only evaluated where one of them
            // is within twice its threshold, and once for the home pose.
            if sol.sin5 < 2.0 * th.min_sin_wrist
                || sol.sin3 < 2.0 * th.min_sin_elbow
                || sol.shoulder_m < 2.0 * th.min_shoulder_m
            {
                let c = self.arm.condition_number(&sol.q);
                if c > th.max_condition {
                    return Err(sing(SingularityKind::Condition, c, th.max_condition));
                }
            }
            *q_prev = sol.q;
            b.q.push(sol.q);
            b.s.push(grid.s[k]);
            b.kappa.push(grid.kappa[k]);
            b.source.push(grid.source[k]);
            b.cap.push(cap(&p));
            b.p.push(p);
        }
        est.ik_s += t.elapsed().as_secs_f64();
        b.pieces.push(Piece { start, end: b.s.len(), phase, stroke });
        Ok(())
    }

    fn settings(&self, pen: &PenOverrides) -> Result<Settings, MotionError> {
        let cap = self.limits.tool_speed_mm_s;
        let speed = |name: &str, v: Option<f64>| -> Result<f64, MotionError> {
            match v {
                None => Ok(self.tool_speed),
                Some(v) if v.is_finite() && v > 0.0 && v <= cap + 1e-9 => Ok(v * 1e-3),
                Some(v) => Err(MotionError::InvalidPlan {
                    stroke: None,
                    point: None,
                    reason: format!("{name} {v} mm/s must be in (0, {cap}] (the tool-speed cap)"),
                }),
            }
        };
        let draw = speed("draw_speed_mm_s", pen.draw_speed_mm_s)?;
        let travel = speed("travel_speed_mm_s", pen.travel_speed_mm_s)?;
        let lift_mm = pen.lift_mm.unwrap_or(self.board.lift_mm);
        let press_mm = pen.press_mm.unwrap_or(self.board.press_mm);
        if !(lift_mm.is_finite() && lift_mm > 0.0 && lift_mm <= 100.0) {
            return Err(MotionError::InvalidPlan {
                stroke: None,
                point: None,
                reason: format!("lift_mm {lift_mm} must be in (0, 100]"),
            });
        }
        if !(press_mm.is_finite()
            && (0.0..crate::calibration::SPRING_TRAVEL_MM).contains(&press_mm))
        {
            return Err(MotionError::InvalidPlan {
                stroke: None,
                point: None,
                reason: format!(
                    "press_mm {press_mm} must be in [0, {}) (the pen holder's spring travel)",
                    crate::calibration::SPRING_TRAVEL_MM
                ),
            });
        }
        Ok(Settings { draw, travel, lift_mm, press_mm, blend_mm: self.blend_mm })
    }

    fn validate_input(
        &self,
        strokes: &[Vec<[f64; 2]>],
        home_mm: [f64; 2],
    ) -> Result<(), MotionError> {
        let [w, h] = self.canvas_mm();
        let bad =
            |stroke, point, reason: String| MotionError::InvalidPlan { stroke, point, reason };
        if strokes.is_empty() {
            return Err(bad(None, None, "the plan has no strokes".into()));
        }
        let inside = |p: [f64; 2]| {
            p[0] >= -CANVAS_SLACK_MM
                && p[0] <= w + CANVAS_SLACK_MM
                && p[1] >= -CANVAS_SLACK_MM
                && p[1] <= h + CANVAS_SLACK_MM
        };
        if !(home_mm[0].is_finite() && home_mm[1].is_finite() && inside(home_mm)) {
            return Err(bad(
                None,
                None,
                format!(
                    "home point ({}, {}) mm is not on the {w} × {h} mm canvas",
                    home_mm[0], home_mm[1]
                ),
            ));
        }
        for (si, s) in strokes.iter().enumerate() {
            if s.is_empty() {
                return Err(bad(Some(si), None, "stroke has no points".into()));
            }
            for (pi, p) in s.iter().enumerate() {
                if !(p[0].is_finite() && p[1].is_finite()) {
                    return Err(bad(
                        Some(si),
                        Some(pi),
                        format!("coordinate ({}, {}) is not a finite number", p[0], p[1]),
                    ));
                }
                if !inside(*p) {
                    return Err(bad(
                        Some(si),
                        Some(pi),
                        format!("({:.3}, {:.3}) mm is outside the {w} × {h} mm canvas", p[0], p[1]),
                    ));
                }
            }
        }
        Ok(())
    }
}

#[derive(Debug, Clone, Copy)]
struct Settings {
    /// m/s
    draw: f64,
    travel: f64,
    lift_mm: f64,
    press_mm: f64,
    blend_mm: f64,
}

/// Non-uniform three-point tangents of a path (one-sided at the ends).
fn path_tangents(s: &[f64], p: &[Vector3<f64>], out: &mut [Vector3<f64>]) {
    let n = s.len();
    if n < 2 {
        return;
    }
    out[0] = (p[1] - p[0]) / (s[1] - s[0]);
    out[n - 1] = (p[n - 1] - p[n - 2]) / (s[n - 1] - s[n - 2]);
    for k in 1..n - 1 {
        let (h0, h1) = (s[k] - s[k - 1], s[k + 1] - s[k]);
        let d0 = (p[k] - p[k - 1]) / h0;
        let d1 = (p[k + 1] - p[k]) / h1;
        out[k] = (d0 * h1 + d1 * h0) / (h0 + h1);
    }
}

fn blend_error(stroke: usize, idx: &[usize], e: BlendError) -> MotionError {
    let point = idx.get(e.point()).copied().unwrap_or(0);
    let (radius_mm, limit_mm) = match e {
        BlendError::Negative { radius_mm, .. } => (radius_mm, 0.0),
        BlendError::EndNotZero { radius_mm, .. } => (radius_mm, 0.0),
        BlendError::ExceedsHalfSegment { radius_mm, limit_mm, .. } => (radius_mm, limit_mm),
        BlendError::Overlap { radius_mm, next_radius_mm, segment_mm, .. } => {
            (radius_mm + next_radius_mm, segment_mm)
        }
        BlendError::Count { .. } => (0.0, 0.0),
    };
    MotionError::BlendOverlap { stroke, point, rule: e.to_string(), radius_mm, limit_mm }
}

fn violation_error(v: Violation, stroke: usize, phase: Phase, dt: f64) -> MotionError {
    match v {
        Violation::Position { sample: _, joint, value, min, max } => {
            MotionError::JointLimit { stroke, point: 0, phase, joint: joint + 1, value, min, max }
        }
        Violation::Velocity { sample, joint, value, limit } => MotionError::VelocityLimit {
            stroke,
            phase,
            quantity: "joint velocity",
            what: format!("J{} (rad/s)", joint + 1),
            value,
            limit,
            time_s: sample as f64 * dt,
        },
        Violation::Acceleration { sample, joint, value, limit } => MotionError::VelocityLimit {
            stroke,
            phase,
            quantity: "joint acceleration",
            what: format!("J{} (rad/s²)", joint + 1),
            value,
            limit,
            time_s: sample as f64 * dt,
        },
        Violation::ToolSpeed { sample, value_mm_s, limit_mm_s } => MotionError::VelocityLimit {
            stroke,
            phase,
            quantity: "tool speed",
            what: "pen tip (mm/s)".into(),
            value: value_mm_s,
            limit: limit_mm_s,
            time_s: sample as f64 * dt,
        },
        Violation::Reach { sample, distance_m, reach_m } => MotionError::Unreachable {
            stroke,
            point: 0,
            phase,
            reason: format!(
                "sample {sample}: pen tip {:.1} mm from the shoulder, reach {:.1} mm",
                distance_m * 1e3,
                reach_m * 1e3
            ),
        },
    }
}
