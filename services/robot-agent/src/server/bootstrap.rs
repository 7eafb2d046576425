//! Building an agent from its configuration (planner, driver, identity) and serving it with
//! health, reflection and auth; also an in-process agent on an OS-chosen port for embedding.

use std::future::Future;
use std::net::SocketAddr;
use std::sync::Arc;
use std::time::Duration;

use painter_proto::v1 as pb;
use painter_proto::v1::robot_agent_server::RobotAgentServer;
use tokio::net::TcpListener;
use tokio::sync::oneshot;
use tonic::server::NamedService;
use tonic::service::InterceptorLayer;
use tonic_health::ServingStatus;
use tracing::{info, warn};

use super::agent::{Agent, PlanningStats};
use super::config::SheetChange;
use super::service::AgentService;
use super::{BuildError, ServeConfig, ServeError};
use crate::auth::BearerAuth;
use crate::drivers::{self, sim::SimConfig};
use crate::executor::ExecSettings;
use crate::motion::MotionPlanner;

/// A configured agent, ready to serve on a listener.
pub struct App {
    agent: Arc<Agent>,
    auth: BearerAuth,
    addr: SocketAddr,
    /// Serving a network without a token (explicitly allowed); warned about every minute.
    open: bool,
    conns: super::ConnLimits,
}

/// Largest request accepted (bytes): tonic's default, stated so it cannot change unnoticed. The
/// default plan limits (50,000 points) fit in under 1 MB.
const MAX_MESSAGE_BYTES: usize = 4 * 1024 * 1024;
/// Concurrent calls (HTTP/2 streams) on one connection.
const MAX_STREAMS_PER_CONNECTION: u32 = 32;

/// How often an agent serving a network without a token says so.
const OPEN_WARNING_EVERY: Duration = Duration::from_secs(60);

impl std::fmt::Debug for App {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("App")
            .field("robot_id", &self.agent.robot_id)
            .field("addr", &self.addr)
            .finish()
    }
}

fn default_robot_id(port: u16) -> String {
    let host = std::fs::read_to_string("/proc/sys/kernel/hostname")
        .or_else(|_| std::fs::read_to_string("/etc/hostname"))
        .ok()
        .map(|h| h.trim().to_string())
        .filter(|h| !h.is_empty())
        .or_else(|| std::env::var("HOSTNAME").ok().filter(|h| !h.is_empty()));
    match host {
        Some(h) => format!("{h}-{port}"),
        None => format!("robot-{}", &uuid::Uuid::new_v4().simple().to_string()[..8]),
    }
}

impl App {
    /// Loads the motion planner and connects the driver; fails with the reason when either
    /// cannot work (bad calibration, a driver this build lacks).
    pub fn build(cfg: &ServeConfig, addr: SocketAddr) -> Result<App, BuildError> {
        let auth = BearerAuth::new(cfg.token.as_deref());
        // Loopback is reachable only from this host; any other address from a network.
        let insecure = !auth.enabled() && !addr.ip().is_loopback();
        if insecure && !cfg.insecure_no_token {
            return Err(BuildError::NoToken { addr });
        }
        cfg.limits.validate().map_err(BuildError::Limits)?;
        let planner = Arc::new(MotionPlanner::new(&cfg.motion).map_err(BuildError::Motion)?);
        if !(cfg.sim.speed.is_finite() && cfg.sim.speed > 0.0) {
            return Err(BuildError::SimSpeed(cfg.sim.speed));
        }
        let sim = SimConfig {
            speed: cfg.sim.speed,
            limits: *planner.limits(),
            fail_after_s: cfg.sim.fail_after_s,
            fail_after_cycles: cfg.sim.fail_after_cycles,
            joint_fault_after_s: cfg.sim.joint_fault_after_s,
            nudge_after_idle_s: cfg.sim.nudge_after_idle_s,
            ..SimConfig::default()
        };
        let driver =
            drivers::create(cfg.driver, sim, planner.home_joints(), cfg.motorcortex.as_ref())
                .map_err(|source| BuildError::Driver { kind: cfg.driver, source })?;
        let robot_id = cfg
            .robot_id
            .clone()
            .filter(|s| !s.trim().is_empty())
            .unwrap_or_else(|| default_robot_id(addr.port()));
        let lift_mm = planner.board().lift_mm;
        // The controller link's own frame watchdog must fire first, so a silent controller
        // fails the job as `controller_lost` rather than a generic timeout.
        let watchdog = match (cfg.driver, &cfg.motorcortex) {
            (drivers::DriverKind::Motorcortex, Some(m)) => {
                cfg.watchdog.max(m.watchdog + Duration::from_millis(100))
            }
            _ => cfg.watchdog,
        };
        let settings =
            ExecSettings { watchdog, lift_clearance_mm: lift_mm, ..ExecSettings::default() };
        let mut agent = Agent::new(
            robot_id,
            cfg.driver,
            planner,
            driver,
            cfg.keep_drawings,
            settings,
            cfg.px_per_mm,
        );
        agent.limits = cfg.limits;
        agent.pause = cfg.pause;
        agent.plan_ahead_points = cfg.plan_ahead_points;
        agent.set_sheet_change(cfg.sheet_change.unwrap_or(SheetChange::for_driver(cfg.driver)));
        // A cap of 0 would refuse every caller, the service included.
        let conns = super::ConnLimits {
            max_total: cfg.conns.max_total.max(1),
            max_per_ip: cfg.conns.max_per_ip.max(1),
            ..cfg.conns.clone()
        };
        Ok(App { agent: Arc::new(agent), auth, addr, open: insecure, conns })
    }

