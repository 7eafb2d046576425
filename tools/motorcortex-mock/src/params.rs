//! The mock's parameter tree: ARM-95 paths with their types, and raw little-endian values.

use motorcortex::pb::{ParameterInfo, ParameterType, Unit, UserGroup};
use motorcortex::value::DataType;
use std::collections::HashMap;

pub const STATE_COMMAND: &str = "root/Logic/stateCommand";
pub const STATE: &str = "root/Logic/state";
pub const MODE_COMMAND: &str = "root/Logic/modeCommand";
pub const MODE: &str = "root/Logic/mode";
pub const INTERPRETER_COMMAND: &str = "root/MotionInterpreter/interpreterCommand";
pub const INTERPRETER_STATE: &str = "root/MotionInterpreter/actualStateOut";
pub const JOINTS_ACTUAL: &str = "root/ManipulatorControl/jointPositionsActual";
pub const JOINT_VELOCITIES_ACTUAL: &str = "root/ManipulatorControl/jointVelocitiesActual";
pub const JOINTS_TARGET: &str = "root/ManipulatorControl/jointPositionsTarget";
pub const TOOL_POSE_ACTUAL: &str = "root/ManipulatorControl/manipulatorToolPoseActual";
pub const HOST_JOINT_VELOCITY: &str = "root/ManipulatorControl/hostInJointVelocity";
/// Not seen in any public ARM-95 source: a joint position set-point input for streaming
/// drivers. Installations name their own; the driver reads the path from its configuration.
pub const HOST_JOINT_POSITION: &str = "root/ManipulatorControl/hostInJointPosition";
pub const TT_OFFSET: &str = "root/ManipulatorControl/mechanism/ttOffset";
pub const TT_UPDATE: &str = "root/ManipulatorControl/mechanism/update";
pub const FADE_TIME: &str = "root/ManipulatorControl/mechanism/tooltipFader/fadeTime";
pub const SEMI_AUTO_MAX_ACC: &str = "root/ManipulatorControl/semiAutoMotionGenerator/maxAcc";
pub const SEMI_AUTO_MAX_VEL: &str = "root/ManipulatorControl/semiAutoMotionGenerator/maxVel";
pub const SEMI_AUTO_TARGET: &str = "root/ManipulatorControl/semiAutoMotionGenerator/target";
pub const SEMI_AUTO_STATE: &str =
    "root/ManipulatorControl/semiAutoMotionGenerator/motionGenStateOut";
pub const ACTIVATE_SEMI_AUTO: &str = "root/ManipulatorControl/activateSemiAuto";
pub const ACTIVATE_MOVE_TO_START: &str = "root/ManipulatorControl/activateMoveToStart";
pub const GRIPPER: &str = "root/UserParameters/IO/Gripper";
pub const DUMMY_DOUBLE: &str = "root/Control/dummyDouble";
pub const DUMMY_INT: &str = "root/Control/dummyInt";
pub const DUMMY_STRING: &str = "root/Control/dummyString";

/// Robot-control state numbers (`root/Logic/state`).
pub mod state {
    pub const OFF: i32 = 1;
    pub const DISENGAGED: i32 = 2;
    pub const ENGAGED: i32 = 4;
    pub const FORCEDISENGAGED: i32 = 6;
    pub const ESTOP_OFF: i32 = 7;
    pub const DISENGAGED_TO_ENGAGED: i32 = 204;
}

/// Events written to `root/Logic/stateCommand`.
pub mod event {
    pub const GOTO_OFF: i32 = 0;
    pub const GOTO_DISENGAGED: i32 = 1;
    pub const GOTO_ENGAGED: i32 = 2;
    pub const FORCE_DISENGAGE: i32 = 10;
    pub const EMERGENCY_STOP: i32 = 20;
    pub const ACKNOWLEDGE_ERROR: i32 = 255;
}

#[derive(Debug, Clone)]
pub struct Param {
    pub info: ParameterInfo,
    pub value: Vec<u8>,
}

#[derive(Debug, Clone, Default)]
pub struct Tree {
    pub params: Vec<Param>,
    pub index: HashMap<String, usize>,
    pub hash: u32,
}

const OUTPUT: ParameterType = ParameterType::Output;
const INPUT: ParameterType = ParameterType::Input;
const PARAM: ParameterType = ParameterType::Parameter;

