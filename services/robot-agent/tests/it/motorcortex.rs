//! The Motorcortex driver against the loopback mock controller, in this process: a drawing
//! that ends `done` with the ink of the joints the controller reported, and the faults
//! (emergency stop, dropped connection, stalled frames, wrong password, wrong certificate,
//! an arm away from the start) with the job error, the agent state and the mock's command log
//! showing that no motion command followed the fault.

use std::path::Path;
use std::time::Duration;

use crate::support::*;
use motorcortex_mock::{CommandRecord, MockConfig, MockHandle};
use painter_proto::v1 as pb;
use painter_proto::v1::draw_event::Event;
use robot_agent::{DriverKind, McConfig, MotionConfig, MotionPlanner, ServeConfig, spawn};
use tokio_stream::StreamExt as _;

const SETPOINT: &str = "root/ManipulatorControl/hostInJointPosition";

fn home() -> [f64; 6] {
    MotionPlanner::new(&MotionConfig::default()).unwrap().home_joints_at([105.0, 150.0]).unwrap()
}

async fn mock(cfg: MockConfig) -> MockHandle {
    MockHandle::start(MockConfig { start_joints: home(), ..cfg }).await.expect("mock starts")
}

/// A driver config for `url` with the password in a file under `dir`.
fn mcx(url: &str, dir: &Path, password: &str) -> McConfig {
    let pw = dir.join("mcx-password");
    std::fs::write(&pw, format!("{password}\n")).unwrap();
    let mut c = McConfig::new(url);
    c.credentials.login = Some("operator".into());
    c.credentials.password_file = Some(pw);
    // Generous for a loaded 2-core machine; production uses 100 ms.
    c.watchdog = Duration::from_millis(500);
    c
}

fn agent_config(m: McConfig) -> ServeConfig {
    let mut cfg = ServeConfig::new(MotionConfig::default());
    cfg.driver = DriverKind::Motorcortex;
    // These tests are about the driver; the sheet gate of a real arm has its own.
    cfg.sheet_change = Some(robot_agent::SheetChange::Auto);
    cfg.motorcortex = Some(m);
    cfg.robot_id = Some("mcx-arm".into());
    cfg.watchdog = Duration::from_millis(1000);
    cfg
}

fn setpoints(log: &[CommandRecord]) -> Vec<&CommandRecord> {
    log.iter().filter(|c| c.path == SETPOINT).collect()
}

/// Set-point writes that reached the controller after its first fault: at most the one that
/// was already on the wire when the fault happened, and that one refused.
fn assert_no_motion_after_fault(log: &[CommandRecord]) {
    let after: Vec<_> = setpoints(log).into_iter().filter(|c| c.after_fault).collect();
    assert!(after.len() <= 1, "set-points after the fault: {after:?}");
    assert!(after.iter().all(|c| !c.accepted), "{after:?}");
}

/// Draws and returns the events; calls `on_started` once, when the first stroke starts.
async fn draw_and(
    c: &mut Client,
    job: &str,
    strokes: &[Vec<[f64; 2]>],
    on_started: impl FnOnce(),
) -> Vec<pb::DrawEvent> {
    let mut stream = c.draw(draw_request(job, strokes)).await.expect("accepted").into_inner();
    let mut out = Vec::new();
    let mut hook = Some(on_started);
    let read = async {
        while let Some(ev) = stream.next().await {
            let ev = ev.expect("stream error");
            if matches!(ev.event, Some(Event::StrokeStarted(_)))
                && let Some(f) = hook.take()
            {
                f();
            }
            out.push(ev);
        }
    };
    tokio::time::timeout(Duration::from_secs(180), read).await.expect("draw stream ended");
    out
}

fn failed(events: &[pb::DrawEvent]) -> pb::Failed {
    match events.last().and_then(|e| e.event.clone()) {
        Some(Event::Failed(f)) => f,
        other => panic!("expected a failure, got {other:?}"),
    }
}

