//! The robot fleet: registered agents, their health and availability, and gRPC clients.
//!
//! The fleet is the in-memory view the dispatcher decides on; the store only remembers which
//! agents are registered (and, on a shared database, which instance drives each). A robot is
//! *available* when its last health check answered, the agent reported itself idle, this
//! service has not handed it a job since and, when instances share the fleet
//! ([`Fleet::use_leases`]), this instance holds the robot's lease.

mod client;
mod dial;
mod health;

pub use client::{Agent, AgentClient, AgentError, DrawStream};
pub use dial::{DialError, Dialer, Resolve, SystemResolver, host_port};
pub use health::{check_all, check_one, health_loop};

use std::collections::HashMap;
use std::sync::{Arc, RwLock};

use serde::{Deserialize, Serialize};

use crate::model::{MAX_FOREIGN_TEXT, clean_text, now_ms, rfc3339, valid_robot_id};

/// Largest drawing an agent may hand back, in bytes and per side.
pub const MAX_DRAWING_BYTES: usize = 16 * 1024 * 1024;
pub const MAX_DRAWING_SIDE: u32 = 8192;

/// Checks that an agent's drawing really is a PNG of sane size (it is stored and served as
/// `image/png`, so anything else would be an agent speaking to visitors' browsers).
pub fn check_drawing_png(bytes: &[u8]) -> Result<(u32, u32), String> {
    if bytes.len() > MAX_DRAWING_BYTES {
        return Err(format!("{} bytes (at most {MAX_DRAWING_BYTES})", bytes.len()));
    }
    if !bytes.starts_with(b"\x89PNG\r\n\x1a\n") {
        return Err("not a PNG".into());
    }
    let mut reader =
        image::ImageReader::with_format(std::io::Cursor::new(bytes), image::ImageFormat::Png);
    let mut limits = image::Limits::default();
    limits.max_image_width = Some(MAX_DRAWING_SIDE);
    limits.max_image_height = Some(MAX_DRAWING_SIDE);
    limits.max_alloc = Some(512 * 1024 * 1024);
    reader.limits(limits);
    let img = reader.decode().map_err(|e| format!("not a readable PNG: {e}"))?;
    Ok((img.width(), img.height()))
}

/// Health and state of one robot as the service last saw it.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct RobotView {
    pub id: String,
    pub address: String,
    /// `idle`, `needs_sheet` (idle, the sheet on its board drawn on and not changed yet),
    /// `drawing` (a job of ours), `busy` (the agent says so), `fault`, `unhealthy` (no
    /// answer), `unknown` (not checked yet).
    pub state: String,
    pub healthy: bool,
    pub current_job: Option<String>,
    pub canvas: Option<CanvasView>,
    pub model: Option<String>,
    pub driver: Option<String>,
    pub agent_robot_id: Option<String>,
    pub calibrated: Option<bool>,
    /// Where the agent's board calibration comes from (a file, or the built-in default).
    pub calibration_source: Option<String>,
    pub fault: Option<String>,
    /// The sheet on the board was drawn on and is waiting to be changed (state `needs_sheet`).
    #[serde(default)]
    pub sheet_used: bool,
    /// The job whose drawing is on that sheet (absent: not confirmed since the agent started).
    #[serde(default)]
    pub sheet_job: Option<String>,
    /// The last test pattern this instance drew on it.
    #[serde(default)]
    pub test: Option<TestView>,
    pub last_seen_at: Option<String>,
    pub last_error: Option<String>,
    pub consecutive_failures: u32,
    pub source: String,
    pub has_token: bool,
    /// Instances share the fleet: whether this one drives the robot (the others neither check
    /// nor use it, and show the holder's last record of it). Absent on one instance.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub driven_here: Option<bool>,
}

/// The last calibration test pattern drawn on a robot by this instance (`POST
/// /v1/robots/{id}/test`); not stored, so it goes with a restart.
#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
pub struct TestView {
    /// The Draw's job id at the agent (`test-…`), for its drawing.
    pub id: String,
    /// `drawing`, `done`, `aborted` or `failed`.
    pub state: String,
    pub strokes_done: u32,
    pub strokes_total: u32,
    pub error: Option<String>,
    pub started_at: String,
}

