//! Hostile clients over real gRPC, against the agent in this process and the real binary:
//! oversized plans refused with their limit before any planning, cancelled Draws that keep the
//! arm until their planner has stopped, client text cleaned, and no token off loopback.

use std::io::{BufRead as _, BufReader};
use std::process::{Command, Stdio};
use std::sync::{Arc, Mutex};
use std::time::Duration;

use crate::support::hostile::{many_dots, one_huge_stroke, slow_to_plan};
use crate::support::*;
use painter_proto::v1 as pb;
use painter_proto::v1::draw_event::Event;
use robot_agent::{
    BuildError, MotionConfig, PlanLimits, PlanningStats, RunningAgent, ServeConfig, ServeError,
    spawn,
};
use tokio_stream::StreamExt as _;
use tonic::Code;

const BIN: &str = env!("CARGO_BIN_EXE_robot-agent");

/// An agent that plans every drawing whole before the arm moves: the planner these tests
/// refuse, cancel and abort (a plan planned ahead of the arm is in `ahead`).
fn config(limits: PlanLimits) -> ServeConfig {
    let mut cfg = ServeConfig::new(MotionConfig::default());
    cfg.plan_ahead_points = 0;
    cfg.sim.speed = 50.0;
    cfg.robot_id = Some("hostile".into());
    cfg.watchdog = Duration::from_millis(1000);
    cfg.limits = limits;
    cfg
}

/// Count limits high enough for the issue's plans, so the duration bound is what refuses them.
fn counts_raised() -> PlanLimits {
    PlanLimits {
        max_strokes: 50_000,
        max_points_per_stroke: 300_000,
        max_points: 300_000,
        ..PlanLimits::default()
    }
}

/// Everything raised: `slow_to_plan` is accepted and takes seconds to plan.
fn all_raised() -> PlanLimits {
    PlanLimits { max_duration_s: 1e7, max_samples: 100_000_000, ..counts_raised() }
}

async fn start(limits: PlanLimits) -> (RunningAgent, Client) {
    let agent = spawn(config(limits)).await.expect("agent starts");
    let c = client(&agent.url(), None).await;
    (agent, c)
}

