//! The ARM-95's Vectioneer Motorcortex controller: joint set-points streamed one per
//! controller frame over the Motorcortex protocol (the `motorcortex` crate).
//!
//! The [`Driver`] trait is synchronous and runs on the executor thread; the protocol client is
//! async. A dedicated thread runs a single-threaded tokio runtime with the link task
//! ([`link`]); the two sides share a small state under one mutex with a condvar: a bounded
//! look-ahead queue of set-points (the executor blocks while it is full, which paces it to the
//! controller) and the feedback of every frame. The link writes exactly one queued set-point per
//! joint frame the controller publishes, so the controller's own cycle paces the stream.
//!
//! Streaming rather than motion programs: our planner already produces a time-optimal, blended,
//! limit-checked joint trajectory at the controller rate, with its own controlled stop (a ramp
//! along the path and a pen lift). A motion program would hand the timing to the controller's
//! interpreter (MoveJ/MoveL blends of its own), so the drawn line and its progress would no
//! longer be the planned ones, and an abort would be the interpreter's stop instead of the
//! along-the-path ramp.

pub mod config;
mod link;
pub mod probe;

use std::collections::VecDeque;
use std::sync::{Arc, Condvar, Mutex, MutexGuard};
use std::time::{Duration, Instant};

use super::{Driver, DriverError, DriverFault, DriverKind, Feedback, StartPolicy};
use crate::model::{JOINTS, JointLimits, Joints};
pub use config::{ConfigError, McConfig, McPaths};

/// Frames kept for a caller that does not read them (the executor reads every cycle).
const FEEDBACK_CAP: usize = 4096;

/// The robot_control states the driver acts on.
pub(crate) mod state {
    pub const OFF: i32 = 1;
    pub const DISENGAGED: i32 = 2;
    pub const ENGAGED: i32 = 4;
    pub const FORCEDISENGAGED: i32 = 6;
    pub const ESTOP_OFF: i32 = 7;
    pub const TO_ESTOP: i32 = 700;
    pub const RESET_ESTOP: i32 = 701;

    /// States an emergency stop holds the arm in.
    pub fn is_estop(s: i32) -> bool {
        matches!(s, ESTOP_OFF | TO_ESTOP | RESET_ESTOP)
    }
}

/// Events written to the state command.
pub(crate) mod event {
    pub const GOTO_ENGAGED: i32 = 2;
    pub const ACKNOWLEDGE_ERROR: i32 = 255;
}

pub(crate) fn fault(code: &'static str, message: impl Into<String>) -> DriverError {
    DriverError::Fault(DriverFault { code, message: message.into() })
}

/// The job error of a controller whose frames or replies stopped.
pub(crate) fn controller_lost(message: impl Into<String>) -> DriverError {
    fault("controller_lost", message)
}

/// Timing of one streamed set-point, for benchmarks.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SetpointTrace {
    pub seq: u64,
    /// When the executor handed it to [`Driver::command`].
    pub queued_at: Instant,
    /// When the joint frame that released it arrived.
    pub frame_at: Instant,
    /// When the controller acknowledged the write.
    pub written_at: Instant,
}

/// What both sides of the driver share.
#[derive(Debug, Default)]
pub(crate) struct Stream {
    pub queue: VecDeque<(u64, Joints, Instant)>,
    pub feedback: VecDeque<Feedback>,
    pub last_actual: Option<Joints>,
    pub last_frame_at: Option<Instant>,
    pub state: Option<i32>,
    /// Sticky until the next engage.
    pub fault: Option<DriverError>,
    /// Engaged for a set-point stream: frames are watched and set-points written.
    pub active: bool,
    /// The last set-point the controller accepted.
    pub written: Option<u64>,
    pub trace: Option<Vec<SetpointTrace>>,
}

#[derive(Debug, Default)]
pub(crate) struct Shared {
    st: Mutex<Stream>,
    cv: Condvar,
}

impl Shared {
    pub fn lock(&self) -> MutexGuard<'_, Stream> {
        self.st.lock().unwrap_or_else(|e| e.into_inner())
    }
    pub fn notify(&self) {
        self.cv.notify_all();
    }
    /// Waits for a change until `deadline`; false when it passed.
    fn wait_until<'a>(
        &self,
        g: MutexGuard<'a, Stream>,
        deadline: Instant,
    ) -> (MutexGuard<'a, Stream>, bool) {
        let now = Instant::now();
        if now >= deadline {
            return (g, false);
        }
        let (g, _) = self.cv.wait_timeout(g, deadline - now).unwrap_or_else(|e| e.into_inner());
        (g, true)
    }
}

