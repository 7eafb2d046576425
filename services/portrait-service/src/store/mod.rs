//! The job store: leases with fencing over SQLite (the embedded default) or PostgreSQL (many
//! service instances on one database), behind one [`Store`].
//!
//! Work is claimed with one `UPDATE … WHERE seq=(SELECT …) RETURNING` statement that sets a
//! lease (owner token + expiry); every later write of that job's progress names the owner
//! token, so a worker whose lease was swept (or whose job was canceled) can never overwrite
//! someone else's result. The SQL is written once (`store/sql/`) and compiled per backend;
//! `Store` forwards each call to the backend the URL chose.

mod jobs;
mod ops;
mod postgres;
mod robots;
mod sqlite;

pub use jobs::*;
pub use ops::*;
pub use robots::*;

/// Errors of the store. Conflicts and missing rows are values the API maps to 404/409.
#[derive(Debug, thiserror::Error)]
pub enum StoreError {
    #[error("database error: {0}")]
    Db(#[from] sqlx::Error),
    #[error("database migration failed: {0}")]
    Migrate(#[from] sqlx::migrate::MigrateError),
    #[error("invalid database URL {url:?}: {source}")]
    Url { url: String, source: sqlx::Error },
    /// A uniqueness rule refused the write (a robot id already in use, …).
    #[error("already exists")]
    Conflict,
    /// Another process holds the SQLite file's lock: one service per database file.
    #[error(
        "another portrait-service is using {} (it holds {}); stop it first, or give this one \
         its own --database (several instances share a PostgreSQL database instead)",
        .database.display(), .lock.display()
    )]
    InUse { database: std::path::PathBuf, lock: std::path::PathBuf },
    #[error("locking {}: {source}", .lock.display())]
    Lock { lock: std::path::PathBuf, source: std::io::Error },
}

/// Which database engine a [`Store`] runs on.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Backend {
    Sqlite,
    Postgres,
}

/// Handle to the job database; cheap to clone.
#[derive(Clone, Debug)]
pub struct Store {
    db: Db,
}

#[derive(Clone, Debug)]
enum Db {
    Sqlite(sqlite::Backend),
    Postgres(postgres::Backend),
}

pub use crate::model::now_ms;

/// Whether `url` names a PostgreSQL database (`postgres://` or `postgresql://`).
pub fn is_postgres_url(url: &str) -> bool {
    url.starts_with("postgres://") || url.starts_with("postgresql://")
}

/// The URL as it may be logged: a password is replaced by `***`.
pub fn redacted_url(url: &str) -> String {
    postgres::redact(url)
}

