//! GeminiPainter robot agent: turns a canvas plan into a safe joint trajectory and draws it.
//!
//! # Layout
//! - [`motion`]: the planner's public face (plan → trajectory), used by the server and `plan`.
//! - `kinematics`, `calibration`, `toolpath`, `timing`, `safety`: the motion stack.
//! - [`render`]: ink rendering of what the pen tip pressed on the board.
//! - `server`, [`drivers`]: gRPC and the arm drivers (`sim`, `motorcortex`).

pub mod auth;
pub mod calibration;
pub mod cli;
pub mod config;
pub mod drivers;
pub mod executor;
pub mod kinematics;
pub mod motion;
pub mod offline;
pub mod render;
pub mod safety;
pub mod server;
pub mod timing;
pub mod toolpath;