/// A request from the driver to its link task.
pub(crate) enum Ctl {
    Engage {
        divider: u32,
        deadline: Instant,
        reply: std::sync::mpsc::SyncSender<Result<Joints, DriverError>>,
    },
    Shutdown,
}

/// A connected, logged-in Motorcortex link driven through the [`Driver`] trait.
pub struct MotorcortexDriver {
    cfg: McConfig,
    limits: JointLimits,
    shared: Arc<Shared>,
    ctl: tokio::sync::mpsc::Sender<Ctl>,
    cycle_s: f64,
    /// The last set-point queued, to refuse jumps.
    last_queued: Option<Joints>,
}

impl std::fmt::Debug for MotorcortexDriver {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("MotorcortexDriver").field("url", &self.cfg.url).finish_non_exhaustive()
    }
}

impl MotorcortexDriver {
    /// Connects, logs in, reads the tree and checks every configured path exists. Login,
    /// certificate and missing-path failures are errors here, before the agent serves.
    pub fn connect(cfg: McConfig, limits: JointLimits) -> Result<Self, DriverError> {
        let opts = cfg.connect_options().map_err(|e| DriverError::Refused(e.to_string()))?;
        let shared = Arc::new(Shared::default());
        let (ctl_tx, ctl_rx) = tokio::sync::mpsc::channel(4);
        let (ready_tx, ready_rx) = std::sync::mpsc::sync_channel(1);
        let link_cfg = cfg.clone();
        let link_shared = shared.clone();
        std::thread::Builder::new()
            .name("mcx-link".into())
            .spawn(move || link::run(link_cfg, opts, link_shared, ctl_rx, ready_tx))
            .map_err(|e| DriverError::Disconnected(format!("cannot start the link thread: {e}")))?;
        let wait = cfg.connect_timeout * 2 + cfg.request_timeout * 4 + Duration::from_secs(2);
        match ready_rx.recv_timeout(wait) {
            Ok(Ok(())) => {}
            Ok(Err(e)) => return Err(e),
            Err(_) => {
                return Err(DriverError::Disconnected(format!(
                    "no answer from {} within {wait:?}",
                    cfg.url
                )));
            }
        }
        Ok(MotorcortexDriver { cfg, limits, shared, ctl: ctl_tx, cycle_s: 0.0, last_queued: None })
    }

    /// Records the timing of every set-point from now on (benchmarks).
    pub fn enable_trace(&self) {
        self.shared.lock().trace = Some(Vec::new());
    }

    /// The timings recorded since [`Self::enable_trace`].
    pub fn take_trace(&self) -> Vec<SetpointTrace> {
        self.shared.lock().trace.as_mut().map(std::mem::take).unwrap_or_default()
    }

    /// The controller state of the last frame.
    pub fn controller_state(&self) -> Option<i32> {
        self.shared.lock().state
    }

    fn divider_for(&self, cycle_s: f64) -> Result<u32, DriverError> {
        let ratio = self.cfg.controller_base_hz * cycle_s;
        let divider = ratio.round();
        if !(cycle_s.is_finite() && cycle_s > 0.0)
            || divider < 1.0
            || (ratio - divider).abs() > 0.01 * divider
        {
            return Err(DriverError::Refused(format!(
                "a trajectory sampled at {:.1} Hz cannot be streamed by a controller cycling at \
                 {} Hz (the rate must divide it; set --controller-hz)",
                1.0 / cycle_s,
                self.cfg.controller_base_hz
            )));
        }
        Ok(divider as u32)
    }

    /// Refuses a set-point that would make any joint move faster than its limit allows.
    fn check_step(&self, q: &Joints, prev: &Joints) -> Result<(), DriverError> {
        for j in 0..JOINTS {
            if !q[j].is_finite() {
                return Err(DriverError::Refused(format!(
                    "set-point joint {} is not finite",
                    j + 1
                )));
            }
            let allowed = self.limits.velocity[j] * self.cycle_s * 1.5 + 1e-6;
            let step = (q[j] - prev[j]).abs();
            if step > allowed {
                return Err(DriverError::Refused(format!(
                    "set-point jumps joint {} by {step:.4} rad in one cycle (at most {allowed:.4})",
                    j + 1
                )));
            }
            if q[j] < self.limits.position_min[j] || q[j] > self.limits.position_max[j] {
                return Err(DriverError::Refused(format!(
                    "set-point joint {} at {:.4} rad is outside its limits",
                    j + 1,
                    q[j]
                )));
            }
        }
        Ok(())
    }

    fn lost_if_silent(&self, st: &mut Stream) -> Option<DriverError> {
        let silent = st.last_frame_at.is_none_or(|t| t.elapsed() > self.cfg.watchdog);
        if st.active && silent {
            let e = controller_lost(format!(
                "no joint frame from the controller for more than {} ms",
                self.cfg.watchdog.as_millis()
            ));
            st.fault = Some(e.clone());
            st.active = false;
            st.queue.clear();
            return Some(e);
        }
        None
    }
}

