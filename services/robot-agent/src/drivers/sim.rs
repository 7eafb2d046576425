//! The simulated arm: a controller thread that follows streamed joint set-points in (scaled)
//! real time, checks the commanded motion against the joint limits like a real controller,
//! and reports its actual joints every cycle.
//!
//! The controller runs on its own thread behind the same look-ahead buffer a real link has, so
//! the executor's pacing, watchdog and stop logic are exercised for real: when failure
//! injection makes the sim "stop answering", the thread simply stops consuming set-points and
//! reporting, and only the caller's deadlines notice.
//!
//! Simulated time advances only while set-points are queued: a host that falls behind (a busy
//! test machine) makes the simulated arm wait rather than starve, which keeps limit checks
//! about the planned motion and not about scheduling jitter.

use std::collections::VecDeque;
use std::sync::{Arc, Condvar, Mutex, MutexGuard};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

use super::{Driver, DriverError, DriverFault, DriverKind, Feedback};
use crate::model::{JOINTS, JointLimits, Joints};

/// How the simulated arm behaves, including the failures tests inject.
#[derive(Debug, Clone)]
pub struct SimConfig {
    /// Simulated seconds per wall-clock second (1 = real time).
    pub speed: f64,
    pub limits: JointLimits,
    /// Relative slack on the velocity check (the planner samples exactly at the limit).
    pub velocity_tolerance: f64,
    /// Relative slack on the acceleration check.
    pub acceleration_tolerance: f64,
    /// Time constant (s) of the first-order lag with which the joints follow their set-points.
    pub lag_s: f64,
    /// Set-points the controller buffers ahead of execution.
    pub lookahead: usize,
    /// Failure injection: stop answering after this much simulated motion (s) per engagement.
    pub fail_after_s: Option<f64>,
    /// Failure injection: stop answering after this many executed cycles per engagement.
    pub fail_after_cycles: Option<u64>,
    /// Failure injection: report a drive fault on `fault_joint` after this much motion (s).
    pub joint_fault_after_s: Option<f64>,
    /// 0-based joint that the injected drive fault names.
    pub fault_joint: usize,
    /// Failure injection: once the controller has had no set-point for this long (wall
    /// seconds), joint 1 is moved by `nudge_rad`, as if someone pushed the arm while it held
    /// (once per engagement).
    pub nudge_after_idle_s: Option<f64>,
    pub nudge_rad: f64,
}

impl Default for SimConfig {
    fn default() -> Self {
        SimConfig {
            speed: 1.0,
            limits: JointLimits::wide(),
            velocity_tolerance: 0.02,
            acceleration_tolerance: 0.10,
            lag_s: 0.003,
            lookahead: 16,
            fail_after_s: None,
            fail_after_cycles: None,
            joint_fault_after_s: None,
            fault_joint: 2,
            nudge_after_idle_s: None,
            nudge_rad: 0.05,
        }
    }
}

#[derive(Debug)]
struct LinkState {
    setpoints: VecDeque<(u64, Joints)>,
    feedback: VecDeque<Feedback>,
    fault: Option<DriverFault>,
    actual: Joints,
    /// The host went away: the controller thread ends.
    closed: bool,
    /// Injected: the controller no longer consumes or reports (host-invisible).
    hung: bool,
    /// A new motion starts from rest where the arm stands (set on engage): the controller
    /// forgets the last stream's set-point and velocity, which a stream cut off mid-motion
    /// (a host timeout, an abort) left behind.
    from_rest: bool,
}

#[derive(Debug)]
struct Shared {
    state: Mutex<LinkState>,
    /// Wakes the controller: a set-point was queued or the link closed.
    to_controller: Condvar,
    /// Wakes the host: buffer space, feedback or a fault.
    to_host: Condvar,
}

impl Shared {
    fn lock(&self) -> MutexGuard<'_, LinkState> {
        // A panic on the controller thread must not take the host down with a poisoned lock.
        self.state.lock().unwrap_or_else(|e| e.into_inner())
    }
}

#[derive(Debug)]
struct Link {
    shared: Arc<Shared>,
    cycle_s: f64,
    thread: Option<JoinHandle<()>>,
}

