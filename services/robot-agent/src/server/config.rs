//! Configuration of a served agent: identity, driver, motion, the simulated arm's knobs, auth
//! and retention. Plain data; the command line builds it from flags.

use std::time::Duration;

use crate::drivers::DriverKind;
use crate::drivers::motorcortex::McConfig;
use crate::motion::MotionConfig;

/// Everything `robot-agent serve` is configured with.
#[derive(Debug, Clone)]
pub struct ServeConfig {
    /// Defaults to `<hostname>-<port>`.
    pub robot_id: Option<String>,
    pub driver: DriverKind,
    pub motion: MotionConfig,
    pub sim: SimOptions,
    /// The controller link of `--driver motorcortex` (the config file's `[motorcortex]`).
    pub motorcortex: Option<McConfig>,
    /// Bearer token required on every call; `None` disables auth.
    pub token: Option<String>,
    /// How many finished drawings GetDrawing can return (oldest dropped first).
    pub keep_drawings: usize,
    /// No feedback from the arm for this long while moving: stop and FAULT.
    pub watchdog: Duration,
    /// Resolution of the rendered drawing.
    pub px_per_mm: f64,
}

/// The simulated arm's knobs (tests and demos).
#[derive(Debug, Clone, PartialEq)]
pub struct SimOptions {
    pub speed: f64,
    pub fail_after_s: Option<f64>,
    pub fail_after_cycles: Option<u64>,
    pub joint_fault_after_s: Option<f64>,
}

impl Default for SimOptions {
    fn default() -> Self {
        SimOptions {
            speed: 1.0,
            fail_after_s: None,
            fail_after_cycles: None,
            joint_fault_after_s: None,
        }
    }
}

impl ServeConfig {
    /// The defaults, with the given motion settings.
    pub fn new(motion: MotionConfig) -> Self {
        ServeConfig {
            robot_id: None,
            driver: DriverKind::Sim,
            motion,
            sim: SimOptions::default(),
            motorcortex: None,
            token: None,
            keep_drawings: 16,
            watchdog: Duration::from_millis(150),
            px_per_mm: 4.0,
        }
    }
}

impl Default for ServeConfig {
    fn default() -> Self {
        ServeConfig::new(MotionConfig::default())
    }
}
