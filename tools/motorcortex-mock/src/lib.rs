//! A loopback Motorcortex controller: rep0 request channel and pub0 data channel over tcp or
//! ws (optionally TLS with a self-signed certificate), an ARM-95 parameter tree, the
//! robot_control state machine with an emergency stop, and an arm that follows joint
//! set-points with a small lag. Faults can be injected through [`MockHandle`].

pub mod params;
mod rpc;

use motorcortex::server::{self, Listener};
use motorcortex::transport::SpProto;
use motorcortex::url::Scheme;
use params::{Tree, event, state};
use serde::Serialize;
use std::collections::HashMap;
use std::io::Write as _;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};
use tokio::sync::{broadcast, watch};
use tokio::task::JoinHandle;

/// Which transport the mock listens on.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Transport {
    Tcp,
    Ws,
}

#[derive(Debug, Clone)]
pub struct MockConfig {
    pub bind: String,
    pub req_port: u16,
    pub sub_port: u16,
    pub transport: Transport,
    /// Serve TLS with a certificate generated at start.
    pub tls: bool,
    pub login: String,
    pub password: String,
    /// Controller cycle rate: physics and the publisher run at it; groups divide it.
    pub base_rate_hz: f64,
    /// 1: one timestamp per frame; 0: one per parameter.
    pub frame_protocol: u8,
    /// Hand out routing cookies (newer engines); otherwise answer FAILED like pre-routing ones.
    pub cookies: bool,
    pub compressed_tree: bool,
    /// Joint speed limit of the simulated arm (rad/s).
    pub max_joint_speed: f64,
    /// First-order lag of the position loop (s).
    pub lag_s: f64,
    pub start_joints: [f64; 6],
    pub faults: Faults,
    /// Append every received write as one JSON line.
    pub command_log: Option<std::path::PathBuf>,
}

/// Faults armed at start (all can also be triggered later through the handle).
#[derive(Debug, Clone, Default)]
pub struct Faults {
    pub refuse_login: bool,
    pub drop_after: Option<Duration>,
    pub stall_after: Option<Duration>,
    pub estop_after: Option<Duration>,
}

impl Default for MockConfig {
    fn default() -> Self {
        Self {
            bind: "127.0.0.1".into(),
            req_port: 0,
            sub_port: 0,
            transport: Transport::Tcp,
            tls: false,
            login: "operator".into(),
            password: "mock-password".into(),
            base_rate_hz: 1000.0,
            frame_protocol: 1,
            cookies: false,
            compressed_tree: true,
            max_joint_speed: 1.0,
            lag_s: 0.01,
            start_joints: [
                0.0,
                0.0,
                std::f64::consts::FRAC_PI_2,
                0.0,
                std::f64::consts::FRAC_PI_2,
                0.0,
            ],
            faults: Faults::default(),
            command_log: None,
        }
    }
}

/// One write the mock received.
#[derive(Debug, Clone, Serialize, PartialEq)]
pub struct CommandRecord {
    /// Milliseconds since the mock started.
    pub t_ms: f64,
    pub path: String,
    /// Numeric elements (empty for text/raw values).
    pub values: Vec<f64>,
    /// Whether the mock applied it.
    pub accepted: bool,
    /// Controller state when it arrived.
    pub state: i32,
    /// Faults already raised when it arrived (emergency stop or dropped connections).
    pub after_fault: bool,
}

pub(crate) struct Group {
    pub id: u32,
    pub divider: u32,
    pub params: Vec<usize>,
    pub owner: u64,
}

pub(crate) struct Sim {
    pub tree: Tree,
    pub groups: HashMap<String, Group>,
    pub next_group: u32,
    /// Deadline of the velocity command (it decays to zero without fresh commands).
    pub velocity_until: Option<Instant>,
    pub position_mode: bool,
    pub engage_at: Option<Instant>,
    pub semi_auto_until: Option<Instant>,
    pub cookies: HashMap<String, u64>,
}

