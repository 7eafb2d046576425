//! Registered robots, written once for both backends.

use super::{Backend, q};
use crate::model::now_ms;
use crate::store::{RobotLease, RobotRow, StoreError};

impl Backend {
    pub async fn robots(&self) -> Result<Vec<RobotRow>, StoreError> {
        Ok(sqlx::query_as(q(
            "SELECT id, address, token, source, created_at FROM robots ORDER BY created_at, id",
        ))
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
        sqlx::query_as(q(
            "INSERT INTO robots (id, address, token, source, created_at) VALUES (?, ?, ?, ?, ?) \
             ON CONFLICT (address) DO UPDATE SET token = excluded.token, source = excluded.source \
             RETURNING id, address, token, source, created_at",
        ))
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
            sqlx::query(q("DELETE FROM robots WHERE id = ?")).bind(id).execute(&self.write).await?;
        Ok(r.rows_affected() == 1)
    }
}

impl Backend {
    /// Takes or renews the lease of `robot_id` for `owner` until `now + lease_ms`; returns the
    /// fencing token when `owner` holds it, `None` while another owner's lease runs. The
    /// token grows each time the robot changes hands, never on a renewal.
    pub async fn hold_robot(
        &self,
        robot_id: &str,
        owner: &str,
        lease_ms: i64,
    ) -> Result<Option<i64>, StoreError> {
        let now = now_ms();
        let fence: Option<i64> = sqlx::query_scalar(q(
            "INSERT INTO robot_leases (robot_id, owner, lease_until, fence) VALUES (?1, ?2, ?3, 1) \
             ON CONFLICT (robot_id) DO UPDATE SET owner = excluded.owner, \
             lease_until = excluded.lease_until, fence = CASE WHEN robot_leases.owner = excluded.owner \
             THEN robot_leases.fence ELSE robot_leases.fence + 1 END \
             WHERE robot_leases.owner = excluded.owner OR robot_leases.owner IS NULL \
             OR robot_leases.lease_until < ?4 \
             RETURNING fence",
        ))
        .bind(robot_id)
        .bind(owner)
        .bind(now + lease_ms)
        .bind(now)
        .fetch_optional(&self.write)
        .await?;
        Ok(fence)
    }

    /// Gives up `owner`'s lease of `robot_id` (stopping, or the robot was removed); the token
    /// stays, so the next holder's is higher.
    pub async fn release_robot(&self, robot_id: &str, owner: &str) -> Result<bool, StoreError> {
        let r = sqlx::query(q(
            "UPDATE robot_leases SET owner = NULL, lease_until = NULL WHERE robot_id = ? AND owner = ?",
        ))
        .bind(robot_id)
        .bind(owner)
        .execute(&self.write)
        .await?;
        Ok(r.rows_affected() == 1)
    }

    /// Drops every robot lease (start-up on SQLite: they all belong to a dead process).
    pub async fn release_all_robots(&self) -> Result<u64, StoreError> {
        let r = sqlx::query(q("UPDATE robot_leases SET owner = NULL, lease_until = NULL"))
            .execute(&self.write)
            .await?;
        Ok(r.rows_affected())
    }

    /// Every robot lease: robot, owner (when held and not expired), fence.
    pub async fn robot_leases(&self) -> Result<Vec<RobotLease>, StoreError> {
        Ok(sqlx::query_as(q(
            "SELECT robot_id, CASE WHEN lease_until >= ? THEN owner END AS owner, fence, status \
             FROM robot_leases ORDER BY robot_id",
        ))
        .bind(now_ms())
        .fetch_all(&self.read)
        .await?)
    }

    /// Records the robot as its holder `owner` sees it (for the instances that do not drive
    /// it); nothing when `owner` no longer holds the lease.
    pub async fn set_robot_status(
        &self,
        robot_id: &str,
        owner: &str,
        status: &str,
    ) -> Result<bool, StoreError> {
        let r =
            sqlx::query(q("UPDATE robot_leases SET status = ? WHERE robot_id = ? AND owner = ?"))
                .bind(status)
                .bind(robot_id)
                .bind(owner)
                .execute(&self.write)
                .await?;
        Ok(r.rows_affected() == 1)
    }

    /// Marks instance `name` alive now and returns how many instances were seen within the
    /// last `live_ms` (this one included).
    pub async fn heartbeat(&self, name: &str, live_ms: i64) -> Result<i64, StoreError> {
        let now = now_ms();
        sqlx::query(q("INSERT INTO instances (name, seen_at) VALUES (?, ?) \
             ON CONFLICT (name) DO UPDATE SET seen_at = excluded.seen_at"))
        .bind(name)
        .bind(now)
        .execute(&self.write)
        .await?;
        // Rows of instances long gone are dropped, so the table stays as small as the fleet.
        sqlx::query(q("DELETE FROM instances WHERE seen_at < ?"))
            .bind(now - 100 * live_ms.max(1))
            .execute(&self.write)
            .await?;
        let live: i64 = sqlx::query_scalar(q("SELECT COUNT(*) FROM instances WHERE seen_at >= ?"))
            .bind(now - live_ms)
            .fetch_one(&self.write)
            .await?;
        Ok(live.max(1))
    }

    /// Instance `name` stops: the others stop counting it at once.
    pub async fn leave(&self, name: &str) -> Result<(), StoreError> {
        sqlx::query(q("DELETE FROM instances WHERE name = ?"))
            .bind(name)
            .execute(&self.write)
            .await?;
        Ok(())
    }

    /// Robots with a `drawing` job whose lease owner does not start with `drawer` (an orphan,
    /// one being reconciled, or another instance's): such a job must be closed before the
    /// robot gets new work, or the drawing the agent kept for it could be pushed out by the
    /// next ones.
    pub async fn robots_with_foreign_drawings(
        &self,
        drawer: &str,
    ) -> Result<Vec<String>, StoreError> {
        let rows: Vec<(String, Option<String>)> = sqlx::query_as(q(
            "SELECT robot_id, lease_owner FROM jobs WHERE state = 'drawing' AND robot_id IS NOT NULL",
        ))
        .fetch_all(&self.write)
        .await?;
        let mut ids: Vec<String> = rows
            .into_iter()
            .filter(|(_, owner)| owner.as_deref().is_none_or(|o| !o.starts_with(drawer)))
            .map(|(id, _)| id)
            .collect();
        ids.sort();
        ids.dedup();
        Ok(ids)
    }
}