async fn state(c: &mut Client) -> pb::InfoResponse {
    c.info(pb::InfoRequest::default()).await.unwrap().into_inner()
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn draws_on_the_mock_controller_with_ink_from_the_reported_joints() {
    let dir = tempfile::tempdir().unwrap();
    let m = mock(MockConfig::default()).await;
    let agent = spawn(agent_config(mcx(&m.url(), dir.path(), "mock-password"))).await.unwrap();
    let mut c = client(&agent.url(), None).await;
    let info = state(&mut c).await;
    assert_eq!(info.driver, "motorcortex");
    let strokes = small_strokes();
    let events = draw_and(&mut c, "mcx-1", &strokes, || {}).await;
    let names: Vec<_> = events.iter().map(event_name).collect();
    assert_eq!(names.last(), Some(&"done"), "{events:?}");
    assert_eq!(names.iter().filter(|n| **n == "finished").count(), strokes.len());
    assert_eq!(m.state(), 4, "the arm stays ENGAGED");

    let log = m.commands();
    let sp = setpoints(&log);
    assert!(sp.len() > 250, "streamed set-points: {}", sp.len());
    assert!(sp.iter().all(|c| c.accepted && c.state == 4), "every set-point taken while engaged");
    assert!(log.iter().any(|c| c.path == "root/Logic/stateCommand" && c.values == [2.0]));
    // The arm followed: it rests where the last set-point put it.
    let last = &sp.last().unwrap().values;
    let q = m.joints();
    for j in 0..6 {
        assert!((q[j] - last[j]).abs() < 1e-3, "joint {j}: {} vs {}", q[j], last[j]);
    }

    let img = complete_drawing(&mut c, "mcx-1", &strokes).await;
    for p in [[105.0, 150.0], [20.0, 270.0], [190.0, 20.0], [65.0, 65.0]] {
        assert!(!img.inked_near(p, 1.5), "ink at {p:?}");
    }
    agent.shutdown().await.unwrap();
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn an_emergency_stop_fails_the_job_and_holds_the_agent_in_fault_until_reset() {
    let dir = tempfile::tempdir().unwrap();
    let m = mock(MockConfig::default()).await;
    let agent = spawn(agent_config(mcx(&m.url(), dir.path(), "mock-password"))).await.unwrap();
    let mut c = client(&agent.url(), None).await;
    let events = draw_and(&mut c, "estop", &many_lines(4, 120.0), || m.raise_estop()).await;
    let f = failed(&events);
    assert_eq!(f.code, "emergency_stop", "{f:?}");
    let info = state(&mut c).await;
    assert_eq!(info.state, pb::AgentState::Fault as i32);
    assert!(info.fault.starts_with("emergency_stop"), "{}", info.fault);
    assert_no_motion_after_fault(&m.commands());
    // A new drawing is refused until Reset.
    let refused = c.draw(draw_request("after", &small_strokes())).await;
    assert_eq!(refused.err().map(|s| s.code()), Some(tonic::Code::FailedPrecondition));
    assert_no_motion_after_fault(&m.commands());
    let r = c.reset(pb::ResetRequest {}).await.expect("reset re-engages").into_inner();
    assert!(r.previous_fault.starts_with("emergency_stop"));
    assert_eq!(state(&mut c).await.state, pb::AgentState::Idle as i32);
    assert_eq!(m.state(), 4, "acknowledged and engaged again");
    let log = m.commands();
    let ack = log.iter().position(|c| c.path == "root/Logic/stateCommand" && c.values == [255.0]);
    assert!(ack.is_some(), "Reset acknowledged the emergency stop");
    agent.shutdown().await.unwrap();
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_dropped_connection_fails_the_job_as_controller_lost_and_reset_reconnects() {
    let dir = tempfile::tempdir().unwrap();
    let m = mock(MockConfig::default()).await;
    // The drop leaves the arm mid-drawing; the drawing after Reset starts by moving back.
    let mut cfg = mcx(&m.url(), dir.path(), "mock-password");
    cfg.move_to_start = true;
    let agent = spawn(agent_config(cfg)).await.unwrap();
    let mut c = client(&agent.url(), None).await;
    let events = draw_and(&mut c, "drop", &many_lines(4, 120.0), || m.drop_connections()).await;
    assert_eq!(failed(&events).code, "controller_lost");
    assert_eq!(state(&mut c).await.state, pb::AgentState::Fault as i32);
    let log = m.commands();
    assert!(setpoints(&log).iter().all(|c| !c.after_fault), "no set-point after the drop");
    c.reset(pb::ResetRequest {}).await.expect("reset reconnects");
    assert_eq!(state(&mut c).await.state, pb::AgentState::Idle as i32);
    let events = draw_and(&mut c, "again", &small_strokes()[1..2], || {}).await;
    assert_eq!(events.last().map(event_name), Some("done"), "{events:?}");
    agent.shutdown().await.unwrap();
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn stalled_frames_fail_the_job_as_controller_lost_without_further_set_points() {
    let dir = tempfile::tempdir().unwrap();
    let m = mock(MockConfig::default()).await;
    let agent = spawn(agent_config(mcx(&m.url(), dir.path(), "mock-password"))).await.unwrap();
    let mut c = client(&agent.url(), None).await;
    let mut at_stall = 0;
    let events = draw_and(&mut c, "stall", &many_lines(4, 120.0), || {
        m.set_publishing(false);
        at_stall = setpoints(&m.commands()).len();
    })
    .await;
    let f = failed(&events);
    assert_eq!(f.code, "controller_lost", "{f:?}");
    assert!(f.message.contains("no joint frame"), "{f:?}");
    assert_eq!(state(&mut c).await.state, pb::AgentState::Fault as i32);
    // Set-points are written only on frames: at most the one answering the last frame.
    let after = setpoints(&m.commands()).len() - at_stall;
    assert!(after <= 1, "{after} set-points after the frames stopped");
    agent.shutdown().await.unwrap();
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_wrong_password_or_certificate_is_a_start_up_error_not_a_fallback() {
    let dir = tempfile::tempdir().unwrap();
    let m = mock(MockConfig::default()).await;
    let e = spawn(agent_config(mcx(&m.url(), dir.path(), "wrong"))).await.unwrap_err();
    let msg = format!("{:#}", anyhow::Error::new(e));
    assert!(msg.contains("refused the login"), "{msg}");
    assert!(!msg.contains("wrong"), "the password is never shown: {msg}");
    assert!(setpoints(&m.commands()).is_empty());

    let tls = mock(MockConfig { tls: true, ..MockConfig::default() }).await;
    let mut bad = mcx(&tls.url(), dir.path(), "mock-password");
    bad.pin = Some(robot_agent::CertPin::Sha256("00".repeat(32)));
    let e = spawn(agent_config(bad)).await.unwrap_err();
    let msg = format!("{:#}", anyhow::Error::new(e));
    assert!(msg.contains("certificate"), "{msg}");
    // The right pin connects.
    let mut good = mcx(&tls.url(), dir.path(), "mock-password");
    good.pin = Some(robot_agent::CertPin::Sha256(hex(tls.cert_sha256.unwrap())));
    let agent = spawn(agent_config(good)).await.expect("pinned TLS connects");
    agent.shutdown().await.unwrap();
}

fn hex(b: [u8; 32]) -> String {
    b.iter().map(|x| format!("{x:02x}")).collect()
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn an_arm_away_from_the_start_is_refused_unless_moving_there_is_enabled() {
    let dir = tempfile::tempdir().unwrap();
    // The mock's own rest pose, far from the drawing's start.
    let m = MockHandle::start(MockConfig::default()).await.unwrap();
    let agent = spawn(agent_config(mcx(&m.url(), dir.path(), "mock-password"))).await.unwrap();
    let mut c = client(&agent.url(), None).await;
    let events = draw_and(&mut c, "far", &small_strokes()[1..2], || {}).await;
    let f = failed(&events);
    assert_eq!(f.code, "start_mismatch", "{f:?}");
    assert_eq!(state(&mut c).await.state, pb::AgentState::Idle as i32, "not a fault");
    assert!(setpoints(&m.commands()).is_empty(), "the arm was not moved");
    agent.shutdown().await.unwrap();

    let mut moving = mcx(&m.url(), dir.path(), "mock-password");
    moving.move_to_start = true;
    let agent = spawn(agent_config(moving)).await.unwrap();
    let mut c = client(&agent.url(), None).await;
    let events = draw_and(&mut c, "moved", &small_strokes()[1..2], || {}).await;
    assert_eq!(events.last().map(event_name), Some("done"), "{events:?}");
    // The slow move there is announced with its length, before the first stroke: the
    // service waits that long for the next news instead of taking the arm for lost.
    let names: Vec<&str> = events.iter().map(event_name).collect();
    assert_eq!(names[..3], ["planned", "approaching", "started"], "{names:?}");
    let Some(pb::draw_event::Event::Approaching(a)) = &events[1].event else { unreachable!() };
    assert!(a.duration_s > 0.1 && a.gap_rad > 0.01, "{a:?}");
    agent.shutdown().await.unwrap();
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn probe_reports_paths_joints_and_both_poses() {
    let dir = tempfile::tempdir().unwrap();
    let m = mock(MockConfig::default()).await;
    let cfg = mcx(&m.url(), dir.path(), "mock-password");
    let arm = robot_agent::RobotModel::Arm95.arm(0.0);
    let r = tokio::task::spawn_blocking(move || robot_agent::probe_controller(&cfg, &arm))
        .await
        .unwrap();
    assert!(r.problems.is_empty(), "{:?}", r.problems);
    assert!(r.paths.iter().all(|p| p.found.is_some()));
    assert_eq!(r.joints, Some(home()));
    assert!(r.position_gap_mm.unwrap() < 1.0, "{r:?}");

    let mut cfg = mcx(&m.url(), dir.path(), "mock-password");
    cfg.paths.setpoint = "root/Installation/noSuchInput".into();
    let arm = robot_agent::RobotModel::Arm95.arm(0.0);
    let r = tokio::task::spawn_blocking(move || robot_agent::probe_controller(&cfg, &arm))
        .await
        .unwrap();
    assert_eq!(r.problems.len(), 1, "{:?}", r.problems);
    assert!(r.problems[0].contains("noSuchInput"));
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn pause_holds_on_the_mock_a_moved_arm_refuses_resume_and_moved_back_it_finishes() {
    let dir = tempfile::tempdir().unwrap();
    let m = mock(MockConfig::default()).await;
    let agent = spawn(agent_config(mcx(&m.url(), dir.path(), "mock-password"))).await.unwrap();
    let mut c = client(&agent.url(), None).await;
    let strokes = many_lines(3, 80.0);
    let mut live = LiveDraw::start(&mut c, draw_request("mcx-pause", &strokes)).await;
    live.until(|e| crate::pause::started_index(e) == Some(1)).await;
    let p = c.pause(crate::pause::pause("mcx-pause")).await.expect("pause").into_inner();
    live.until(is("paused")).await;
    let held = m.joints();
    let sent = setpoints(&m.commands()).len();
    tokio::time::sleep(Duration::from_millis(300)).await;
    assert_eq!(setpoints(&m.commands()).len(), sent, "no set-point while holding");
    assert_eq!(m.state(), 4, "the controller stays ENGAGED while the arm holds");

    m.nudge(1, 0.03);
    tokio::time::sleep(Duration::from_millis(200)).await;
    let e = c.resume(crate::pause::resume("mcx-pause")).await.unwrap_err();
    assert_eq!(e.code(), tonic::Code::FailedPrecondition, "{e:?}");
    assert!(
        e.message().contains("joint 2 is 0.0") && e.message().contains("tolerance"),
        "{}",
        e.message()
    );
    m.nudge(1, -0.03);
    tokio::time::sleep(Duration::from_millis(200)).await;
    let q = m.joints();
    assert!((0..6).all(|j| (q[j] - held[j]).abs() < 1e-3), "{q:?} vs {held:?}");
    let r = c.resume(crate::pause::resume("mcx-pause")).await.expect("resume").into_inner();
    assert_eq!(r.stroke_index, p.stroke_index);
    let events = live.finish().await;
    assert_eq!(events.last().map(event_name), Some("done"), "{events:?}");
    let log = m.commands();
    assert!(setpoints(&log).iter().all(|c| c.accepted), "every set-point taken");
    complete_drawing(&mut c, "mcx-pause", &strokes).await;
    agent.shutdown().await.unwrap();
}
