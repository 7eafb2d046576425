//! The PostgreSQL backend: one pool shared by any number of service instances.
//!
//! Claims lock the row they take with `FOR UPDATE SKIP LOCKED`, so concurrent claimers in
//! other processes each get a different job instead of queueing on the same row; reads that
//! a transaction then writes lock their rows `FOR UPDATE`. Migrations run under sqlx's
//! advisory lock, so instances starting together apply them once.

use std::str::FromStr;
use std::time::Duration;

use sqlx::postgres::{PgConnectOptions, PgPoolOptions};

use super::StoreError;

pub(super) type Db = sqlx::Postgres;
pub(super) const PG: bool = true;

// The same SQL compiled once per backend, on purpose: `sql/` names only `super::Db`.
#[allow(clippy::duplicate_mod)]
#[path = "sql/mod.rs"]
mod sql;
pub(super) use sql::Backend;

/// Connections per instance: the workers' claims and writes plus the API's reads; a few
/// instances stay well inside PostgreSQL's default of 100.
const POOL: u32 = 16;

/// Opens `postgres://…` (the database must exist) and applies the migrations.
pub(super) async fn open(url: &str) -> Result<Backend, StoreError> {
    let opts = PgConnectOptions::from_str(url)
        .map_err(|source| StoreError::Url { url: redact(url), source })?;
    let pool = PgPoolOptions::new()
        .max_connections(POOL)
        .min_connections(1)
        .acquire_timeout(Duration::from_secs(30))
        .connect_with(opts)
        .await?;
    sqlx::migrate!("../../migrations/postgres").run(&pool).await?;
    Ok(Backend::new(pool.clone(), pool))
}

/// The URL without its password (it goes into error messages and logs).
pub(super) fn redact(url: &str) -> String {
    match (url.find("://"), url.rfind('@')) {
        (Some(s), Some(at)) if at > s => {
            let creds = &url[s + 3..at];
            match creds.find(':') {
                Some(c) => format!("{}://{}:***@{}", &url[..s], &creds[..c], &url[at + 1..]),
                None => url.to_string(),
            }
        }
        _ => url.to_string(),
    }
}