impl Link {
    fn start(cfg: &SimConfig, cycle_s: f64, q0: Joints) -> Result<Link, DriverError> {
        let shared = Arc::new(Shared {
            state: Mutex::new(LinkState {
                setpoints: VecDeque::with_capacity(cfg.lookahead),
                feedback: VecDeque::new(),
                fault: None,
                actual: q0,
                closed: false,
                hung: false,
                from_rest: false,
            }),
            to_controller: Condvar::new(),
            to_host: Condvar::new(),
        });
        let thread = {
            let shared = shared.clone();
            let cfg = cfg.clone();
            std::thread::Builder::new()
                .name("sim-controller".into())
                .spawn(move || controller(&shared, &cfg, cycle_s, q0))
                .map_err(|e| {
                    DriverError::Disconnected(format!("cannot start the sim controller: {e}"))
                })?
        };
        Ok(Link { shared, cycle_s, thread: Some(thread) })
    }

    fn healthy(&self) -> bool {
        let st = self.shared.lock();
        !st.hung && st.fault.is_none() && !st.closed
    }
}

impl Drop for Link {
    fn drop(&mut self) {
        self.shared.lock().closed = true;
        self.shared.to_controller.notify_all();
        if let Some(t) = self.thread.take() {
            let _ = t.join();
        }
    }
}

/// The controller loop: one iteration per executed cycle.
fn controller(shared: &Shared, cfg: &SimConfig, dt: f64, q0: Joints) {
    let lim = &cfg.limits;
    let alpha = if cfg.lag_s > 0.0 { 1.0 - (-dt / cfg.lag_s).exp() } else { 1.0 };
    let speed = if cfg.speed.is_finite() && cfg.speed > 0.0 { cfg.speed } else { 1.0 };
    let mut actual = q0;
    let mut prev_sp = q0;
    let mut prev_v = [0.0; JOINTS];
    let mut cycles: u64 = 0;
    let mut anchor_wall = Instant::now();
    let mut anchor_sim = 0.0_f64;
    let mut nudge = cfg.nudge_after_idle_s.filter(|s| s.is_finite() && *s >= 0.0);
    let mut idle_from = Instant::now();
    loop {
        let mut nudged_to = None;
        let mut rest_at = None;
        let (seq, sp) = {
            let mut st = shared.lock();
            loop {
                if st.closed {
                    return;
                }
                if !st.hung
                    && let Some(x) = st.setpoints.pop_front()
                {
                    if std::mem::take(&mut st.from_rest) {
                        rest_at = Some(st.actual);
                    }
                    break x;
                }
                let Some(after) = nudge else {
                    st = shared.to_controller.wait(st).unwrap_or_else(|e| e.into_inner());
                    continue;
                };
                let due = idle_from + Duration::from_secs_f64(after);
                let now = Instant::now();
                if now < due {
                    st = shared
                        .to_controller
                        .wait_timeout(st, due - now)
                        .unwrap_or_else(|e| e.into_inner())
                        .0;
                    continue;
                }
                nudge = None;
                st.actual[0] += cfg.nudge_rad;
                nudged_to = Some(st.actual);
                tracing::warn!(rad = cfg.nudge_rad, "sim controller: injected nudge of joint 1");
            }
        };
        if let Some(q) = rest_at {
            actual = q;
            prev_sp = q;
            prev_v = [0.0; JOINTS];
        }
        if let Some(q) = nudged_to {
            // The arm was moved, not commanded: the controller holds it where it now is.
            actual = q;
            prev_sp = q;
            prev_v = [0.0; JOINTS];
        }
        shared.to_host.notify_all();

        let faulted = shared.lock().fault.is_some();
        if faulted {
            // A faulted controller holds the arm and ignores the stream until acknowledged.
            continue;
        }

        let sim_t = cycles as f64 * dt;
        let target = anchor_wall + Duration::from_secs_f64((sim_t - anchor_sim) / speed);
        let now = Instant::now();
        if target > now + Duration::from_millis(1) {
            std::thread::sleep(target - now);
        } else if now > target + Duration::from_millis(50) {
            // Idle or starved: restart the clock instead of racing to catch up.
            anchor_wall = now;
            anchor_sim = sim_t;
        }
        cycles += 1;

        let mut v = [0.0; JOINTS];
        let mut fault = None;
        for j in 0..JOINTS {
            v[j] = (sp[j] - prev_sp[j]) / dt;
            let a = (v[j] - prev_v[j]) / dt;
            let t = sim_t + dt;
            if !sp[j].is_finite() {
                fault = Some(format!("joint {} set-point is not a number at t={t:.3} s", j + 1));
            } else if sp[j] < lim.position_min[j] - 1e-9 || sp[j] > lim.position_max[j] + 1e-9 {
                fault = Some(format!(
                    "joint {} commanded position {:.4} rad outside [{:.4}, {:.4}] at t={t:.3} s",
                    j + 1,
                    sp[j],
                    lim.position_min[j],
                    lim.position_max[j]
                ));
            } else if v[j].abs() > lim.velocity[j] * (1.0 + cfg.velocity_tolerance) + 1e-9 {
                fault = Some(format!(
                    "joint {} commanded velocity {:.4} rad/s exceeds the limit {:.4} rad/s at \
                     t={t:.3} s",
                    j + 1,
                    v[j].abs(),
                    lim.velocity[j]
                ));
            } else if a.abs() > lim.acceleration[j] * (1.0 + cfg.acceleration_tolerance) + 1e-6 {
                fault = Some(format!(
                    "joint {} commanded acceleration {:.3} rad/s² exceeds the limit {:.3} rad/s² \
                     at t={t:.3} s",
                    j + 1,
                    a.abs(),
                    lim.acceleration[j]
                ));
            }
            if fault.is_some() {
                break;
            }
        }
        if let Some(mut message) = fault {
            message.push_str(&format!(" (set-point #{seq})"));
            tracing::warn!(%message, "sim controller: limit violation, holding the arm");
            let mut st = shared.lock();
            st.fault = Some(DriverFault { code: "limit_violation", message });
            st.setpoints.clear();
            drop(st);
            shared.to_host.notify_all();
            continue;
        }
        prev_sp = sp;
        prev_v = v;
        for j in 0..JOINTS {
            actual[j] += alpha * (sp[j] - actual[j]);
        }

        let motion_s = cycles as f64 * dt;
        let hang = cfg.fail_after_s.is_some_and(|t| motion_s > t)
            || cfg.fail_after_cycles.is_some_and(|n| cycles > n);
        let joint_fault = cfg.joint_fault_after_s.is_some_and(|t| motion_s > t);

        let mut st = shared.lock();
        if hang {
            tracing::warn!(cycles, "sim controller: injected failure, no longer answering");
            st.hung = true;
            continue;
        }
        st.actual = actual;
        st.feedback.push_back(Feedback { seq, q: actual });
        if joint_fault {
            let j = cfg.fault_joint.min(JOINTS - 1);
            st.fault = Some(DriverFault {
                code: "joint_fault",
                message: format!(
                    "joint {} drive fault at t={motion_s:.3} s (injected by the simulator)",
                    j + 1
                ),
            });
            st.setpoints.clear();
        }
        drop(st);
        shared.to_host.notify_all();
        idle_from = Instant::now();
    }
}

