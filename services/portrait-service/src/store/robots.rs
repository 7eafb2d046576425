//! Registered robots (agents) so fleet changes made over the API survive restarts.

#[derive(Debug, Clone, PartialEq, Eq, sqlx::FromRow)]
pub struct RobotRow {
    pub id: String,
    pub address: String,
    pub token: Option<String>,
    pub source: String,
    pub created_at: i64,
}

/// Who drives a robot ([`super::Store::hold_robot`]).
#[derive(Debug, Clone, PartialEq, Eq, sqlx::FromRow)]
pub struct RobotLease {
    pub robot_id: String,
    /// The instance holding a lease that has not expired.
    pub owner: Option<String>,
    pub fence: i64,
    /// The robot as its holder last saw it (a JSON view), if it wrote one.
    pub status: Option<String>,
}
