//! The Motorcortex driver against the loopback mock controller: set-point period jitter at
//! 250 Hz (as the driver sees the acknowledgements and as the controller receives the writes),
//! Abort → first stop set-point at the controller, and the driver's CPU while drawing (its link
//! thread plus the executor thread, from /proc/self/task). Not criterion: one drawing is the
//! sample. Prints a Markdown-ready summary.
#![allow(clippy::print_stdout)]

use std::sync::Arc;
use std::time::{Duration, Instant};

use motorcortex_mock::{MockConfig, MockHandle};
use robot_agent::{
    ExecSettings, McConfig, MotionConfig, MotionPlanner, MotorcortexDriver, PenOverrides, Progress,
    ProgressSink, StopSignal, execute,
};

struct Quiet;
impl ProgressSink for Quiet {
    fn send(&self, _: Progress) {}
    fn closed(&self) -> bool {
        false
    }
}

fn strokes() -> Vec<Vec<[f64; 2]>> {
    (0..6)
        .map(|i| {
            (0..40)
                .map(|k| {
                    let x = 30.0 + 3.5 * k as f64;
                    [x, 40.0 + 30.0 * i as f64 + 4.0 * (x / 25.0 * std::f64::consts::TAU).sin()]
                })
                .collect()
        })
        .collect()
}

/// utime + stime (clock ticks) of this process's threads whose name starts with `prefix`.
fn thread_ticks(prefix: &str) -> u64 {
    let mut total = 0;
    let Ok(dir) = std::fs::read_dir("/proc/self/task") else { return 0 };
    for t in dir.flatten() {
        let comm = std::fs::read_to_string(t.path().join("comm")).unwrap_or_default();
        if !comm.trim().starts_with(prefix) {
            continue;
        }
        let stat = std::fs::read_to_string(t.path().join("stat")).unwrap_or_default();
        // Fields after the parenthesised name: state is field 3; utime 14, stime 15.
        if let Some(rest) = stat.rsplit_once(')').map(|(_, r)| r) {
            let f: Vec<&str> = rest.split_whitespace().collect();
            total += f.get(11).and_then(|v| v.parse::<u64>().ok()).unwrap_or(0);
            total += f.get(12).and_then(|v| v.parse::<u64>().ok()).unwrap_or(0);
        }
    }
    total
}

fn percentile(v: &mut [f64], p: f64) -> f64 {
    v.sort_by(f64::total_cmp);
    if v.is_empty() {
        return f64::NAN;
    }
    v[((v.len() - 1) as f64 * p).round() as usize]
}

fn jitter(periods_ms: &[f64], nominal_ms: f64) -> (f64, f64, f64, usize) {
    let mut dev: Vec<f64> = periods_ms.iter().map(|p| (p - nominal_ms).abs()).collect();
    let n = dev.len();
    let p50 = percentile(&mut dev, 0.5);
    let p99 = percentile(&mut dev, 0.99);
    let max = dev.last().copied().unwrap_or(f64::NAN);
    (p50, p99, max, n)
}

fn loadavg() -> String {
    std::fs::read_to_string("/proc/loadavg").unwrap_or_default().trim().to_string()
}

