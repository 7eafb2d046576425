//! Use cases on jobs: submit an upload, cancel a job; and what they share with the workers
//! (the wake-ups between stages, the registry of drawings in progress).

use std::collections::HashMap;
use std::sync::atomic::{AtomicI64, Ordering};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use bytes::Bytes;
use tokio::sync::{Notify, Semaphore};
use tokio_util::sync::CancellationToken;
use tracing::Instrument;

use crate::fleet::Fleet;
use crate::metrics::Metrics;
use crate::model::{JobState, Place, Places};
use crate::stages::{Rejection, Stages};
use crate::store::{
    CancelOutcome, Inserted, JobRow, NewJob, RestartOutcome, RetryOutcome, Store, StoreError,
};

/// Why an operator's Pause or Resume was refused.
#[derive(Debug, thiserror::Error)]
pub enum HoldError {
    #[error("No such job.")]
    NotFound,
    #[error("The job is {0}; only a drawing can be paused or resumed.")]
    NotDrawing(JobState),
    #[error("The drawing is not paused.")]
    NotPaused,
    #[error("The robot {0} that draws this job is not in the fleet any more.")]
    NoRobot(String),
    /// The agent refused (its message says why: not drawing there, the arm was moved, …).
    #[error("{0}")]
    Refused(String),
    #[error("The robot did not answer: {0}")]
    Unreachable(String),
    #[error(transparent)]
    Store(#[from] StoreError),
}

/// Wake-ups between stages, so a job moves on at once instead of at the next poll.
#[derive(Debug, Clone, Default)]
pub struct Wakers {
    pub sketch: Arc<Notify>,
    pub plan: Arc<Notify>,
    pub dispatch: Arc<Notify>,
}

/// Drawings in progress in this process, by job id: cancelling one's token stops its robot.
/// Also the jobs whose robot was lost mid-drawing, held back until that arm has surely
/// stopped.
#[derive(Debug, Clone, Default)]
pub struct Draws {
    running: Arc<Mutex<HashMap<String, CancellationToken>>>,
    held: Arc<Mutex<HashMap<String, Instant>>>,
    /// Jobs already told that no robot's canvas holds them.
    unfit: Arc<Mutex<std::collections::HashSet<String>>>,
}

impl Draws {
    fn map(&self) -> std::sync::MutexGuard<'_, HashMap<String, CancellationToken>> {
        self.running.lock().unwrap_or_else(|e| e.into_inner())
    }

    /// Keeps `job_id` from being dispatched again before `until`.
    pub fn hold(&self, job_id: &str, until: Instant) {
        let mut held = self.held.lock().unwrap_or_else(|e| e.into_inner());
        let now = Instant::now();
        held.retain(|_, t| *t > now);
        held.insert(job_id.to_string(), until);
    }

    /// Whether `job_id` is held back now.
    pub fn held(&self, job_id: &str) -> bool {
        let held = self.held.lock().unwrap_or_else(|e| e.into_inner());
        held.get(job_id).is_some_and(|t| *t > Instant::now())
    }

    /// Whether this is the first time `job_id` is found to fit no robot's canvas (so that
    /// it is told once, not every dispatch round).
    pub fn first_unfit(&self, job_id: &str) -> bool {
        let mut told = self.unfit.lock().unwrap_or_else(|e| e.into_inner());
        if told.len() >= 10_000 {
            told.clear();
        }
        told.insert(job_id.to_string())
    }

    pub fn insert(&self, job_id: &str, token: CancellationToken) {
        self.map().insert(job_id.to_string(), token);
    }

    pub fn remove(&self, job_id: &str) {
        self.map().remove(job_id);
    }

    /// Stops the local drawing task of `job_id`; false when there is none here.
    pub fn cancel(&self, job_id: &str) -> bool {
        let token = self.map().get(job_id).cloned();
        token.map(|t| t.cancel()).is_some()
    }
}

/// Longest a photo may take to decode and search for a face before the upload is refused.
pub const DECODE_DEADLINE: Duration = Duration::from_secs(10);

