//! The store's SQL, written once and compiled for each backend: this directory is the body of
//! both `store::sqlite` and `store::postgres`, which each name their `Db` and whether it is
//! PostgreSQL (`PG`). Queries are written with SQLite's `?` / `?N` placeholders and
//! rewritten to `$N` for PostgreSQL by [`q`]; the few statements that must differ (row locks,
//! vacuum) branch on `PG`.

mod jobs;
mod ops;
mod robots;

use std::collections::HashMap;
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::{Arc, Mutex, OnceLock};

use sqlx::{Pool, Transaction};

use super::{Db, PG};
use crate::store::StoreError;

/// One backend's pools. SQLite has a single writer and a pool of readers; PostgreSQL one pool
/// for both.
#[derive(Clone, Debug)]
pub struct Backend {
    pub(in crate::store) write: Pool<Db>,
    pub(in crate::store) read: Pool<Db>,
    /// Bumped after every write of this process that can change a job's JSON.
    generation: Arc<AtomicU64>,
    /// Bumped when a final job changes after all (retry, restart, artifact expiry).
    final_epoch: Arc<AtomicU64>,
    /// SQLite: the file lock that keeps a second service off this database, held as long as
    /// any handle to the store lives.
    _lock: Option<Arc<std::fs::File>>,
}

/// `sql` for this backend, interned: every query text is built from constants, so the set is
/// bounded by the code and each text is rewritten once.
pub(in crate::store) fn q(sql: &str) -> &'static str {
    static CACHE: OnceLock<Mutex<HashMap<String, &'static str>>> = OnceLock::new();
    let mut cache = CACHE.get_or_init(Default::default).lock().unwrap_or_else(|e| e.into_inner());
    if let Some(s) = cache.get(sql) {
        return s;
    }
    let text: &'static str =
        Box::leak(if PG { numbered(sql) } else { sql.to_string() }.into_boxed_str());
    cache.insert(sql.to_string(), text);
    text
}

/// `?` → `$1, $2, …` in order and `?N` → `$N`, outside string literals.
fn numbered(sql: &str) -> String {
    let mut out = String::with_capacity(sql.len() + 8);
    let mut next = 0;
    let mut in_str = false;
    let mut chars = sql.chars().peekable();
    while let Some(c) = chars.next() {
        if in_str {
            in_str = c != '\'';
            out.push(c);
        } else if c == '\'' {
            in_str = true;
            out.push(c);
        } else if c == '?' {
            let mut digits = String::new();
            while let Some(d) = chars.peek().filter(|d| d.is_ascii_digit()) {
                digits.push(*d);
                chars.next();
            }
            out.push('$');
            if digits.is_empty() {
                next += 1;
                out.push_str(&next.to_string());
            } else {
                out.push_str(&digits);
            }
        } else {
            out.push(c);
        }
    }
    out
}

/// Row lock of a read that a transaction then writes (PostgreSQL; SQLite's single writer
/// already excludes everyone).
pub(in crate::store) const FOR_UPDATE: &str = if PG { " FOR UPDATE" } else { "" };
/// Row lock that passes over rows another transaction holds: concurrent claimers and
/// sweepers each take different rows instead of queueing on the same one.
pub(in crate::store) const SKIP_LOCKED: &str = if PG { " FOR UPDATE SKIP LOCKED" } else { "" };

impl Backend {
    pub(in crate::store) fn new(write: Pool<Db>, read: Pool<Db>) -> Backend {
        Backend {
            write,
            read,
            generation: Arc::new(AtomicU64::new(0)),
            final_epoch: Arc::new(AtomicU64::new(0)),
            _lock: None,
        }
    }

    #[allow(dead_code, reason = "only the SQLite backend has a file to lock")]
    pub(in crate::store) fn holding(self, lock: std::fs::File) -> Backend {
        Backend { _lock: Some(Arc::new(lock)), ..self }
    }

    pub(in crate::store) async fn begin(&self) -> Result<Transaction<'static, Db>, sqlx::Error> {
        // SQLite IMMEDIATE: take the write lock up front instead of failing a read→write
        // upgrade. PostgreSQL locks rows as they are read FOR UPDATE.
        self.write.begin_with(if PG { "BEGIN" } else { "BEGIN IMMEDIATE" }).await
    }

    pub(in crate::store) fn generation(&self) -> u64 {
        if PG {
            // Other instances write the same database without telling this process: every
            // read is a new generation, so nothing is served from a stale cache.
            self.generation.fetch_add(1, Ordering::AcqRel) + 1
        } else {
            self.generation.load(Ordering::Acquire)
        }
    }

    pub(in crate::store) fn bump(&self) {
        self.generation.fetch_add(1, Ordering::AcqRel);
    }

    pub(in crate::store) fn final_epoch(&self) -> u64 {
        if PG {
            // Another instance may retry, restart or expire a final job unannounced.
            self.final_epoch.fetch_add(1, Ordering::AcqRel) + 1
        } else {
            self.final_epoch.load(Ordering::Acquire)
        }
    }

    /// Called *after* a write that changed a final job commits.
    pub(in crate::store) fn bump_final(&self) {
        self.final_epoch.fetch_add(1, Ordering::AcqRel);
        self.bump();
    }

    pub(in crate::store) async fn close(&self) {
        self.read.close().await;
        self.write.close().await;
    }

    pub(in crate::store) async fn ping(&self) -> bool {
        sqlx::query_scalar::<_, i64>("SELECT CAST(1 AS BIGINT)").fetch_one(&self.read).await.is_ok()
    }

    /// Gives SQLite's free pages (deleted photos) back to the file system; PostgreSQL's
    /// autovacuum reclaims dead rows and TOAST chunks by itself.
    pub(in crate::store) async fn incremental_vacuum(&self) -> Result<(), StoreError> {
        if !PG {
            sqlx::query("PRAGMA incremental_vacuum").execute(&self.write).await?;
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    #[test]
    fn placeholders_are_numbered_outside_literals() {
        assert_eq!(super::numbered("a = ? AND b = ?"), "a = $1 AND b = $2");
        assert_eq!(
            super::numbered("?2 IS NULL OR x = ?2 AND y = ?1"),
            "$2 IS NULL OR x = $2 AND y = $1"
        );
        assert_eq!(
            super::numbered("x LIKE ? ESCAPE '\\' AND y = '?'"),
            "x LIKE $1 ESCAPE '\\' AND y = '?'"
        );
    }
}