impl Tree {
    pub fn arm95(start: [f64; 6]) -> Self {
        let mut t = Tree::default();
        let f64s = |v: &[f64]| v.iter().flat_map(|x| x.to_le_bytes()).collect::<Vec<u8>>();
        let i32v = |v: i32| v.to_le_bytes().to_vec();
        let six = f64s(&[0.0; 6]);
        t.add(STATE_COMMAND, DataType::I32, 1, PARAM, Unit::Undefined, i32v(-1));
        t.add(STATE, DataType::I32, 1, OUTPUT, Unit::Undefined, i32v(state::OFF));
        t.add(MODE_COMMAND, DataType::I32, 1, PARAM, Unit::Undefined, i32v(0));
        t.add(MODE, DataType::I32, 1, OUTPUT, Unit::Undefined, i32v(1));
        t.add(INTERPRETER_COMMAND, DataType::I32, 1, PARAM, Unit::Undefined, i32v(0));
        t.add(INTERPRETER_STATE, DataType::I32, 1, OUTPUT, Unit::Undefined, i32v(0));
        t.add(JOINTS_ACTUAL, DataType::F64, 6, OUTPUT, Unit::Rad, f64s(&start));
        t.add(JOINT_VELOCITIES_ACTUAL, DataType::F64, 6, OUTPUT, Unit::RadSec, six.clone());
        t.add(JOINTS_TARGET, DataType::F64, 6, OUTPUT, Unit::Rad, f64s(&start));
        // A controller publishes the pose of the joints it starts at, not zeros until its first
        // cycle: a client that reads it at once must get the same answer as one that waits.
        let pose = f64s(&arm95_flange_pose(&start));
        t.add(TOOL_POSE_ACTUAL, DataType::F64, 6, OUTPUT, Unit::Undefined, pose);
        t.add(HOST_JOINT_VELOCITY, DataType::F64, 6, INPUT, Unit::RadSec, six.clone());
        t.add(HOST_JOINT_POSITION, DataType::F64, 6, INPUT, Unit::Rad, f64s(&start));
        t.add(TT_OFFSET, DataType::F64, 6, PARAM, Unit::Undefined, six.clone());
        t.add(TT_UPDATE, DataType::I32, 1, PARAM, Unit::Undefined, i32v(0));
        t.add(FADE_TIME, DataType::F64, 1, PARAM, Unit::Sec, f64s(&[0.05]));
        t.add(SEMI_AUTO_MAX_ACC, DataType::F64, 1, PARAM, Unit::RadSec2, f64s(&[1.0]));
        t.add(SEMI_AUTO_MAX_VEL, DataType::F64, 1, PARAM, Unit::RadSec, f64s(&[0.5]));
        t.add(SEMI_AUTO_TARGET, DataType::F64, 6, PARAM, Unit::Rad, f64s(&start));
        t.add(SEMI_AUTO_STATE, DataType::I32, 1, OUTPUT, Unit::Undefined, i32v(0));
        t.add(ACTIVATE_SEMI_AUTO, DataType::Bool, 1, PARAM, Unit::Undefined, vec![0]);
        t.add(ACTIVATE_MOVE_TO_START, DataType::I32, 1, PARAM, Unit::Undefined, i32v(0));
        t.add(GRIPPER, DataType::Bool, 1, PARAM, Unit::Undefined, vec![0]);
        t.add(DUMMY_DOUBLE, DataType::F64, 1, PARAM, Unit::Undefined, f64s(&[0.0]));
        t.add(DUMMY_INT, DataType::I32, 4, PARAM, Unit::Undefined, vec![0; 16]);
        t.add(DUMMY_STRING, DataType::String, 64, PARAM, Unit::Undefined, b"mock\0".to_vec());
        t.hash = t.shape_hash();
        t
    }

    fn add(
        &mut self,
        path: &str,
        ty: DataType,
        n: u32,
        pt: ParameterType,
        unit: Unit,
        value: Vec<u8>,
    ) {
        let size = ty.element_size().unwrap_or(1) as u32;
        let id = self.params.len() as u32 + 1;
        let info = ParameterInfo {
            id,
            data_type: ty.tag(),
            data_size: size,
            number_of_elements: n,
            flags: 0,
            permissions: if pt == OUTPUT { 0x124 } else { 0x1b6 },
            param_type: pt as i32,
            group_id: UserGroup::Operator as i32,
            unit: unit as i32,
            path: path.to_string(),
        };
        self.index.insert(path.to_string(), self.params.len());
        self.params.push(Param { info, value });
    }

    /// Changes only when the tree's shape does, as the controller's tree hash.
    fn shape_hash(&self) -> u32 {
        let mut h: u32 = 0x811c9dc5;
        for p in &self.params {
            for b in p.info.path.bytes().chain(p.info.data_type.to_le_bytes()) {
                h = (h ^ u32::from(b)).wrapping_mul(0x0100_0193);
            }
        }
        h
    }

    pub fn get(&self, path: &str) -> Option<&Param> {
        self.index.get(path).map(|&i| &self.params[i])
    }

