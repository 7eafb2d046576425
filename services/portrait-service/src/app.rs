//! The composition root: builds the HTTP state and the worker state over one store, and
//! [`Service`], which binds, recovers, runs and stops everything. Nothing imports this module.

use std::net::SocketAddr;
use std::sync::Arc;

use anyhow::Context;
use tokio_util::sync::CancellationToken;
use tokio_util::task::TaskTracker;

use crate::api::{ApiState, JobCache, Limits};
use crate::config::Config;
use crate::fleet::Fleet;
use crate::jobs::{Admission, Draws, Jobs, Wakers};
use crate::metrics::Metrics;
use crate::robots::Robots;
use crate::stages::Stages;
use crate::store::Store;
use crate::workers::WorkerState;

/// The service put together, without a listener or running loops (tests drive it with
/// `oneshot` and the `*_once` worker steps).
#[derive(Clone)]
pub struct App {
    api: ApiState,
    workers: WorkerState,
}

impl std::fmt::Debug for App {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("App").field("workers", &self.workers).finish_non_exhaustive()
    }
}

impl App {
    /// Both states over an opened store, sharing the store, fleet, metrics and wake-ups.
    pub fn new(config: Config, store: Store, stages: Stages) -> App {
        let config = Arc::new(config);
        let fleet = Fleet::new(config.rpc_timeout).with_networks(config.robot_networks.clone());
        let metrics = Arc::new(Metrics::new());
        let wake = Wakers::default();
        let draws = Draws::default();
        let shutdown = CancellationToken::new();
        let jobs = Jobs {
            store: store.clone(),
            stages: stages.clone(),
            fleet: fleet.clone(),
            metrics: metrics.clone(),
            wake: wake.clone(),
            draws: draws.clone(),
            face_permits: Arc::new(tokio::sync::Semaphore::new(
                std::thread::available_parallelism().map(|n| n.get()).unwrap_or(2),
            )),
            face_wait: config.face_wait,
            admission: Admission::new(
                config.max_backlog,
                config.max_uploads_in_flight,
                config.max_uploads_per_ip,
            ),
        };
        let robots = Robots {
            store: store.clone(),
            fleet: fleet.clone(),
            rpc_timeout: config.rpc_timeout,
            wake_dispatch: wake.dispatch.clone(),
        };
        let api = ApiState {
            limits: Limits::from_config(&config),
            config: config.clone(),
            store: store.clone(),
            fleet: fleet.clone(),
            metrics: metrics.clone(),
            jobs,
            robots,
            job_cache: Arc::new(JobCache::default()),
            shutdown: shutdown.clone(),
            gemini: stages.gemini.clone(),
        };
        let workers = WorkerState {
            config,
            store,
            stages,
            fleet,
            metrics,
            wake,
            draws,
            instance: format!("svc-{}", uuid::Uuid::new_v4().simple()).into(),
            shutdown,
        };
        App { api, workers }
    }

    /// The HTTP app (no listener).
    pub fn router(&self) -> axum::Router {
        crate::api::router(self.api.clone())
    }

    pub fn workers(&self) -> &WorkerState {
        &self.workers
    }

    pub fn store(&self) -> &Store {
        &self.workers.store
    }

    pub fn robots(&self) -> &Robots {
        &self.api.robots
    }

    pub fn config(&self) -> &Config {
        &self.workers.config
    }

    /// Cancel it to stop taking work.
    pub fn shutdown_token(&self) -> CancellationToken {
        self.workers.shutdown.clone()
    }
}

/// The running service: HTTP listener plus workers.
#[derive(Debug)]
pub struct Service {
    listener: tokio::net::TcpListener,
    app: App,
    tracker: TaskTracker,
}

impl Service {
    /// Opens the database, recovers what a previous process left, registers robots, binds
    /// the listener and starts the workers, with the real pipeline stages.
    pub async fn build(config: Config) -> anyhow::Result<Service> {
        let stages =
            crate::stages::real_stages(&config).context("setting up the image pipeline")?;
        Self::build_with(config, stages).await
    }

    /// [`Service::build`] with given stages (tests plug their own).
    pub async fn build_with(config: Config, stages: Stages) -> anyhow::Result<Service> {
        config.check_secure().map_err(anyhow::Error::msg)?;
        for flag in config.weak_keys() {
            tracing::warn!(
                "{flag} is shorter than {} characters: a key that short can be guessed; use a \
                 long random one",
                crate::config::MIN_STRONG_KEY
            );
        }
        let store = Store::open(&config.database).await.with_context(|| {
            format!("opening the job database {}", crate::store::redacted_url(&config.database))
        })?;
        // SQLite: one service per database, so every lease in the file belongs to a dead
        // process. A shared database: other instances hold live leases; only expired ones
        // are a dead process's (the recovery loop keeps sweeping those).
        let swept = store.sweep_leases(!store.is_shared()).await.context("recovering leases")?;
        if swept != Default::default() {
            tracing::warn!(?swept, "recovered jobs held by a previous process");
        }
        let listener = tokio::net::TcpListener::bind(config.listen)
            .await
            .with_context(|| format!("binding {}", config.listen))?;
        let app = App::new(config, store, stages);
        app.robots()
            .register_configured(&app.config().robots)
            .await
            .context("registering robots")?;
        let tracker = TaskTracker::new();
        crate::workers::spawn_all(app.workers(), &tracker);
        Ok(Service { listener, app, tracker })
    }

    pub fn port(&self) -> u16 {
        self.local_addr().port()
    }

    pub fn local_addr(&self) -> SocketAddr {
        self.listener.local_addr().unwrap_or_else(|_| self.app.config().listen)
    }

    pub fn app(&self) -> &App {
        &self.app
    }

