//! Wiring: the shared state, and [`Service`] which binds, recovers, runs and stops everything.

use std::collections::HashMap;
use std::net::SocketAddr;
use std::sync::{Arc, Mutex};

use anyhow::Context;
use tokio::sync::Notify;
use tokio_util::sync::CancellationToken;
use tokio_util::task::TaskTracker;

use crate::api::ratelimit::RateLimiter;
use crate::config::Config;
use crate::fleet::Fleet;
use crate::metrics::Metrics;
use crate::store::Store;
use crate::workers::stages::Stages;

/// Wake-ups between stages, so a job moves on at once instead of at the next poll.
#[derive(Debug, Default)]
pub struct Wakers {
    pub sketch: Arc<Notify>,
    pub plan: Arc<Notify>,
    pub dispatch: Arc<Notify>,
}

/// Everything handlers and workers share.
#[derive(Debug)]
pub struct Inner {
    pub config: Arc<Config>,
    pub store: Store,
    pub stages: Stages,
    pub fleet: Fleet,
    pub metrics: Metrics,
    pub wake: Wakers,
    /// Prefix of every lease this process takes; a lease with another prefix is an orphan.
    pub instance: String,
    /// Drawings in progress here, by job id: cancel one to stop its robot.
    pub draws: Mutex<HashMap<String, CancellationToken>>,
    pub upload_limiter: RateLimiter,
    pub read_limiter: RateLimiter,
    /// Rendered job JSON, invalidated by any store write.
    pub job_cache: crate::api::JobCache,
    /// Cancelled when the service stops taking work.
    pub shutdown: CancellationToken,
    /// Face detections at once: the cores. A burst of uploads queues here in arrival order
    /// instead of oversubscribing the CPU (and growing the detector pool to the burst size).
    pub face_permits: Arc<tokio::sync::Semaphore>,
}

/// Cheap-to-clone handle on [`Inner`].
#[derive(Debug, Clone)]
pub struct AppState(pub Arc<Inner>);

impl std::ops::Deref for AppState {
    type Target = Inner;
    fn deref(&self) -> &Inner {
        &self.0
    }
}

impl AppState {
    /// State over an opened store, without starting workers (for `oneshot` tests).
    pub fn new(config: Config, store: Store, stages: Stages) -> AppState {
        let config = Arc::new(config);
        AppState(Arc::new(Inner {
            fleet: Fleet::new(config.rpc_timeout),
            upload_limiter: RateLimiter::per_minute(
                config.upload_rate_per_min,
                config.upload_burst,
            ),
            read_limiter: RateLimiter::per_second(config.read_rate_per_sec),
            config,
            store,
            stages,
            metrics: Metrics::new(),
            wake: Wakers::default(),
            instance: format!("svc-{}", uuid::Uuid::new_v4().simple()),
            draws: Mutex::new(HashMap::new()),
            job_cache: crate::api::JobCache::default(),
            shutdown: CancellationToken::new(),
            face_permits: Arc::new(tokio::sync::Semaphore::new(
                std::thread::available_parallelism().map(|n| n.get()).unwrap_or(2),
            )),
        }))
    }

    /// A fresh lease owner token of this process.
    pub fn lease_owner(&self, role: &str) -> String {
        format!("{}/{role}/{}", self.instance, uuid::Uuid::new_v4().simple())
    }

    pub fn lease_ms(&self) -> i64 {
        self.config.lease.as_millis() as i64
    }
}

/// The running service: HTTP listener plus workers.
#[derive(Debug)]
pub struct Service {
    listener: tokio::net::TcpListener,
    state: AppState,
    tracker: TaskTracker,
}

impl Service {
    /// Opens the database, recovers what a previous process left, registers robots, binds
    /// the listener and starts the workers, with the real pipeline stages.
    pub async fn build(config: Config) -> anyhow::Result<Service> {
        let stages = crate::workers::pipeline::real_stages(&config)
            .context("setting up the image pipeline")?;
        Self::build_with(config, stages).await
    }

    /// [`Service::build`] with given stages (tests plug their own).
    pub async fn build_with(config: Config, stages: Stages) -> anyhow::Result<Service> {
        let store = Store::open(&config.database)
            .await
            .with_context(|| format!("opening the job database {}", config.database))?;
        // One service per database: every lease in the file belongs to a dead process.
        let swept = store.sweep_leases(true).await.context("recovering leases")?;
        if swept != Default::default() {
            tracing::warn!(?swept, "recovered jobs held by a previous process");
        }
        let listener = tokio::net::TcpListener::bind(config.listen)
            .await
            .with_context(|| format!("binding {}", config.listen))?;
        let state = AppState::new(config, store, stages);
        crate::workers::register_robots(&state).await.context("registering robots")?;
        let tracker = TaskTracker::new();
        crate::workers::spawn_all(&state, &tracker);
        Ok(Service { listener, state, tracker })
    }

    pub fn port(&self) -> u16 {
        self.local_addr().port()
    }

    pub fn local_addr(&self) -> SocketAddr {
        self.listener.local_addr().unwrap_or_else(|_| self.state.config.listen)
    }

    pub fn state(&self) -> &AppState {
        &self.state
    }

    /// Cancel it to stop the service as SIGTERM would.
    pub fn shutdown_token(&self) -> CancellationToken {
        self.state.shutdown.clone()
    }

    /// Serves until ctrl-c, SIGTERM or the shutdown token; then stops taking jobs, lets
    /// in-flight stages finish (bounded), hands back leases and closes the database.
    pub async fn run_until_stopped(self) -> anyhow::Result<()> {
        let Service { listener, state, tracker } = self;
        let stop = state.shutdown.clone();
        tokio::spawn({
            let stop = stop.clone();
            async move {
                shutdown_signal().await;
                tracing::info!("shutdown requested");
                stop.cancel();
            }
        });
        let router = crate::api::app(state.clone());
        let serve =
            axum::serve(listener, router.into_make_service_with_connect_info::<SocketAddr>())
                .with_graceful_shutdown({
                    let stop = stop.clone();
                    async move { stop.cancelled().await }
                });
        let result = serve.await.context("HTTP server");
        stop.cancel();
        tracker.close();
        if tokio::time::timeout(state.config.shutdown_grace, tracker.wait()).await.is_err() {
            tracing::warn!("workers still busy after the grace period; handing their leases back");
        }
        match crate::workers::release_own_leases(&state).await {
            Ok(n) if n > 0 => tracing::info!(jobs = n, "leases handed back"),
            Ok(_) => {}
            Err(e) => tracing::warn!(error = %e, "could not hand leases back; the next start will"),
        }
        state.store.close().await;
        result
    }
}

async fn shutdown_signal() {
    let ctrl_c = async {
        let _ = tokio::signal::ctrl_c().await;
    };
    #[cfg(unix)]
    let term = async {
        match tokio::signal::unix::signal(tokio::signal::unix::SignalKind::terminate()) {
            Ok(mut s) => {
                s.recv().await;
            }
            Err(_) => std::future::pending::<()>().await,
        }
    };
    #[cfg(not(unix))]
    let term = std::future::pending::<()>();
    tokio::select! {
        _ = ctrl_c => {},
        _ = term => {},
    }
}
