//! Pausing a drawing without ending it: the state a Pause and a Resume call share with the
//! executor thread, and the hold between them.
//!
//! A pause is a controlled stop (the same ramp along the path and pen lift as an abort) after
//! which the executor thread keeps the arm and the Draw stream and holds. While it holds it
//! watches the controller (a fault or a lost link still ends the drawing), the client's
//! stream, an abort and the pause limit. A Resume is answered by the holding thread itself,
//! after it has checked that the arm is still where it held and planned the rest of the
//! drawing from there, so a refusal (the arm was moved, the rest cannot be planned) leaves the
//! drawing paused and says why.

use std::sync::Mutex;
use std::time::{Duration, Instant};

use tokio::sync::{oneshot, watch};

use super::status::AgentError;
use crate::drivers::{Driver, DriverError};
use crate::model::{JOINTS, Joints};

/// Where a job stands with respect to pausing.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(super) enum Hold {
    /// Drawing (or planning).
    Running,
    /// A Pause was asked for; the arm is still coming to rest.
    Pausing,
    /// The arm holds with the pen up; a Resume starts again with stroke `stroke`.
    Paused { stroke: u32, since: Instant },
}

/// What a successful Resume reports.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(super) struct ResumeAck {
    pub stroke: u32,
    pub paused_s: f64,
}

pub(super) type ResumeReply = oneshot::Sender<Result<ResumeAck, AgentError>>;

/// Pause state of one job, shared by the gRPC calls and the executor thread.
#[derive(Debug)]
pub(super) struct PauseControl {
    pub hold: watch::Sender<Hold>,
    /// A Resume waiting for the holding thread's answer.
    resume: Mutex<Option<ResumeReply>>,
}

impl Default for PauseControl {
    fn default() -> Self {
        PauseControl { hold: watch::channel(Hold::Running).0, resume: Mutex::new(None) }
    }
}

impl PauseControl {
    pub fn hold(&self) -> Hold {
        *self.hold.borrow()
    }

    /// Hands a Resume to the holding thread; refused when another one is pending.
    pub fn submit_resume(&self, reply: ResumeReply) -> Result<(), AgentError> {
        let mut r = self.resume.lock().unwrap_or_else(|e| e.into_inner());
        if r.as_ref().is_some_and(|p| !p.is_closed()) {
            return Err(AgentError::NotPaused(
                "a Resume of this job is already in progress".into(),
            ));
        }
        *r = Some(reply);
        Ok(())
    }

    fn take_resume(&self) -> Option<ResumeReply> {
        self.resume.lock().unwrap_or_else(|e| e.into_inner()).take()
    }

    /// Refuses a Resume that arrives when the drawing has ended.
    pub fn refuse_pending(&self, why: &str) {
        if let Some(r) = self.take_resume() {
            let _ = r.send(Err(AgentError::NotPaused(why.to_string())));
        }
    }
}

/// Settings of the hold.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PauseSettings {
    /// A pause longer than this ends the drawing as aborted (pen up).
    pub max_pause: Duration,
    /// Largest per-joint distance (rad) between where the arm held and where it is at Resume.
    pub resume_tolerance_rad: f64,
}

impl Default for PauseSettings {
    fn default() -> Self {
        PauseSettings { max_pause: Duration::from_secs(900), resume_tolerance_rad: 0.01 }
    }
}

/// How a hold ended.
pub(super) enum HoldEnd<T> {
    /// Resumed: what `prepare` made for the rest of the drawing.
    Resume(T, ResumeAck),
    /// Aborted with the pen up (an abort, the pause limit, the client went away).
    Aborted(String),
    /// The controller failed while holding.
    Failed(DriverError),
}

/// How often the hold looks at the controller and at pending calls.
const HOLD_POLL: Duration = Duration::from_millis(5);

