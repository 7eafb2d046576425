//! Configuration of a served agent: identity, driver, motion, the simulated arm's knobs, auth,
//! the bounds of what one Draw may ask for, and retention. Plain data; the command line builds
//! it from flags.

use std::time::Duration;

use super::conns::ConnLimits;
use super::pause::PauseSettings;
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
    /// Bearer token required on every call; `None` disables auth, which is refused on a
    /// non-loopback address unless `insecure_no_token` is set.
    pub token: Option<String>,
    /// Serve without a token on a non-loopback address (warned about every minute).
    pub insecure_no_token: bool,
    /// What one Draw may ask for.
    pub limits: PlanLimits,
    /// How many finished drawings GetDrawing can return (oldest dropped first).
    pub keep_drawings: usize,
    /// No feedback from the arm for this long while moving: stop and FAULT.
    pub watchdog: Duration,
    /// Resolution of the rendered drawing.
    pub px_per_mm: f64,
    /// How long a paused drawing may hold and how far the arm may be from where it held.
    pub pause: PauseSettings,
    /// TCP connections held at once, in all and per peer, and the preface deadline.
    pub conns: ConnLimits,
    /// A plan with more points than this starts drawing once its first strokes (about
    /// `PLAN_AHEAD_HEAD_POINTS`) are planned, the rest planned while the arm draws them; 0
    /// always plans the whole drawing first.
    pub plan_ahead_points: usize,
    /// Who says a fresh sheet is on the board; `None`: [`SheetChange::for_driver`].
    pub sheet_change: Option<SheetChange>,
}

/// Who says the sheet on the board is fresh before the next portrait is drawn on it.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum SheetChange {
    /// Nobody: every drawing goes onto whatever is on the board (a simulated arm, a roll of
    /// paper that feeds itself).
    Auto,
    /// The operator (the `SheetChanged` call, the operator page's "Fresh sheet"): after a
    /// drawing that put ink on the sheet, and once at start, new jobs are refused until then.
    Operator,
}

impl SheetChange {
    pub const ALL: [SheetChange; 2] = [SheetChange::Auto, SheetChange::Operator];

    pub fn as_str(self) -> &'static str {
        match self {
            SheetChange::Auto => "auto",
            SheetChange::Operator => "operator",
        }
    }

    /// One line for help texts.
    pub fn description(self) -> &'static str {
        match self {
            SheetChange::Auto => "draw every job on whatever is on the board (default for sim)",
            SheetChange::Operator => {
                "after each drawing, wait until the operator confirms a fresh sheet (default for \
                 a real arm)"
            }
        }
    }

    /// A real arm draws on real paper that somebody has to change; the simulated one does not.
    pub fn for_driver(driver: DriverKind) -> SheetChange {
        match driver {
            DriverKind::Sim => SheetChange::Auto,
            DriverKind::Motorcortex => SheetChange::Operator,
        }
    }
}

/// Points of the first part of a drawing planned ahead of the arm (whole strokes, at least
/// one): a few milliseconds of planning.
pub const PLAN_AHEAD_HEAD_POINTS: usize = 1_000;

/// How many of `strokes` to plan before the arm starts when the rest is planned while it
/// draws them: none (plan whole) unless the plan has more than `ahead_points` points (0:
/// never), else whole strokes up to `PLAN_AHEAD_HEAD_POINTS`, at least one and not all.
pub fn head_strokes(strokes: &[Vec<[f64; 2]>], ahead_points: usize) -> Option<usize> {
    let total: usize = strokes.iter().map(Vec::len).sum();
    if ahead_points == 0 || total <= ahead_points {
        return None;
    }
    let mut points = 0;
    let mut k = 0;
    while k < strokes.len() && (k == 0 || points + strokes[k].len() <= PLAN_AHEAD_HEAD_POINTS) {
        points += strokes[k].len();
        k += 1;
    }
    (k < strokes.len()).then_some(k)
}

/// Default of [`ServeConfig::plan_ahead_points`]: whole planning of this many points takes
/// ≈ 30 ms on one quiet core, so larger plans would keep the arm waiting longer than the 50 ms
/// it may wait, and a portrait (a few thousand points at most) is still planned whole, with
/// no stop at the top of a hop.
pub const PLAN_AHEAD_POINTS: usize = 4_000;

pub use crate::motion::PlanLimits;

/// The simulated arm's knobs (tests and demos).
#[derive(Debug, Clone, PartialEq)]
pub struct SimOptions {
    pub speed: f64,
    pub fail_after_s: Option<f64>,
    pub fail_after_cycles: Option<u64>,
    pub joint_fault_after_s: Option<f64>,
    /// Joint 1 is pushed 0.05 rad once the arm has had no set-point for this long (s).
    pub nudge_after_idle_s: Option<f64>,
}

impl Default for SimOptions {
    fn default() -> Self {
        SimOptions {
            speed: 1.0,
            fail_after_s: None,
            fail_after_cycles: None,
            joint_fault_after_s: None,
            nudge_after_idle_s: None,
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
            insecure_no_token: false,
            limits: PlanLimits::default(),
            keep_drawings: 16,
            watchdog: Duration::from_millis(150),
            px_per_mm: 4.0,
            pause: PauseSettings::default(),
            conns: ConnLimits::default(),
            plan_ahead_points: PLAN_AHEAD_POINTS,
            sheet_change: None,
        }
    }
}

impl Default for ServeConfig {
    fn default() -> Self {
        ServeConfig::new(MotionConfig::default())
    }
}
