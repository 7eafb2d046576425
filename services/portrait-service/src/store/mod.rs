//! The SQLite job store: one writer connection, a pool of readers, leases with fencing.
//!
//! Every state change goes through the single writer (`max_connections(1)`), so SQLite never
//! sees two writers and `database is locked` cannot happen inside the service; readers run in
//! WAL mode beside it. Work is claimed with one `UPDATE … WHERE seq=(SELECT …) RETURNING`
//! statement that sets a lease (owner token + expiry); every later write of that job's
//! progress names the owner token, so a worker whose lease was swept (or whose job was
//! canceled) can never overwrite someone else's result.

mod jobs;
mod ops;
mod robots;

pub use jobs::*;
pub use ops::*;
pub use robots::*;

use std::str::FromStr;
use std::sync::Arc;
use std::sync::atomic::{AtomicU64, Ordering};
use std::time::Duration;

use sqlx::SqlitePool;
use sqlx::sqlite::{
    SqliteAutoVacuum, SqliteConnectOptions, SqliteJournalMode, SqlitePoolOptions, SqliteSynchronous,
};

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
}

/// Handle to the job database; cheap to clone.
#[derive(Clone, Debug)]
pub struct Store {
    write: SqlitePool,
    read: SqlitePool,
    /// Bumped after every write that can change a job's JSON, so readers can cache
    /// rendered jobs and know exactly when the cache went stale.
    generation: Arc<AtomicU64>,
    /// Bumped when a final job changes after all (retry, restart, artifact expiry).
    final_epoch: Arc<AtomicU64>,
}

pub use crate::model::now_ms;

/// Accepts `sqlite://path`, `sqlite:path` or a bare file path.
fn connect_options(url: &str) -> Result<SqliteConnectOptions, StoreError> {
    let url_owned =
        if url.starts_with("sqlite:") { url.to_string() } else { format!("sqlite://{url}") };
    let opts = SqliteConnectOptions::from_str(&url_owned)
        .map_err(|source| StoreError::Url { url: url.to_string(), source })?;
    Ok(opts
        .create_if_missing(true)
        .journal_mode(SqliteJournalMode::Wal)
        // FULL: an acknowledged job survives a power cut (NORMAL in WAL mode may lose the
        // last transactions); the cost is measured in docs/benchmarks.md.
        .synchronous(SqliteSynchronous::Full)
        .busy_timeout(Duration::from_secs(5))
        .foreign_keys(true))
}

impl Store {
    /// Opens (creating if missing) the database at `url` and applies the migrations.
    pub async fn open(url: &str) -> Result<Self, StoreError> {
        let opts = connect_options(url)?;
        // The writer is opened first: switching to WAL takes an exclusive lock that
        // busy_timeout cannot wait for, so no reader may be connected yet.
        let write = SqlitePoolOptions::new()
            .max_connections(1)
            .min_connections(1)
            .idle_timeout(None)
            .max_lifetime(None)
            .acquire_timeout(Duration::from_secs(30))
            // Takes effect only before the first table exists; older files are converted below.
            .connect_with(opts.clone().auto_vacuum(SqliteAutoVacuum::Incremental))
            .await?;
        // A database made before auto_vacuum was set keeps mode 0 until a VACUUM rewrites it:
        // once, here, so deleted photos give their pages back from then on.
        let mode: i64 = sqlx::query_scalar("PRAGMA auto_vacuum").fetch_one(&write).await?;
        if mode != 2 {
            sqlx::query("PRAGMA auto_vacuum = INCREMENTAL").execute(&write).await?;
            sqlx::query("VACUUM").execute(&write).await?;
        }
        sqlx::migrate!("../../migrations").run(&write).await?;
        let readers = std::thread::available_parallelism().map(|n| n.get()).unwrap_or(2) * 2;
        let read = SqlitePoolOptions::new()
            .max_connections(readers.max(4) as u32)
            .min_connections(1)
            .idle_timeout(None)
            .max_lifetime(None)
            .connect_with(opts.read_only(true))
            .await?;
        Ok(Store {
            write,
            read,
            generation: Arc::new(AtomicU64::new(0)),
            final_epoch: Arc::new(AtomicU64::new(0)),
        })
    }

    /// Read it *before* a query: a cached result is fresh while the generation is unchanged.
    pub fn generation(&self) -> u64 {
        self.generation.load(Ordering::Acquire)
    }

    /// Called *after* a write commits.
    pub(crate) fn bump(&self) {
        self.generation.fetch_add(1, Ordering::AcqRel);
    }

    /// Read it *before* a query, like [`Self::generation`]: a cached final job is fresh while
    /// this is unchanged (final jobs change only by a retry, a restart or expiry).
    pub fn final_epoch(&self) -> u64 {
        self.final_epoch.load(Ordering::Acquire)
    }

    /// Called *after* a write that changed a final job commits.
    pub(crate) fn bump_final(&self) {
        self.final_epoch.fetch_add(1, Ordering::AcqRel);
        self.bump();
    }

    /// Closes both pools (checkpointing the WAL on the last connection).
    pub async fn close(&self) {
        self.read.close().await;
        self.write.close().await;
    }

    /// Whether the database answers (health checks).
    pub async fn ping(&self) -> bool {
        sqlx::query_scalar::<_, i64>("SELECT 1").fetch_one(&self.read).await.is_ok()
    }

    /// Gives the free pages (deleted photos) back to the file system.
    pub async fn incremental_vacuum(&self) -> Result<(), StoreError> {
        sqlx::query("PRAGMA incremental_vacuum").execute(&self.write).await?;
        Ok(())
    }

    /// A read-only pool, for inspecting the database from outside the service's rules.
    pub fn reader(&self) -> &SqlitePool {
        &self.read
    }
}