/// Holds the arm at `pose` until a Resume (checked and prepared with `prepare`), an abort
/// (`stop_reason`), the client leaving (`client_gone`), the pause limit or a controller
/// failure.
pub(super) fn hold<T>(
    driver: &mut dyn Driver,
    control: &PauseControl,
    stroke: u32,
    pose: Joints,
    settings: PauseSettings,
    stop_reason: &dyn Fn() -> Option<String>,
    client_gone: &dyn Fn() -> bool,
    prepare: &mut dyn FnMut() -> Result<T, AgentError>,
) -> HoldEnd<T> {
    let since = Instant::now();
    control.hold.send_replace(Hold::Paused { stroke, since });
    let mut fb = Vec::new();
    loop {
        if let Some(reason) = stop_reason() {
            return HoldEnd::Aborted(reason);
        }
        if client_gone() {
            return HoldEnd::Aborted("the client's Draw stream went away while paused".into());
        }
        fb.clear();
        let polled = Instant::now();
        if let Err(e) = driver.feedback(&mut fb, Some(polled + HOLD_POLL)) {
            return HoldEnd::Failed(e);
        }
        if since.elapsed() > settings.max_pause {
            return HoldEnd::Aborted(format!(
                "paused for longer than the agent's limit of {} s",
                settings.max_pause.as_secs()
            ));
        }
        let Some(reply) = control.take_resume() else {
            // A driver that returns at once with nothing must not make this a busy loop.
            if fb.is_empty() {
                std::thread::sleep(HOLD_POLL.saturating_sub(polled.elapsed()));
            }
            continue;
        };
        let actual = driver.last_actual();
        if let Err(e) = check_pose(&pose, actual.as_ref(), settings.resume_tolerance_rad) {
            tracing::info!(error = %e, "resume refused: the arm moved while paused");
            let _ = reply.send(Err(e));
            continue;
        }
        match prepare() {
            Ok(t) => {
                let ack = ResumeAck { stroke, paused_s: since.elapsed().as_secs_f64() };
                control.hold.send_replace(Hold::Running);
                let _ = reply.send(Ok(ack));
                return HoldEnd::Resume(t, ack);
            }
            Err(e) => {
                tracing::info!(error = %e, "resume refused: the rest of the drawing cannot start here");
                let _ = reply.send(Err(e));
            }
        }
    }
}

/// The start-pose check of a Resume: every joint within `tolerance` of where the arm held.
fn check_pose(held: &Joints, actual: Option<&Joints>, tolerance: f64) -> Result<(), AgentError> {
    let Some(actual) = actual else {
        return Err(AgentError::MovedWhilePaused(
            "the controller reports no joint positions, so the arm's pose cannot be checked".into(),
        ));
    };
    let (joint, gap) = (0..JOINTS)
        .map(|j| (j, (actual[j] - held[j]).abs()))
        .fold((0, 0.0), |a, b| if b.1 > a.1 || b.1.is_nan() { b } else { a });
    if gap.is_nan() || gap > tolerance {
        return Err(AgentError::MovedWhilePaused(format!(
            "joint {} is {gap:.4} rad from where the arm held when paused (tolerance \
             {tolerance} rad); move the arm back or abort the drawing",
            joint + 1
        )));
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_pose_check_names_the_joint_that_moved_most() {
        let held = [0.1, 0.2, 0.3, 0.0, 0.0, 0.0];
        assert!(check_pose(&held, Some(&held), 0.01).is_ok());
        let mut moved = held;
        moved[2] += 0.004;
        assert!(check_pose(&held, Some(&moved), 0.01).is_ok(), "within tolerance");
        moved[4] -= 0.05;
        let e = check_pose(&held, Some(&moved), 0.01).unwrap_err().to_string();
        assert!(e.contains("joint 5 is 0.0500 rad"), "{e}");
        assert!(check_pose(&held, None, 0.01).is_err());
        moved[0] = f64::NAN;
        assert!(check_pose(&held, Some(&moved), 0.01).is_err());
    }
}