/// The `sim` driver: owns the simulated controller and reconnects it on [`Driver::engage`].
#[derive(Debug)]
pub struct SimDriver {
    cfg: SimConfig,
    link: Option<Link>,
    /// Where the arm rests while no controller thread runs.
    parked: Joints,
}

impl SimDriver {
    /// A simulated arm resting at `home`.
    pub fn new(cfg: SimConfig, home: Joints) -> Self {
        SimDriver { cfg, link: None, parked: home }
    }

    fn link(&self) -> Result<&Link, DriverError> {
        self.link.as_ref().ok_or_else(|| DriverError::Disconnected("sim arm not engaged".into()))
    }
}

impl Driver for SimDriver {
    fn kind(&self) -> DriverKind {
        DriverKind::Sim
    }

    fn engage(&mut self, cycle_s: f64, _deadline: Instant) -> Result<Joints, DriverError> {
        if !(cycle_s.is_finite() && cycle_s > 0.0) {
            return Err(DriverError::Refused(format!("invalid controller cycle {cycle_s} s")));
        }
        let reuse = self.link.as_ref().is_some_and(|l| l.healthy() && l.cycle_s == cycle_s);
        if !reuse {
            if let Some(old) = self.link.take() {
                // A hung or faulted controller is "power-cycled": the arm stays where it was.
                self.parked = old.shared.lock().actual;
            }
            self.link = Some(Link::start(&self.cfg, cycle_s, self.parked)?);
        }
        let mut st = self.link()?.shared.lock();
        st.setpoints.clear();
        st.feedback.clear();
        st.from_rest = true;
        Ok(st.actual)
    }