pub(crate) struct Shared {
    pub cfg: MockConfig,
    pub started: Instant,
    pub sim: Mutex<Sim>,
    pub log: Mutex<Vec<CommandRecord>>,
    pub log_file: Mutex<Option<std::fs::File>>,
    pub publishing: AtomicBool,
    pub refuse_login: AtomicBool,
    pub stall_replies: AtomicBool,
    pub faulted: AtomicBool,
    pub frames_sent: AtomicU64,
    pub next_conn: AtomicU64,
    /// Bumped to make every connection close.
    pub kill: watch::Sender<u64>,
    pub frames: broadcast::Sender<(u32, u64, bytes::Bytes)>,
    /// Session token handed out (stable for the mock's life, so restores after a reconnect work).
    pub token: String,
    /// Requests received, by message type hash.
    pub seen: Mutex<HashMap<u32, u64>>,
}

impl Shared {
    pub(crate) fn record(
        &self,
        path: &str,
        values: Vec<f64>,
        accepted: bool,
        state: i32,
        after_fault: bool,
    ) {
        let rec = CommandRecord {
            t_ms: self.started.elapsed().as_secs_f64() * 1e3,
            path: path.to_string(),
            values,
            accepted,
            state,
            after_fault,
        };
        if let Some(f) = self.log_file.lock().expect("log file lock").as_mut()
            && let Ok(line) = serde_json::to_string(&rec)
        {
            let _ = writeln!(f, "{line}");
        }
        tracing::debug!(path = %rec.path, accepted, "mock received a write");
        self.log.lock().expect("log lock").push(rec);
    }
}

/// A running mock; dropping it stops everything.
pub struct MockHandle {
    shared: Arc<Shared>,
    pub req_addr: std::net::SocketAddr,
    pub sub_addr: std::net::SocketAddr,
    scheme: Scheme,
    /// PEM of the self-signed certificate (TLS only).
    pub cert_pem: Option<String>,
    /// SHA-256 of the certificate's DER (TLS only).
    pub cert_sha256: Option<[u8; 32]>,
    tasks: Vec<JoinHandle<()>>,
}

impl std::fmt::Debug for MockHandle {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("MockHandle").field("url", &self.url()).finish()
    }
}

impl Drop for MockHandle {
    fn drop(&mut self) {
        for t in &self.tasks {
            t.abort();
        }
        self.shared.kill.send_modify(|g| *g += 1);
    }
}