/// Forwards each listed method to the backend.
macro_rules! forward {
    ($( $(#[$m:meta])* pub async fn $name:ident(&self $(, $arg:ident : $ty:ty)* $(,)?) -> $ret:ty; )*) => {
        impl Store {
            $(
                $(#[$m])*
                pub async fn $name(&self $(, $arg: $ty)*) -> $ret {
                    match &self.db {
                        Db::Sqlite(b) => b.$name($($arg),*).await,
                        Db::Postgres(b) => b.$name($($arg),*).await,
                    }
                }
            )*
        }
    };
}

impl Store {
    /// Opens the database at `url` and applies its migrations: `postgres://…` (the database
    /// must exist), else SQLite (`sqlite://path`, `sqlite:path` or a bare path, created if
    /// missing).
    pub async fn open(url: &str) -> Result<Self, StoreError> {
        let db = if is_postgres_url(url) {
            Db::Postgres(postgres::open(url).await?)
        } else {
            Db::Sqlite(sqlite::open(url).await?)
        };
        Ok(Store { db })
    }

    pub fn backend(&self) -> Backend {
        match &self.db {
            Db::Sqlite(_) => Backend::Sqlite,
            Db::Postgres(_) => Backend::Postgres,
        }
    }

    /// Whether other service instances may write the same database (PostgreSQL): then no
    /// lease can be assumed dead just because this process starts.
    pub fn is_shared(&self) -> bool {
        self.backend() == Backend::Postgres
    }

    /// Read it *before* a query: a cached result is fresh while the generation is unchanged.
    /// On a shared database every call is a new generation (another instance may have
    /// written), so nothing is served from a cache there.
    pub fn generation(&self) -> u64 {
        match &self.db {
            Db::Sqlite(b) => b.generation(),
            Db::Postgres(b) => b.generation(),
        }
    }

    /// Read it *before* a query, like [`Self::generation`]: a cached final job is fresh while
    /// this is unchanged (final jobs change only by a retry, a restart or expiry). On a shared
    /// database every call is a new epoch.
    pub fn final_epoch(&self) -> u64 {
        match &self.db {
            Db::Sqlite(b) => b.final_epoch(),
            Db::Postgres(b) => b.final_epoch(),
        }
    }

    /// Closes the pools (checkpointing SQLite's WAL on the last connection).
    pub async fn close(&self) {
        match &self.db {
            Db::Sqlite(b) => b.close().await,
            Db::Postgres(b) => b.close().await,
        }
    }

    /// Whether the database answers (health checks).
    pub async fn ping(&self) -> bool {
        match &self.db {
            Db::Sqlite(b) => b.ping().await,
            Db::Postgres(b) => b.ping().await,
        }
    }

    /// Gives the free pages (deleted photos) back to the file system (SQLite; a no-op on
    /// PostgreSQL, whose autovacuum does it).
    pub async fn incremental_vacuum(&self) -> Result<(), StoreError> {
        match &self.db {
            Db::Sqlite(b) => b.incremental_vacuum().await,
            Db::Postgres(b) => b.incremental_vacuum().await,
        }
    }

    /// The read-only SQLite pool, for inspecting the database from outside the service's
    /// rules (tests, operators); `None` on PostgreSQL.
    pub fn sqlite_reader(&self) -> Option<&sqlx::SqlitePool> {
        match &self.db {
            Db::Sqlite(b) => Some(&b.read),
            Db::Postgres(_) => None,
        }
    }

    /// The PostgreSQL pool, for inspecting the database from outside the service's rules;
    /// `None` on SQLite.
    pub fn postgres_pool(&self) -> Option<&sqlx::PgPool> {
        match &self.db {
            Db::Sqlite(_) => None,
            Db::Postgres(b) => Some(&b.read),
        }
    }
}

forward! {
    /// Stores a new `queued` job with its photo and face crop, or returns the job an earlier
    /// upload with the same idempotency key created.
    pub async fn insert_job(&self, new: NewJob) -> Result<Inserted, StoreError>;
    /// The job with this client's idempotency key, if any.
    pub async fn find_idempotent(&self, client: &str, key: &str) -> Result<Option<JobRow>, StoreError>;
    pub async fn get_job(&self, id: &str) -> Result<Option<JobRow>, StoreError>;
    /// Newest first, each with its queue position, in one query; `before_seq` is the cursor
    /// (the last `seq` of the previous page).
    pub async fn list_jobs(&self, state: Option<JobState>, before_seq: Option<i64>, limit: i64) -> Result<Vec<ListedJob>, StoreError>;
    /// [`Store::list_jobs`] of one owner (`Some(client)`) or of everyone (`None`).
    pub async fn list_jobs_of(&self, client: Option<&str>, state: Option<JobState>, before_seq: Option<i64>, limit: i64) -> Result<Vec<ListedJob>, StoreError>;
    /// 1-based place among the jobs not yet drawing (queued … ready), oldest first.
    pub async fn queue_position(&self, seq: i64) -> Result<i64, StoreError>;
    /// Jobs per state (every state present, zero when empty), for metrics.
    pub async fn count_by_state(&self) -> Result<Vec<(JobState, i64)>, StoreError>;
    /// Jobs not yet drawing (queued … ready): the backlog for admission control.
    pub async fn backlog(&self) -> Result<i64, StoreError>;
    /// Claims the oldest unleased job in `from`, moving it to `to` under a lease.
    pub async fn claim(&self, from: JobState, to: JobState, owner: &str, lease_ms: i64) -> Result<Option<JobRow>, StoreError>;
    /// Claims one specific `ready` job for a robot: `drawing`, one more attempt, an event.
    pub async fn claim_for_robot(&self, job_id: &str, robot_id: &str, owner: &str, lease_ms: i64) -> Result<Option<JobRow>, StoreError>;
    /// `ready` jobs waiting for a robot, oldest first.
    pub async fn ready_jobs(&self, limit: i64) -> Result<Vec<JobRow>, StoreError>;
    /// Extends a lease; false when it is no longer held (swept, canceled, finished).
    pub async fn renew(&self, lease: &Lease, lease_ms: i64) -> Result<bool, StoreError>;
    /// sketching → planning with the sketch stored; false when the lease was lost.
    pub async fn sketch_done(&self, lease: &Lease, s: &SketchResult) -> Result<bool, StoreError>;
    /// planning → ready with the plan stored; false when the lease was lost.
    pub async fn plan_done(&self, lease: &Lease, p: &PlanResult) -> Result<bool, StoreError>;
    /// Fails the job this lease holds; false when the lease was lost.
    pub async fn fail(&self, lease: &Lease, code: &str, message: &str) -> Result<bool, StoreError>;
    /// Hands a sketching/planning job back unleased (shutdown): sketching returns to `queued`.
    pub async fn release(&self, lease: &Lease) -> Result<bool, StoreError>;
    /// Progress of a drawing (fenced): strokes done/total, the agent's estimate, IK time.
    pub async fn draw_progress(&self, lease: &Lease, strokes_done: i64, strokes_total: Option<i64>, estimated_s: Option<f64>, ik_ms: Option<f64>) -> Result<bool, StoreError>;
    /// drawing → done with the drawing stored (fenced).
    pub async fn draw_done(&self, lease: &Lease, strokes_done: i64, drawing_png: Option<&[u8]>, robot_id: &str) -> Result<bool, StoreError>;
    /// A drawing that did not finish (robot lost, refused, faulted, service stopping): back to
    /// `ready` for a fresh sheet, or `failed` once `max_attempts` drawings were started.
    /// [`Attempt::Free`] gives the attempt back (the robot never started, or a graceful
    /// shutdown interrupted it).
    pub async fn requeue_drawing(&self, lease: &Lease, retry: &DrawRetry<'_>) -> Result<Requeue, StoreError>;
    /// Cancels a job in any non-final state. Workers holding its lease lose it (fencing).
    pub async fn cancel(&self, id: &str) -> Result<CancelOutcome, StoreError>;
    /// Returns expired leases to the queue (`all: true` at start-up: every lease belongs to a
    /// dead process). Sketching goes back to `queued`; planning and drawing lose their lease
    /// so a planner or the drawing reconciler picks them up again.
    pub async fn sweep_leases(&self, all: bool) -> Result<Swept, StoreError>;
    /// Hands back every lease whose owner starts with `owner_prefix` (a stopping process):
    /// sketches go back to `queued`, plans and drawings keep their state without a lease (a
    /// planner or the reconciler of the next start picks them up), each with an event.
    pub async fn release_leases_of(&self, owner_prefix: &str) -> Result<u64, StoreError>;
    /// Claims a `drawing` job nobody holds (its service died mid-drawing) for reconciliation.
    pub async fn claim_orphan_drawing(&self, owner: &str, lease_ms: i64) -> Result<Option<JobRow>, StoreError>;
    /// Deletes photos and face crops that retention no longer allows: of jobs that have a
    /// sketch or are final, last changed before `cutoff_ms`.
    pub async fn purge_inputs(&self, cutoff_ms: i64) -> Result<u64, StoreError>;
    pub async fn artifact(&self, job_id: &str, kind: ArtifactKind) -> Result<Option<(String, Vec<u8>)>, StoreError>;
    /// Stores an artifact outside a transition (e.g. a drawing fetched during recovery).
    pub async fn put_artifact(&self, job_id: &str, kind: ArtifactKind, content_type: &str, data: &[u8]) -> Result<(), StoreError>;
    pub async fn add_event(&self, job_id: &str, kind: &str, robot_id: Option<&str>, detail: Option<&str>) -> Result<(), StoreError>;
    /// A job's history, oldest first.
    pub async fn events(&self, job_id: &str) -> Result<Vec<Event>, StoreError>;
    /// Jobs not yet final, oldest first (the queue as the dispatcher sees it), at most `limit`.
    pub async fn active_jobs(&self, limit: i64) -> Result<Vec<JobRow>, StoreError>;
    /// Sends a failed or canceled job round again from the furthest stage whose input is
    /// still stored: the plan (straight to a robot), the sketch (planning) or the face crop
    /// (sketching). Attempts start from zero.
    pub async fn retry(&self, id: &str) -> Result<RetryOutcome, StoreError>;
    /// Records that the drawing of `id` is paused with `stroke` next (`Some`) or resumed
    /// (`None`), with an event; only a drawing job, and only a change (the dispatcher and the
    /// operator's call may both report the same pause). True when something changed.
    pub async fn set_paused(&self, id: &str, paused: Option<i64>, detail: &str) -> Result<bool, StoreError>;
    /// Sends a failed or canceled drawing back to its robot to continue from stroke
    /// `from_stroke` (the strokes before it stay on the sheet): `ready`, attempts from zero,
    /// the partial drawing kept to be completed.
    /// A drawing waiting to be restarted part-way, whose sheet is gone with its robot: drawn
    /// again from the first stroke on whichever robot comes next, with `reason` as its
    /// event. False when the job is no longer such a drawing.
    pub async fn draw_from_start(&self, id: &str, reason: &str) -> Result<bool, StoreError>;
    pub async fn restart(&self, id: &str, from_stroke: i64) -> Result<RestartOutcome, StoreError>;
    /// Deletes every artifact (sketch, plan, drawing, and any photo left) of the final jobs
    /// last changed before `cutoff_ms`, and marks them expired. The jobs themselves stay.
    pub async fn expire_artifacts(&self, cutoff_ms: i64) -> Result<u64, StoreError>;
    /// The numbers of the jobs created at or after `since_ms`.
    pub async fn day_stats(&self, since_ms: i64) -> Result<DayStats, StoreError>;
    /// Jobs waiting (queued … ready) and drawing right now.
    pub async fn active_counts(&self) -> Result<(i64, i64), StoreError>;
    pub async fn robots(&self) -> Result<Vec<RobotRow>, StoreError>;
    /// Inserts or updates the robot at `address` (the address is the identity of an agent);
    /// returns the stored row (its id stays the first one given).
    pub async fn upsert_robot(&self, id: &str, address: &str, token: Option<&str>, source: &str) -> Result<RobotRow, StoreError>;
    pub async fn delete_robot(&self, id: &str) -> Result<bool, StoreError>;
    /// Takes or renews the lease of `robot_id` for `owner` until `now + lease_ms`; returns the
    /// fencing token when `owner` holds it, `None` while another owner's lease runs. The
    /// token grows each time the robot changes hands, never on a renewal.
    pub async fn hold_robot(&self, robot_id: &str, owner: &str, lease_ms: i64) -> Result<Option<i64>, StoreError>;
    /// Gives up `owner`'s lease of `robot_id`; the token stays, so the next holder's is higher.
    pub async fn release_robot(&self, robot_id: &str, owner: &str) -> Result<bool, StoreError>;
    /// Drops every robot lease (start-up on SQLite: they all belong to a dead process).
    pub async fn release_all_robots(&self) -> Result<u64, StoreError>;
    /// Every robot lease: robot, owner (when held and not expired), fence.
    pub async fn robot_leases(&self) -> Result<Vec<RobotLease>, StoreError>;
    /// Records the robot as its holder `owner` sees it; false when `owner` does not hold it.
    pub async fn set_robot_status(&self, robot_id: &str, owner: &str, status: &str) -> Result<bool, StoreError>;
    /// Marks instance `name` alive now; returns the instances seen within `live_ms`.
    pub async fn heartbeat(&self, name: &str, live_ms: i64) -> Result<i64, StoreError>;
    /// Instance `name` stops: the others stop counting it at once.
    pub async fn leave(&self, name: &str) -> Result<(), StoreError>;
    /// Robots with a `drawing` job whose lease owner does not start with `drawer`.
    pub async fn robots_with_foreign_drawings(&self, drawer: &str) -> Result<Vec<String>, StoreError>;
}
