//! Motion programs for the controller's interpreter, filled the way the vendor's builder fills
//! them (velocity-and-acceleration constraints, per-waypoint smoothing).

use crate::motion::{
    JointPositions, JointWaypoint, MotionCommand, MotionConstraint, MotionProgram, MoveJ,
    VelAndAccConstraintValues, WayPointConstraint,
};
use prost::Message;

/// MOTIONTYPE numbers of MotionCommand.commandtype.
pub const JOINT_MOTION: i32 = 0;
/// MOTIONCONSTRAINTTYPE VELANDACC.
const VEL_AND_ACC: i32 = 2;
/// WAYPOINTCONSTRAINTTYPE TIME (what the vendor builder uses for joint moves).
const WAYPOINT_TIME: i32 = 1;

/// A joint move through `waypoints` (rad) limited to `omega_max` rad/s and `alfa_max` rad/s²;
/// `smoothing` ∈ [0, 1] blends each waypoint.
pub fn move_j(
    id: u32,
    waypoints: &[[f64; 6]],
    omega_max: f64,
    alfa_max: f64,
    smoothing: f64,
) -> MotionCommand {
    let args = MoveJ {
        constraint: MotionConstraint {
            r#type: VEL_AND_ACC,
            time_values: None,
            timeacc_values: None,
            velacc_values: Some(VelAndAccConstraintValues {
                v_max: 0.0,
                a_max: 0.0,
                omega_max: Some(omega_max),
                alfa_max: Some(alfa_max),
                j_max: None,
            }),
        },
        waypoints: waypoints
            .iter()
            .map(|q| JointWaypoint {
                pose: JointPositions { coordinates: q.to_vec(), id: None, id_parent: None },
                constraint: Some(WayPointConstraint {
                    r#type: WAYPOINT_TIME,
                    factor: smoothing.clamp(0.0, 1.0),
                }),
                segment_velocity: Some(1.0),
            })
            .collect(),
    };
    MotionCommand { id, commandtype: JOINT_MOTION, commandarguments: args.encode_to_vec() }
}

/// A program of `commands` with the given name and id.
pub fn program(name: &str, id: u32, commands: Vec<MotionCommand>) -> MotionProgram {
    MotionProgram { name: name.to_string(), id, commandlist: commands }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn move_j_arguments_decode_and_repeat_doubles_unpacked() {
        let c = move_j(1, &[[0.0, 0.1, 0.2, 0.3, 0.4, 0.5]], 3.18, 6.37, 0.1);
        let m = MoveJ::decode(c.commandarguments.as_slice()).unwrap();
        assert_eq!(m.waypoints[0].pose.coordinates[5], 0.5);
        // proto2 repeated doubles are unpacked: each element carries tag 0x09.
        let pose = m.waypoints[0].pose.encode_to_vec();
        assert!(pose.iter().filter(|&&b| b == 0x09).count() >= 6);
        assert_eq!(pose[0], 0x09);
    }
}
