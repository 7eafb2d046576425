//! Set-point streaming over the loopback mock: the round trip of one joint set-point write,
//! and a 250 Hz stream whose period jitter (p50/p99/max) is reported once per run.
#![allow(clippy::print_stderr)] // the jitter report is the point of the second part

use criterion::{Criterion, criterion_group, criterion_main};
use motorcortex::{Client, ConnectOptions};
use motorcortex_mock::{MockConfig, MockHandle, params};
use std::time::{Duration, Instant};

fn setup(rt: &tokio::runtime::Runtime) -> (MockHandle, Client) {
    rt.block_on(async {
        let cfg = MockConfig::default();
        let (login, password) = (cfg.login.clone(), cfg.password.clone());
        let m = MockHandle::start(cfg).await.expect("mock");
        let c = Client::connect(ConnectOptions::new(m.url()).credentials(login, password))
            .await
            .expect("connect");
        c.set(params::STATE_COMMAND, 2i32).await.expect("engage");
        (m, c)
    })
}

fn percentile(sorted: &[f64], p: f64) -> f64 {
    sorted[((sorted.len() - 1) as f64 * p).round() as usize]
}

fn stream_jitter(rt: &tokio::runtime::Runtime, c: &Client, q0: [f64; 6]) {
    let periods = rt.block_on(async {
        let mut tick = tokio::time::interval(Duration::from_micros(4000));
        tick.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Burst);
        let mut sent = Vec::with_capacity(1251);
        for k in 0..1251 {
            tick.tick().await;
            let mut q = q0;
            q[0] += 0.01 * (k as f64 * 0.004).sin();
            sent.push(Instant::now());
            c.set(params::HOST_JOINT_POSITION, q).await.expect("set-point");
        }
        sent.windows(2).map(|w| (w[1] - w[0]).as_secs_f64() * 1e3).collect::<Vec<f64>>()
    });
    let mut dev: Vec<f64> = periods.iter().map(|p| (p - 4.0).abs()).collect();
    dev.sort_by(f64::total_cmp);
    eprintln!(
        "250 Hz set-point stream over the mock, {} periods: |period - 4 ms| p50 {:.3} ms, p99 {:.3} ms, max {:.3} ms",
        dev.len(),
        percentile(&dev, 0.5),
        percentile(&dev, 0.99),
        dev[dev.len() - 1]
    );
}

fn bench(cr: &mut Criterion) {
    let rt =
        tokio::runtime::Builder::new_multi_thread().worker_threads(2).enable_all().build().unwrap();
    let (m, c) = setup(&rt);
    let q0 = m.joints();
    cr.bench_function("set_point_round_trip", |b| {
        b.iter(|| rt.block_on(c.set(params::HOST_JOINT_POSITION, q0)).expect("set"))
    });
    stream_jitter(&rt, &c, q0);
}

criterion_group! {
    name = benches;
    config = Criterion::default().sample_size(50).measurement_time(Duration::from_secs(3));
    targets = bench
}
criterion_main!(benches);