/// Why an upload did not become a job.
#[derive(Debug, thiserror::Error)]
pub enum SubmitError {
    #[error("the upload was empty")]
    Empty,
    /// The photo itself was refused (not an image, no face, …).
    #[error(transparent)]
    Rejected(#[from] Rejection),
    #[error(transparent)]
    Store(#[from] StoreError),
    /// Every face-detection slot stayed busy for the whole wait.
    #[error("no face-detection slot within {0:?}")]
    Busy(Duration),
}

/// The job use cases over their dependencies; cheap to clone.
#[derive(Clone)]
pub struct Jobs {
    pub store: Store,
    pub stages: Stages,
    pub fleet: Fleet,
    pub metrics: Arc<Metrics>,
    pub wake: Wakers,
    pub draws: Draws,
    /// Face detections at once: the cores. A burst of uploads queues here in arrival order
    /// instead of oversubscribing the CPU (and growing the detector pool to the burst size).
    pub face_permits: Arc<Semaphore>,
    /// How long an upload waits for a face permit before it is refused (503).
    pub face_wait: Duration,
    /// Uploads being read or checked now, next to the store's backlog (see [`Admission`]).
    pub admission: Admission,
}

/// The backlog limit, reserved *before* a photo is read: a counter of uploads in progress
/// checked together with the store's backlog under one lock, so parallel uploads cannot all
/// pass the check and then all be queued, and memory is bounded by the reservations. Uploads
/// in progress are also counted per client address, so that one client sending its bodies
/// slowly cannot hold every place while other visitors are turned away.
#[derive(Debug, Clone)]
pub struct Admission {
    /// Held while one reservation is decided, so two cannot both take the last place.
    deciding: Arc<tokio::sync::Mutex<()>>,
    in_flight: Arc<AtomicI64>,
    per_address: Places<String>,
    max_backlog: i64,
    /// Photos being read at once, whatever the backlog (each may be `max_upload_bytes`).
    max_in_flight: i64,
    max_per_address: usize,
}

/// What [`Admission::reserve`] decided.
#[derive(Debug)]
pub enum Admitted {
    Yes(Reservation),
    /// The backlog (jobs waiting plus uploads in progress) is at its limit.
    Full,
    /// Uploads in progress are at their limit, whatever the backlog.
    Busy,
    /// This address already has its share of the uploads in progress.
    AddressBusy,
}

/// One reserved place in the backlog; handed back when dropped, which happens after the job
/// (if one was created) is committed and so counted by the store instead.
#[derive(Debug)]
pub struct Reservation {
    in_flight: Arc<AtomicI64>,
    _address: Place<String>,
}

impl Drop for Reservation {
    fn drop(&mut self) {
        self.in_flight.fetch_sub(1, Ordering::AcqRel);
    }
}

impl Admission {
    pub fn new(max_backlog: i64, max_in_flight: usize, max_per_address: usize) -> Admission {
        Admission {
            deciding: Arc::new(tokio::sync::Mutex::new(())),
            in_flight: Arc::new(AtomicI64::new(0)),
            per_address: Places::default(),
            max_backlog,
            max_in_flight: max_in_flight.max(1) as i64,
            max_per_address: max_per_address.max(1),
        }
    }

    /// A place for one more upload from `address`, unless the backlog (jobs waiting plus
    /// uploads in progress) is full or the address already sends its share.
    pub async fn reserve(&self, store: &Store, address: &str) -> Result<Admitted, StoreError> {
        let _deciding = self.deciding.lock().await;
        let Some(place) = self.per_address.take(address.to_string(), self.max_per_address) else {
            return Ok(Admitted::AddressBusy);
        };
        // Read the counter before the store: a reservation released in between was
        // committed first, so it is counted once or twice, never zero times.
        let n = self.in_flight.load(Ordering::Acquire);
        if n >= self.max_in_flight {
            return Ok(Admitted::Busy);
        }
        if store.backlog().await? + n >= self.max_backlog {
            return Ok(Admitted::Full);
        }
        self.in_flight.fetch_add(1, Ordering::AcqRel);
        Ok(Admitted::Yes(Reservation { in_flight: self.in_flight.clone(), _address: place }))
    }
}

/// SHA-256 of an upload, hex: what an idempotency key is bound to.
pub fn upload_digest(photo: &[u8]) -> String {
    use sha2::Digest;
    sha2::Sha256::digest(photo).iter().map(|b| format!("{b:02x}")).collect()
}

impl std::fmt::Debug for Jobs {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Jobs").finish_non_exhaustive()
    }
}

impl Jobs {
    /// Finds the face in `photo` and queues the job (or returns the one this client's
    /// idempotency key already made).
    pub async fn submit(
        &self,
        client: &str,
        idempotency_key: Option<String>,
        photo: Bytes,
    ) -> Result<Inserted, SubmitError> {
        if photo.is_empty() {
            return Err(SubmitError::Empty);
        }
        // Random (v4, 122 bits), not time-ordered: a job id is the visitor's capability to
        // read the job when keys are off, so it must not be guessable from another one.
        let id = uuid::Uuid::new_v4().to_string();
        let upload_sha256 = upload_digest(&photo);
        let span = tracing::info_span!("job", job_id = %id, stage = "face");
        let stages = self.stages.clone();
        let content_type = stages.sniff(&photo)?.to_string();
        let photo_for_detect = photo.clone();
        let permit =
            match tokio::time::timeout(self.face_wait, self.face_permits.clone().acquire_owned())
                .await
            {
                Ok(p) => p.map_err(|e| Rejection::Internal(e.to_string()))?,
                Err(_) => return Err(SubmitError::Busy(self.face_wait)),
            };
        let detected = tokio::task::spawn_blocking({
            let span = span.clone();
            move || {
                // The permit goes with the work: a decode that outlives its caller still
                // holds it, so abandoned uploads cannot pile up CPU work.
                let _permit = permit;
                let _g = span.enter();
                let t = Instant::now();
                let crop = stages.find_face(&photo_for_detect)?;
                let ms = t.elapsed().as_secs_f64() * 1000.0;
                let mut png = Vec::new();
                crop.write_to(&mut std::io::Cursor::new(&mut png), image::ImageFormat::Png)
                    .map_err(|e| Rejection::Internal(e.to_string()))?;
                Ok::<_, Rejection>((png, ms))
            }
        });
        // A decode that outlives this still holds its permit (see above): the visitor gets an
        // answer, the CPU stays bounded by the permits.
        let detected = match tokio::time::timeout(DECODE_DEADLINE, detected).await {
            Ok(r) => r.map_err(|e| Rejection::Internal(e.to_string()))?,
            Err(_) => {
                return Err(SubmitError::Rejected(Rejection::Image(
                    crate::pipeline::decode::ImageError::Corrupt(
                        "it took too long to decode".into(),
                    ),
                )));
            }
        };
        let (face_png, face_ms) = detected.inspect_err(|r| {
            span.in_scope(|| tracing::info!(code = %r.code(), "upload refused"));
        })?;
        self.metrics.observe_stage("face", face_ms);
        let inserted = self
            .store
            .insert_job(NewJob {
                id,
                client: client.to_string(),
                idempotency_key,
                upload_sha256,
                face_ms,
                photo: photo.to_vec(),
                photo_content_type: content_type,
                face_png,
            })
            .instrument(span.clone())
            .await?;
        if let Inserted::Created(_) = &inserted {
            span.in_scope(|| tracing::info!(face_ms, "job queued"));
            self.wake.sketch.notify_one();
        }
        Ok(inserted)
    }