    pub fn robot_id(&self) -> &str {
        &self.agent.robot_id
    }

    /// Serves until `shutdown` resolves; then stops any drawing (controlled) before draining.
    pub async fn run(
        self,
        listener: TcpListener,
        shutdown: impl Future<Output = ()> + Send + 'static,
    ) -> Result<(), ServeError> {
        let (reporter, health_service) = tonic_health::server::health_reporter();
        let agent_name = <RobotAgentServer<AgentService> as NamedService>::NAME;
        let mut healthy = self.agent.health.subscribe();
        tokio::spawn(async move {
            loop {
                let status = if *healthy.borrow_and_update() {
                    ServingStatus::Serving
                } else {
                    ServingStatus::NotServing
                };
                reporter.set_service_status("", status).await;
                reporter.set_service_status(agent_name, status).await;
                if healthy.changed().await.is_err() {
                    break;
                }
            }
        });
        let reflection = tonic_reflection::server::Builder::configure()
            .register_encoded_file_descriptor_set(pb::FILE_DESCRIPTOR_SET)
            .register_encoded_file_descriptor_set(tonic_health::pb::FILE_DESCRIPTOR_SET)
            .build_v1()?;
        // Older grpcurl and IDE plugins still ask the v1alpha service.
        let reflection_alpha = tonic_reflection::server::Builder::configure()
            .register_encoded_file_descriptor_set(pb::FILE_DESCRIPTOR_SET)
            .register_encoded_file_descriptor_set(tonic_health::pb::FILE_DESCRIPTOR_SET)
            .build_v1alpha()?;
        let agent = self.agent.clone();
        let warner = self.open.then(|| {
            let addr = self.addr;
            tokio::spawn(async move {
                let mut every = tokio::time::interval(OPEN_WARNING_EVERY);
                loop {
                    every.tick().await;
                    warn!(
                        %addr,
                        "serving without a token (--insecure-no-token): anyone who can reach \
                         this address can drive the arm; set AGENT_TOKEN"
                    );
                }
            })
        });
        info!(
            robot_id = %agent.robot_id,
            addr = %self.addr,
            driver = %agent.driver_kind,
            model = %agent.planner.model_name(),
            auth = self.auth.enabled(),
            "robot agent serving"
        );
        let incoming = super::conns::incoming(listener, self.conns.clone());
        let served = tonic::transport::Server::builder()
            // Detects a client whose host vanished without closing the connection.
            .http2_keepalive_interval(Some(Duration::from_secs(2)))
            .http2_keepalive_timeout(Some(Duration::from_secs(5)))
            // A request body is decoded whole (up to MAX_MESSAGE_BYTES): bound how many one
            // connection can have in flight, instead of hyper's 200 streams.
            .max_concurrent_streams(Some(MAX_STREAMS_PER_CONNECTION))
            .layer(InterceptorLayer::new(self.auth.clone()))
            .add_service(health_service)
            .add_service(reflection)
            .add_service(reflection_alpha)
            .add_service(
                RobotAgentServer::new(AgentService { agent: agent.clone() })
                    .max_decoding_message_size(MAX_MESSAGE_BYTES),
            )
            .serve_with_incoming_shutdown(incoming, async move {
                shutdown.await;
                agent.shutdown().await;
            })
            .await;
        if let Some(w) = warner {
            w.abort();
        }
        served?;
        info!("robot agent stopped");
        Ok(())
    }
}

/// Builds and serves the agent on `listener` until `shutdown` resolves.
pub async fn serve(
    cfg: ServeConfig,
    listener: TcpListener,
    shutdown: impl Future<Output = ()> + Send + 'static,
) -> Result<(), ServeError> {
    let addr = listener.local_addr().map_err(ServeError::Bind)?;
    App::build(&cfg, addr)?.run(listener, shutdown).await
}

/// An agent running in this process (tests, tools).
pub struct RunningAgent {
    pub addr: SocketAddr,
    pub robot_id: String,
    agent: Arc<Agent>,
    stop: Option<oneshot::Sender<()>>,
    task: tokio::task::JoinHandle<Result<(), ServeError>>,
}

impl std::fmt::Debug for RunningAgent {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("RunningAgent")
            .field("addr", &self.addr)
            .field("robot_id", &self.robot_id)
            .finish_non_exhaustive()
    }
}

impl RunningAgent {
    /// How this agent's planner runs ended so far.
    pub fn planning_stats(&self) -> PlanningStats {
        self.agent.planning.snapshot()
    }

    /// `http://127.0.0.1:PORT`, what a tonic client connects to.
    pub fn url(&self) -> String {
        format!("http://{}", self.addr)
    }

    /// Graceful shutdown (stops any drawing first) and waits for the server to end.
    pub async fn shutdown(mut self) -> Result<(), ServeError> {
        if let Some(s) = self.stop.take() {
            let _ = s.send(());
        }
        (&mut self.task).await?
    }
}

/// Starts an agent on 127.0.0.1 with an OS-chosen port.
pub async fn spawn(cfg: ServeConfig) -> Result<RunningAgent, ServeError> {
    let listener = TcpListener::bind("127.0.0.1:0").await.map_err(ServeError::Bind)?;
    let addr = listener.local_addr().map_err(ServeError::Bind)?;
    let app = App::build(&cfg, addr)?;
    let robot_id = app.robot_id().to_string();
    let agent = app.agent.clone();
    let (stop, stopped) = oneshot::channel::<()>();
    let task = tokio::spawn(app.run(listener, async move {
        let _ = stopped.await;
    }));
    Ok(RunningAgent { addr, robot_id, agent, stop: Some(stop), task })
}
