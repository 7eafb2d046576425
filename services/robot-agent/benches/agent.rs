//! Agent-side costs: an Info round trip over loopback gRPC, the Draw admission latency
//! (validation, planning, first event), how soon the arm starts on a 10,000-point plan planned
//! whole and planned ahead, and how fast the executor can stream a real trajectory through
//! the simulated controller (headroom over the controller rate).

use std::time::{Duration, Instant};

use criterion::{Criterion, criterion_group, criterion_main};
use painter_proto::v1 as pb;
use painter_proto::v1::robot_agent_client::RobotAgentClient;
use robot_agent::MotionConfig;
use robot_agent::{
    ArmModel, ExecSettings, JointLimits, Outcome, Progress, ProgressSink, StopSignal, execute,
};
use robot_agent::{Contact, Joints, MotionPlanner, PenOverrides};
use robot_agent::{ServeConfig, spawn};
use robot_agent::{SimConfig, SimDriver};
use tokio_stream::StreamExt as _;

#[path = "../tests/it/support/portrait.rs"]
mod portrait;

fn strokes() -> Vec<Vec<[f64; 2]>> {
    // A 20-stroke stand-in for a portrait: gentle waves, 40 points per stroke.
    (0..20)
        .map(|i| {
            (0..40)
                .map(|k| {
                    let x = 30.0 + 3.5 * k as f64;
                    [x, 30.0 + 12.0 * i as f64 + 4.0 * (x / 25.0 * std::f64::consts::TAU).sin()]
                })
                .collect()
        })
        .collect()
}

fn request(id: String) -> pb::DrawRequest {
    request_of(id, &strokes())
}

fn request_of(id: String, strokes: &[Vec<[f64; 2]>]) -> pb::DrawRequest {
    pb::DrawRequest {
        job_id: id,
        plan: Some(pb::CanvasPlan {
            width_mm: 210.0,
            height_mm: 297.0,
            strokes: strokes
                .iter()
                .map(|s| pb::Stroke { xy_mm: s.iter().flat_map(|p| [p[0], p[1]]).collect() })
                .collect(),
            home_x_mm: 105.0,
            home_y_mm: 150.0,
        }),
        pen: None,
        first_stroke: 0,
        fence_token: 0,
    }
}

fn grpc(c: &mut Criterion) {
    let rt =
        tokio::runtime::Builder::new_multi_thread().worker_threads(2).enable_all().build().unwrap();
    let mut cfg = ServeConfig::new(MotionConfig::default());
    cfg.sim.speed = 1000.0;
    let agent = rt.block_on(spawn(cfg)).unwrap();
    let mut client = rt.block_on(RobotAgentClient::connect(agent.url())).unwrap();

    c.bench_function("agent/info_rpc", |b| {
        b.iter(|| rt.block_on(client.info(pb::InfoRequest::default())).unwrap());
    });

    let mut n = 0u64;
    c.bench_function("agent/draw_admission_20_strokes_800_points", |b| {
        b.iter_custom(|iters| {
            let mut total = Duration::ZERO;
            for _ in 0..iters {
                n += 1;
                let t0 = Instant::now();
                let mut stream = rt
                    .block_on(client.draw(request(format!("bench-{n}"))))
                    .expect("draw accepted")
                    .into_inner();
                let first = rt.block_on(stream.next()).unwrap().unwrap();
                total += t0.elapsed();
                assert!(matches!(first.event, Some(pb::draw_event::Event::Planned(_))));
                rt.block_on(client.abort(pb::AbortRequest::default())).unwrap();
                rt.block_on(async { while stream.next().await.is_some() {} });
            }
            total
        });
    });
    rt.block_on(agent.shutdown()).unwrap();
}

struct Arm(MotionPlanner);
impl ArmModel for Arm {
    fn contact(&self, q: &Joints) -> Contact {
        self.0.contact(q)
    }
    fn limits(&self) -> JointLimits {
        *self.0.limits()
    }
}

