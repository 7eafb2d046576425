//! Use cases on robots: register one (over the API or from `--robot` flags), and draw the
//! calibration test pattern on one.

use std::sync::Arc;
use std::time::Duration;

use tokio::sync::Notify;

use painter_proto::v1::DrawRequest;

use crate::config::RobotSpec;
use crate::fleet::{Agent, AgentClient, AgentError, Fleet, TestView, check_one};
use crate::model::{MAX_FOREIGN_TEXT, clean_text, now_ms, rfc3339};
use crate::pipeline::pattern::test_pattern;
use crate::store::{Store, StoreError};

/// Why a robot could not be registered.
#[derive(Debug, thiserror::Error)]
pub enum RegisterError {
    #[error(transparent)]
    Agent(#[from] AgentError),
    #[error(transparent)]
    Store(#[from] StoreError),
    #[error("robot {address}: {source}")]
    Flagged { address: String, source: Box<RegisterError> },
    /// The address is outside the robot networks (or does not resolve): the details are for
    /// the log, not for the caller.
    #[error("robot address not allowed: {0}")]
    NotAllowed(String),
    /// Another robot already has this id.
    #[error("the robot id {0} is taken")]
    IdTaken(String),
}

/// The robot use cases over their dependencies; cheap to clone.
#[derive(Debug, Clone)]
pub struct Robots {
    pub store: Store,
    pub fleet: Fleet,
    pub rpc_timeout: Duration,
    /// Woken when a robot becomes usable, so the dispatcher looks at once.
    pub wake_dispatch: Arc<Notify>,
}

fn slug(address: &str) -> String {
    let rest = address.split_once("://").map(|(_, r)| r).unwrap_or(address);
    let s: String = rest.chars().map(|c| if c.is_ascii_alphanumeric() { c } else { '-' }).collect();
    format!("robot-{}", s.trim_matches('-'))
}

impl Robots {
    /// Registers the robots of the database (added over the API) and of `--robot` flags.
    pub async fn register_configured(&self, flagged: &[RobotSpec]) -> Result<(), RegisterError> {
        let addresses: Vec<&str> = flagged.iter().map(|r| r.address.as_str()).collect();
        // Instances sharing a database share the fleet: another instance's `--robot` flags
        // are robots of this one too, and not this run's to forget.
        let shared = self.store.is_shared();
        for row in self.store.robots().await? {
            if row.source == "flag" && !shared && !addresses.contains(&row.address.as_str()) {
                // A flag robot of an earlier run that this run was not given.
                self.store.delete_robot(&row.id).await?;
                continue;
            }
            if row.source == "api" || shared {
                self.fleet.add(&row.id, &row.address, row.token.as_deref(), &row.source).map_err(
                    |e| RegisterError::Flagged {
                        address: row.address.clone(),
                        source: Box::new(e.into()),
                    },
                )?;
            }
        }
        let registered = futures::future::join_all(
            flagged
                .iter()
                .map(|spec| self.register(None, &spec.address, spec.token.as_deref(), "flag")),
        )
        .await;
        for (spec, r) in flagged.iter().zip(registered) {
            r.map_err(|e| RegisterError::Flagged {
                address: spec.address.clone(),
                source: Box::new(e),
            })?;
        }
        crate::fleet::check_all(&self.fleet).await;
        Ok(())
    }

    /// Adds (or updates) the robot at `address` in the store and the fleet; returns its id: the
    /// given one, the one it already had, the agent's own robot id when free, or one made from
    /// the address.
    /// Every address `address` resolves to must lie in the allowed networks: a registration
    /// must not make the service probe the venue's network (or anything else) for a caller.
    pub async fn check_allowed(&self, address: &str) -> Result<(), RegisterError> {
        self.fleet
            .dialer("api")
            .addresses(address)
            .await
            .map(|_| ())
            .map_err(|e| RegisterError::NotAllowed(e.to_string()))
    }

    pub async fn register(
        &self,
        id: Option<&str>,
        address: &str,
        token: Option<&str>,
        source: &str,
    ) -> Result<String, RegisterError> {
        if source == "api" {
            self.check_allowed(address).await?;
        }
        let known =
            self.store.robots().await?.into_iter().find(|r| r.address == address).map(|r| r.id);
        let chosen = match (known, id) {
            (Some(k), _) => k,
            (None, Some(i)) => i.to_string(),
            (None, None) => {
                let probe = AgentClient::with_dialer(
                    address,
                    token,
                    self.rpc_timeout,
                    self.fleet.dialer(source),
                )?;
                let taken = self.store.robots().await?;
                match probe.info().await {
                    Ok(info)
                        if crate::model::valid_robot_id(&info.robot_id)
                            && !taken.iter().any(|r| r.id == info.robot_id) =>
                    {
                        info.robot_id
                    }
                    _ => slug(address),
                }
            }
        };
        let row = match self.store.upsert_robot(&chosen, address, token, source).await {
            Err(StoreError::Conflict) => return Err(RegisterError::IdTaken(chosen)),
            r => r?,
        };
        self.fleet.add(&row.id, &row.address, row.token.as_deref(), source)?;
        // First look right away, so a new robot is usable without waiting for the health loop.
        if let Some(c) = self.fleet.client(&row.id) {
            match c.info().await {
                Ok(info) => {
                    self.fleet.record_ok(&row.id, &info);
                    self.wake_dispatch.notify_one();
                }
                Err(e) => {
                    self.fleet.record_failure(&row.id, &e.to_string());
                }
            }
        }
        tracing::info!(robot = %row.id, address, source, "robot registered");
        Ok(row.id)
    }
}

/// Why a test pattern was not started.
#[derive(Debug, thiserror::Error)]
pub enum TestError {
    #[error("no such robot")]
    NotFound,
    /// Drawing, faulted, unchecked, driven by another instance, or waiting for a fresh sheet.
    #[error("{0}")]
    NotFree(String),
}

impl Robots {
    /// Draws the calibration test pattern on robot `id` (idle, its sheet fresh), in the
    /// background: returns at once with the record [`Fleet::view`] then follows. The robot
    /// is reserved as for a job, so the dispatcher gives it none meanwhile; the agent's own
    /// checks (busy, the sheet, limits) still decide.
    pub fn start_test_pattern(&self, id: &str, stall: Duration) -> Result<TestView, TestError> {
        let view = self.fleet.view(id).ok_or(TestError::NotFound)?;
        if view.sheet_used {
            return Err(TestError::NotFree(format!(
                "Robot {id} waits for a fresh sheet; confirm it first."
            )));
        }
        let Some(canvas) = self.fleet.candidates().into_iter().find(|c| c.id == id) else {
            return Err(TestError::NotFree(if view.driven_here == Some(false) {
                format!("Robot {id} is driven by another service instance; ask that one.")
            } else {
                format!("Robot {id} is not free to draw (it is {}).", view.state)
            }));
        };
        let strokes = test_pattern(canvas.canvas.width_mm, canvas.canvas.height_mm);
        if strokes.is_empty() {
            return Err(TestError::NotFree(format!("Robot {id}'s canvas is too small.")));
        }
        let client = self.fleet.client(id).ok_or(TestError::NotFound)?;
        let test_id = format!("test-{}", uuid::Uuid::new_v4());
        if !self.fleet.reserve(id, &test_id) {
            return Err(TestError::NotFree(format!("Robot {id} was just given other work.")));
        }
        let test = TestView {
            id: test_id.clone(),
            state: "drawing".into(),
            strokes_done: 0,
            strokes_total: strokes.len() as u32,
            error: None,
            started_at: rfc3339(now_ms()),
        };
        self.fleet.set_test(id, test.clone());
        let req = DrawRequest {
            job_id: test_id.clone(),
            plan: Some(painter_proto::v1::CanvasPlan::from_points(
                [canvas.canvas.width_mm, canvas.canvas.height_mm],
                [0.0, 0.0],
                &strokes,
            )),
            pen: None,
            first_stroke: 0,
            fence_token: canvas.fence,
        };
        let (fleet, robot, wake) = (self.fleet.clone(), id.to_string(), self.wake_dispatch.clone());
        let started = test.clone();
        let span = tracing::info_span!("test_pattern", robot = %id, test = %test_id);
        let run = async move {
            let mut update = |t: &mut TestView| fleet.set_test(&robot, t.clone());
            let ended = follow_test(&*client, req, stall, &mut update, started.clone()).await;
            tracing::info!(state = %ended.state, strokes = ended.strokes_done, "test pattern ended");
            fleet.set_test(&robot, ended);
            fleet.release(&robot, &started.id);
            // Look at the robot now, so a job waiting for it goes as soon as it is free.
            check_one(&fleet, &robot).await;
            wake.notify_one();
        };
        tokio::spawn(tracing::Instrument::instrument(run, span));
        Ok(test)
    }
}

/// Reads a test pattern's Draw stream to its end, reporting progress through `update`; no
/// event for `stall` ends it as failed (dropping the stream stops the arm).
async fn follow_test(
    client: &dyn Agent,
    req: DrawRequest,
    stall: Duration,
    update: &mut (dyn FnMut(&mut TestView) + Send),
    mut t: TestView,
) -> TestView {
    use futures::StreamExt as _;
    use painter_proto::v1::draw_event::Event;
    // How it ended, and why in the robot's words (bounded, control characters removed).
    let end = |mut t: TestView, state: &str, why: &str| {
        t.state = state.into();
        t.error = Some(clean_text(why, MAX_FOREIGN_TEXT));
        t
    };
    let mut stream = match client.draw(req, stall).await {
        Ok(s) => s,
        Err(e) => return end(t, "failed", &format!("The robot refused the test pattern: {e}")),
    };
    // A slow move to the start, announced, is waited out (up to ten minutes).
    let mut wait = stall;
    loop {
        match tokio::time::timeout(wait, stream.next()).await {
            Ok(Some(Ok(ev))) => match ev.event {
                Some(Event::Approaching(a)) if a.duration_s.is_finite() && a.duration_s >= 0.0 => {
                    wait = stall + Duration::from_secs_f64(a.duration_s.min(600.0));
                }
                Some(Event::StrokeFinished(f)) => {
                    wait = stall;
                    t.strokes_done = (f.index + 1).min(t.strokes_total);
                    update(&mut t);
                }
                Some(Event::Done(_)) => {
                    t.state = "done".into();
                    t.strokes_done = t.strokes_total;
                    return t;
                }
                Some(Event::Aborted(a)) => return end(t, "aborted", &a.reason),
                Some(Event::Failed(f)) => {
                    return end(t, "failed", &format!("{}: {}", f.code, f.message));
                }
                _ => {}
            },
            Ok(Some(Err(e))) => {
                return end(t, "failed", &format!("The robot's stream failed: {e}"));
            }
            Ok(None) => return end(t, "failed", "The robot ended the stream without finishing."),
            Err(_) => {
                let why = format!("No word from the robot for {} s.", wait.as_secs());
                return end(t, "failed", &why);
            }
        }
    }
}