fn main() {
    // The mock runs on its own runtime threads ("mock-*"), not counted as driver CPU.
    let rt = tokio::runtime::Builder::new_multi_thread()
        .worker_threads(1)
        .thread_name("mock-rt")
        .enable_all()
        .build()
        .unwrap();
    let planner = Arc::new(MotionPlanner::new(&MotionConfig::default()).unwrap());
    let m = rt
        .block_on(MockHandle::start(MockConfig {
            start_joints: planner.home_joints_at([105.0, 150.0]).unwrap(),
            ..MockConfig::default()
        }))
        .unwrap();
    let dir = tempfile::tempdir().unwrap();
    let pw = dir.path().join("pw");
    std::fs::write(&pw, "mock-password\n").unwrap();
    let mut cfg = McConfig::new(m.url());
    cfg.credentials.login = Some("operator".into());
    cfg.credentials.password_file = Some(pw);
    cfg.watchdog = Duration::from_millis(500);
    // Each abort leaves the arm mid-drawing; the next run moves back to the start.
    cfg.move_to_start = true;
    cfg.move_to_start_speed_scale = 1.0;
    if let Some(n) = std::env::var("MCX_BENCH_LOOKAHEAD").ok().and_then(|v| v.parse().ok()) {
        cfg.lookahead = n;
    }
    println!("lookahead {}", cfg.lookahead);
    let traj = planner.plan(&strokes(), [105.0, 150.0], &PenOverrides::default()).unwrap();
    let nominal_ms = traj.dt_s * 1e3;
    println!(
        "trajectory: {} samples at {:.0} Hz ({:.1} s); load before: {}",
        traj.joints.len(),
        1.0 / traj.dt_s,
        traj.duration_s,
        loadavg()
    );
    let settings = ExecSettings {
        watchdog: Duration::from_millis(1000),
        lift_clearance_mm: planner.board().lift_mm,
        ..ExecSettings::default()
    };

    // 1. A whole drawing: jitter and CPU.
    let mut driver = MotorcortexDriver::connect(cfg.clone(), *planner.limits()).unwrap();
    driver.enable_trace();
    let log_from = m.commands().len();
    let (p, t) = (planner.clone(), traj.clone());
    let (driver_back, ex, cpu_ticks, wall) = std::thread::Builder::new()
        .name("draw-bench".into())
        .spawn(move || {
            let before = thread_ticks("mcx-link") + thread_ticks("draw-bench");
            let t0 = Instant::now();
            let ex = execute(
                &mut driver,
                &*p,
                &t,
                &StopSignal::default(),
                &Quiet,
                &mut |_, _| {},
                settings,
            );
            let wall = t0.elapsed();
            let after = thread_ticks("mcx-link") + thread_ticks("draw-bench");
            (driver, ex, after - before, wall)
        })
        .unwrap()
        .join()
        .unwrap();
    let mut driver = driver_back;
    println!(
        "drawing: {:?}, {} set-points, wall {:.2} s",
        ex.outcome,
        ex.setpoints,
        wall.as_secs_f64()
    );
    let trace = driver.take_trace();
    let acks: Vec<f64> =
        trace.windows(2).map(|w| (w[1].written_at - w[0].written_at).as_secs_f64() * 1e3).collect();
    let (a50, a99, amax, an) = jitter(&acks, nominal_ms);
    let frames: Vec<f64> =
        trace.windows(2).map(|w| (w[1].frame_at - w[0].frame_at).as_secs_f64() * 1e3).collect();
    let (g50, g99, gmax, gn) = jitter(&frames, nominal_ms);
    println!(
        "| joint frame period jitter as received (the mock's publisher, for comparison) | p50 {g50:.3} ms, p99 {g99:.3} ms, max {gmax:.2} ms ({gn} periods) |"
    );
    let mut react: Vec<f64> =
        trace.iter().map(|t| (t.written_at - t.frame_at).as_secs_f64() * 1e3).collect();
    let f50 = percentile(&mut react, 0.5);
    let f99 = percentile(&mut react, 0.99);
    let fmax = react.last().copied().unwrap_or(f64::NAN);
    println!(
        "| frame arrival → set-point acknowledged (driver + one loopback RPC) | p50 {f50:.3} ms, p99 {f99:.3} ms, max {fmax:.2} ms |"
    );
    let log = m.commands();
    let recv: Vec<f64> = log[log_from..]
        .iter()
        .filter(|c| c.path == "root/ManipulatorControl/hostInJointPosition")
        .collect::<Vec<_>>()
        .windows(2)
        .map(|w| w[1].t_ms - w[0].t_ms)
        .collect();
    let (r50, r99, rmax, rn) = jitter(&recv, nominal_ms);
    let tck = 100.0; // USER_HZ on Linux
    let cpu_s = cpu_ticks as f64 / tck;
    println!(
        "| set-point period jitter, driver side (ack to ack) | p50 {a50:.3} ms, p99 {a99:.3} ms, max {amax:.2} ms ({an} periods) |"
    );
    println!(
        "| set-point period jitter, controller side (mock receipt) | p50 {r50:.3} ms, p99 {r99:.3} ms, max {rmax:.2} ms ({rn} periods) |"
    );
    println!(
        "| driver CPU while drawing (link + executor threads) | {cpu_s:.2} s over {:.1} s = {:.2} % of one core |",
        wall.as_secs_f64(),
        100.0 * cpu_s / wall.as_secs_f64()
    );

    // 2. Abort → the first set-point of the controlled stop at the controller.
    let mut lat = Vec::new();
    for k in 0..10 {
        let stop = Arc::new(StopSignal::default());
        let s2 = stop.clone();
        let delay = Duration::from_millis(1500 + 137 * k);
        driver.enable_trace();
        let (p, t) = (planner.clone(), traj.clone());
        let h = std::thread::spawn(move || {
            let ex = execute(&mut driver, &*p, &t, &s2, &Quiet, &mut |_, _| {}, settings);
            (driver, ex)
        });
        std::thread::sleep(delay);
        let at = Instant::now();
        stop.request("bench abort");
        let (d, ex) = h.join().unwrap();
        driver = d;
        let trace = driver.take_trace();
        if let Some(first) = trace.iter().find(|s| s.queued_at >= at) {
            lat.push((first.written_at - at).as_secs_f64() * 1e3);
        }
        // Back to the start for the next run.
        let _ = ex;
        let q = driver_last(&driver);
        if q.is_none() {
            break;
        }
    }
    let n = lat.len();
    let l50 = percentile(&mut lat, 0.5);
    let lmax = lat.last().copied().unwrap_or(f64::NAN);
    println!(
        "| Abort → first stop set-point acknowledged by the controller | median {l50:.2} ms, max {lmax:.2} ms ({n} aborts) |"
    );
    println!("load after: {}", loadavg());
    drop(driver);
    drop(m);
}

fn driver_last(d: &MotorcortexDriver) -> Option<[f64; 6]> {
    use robot_agent::Driver as _;
    d.last_actual()
}
