//! Background work: sketch and planning workers, the dispatcher, lease sweeping and
//! recovery of drawings a dead process left behind.

mod dispatch;
pub mod pipeline;
mod plan;
mod recover;
mod sketch;
pub mod stages;

pub use dispatch::{dispatch_once, stop_drawing};
pub use plan::plan_once;
pub use recover::{reconcile_orphans, sweep_once};
pub use sketch::sketch_once;

use anyhow::Context;
use tokio_util::task::TaskTracker;

use crate::app::AppState;
use crate::store::now_ms;

/// Starts every loop on `tracker`; each stops taking new work when `state.shutdown` fires.
pub fn spawn_all(state: &AppState, tracker: &TaskTracker) {
    tracker.spawn(sketch::sketch_loop(state.clone(), tracker.clone()));
    tracker.spawn(plan::plan_loop(state.clone(), tracker.clone()));
    tracker.spawn(dispatch::dispatch_loop(state.clone(), tracker.clone()));
    tracker.spawn(recover::recover_loop(state.clone(), tracker.clone()));
    tracker.spawn(crate::fleet::health_loop(
        state.fleet.clone(),
        state.config.health_interval,
        state.shutdown.clone(),
        state.wake.dispatch.clone(),
    ));
}

/// Registers the robots of the database (added over the API) and of `--robot` flags.
pub async fn register_robots(state: &AppState) -> anyhow::Result<()> {
    let flagged: Vec<String> = state.config.robots.iter().map(|r| r.address.clone()).collect();
    for row in state.store.robots().await? {
        if row.source == "flag" && !flagged.contains(&row.address) {
            // A flag robot of an earlier run that this run was not given.
            state.store.delete_robot(&row.id).await?;
            continue;
        }
        if row.source == "api" {
            state
                .fleet
                .add(&row.id, &row.address, row.token.as_deref(), "api")
                .with_context(|| format!("robot {}", row.address))?;
        }
    }
    let specs = state.config.robots.clone();
    let registered = futures::future::join_all(
        specs
            .iter()
            .map(|spec| register_robot(state, None, &spec.address, spec.token.as_deref(), "flag")),
    )
    .await;
    for (spec, r) in specs.iter().zip(registered) {
        r.with_context(|| format!("robot {}", spec.address))?;
    }
    crate::fleet::check_all(&state.fleet).await;
    Ok(())
}

fn slug(address: &str) -> String {
    let rest = address.split_once("://").map(|(_, r)| r).unwrap_or(address);
    let s: String = rest.chars().map(|c| if c.is_ascii_alphanumeric() { c } else { '-' }).collect();
    format!("robot-{}", s.trim_matches('-'))
}

/// Adds (or updates) the robot at `address` in the store and the fleet; returns its id: the
/// given one, the one it already had, the agent's own robot id when free, or one made from
/// the address.
pub async fn register_robot(
    state: &AppState,
    id: Option<&str>,
    address: &str,
    token: Option<&str>,
    source: &str,
) -> anyhow::Result<String> {
    let known =
        state.store.robots().await?.into_iter().find(|r| r.address == address).map(|r| r.id);
    let chosen = match (known, id) {
        (Some(k), _) => k,
        (None, Some(i)) => i.to_string(),
        (None, None) => {
            let probe = crate::fleet::AgentClient::new(address, token, state.config.rpc_timeout)?;
            let taken = state.store.robots().await?;
            match probe.info().await {
                Ok(info)
                    if !info.robot_id.is_empty()
                        && info.robot_id.len() <= 64
                        && !taken.iter().any(|r| r.id == info.robot_id) =>
                {
                    info.robot_id
                }
                _ => slug(address),
            }
        }
    };
    let row = state.store.upsert_robot(&chosen, address, token, source).await?;
    state.fleet.add(&row.id, &row.address, row.token.as_deref(), source)?;
    // First look right away, so a new robot is usable without waiting for the health loop.
    if let Some(c) = state.fleet.client(&row.id) {
        match c.info().await {
            Ok(info) => {
                state.fleet.record_ok(&row.id, &info);
                state.wake.dispatch.notify_one();
            }
            Err(e) => {
                state.fleet.record_failure(&row.id, &e.to_string());
            }
        }
    }
    tracing::info!(robot = %row.id, address, source, "robot registered");
    Ok(row.id)
}

/// Hands back every lease this process still holds (shutdown): stages go back to the queue,
/// drawings are reconciled by the next start.
pub async fn release_own_leases(state: &AppState) -> anyhow::Result<u64> {
    let r = sqlx::query(
        "UPDATE jobs SET state = CASE state WHEN 'sketching' THEN 'queued' ELSE state END, \
         lease_owner = NULL, lease_until = NULL, updated_at = ? \
         WHERE lease_owner LIKE ? AND state IN ('sketching', 'planning', 'drawing')",
    )
    .bind(now_ms())
    .bind(format!("{}/%", state.instance))
    .execute(state.store.writer())
    .await?;
    state.store.bump();
    Ok(r.rows_affected())
}

/// Renews `lease` every third of its length until it is lost (returns) or `stop` fires.
pub(crate) async fn keep_lease(state: &AppState, lease: &crate::store::Lease) {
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