#[derive(Debug, Clone, Copy, Serialize, Deserialize, PartialEq)]
pub struct CanvasView {
    pub width_mm: f64,
    pub height_mm: f64,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum AgentState {
    Unknown,
    Idle,
    Busy,
    Fault,
}

/// Who may drive a robot, as this instance knows it.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Hold {
    /// One instance: no leases, Draws carry no fencing token.
    Unmanaged,
    /// Shared fleet, lease not (yet) taken by this instance.
    NotHeld,
    /// Shared fleet, this instance holds the lease with this fencing token.
    Held(u64),
}

#[derive(Debug)]
struct Robot {
    id: String,
    address: String,
    source: String,
    client: Arc<dyn Agent>,
    healthy: bool,
    checked: bool,
    agent_state: AgentState,
    agent_job: Option<String>,
    /// The job this service is drawing on it (set before the Draw call).
    local_job: Option<String>,
    canvas: Option<CanvasView>,
    model: Option<String>,
    driver: Option<String>,
    agent_robot_id: Option<String>,
    calibrated: Option<bool>,
    calibration_source: Option<String>,
    fault: Option<String>,
    sheet_used_by: Option<String>,
    test: Option<TestView>,
    last_seen_ms: Option<i64>,
    last_error: Option<String>,
    failures: u32,
    last_dispatch_ms: i64,
    hold: Hold,
    /// The robot as the instance holding its lease last recorded it (shared fleet, not held).
    shared: Option<RobotView>,
    /// A drawing job of another driver (or an orphan) is still on it: no new work until that
    /// one is reconciled.
    settling: bool,
}

impl Robot {
    fn view(&self) -> RobotView {
        if let (Hold::NotHeld, Some(v)) = (self.hold, &self.shared) {
            // Another instance drives it: its last record, with what is this instance's own.
            return RobotView {
                id: self.id.clone(),
                address: self.address.clone(),
                source: self.source.clone(),
                has_token: self.client.has_token(),
                driven_here: Some(false),
                ..v.clone()
            };
        }
        let state = if !self.checked {
            "unknown"
        } else if !self.healthy {
            "unhealthy"
        } else if self.local_job.is_some() {
            "drawing"
        } else {
            match self.agent_state {
                AgentState::Idle if self.sheet_used_by.is_some() => "needs_sheet",
                AgentState::Idle => "idle",
                AgentState::Busy => "busy",
                AgentState::Fault => "fault",
                AgentState::Unknown => "unknown",
            }
        };
        RobotView {
            id: self.id.clone(),
            address: self.address.clone(),
            state: state.to_string(),
            healthy: self.healthy,
            current_job: self.local_job.clone().or_else(|| self.agent_job.clone()),
            canvas: self.canvas,
            model: self.model.clone(),
            driver: self.driver.clone(),
            agent_robot_id: self.agent_robot_id.clone(),
            calibrated: self.calibrated,
            calibration_source: self.calibration_source.clone(),
            fault: self.fault.clone(),
            sheet_used: self.sheet_used_by.is_some(),
            sheet_job: self.sheet_used_by.clone().filter(|j| !j.is_empty()),
            test: self.test.clone(),
            last_seen_at: self.last_seen_ms.map(rfc3339),
            last_error: self.last_error.clone(),
            consecutive_failures: self.failures,
            source: self.source.clone(),
            has_token: self.client.has_token(),
            driven_here: match self.hold {
                Hold::Unmanaged => None,
                Hold::NotHeld => Some(false),
                Hold::Held(_) => Some(true),
            },
        }
    }

    /// The fencing token its Draws carry (0: no leases).
    fn fence(&self) -> u64 {
        match self.hold {
            Hold::Held(t) => t,
            _ => 0,
        }
    }

    fn available(&self) -> bool {
        self.hold != Hold::NotHeld
            && !self.settling
            && self.checked
            && self.healthy
            && self.agent_state == AgentState::Idle
            && self.local_job.is_none()
            && self.canvas.is_some()
    }
}

/// A robot the dispatcher may use now.
#[derive(Debug, Clone)]
pub struct Candidate {
    pub id: String,
    pub canvas: CanvasView,
    pub last_dispatch_ms: i64,
    /// The fencing token of this instance's lease of the robot (0: no leases).
    pub fence: u64,
    /// The sheet on its board has this job's drawing on it (see [`InfoSummary`]): only a
    /// restart of that job part-way may go there.
    pub sheet_used_by: Option<String>,
}