#[derive(Debug, thiserror::Error)]
pub enum MockError {
    #[error(transparent)]
    Protocol(#[from] motorcortex::Error),
    #[error("certificate generation: {0}")]
    Cert(String),
    #[error("command log: {0}")]
    Io(#[from] std::io::Error),
}

impl MockHandle {
    /// Starts the mock on the configured ports (0 = any).
    pub async fn start(cfg: MockConfig) -> Result<MockHandle, MockError> {
        let scheme = match (cfg.transport, cfg.tls) {
            (Transport::Tcp, false) => Scheme::Tcp,
            (Transport::Tcp, true) => Scheme::TlsTcp,
            (Transport::Ws, false) => Scheme::Ws,
            (Transport::Ws, true) => Scheme::Wss,
        };
        let (tls, cert_pem, cert_sha256) = if cfg.tls {
            let ck = rcgen::generate_simple_self_signed(vec![
                "localhost".to_string(),
                "127.0.0.1".to_string(),
            ])
            .map_err(|e| MockError::Cert(e.to_string()))?;
            let der = ck.cert.der().to_vec();
            let pem = ck.cert.pem();
            let sha = motorcortex::TlsPin::fingerprint(&der);
            let cfg = server::self_signed_config(der, ck.signing_key.serialize_der())?;
            (Some(cfg), Some(pem), Some(sha))
        } else {
            (None, None, None)
        };
        let req = Listener::bind(
            &format!("{}:{}", cfg.bind, cfg.req_port),
            scheme,
            tls.clone(),
            SpProto::Rep,
            SpProto::Req,
        )
        .await?;
        let sub = Listener::bind(
            &format!("{}:{}", cfg.bind, cfg.sub_port),
            scheme,
            tls,
            SpProto::Pub,
            SpProto::Sub,
        )
        .await?;
        let log_file = match &cfg.command_log {
            Some(p) => Some(std::fs::OpenOptions::new().create(true).append(true).open(p)?),
            None => None,
        };
        let (kill, _) = watch::channel(0u64);
        let (frames, _) = broadcast::channel(4096);
        let shared = Arc::new(Shared {
            sim: Mutex::new(Sim {
                tree: Tree::arm95(cfg.start_joints),
                groups: HashMap::new(),
                next_group: 1,
                velocity_until: None,
                position_mode: false,
                engage_at: None,
                semi_auto_until: None,
                cookies: HashMap::new(),
            }),
            refuse_login: AtomicBool::new(cfg.faults.refuse_login),
            cfg,
            started: Instant::now(),
            log: Mutex::new(Vec::new()),
            log_file: Mutex::new(log_file),
            publishing: AtomicBool::new(true),
            stall_replies: AtomicBool::new(false),
            faulted: AtomicBool::new(false),
            frames_sent: AtomicU64::new(0),
            next_conn: AtomicU64::new(1),
            kill,
            frames,
            token: hex::encode(rand::random::<[u8; 16]>()),
            seen: Mutex::new(HashMap::new()),
        });
        let (req_addr, sub_addr) = (req.local_addr(), sub.local_addr());
        let mut tasks = vec![
            tokio::spawn(rpc::serve_requests(shared.clone(), req)),
            tokio::spawn(rpc::serve_data(shared.clone(), sub)),
            tokio::spawn(run_cycle(shared.clone())),
        ];
        let f = shared.cfg.faults.clone();
        let s = shared.clone();
        tasks.push(tokio::spawn(async move {
            let t0 = tokio::time::Instant::now();
            let mut pending: Vec<(Duration, u8)> =
                [(f.drop_after, 0u8), (f.stall_after, 1), (f.estop_after, 2)]
                    .into_iter()
                    .filter_map(|(d, k)| d.map(|d| (d, k)))
                    .collect();
            pending.sort();
            for (at, kind) in pending {
                tokio::time::sleep_until(t0 + at).await;
                match kind {
                    0 => drop_connections(&s),
                    1 => s.publishing.store(false, Ordering::SeqCst),
                    _ => raise_estop(&s),
                }
            }
        }));
        tracing::info!(%req_addr, %sub_addr, scheme = scheme.as_str(), "motorcortex mock listening");
        Ok(MockHandle { shared, req_addr, sub_addr, scheme, cert_pem, cert_sha256, tasks })
    }

    /// `scheme://127.0.0.1:REQ:SUB`.
    pub fn url(&self) -> String {
        format!(
            "{}://{}:{}:{}",
            self.scheme.as_str(),
            self.req_addr.ip(),
            self.req_addr.port(),
            self.sub_addr.port()
        )
    }

    /// Emergency stop: the state goes to ESTOP_OFF and the arm halts where it is.
    pub fn raise_estop(&self) {
        raise_estop(&self.shared);
    }

    /// Closes every open connection (listeners stay up, so clients can reconnect).
    pub fn drop_connections(&self) {
        drop_connections(&self.shared);
    }

    /// Stops or resumes publishing frames.
    pub fn set_publishing(&self, on: bool) {
        self.shared.publishing.store(on, Ordering::SeqCst);
    }

    pub fn set_refuse_login(&self, on: bool) {
        self.shared.refuse_login.store(on, Ordering::SeqCst);
    }

    /// Read requests but send no replies (a hung controller).
    pub fn set_stall_replies(&self, on: bool) {
        self.shared.stall_replies.store(on, Ordering::SeqCst);
    }

    /// Every write received so far, oldest first.
    pub fn commands(&self) -> Vec<CommandRecord> {
        self.shared.log.lock().expect("log lock").clone()
    }

    pub fn joints(&self) -> [f64; 6] {
        let v = self.shared.sim.lock().expect("sim lock").tree.f64s(params::JOINTS_ACTUAL);
        std::array::from_fn(|i| v.get(i).copied().unwrap_or(0.0))
    }

    pub fn state(&self) -> i32 {
        self.shared.sim.lock().expect("sim lock").tree.i32(params::STATE)
    }

    /// Moves joint `j` (0-based) by `rad` as if someone pushed the arm: the actual joints and
    /// the position the controller holds both change.
    pub fn nudge(&self, j: usize, rad: f64) {
        let mut sim = self.shared.sim.lock().expect("sim lock");
        for path in [params::JOINTS_ACTUAL, params::HOST_JOINT_POSITION] {
            let mut v = sim.tree.f64s(path);
            if let Some(x) = v.get_mut(j) {
                *x += rad;
            }
            sim.tree.put_f64s(path, &v);
        }
    }

    /// Puts the arm at `q` as if an operator had jogged it there with the pendant: the actual
    /// joints and the position the controller holds are both `q`.
    pub fn jog_to(&self, q: [f64; 6]) {
        let mut sim = self.shared.sim.lock().expect("sim lock");
        for path in [params::JOINTS_ACTUAL, params::HOST_JOINT_POSITION] {
            sim.tree.put_f64s(path, &q);
        }
    }

    pub fn frames_sent(&self) -> u64 {
        self.shared.frames_sent.load(Ordering::Relaxed)
    }

    /// How many requests of message type `M` arrived (e.g. `pb::GetSessionTokenMsg`).
    pub fn requests_seen<M: motorcortex::hash::TypeHash>(&self) -> u64 {
        self.shared.seen.lock().expect("seen lock").get(&M::TYPE_HASH).copied().unwrap_or(0)
    }

    /// Number of groups currently defined.
    pub fn group_count(&self) -> usize {
        self.shared.sim.lock().expect("sim lock").groups.len()
    }
}

fn raise_estop(s: &Shared) {
    s.faulted.store(true, Ordering::SeqCst);
    let mut sim = s.sim.lock().expect("sim lock");
    apply_state_event(&mut sim, event::EMERGENCY_STOP, &s.cfg);
    tracing::warn!("mock emergency stop raised");
}

fn drop_connections(s: &Shared) {
    s.kill.send_modify(|g| {
        s.faulted.store(true, Ordering::SeqCst);
        *g += 1;
    });
    tracing::warn!("mock dropped all connections");
}

/// The robot_control state machine, reduced to what a driver observes.
pub(crate) fn apply_state_event(sim: &mut Sim, ev: i32, _cfg: &MockConfig) -> bool {
    let cur = sim.tree.i32(params::STATE);
    let next = match (ev, cur) {
        (event::EMERGENCY_STOP, _) => state::ESTOP_OFF,
        (_, state::ESTOP_OFF) if ev != event::ACKNOWLEDGE_ERROR => return false,
        (event::ACKNOWLEDGE_ERROR, state::ESTOP_OFF) => state::OFF,
        (event::ACKNOWLEDGE_ERROR, state::FORCEDISENGAGED) => state::DISENGAGED,
        (event::ACKNOWLEDGE_ERROR, s) => s,
        (event::GOTO_OFF, _) => state::OFF,
        (event::GOTO_DISENGAGED, _) => state::DISENGAGED,
        (event::FORCE_DISENGAGE, _) => state::FORCEDISENGAGED,
        (event::GOTO_ENGAGED, state::OFF | state::DISENGAGED) => {
            // Brakes release over a short transition, as on the real arm.
            sim.engage_at = Some(Instant::now() + Duration::from_millis(50));
            state::DISENGAGED_TO_ENGAGED
        }
        (event::GOTO_ENGAGED, s) => s,
        _ => return false,
    };
    if next != state::ENGAGED && next != state::DISENGAGED_TO_ENGAGED {
        halt(sim);
    }
    sim.tree.put_i32(params::STATE, next);
    true
}

/// Freezes the arm where it is and forgets pending set-points.
fn halt(sim: &mut Sim) {
    let q = sim.tree.f64s(params::JOINTS_ACTUAL);
    sim.tree.put_f64s(params::JOINTS_TARGET, &q);
    sim.tree.put_f64s(params::HOST_JOINT_POSITION, &q);
    sim.tree.put_f64s(params::JOINT_VELOCITIES_ACTUAL, &[0.0; 6]);
    sim.tree.put_f64s(params::HOST_JOINT_VELOCITY, &[0.0; 6]);
    sim.velocity_until = None;
    sim.position_mode = false;
    sim.semi_auto_until = None;
    sim.engage_at = None;
}

/// The controller cycle: physics, then the publisher.
async fn run_cycle(s: Arc<Shared>) {
    let period = Duration::from_secs_f64(1.0 / s.cfg.base_rate_hz.clamp(1.0, 10_000.0));
    let mut tick = tokio::time::interval(period);
    tick.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Skip);
    let mut last = Instant::now();
    let mut cycle: u64 = 0;
    loop {
        tick.tick().await;
        let now = Instant::now();
        let dt = (now - last).as_secs_f64().min(0.05);
        last = now;
        cycle += 1;
        let frames = {
            let mut sim = s.sim.lock().expect("sim lock");
            step(&mut sim, dt, now, &s.cfg);
            if s.publishing.load(Ordering::SeqCst) {
                build_frames(&sim, cycle, s.started.elapsed(), s.cfg.frame_protocol)
            } else {
                Vec::new()
            }
        };
        for f in frames {
            if s.frames.send(f).is_ok() {
                s.frames_sent.fetch_add(1, Ordering::Relaxed);
            }
        }
    }
}

fn step(sim: &mut Sim, dt: f64, now: Instant, cfg: &MockConfig) {
    if let Some(at) = sim.engage_at
        && now >= at
    {
        sim.engage_at = None;
        sim.tree.put_i32(params::STATE, state::ENGAGED);
    }
    let q = sim.tree.f64s(params::JOINTS_ACTUAL);
    let engaged = sim.tree.i32(params::STATE) == state::ENGAGED;
    let vmax = cfg.max_joint_speed;
    let mut v = [0.0f64; 6];
    if engaged {
        let semi = sim.semi_auto_until.is_some_and(|t| now < t)
            && sim.tree.bool(params::ACTIVATE_SEMI_AUTO);
        if semi {
            let target = sim.tree.f64s(params::SEMI_AUTO_TARGET);
            let lim =
                sim.tree.f64s(params::SEMI_AUTO_MAX_VEL).first().copied().unwrap_or(0.5).min(vmax);
            let mut done = true;
            for i in 0..6 {
                let e = target.get(i).copied().unwrap_or(q[i]) - q[i];
                v[i] = (e / dt.max(1e-4)).clamp(-lim, lim);
                if e.abs() > 1e-4 {
                    done = false;
                }
            }
            sim.tree.put_i32(params::SEMI_AUTO_STATE, if done { 0 } else { 5 });
            sim.tree.put_f64s(params::JOINTS_TARGET, &target);
        } else if sim.position_mode {
            let target = sim.tree.f64s(params::HOST_JOINT_POSITION);
            for i in 0..6 {
                let e = target.get(i).copied().unwrap_or(q[i]) - q[i];
                v[i] = (e / cfg.lag_s.max(dt)).clamp(-vmax, vmax);
            }
            sim.tree.put_f64s(params::JOINTS_TARGET, &target);
        } else if sim.velocity_until.is_some_and(|t| now < t) {
            let cmd = sim.tree.f64s(params::HOST_JOINT_VELOCITY);
            for (vi, c) in v.iter_mut().zip(cmd) {
                *vi = c.clamp(-vmax, vmax);
            }
        }
    }
    let next: Vec<f64> = (0..6).map(|i| q[i] + v[i] * dt).collect();
    sim.tree.put_f64s(params::JOINTS_ACTUAL, &next);
    sim.tree.put_f64s(params::JOINT_VELOCITIES_ACTUAL, &v);
    sim.tree.put_f64s(params::TOOL_POSE_ACTUAL, &params::arm95_flange_pose(&next));
}

fn build_frames(sim: &Sim, cycle: u64, t: Duration, protocol: u8) -> Vec<(u32, u64, bytes::Bytes)> {
    let ts = motorcortex::Timespec { sec: t.as_secs(), nsec: u64::from(t.subsec_nanos()) };
    sim.groups
        .values()
        .filter(|g| cycle.is_multiple_of(u64::from(g.divider)))
        .map(|g| {
            let padded: Vec<Vec<u8>> =
                g.params.iter().map(|&i| full_size(&sim.tree.params[i])).collect();
            let values: Vec<&[u8]> = padded.iter().map(Vec::as_slice).collect();
            let raw = motorcortex::frame::encode(g.id, protocol, ts, &values);
            (g.id, g.owner, bytes::Bytes::from(raw))
        })
        .collect()
}

/// A parameter's value at its full declared size, so frame offsets stay fixed.
pub(crate) fn full_size(p: &params::Param) -> Vec<u8> {
    let size = (p.info.data_size * p.info.number_of_elements) as usize;
    let mut v = p.value.clone();
    v.resize(size, 0);
    v
}
