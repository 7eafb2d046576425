//! Periodic health checks: every robot's Info, so the dispatcher sees who is idle and alive.

use std::time::Duration;

use tokio_util::sync::CancellationToken;

use super::Fleet;

/// Checks every robot this instance drives once (another instance checks the rest); returns
/// how many answered.
pub async fn check_all(fleet: &Fleet) -> usize {
    let checks = fleet.held_ids().into_iter().filter_map(|id| {
        let client = fleet.client(&id)?;
        // The holder's token goes with each check, so the agent fences out a previous holder
        // as soon as this instance has taken the robot over.
        let fence = fleet.fence(&id);
        Some(async move { (id, client.info_fenced(fence).await) })
    });
    let results = futures::future::join_all(checks).await;
    let mut ok = 0;
    for (id, r) in results {
        match r {
            Ok(info) => {
                ok += 1;
                if fleet.record_ok(&id, &info) {
                    tracing::info!(robot = %id, "robot answers again; healthy");
                }
            }
            Err(e) => {
                if fleet.record_failure(&id, &e.to_string()) {
                    tracing::warn!(robot = %id, error = %e, "robot unhealthy");
                }
            }
        }
    }
    ok
}

/// Runs [`check_all`] every `interval` until `stop`; `wake` is notified when a robot may
/// have become available so the dispatcher looks again.
pub async fn health_loop(
    fleet: Fleet,
    interval: Duration,
    stop: CancellationToken,
    wake: std::sync::Arc<tokio::sync::Notify>,
) {
    let mut tick = tokio::time::interval(interval);
    tick.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Delay);
    loop {
        tokio::select! {
            _ = stop.cancelled() => return,
            _ = tick.tick() => {}
        }
        if check_all(&fleet).await > 0 {
            wake.notify_one();
        }
    }
}

/// Checks one robot now (after an operator action), recorded as a round would record it.
pub async fn check_one(fleet: &Fleet, id: &str) -> bool {
    let Some(client) = fleet.client(id) else { return false };
    match client.info().await {
        Ok(info) => {
            fleet.record_ok(id, &info);
            true
        }
        Err(e) => {
            fleet.record_failure(id, &e.to_string());
            false
        }
    }
}
