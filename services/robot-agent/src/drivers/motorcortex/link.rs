//! The link task: owns the protocol client on its own thread and runtime, engages the arm on
//! request, and for every joint frame the controller publishes checks the state, reports the
//! frame as feedback and writes the next queued set-point.

use std::sync::Arc;
use std::time::{Duration, Instant};

use motorcortex::{Client, ConnectOptions, Subscription};
use tokio::sync::mpsc;

use super::config::McConfig;
use super::{Ctl, SetpointTrace, Shared, controller_lost, event, fault, push_feedback, state};
use crate::drivers::{DriverError, Feedback};
use crate::model::{JOINTS, Joints};

/// How often the state is polled while the controller changes state.
const STATE_POLL: Duration = Duration::from_millis(20);

/// Entry of the link thread: connects, reports readiness, then serves until shut down.
pub(super) fn run(
    cfg: McConfig,
    opts: ConnectOptions,
    shared: Arc<Shared>,
    ctl: mpsc::Receiver<Ctl>,
    ready: std::sync::mpsc::SyncSender<Result<(), DriverError>>,
) {
    let rt = match tokio::runtime::Builder::new_current_thread().enable_all().build() {
        Ok(rt) => rt,
        Err(e) => {
            let _ = ready.send(Err(DriverError::Disconnected(format!("no async runtime: {e}"))));
            return;
        }
    };
    rt.block_on(async move {
        let mut link = Link { cfg, opts, shared, client: None, sub: None, divider: 0 };
        match link.connect().await {
            Ok(()) => {
                let _ = ready.send(Ok(()));
            }
            Err(e) => {
                let _ = ready.send(Err(e));
                return;
            }
        }
        link.serve(ctl).await;
        if let Some(c) = link.client.take() {
            c.close().await;
        }
    });
}

/// Maps a client error of the start-up or engage phase to the driver's terms.
pub(super) fn connect_error(url: &str, e: motorcortex::Error) -> DriverError {
    use motorcortex::Error as E;
    match e {
        E::LoginRefused(status) => DriverError::Refused(format!(
            "the controller at {url} refused the login ({status:?}); check the credentials"
        )),
        E::Tls { reason, .. } => DriverError::Refused(format!(
            "TLS to the controller at {url} failed: {reason}; the configured certificate pin \
             does not match this controller"
        )),
        E::TlsConfig(reason) => DriverError::Refused(format!("TLS configuration: {reason}")),
        e if e.is_connection_problem() => {
            DriverError::Disconnected(format!("controller at {url}: {e}"))
        }
        e => DriverError::Refused(format!("controller at {url}: {e}")),
    }
}

struct Link {
    cfg: McConfig,
    opts: ConnectOptions,
    shared: Arc<Shared>,
    client: Option<Client>,
    sub: Option<Subscription>,
    divider: u32,
}

enum Ev {
    Ctl(Option<Ctl>),
    Frame(motorcortex::Result<motorcortex::Frame>),
}

async fn next_frame(
    sub: &mut Option<Subscription>,
    within: Duration,
) -> motorcortex::Result<motorcortex::Frame> {
    match sub {
        Some(s) => s.next_within(within).await,
        None => std::future::pending().await,
    }
}

/// The six joints of a frame value.
fn joints_of(v: &motorcortex::Value) -> Option<Joints> {
    let f = v.as_f64s()?;
    (f.len() >= JOINTS && f.iter().take(JOINTS).all(|x| x.is_finite()))
        .then(|| std::array::from_fn(|i| f[i]))
}

impl Link {
    async fn connect(&mut self) -> Result<(), DriverError> {
        self.sub = None;
        if let Some(c) = self.client.take() {
            c.close().await;
        }
        let url = self.cfg.url.clone();
        let client =
            Client::connect(self.opts.clone()).await.map_err(|e| connect_error(&url, e))?;
        let tree = client.tree();
        let missing: Vec<String> = self
            .cfg
            .paths
            .all()
            .iter()
            .filter(|(_, p)| !tree.contains(p))
            .map(|(name, p)| format!("{name} = {p:?}"))
            .collect();
        if !missing.is_empty() {
            client.close().await;
            return Err(DriverError::Refused(format!(
                "the controller at {url} has no {} (set them in [motorcortex.paths])",
                missing.join(", ")
            )));
        }
        for (name, p) in [
            ("joints_actual", &self.cfg.paths.joints_actual),
            ("setpoint", &self.cfg.paths.setpoint),
        ] {
            let n = tree.get(p).map_or(0, |i| i.number_of_elements);
            if (n as usize) < JOINTS {
                client.close().await;
                return Err(DriverError::Refused(format!(
                    "{name} {p:?} has {n} elements on this controller, six are needed"
                )));
            }
        }
        tracing::info!(url = %url, parameters = tree.len(), routed = client.is_routed(), "controller connected");
        self.client = Some(client);
        Ok(())
    }