    /// Cancel it to stop the service as SIGTERM would.
    pub fn shutdown_token(&self) -> CancellationToken {
        self.app.shutdown_token()
    }

    /// Serves until ctrl-c, SIGTERM or the shutdown token; then stops taking jobs, lets
    /// in-flight stages finish (bounded), hands back leases and closes the database.
    pub async fn run_until_stopped(self) -> anyhow::Result<()> {
        let Service { listener, app, tracker } = self;
        let stop = app.shutdown_token();
        tokio::spawn({
            let stop = stop.clone();
            async move {
                shutdown_signal().await;
                tracing::info!("shutdown requested");
                stop.cancel();
            }
        });
        let cfg = app.config();
        if cfg.admin_key.is_none() && !cfg.listen.ip().is_loopback() {
            // Only reachable with --insecure-open-fleet (check_secure refused it otherwise).
            let stop = stop.clone();
            tokio::spawn(async move {
                let mut every = tokio::time::interval(std::time::Duration::from_secs(60));
                loop {
                    tokio::select! {
                        _ = every.tick() => tracing::warn!(
                            "--insecure-open-fleet: anyone on the network can add, remove and \
                             redirect robots; set --admin-key"
                        ),
                        _ = stop.cancelled() => break,
                    }
                }
            });
        }
        let router = app.router();
        let result = serve_http(listener, router, app.config(), stop.clone()).await;
        stop.cancel();
        tracker.close();
        if tokio::time::timeout(app.config().shutdown_grace, tracker.wait()).await.is_err() {
            tracing::warn!("workers still busy after the grace period; handing their leases back");
        }
        match crate::workers::release_own_leases(app.workers()).await {
            Ok(n) if n > 0 => tracing::info!(jobs = n, "leases handed back"),
            Ok(_) => {}
            Err(e) => tracing::warn!(error = %e, "could not hand leases back; the next start will"),
        }
        app.store().close().await;
        result
    }
}

/// The HTTP accept loop: hyper with a header read timeout (which also bounds how long an
/// idle keep-alive connection waits for its next request), connections per IP capped, and
/// graceful shutdown. Body reads are bounded by the router (`body_timeout`).
async fn serve_http(
    listener: tokio::net::TcpListener,
    router: axum::Router,
    cfg: &Config,
    stop: CancellationToken,
) -> anyhow::Result<()> {
    use hyper_util::rt::{TokioExecutor, TokioIo, TokioTimer};

    let mut builder = hyper_util::server::conn::auto::Builder::new(TokioExecutor::new());
    builder
        .http1()
        .timer(TokioTimer::new())
        .header_read_timeout(cfg.header_timeout)
        .max_buf_size(64 * 1024)
        .max_headers(200);
    builder
        .http2()
        .timer(TokioTimer::new())
        .keep_alive_interval(Some(cfg.header_timeout))
        .keep_alive_timeout(cfg.header_timeout)
        .max_concurrent_streams(32);
    let graceful = hyper_util::server::graceful::GracefulShutdown::new();
    // Open connections per client address; a connection holds one place until it closes.
    let per_ip = crate::model::Places::<std::net::IpAddr>::default();
    let trusted: std::sync::Arc<[crate::config::Network]> = cfg.trusted_proxies.clone().into();
    let linger = crate::api::Linger::new(cfg.max_upload_bytes, cfg.body_timeout);
    if !cfg.trusted_proxies.is_empty() {
        let names: Vec<String> =
            cfg.trusted_proxies.iter().map(|n| format!("{}/{}", n.addr, n.prefix)).collect();
        tracing::info!(proxies = %names.join(","), "callers through these proxies are counted by X-Forwarded-For");
    }
    loop {
        let (stream, peer) = tokio::select! {
            r = listener.accept() => match r {
                Ok(c) => c,
                Err(e) => {
                    // Out of file descriptors and the like: back off instead of spinning.
                    tracing::warn!(error = %e, "accept failed");
                    tokio::time::sleep(std::time::Duration::from_millis(50)).await;
                    continue;
                }
            },
            _ = stop.cancelled() => break,
        };
        // A trusted proxy carries every visitor's connections: it is not one client, and
        // the per-address cap applies to the clients it names instead.
        let proxy = cfg.trusted_proxies.iter().any(|n| n.contains(peer.ip()));
        let slot = if proxy {
            None
        } else {
            let Some(slot) = per_ip.take(crate::api::client_net(peer.ip()), cfg.max_conns_per_ip)
            else {
                tracing::debug!(peer = %peer.ip(), "too many connections from one address");
                drop(stream);
                continue;
            };
            Some(slot)
        };
        let _ = stream.set_nodelay(true);
        let router = router.clone();
        let trusted = trusted.clone();
        let linger = linger.clone();
        let svc =
            hyper::service::service_fn(move |mut req: hyper::Request<hyper::body::Incoming>| {
                let caller = crate::api::Caller::of(peer.ip(), req.headers(), &trusted);
                req.extensions_mut().insert(axum::extract::ConnectInfo(peer));
                req.extensions_mut().insert(caller);
                let router = router.clone();
                let linger = linger.clone();
                async move { linger.serve(req, router).await }
            });
        let conn = builder.serve_connection_with_upgrades(TokioIo::new(stream), svc).into_owned();
        let conn = graceful.watch(conn);
        tokio::spawn(async move {
            let _slot = slot;
            if let Err(e) = conn.await {
                tracing::debug!(error = %e, "connection ended with an error");
            }
        });
    }
    drop(listener);
    if tokio::time::timeout(cfg.shutdown_grace, graceful.shutdown()).await.is_err() {
        tracing::warn!("HTTP connections still open after the grace period");
    }
    Ok(())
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
