//! The drawing's fixed tool orientation and IK branch. The pen axis is held along the board
//! normal, which leaves one free rotation about it; at construction the planner tries that
//! rotation in 10° steps on each of the 8 IK branches and keeps the pair with the best
//! worst-case margin (singularities, joint limits, Jacobian condition) over probe points of the
//! canvas. Every drawing then runs on that one branch.

// Joint loops index several parallel arrays at once; iterator zips would hide that.
#![allow(clippy::needless_range_loop)]

use nalgebra::{Matrix3, Vector3};

use super::MotionError;
use crate::calibration::Board;
use crate::kinematics::{Pose, UrArm};
use crate::model::{JOINTS, JointLimits};
use crate::safety::SafetyThresholds;

/// The tool orientation and branch every drawing of a planner uses.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(super) struct Orientation {
    /// Flange orientation (tool z = board normal).
    pub flange_rot: Matrix3<f64>,
    /// DH-6 orientation matching `flange_rot`.
    pub dh_rot: Matrix3<f64>,
    pub branch: u8,
    /// (safe, total) probe points.
    pub coverage: (usize, usize),
}

/// Picks the tool rotation about the board normal and the IK branch with the best worst-case
/// singularity and joint-limit margins over the canvas (corners, edge midpoints, centre; at
/// press depth and lift height).
pub(super) fn choose(
    arm: &UrArm,
    board: &Board,
    limits: &JointLimits,
    th: SafetyThresholds,
) -> Result<Orientation, MotionError> {
    let n = board.normal;
    let e1 = (board.ex - n * n.dot(&board.ex)).normalize();
    let e2 = n.cross(&e1);
    let [w, h] = [board.width_mm, board.height_mm];
    let mut probes = vec![
        board.point([0.5 * w, 0.5 * h], board.press_mm),
        board.point([0.5 * w, 0.5 * h], -board.lift_mm),
    ];
    for &depth in &[board.press_mm, -board.lift_mm] {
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
            probes.push(board.point([u * w, v * h], depth));
        }
    }
    // Candidates are ranked by how many probes they serve safely, then by the worst margin
    // among those; a board partly out of reach still loads (plans touching that part are
    // refused with the stroke index), but its centre must be drawable.
    let mut best: Option<((usize, f64), Matrix3<f64>, u8)> = None;
    for step in 0..36 {
        let phi = step as f64 * std::f64::consts::PI / 18.0;
        let x = e1 * phi.cos() + e2 * phi.sin();
        let y = n.cross(&x);
        let rot = Matrix3::from_columns(&[x, y, n]);
        let dh_rot = if arm.flange_flip { Matrix3::from_columns(&[x, -y, -n]) } else { rot };
        for branch in 0..8u8 {
            let mut q_ref = [0.0; JOINTS];
            let mut count = 0usize;
            let mut worst = f64::INFINITY;
            for (pi, p) in probes.iter().enumerate() {
                let target = Pose { rot: dh_rot, pos: p - n * arm.tool_m };
                let m = match arm.ik_branch(&target, branch, &q_ref) {
                    Ok(sol) => {
                        let mut jl = f64::INFINITY;
                        for j in 0..JOINTS {
                            jl = jl
                                .min(sol.q[j] - limits.position_min[j])
                                .min(limits.position_max[j] - sol.q[j]);
                        }
                        let m = (sol.sin5 / th.min_sin_wrist)
                            .min(sol.sin3 / th.min_sin_elbow)
                            .min(sol.shoulder_m / th.min_shoulder_m)
                            .min(jl / 0.3);
                        let m = if m > 1.0 {
                            m.min(th.max_condition / arm.condition_number(&sol.q))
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
            if best.as_ref().is_none_or(|b| key.0 > b.0.0 || (key.0 == b.0.0 && key.1 > b.0.1)) {
                best = Some((key, rot, branch));
            }
        }
    }
    let Some(((count, score), rot, branch)) = best else {
        unreachable!("36 rotations × 8 branches were ranked")
    };
    if count == 0 {
        return Err(MotionError::BoardOutOfReach { arm: arm.name });
    }
    if count < probes.len() {
        tracing::warn!(
            reachable = count,
            probes = probes.len(),
            "part of the board is out of safe reach; plans using it will be refused"
        );
    }
    let dh_rot = if arm.flange_flip {
        Matrix3::from_columns(&[
            rot.column(0).into(),
            -Vector3::from(rot.column(1)),
            -Vector3::from(rot.column(2)),
        ])
    } else {
        rot
    };
    tracing::debug!(score, branch, "tool orientation chosen");
    Ok(Orientation { flange_rot: rot, dh_rot, branch, coverage: (count, probes.len()) })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::motion::{RobotModel, default_board};

    fn setup(model: RobotModel) -> (UrArm, Board) {
        let arm = model.arm(0.15);
        let shoulder = Vector3::new(0.0, 0.0, arm.dh.d1);
        let board = Board::fit(&default_board(model), shoulder).unwrap();
        (arm, board)
    }

    #[test]
    fn the_default_board_is_fully_covered_with_the_pen_along_the_normal() {
        for model in RobotModel::ALL {
            let (arm, board) = setup(model);
            let o = choose(&arm, &board, &arm.limits, SafetyThresholds::default()).unwrap();
            assert_eq!(o.coverage.0, o.coverage.1, "{model}");
            assert!(o.branch < 8);
            let z: Vector3<f64> = o.flange_rot.column(2).into();
            assert!((z - board.normal).norm() < 1e-9, "{model}: tool z is not the normal");
            assert!((o.flange_rot.determinant() - 1.0).abs() < 1e-9);
        }
    }

    #[test]
    fn a_board_out_of_reach_is_refused_as_a_calibration_problem() {
        let (arm, _) = setup(RobotModel::Arm95);
        let mut far = default_board(RobotModel::Arm95);
        for c in
            [&mut far.top_left, &mut far.top_right, &mut far.bottom_right, &mut far.bottom_left]
        {
            c[0] += 3.0;
        }
        let board = Board::fit(&far, Vector3::new(0.0, 0.0, arm.dh.d1)).unwrap();
        let e = choose(&arm, &board, &arm.limits, SafetyThresholds::default()).unwrap_err();
        assert!(matches!(e, MotionError::BoardOutOfReach { arm: "arm95" }), "{e}");
    }
}
