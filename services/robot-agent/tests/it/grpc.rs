//! The agent over real gRPC on 127.0.0.1, running in this process: drawing, refusals, abort,
//! busy, auth, health, reflection, watchdogs and Info.

use std::time::Duration;

use crate::support::*;
use painter_proto::v1 as pb;
use painter_proto::v1::draw_event::Event;
use robot_agent::{ServeConfig, spawn};
use tokio_stream::StreamExt as _;
use tonic::Code;

fn config(speed: f64) -> ServeConfig {
    sim_config(speed, "test-arm")
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn draws_a_small_plan_and_renders_ink_where_the_strokes_are() {
    let (agent, mut c) = start(config(50.0)).await;
    let strokes = small_strokes();
    let stream = c.draw(draw_request("job-1", &strokes)).await.expect("accepted").into_inner();
    let events = collect(stream).await;
    let names: Vec<_> = events.iter().map(event_name).collect();
    let n = strokes.len();
    // A fresh sim arm stands at its rest pose, away from the drawing's start: it moves there
    // first, and says so.
    let mut expected = vec!["planned", "approaching"];
    for _ in 0..n {
        expected.extend(["started", "finished"]);
    }
    expected.push("done");
    assert_eq!(names, expected);

    let Some(Event::Planned(p)) = &events[0].event else { unreachable!() };
    assert_eq!(p.strokes_total, n as u32);
    assert!(p.estimated_duration_s > 0.0 && p.samples > 0);
    assert!(p.lower_bound_s > 0.0 && p.lower_bound_s <= p.estimated_duration_s + 1e-9);
    assert!(p.stop_and_go_s > 0.0, "{p:?}");
    assert!(p.planning_ms > 0.0);
    let Some(Event::Approaching(a)) = &events[1].event else { unreachable!() };
    assert!(a.duration_s > 0.0 && a.gap_rad > 0.0, "{a:?}");
    for (k, pair) in events[2..2 + 2 * n].chunks(2).enumerate() {
        let (Some(Event::StrokeStarted(s)), Some(Event::StrokeFinished(f))) =
            (&pair[0].event, &pair[1].event)
        else {
            panic!("{pair:?}")
        };
        assert_eq!((s.index, s.total, f.index, f.total), (k as u32, n as u32, k as u32, n as u32));
        assert!(f.elapsed_s > s.elapsed_s);
    }
    let Some(Event::Done(done)) = &events.last().unwrap().event else { unreachable!() };
    assert_eq!(done.strokes_done, n as u32);
    // The arm's own clock: about the planned duration (plus any approach move).
    assert!(done.duration_s >= p.estimated_duration_s * 0.99, "{done:?} vs {p:?}");

    let img = complete_drawing(&mut c, "job-1", &strokes).await;
    // Nothing where the pen only travelled or never went.
    for p in [[105.0, 150.0], [20.0, 270.0], [190.0, 20.0], [65.0, 65.0], [105.0, 120.0]] {
        assert!(!img.inked_near(p, 1.5), "ink at {p:?}");
    }

    let info = c.info(pb::InfoRequest::default()).await.unwrap().into_inner();
    assert_eq!(info.state(), pb::AgentState::Idle);
    assert!(info.current_job_id.is_empty());
    agent.shutdown().await.unwrap();
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn refused_plans_get_a_precise_status_before_any_motion() {
    let (agent, mut c) = start(config(50.0)).await;
    // A point off the canvas.
    let bad = vec![vec![[10.0, 10.0], [20.0, 10.0]], vec![[50.0, 50.0], [250.0, 50.0]]];
    let e = c.draw(draw_request("off", &bad)).await.unwrap_err();
    assert_eq!(e.code(), Code::InvalidArgument, "{e:?}");
    assert!(e.message().contains("stroke 1"), "{}", e.message());
    // Odd coordinate count.
    let mut req = draw_request("odd", &small_strokes());
    req.plan.as_mut().unwrap().strokes[2].xy_mm.pop();
    let e = c.draw(req).await.unwrap_err();
    assert_eq!(e.code(), Code::InvalidArgument);
    assert!(e.message().contains("stroke 2"), "{}", e.message());
    // A plan for a bigger sheet than this robot's.
    let mut req = draw_request("a3", &small_strokes());
    req.plan.as_mut().unwrap().width_mm = 420.0;
    let e = c.draw(req).await.unwrap_err();
    assert_eq!(e.code(), Code::OutOfRange);
    assert!(e.message().contains("420"), "{}", e.message());
    // A draw speed beyond what the joints allow through a tight zig-zag is the planner's call;
    // whatever it says must be one of the two plan-refusal codes, never a stream.
    let mut req = draw_request("fast", &small_strokes());
    req.pen = Some(pb::PenSettings { draw_speed_mm_s: 1e6, ..Default::default() });
    if let Err(e) = c.draw(req).await {
        assert!(matches!(e.code(), Code::OutOfRange | Code::InvalidArgument), "{e:?}");
    }
    // No drawing was stored for refused jobs and the arm is free.
    for id in ["off", "odd", "a3"] {
        let e = c.get_drawing(pb::GetDrawingRequest { job_id: id.into() }).await.unwrap_err();
        assert_eq!(e.code(), Code::NotFound);
    }
    let info = wait_info(&mut c, |i| i.state() == pb::AgentState::Idle).await;
    assert!(info.fault.is_empty());
    agent.shutdown().await.unwrap();
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn an_unreachable_board_or_plan_is_refused_precisely() {
    // A board tilted away and far out: its far edge lies beyond the arm's reach.
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("far.toml");
    std::fs::write(
        &path,
        "top_left = [0.95, 0.105, 0.0]\ntop_right = [0.95, -0.105, 0.0]\n\
         bottom_right = [0.30, -0.105, 0.0]\nbottom_left = [0.30, 0.105, 0.0]\n\
         canvas_width_mm = 210.0\ncanvas_height_mm = 650.0\n",
    )
    .unwrap();
    let mut cfg = config(50.0);
    cfg.motion.calibration = Some(path);
    let agent = match spawn(cfg).await {
        Ok(a) => a,
        // A planner that refuses such a board outright is also a precise answer.
        Err(e) => {
            let msg = format!("{e:#}");
            eprintln!("planner refused the board: {msg}");
            assert!(msg.contains("calibration") || msg.contains("reach"), "{msg}");
            return;
        }
    };
    let mut c = client(&agent.url(), None).await;
    let info = c.info(pb::InfoRequest::default()).await.unwrap().into_inner();
    let h = info.canvas_height_mm;
    // Far edge = canvas y 0 (top_left is far).
    let strokes = vec![vec![[20.0, h - 20.0], [60.0, h - 20.0]], vec![[20.0, 2.0], [180.0, 2.0]]];
    let mut req = draw_request("far", &strokes);
    let plan = req.plan.as_mut().unwrap();
    plan.width_mm = info.canvas_width_mm;
    plan.height_mm = h;
    plan.home_y_mm = h - 10.0;
    let e = c.draw(req).await.unwrap_err();
    eprintln!("refused: {e:?}");
    assert_eq!(e.code(), Code::OutOfRange, "{e:?}");
    assert!(e.message().contains("stroke 1"), "{}", e.message());
    agent.shutdown().await.unwrap();
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn abort_mid_drawing_stops_with_a_partial_drawing() {
    let (agent, mut c) = start(config(10.0)).await;
    let strokes = many_lines(8, 120.0);
    let mut stream = c.draw(draw_request("job-a", &strokes)).await.unwrap().into_inner();
    // Wait until the first stroke is done, then abort.
    loop {
        let ev = stream.next().await.expect("stream open").unwrap();
        if matches!(ev.event, Some(Event::StrokeFinished(_))) {
            break;
        }
    }
    let info = c.info(pb::InfoRequest::default()).await.unwrap().into_inner();
    assert_eq!(info.state(), pb::AgentState::Busy);
    assert_eq!(info.current_job_id, "job-a");
    let r = c
        .abort(pb::AbortRequest { job_id: "job-a".into(), reason: "visitor left".into() })
        .await
        .unwrap()
        .into_inner();
    assert!(r.aborted);
    let rest = collect(stream).await;
    let Some(Event::Aborted(a)) = &rest.last().unwrap().event else { panic!("{rest:?}") };
    assert_eq!(a.reason, "visitor left");
    assert!(a.strokes_done >= 1 && a.strokes_done < strokes.len() as u32, "{a:?}");
    // Abort answered after the arm came to rest: the agent is already idle.
    let info = c.info(pb::InfoRequest::default()).await.unwrap().into_inner();
    assert_eq!(info.state(), pb::AgentState::Idle);

    let d =
        c.get_drawing(pb::GetDrawingRequest { job_id: "job-a".into() }).await.unwrap().into_inner();
    assert!(!d.complete);
    let img = Drawing::decode(&d.png, 210.0);
    for p in along(&strokes[0], 5.0) {
        assert!(img.inked_near(p, 1.0), "finished stroke inked at {p:?}");
    }
    for s in &strokes[a.strokes_done as usize + 1..] {
        for p in along(s, 5.0) {
            assert!(!img.inked_near(p, 1.0), "stroke never reached is blank at {p:?}");
        }
    }
    // Nothing (or another job) to abort now.
    let r = c.abort(pb::AbortRequest::default()).await.unwrap().into_inner();
    assert!(!r.aborted);
    // And the arm draws again from wherever it stopped.
    let events =
        collect(c.draw(draw_request("job-b", &small_strokes())).await.unwrap().into_inner()).await;
    assert_eq!(event_name(events.last().unwrap()), "done");
    agent.shutdown().await.unwrap();
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_second_draw_while_busy_is_refused() {
    let (agent, mut c) = start(config(5.0)).await;
    let stream = c.draw(draw_request("first", &many_lines(4, 100.0))).await.unwrap().into_inner();
    let e = c.draw(draw_request("second", &small_strokes())).await.unwrap_err();
    assert_eq!(e.code(), Code::FailedPrecondition);
    assert!(e.message().contains("first"), "{}", e.message());
    // Abort of another job id does nothing.
    let r =
        c.abort(pb::AbortRequest { job_id: "second".into(), reason: String::new() }).await.unwrap();
    assert!(!r.into_inner().aborted);
    let e = c.get_drawing(pb::GetDrawingRequest { job_id: "first".into() }).await.unwrap_err();
    assert_eq!(e.code(), Code::FailedPrecondition, "still drawing");
    c.abort(pb::AbortRequest::default()).await.unwrap();
    let events = collect(stream).await;
    assert_eq!(event_name(events.last().unwrap()), "aborted");
    agent.shutdown().await.unwrap();
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_draw_with_a_stale_fencing_token_is_refused() {
    let (agent, mut c) = start(config(50.0)).await;
    let fenced = |id: &str, token: u64| pb::DrawRequest {
        fence_token: token,
        ..draw_request(id, &small_strokes())
    };
    let events = collect(c.draw(fenced("lease-5", 5)).await.unwrap().into_inner()).await;
    assert_eq!(event_name(events.last().unwrap()), "done");
    // An instance that lost the robot's lease still has token 4: refused, arm left free.
    let e = c.draw(fenced("lease-4", 4)).await.unwrap_err();
    assert_eq!(e.code(), Code::Aborted, "{e:?}");
    assert!(e.message().contains("stale fencing token 4"), "{}", e.message());
    assert!(e.message().contains("token 5"), "{}", e.message());
    let info = c.info(pb::InfoRequest::default()).await.unwrap().into_inner();
    assert!(info.current_job_id.is_empty(), "the refused draw holds nothing: {info:?}");
    // The same holder again, a newer one, and a sender without leases (0) are accepted.
    for (id, token) in [("lease-5b", 5), ("lease-6", 6), ("legacy", 0)] {
        let events = collect(c.draw(fenced(id, token)).await.unwrap().into_inner()).await;
        assert_eq!(event_name(events.last().unwrap()), "done", "{id}");
    }
    let e = c.draw(fenced("lease-5c", 5)).await.unwrap_err();
    assert_eq!(e.code(), Code::Aborted, "token 6 was accepted since: {e:?}");
    // A new holder announces token 8 in Info (before adopting a drawing, say): the holder of
    // 7 is fenced out without having drawn anything since, and 8 itself still draws.
    c.info(pb::InfoRequest { fence_token: 8 }).await.unwrap();
    let e = c.draw(fenced("lease-7", 7)).await.unwrap_err();
    assert_eq!(e.code(), Code::Aborted, "Info raised the fence to 8: {e:?}");
    c.info(pb::InfoRequest { fence_token: 2 }).await.unwrap();
    let events = collect(c.draw(fenced("lease-8", 8)).await.unwrap().into_inner()).await;
    assert_eq!(event_name(events.last().unwrap()), "done", "a lower Info token lowers nothing");
    agent.shutdown().await.unwrap();
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn racing_draws_admit_exactly_one() {
    let (agent, c) = start(config(20.0)).await;
    let mut tasks = Vec::new();
    for i in 0..8 {
        let mut c = c.clone();
        tasks.push(tokio::spawn(async move {
            c.draw(draw_request(&format!("race-{i}"), &small_strokes()))
                .await
                .map(|r| r.into_inner())
        }));
    }
    let mut accepted = Vec::new();
    for t in tasks {
        match t.await.unwrap() {
            Ok(s) => accepted.push(s),
            Err(e) => assert_eq!(e.code(), Code::FailedPrecondition, "{e:?}"),
        }
    }
    assert_eq!(accepted.len(), 1);
    let events = collect(accepted.pop().unwrap()).await;
    assert_eq!(event_name(events.last().unwrap()), "done");
    agent.shutdown().await.unwrap();
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn every_call_needs_the_token_when_one_is_configured() {
    let mut cfg = config(50.0);
    cfg.token = Some("s3cret-token".into());
    let agent = spawn(cfg).await.unwrap();
    let url = agent.url();
    for token in [None, Some("wrong"), Some("s3cret-toke")] {
        let mut c = client(&url, token).await;
        let e = c.info(pb::InfoRequest::default()).await.unwrap_err();
        assert_eq!(e.code(), Code::Unauthenticated, "token {token:?}");
        let e = c.draw(draw_request("x", &small_strokes())).await.unwrap_err();
        assert_eq!(e.code(), Code::Unauthenticated);
        let ch = channel(&url).await;
        let mut health = tonic_health::pb::health_client::HealthClient::with_interceptor(
            ch.clone(),
            Token(token.map(str::to_string)),
        );
        let e = health
            .check(tonic_health::pb::HealthCheckRequest { service: String::new() })
            .await
            .unwrap_err();
        assert_eq!(e.code(), Code::Unauthenticated);
        let mut refl = tonic_reflection::pb::v1::server_reflection_client::ServerReflectionClient::with_interceptor(
            ch,
            Token(token.map(str::to_string)),
        );
        let r = refl.server_reflection_info(tokio_stream::iter([list_services_request()])).await;
        let code = match r {
            Err(e) => e.code(),
            Ok(resp) => resp.into_inner().next().await.unwrap().unwrap_err().code(),
        };
        assert_eq!(code, Code::Unauthenticated);
    }
    let mut c = client(&url, Some("s3cret-token")).await;
    let info = c.info(pb::InfoRequest::default()).await.unwrap().into_inner();
    assert_eq!(info.robot_id, "test-arm");
    assert_eq!(health_status(&url, Some("s3cret-token"), "").await, 1);
    agent.shutdown().await.unwrap();
}

fn list_services_request() -> tonic_reflection::pb::v1::ServerReflectionRequest {
    tonic_reflection::pb::v1::ServerReflectionRequest {
        host: String::new(),
        message_request: Some(
            tonic_reflection::pb::v1::server_reflection_request::MessageRequest::ListServices(
                String::new(),
            ),
        ),
    }
}

/// 1 = SERVING, 2 = NOT_SERVING.
async fn health_status(url: &str, token: Option<&str>, service: &str) -> i32 {
    let mut health = tonic_health::pb::health_client::HealthClient::with_interceptor(
        channel(url).await,
        Token(token.map(str::to_string)),
    );
    health
        .check(tonic_health::pb::HealthCheckRequest { service: service.into() })
        .await
        .unwrap()
        .into_inner()
        .status
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn health_and_reflection_are_served() {
    let (agent, _c) = start(config(50.0)).await;
    let url = agent.url();
    assert_eq!(health_status(&url, None, "").await, 1);
    assert_eq!(health_status(&url, None, "painter.v1.RobotAgent").await, 1);
    let mut refl = tonic_reflection::pb::v1::server_reflection_client::ServerReflectionClient::new(
        channel(&url).await,
    );
    let mut resp = refl
        .server_reflection_info(tokio_stream::iter([list_services_request()]))
        .await
        .unwrap()
        .into_inner();
    let msg = resp.next().await.unwrap().unwrap();
    let Some(
        tonic_reflection::pb::v1::server_reflection_response::MessageResponse::ListServicesResponse(
            list,
        ),
    ) = msg.message_response
    else {
        panic!("{msg:?}")
    };
    let names: Vec<_> = list.service.iter().map(|s| s.name.as_str()).collect();
    assert!(names.contains(&"painter.v1.RobotAgent"), "{names:?}");
    assert!(names.contains(&"grpc.health.v1.Health"), "{names:?}");
    agent.shutdown().await.unwrap();
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_dropped_draw_stream_stops_the_arm() {
    let (agent, mut c) = start(config(10.0)).await;
    let strokes = many_lines(8, 120.0);
    let mut stream = c.draw(draw_request("gone", &strokes)).await.unwrap().into_inner();
    loop {
        let ev = stream.next().await.unwrap().unwrap();
        if matches!(ev.event, Some(Event::StrokeStarted(_))) {
            break;
        }
    }
    drop(stream);
    let t0 = std::time::Instant::now();
    let info = wait_info(&mut c, |i| i.state() == pb::AgentState::Idle).await;
    assert!(info.fault.is_empty());
    // Far sooner than the rest of the drawing would take (≈ 8 lines at 10×).
    assert!(t0.elapsed() < Duration::from_secs(3), "{:?}", t0.elapsed());
    let d =
        c.get_drawing(pb::GetDrawingRequest { job_id: "gone".into() }).await.unwrap().into_inner();
    assert!(!d.complete);
    let img = Drawing::decode(&d.png, 210.0);
    for p in along(strokes.last().unwrap(), 5.0) {
        assert!(!img.inked_near(p, 1.0), "last stroke never drawn: {p:?}");
    }
    agent.shutdown().await.unwrap();
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_fenced_draw_outlives_its_caller_and_keeps_its_drawing() {
    let (agent, mut c) = start(config(10.0)).await;
    let strokes = many_lines(4, 120.0);
    let req = pb::DrawRequest { fence_token: 3, ..draw_request("adoptable", &strokes) };
    let mut stream = c.draw(req).await.unwrap().into_inner();
    loop {
        let ev = stream.next().await.unwrap().unwrap();
        if matches!(ev.event, Some(Event::StrokeStarted(_))) {
            break;
        }
    }
    // The instance that sent it dies: the arm draws on, and Info says with which job.
    drop(stream);
    let info = c.info(pb::InfoRequest::default()).await.unwrap().into_inner();
    assert_eq!(info.state(), pb::AgentState::Busy, "{info:?}");
    assert_eq!(info.current_job_id, "adoptable");
    let e = c.get_drawing(pb::GetDrawingRequest { job_id: "adoptable".into() }).await.unwrap_err();
    assert_eq!(e.code(), Code::FailedPrecondition, "still drawing: {e:?}");
    let info = wait_info(&mut c, |i| i.state() == pb::AgentState::Idle).await;
    assert!(info.fault.is_empty());
    let d = c
        .get_drawing(pb::GetDrawingRequest { job_id: "adoptable".into() })
        .await
        .unwrap()
        .into_inner();
    assert!(d.complete, "the whole drawing, not a stopped one");
    let img = Drawing::decode(&d.png, 210.0);
    for p in along(strokes.last().unwrap(), 5.0) {
        assert!(img.inked_near(p, 1.5), "last stroke drawn: {p:?}");
    }
    agent.shutdown().await.unwrap();
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_fenced_draw_left_by_its_caller_still_stops_on_abort() {
    let (agent, mut c) = start(config(5.0)).await;
    let req = pb::DrawRequest { fence_token: 2, ..draw_request("left", &many_lines(8, 120.0)) };
    let mut stream = c.draw(req).await.unwrap().into_inner();
    loop {
        let ev = stream.next().await.unwrap().unwrap();
        if matches!(ev.event, Some(Event::StrokeStarted(_))) {
            break;
        }
    }
    drop(stream);
    let r = c
        .abort(pb::AbortRequest { job_id: "left".into(), reason: "operator".into() })
        .await
        .unwrap()
        .into_inner();
    assert!(r.aborted);
    let info = c.info(pb::InfoRequest::default()).await.unwrap().into_inner();
    assert_eq!(info.state(), pb::AgentState::Idle, "{info:?}");
    let d =
        c.get_drawing(pb::GetDrawingRequest { job_id: "left".into() }).await.unwrap().into_inner();
    assert!(!d.complete);
    agent.shutdown().await.unwrap();
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_silent_arm_fails_the_job_with_driver_timeout_until_reset() {
    let mut cfg = config(20.0);
    cfg.sim.fail_after_s = Some(1.5);
    let (agent, mut c) = start(cfg).await;
    let url = agent.url();
    let strokes = many_lines(6, 120.0);
    let t0 = std::time::Instant::now();
    let events =
        collect(c.draw(draw_request("silent", &strokes)).await.unwrap().into_inner()).await;
    let Some(Event::Failed(f)) = &events.last().unwrap().event else { panic!("{events:?}") };
    assert_eq!(f.code, "driver_timeout");
    assert!(f.strokes_done < strokes.len() as u32);
    assert!(t0.elapsed() < Duration::from_secs(10));
    let info = c.info(pb::InfoRequest::default()).await.unwrap().into_inner();
    assert_eq!(info.state(), pb::AgentState::Fault);
    assert!(info.fault.contains("driver_timeout"), "{}", info.fault);
    // Health follows the fault.
    let mut status = 0;
    for _ in 0..50 {
        status = health_status(&url, None, "painter.v1.RobotAgent").await;
        if status == 2 {
            break;
        }
        tokio::time::sleep(Duration::from_millis(20)).await;
    }
    assert_eq!(status, 2, "NOT_SERVING while in fault");
    let e = c.draw(draw_request("next", &small_strokes())).await.unwrap_err();
    assert_eq!(e.code(), Code::FailedPrecondition);
    assert!(e.message().contains("FAULT"), "{}", e.message());
    // The partial drawing is kept.
    let d = c
        .get_drawing(pb::GetDrawingRequest { job_id: "silent".into() })
        .await
        .unwrap()
        .into_inner();
    assert!(!d.complete);
    // Reset acknowledges the fault and reconnects the arm.
    let r = c.reset(pb::ResetRequest {}).await.unwrap().into_inner();
    assert_eq!(r.state(), pb::AgentState::Idle);
    assert!(r.previous_fault.contains("driver_timeout"));
    let info = c.info(pb::InfoRequest::default()).await.unwrap().into_inner();
    assert_eq!(info.state(), pb::AgentState::Idle);
    assert!(info.fault.is_empty());
    for _ in 0..50 {
        status = health_status(&url, None, "").await;
        if status == 1 {
            break;
        }
        tokio::time::sleep(Duration::from_millis(20)).await;
    }
    assert_eq!(status, 1);
    agent.shutdown().await.unwrap();
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_joint_fault_fails_the_job() {
    let mut cfg = config(20.0);
    cfg.sim.joint_fault_after_s = Some(1.0);
    let (agent, mut c) = start(cfg).await;
    let events =
        collect(c.draw(draw_request("jf", &many_lines(4, 100.0))).await.unwrap().into_inner())
            .await;
    let Some(Event::Failed(f)) = &events.last().unwrap().event else { panic!("{events:?}") };
    assert_eq!(f.code, "joint_fault");
    assert!(f.message.contains("joint 3"), "{}", f.message);
    assert!(!f.message.contains("joint_fault"), "the code travels beside it: {}", f.message);
    let info = c.info(pb::InfoRequest::default()).await.unwrap().into_inner();
    assert_eq!(info.state(), pb::AgentState::Fault);
    agent.shutdown().await.unwrap();
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn info_describes_the_robot() {
    let (agent, mut c) = start(config(50.0)).await;
    let info = c.info(pb::InfoRequest::default()).await.unwrap().into_inner();
    assert_eq!(info.robot_id, "test-arm");
    assert_eq!(info.model, "arm95");
    assert_eq!(info.driver, "sim");
    assert!(
        (info.canvas_width_mm - 210.0).abs() < 1e-6 && (info.canvas_height_mm - 297.0).abs() < 1e-6
    );
    assert!(!info.calibrated);
    assert!(!info.calibration_source.is_empty());
    assert_eq!(info.state(), pb::AgentState::Idle);
    assert_eq!(info.version, env!("CARGO_PKG_VERSION"));
    let l = info.limits.unwrap();
    assert_eq!(l.position_min_rad.len(), 6);
    assert_eq!(l.velocity_rad_s.len(), 6);
    assert!(l.velocity_rad_s.iter().all(|v| *v > 0.0));
    assert!(l.acceleration_rad_s2.iter().all(|v| *v > 0.0));
    assert!(l.position_min_rad.iter().zip(&l.position_max_rad).all(|(a, b)| a < b));
    assert!((l.tool_speed_mm_s - 250.0).abs() < 1e-9);
    let e = c.get_drawing(pb::GetDrawingRequest { job_id: "nope".into() }).await.unwrap_err();
    assert_eq!(e.code(), Code::NotFound);
    agent.shutdown().await.unwrap();

    // The default id is <hostname>-<port>.
    let mut cfg = config(50.0);
    cfg.robot_id = None;
    let agent = spawn(cfg).await.unwrap();
    let mut c = client(&agent.url(), None).await;
    let info = c.info(pb::InfoRequest::default()).await.unwrap().into_inner();
    assert!(info.robot_id.ends_with(&format!("-{}", agent.addr.port())), "{}", info.robot_id);
    agent.shutdown().await.unwrap();
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn ur5e_model_draws_too() {
    let mut cfg = config(50.0);
    cfg.motion.robot_model = robot_agent::RobotModel::Ur5e;
    let (agent, mut c) = start(cfg).await;
    let info = c.info(pb::InfoRequest::default()).await.unwrap().into_inner();
    assert_eq!(info.model, "ur5e");
    let events =
        collect(c.draw(draw_request("ur", &small_strokes())).await.unwrap().into_inner()).await;
    assert_eq!(event_name(events.last().unwrap()), "done", "{events:?}");
    agent.shutdown().await.unwrap();
}