    fn command(&mut self, seq: u64, q: &Joints, deadline: Instant) -> Result<(), DriverError> {
        let link = self.link()?;
        let cap = self.cfg.lookahead.max(1);
        let shared = &link.shared;
        let waited_from = Instant::now();
        let mut st = shared.lock();
        loop {
            if let Some(f) = &st.fault {
                return Err(DriverError::Fault(f.clone()));
            }
            if st.setpoints.len() < cap {
                st.setpoints.push_back((seq, *q));
                drop(st);
                shared.to_controller.notify_one();
                return Ok(());
            }
            let now = Instant::now();
            if now >= deadline {
                return Err(DriverError::Timeout(format!(
                    "the controller accepted no set-point for {} ms",
                    (now - waited_from).as_millis()
                )));
            }
            st = shared
                .to_host
                .wait_timeout(st, deadline - now)
                .unwrap_or_else(|e| e.into_inner())
                .0;
        }
    }

    fn feedback(
        &mut self,
        out: &mut Vec<Feedback>,
        deadline: Option<Instant>,
    ) -> Result<(), DriverError> {
        let shared = &self.link()?.shared;
        let mut st = shared.lock();
        loop {
            if !st.feedback.is_empty() {
                out.extend(st.feedback.drain(..));
                return Ok(());
            }
            if let Some(f) = &st.fault {
                return Err(DriverError::Fault(f.clone()));
            }
            let now = Instant::now();
            match deadline {
                Some(d) if d > now => {
                    st = shared
                        .to_host
                        .wait_timeout(st, d - now)
                        .unwrap_or_else(|e| e.into_inner())
                        .0;
                }
                _ => return Ok(()),
            }
        }
    }

    fn stop(&mut self) {
        if let Some(link) = &self.link {
            link.shared.lock().setpoints.clear();
            link.shared.to_host.notify_all();
        }
    }