/// The registry of robots; cheap to clone.
#[derive(Debug, Clone)]
pub struct Fleet {
    robots: Arc<RwLock<HashMap<String, Robot>>>,
    rpc_timeout: std::time::Duration,
    resolver: Arc<dyn Resolve>,
    /// Where robots registered over the API may be, checked at every connection.
    networks: Arc<Vec<crate::config::Network>>,
    /// Instances share the fleet: a robot is driven only under a lease.
    leased: Arc<std::sync::atomic::AtomicBool>,
}

impl Default for Fleet {
    fn default() -> Self {
        Fleet::new(std::time::Duration::from_secs(3))
    }
}

/// What an Info call told us.
#[derive(Debug, Clone)]
pub struct InfoSummary {
    pub state: AgentState,
    pub current_job: Option<String>,
    pub canvas: CanvasView,
    pub model: String,
    pub driver: String,
    pub robot_id: String,
    pub calibrated: bool,
    pub calibration_source: String,
    pub fault: Option<String>,
    /// The sheet on the board has this job's drawing on it ("": not confirmed since the agent
    /// started) and the agent takes no other job until the operator changes it.
    pub sheet_used_by: Option<String>,
}

impl Fleet {
    /// No robots yet; API robots allowed on loopback only, names resolved by the system.
    pub fn new(rpc_timeout: std::time::Duration) -> Self {
        Fleet {
            robots: Arc::default(),
            rpc_timeout,
            resolver: Arc::new(SystemResolver),
            networks: Arc::new(crate::config::Network::loopback()),
            leased: Arc::default(),
        }
    }

    /// Robots registered over the API must resolve inside `networks` (`--robot-network`).
    pub fn with_networks(mut self, networks: Vec<crate::config::Network>) -> Self {
        self.networks = Arc::new(networks);
        self
    }

    /// Resolves robot host names with `resolver` (tests answer differently per call).
    pub fn with_resolver(mut self, resolver: Arc<dyn Resolve>) -> Self {
        self.resolver = resolver;
        self
    }

    /// How clients of robots from `source` connect: an `api` robot only ever reaches
    /// addresses inside the networks, re-checked at every connection; a `flag` robot was
    /// named by the operator and may be anywhere.
    pub fn dialer(&self, source: &str) -> Dialer {
        let allowed = (source != "flag").then(|| self.networks.clone());
        Dialer::new(self.resolver.clone(), allowed, self.rpc_timeout)
    }

    /// From now on a robot is checked and driven only while this instance holds its lease
    /// ([`Fleet::set_hold`]); every robot starts as not held.
    pub fn use_leases(&self) {
        self.leased.store(true, std::sync::atomic::Ordering::Release);
        for r in self.write().values_mut() {
            if r.hold == Hold::Unmanaged {
                r.hold = Hold::NotHeld;
            }
        }
    }

    pub fn uses_leases(&self) -> bool {
        self.leased.load(std::sync::atomic::Ordering::Acquire)
    }

    /// Records this instance's lease of robot `id`: `Some(fencing token)` when held, `None`
    /// when another instance drives it (then this one forgets what it saw of the robot, so a
    /// lease taken later starts from a fresh health check).
    pub fn set_hold(&self, id: &str, fence: Option<u64>) {
        if let Some(r) = self.write().get_mut(id) {
            match fence {
                Some(t) => r.hold = Hold::Held(t),
                None => {
                    if r.hold != Hold::NotHeld {
                        r.checked = false;
                        r.healthy = false;
                        r.agent_state = AgentState::Unknown;
                    }
                    r.hold = Hold::NotHeld;
                }
            }
        }
    }

    /// The fencing token of this instance's lease of robot `id` (0: not held, or no leases).
    pub fn fence(&self, id: &str) -> u64 {
        self.read().get(id).map_or(0, Robot::fence)
    }

    /// Stops driving robot `id` if it is idle here (nothing reserved, the agent idle), so its
    /// lease can go to another instance; false when it is in use or not held.
    pub fn let_go_if_idle(&self, id: &str) -> bool {
        let mut map = self.write();
        match map.get_mut(id) {
            Some(r) if matches!(r.hold, Hold::Held(_)) && r.available() => {
                r.hold = Hold::NotHeld;
                r.checked = false;
                r.healthy = false;
                r.agent_state = AgentState::Unknown;
                true
            }
            _ => false,
        }
    }