impl Drop for MotorcortexDriver {
    fn drop(&mut self) {
        let _ = self.ctl.try_send(Ctl::Shutdown);
    }
}

impl Driver for MotorcortexDriver {
    fn kind(&self) -> DriverKind {
        DriverKind::Motorcortex
    }

    fn engage(&mut self, cycle_s: f64, deadline: Instant) -> Result<Joints, DriverError> {
        let divider = self.divider_for(cycle_s)?;
        // Brakes may take longer to release than a caller's generic deadline.
        let deadline = deadline.max(Instant::now() + self.cfg.engage_timeout);
        let (reply, rx) = std::sync::mpsc::sync_channel(1);
        self.ctl
            .try_send(Ctl::Engage { divider, deadline, reply })
            .map_err(|_| DriverError::Disconnected("the controller link is not running".into()))?;
        let wait = deadline.saturating_duration_since(Instant::now()) + Duration::from_secs(1);
        let q = rx
            .recv_timeout(wait)
            .map_err(|_| DriverError::Timeout("engaging the arm took too long".into()))??;
        self.cycle_s = cycle_s;
        self.last_queued = None;
        Ok(q)
    }

    fn command(&mut self, seq: u64, q: &Joints, deadline: Instant) -> Result<(), DriverError> {
        let mut st = self.shared.lock();
        if let Some(e) = &st.fault {
            return Err(e.clone());
        }
        if !st.active {
            return Err(DriverError::Disconnected("the arm is not engaged".into()));
        }
        let prev = match self.last_queued {
            Some(p) => p,
            None => {
                let actual = st.last_actual.ok_or_else(|| {
                    DriverError::Disconnected("no joint frame from the controller yet".into())
                })?;
                // The first set-point of a stream starts where the arm is.
                let far = (0..JOINTS).map(|j| (q[j] - actual[j]).abs()).fold(0.0, f64::max);
                if far > self.cfg.start_tolerance_rad {
                    return Err(DriverError::Refused(format!(
                        "the first set-point is {far:.4} rad from the actual joints (tolerance \
                         {} rad)",
                        self.cfg.start_tolerance_rad
                    )));
                }
                actual
            }
        };
        self.check_step(q, &prev)?;
        while st.queue.len() >= self.cfg.lookahead {
            if let Some(e) = &st.fault {
                return Err(e.clone());
            }
            if let Some(e) = self.lost_if_silent(&mut st) {
                return Err(e);
            }
            let (g, more) = self.shared.wait_until(st, deadline);
            st = g;
            if !more {
                if let Some(e) = self.lost_if_silent(&mut st) {
                    return Err(e);
                }
                return Err(DriverError::Timeout("the controller took no set-point".into()));
            }
        }
        if let Some(e) = &st.fault {
            return Err(e.clone());
        }
        st.queue.push_back((seq, *q, Instant::now()));
        drop(st);
        self.last_queued = Some(*q);
        Ok(())
    }

    fn feedback(
        &mut self,
        out: &mut Vec<Feedback>,
        deadline: Option<Instant>,
    ) -> Result<(), DriverError> {
        let mut st = self.shared.lock();
        loop {
            if !st.feedback.is_empty() {
                out.extend(st.feedback.drain(..));
                return Ok(());
            }
            if let Some(e) = &st.fault {
                return Err(e.clone());
            }
            if let Some(e) = self.lost_if_silent(&mut st) {
                return Err(e);
            }
            let Some(deadline) = deadline else { return Ok(()) };
            let (g, more) = self.shared.wait_until(st, deadline);
            st = g;
            if !more {
                return Ok(());
            }
        }
    }

    fn stop(&mut self) {
        // Streaming stops: the controller holds the last set-point it took. Nothing is written
        // (the link may be dead, and after an emergency stop nothing may be).
        let mut st = self.shared.lock();
        st.queue.clear();
        st.active = false;
        drop(st);
        self.shared.notify();
        self.last_queued = None;
    }

    fn last_actual(&self) -> Option<Joints> {
        self.shared.lock().last_actual
    }

    fn start_policy(&self) -> StartPolicy {
        StartPolicy {
            tolerance_rad: self.cfg.start_tolerance_rad,
            move_to_start: self.cfg.move_to_start,
            speed_scale: self.cfg.move_to_start_speed_scale,
        }
    }
}

pub(crate) fn push_feedback(st: &mut Stream, f: Feedback) {
    if st.feedback.len() >= FEEDBACK_CAP {
        st.feedback.pop_front();
    }
    st.feedback.push_back(f);
}