    fn last_actual(&self) -> Option<Joints> {
        Some(match &self.link {
            Some(l) => l.shared.lock().actual,
            None => self.parked,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const DT: f64 = 0.002;

    fn fast(cfg: SimConfig) -> SimConfig {
        SimConfig { speed: 1000.0, ..cfg }
    }

    /// A smooth rest-to-rest move of joint 1 by `dist` rad over `t` seconds (cosine profile).
    fn move_j1(dist: f64, t: f64) -> Vec<Joints> {
        let n = (t / DT).round() as usize;
        (0..=n)
            .map(|i| {
                let s = i as f64 / n as f64;
                let mut q = [0.0; JOINTS];
                q[0] = dist * 0.5 * (1.0 - (std::f64::consts::PI * s).cos());
                q
            })
            .collect()
    }

    fn stream(d: &mut SimDriver, traj: &[Joints]) -> Result<Vec<Feedback>, DriverError> {
        let mut fb = Vec::new();
        for (i, q) in traj.iter().enumerate() {
            d.command(i as u64, q, Instant::now() + Duration::from_millis(200))?;
            d.feedback(&mut fb, None)?;
        }
        let end = Instant::now() + Duration::from_millis(500);
        while fb.last().map(|f| f.seq + 1) != Some(traj.len() as u64) {
            if Instant::now() > end {
                return Err(DriverError::Timeout("test: no final feedback".into()));
            }
            d.feedback(&mut fb, Some(Instant::now() + Duration::from_millis(50)))?;
        }
        Ok(fb)
    }

    #[test]
    fn follows_a_smooth_move_and_reports_every_cycle() {
        let mut d = SimDriver::new(fast(SimConfig::default()), [0.0; JOINTS]);
        d.engage(DT, Instant::now()).unwrap();
        let traj = move_j1(0.5, 1.0);
        let fb = stream(&mut d, &traj).unwrap();
        assert_eq!(fb.len(), traj.len());
        assert!(fb.iter().enumerate().all(|(i, f)| f.seq == i as u64));
        // First-order lag: close behind the set-point, converging at rest.
        let last = fb.last().unwrap().q[0];
        assert!((last - 0.5).abs() < 1e-3, "{last}");
        let mid = fb[traj.len() / 2].q[0];
        assert!((mid - traj[traj.len() / 2][0]).abs() < 0.01, "{mid}");
    }

    #[test]
    fn a_velocity_jump_faults_the_controller() {
        let mut d = SimDriver::new(fast(SimConfig::default()), [0.0; JOINTS]);
        d.engage(DT, Instant::now()).unwrap();
        // 0.1 rad in one 2 ms cycle = 50 rad/s.
        let mut traj = vec![[0.0; JOINTS]; 3];
        traj.push([0.1, 0.0, 0.0, 0.0, 0.0, 0.0]);
        traj.extend(vec![[0.1, 0.0, 0.0, 0.0, 0.0, 0.0]; 40]);
        let err = stream(&mut d, &traj).unwrap_err();
        match err {
            DriverError::Fault(f) => {
                assert_eq!(f.code, "limit_violation");
                assert!(f.message.contains("joint 1 commanded velocity"), "{}", f.message);
            }
            other => panic!("expected a fault, got {other:?}"),
        }
        // Acknowledging (engage) clears the fault; the arm stays where it was.
        let q = d.engage(DT, Instant::now()).unwrap();
        assert!(q[0].abs() < 1e-9, "the rejected set-point was not executed: {q:?}");
    }

    #[test]
    fn an_acceleration_step_beyond_the_limit_faults() {
        let mut d = SimDriver::new(fast(SimConfig::default()), [0.0; JOINTS]);
        d.engage(DT, Instant::now()).unwrap();
        // 1 rad/s reached in one cycle: 500 rad/s² ≫ 6.28.
        let traj: Vec<Joints> = (0..50).map(|i| [i as f64 * DT, 0.0, 0.0, 0.0, 0.0, 0.0]).collect();
        let err = stream(&mut d, &traj).unwrap_err();
        assert!(
            matches!(&err, DriverError::Fault(f) if f.message.contains("acceleration")),
            "{err}"
        );
    }

    #[test]
    fn a_motion_cut_off_mid_stream_leaves_no_velocity_for_the_next_one() {
        let mut d = SimDriver::new(fast(SimConfig::default()), [0.0; JOINTS]);
        d.engage(DT, Instant::now()).unwrap();
        // Half of a move, at full speed when the host stops sending (a timeout, an abort).
        let traj = move_j1(0.5, 1.0);
        stream(&mut d, &traj[..traj.len() / 2]).unwrap();
        d.stop();
        // The next drawing starts at rest where the arm stands; its first set-point is there.
        let q = d.engage(DT, Instant::now()).unwrap();
        let from: Vec<Joints> = move_j1(0.1, 0.5)
            .into_iter()
            .map(|p| [q[0] + p[0], q[1], q[2], q[3], q[4], q[5]])
            .collect();
        let fb = stream(&mut d, &from).expect("a move from rest after a cut-off one is legal");
        assert_eq!(fb.len(), from.len());
    }

    #[test]
    fn position_limits_are_enforced() {
        let mut limits = JointLimits::wide();
        limits.position_max[0] = 0.2;
        let mut d =
            SimDriver::new(fast(SimConfig { limits, ..SimConfig::default() }), [0.0; JOINTS]);
        d.engage(DT, Instant::now()).unwrap();
        let err = stream(&mut d, &move_j1(0.5, 1.0)).unwrap_err();
        assert!(matches!(&err, DriverError::Fault(f) if f.message.contains("outside")), "{err}");
    }

    #[test]
    fn injected_hang_is_seen_only_through_deadlines() {
        let cfg = SimConfig { fail_after_cycles: Some(100), ..fast(SimConfig::default()) };
        let mut d = SimDriver::new(cfg, [0.0; JOINTS]);
        d.engage(DT, Instant::now()).unwrap();
        let err = stream(&mut d, &move_j1(0.5, 1.0)).unwrap_err();
        assert_eq!(err.code(), "driver_timeout", "{err}");
        // Reconnecting gives a fresh controller at the last reported pose.
        let q = d.engage(DT, Instant::now()).unwrap();
        assert!(q[0] > 0.0 && q[0] < 0.1, "{q:?}");
    }

    #[test]
    fn injected_joint_fault_is_reported_with_its_joint() {
        let cfg = SimConfig {
            joint_fault_after_s: Some(0.2),
            fault_joint: 3,
            ..fast(SimConfig::default())
        };
        let mut d = SimDriver::new(cfg, [0.0; JOINTS]);
        d.engage(DT, Instant::now()).unwrap();
        let err = stream(&mut d, &move_j1(0.5, 1.0)).unwrap_err();
        assert_eq!(err.code(), "joint_fault");
        assert!(err.to_string().contains("joint 4"), "{err}");
    }

    #[test]
    fn real_time_pacing_follows_the_speed_factor() {
        // 0.4 s of motion at 4× must take about 0.1 s of wall time, never much less.
        let mut d = SimDriver::new(SimConfig { speed: 4.0, ..SimConfig::default() }, [0.0; JOINTS]);
        d.engage(DT, Instant::now()).unwrap();
        let t0 = Instant::now();
        stream(&mut d, &move_j1(0.1, 0.4)).unwrap();
        let wall = t0.elapsed().as_secs_f64();
        assert!(wall >= 0.09, "ran faster than the speed factor allows: {wall}");
    }
}
