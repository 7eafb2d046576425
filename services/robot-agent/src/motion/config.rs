//! Plain configuration of the motion planner: the arm preset, the board source, speeds and
//! limits (`MotionConfig`, one place for every default), per-drawing pen overrides, and the
//! built-in board used without a calibration.

use std::fmt;
use std::path::PathBuf;

use crate::calibration::{CalibrationFile, DEFAULT_PLANE_TOLERANCE_MM, DEFAULT_SHAPE_TOLERANCE_MM};
use crate::kinematics::UrArm;

/// The supported arm presets.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum RobotModel {
    /// Applied Robotics ARM-95 (UR-type fit of the public URDF).
    Arm95,
    /// Universal Robots UR5e (official DH).
    Ur5e,
}

impl RobotModel {
    pub const ALL: [RobotModel; 2] = [RobotModel::Arm95, RobotModel::Ur5e];

    pub fn name(self) -> &'static str {
        match self {
            RobotModel::Arm95 => "arm95",
            RobotModel::Ur5e => "ur5e",
        }
    }

    /// One line for help texts.
    pub fn description(self) -> &'static str {
        match self {
            RobotModel::Arm95 => "Applied Robotics ARM-95 (UR-type fit of the public URDF)",
            RobotModel::Ur5e => "Universal Robots UR5e (official DH)",
        }
    }

    /// The arm's kinematics with a pen `tool_m` long on the flange.
    pub fn arm(self, tool_m: f64) -> UrArm {
        match self {
            RobotModel::Arm95 => UrArm::arm95(tool_m),
            RobotModel::Ur5e => UrArm::ur5e(tool_m),
        }
    }
}

impl fmt::Display for RobotModel {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.name())
    }
}

/// Everything a [`MotionPlanner`](super::MotionPlanner) is built from. `Default` holds the defaults the
/// command line uses too.
#[derive(Debug, Clone, PartialEq)]
pub struct MotionConfig {
    /// Arm kinematics preset.
    pub robot_model: RobotModel,
    /// Board calibration TOML (four taught corners); `None` uses [`default_board`].
    pub calibration: Option<PathBuf>,
    /// Pen length along the flange z axis (mm).
    pub tool_offset_mm: f64,
    /// Tool-speed cap (mm/s); ISO 10218-1 reduced speed is 250.
    pub tool_speed_mm_s: f64,
    /// Cartesian acceleration limit of the pen tip (mm/s²), tangential plus centripetal.
    pub tool_accel_mm_s2: f64,
    /// Speed of lowering onto and lifting off the board (mm/s).
    pub approach_speed_mm_s: f64,
    /// Controller sample rate of the trajectory (Hz).
    pub controller_hz: f64,
    /// Scale of the nominal joint velocity and acceleration limits (0, 1].
    pub limit_scale: f64,
    /// Largest corner blend radius (mm).
    pub blend_mm: f64,
    /// How far a blend may pass from the sketch's corner (mm).
    pub blend_tolerance_mm: f64,
    /// Least pen clearance above the board (mm) of a hop between two near strokes; the hop
    /// grows with the distance travelled up to the full lift. At or above the lift every
    /// move between strokes lifts fully.
    pub hop_mm: f64,
}

impl Default for MotionConfig {
    fn default() -> Self {
        MotionConfig {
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
            hop_mm: 4.0,
        }
    }
}

/// A setting out of its range. `setting` is the [`MotionConfig`] field name, so a front end
/// can name its own flag or key for it.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[error("{setting} {problem}")]
pub struct InvalidSetting {
    pub setting: &'static str,
    /// What is wrong, phrased to follow the setting's name ("must be > 0, got 0").
    pub problem: String,
}

