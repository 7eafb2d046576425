//! GeminiPainter robot agent: turns a canvas plan into a safe joint trajectory and draws it.
//!
//! Modules are private and layered one way (`layers.toml`, bottom first): `model` (joints,
//! limits, trajectory) → `kinematics`, `calibration` → `toolpath`, `timing`, `safety` →
//! `motion` (the planner) → `drivers`, `render`, `auth` → `executor` (one drawing on one
//! driver) → `server` (gRPC), `offline` (`plan`), `teach` (calibration from the arm) → `cli`. What other crates, the binary, tests
//! and benches use is re-exported here.

mod auth;
mod calibration;
mod cli;
mod drivers;
mod executor;
mod kinematics;
mod model;
mod motion;
mod offline;
mod render;
mod safety;
mod server;
mod teach;
mod timing;
mod toolpath;

// Shared model types.
pub use model::{BoardFrame, Contact, JOINTS, JointLimits, Joints, Phase, Trajectory};

// The motion stack.
pub use calibration::{
    Board, CalibrationError, CalibrationFile, Corner, SPRING_TRAVEL_MM, TOOL_OFFSET_TOLERANCE_MM,
    calibration_template, taught_corners, taught_tool_offset, with_corner, with_tool_offset,
};
pub use kinematics::{FK_CHECK_M, IkFailure, IkSolution, Pose, UrArm, joint_distance};
pub use motion::{
    Hover, InvalidSetting, LiftError, MotionConfig, MotionError, MotionPlanner, PenOverrides,
    PlanBudget, RobotModel, SingularityKind, default_board,
};
pub use safety::{SafetyThresholds, Violation, check_samples};
pub use toolpath::{BlendError, PathGrid, auto_radii, blended_grid, validate_radii};

// Drawing on an arm.
pub use drivers::motorcortex::config::CertPin;
pub use drivers::motorcortex::probe::{
    ProbeReport, ReadJointsError, STILL_FOR, STILL_RAD, probe as probe_controller,
    read_joints_at_rest,
};
pub use drivers::motorcortex::{ConfigError, McConfig, McPaths, MotorcortexDriver, SetpointTrace};
pub use drivers::sim::{SimConfig, SimDriver};
pub use drivers::{Driver, DriverError, DriverFault, DriverKind, Feedback, StartPolicy};
pub use executor::{
    ArmModel, ExecSettings, Execution, Outcome, Progress, ProgressSink, StopSignal, execute,
};
pub use render::{InkCanvas, render_trajectory};

// Front ends.
pub use cli::main;
pub use offline::{OfflineError, PlanJob, TrajectoryJson, plan_command};
pub use server::{
    AgentService, App, BuildError, ConnLimits, PLAN_AHEAD_POINTS, PauseSettings, PeerNet,
    PlanLimits, PlanningStats, RunningAgent, ServeConfig, ServeError, SheetChange, SimOptions,
    head_strokes, serve, spawn,
};
pub use teach::{BoardCheck, MIN_CORNER_GAP_MM, TeachError, TeachJob, TeachReport, teach};