    /// Marks which robots still carry another driver's drawing job (see `Robot::settling`).
    pub fn set_settling(&self, ids: &[String]) {
        for r in self.write().values_mut() {
            r.settling = ids.contains(&r.id);
        }
    }

    /// What the lease holder recorded of robot `id`, shown while this instance does not
    /// drive it.
    pub fn set_shared(&self, id: &str, view: Option<RobotView>) {
        if let Some(r) = self.write().get_mut(id) {
            r.shared = view;
        }
    }

    /// Whether this instance may check and drive robot `id` (always, without leases).
    pub fn is_held(&self, id: &str) -> bool {
        self.read().get(id).is_some_and(|r| r.hold != Hold::NotHeld)
    }

    /// The robots this instance drives (all of them without leases).
    pub fn held_ids(&self) -> Vec<String> {
        self.read().values().filter(|r| r.hold != Hold::NotHeld).map(|r| r.id.clone()).collect()
    }

    fn write(&self) -> std::sync::RwLockWriteGuard<'_, HashMap<String, Robot>> {
        // A panic while holding the lock leaves plain data behind: keep going with it.
        self.robots.write().unwrap_or_else(|e| e.into_inner())
    }

    fn read(&self) -> std::sync::RwLockReadGuard<'_, HashMap<String, Robot>> {
        self.robots.read().unwrap_or_else(|e| e.into_inner())
    }

    /// Adds (or replaces the client of) a robot.
    pub fn add(
        &self,
        id: &str,
        address: &str,
        token: Option<&str>,
        source: &str,
    ) -> Result<(), AgentError> {
        let client =
            AgentClient::with_dialer(address, token, self.rpc_timeout, self.dialer(source))?;
        self.add_agent(id, address, Arc::new(client), source);
        Ok(())
    }

    /// Adds (or replaces the agent of) a robot reached through `client`.
    pub fn add_agent(&self, id: &str, address: &str, client: Arc<dyn Agent>, source: &str) {
        let mut map = self.write();
        let prev = map.remove(id);
        let mut robot = Robot {
            id: id.to_string(),
            address: address.to_string(),
            source: source.to_string(),
            client,
            healthy: false,
            checked: false,
            agent_state: AgentState::Unknown,
            agent_job: None,
            local_job: None,
            canvas: None,
            model: None,
            driver: None,
            agent_robot_id: None,
            calibrated: None,
            calibration_source: None,
            sheet_used_by: None,
            test: None,
            fault: None,
            last_seen_ms: None,
            last_error: None,
            failures: 0,
            last_dispatch_ms: 0,
            hold: if self.uses_leases() { Hold::NotHeld } else { Hold::Unmanaged },
            shared: None,
            settling: false,
        };
        if let Some(p) = prev {
            robot.shared = p.shared;
            robot.settling = p.settling;
            robot.local_job = p.local_job;
            robot.last_dispatch_ms = p.last_dispatch_ms;
            robot.hold = p.hold;
        }
        map.insert(id.to_string(), robot);
    }

    pub fn remove(&self, id: &str) -> bool {
        self.write().remove(id).is_some()
    }

    pub fn contains(&self, id: &str) -> bool {
        self.read().contains_key(id)
    }

    pub fn id_for_address(&self, address: &str) -> Option<String> {
        self.read().values().find(|r| r.address == address).map(|r| r.id.clone())
    }

    pub fn client(&self, id: &str) -> Option<Arc<dyn Agent>> {
        self.read().get(id).map(|r| r.client.clone())
    }

    pub fn views(&self) -> Vec<RobotView> {
        let mut v: Vec<RobotView> = self.read().values().map(Robot::view).collect();
        v.sort_by(|a, b| a.id.cmp(&b.id));
        v
    }

    pub fn view(&self, id: &str) -> Option<RobotView> {
        self.read().get(id).map(Robot::view)
    }

    pub fn ids(&self) -> Vec<String> {
        self.read().keys().cloned().collect()
    }

    /// Robots the dispatcher may hand a job now.
    pub fn candidates(&self) -> Vec<Candidate> {
        self.read()
            .values()
            .filter(|r| r.available())
            .filter_map(|r| {
                Some(Candidate {
                    id: r.id.clone(),
                    canvas: r.canvas?,
                    last_dispatch_ms: r.last_dispatch_ms,
                    fence: r.fence(),
                    sheet_used_by: r.sheet_used_by.clone(),
                })
            })
            .collect()
    }

    /// Canvases of every robot that ever answered (a job no canvas fits cannot be drawn).
    pub fn known_canvases(&self) -> Vec<CanvasView> {
        self.read().values().filter_map(|r| r.canvas).collect()
    }

    /// Marks the robot as drawing `job` for us; false when it is not available any more.
    pub fn reserve(&self, id: &str, job: &str) -> bool {
        let mut map = self.write();
        match map.get_mut(id) {
            Some(r) if r.available() => {
                r.local_job = Some(job.to_string());
                r.last_dispatch_ms = now_ms();
                true
            }
            _ => false,
        }
    }

    /// The robot is no longer drawing `job` for us. Its agent state goes back to unknown
    /// until the next health check says idle, so nothing is sent to a robot still stopping.
    pub fn release(&self, id: &str, job: &str) {
        if let Some(r) = self.write().get_mut(id)
            && r.local_job.as_deref() == Some(job)
        {
            r.local_job = None;
            r.agent_state = AgentState::Unknown;
        }
    }

    /// Records how the robot's test pattern is going.
    pub fn set_test(&self, id: &str, test: TestView) {
        if let Some(r) = self.write().get_mut(id) {
            r.test = Some(test);
        }
    }

    /// The job this service is drawing on the robot.
    pub fn local_job(&self, id: &str) -> Option<String> {
        self.read().get(id).and_then(|r| r.local_job.clone())
    }

    pub fn record_ok(&self, id: &str, info: &InfoSummary) -> bool {
        let mut map = self.write();
        let Some(r) = map.get_mut(id) else { return false };
        let was_unhealthy = r.checked && !r.healthy;
        r.checked = true;
        r.healthy = true;
        r.agent_state = info.state;
        r.agent_job = info.current_job.clone();
        r.canvas = Some(info.canvas);
        // What the agent says about itself is shown to operators: bounded, no control text.
        r.model = Some(clean_text(&info.model, 100));
        r.driver = Some(clean_text(&info.driver, 100));
        r.agent_robot_id = valid_robot_id(&info.robot_id).then(|| info.robot_id.clone());
        r.calibrated = Some(info.calibrated);
        r.calibration_source =
            Some(clean_text(&info.calibration_source, MAX_FOREIGN_TEXT)).filter(|s| !s.is_empty());
        r.fault = info.fault.as_deref().map(|f| clean_text(f, MAX_FOREIGN_TEXT));
        r.sheet_used_by = info.sheet_used_by.as_deref().map(|j| clean_text(j, 100));
        r.last_seen_ms = Some(now_ms());
        r.last_error = None;
        r.failures = 0;
        was_unhealthy
    }

    /// A call failed: the robot is unhealthy until it answers again.
    pub fn record_failure(&self, id: &str, error: &str) -> bool {
        let mut map = self.write();
        let Some(r) = map.get_mut(id) else { return false };
        let was_healthy = r.healthy || !r.checked;
        r.checked = true;
        r.healthy = false;
        r.agent_state = AgentState::Unknown;
        // What the agent last said it was drawing is no longer known either: shown, it would
        // put a job that is drawn elsewhere by now on two robots.
        r.agent_job = None;
        r.last_error = Some(clean_text(error, MAX_FOREIGN_TEXT));
        r.failures = r.failures.saturating_add(1);
        was_healthy
    }

    /// Robots per displayed state, for metrics.
    pub fn state_counts(&self) -> Vec<(String, i64)> {
        let mut counts: HashMap<String, i64> =
            ["idle", "needs_sheet", "drawing", "busy", "fault", "unhealthy", "unknown"]
                .into_iter()
                .map(|s| (s.to_string(), 0))
                .collect();
        for v in self.views() {
            *counts.entry(v.state).or_default() += 1;
        }
        let mut out: Vec<(String, i64)> = counts.into_iter().collect();
        out.sort();
        out
    }
}