fn idle_stats() -> PlanningStats {
    PlanningStats::default()
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn the_issues_oversized_plans_are_refused_with_their_limit_before_planning() {
    let (agent, mut c) = start(PlanLimits::default()).await;
    let e = c.draw(one_huge_stroke("huge")).await.unwrap_err();
    assert_eq!(e.code(), Code::InvalidArgument, "{e:?}");
    assert!(
        e.message().contains("stroke 0 has 240000 points")
            && e.message().contains("at most 10000 per stroke"),
        "{}",
        e.message()
    );
    let e = c.draw(many_dots("dots")).await.unwrap_err();
    assert_eq!(e.code(), Code::InvalidArgument, "{e:?}");
    assert!(
        e.message().contains("20000 strokes") && e.message().contains("at most 2000"),
        "{}",
        e.message()
    );
    let info = c.info(pb::InfoRequest::default()).await.unwrap().into_inner();
    assert_eq!(info.state(), pb::AgentState::Idle);
    assert_eq!(agent.planning_stats(), idle_stats(), "no planner ever ran");
    agent.shutdown().await.unwrap();

    // With the counts allowed, the length of the path alone shows they are far too long.
    let (agent, mut c) = start(counts_raised()).await;
    for req in [one_huge_stroke("huge"), many_dots("dots")] {
        let e = c.draw(req).await.unwrap_err();
        assert_eq!(e.code(), Code::OutOfRange, "{e:?}");
        assert!(
            e.message().contains("would take at least")
                && e.message().contains("at most 1800 s (--max-drawing-s)"),
            "{}",
            e.message()
        );
    }
    assert_eq!(agent.planning_stats(), idle_stats(), "refused before planning");
    agent.shutdown().await.unwrap();
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_plan_timed_over_the_sample_limit_is_refused_before_it_is_sampled() {
    let (agent, mut c) = start(PlanLimits::default()).await;
    let strokes = small_strokes();
    let events = collect(c.draw(draw_request("sized", &strokes)).await.unwrap().into_inner()).await;
    let Some(Event::Planned(p)) = &events[0].event else { panic!("{events:?}") };
    let samples = p.samples as usize;
    agent.shutdown().await.unwrap();

    // The path-length bound lets it through; the timed plan is one sample too long.
    let limits = PlanLimits { max_samples: samples - 1, ..PlanLimits::default() };
    let (agent, mut c) = start(limits).await;
    let e = c.draw(draw_request("sized", &strokes)).await.unwrap_err();
    assert_eq!(e.code(), Code::OutOfRange, "{e:?}");
    let want = format!("controller samples would be {samples}, limit {}", samples - 1);
    assert!(e.message().contains(&want), "{}", e.message());
    let stats = agent.planning_stats();
    assert_eq!((stats.refused, stats.completed, stats.running), (1, 0, 0), "{stats:?}");
    let info = c.info(pb::InfoRequest::default()).await.unwrap().into_inner();
    assert_eq!(info.state(), pb::AgentState::Idle);
    agent.shutdown().await.unwrap();
}

/// Draws `second` until the agent accepts it, checking every refusal is "busy with `first`".
/// Returns the number of refusals and the planner counts seen right after acceptance.
async fn draw_once_free(c: &mut Client, agent: &RunningAgent) -> (usize, PlanningStats) {
    let mut refused = 0;
    for _ in 0..1500 {
        match c.draw(draw_request("second", &small_strokes())).await {
            Ok(stream) => {
                let stats = agent.planning_stats();
                collect(stream.into_inner()).await;
                return (refused, stats);
            }
            Err(e) => {
                assert_eq!(e.code(), Code::FailedPrecondition, "{e:?}");
                assert!(e.message().contains("busy drawing job first"), "{}", e.message());
                refused += 1;
                tokio::time::sleep(Duration::from_millis(20)).await;
            }
        }
    }
    panic!("the arm never became free after the cancelled draw");
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_draw_whose_caller_gives_up_stops_its_planner_and_holds_the_arm_until_then() {
    let (agent, mut c) = start(all_raised()).await;
    let url = agent.url();
    let first = tokio::spawn(async move {
        let mut c = client(&url, None).await;
        let mut req = tonic::Request::new(slow_to_plan("first"));
        req.set_timeout(Duration::from_millis(800));
        // The client side gives up too, resetting the stream, whichever comes first.
        match tokio::time::timeout(Duration::from_millis(900), c.draw(req)).await {
            Ok(r) => r.map(|_| ()).unwrap_err().code(),
            Err(_) => Code::Cancelled,
        }
    });
    // While it plans, the arm is taken.
    let info = wait_info(&mut c, |i| i.state() == pb::AgentState::Busy).await;
    assert_eq!(info.current_job_id, "first");
    let e = c.draw(draw_request("second", &small_strokes())).await.unwrap_err();
    assert_eq!(e.code(), Code::FailedPrecondition, "{e:?}");
    let code = first.await.unwrap();
    assert!(matches!(code, Code::DeadlineExceeded | Code::Cancelled), "{code:?}");

    // Once the caller is gone, the arm is refused until the planner has stopped, and the
    // planner stops without finishing its seconds of work.
    let (_refusals, stats) = draw_once_free(&mut c, &agent).await;
    assert_eq!(stats.cancelled, 1, "the first planner was cancelled: {stats:?}");
    assert_eq!(stats.completed, 1, "only the second plan completed: {stats:?}");
    assert_eq!(stats.running, 0, "no planner outlived its claim: {stats:?}");
    agent.shutdown().await.unwrap();
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn abort_during_planning_stops_the_planner_and_answers_once_the_arm_is_free() {
    let (agent, mut c) = start(all_raised()).await;
    let url = agent.url();
    let first = tokio::spawn(async move {
        let mut c = client(&url, None).await;
        c.draw(slow_to_plan("first")).await.map(|_| ()).unwrap_err()
    });
    wait_info(&mut c, |i| i.state() == pb::AgentState::Busy).await;
    let reason = format!("operator\nstop\u{1b}[2J{}", "x".repeat(5000));
    let aborted =
        c.abort(pb::AbortRequest { job_id: "first".into(), reason }).await.unwrap().into_inner();
    assert!(aborted.aborted);
    // Abort answers once the planner is gone and the arm free.
    assert_eq!(agent.planning_stats().running, 0);
    let info = c.info(pb::InfoRequest::default()).await.unwrap().into_inner();
    assert_eq!(info.state(), pb::AgentState::Idle);
    let e = first.await.unwrap();
    assert_eq!(e.code(), Code::Aborted, "{e:?}");
    assert!(e.message().starts_with("the drawing was stopped while planning: operator stop [2J"));
    assert!(!e.message().chars().any(char::is_control), "{:?}", e.message());
    assert!(e.message().chars().count() < 300, "{}", e.message().len());
    assert_eq!(agent.planning_stats().cancelled, 1);
    agent.shutdown().await.unwrap();
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn an_abort_reason_reaches_the_stream_without_control_characters_and_bounded() {
    let mut cfg = config(PlanLimits::default());
    cfg.sim.speed = 2.0;
    let agent = spawn(cfg).await.unwrap();
    let mut c = client(&agent.url(), None).await;
    let mut stream =
        c.draw(draw_request("job-a", &many_lines(6, 120.0))).await.unwrap().into_inner();
    loop {
        let ev = stream.next().await.unwrap().unwrap();
        if matches!(ev.event, Some(Event::StrokeStarted(_))) {
            break;
        }
    }
    let reason =
        format!("visitor left\n2026-12-12T00:00:00Z  INFO forged\r\u{202e}{}", "y".repeat(10_000));
    c.abort(pb::AbortRequest { job_id: String::new(), reason }).await.unwrap();
    let rest = collect(stream).await;
    let Some(Event::Aborted(a)) = &rest.last().unwrap().event else { panic!("{rest:?}") };
    assert!(
        a.reason.starts_with("visitor left 2026-12-12T00:00:00Z INFO forged y"),
        "{:?}",
        a.reason
    );
    assert!(!a.reason.chars().any(|c| c.is_control() || c == '\u{202e}'), "{:?}", a.reason);
    assert_eq!(a.reason.chars().count(), 200);
    agent.shutdown().await.unwrap();
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn job_ids_outside_the_safe_alphabet_are_refused_on_every_call() {
    let (agent, mut c) = start(PlanLimits::default()).await;
    for id in ["a b", "../etc", "<img src=x>", &"j".repeat(129)] {
        let e = c.draw(draw_request(id, &small_strokes())).await.unwrap_err();
        assert_eq!(e.code(), Code::InvalidArgument, "{id:?}: {e:?}");
        let e = c.get_drawing(pb::GetDrawingRequest { job_id: id.into() }).await.unwrap_err();
        assert_eq!(e.code(), Code::InvalidArgument, "{id:?}: {e:?}");
        assert!(e.message().len() < 300, "the id is not echoed in full");
        let e = c
            .abort(pb::AbortRequest { job_id: id.into(), reason: String::new() })
            .await
            .unwrap_err();
        assert_eq!(e.code(), Code::InvalidArgument, "{id:?}: {e:?}");
    }
    assert_eq!(agent.planning_stats(), idle_stats());
    agent.shutdown().await.unwrap();
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn an_agent_on_a_network_address_needs_a_token_or_the_explicit_escape_hatch() {
    let listener = tokio::net::TcpListener::bind("0.0.0.0:0").await.unwrap();
    let addr = listener.local_addr().unwrap();
    let e =
        robot_agent::serve(config(PlanLimits::default()), listener, async {}).await.unwrap_err();
    assert!(matches!(e, ServeError::Build(BuildError::NoToken { .. })), "{e:?}");
    assert!(e.to_string().contains("AGENT_TOKEN"), "{e}");
    for (token, insecure) in [(Some("a-long-enough-token"), false), (None, true)] {
        let mut cfg = config(PlanLimits::default());
        cfg.token = token.map(str::to_string);
        cfg.insecure_no_token = insecure;
        assert!(robot_agent::App::build(&cfg, addr).is_ok(), "{token:?} {insecure}");
    }
    let e = robot_agent::App::build(&config(PlanLimits::default()), addr).unwrap_err();
    assert!(matches!(e, BuildError::NoToken { .. }), "{e:?}");
}

/// Runs the binary with `args` and `env` until its first stdout line, collecting stderr.
struct Binary {
    child: std::process::Child,
    first_line: String,
    stderr: Arc<Mutex<Vec<String>>>,
}

impl Drop for Binary {
    fn drop(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

fn run_binary(args: &[&str], env: &[(&str, &str)]) -> Binary {
    let mut cmd = Command::new(BIN);
    cmd.arg("serve").args(args).env_remove("AGENT_TOKEN").env("RUST_LOG", "info");
    for (k, v) in env {
        cmd.env(k, v);
    }
    let mut child =
        cmd.stdout(Stdio::piped()).stderr(Stdio::piped()).spawn().expect("robot-agent starts");
    let stderr = Arc::new(Mutex::new(Vec::new()));
    let lines = stderr.clone();
    let err = child.stderr.take().unwrap();
    std::thread::spawn(move || {
        for line in BufReader::new(err).lines().map_while(Result::ok) {
            lines.lock().unwrap().push(line);
        }
    });
    let mut first_line = String::new();
    BufReader::new(child.stdout.take().unwrap()).read_line(&mut first_line).unwrap();
    Binary { child, first_line, stderr }
}

fn wait_exit(b: &mut Binary) -> std::process::ExitStatus {
    for _ in 0..400 {
        if let Some(s) = b.child.try_wait().unwrap() {
            return s;
        }
        std::thread::sleep(Duration::from_millis(25));
    }
    panic!("the agent did not exit");
}

#[test]
fn the_binary_refuses_a_network_address_without_a_token() {
    let mut b = run_binary(&["--listen", "0.0.0.0:0"], &[]);
    let status = wait_exit(&mut b);
    assert!(!status.success());
    assert!(b.first_line.is_empty(), "never announced a port: {:?}", b.first_line);
    std::thread::sleep(Duration::from_millis(100));
    let err = b.stderr.lock().unwrap().join("\n");
    assert!(err.contains("without a token") && err.contains("AGENT_TOKEN"), "{err}");

    // The token from the environment, as the deployment files pass it.
    let b = run_binary(&["--listen", "0.0.0.0:0"], &[("AGENT_TOKEN", "from-the-environment")]);
    assert!(b.first_line.starts_with("listening on 0.0.0.0:"), "{:?}", b.first_line);
    drop(b);

    let b = run_binary(&["--listen", "0.0.0.0:0", "--insecure-no-token"], &[]);
    assert!(b.first_line.starts_with("listening on 0.0.0.0:"), "{:?}", b.first_line);
    let warned = (0..200).any(|_| {
        std::thread::sleep(Duration::from_millis(25));
        b.stderr.lock().unwrap().iter().any(|l| l.contains("serving without a token"))
    });
    assert!(warned, "{:?}", b.stderr.lock().unwrap());
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn the_binary_logs_the_cancelled_planner_before_it_accepts_the_next_draw() {
    let b = run_binary(
        &[
            "--listen",
            "127.0.0.1:0",
            "--sim-speed",
            "50",
            "--max-points",
            "300000",
            "--max-drawing-s",
            "10000000",
            "--max-samples",
            "100000000",
            "--plan-ahead-points",
            "0",
        ],
        &[("RUST_LOG", "info"), ("NO_COLOR", "1")],
    );
    let addr = b.first_line.trim().strip_prefix("listening on ").expect("port line").to_string();
    let url = format!("http://{addr}");
    let mut c = client(&url, None).await;
    let mut req = tonic::Request::new(slow_to_plan("first"));
    req.set_timeout(Duration::from_millis(800));
    let e = c.draw(req).await.map(|_| ()).unwrap_err();
    assert!(matches!(e.code(), Code::DeadlineExceeded | Code::Cancelled), "{e:?}");
    let mut accepted = false;
    for _ in 0..1500 {
        match c.draw(draw_request("second", &small_strokes())).await {
            Ok(s) => {
                collect(s.into_inner()).await;
                accepted = true;
                break;
            }
            Err(e) => {
                assert_eq!(e.code(), Code::FailedPrecondition, "{e:?}");
                tokio::time::sleep(Duration::from_millis(20)).await;
            }
        }
    }
    assert!(accepted);
    let log = b.stderr.lock().unwrap().clone();
    let cancelled =
        log.iter().position(|l| l.contains("planning cancelled") && l.contains("first"));
    let planned = log.iter().position(|l| l.contains(" planned") && l.contains("second"));
    let (Some(cancelled), Some(planned)) = (cancelled, planned) else { panic!("{log:#?}") };
    assert!(cancelled < planned, "{log:#?}");
    assert!(!log.iter().any(|l| l.contains(" planned") && l.contains("first")), "{log:#?}");
}