    fn client(&self) -> Result<&Client, DriverError> {
        self.client.as_ref().ok_or_else(|| DriverError::Disconnected("not connected".into()))
    }

    async fn read_state(&self) -> Result<i32, DriverError> {
        let c = self.client()?;
        let p = c.get(&self.cfg.paths.state).await.map_err(|e| connect_error(&self.cfg.url, e))?;
        p.value.as_i64().map(|v| v as i32).ok_or_else(|| {
            DriverError::Refused(format!("{} is not an integer state", self.cfg.paths.state))
        })
    }

    async fn send_event(&self, ev: i32) -> Result<(), DriverError> {
        let c = self.client()?;
        c.set(&self.cfg.paths.state_command, ev).await.map_err(|e| connect_error(&self.cfg.url, e))
    }

    /// Polls the state until `done` holds for it, or the deadline passes.
    async fn wait_state(
        &self,
        deadline: Instant,
        done: impl Fn(i32) -> bool,
    ) -> Result<i32, DriverError> {
        loop {
            let s = self.read_state().await?;
            if done(s) || Instant::now() >= deadline {
                return Ok(s);
            }
            tokio::time::sleep(STATE_POLL).await;
        }
    }

    /// Connects if needed, acknowledges errors, engages, subscribes and returns the joints of
    /// the first frame.
    async fn engage(&mut self, divider: u32, deadline: Instant) -> Result<Joints, DriverError> {
        {
            let mut st = self.shared.lock();
            st.active = false;
            st.queue.clear();
        }
        self.shared.notify();
        let connected = self.client.as_ref().is_some_and(|c| c.is_connected());
        if !connected {
            tracing::info!(url = %self.cfg.url, "connecting to the controller");
            self.connect().await?;
        }
        let mut s = self.read_state().await?;
        if state::is_estop(s) || s == state::FORCEDISENGAGED {
            tracing::info!(state = s, "acknowledging the controller's error");
            self.send_event(event::ACKNOWLEDGE_ERROR).await?;
            s = self
                .wait_state(deadline, |s| !state::is_estop(s) && s != state::FORCEDISENGAGED)
                .await?;
            if state::is_estop(s) {
                return Err(fault(
                    "emergency_stop",
                    "the emergency stop is still active; release it and Reset",
                ));
            }
        }
        if s != state::ENGAGED {
            tracing::info!(state = s, "engaging the arm");
            self.send_event(event::GOTO_ENGAGED).await?;
            s = self.wait_state(deadline, |s| s == state::ENGAGED || state::is_estop(s)).await?;
            if state::is_estop(s) {
                return Err(fault("emergency_stop", "emergency stop while engaging"));
            }
            if s != state::ENGAGED {
                return Err(DriverError::Timeout(format!(
                    "the arm did not engage (state {s}; OFF {}, DISENGAGED {})",
                    state::OFF,
                    state::DISENGAGED
                )));
            }
        }
        if self.sub.is_none() || self.divider != divider {
            if let Some(old) = self.sub.take() {
                let _ = old.close().await;
            }
            let c = self.client()?;
            let paths = [self.cfg.paths.joints_actual.as_str(), self.cfg.paths.state.as_str()];
            let sub = c
                .subscribe("geminipainter-driver", &paths, divider)
                .await
                .map_err(|e| connect_error(&self.cfg.url, e))?;
            self.sub = Some(sub);
            self.divider = divider;
        }
        let sub = self.sub.as_mut().expect("subscribed above");
        let _ = sub.latest();
        let left = deadline.saturating_duration_since(Instant::now()).max(self.cfg.watchdog);
        let frame = sub.next_within(left).await.map_err(|e| match e {
            motorcortex::Error::Timeout { .. } => controller_lost("no joint frame after engaging"),
            e => connect_error(&self.cfg.url, e),
        })?;
        let q = frame.values.first().and_then(joints_of).ok_or_else(|| {
            DriverError::Refused("the joint frame does not hold six joint angles".into())
        })?;
        let mut st = self.shared.lock();
        st.queue.clear();
        st.feedback.clear();
        st.fault = None;
        st.written = None;
        st.last_actual = Some(q);
        st.last_frame_at = Some(Instant::now());
        st.state = Some(state::ENGAGED);
        st.active = true;
        drop(st);
        tracing::info!(divider, "arm engaged, streaming");
        Ok(q)
    }

