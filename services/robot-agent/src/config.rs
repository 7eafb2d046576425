//! Motion configuration: the `MotionArgs` flags (with env fallbacks) shared by `serve` and
//! `plan`, the robot model choice, and the built-in default board used without a calibration.

use crate::calibration::CalibrationFile;
use std::path::PathBuf;

#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum RobotModel {
    /// Applied Robotics ARM-95 (UR-type fit of the public URDF).
    Arm95,
    /// Universal Robots UR5e (official DH).
    Ur5e,
}

impl RobotModel {
    pub fn name(self) -> &'static str {
        match self {
            RobotModel::Arm95 => "arm95",
            RobotModel::Ur5e => "ur5e",
        }
    }
}

/// Motion planning flags.
#[derive(Debug, Clone, clap::Args)]
pub struct MotionArgs {
    /// Arm kinematics preset.
    #[arg(long, env = "AGENT_ROBOT_MODEL", value_enum, default_value_t = RobotModel::Arm95)]
    pub robot_model: RobotModel,
    /// Board calibration TOML (four taught corners); without it a built-in A4 board in front
    /// of the robot is used.
    #[arg(long, env = "AGENT_CALIBRATION")]
    pub calibration: Option<PathBuf>,
    /// Pen length along the flange z axis (mm).
    #[arg(long, env = "AGENT_TOOL_OFFSET_MM", default_value_t = 150.0)]
    pub tool_offset_mm: f64,
    /// Tool-speed cap (mm/s); ISO 10218-1 reduced speed is 250.
    #[arg(long, env = "AGENT_TOOL_SPEED_MM_S", default_value_t = 250.0)]
    pub tool_speed_mm_s: f64,
    /// Cartesian acceleration limit of the pen tip (mm/s²), tangential plus centripetal.
    #[arg(long, env = "AGENT_TOOL_ACCEL_MM_S2", default_value_t = 2000.0)]
    pub tool_accel_mm_s2: f64,
    /// Speed of lowering onto and lifting off the board (mm/s).
    #[arg(long, env = "AGENT_APPROACH_SPEED_MM_S", default_value_t = 100.0)]
    pub approach_speed_mm_s: f64,
    /// Controller sample rate of the trajectory (Hz).
    #[arg(long, env = "AGENT_CONTROLLER_HZ", default_value_t = 250.0)]
    pub controller_hz: f64,
    /// Scale of the nominal joint velocity and acceleration limits (0, 1].
    #[arg(long, env = "AGENT_LIMIT_SCALE", default_value_t = 0.3)]
    pub limit_scale: f64,
    /// Largest corner blend radius (mm).
    #[arg(long, env = "AGENT_BLEND_MM", default_value_t = 2.0)]
    pub blend_mm: f64,
    /// How far a blend may pass from the sketch's corner (mm).
    #[arg(long, env = "AGENT_BLEND_TOLERANCE_MM", default_value_t = 0.25)]
    pub blend_tolerance_mm: f64,
}

impl Default for MotionArgs {
    fn default() -> Self {
        MotionArgs {
            robot_model: RobotModel::Arm95,
            calibration: None,
            tool_offset_mm: 150.0,
            tool_speed_mm_s: 250.0,
            tool_accel_mm_s2: 2000.0,
            approach_speed_mm_s: 100.0,
            controller_hz: 250.0,
            limit_scale: 0.3,
            blend_mm: 2.0,
            blend_tolerance_mm: 0.25,
        }
    }
}

impl MotionArgs {
    /// Range checks with messages naming the flag.
    pub fn validate(&self) -> Result<(), String> {
        let pos = |name: &str, v: f64| {
            if v.is_finite() && v > 0.0 {
                Ok(())
            } else {
                Err(format!("--{name} must be > 0, got {v}"))
            }
        };
        pos("tool-offset-mm", self.tool_offset_mm)?;
        pos("tool-speed-mm-s", self.tool_speed_mm_s)?;
        pos("tool-accel-mm-s2", self.tool_accel_mm_s2)?;
        pos("approach-speed-mm-s", self.approach_speed_mm_s)?;
        pos("controller-hz", self.controller_hz)?;
        if !(self.limit_scale > 0.0 && self.limit_scale <= 1.0) {
            return Err(format!("--limit-scale must be in (0, 1], got {}", self.limit_scale));
        }
        if !(self.blend_mm.is_finite() && self.blend_mm >= 0.0) {
            return Err(format!("--blend-mm must be ≥ 0, got {}", self.blend_mm));
        }
        pos("blend-tolerance-mm", self.blend_tolerance_mm)?;
        if self.tool_offset_mm > 500.0 {
            return Err(format!(
                "--tool-offset-mm {} is longer than any pen holder (≤ 500 mm)",
                self.tool_offset_mm
            ));
        }
        if self.controller_hz > 10_000.0 {
            return Err(format!("--controller-hz {} is above 10 kHz", self.controller_hz));
        }
        Ok(())
    }
}

/// The built-in board: a horizontal portrait A4 sheet (210 × 297 mm) on the table (z = 0) in
/// front of the robot, top edge away from it, seen from the robot's side.
pub fn default_board(model: RobotModel) -> CalibrationFile {
    let (near, far) = match model {
        RobotModel::Arm95 => (0.300, 0.597),
        RobotModel::Ur5e => (0.280, 0.577),
    };
    CalibrationFile {
        top_left: [far, 0.105, 0.0],
        top_right: [far, -0.105, 0.0],
        bottom_right: [near, -0.105, 0.0],
        bottom_left: [near, 0.105, 0.0],
        canvas_width_mm: 210.0,
        canvas_height_mm: 297.0,
        lift_mm: 25.0,
        press_mm: 3.0,
        plane_tolerance_mm: crate::calibration::DEFAULT_PLANE_TOLERANCE_MM,
        shape_tolerance_mm: crate::calibration::DEFAULT_SHAPE_TOLERANCE_MM,
    }
}