struct NoSink;
impl ProgressSink for NoSink {
    fn send(&self, _: Progress) {}
    fn closed(&self) -> bool {
        false
    }
}

fn executor_throughput(c: &mut Criterion) {
    let planner = MotionPlanner::new(&MotionConfig::default()).unwrap();
    let traj = planner.plan(&strokes(), [105.0, 150.0], &PenOverrides::default()).unwrap();
    let arm = Arm(planner);
    let start = traj.joints[0];
    let mut group = c.benchmark_group("agent");
    group.throughput(criterion::Throughput::Elements(traj.joints.len() as u64));
    group.sample_size(10);
    group.bench_function("executor_sim_stream_unpaced", |b| {
        b.iter(|| {
            let cfg = SimConfig { speed: 1e9, limits: arm.limits(), ..SimConfig::default() };
            let mut d = SimDriver::new(cfg, start);
            let mut inked = 0usize;
            let ex = execute(
                &mut d,
                &arm,
                &traj,
                &StopSignal::default(),
                &NoSink,
                &mut |_, _| inked += 1,
                ExecSettings::default(),
            );
            assert_eq!(ex.outcome, Outcome::Done);
            inked
        });
    });
    group.finish();
}

/// `Draw` call → its answer, which the agent gives once the arm has been handed its first
/// trajectory (the executor thread then streams the first set-point), for the bench's
/// 300-stroke, 10,000-point plan: planned whole (`--plan-ahead-points 0`) and planned ahead
/// (the default). Both agents run side by side, alternating, so the shared machine's load
/// hits both alike; medians go to stderr next to criterion's figures.
fn draw_start(c: &mut Criterion) {
    let rt =
        tokio::runtime::Builder::new_multi_thread().worker_threads(2).enable_all().build().unwrap();
    let plan = portrait::portrait(300, 10_000, 210.0, 297.0, 42);
    let mut agents = Vec::new();
    for ahead in [0, robot_agent::PLAN_AHEAD_POINTS] {
        let mut cfg = ServeConfig::new(MotionConfig::default());
        cfg.sim.speed = 1000.0;
        cfg.plan_ahead_points = ahead;
        let agent = rt.block_on(spawn(cfg)).unwrap();
        let client = rt.block_on(RobotAgentClient::connect(agent.url())).unwrap();
        agents.push((if ahead == 0 { "whole" } else { "ahead" }, agent, client));
    }
    let mut n = 0u64;
    let mut once = |client: &mut RobotAgentClient<_>| -> Duration {
        n += 1;
        let t0 = Instant::now();
        let mut stream = rt
            .block_on(client.draw(request_of(format!("start-{n}"), &plan)))
            .expect("draw accepted")
            .into_inner();
        let started = t0.elapsed();
        rt.block_on(client.abort(pb::AbortRequest::default())).unwrap();
        rt.block_on(async { while stream.next().await.is_some() {} });
        started
    };
    let mut times: [Vec<f64>; 2] = [vec![], vec![]];
    for _ in 0..15 {
        for (k, (_, _, client)) in agents.iter_mut().enumerate() {
            times[k].push(once(client).as_secs_f64() * 1e3);
        }
    }
    for (k, (name, _, _)) in agents.iter().enumerate() {
        let t = &mut times[k];
        t.sort_by(f64::total_cmp);
        eprintln!(
            "draw start, 10,000 points, {name}: median {:.1} ms, min {:.1}, max {:.1} (15 alternating runs)",
            t[t.len() / 2],
            t[0],
            t[t.len() - 1]
        );
    }
    let mut group = c.benchmark_group("agent/draw_start_10k_points");
    group.sample_size(10);
    for (name, _, client) in &mut agents {
        group.bench_function(*name, |b| {
            b.iter_custom(|iters| (0..iters).map(|_| once(client)).sum());
        });
    }
    group.finish();
    for (_, agent, _) in agents {
        rt.block_on(agent.shutdown()).unwrap();
    }
}

criterion_group!(benches, grpc, draw_start, executor_throughput);
criterion_main!(benches);
