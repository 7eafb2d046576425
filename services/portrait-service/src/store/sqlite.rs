//! The SQLite backend (the embedded default): one writer connection, a pool of readers.
//!
//! Every state change goes through the single writer (`max_connections(1)`), so SQLite never
//! sees two writers and `database is locked` cannot happen inside the service; readers run in
//! WAL mode beside it.

use std::str::FromStr;
use std::time::Duration;

use sqlx::sqlite::{
    SqliteAutoVacuum, SqliteConnectOptions, SqliteJournalMode, SqlitePoolOptions, SqliteSynchronous,
};

use super::StoreError;

pub(super) type Db = sqlx::Sqlite;
pub(super) const PG: bool = false;

// The same SQL compiled once per backend, on purpose: `sql/` names only `super::Db`.
#[allow(clippy::duplicate_mod)]
#[path = "sql/mod.rs"]
mod sql;
pub(super) use sql::Backend;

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

/// Opens (creating if missing) the database at `url` and applies the migrations.
pub(super) async fn open(url: &str) -> Result<Backend, StoreError> {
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
    sqlx::migrate!("../../migrations/sqlite").run(&write).await?;
    let readers = std::thread::available_parallelism().map(|n| n.get()).unwrap_or(2) * 2;
    let read = SqlitePoolOptions::new()
        .max_connections(readers.max(4) as u32)
        .min_connections(1)
        .idle_timeout(None)
        .max_lifetime(None)
        .connect_with(opts.read_only(true))
        .await?;
    Ok(Backend::new(write, read))
}