impl MotionConfig {
    /// Range checks, including the arm's own tool-speed safety cap.
    pub fn validate(&self) -> Result<(), InvalidSetting> {
        let bad = |setting, problem: String| Err(InvalidSetting { setting, problem });
        let positive = [
            ("tool_offset_mm", self.tool_offset_mm),
            ("tool_speed_mm_s", self.tool_speed_mm_s),
            ("tool_accel_mm_s2", self.tool_accel_mm_s2),
            ("approach_speed_mm_s", self.approach_speed_mm_s),
            ("controller_hz", self.controller_hz),
        ];
        for (name, v) in positive {
            if !(v.is_finite() && v > 0.0) {
                return bad(name, format!("must be > 0, got {v}"));
            }
        }
        if !(self.limit_scale > 0.0 && self.limit_scale <= 1.0) {
            return bad("limit_scale", format!("must be in (0, 1], got {}", self.limit_scale));
        }
        if !(self.blend_mm.is_finite() && self.blend_mm >= 0.0) {
            return bad("blend_mm", format!("must be ≥ 0, got {}", self.blend_mm));
        }
        if !(self.blend_tolerance_mm.is_finite() && self.blend_tolerance_mm > 0.0) {
            return bad(
                "blend_tolerance_mm",
                format!("must be > 0, got {}", self.blend_tolerance_mm),
            );
        }
        if !(self.hop_mm.is_finite() && self.hop_mm > 0.0 && self.hop_mm <= 100.0) {
            return bad("hop_mm", format!("must be in (0, 100], got {}", self.hop_mm));
        }
        if self.tool_offset_mm > 500.0 {
            return bad(
                "tool_offset_mm",
                format!("{} is longer than any pen holder (≤ 500 mm)", self.tool_offset_mm),
            );
        }
        if self.controller_hz > 10_000.0 {
            return bad("controller_hz", format!("{} is above 10 kHz", self.controller_hz));
        }
        let arm = self.robot_model.arm(self.tool_offset_mm * 1e-3);
        if self.tool_speed_mm_s > arm.limits.tool_speed_mm_s {
            return bad(
                "tool_speed_mm_s",
                format!(
                    "{} exceeds the {} safety cap of {} mm/s",
                    self.tool_speed_mm_s, arm.name, arm.limits.tool_speed_mm_s
                ),
            );
        }
        Ok(())
    }
}

/// Pen settings of one drawing; `None` means the planner's default.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct PenOverrides {
    pub draw_speed_mm_s: Option<f64>,
    pub travel_speed_mm_s: Option<f64>,
    pub lift_mm: Option<f64>,
    pub press_mm: Option<f64>,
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
        plane_tolerance_mm: DEFAULT_PLANE_TOLERANCE_MM,
        shape_tolerance_mm: DEFAULT_SHAPE_TOLERANCE_MM,
        tool_offset_mm: None,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn defaults_are_valid_for_every_model() {
        for robot_model in RobotModel::ALL {
            MotionConfig { robot_model, ..MotionConfig::default() }.validate().unwrap();
        }
    }

    #[test]
    fn each_range_check_names_its_setting() {
        let cases = [
            (MotionConfig { tool_offset_mm: 0.0, ..Default::default() }, "tool_offset_mm"),
            (MotionConfig { tool_offset_mm: 600.0, ..Default::default() }, "tool_offset_mm"),
            (MotionConfig { tool_accel_mm_s2: f64::NAN, ..Default::default() }, "tool_accel_mm_s2"),
            (MotionConfig { controller_hz: 20_000.0, ..Default::default() }, "controller_hz"),
            (MotionConfig { limit_scale: 0.0, ..Default::default() }, "limit_scale"),
            (MotionConfig { blend_mm: -1.0, ..Default::default() }, "blend_mm"),
            (MotionConfig { blend_tolerance_mm: 0.0, ..Default::default() }, "blend_tolerance_mm"),
            (MotionConfig { tool_speed_mm_s: 251.0, ..Default::default() }, "tool_speed_mm_s"),
            (MotionConfig { hop_mm: 0.0, ..Default::default() }, "hop_mm"),
        ];
        for (cfg, setting) in cases {
            let e = cfg.validate().unwrap_err();
            assert_eq!(e.setting, setting, "{e}");
            assert!(e.to_string().starts_with(setting), "{e}");
        }
    }

    #[test]
    fn the_default_board_is_a4_portrait() {
        for m in RobotModel::ALL {
            let b = default_board(m);
            assert_eq!((b.canvas_width_mm, b.canvas_height_mm), (210.0, 297.0));
            let width_m = b.top_left[1] - b.top_right[1];
            let height_m = b.top_left[0] - b.bottom_left[0];
            assert!((width_m - 0.210).abs() < 1e-9 && (height_m - 0.297).abs() < 1e-9);
        }
    }
}
