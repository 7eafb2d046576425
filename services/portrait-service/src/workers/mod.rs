//! Background work: sketch and planning workers, the dispatcher, lease sweeping and
//! recovery of drawings a dead process left behind.
//!
//! Every loop takes a [`WorkerState`] (its explicit dependencies) and each `*_once` function
//! returns what it did, so tests drive one step at a time.

mod dispatch;
mod leases;
mod plan;
mod recover;
mod sketch;

pub use dispatch::dispatch_once;
pub use leases::lease_round;
pub use recover::{reconcile_orphans, sweep_once};

use std::sync::Arc;
use std::time::Duration;

use tokio::sync::{Notify, Semaphore};
use tokio_util::sync::CancellationToken;
use tokio_util::task::TaskTracker;
use tracing::Instrument;

use crate::config::Config;
use crate::fleet::Fleet;
use crate::jobs::{Draws, Wakers};
use crate::metrics::Metrics;
use crate::model::JobState;
use crate::stages::{StageError, Stages};
use crate::store::{JobRow, Lease, Store};

/// What the workers hold; cheap to clone.
#[derive(Clone)]
pub struct WorkerState {
    pub config: Arc<Config>,
    pub store: Store,
    pub stages: Stages,
    pub fleet: Fleet,
    pub metrics: Arc<Metrics>,
    pub wake: Wakers,
    pub draws: Draws,
    /// Prefix of every lease this process takes; a lease with another prefix is an orphan.
    pub instance: Arc<str>,
    /// Cancelled when the service stops taking work.
    pub shutdown: CancellationToken,
}

impl std::fmt::Debug for WorkerState {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("WorkerState").field("instance", &self.instance).finish_non_exhaustive()
    }
}

impl WorkerState {
    /// A fresh lease owner token of this process.
    pub fn lease_owner(&self, role: &str) -> String {
        format!("{}/{role}/{}", self.instance, uuid::Uuid::new_v4().simple())
    }

    pub fn lease_ms(&self) -> i64 {
        self.config.lease.as_millis() as i64
    }
}

/// Starts every loop on `tracker`; each stops taking new work when `state.shutdown` fires.
pub fn spawn_all(state: &WorkerState, tracker: &TaskTracker) {
    tracker.spawn(stage_loop(state.clone(), tracker.clone(), Stage::Sketch));
    tracker.spawn(stage_loop(state.clone(), tracker.clone(), Stage::Plan));
    let recovered = CancellationToken::new();
    tracker.spawn(dispatch::dispatch_loop(state.clone(), tracker.clone(), recovered.clone()));
    tracker.spawn(recover::recover_loop(state.clone(), recovered));
    if state.store.is_shared() {
        // Other instances drive the same fleet: robots are checked and driven under leases.
        state.fleet.use_leases();
        tracker.spawn(leases::lease_loop(state.clone()));
    } else {
        tracker.spawn(crate::fleet::health_loop(
            state.fleet.clone(),
            state.config.health_interval,
            state.shutdown.clone(),
            state.wake.dispatch.clone(),
        ));
    }
}

/// Hands back every lease this process still holds (shutdown): stages go back to the queue,
/// drawings are reconciled by the next start.
pub async fn release_own_leases(state: &WorkerState) -> anyhow::Result<u64> {
    let jobs = state.store.release_leases_of(&format!("{}/", state.instance)).await?;
    if state.fleet.uses_leases() {
        leases::release_robots(state).await?;
    }
    Ok(jobs)
}

/// The two queue stages that run the same way: claim a job under a lease, work on it while
/// renewing the lease, record a failure.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Stage {
    Sketch,
    Plan,
}

