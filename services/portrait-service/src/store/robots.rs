//! Registered robots (agents) so fleet changes made over the API survive restarts.

use super::{Store, StoreError, now_ms};

#[derive(Debug, Clone, PartialEq, Eq, sqlx::FromRow)]
pub struct RobotRow {
    pub id: String,
    pub address: String,
    pub token: Option<String>,
    pub source: String,
    pub created_at: i64,
}

impl Store {
    pub async fn robots(&self) -> Result<Vec<RobotRow>, StoreError> {
        Ok(sqlx::query_as(
            "SELECT id, address, token, source, created_at FROM robots ORDER BY created_at, id",
        )
        .fetch_all(&self.write)
        .await?)
    }

    /// Inserts or updates the robot at `address` (the address is the identity of an agent);
    /// returns the stored row (its id stays the first one given).
    pub async fn upsert_robot(
        &self,
        id: &str,
        address: &str,
        token: Option<&str>,
        source: &str,
    ) -> Result<RobotRow, StoreError> {
        sqlx::query_as(
            "INSERT INTO robots (id, address, token, source, created_at) VALUES (?, ?, ?, ?, ?) \
             ON CONFLICT (address) DO UPDATE SET token = excluded.token, source = excluded.source \
             RETURNING id, address, token, source, created_at",
        )
        .bind(id)
        .bind(address)
        .bind(token)
        .bind(source)
        .bind(now_ms())
        .fetch_one(&self.write)
        .await
        .map_err(|e| match &e {
            sqlx::Error::Database(d) if d.is_unique_violation() => StoreError::Conflict,
            _ => StoreError::Db(e),
        })
    }

    pub async fn delete_robot(&self, id: &str) -> Result<bool, StoreError> {
        let r =
            sqlx::query("DELETE FROM robots WHERE id = ?").bind(id).execute(&self.write).await?;
        Ok(r.rows_affected() == 1)
    }
}
