//! The SQLite backend (the embedded default): one writer connection, a pool of readers.
//!
//! Every state change goes through the single writer (`max_connections(1)`), so SQLite never
//! sees two writers and `database is locked` cannot happen inside the service; readers run in
//! WAL mode beside it.

use std::path::{Path, PathBuf};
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

/// Takes the lock that says a service uses the database file `db` (`<db>-lock` beside it),
/// or says who has it. Two services on one file would each take the other's jobs for a dead
/// process's and sweep them, stopping the other's drawings. The lock is the kernel's, on an
/// open file, so it goes with the process however that ends.
fn lock_file(db: &Path) -> Result<std::fs::File, StoreError> {
    let mut name = db.as_os_str().to_owned();
    name.push("-lock");
    let lock = PathBuf::from(name);
    let file = std::fs::OpenOptions::new()
        .create(true)
        .truncate(false)
        .write(true)
        .open(&lock)
        .map_err(|source| StoreError::Lock { lock: lock.clone(), source })?;
    match file.try_lock() {
        Ok(()) => Ok(file),
        Err(std::fs::TryLockError::WouldBlock) => {
            Err(StoreError::InUse { database: db.to_path_buf(), lock })
        }
        Err(std::fs::TryLockError::Error(source)) => Err(StoreError::Lock { lock, source }),
    }
}

/// Whether the writer may be handed out again: a COMMIT that failed (the disk full) can leave
/// SQLite's transaction rolled back and the driver's count of open transactions at one, and
/// every later BEGIN on that connection is then refused. Such a connection is closed, and the
/// pool opens a fresh one.
fn writer_usable(conn: &mut sqlx::SqliteConnection) -> bool {
    use sqlx::TransactionManager;
    let depth = <Db as sqlx::Database>::TransactionManager::get_transaction_depth(conn);
    if depth != 0 {
        tracing::warn!(depth, "the database writer was left inside a transaction; reopening it");
    }
    depth == 0
}

/// Opens (creating if missing) the database at `url` and applies the migrations.
pub(super) async fn open(url: &str) -> Result<Backend, StoreError> {
    let opts = connect_options(url)?;
    let file = opts.get_filename();
    let lock = if file.as_os_str().is_empty() || file == Path::new(":memory:") {
        None
    } else {
        Some(lock_file(file)?)
    };
    // The writer is opened first: switching to WAL takes an exclusive lock that
    // busy_timeout cannot wait for, so no reader may be connected yet.
    let write = SqlitePoolOptions::new()
        .max_connections(1)
        .min_connections(1)
        .idle_timeout(None)
        .max_lifetime(None)
        .acquire_timeout(Duration::from_secs(30))
        .before_acquire(|conn, _| Box::pin(async move { Ok(writer_usable(conn)) }))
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
    let backend = Backend::new(write, read);
    Ok(match lock {
        Some(l) => backend.holding(l),
        None => backend,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[tokio::test]
    async fn a_second_service_on_the_same_file_is_refused_until_the_first_is_gone() {
        let dir = tempfile::tempdir().unwrap();
        let url = format!("sqlite://{}", dir.path().join("one.db").display());
        let first = open(&url).await.unwrap();
        let held = first.clone();
        drop(first);
        match open(&url).await {
            Err(e @ StoreError::InUse { .. }) => {
                let text = e.to_string();
                assert!(
                    text.contains("one.db") && text.contains("another portrait-service"),
                    "{text}"
                );
            }
            other => panic!("a second open while the first lives: {other:?}"),
        }
        drop(held);
        open(&url).await.expect("the file is free once every handle of the first is gone");
    }

    #[tokio::test]
    async fn a_writer_left_inside_a_transaction_is_replaced_not_refused_for_ever() {
        let dir = tempfile::tempdir().unwrap();
        let url = format!("sqlite://{}", dir.path().join("w.db").display());
        let db = open(&url).await.unwrap();
        // What a COMMIT failing on a full disk leaves: SQLite has rolled the transaction back
        // on its own, so the driver's ROLLBACK on drop fails and its count stays at one.
        let mut tx = db.begin().await.unwrap();
        sqlx::query("ROLLBACK").execute(&mut *tx).await.unwrap();
        drop(tx);
        for _ in 0..3 {
            let mut tx = db.begin().await.expect("a fresh writer takes the next transaction");
            sqlx::query("SELECT 1").execute(&mut *tx).await.unwrap();
            tx.commit().await.unwrap();
        }
    }
}