    /// Cancels a job; a job being drawn has its robot stopped.
    pub async fn cancel(&self, id: &str) -> Result<CancelOutcome, StoreError> {
        let outcome = self.store.cancel(id).await?;
        if let CancelOutcome::Canceled { previous, robot_id, .. } = &outcome {
            tracing::info!(job_id = %id, was = %previous, "job canceled");
            if *previous == JobState::Drawing {
                self.stop_drawing(id, robot_id.as_deref(), "canceled by the client").await;
            }
        }
        Ok(outcome)
    }

    /// Sends a failed or canceled job round again (the operator's Retry) and wakes the
    /// stage it restarts at.
    pub async fn retry(&self, id: &str) -> Result<RetryOutcome, StoreError> {
        let outcome = self.store.retry(id).await?;
        if let RetryOutcome::Retried { from, job } = &outcome {
            tracing::info!(job_id = %id, was = %from, now = %job.state(), "job retried");
            match job.state() {
                JobState::Queued => self.wake.sketch.notify_one(),
                JobState::Planning => self.wake.plan.notify_one(),
                _ => self.wake.dispatch.notify_one(),
            }
        }
        Ok(outcome)
    }

    /// The robot of a drawing job, for a Pause or Resume.
    async fn drawing_robot(
        &self,
        id: &str,
    ) -> Result<(JobRow, String, Arc<dyn crate::fleet::Agent>), HoldError> {
        let job = self.store.get_job(id).await?.ok_or(HoldError::NotFound)?;
        if job.state() != JobState::Drawing {
            return Err(HoldError::NotDrawing(job.state()));
        }
        let robot = job.robot_id.clone().unwrap_or_default();
        let client = self.fleet.client(&robot).ok_or_else(|| HoldError::NoRobot(robot.clone()))?;
        Ok((job, robot, client))
    }

