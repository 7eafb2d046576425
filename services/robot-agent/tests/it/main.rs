//! The robot-agent integration tests, one binary: the motion stack (kinematics, calibration,
//! planning), controlled stops on the simulated arm, offline planning, the gRPC agent in this
//! process and the real `robot-agent` binary, and hostile clients of both.

mod support;

mod agent_binary;
mod ahead;
mod calibration;
mod conns;
mod grpc;
mod hostile;
mod kinematics;
mod motion;
mod motorcortex;
mod offline;
mod pause;
mod sheet;
mod sim_abort;
mod teach;