    pub fn get_mut(&mut self, path: &str) -> Option<&mut Param> {
        self.index.get(path).map(|&i| &mut self.params[i])
    }

    pub fn f64s(&self, path: &str) -> Vec<f64> {
        self.get(path)
            .map(|p| {
                p.value
                    .chunks_exact(8)
                    .map(|c| f64::from_le_bytes(c.try_into().expect("8")))
                    .collect()
            })
            .unwrap_or_default()
    }

    pub fn i32(&self, path: &str) -> i32 {
        self.get(path)
            .and_then(|p| p.value.get(..4))
            .map(|b| i32::from_le_bytes(b.try_into().expect("4")))
            .unwrap_or_default()
    }

    pub fn bool(&self, path: &str) -> bool {
        self.get(path).and_then(|p| p.value.first()).is_some_and(|&b| b != 0)
    }

    /// Writes an internal value (outputs included), element count kept.
    pub fn put(&mut self, path: &str, value: Vec<u8>) {
        if let Some(p) = self.get_mut(path) {
            p.value = value;
        }
    }

    pub fn put_f64s(&mut self, path: &str, v: &[f64]) {
        self.put(path, v.iter().flat_map(|x| x.to_le_bytes()).collect());
    }

    pub fn put_i32(&mut self, path: &str, v: i32) {
        self.put(path, v.to_le_bytes().to_vec());
    }
}

/// ARM-95 forward kinematics (UR-type standard DH fitted to the public URDF), returning the
/// flange as [x, y, z, rz, ry, rx] (metres, Euler ZYX radians).
pub fn arm95_flange_pose(q: &[f64]) -> [f64; 6] {
    use std::f64::consts::{FRAC_PI_2, PI};
    let d = [0.170, 0.0, 0.0, 0.135, 0.110, 0.061];
    let a = [0.0, -0.45999, -0.37999, 0.0, 0.0, 0.0];
    let alpha = [FRAC_PI_2, 0.0, 0.0, FRAC_PI_2, -FRAC_PI_2, 0.0];
    let q = |i: usize| q.get(i).copied().unwrap_or(0.0);
    let theta = [q(0), -q(1) - FRAC_PI_2, -q(2), -q(3) - FRAC_PI_2, q(4), -q(5) + PI];
    let mut t =
        [[1.0, 0.0, 0.0, 0.0], [0.0, 1.0, 0.0, 0.0], [0.0, 0.0, 1.0, 0.0], [0.0, 0.0, 0.0, 1.0]];
    for i in 0..6 {
        let (ct, st, ca, sa) = (theta[i].cos(), theta[i].sin(), alpha[i].cos(), alpha[i].sin());
        let m = [
            [ct, -st * ca, st * sa, a[i] * ct],
            [st, ct * ca, -ct * sa, a[i] * st],
            [0.0, sa, ca, d[i]],
            [0.0, 0.0, 0.0, 1.0],
        ];
        let mut r = [[0.0; 4]; 4];
        for (row, rrow) in r.iter_mut().enumerate() {
            for (col, cell) in rrow.iter_mut().enumerate() {
                *cell = (0..4).map(|k| t[row][k] * m[k][col]).sum();
            }
        }
        t = r;
    }
    // Flange frame = DH frame 6 rotated by pi about x.
    for row in &mut t {
        row[1] = -row[1];
        row[2] = -row[2];
    }
    let rz = t[1][0].atan2(t[0][0]);
    let ry = (-t[2][0]).clamp(-1.0, 1.0).asin();
    let rx = t[2][1].atan2(t[2][2]);
    [t[0][3], t[1][3], t[2][3], rz, ry, rx]
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_tool_pose_is_the_start_joints_pose_before_the_first_cycle() {
        let start = [0.3, -1.2, 1.4, -1.6, 1.5, 0.2];
        let t = Tree::arm95(start);
        assert_eq!(t.f64s(TOOL_POSE_ACTUAL), arm95_flange_pose(&start).to_vec());
    }

    #[test]
    fn fk_matches_published_vectors() {
        let p = arm95_flange_pose(&[0.0; 6]);
        assert!(
            (p[0]).abs() < 1e-4 && (p[1] + 0.196).abs() < 1e-4 && (p[2] - 1.120).abs() < 1e-4,
            "{p:?}"
        );
        use std::f64::consts::FRAC_PI_2;
        let p = arm95_flange_pose(&[0.0, 0.0, FRAC_PI_2, 0.0, FRAC_PI_2, 0.0]);
        assert!(
            (p[0] - 0.490).abs() < 1e-3
                && (p[1] + 0.135).abs() < 1e-3
                && (p[2] - 0.569).abs() < 1e-3,
            "{p:?}"
        );
    }
}