    /// Pauses a drawing (the operator's Pause): answers once the arm holds with the pen up.
    pub async fn pause(&self, id: &str) -> Result<JobRow, HoldError> {
        let (_, robot, client) = self.drawing_robot(id).await?;
        let r = client.pause(id, "paused by the operator").await.map_err(agent_refusal)?;
        tracing::info!(job_id = %id, robot = %robot, stroke = r.stroke_index, "drawing paused");
        let detail = format!("at stroke {} by the operator", r.stroke_index);
        self.store.set_paused(id, Some(i64::from(r.stroke_index)), &detail).await?;
        self.store.get_job(id).await?.ok_or(HoldError::NotFound)
    }

    /// Resumes a paused drawing (the operator's Resume) after the agent's start-pose check.
    pub async fn resume(&self, id: &str) -> Result<JobRow, HoldError> {
        let (job, robot, client) = self.drawing_robot(id).await?;
        if job.paused_at.is_none() {
            return Err(HoldError::NotPaused);
        }
        let r = client.resume(id).await.map_err(agent_refusal)?;
        tracing::info!(job_id = %id, robot = %robot, stroke = r.stroke_index, "drawing resumed");
        let detail = format!("from stroke {} by the operator", r.stroke_index);
        self.store.set_paused(id, None, &detail).await?;
        self.store.get_job(id).await?.ok_or(HoldError::NotFound)
    }

    /// Sends a failed or canceled drawing back to its robot from stroke `from_stroke`.
    pub async fn restart(&self, id: &str, from_stroke: i64) -> Result<RestartOutcome, StoreError> {
        let outcome = self.store.restart(id, from_stroke).await?;
        if let RestartOutcome::Restarted(job) = &outcome {
            tracing::info!(job_id = %id, from_stroke, robot = ?job.robot_id, "drawing restarted");
            self.wake.dispatch.notify_one();
        }
        Ok(outcome)
    }

    /// Stops the drawing of a canceled job: the local drawing task if there is one (it aborts
    /// its robot), and the robot directly (the task may be gone after a restart).
    async fn stop_drawing(&self, job_id: &str, robot_id: Option<&str>, reason: &str) {
        self.draws.cancel(job_id);
        if let Some(client) = robot_id.and_then(|r| self.fleet.client(r)) {
            match client.abort(job_id, reason).await {
                Ok(aborted) => tracing::info!(job_id, aborted, "robot told to stop"),
                Err(e) => {
                    tracing::warn!(job_id, error = %e, "could not reach the robot to stop it")
                }
            }
        }
    }
}

fn agent_refusal(e: crate::fleet::AgentError) -> HoldError {
    match e.status().map(|s| s.code()) {
        Some(tonic::Code::FailedPrecondition) => HoldError::Refused(crate::model::clean_text(
            e.status().map_or("", |s| s.message()),
            crate::model::MAX_FOREIGN_TEXT,
        )),
        _ => HoldError::Unreachable(crate::model::clean_text(
            &e.to_string(),
            crate::model::MAX_FOREIGN_TEXT,
        )),
    }
}
