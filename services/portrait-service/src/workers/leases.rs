//! The shared fleet (instances on one PostgreSQL database): robot leases, the registry, and
//! health checks spread over the instances.
//!
//! Each round every instance marks itself alive, picks up robots registered (or removed)
//! through another one, renews its leases and takes free ones up to its fair part of the
//! fleet (robots / live instances, rounded up), letting an idle robot go when it holds more. The holder alone checks a
//! robot's health and sends it drawings, with the lease's fencing token in each Draw; a robot
//! whose holder died is taken over once its lease expires, with a higher token, so the agent
//! refuses any Draw the old holder might still send.

use std::time::Duration;

use super::WorkerState;

/// The robot lease length: the job lease (`--lease-secs`), so a dead instance's robots and
/// jobs come back at the same time.
fn lease_ms(state: &WorkerState) -> i64 {
    state.lease_ms()
}

/// How often leases are renewed and held robots checked: the health interval, or a third of
/// the lease when that is shorter, so a live holder never lets its lease run out.
pub(super) fn round_every(state: &WorkerState) -> Duration {
    state.config.health_interval.min(state.config.lease / 3).max(Duration::from_millis(50))
}

/// One round: registry, leases, health of the held robots. Returns the robots held.
pub async fn lease_round(state: &WorkerState) -> anyhow::Result<usize> {
    let rows = state.store.robots().await?;
    for row in &rows {
        if !state.fleet.contains(&row.id)
            && let Err(e) =
                state.fleet.add(&row.id, &row.address, row.token.as_deref(), &row.source)
        {
            tracing::warn!(robot = %row.id, error = %e, "cannot add a robot registered elsewhere");
        }
    }
    for id in state.fleet.ids() {
        if !rows.iter().any(|r| r.id == id) {
            // Removed through another instance: stop driving it and let the lease go.
            state.fleet.remove(&id);
            let _ = state.store.release_robot(&id, &state.instance).await;
        }
    }
    // The fair part: ceil(robots / live instances). A free lease is taken only below it, and
    // an instance above it (others started since) lets one idle robot go per round.
    let live = state.store.heartbeat(&state.instance, lease_ms(state)).await?.max(1) as usize;
    let mut ids = state.fleet.ids();
    let share = ids.len().div_ceil(live);
    // Renewals first, so a lease held is never lost to the limit.
    ids.sort_by_key(|id| (!state.fleet.is_held(id), id.clone()));
    let mut held = ids.iter().filter(|id| state.fleet.is_held(id)).count();
    let mut let_go = false;
    for id in &ids {
        let was = state.fleet.is_held(id);
        if was && held > share && !let_go && state.fleet.let_go_if_idle(id) {
            let_go = true;
            held -= 1;
            let _ = state.store.release_robot(id, &state.instance).await;
            tracing::info!(robot = %id, live, share, "robot lease let go for another instance");
            continue;
        }
        if !was && held >= share {
            continue;
        }
        match state.store.hold_robot(id, &state.instance, lease_ms(state)).await {
            Ok(Some(fence)) => {
                if !was {
                    held += 1;
                    tracing::info!(robot = %id, fence, "robot lease taken; this instance drives it");
                }
                state.fleet.set_hold(id, Some(fence.max(1) as u64));
            }
            Ok(None) => {
                if was {
                    held -= 1;
                    tracing::warn!(robot = %id, "robot lease held by another instance now");
                }
                state.fleet.set_hold(id, None);
            }
            Err(e) => {
                // Unknown: the lease may run out while the database is away, so stop using
                // the robot until a renewal succeeds.
                if was {
                    held -= 1;
                }
                tracing::warn!(robot = %id, error = %e, "robot lease renewal failed");
                state.fleet.set_hold(id, None);
            }
        }
    }
    // A robot taken over may still carry the dead driver's drawing: it gets no new work until
    // the reconciler has adopted or closed that job.
    // (The reconciler runs a few times per lease.)
    let drawer = format!("{}/draw/", state.instance);
    let settling = state.store.robots_with_foreign_drawings(&drawer).await?;
    state.fleet.set_settling(&settling);
    if crate::fleet::check_all(&state.fleet).await > 0 {
        state.wake.dispatch.notify_one();
    }
    share_views(state).await?;
    Ok(held)
}

/// Longest robot record read back from the database.
const MAX_STATUS_BYTES: usize = 64 * 1024;

/// Writes what this instance saw of the robots it drives, and takes the holders' records of
/// the others, so every instance shows every robot as its driver sees it.
async fn share_views(state: &WorkerState) -> anyhow::Result<()> {
    for id in state.fleet.held_ids() {
        if let Some(view) = state.fleet.view(&id) {
            let json = serde_json::to_string(&view)?;
            state.store.set_robot_status(&id, &state.instance, &json).await?;
        }
    }
    for lease in state.store.robot_leases().await? {
        if state.fleet.is_held(&lease.robot_id) {
            continue;
        }
        let view = lease
            .status
            .filter(|s| s.len() <= MAX_STATUS_BYTES)
            .and_then(|s| serde_json::from_str::<crate::fleet::RobotView>(&s).ok());
        state.fleet.set_shared(&lease.robot_id, view);
    }
    Ok(())
}

pub(super) async fn lease_loop(state: WorkerState) {
    let mut tick = tokio::time::interval(round_every(&state));
    tick.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Delay);
    loop {
        tokio::select! {
            _ = state.shutdown.cancelled() => return,
            _ = tick.tick() => {}
        }
        if let Err(e) = lease_round(&state).await {
            tracing::error!(error = %e, "robot lease round failed");
        }
    }
}

/// Lets go of every robot lease this instance holds (stopping), so another instance takes
/// the robots over at its next round instead of after the lease runs out.
pub async fn release_robots(state: &WorkerState) -> anyhow::Result<u64> {
    state.store.leave(&state.instance).await?;
    let mut n = 0;
    for id in state.fleet.ids() {
        if state.store.release_robot(&id, &state.instance).await? {
            n += 1;
        }
    }
    Ok(n)
}
