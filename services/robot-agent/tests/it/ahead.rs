//! Drawings planned ahead of the arm: a large plan starts once its first strokes are planned,
//! the rest is planned while the arm draws them, and the stream still reads like one drawing.

use std::f64::consts::TAU;

use crate::support::*;
use painter_proto::v1 as pb;
use painter_proto::v1::draw_event::Event;
use robot_agent::{MotionConfig, MotionPlanner, PenOverrides, ServeConfig};

/// `n` circles of `points` points each (radius 8 mm) in a grid over the sheet.
fn circles(n: usize, points: usize) -> Vec<Vec<[f64; 2]>> {
    (0..n)
        .map(|k| {
            let c = [30.0 + 30.0 * (k % 5) as f64, 40.0 + 40.0 * (k / 5) as f64];
            (0..points)
                .map(|i| {
                    let a = TAU * i as f64 / (points - 1) as f64;
                    [c[0] + 8.0 * a.cos(), c[1] + 8.0 * a.sin()]
                })
                .collect()
        })
        .collect()
}

fn config(plan_ahead_points: usize) -> ServeConfig {
    let mut cfg = sim_config(50.0, "ahead-arm");
    cfg.plan_ahead_points = plan_ahead_points;
    cfg
}

fn planned(events: &[pb::DrawEvent]) -> pb::Planned {
    match &events[0].event {
        Some(Event::Planned(p)) => *p,
        other => panic!("the first event is not Planned: {other:?}"),
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_large_plan_starts_before_the_rest_is_planned_and_reads_like_one_drawing() {
    // 12 × 120 points: the first 8 strokes (960 points) are planned before the arm starts.
    let strokes = circles(12, 120);
    let n = strokes.len() as u32;
    let mut runs = Vec::new();
    for ahead in [0, 1_000] {
        let (agent, mut c) = start(config(ahead)).await;
        let stream = c.draw(draw_request("job-1", &strokes)).await.expect("accepted").into_inner();
        let events = collect(stream).await;
        let names: Vec<_> = events.iter().map(event_name).collect();
        // A fresh sim arm moves from its rest pose to the start first.
        let mut expected = vec!["planned", "approaching"];
        for _ in 0..n {
            expected.extend(["started", "finished"]);
        }
        expected.push("done");
        assert_eq!(names, expected, "plan ahead of {ahead} points");
        let mut k = 0;
        for e in &events {
            if let Some(Event::StrokeFinished(f)) = &e.event {
                assert_eq!((f.index, f.total), (k, n));
                k += 1;
            }
        }
        let Some(Event::Done(done)) = &events.last().unwrap().event else { unreachable!() };
        assert_eq!(done.strokes_done, n);
        complete_drawing(&mut c, "job-1", &strokes).await;
        // Planned ahead: the head and the rest are two planner runs.
        let stats = agent.planning_stats();
        assert_eq!(stats.completed, if ahead == 0 { 1 } else { 2 }, "{stats:?}");
        runs.push((planned(&events), done.duration_s));
        agent.shutdown().await.unwrap();
    }
    let (whole, whole_s) = &runs[0];
    let (split, split_s) = &runs[1];
    // The Planned event covers the whole drawing either way: the same strokes, about the same
    // time (one stop at the top of a hop more), the same fidelity.
    assert_eq!((split.strokes_total, split.first_stroke), (n, 0));
    assert!(split.samples as f64 >= 0.98 * whole.samples as f64, "{split:?} vs {whole:?}");
    let extra = split.estimated_duration_s - whole.estimated_duration_s;
    assert!((-0.5..1.0).contains(&extra), "{split:?} vs {whole:?}");
    assert!(split.deviation_max_mm <= 0.3, "{split:?}");
    assert!(split.stop_and_go_s > split.estimated_duration_s, "{split:?}");
    // What the arm's clock says agrees with the estimate.
    assert!(*split_s >= split.estimated_duration_s * 0.99, "{split_s} vs {split:?}");
    assert!(*whole_s >= whole.estimated_duration_s * 0.99);
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_rest_that_cannot_be_planned_ends_the_drawing_after_the_head_with_the_reason() {
    // One long first stroke (the head), then strokes that make the drawing longer than the
    // agent allows: the cheap bound at the door lets it in, timing the rest refuses it.
    let mut strokes = circles(1, 900);
    strokes.extend(circles(10, 200).into_iter().skip(1));
    let planner = MotionPlanner::new(&MotionConfig::default()).unwrap();
    let whole = planner.plan(&strokes, [105.0, 150.0], &PenOverrides::default()).unwrap();
    let mut cfg = config(1_000);
    cfg.limits.max_duration_s = 0.75 * whole.duration_s;
    let (agent, mut c) = start(cfg).await;
    let stream = c.draw(draw_request("job-2", &strokes)).await.expect("accepted").into_inner();
    let events = collect(stream).await;
    let names: Vec<_> = events.iter().map(event_name).collect();
    assert_eq!(names, ["approaching", "started", "finished", "failed"], "{events:?}");
    let Some(Event::Failed(f)) = &events.last().unwrap().event else { unreachable!() };
    assert_eq!((f.code.as_str(), f.strokes_done), ("plan_refused", 1), "{f:?}");
    assert!(f.message.contains("rest of the drawing"), "{f:?}");
    let info = c.info(pb::InfoRequest::default()).await.unwrap().into_inner();
    assert_eq!(info.state(), pb::AgentState::Idle, "a refused rest is not a fault");
    assert_eq!(agent.planning_stats().refused, 1);
    agent.shutdown().await.unwrap();
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_caller_gone_during_the_head_stops_the_arm_and_the_planner_of_the_rest() {
    // 200 strokes, 20,000 points: seconds of planning in the test profile, so the arm starts
    // on its first strokes long before the rest is planned.
    let mut cfg = config(robot_agent::PLAN_AHEAD_POINTS);
    cfg.limits = robot_agent::PlanLimits {
        max_points: 300_000,
        max_duration_s: 1e7,
        max_samples: 100_000_000,
        ..robot_agent::PlanLimits::default()
    };
    let (agent, mut c) = start(cfg).await;
    let stream = c
        .draw(crate::support::hostile::slow_to_plan("gone"))
        .await
        .expect("the head is planned and the arm starts")
        .into_inner();
    let rest_was_planning = agent.planning_stats().running == 1;
    drop(stream);
    // The arm stops for the vanished caller and is free again; the rest's planner stops with
    // the drawing instead of finishing its work for nobody.
    wait_info(&mut c, |i| i.state() == pb::AgentState::Idle).await;
    let mut stats = agent.planning_stats();
    for _ in 0..500 {
        if stats.running == 0 {
            break;
        }
        tokio::time::sleep(std::time::Duration::from_millis(20)).await;
        stats = agent.planning_stats();
    }
    assert_eq!(stats.running, 0, "{stats:?}");
    assert_eq!(stats.completed + stats.cancelled, 2, "{stats:?}");
    if rest_was_planning {
        assert_eq!(stats.cancelled, 1, "the rest's planner stopped early: {stats:?}");
    }
    // And the arm takes the next drawing.
    let events =
        collect(c.draw(draw_request("next", &small_strokes())).await.unwrap().into_inner()).await;
    assert_eq!(event_name(events.last().unwrap()), "done");
    agent.shutdown().await.unwrap();
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_pause_during_the_head_resumes_from_where_the_arm_holds_and_draws_every_stroke() {
    // Four 120 mm lines of 400 points each: the first two are the head, the rest is planned
    // ahead; the pause comes as stroke 1 starts, so what was planned ahead is never drawn
    // and the rest is planned again from the held pose.
    let strokes: Vec<Vec<[f64; 2]>> = many_lines(4, 120.0)
        .into_iter()
        .map(|s| {
            let (a, b) = (s[0], s[s.len() - 1]);
            (0..400)
                .map(|i| {
                    let f = i as f64 / 399.0;
                    [a[0] + (b[0] - a[0]) * f, a[1] + (b[1] - a[1]) * f]
                })
                .collect()
        })
        .collect();
    let mut cfg = sim_config(4.0, "ahead-pause-arm");
    cfg.plan_ahead_points = 1_000;
    let (agent, mut c) = start(cfg).await;
    crate::pause::pause_resume_done(&mut c, "ahead-pause", &strokes).await;
    let stats = agent.planning_stats();
    // Head, rest planned ahead, and the rest again after the pause.
    assert_eq!((stats.completed, stats.running), (3, 0), "{stats:?}");
    agent.shutdown().await.unwrap();
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn an_arm_done_with_the_head_first_waits_at_rest_for_the_rest() {
    // A one-stroke head drawn at 1000× real time, then 40 strokes (16,000 points) whose
    // planning takes far longer than that: the arm reaches the top of the hop first and holds
    // there until the rest is planned, then draws it all.
    let mut strokes = circles(1, 900);
    strokes.extend((0..40).map(|k| {
        let c = [20.0 + 4.5 * k as f64, 200.0];
        (0..400)
            .map(|i| {
                let a = TAU * i as f64 / 399.0;
                [c[0] + 2.0 * a.cos(), c[1] + 40.0 * a.sin()]
            })
            .collect::<Vec<_>>()
    }));
    let n = strokes.len() as u32;
    let mut cfg = sim_config(1000.0, "ahead-wait-arm");
    cfg.plan_ahead_points = 1_000;
    let (agent, mut c) = start(cfg).await;
    let stream = c.draw(draw_request("wait", &strokes)).await.expect("accepted").into_inner();
    let events = collect(stream).await;
    assert_eq!(event_name(&events[0]), "planned");
    let finished: Vec<u32> = events
        .iter()
        .filter_map(|e| match &e.event {
            Some(Event::StrokeFinished(f)) => Some(f.index),
            _ => None,
        })
        .collect();
    assert_eq!(finished, (0..n).collect::<Vec<_>>());
    let Some(Event::Done(done)) = &events.last().unwrap().event else {
        panic!("{:?}", events.iter().map(event_name).collect::<Vec<_>>())
    };
    assert_eq!(done.strokes_done, n);
    assert_eq!(agent.planning_stats().completed, 2);
    agent.shutdown().await.unwrap();
}
