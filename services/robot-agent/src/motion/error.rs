//! Why a plan cannot be drawn: [`MotionError`] and the conversions from the lower layers'
//! failures (IK, blends, sample checks, calibration) into it, each naming the stroke, point and
//! phase where it happened.

use std::fmt;

use nalgebra::Vector3;
use serde::Serialize;

use super::MotionPlanner;
use super::config::InvalidSetting;
use crate::calibration::CalibrationError;
use crate::kinematics::IkFailure;
use crate::model::Phase;
use crate::safety::Violation;
use crate::toolpath::BlendError;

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
    /// The board's calibration cannot be used (file, fit or shape).
    #[error("calibration: {}", .0.to_string().trim_start_matches("calibration: "))]
    Calibration(CalibrationError),
    /// The board loads but the arm cannot draw at its centre with safe margins.
    #[error(
        "calibration: the {arm} cannot hold the pen along the board normal at the canvas centre with safe margins \
         (unreachable, near a singularity or a joint limit); move the board into the robot's workspace"
    )]
    BoardOutOfReach { arm: &'static str },
    #[error("motion config: {0}")]
    Config(#[from] InvalidSetting),
    /// The timed drawing exceeds a bound of the planning budget.
    #[error("plan too long: the drawing's {quantity} would be {value:.0}, limit {limit:.0}")]
    TooLong { quantity: &'static str, value: f64, limit: f64 },
    /// The caller gave up; planning stopped early.
    #[error("planning cancelled")]
    Cancelled,
}

// Not `#[from]`: that would also make it the error's source, and error chains would print the
// calibration problem twice.
impl From<CalibrationError> for MotionError {
    fn from(e: CalibrationError) -> Self {
        MotionError::Calibration(e)
    }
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
            MotionError::Calibration(_)
            | MotionError::BoardOutOfReach { .. }
            | MotionError::Config(_)
            | MotionError::TooLong { .. }
            | MotionError::Cancelled => None,
        }
    }
}

impl MotionPlanner {
    /// An IK failure at `tip` as the error the caller sees.
    pub(super) fn ik_error(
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
}

pub(super) fn blend_error(stroke: usize, idx: &[usize], e: BlendError) -> MotionError {
    let point = idx.get(e.point()).copied().unwrap_or(0);
    let (radius_mm, limit_mm) = match e {
        BlendError::Negative { radius_mm, .. } => (radius_mm, 0.0),
        BlendError::EndNotZero { radius_mm, .. } => (radius_mm, 0.0),
        BlendError::Overlap { radius_mm, next_radius_mm, segment_mm, .. } => {
            (radius_mm + next_radius_mm, segment_mm)
        }
        BlendError::Count { .. } => (0.0, 0.0),
    };
    MotionError::BlendOverlap { stroke, point, rule: e.to_string(), radius_mm, limit_mm }
}

pub(super) fn violation_error(v: Violation, stroke: usize, phase: Phase, dt: f64) -> MotionError {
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

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn messages_locate_the_failure() {
        let e = MotionError::InvalidPlan { stroke: Some(2), point: Some(5), reason: "x".into() };
        assert_eq!(e.to_string(), "invalid plan: stroke 2 point 5: x");
        assert_eq!(e.stroke(), Some(2));
        assert!(e.is_invalid_input());
        let e = MotionError::InvalidPlan { stroke: None, point: None, reason: "empty".into() };
        assert_eq!(e.to_string(), "invalid plan: empty");
        let e = MotionError::Unreachable {
            stroke: 1,
            point: 3,
            phase: Phase::Lower,
            reason: "far".into(),
        };
        assert_eq!(e.to_string(), "unreachable: lowering onto stroke 1 point 3: far");
        assert!(!e.is_invalid_input());
    }

    #[test]
    fn calibration_errors_say_calibration_once() {
        let e: MotionError = CalibrationError::Invalid("corners coincide".into()).into();
        assert_eq!(e.to_string(), "calibration: corners coincide");
        assert_eq!(e.stroke(), None);
        let e = MotionError::BoardOutOfReach { arm: "arm95" };
        assert!(e.to_string().starts_with("calibration: the arm95 cannot hold the pen"), "{e}");
    }

    #[test]
    fn sample_violations_keep_joint_numbers_one_based() {
        let v = Violation::Velocity { sample: 50, joint: 2, value: 2.0, limit: 1.0 };
        match violation_error(v, 4, Phase::Trace, 0.004) {
            MotionError::VelocityLimit { stroke, what, time_s, .. } => {
                assert_eq!(stroke, 4);
                assert_eq!(what, "J3 (rad/s)");
                assert!((time_s - 0.2).abs() < 1e-12);
            }
            other => panic!("{other:?}"),
        }
    }
}