impl Stage {
    fn role(self) -> &'static str {
        match self {
            Stage::Sketch => "sketch",
            Stage::Plan => "plan",
        }
    }

    /// The state a job is claimed from and the state it holds while this stage works.
    fn claims(self) -> (JobState, JobState) {
        match self {
            Stage::Sketch => (JobState::Queued, JobState::Sketching),
            Stage::Plan => (JobState::Planning, JobState::Planning),
        }
    }

    fn concurrency(self, config: &Config) -> usize {
        match self {
            Stage::Sketch => config.sketch_concurrency,
            Stage::Plan => config.plan_concurrency,
        }
        .max(1)
    }

    fn waker(self, wake: &Wakers) -> Arc<Notify> {
        match self {
            Stage::Sketch => wake.sketch.clone(),
            Stage::Plan => wake.plan.clone(),
        }
    }

    async fn work(self, state: &WorkerState, lease: &Lease) -> Result<(), StageError> {
        match self {
            Stage::Sketch => sketch::sketch_job(state, lease).await,
            Stage::Plan => plan::plan_job(state, lease).await,
        }
    }
}

/// Claims and runs one job of `stage` to its end; false when the queue was empty.
pub async fn run_once(state: &WorkerState, stage: Stage) -> anyhow::Result<bool> {
    let owner = state.lease_owner(stage.role());
    let (from, to) = stage.claims();
    match state.store.claim(from, to, &owner, state.lease_ms()).await? {
        Some(job) => {
            run_leased(state, stage, job, owner).await;
            Ok(true)
        }
        None => Ok(false),
    }
}

/// Claims and sketches one job; false when the queue was empty.
pub async fn sketch_once(state: &WorkerState) -> anyhow::Result<bool> {
    run_once(state, Stage::Sketch).await
}

/// Claims and plans one job; false when none was waiting.
pub async fn plan_once(state: &WorkerState) -> anyhow::Result<bool> {
    run_once(state, Stage::Plan).await
}

/// Runs `stage` with up to its concurrency of jobs in flight until shutdown.
async fn stage_loop(state: WorkerState, tracker: TaskTracker, stage: Stage) {
    let permits = Arc::new(Semaphore::new(stage.concurrency(&state.config)));
    let (from, to) = stage.claims();
    let wake = stage.waker(&state.wake);
    loop {
        let permit = tokio::select! {
            _ = state.shutdown.cancelled() => return,
            p = permits.clone().acquire_owned() => match p { Ok(p) => p, Err(_) => return },
        };
        let owner = state.lease_owner(stage.role());
        match state.store.claim(from, to, &owner, state.lease_ms()).await {
            Ok(Some(job)) => {
                let st = state.clone();
                tracker.spawn(async move {
                    run_leased(&st, stage, job, owner).await;
                    drop(permit);
                });
            }
            Ok(None) => {
                drop(permit);
                tokio::select! {
                    _ = state.shutdown.cancelled() => return,
                    _ = wake.notified() => {}
                    _ = tokio::time::sleep(Duration::from_millis(500)) => {}
                }
            }
            Err(e) => {
                drop(permit);
                tracing::error!(error = %e, stage = stage.role(), "claiming a job failed");
                tokio::time::sleep(Duration::from_secs(1)).await;
            }
        }
    }
}

async fn run_leased(state: &WorkerState, stage: Stage, job: JobRow, owner: String) {
    let lease = Lease { job_id: job.id.clone(), owner };
    let stage_name = match stage {
        Stage::Sketch => "sketch",
        Stage::Plan => "planning",
    };
    let span = tracing::info_span!("job", job_id = %job.id, stage = stage_name);
    async {
        let outcome = tokio::select! {
            r = stage.work(state, &lease) => Some(r),
            _ = keep_lease(state, &lease) => None,
        };
        match outcome {
            None => tracing::info!("lease lost (canceled or expired); work abandoned"),
            Some(Ok(())) => {}
            Some(Err(e)) => {
                tracing::warn!(code = %e.code, message = %e.message, "stage failed");
                if let Err(err) = state.store.fail(&lease, e.code.as_str(), &e.message).await {
                    tracing::error!(error = %err, "recording the failure failed");
                }
            }
        }
    }
    .instrument(span)
    .await
}

/// Renews `lease` every third of its length until it is lost (returns).
pub(crate) async fn keep_lease(state: &WorkerState, lease: &Lease) {
    let every = state.config.lease / 3;
    loop {
        tokio::time::sleep(every).await;
        match state.store.renew(lease, state.lease_ms()).await {
            Ok(true) => {}
            Ok(false) => return,
            Err(e) => tracing::warn!(error = %e, job_id = %lease.job_id, "lease renewal failed"),
        }
    }
}