    async fn serve(&mut self, mut ctl: mpsc::Receiver<Ctl>) {
        loop {
            let ev = tokio::select! {
                c = ctl.recv() => Ev::Ctl(c),
                f = next_frame(&mut self.sub, self.cfg.watchdog) => Ev::Frame(f),
            };
            match ev {
                Ev::Ctl(None | Some(Ctl::Shutdown)) => return,
                Ev::Ctl(Some(Ctl::Engage { divider, deadline, reply })) => {
                    let r = self.engage(divider, deadline).await;
                    if let Err(e) = &r {
                        tracing::warn!(error = %e, "engage failed");
                    }
                    let _ = reply.send(r);
                }
                Ev::Frame(Ok(frame)) => self.on_frame(&frame).await,
                Ev::Frame(Err(e)) => self.on_frame_error(e),
            }
        }
    }

    /// Records a fault, stops streaming and wakes the executor.
    fn set_fault(&self, e: DriverError) {
        let mut st = self.shared.lock();
        if st.active {
            tracing::error!(error = %e, "controller fault while streaming");
        }
        st.active = false;
        st.queue.clear();
        if st.fault.is_none() {
            st.fault = Some(e);
        }
        drop(st);
        self.shared.notify();
    }

    fn on_frame_error(&mut self, e: motorcortex::Error) {
        let active = self.shared.lock().active;
        match e {
            motorcortex::Error::Timeout { .. } => {
                if active {
                    self.set_fault(controller_lost(format!(
                        "no joint frame from the controller for {} ms",
                        self.cfg.watchdog.as_millis()
                    )));
                }
            }
            e => {
                // The data stream is gone: nothing more arrives on this subscription, and the
                // next engage reconnects.
                self.sub = None;
                if let Some(c) = self.client.take() {
                    tokio::spawn(async move { c.close().await });
                }
                if active {
                    self.set_fault(controller_lost(format!("connection to the controller: {e}")));
                } else {
                    tracing::warn!(error = %e, "controller connection lost while idle");
                }
            }
        }
    }

    async fn on_frame(&mut self, frame: &motorcortex::Frame) {
        let q = frame.values.first().and_then(joints_of);
        let s = frame.values.get(1).and_then(|v| v.as_i64()).map(|v| v as i32);
        let (Some(q), Some(s)) = (q, s) else {
            self.set_fault(fault("controller_protocol", "a joint frame without joints or state"));
            return;
        };
        let frame_at = Instant::now();
        let next = {
            let mut st = self.shared.lock();
            st.last_actual = Some(q);
            st.last_frame_at = Some(Instant::now());
            st.state = Some(s);
            if !st.active {
                return;
            }
            if let Some(seq) = st.written {
                push_feedback(&mut st, Feedback { seq, q });
            }
            if state::is_estop(s) || s != state::ENGAGED {
                drop(st);
                self.set_fault(if state::is_estop(s) {
                    fault(
                        "emergency_stop",
                        format!("the controller reports an emergency stop (state {s})"),
                    )
                } else {
                    fault(
                        "controller_disengaged",
                        format!("the controller left ENGAGED while drawing (state {s})"),
                    )
                });
                return;
            }
            st.queue.pop_front()
        };
        self.shared.notify();
        let Some((seq, target, queued_at)) = next else { return };
        let Ok(c) = self.client() else { return };
        let write = c.set(&self.cfg.paths.setpoint, target.to_vec());
        match tokio::time::timeout(self.cfg.watchdog, write).await {
            Ok(Ok(())) => {
                let mut st = self.shared.lock();
                if st.active {
                    st.written = Some(seq);
                }
                if let Some(t) = st.trace.as_mut() {
                    t.push(SetpointTrace { seq, queued_at, frame_at, written_at: Instant::now() });
                }
            }
            Ok(Err(e)) if !e.is_connection_problem() => {
                // A controller refuses set-points once it is in an emergency stop, and the
                // refusal can arrive before the frame that reports the state: ask, so the
                // operator is told about the e-stop rather than a refused write.
                let estop = tokio::time::timeout(self.cfg.watchdog, self.read_state())
                    .await
                    .ok()
                    .and_then(Result::ok)
                    .filter(|s| state::is_estop(*s));
                self.set_fault(match estop {
                    Some(s) => fault(
                        "emergency_stop",
                        format!("the controller reports an emergency stop (state {s})"),
                    ),
                    None => fault(
                        "setpoint_refused",
                        format!("the controller refused a set-point: {e}"),
                    ),
                });
            }
            Ok(Err(e)) => self.set_fault(controller_lost(format!("writing a set-point: {e}"))),
            Err(_) => self.set_fault(controller_lost(format!(
                "the controller did not acknowledge a set-point within {} ms",
                self.cfg.watchdog.as_millis()
            ))),
        }
    }
}
