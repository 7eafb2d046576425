//! Pause and Resume over real gRPC, in this process and against the binary: the arm holds
//! with the pen up while the Draw stream stays open, a Resume draws the interrupted stroke
//! again and finishes, a Resume after the arm was moved is refused and the drawing stays
//! paused, a pause longer than the limit aborts, wrong jobs and states are refused, and a
//! Draw can start part-way through its plan.

use std::time::{Duration, Instant};

use crate::support::*;
use painter_proto::v1 as pb;
use painter_proto::v1::draw_event::Event;
use robot_agent::ServeConfig;
use tonic::Code;

fn config(speed: f64) -> ServeConfig {
    sim_config(speed, "pause-arm")
}

pub(crate) fn pause(job: &str) -> pb::PauseRequest {
    pb::PauseRequest { job_id: job.into(), reason: "the pen ran dry".into() }
}

pub(crate) fn resume(job: &str) -> pb::ResumeRequest {
    pb::ResumeRequest { job_id: job.into() }
}

pub(crate) fn started_index(e: &pb::DrawEvent) -> Option<u32> {
    match &e.event {
        Some(Event::StrokeStarted(s)) => Some(s.index),
        _ => None,
    }
}

fn finished_indexes(events: &[pb::DrawEvent]) -> Vec<u32> {
    events
        .iter()
        .filter_map(|e| match &e.event {
            Some(Event::StrokeFinished(f)) => Some(f.index),
            _ => None,
        })
        .collect()
}

/// Pauses once stroke 1 has started, checks the hold, resumes, and checks the drawing ends
/// done with every stroke finished once and the interrupted one started again.
pub(crate) async fn pause_resume_done(c: &mut Client, job: &str, strokes: &[Vec<[f64; 2]>]) {
    let n = strokes.len() as u32;
    let mut live = LiveDraw::start(c, draw_request(job, strokes)).await;
    live.until(|e| started_index(e) == Some(1)).await;
    let t0 = Instant::now();
    let p = c.pause(pause(job)).await.expect("pause").into_inner();
    let pause_ms = t0.elapsed().as_secs_f64() * 1e3;
    assert!(!p.already_paused);
    let Event::Paused(paused) = live.until(is("paused")).await.event.unwrap() else {
        unreachable!()
    };
    assert_eq!(paused.stroke_index, p.stroke_index);
    assert_eq!(paused.strokes_done, p.stroke_index);
    assert!(paused.max_pause_s > 0.0);
    let finished_before = finished_indexes(&live.seen);
    assert_eq!(finished_before, (0..p.stroke_index).collect::<Vec<_>>());
    assert!(p.stroke_index >= 1 && p.stroke_index < n, "{p:?}");

    // Holding: busy with the job, nothing more on the stream, a second Pause is a no-op.
    let info = c.info(pb::InfoRequest::default()).await.unwrap().into_inner();
    assert_eq!(info.state, pb::AgentState::Busy as i32);
    assert_eq!(info.current_job_id, job);
    let again = c.pause(pause(job)).await.unwrap().into_inner();
    assert!(again.already_paused);
    assert_eq!(again.stroke_index, p.stroke_index);
    tokio::time::sleep(Duration::from_millis(300)).await;
    assert!(live.events.try_recv().is_err(), "no event while the arm holds");
    let d = c.get_drawing(pb::GetDrawingRequest { job_id: job.into() }).await.unwrap_err();
    assert_eq!(d.code(), Code::FailedPrecondition, "the drawing is not finished: {d:?}");

    let t1 = Instant::now();
    let r = c.resume(resume(job)).await.expect("resume").into_inner();
    assert_eq!(r.stroke_index, p.stroke_index);
    assert!(r.paused_s >= 0.3, "{r:?}");
    let Event::Resumed(resumed) = live.until(is("resumed")).await.event.unwrap() else {
        unreachable!()
    };
    assert_eq!(resumed.stroke_index, p.stroke_index);
    let first = live.until(|e| started_index(e).is_some()).await;
    let resume_ms = t1.elapsed().as_secs_f64() * 1e3;
    assert_eq!(started_index(&first), Some(p.stroke_index), "the interrupted stroke again");
    let events = live.finish().await;
    let Some(Event::Done(done)) = &events.last().unwrap().event else {
        panic!("{:?}", events.iter().map(event_name).collect::<Vec<_>>())
    };
    assert_eq!(done.strokes_done, n);
    assert_eq!(finished_indexes(&events), (0..n).collect::<Vec<_>>(), "each stroke once");
    for e in &events {
        if let Some(Event::StrokeFinished(f)) = &e.event {
            assert_eq!(f.total, n);
        }
    }
    complete_drawing(c, job, strokes).await;
    // Not an assertion (timing lives in docs/benchmarks.md), a line for the record.
    eprintln!("pause {pause_ms:.1} ms to the hold; resume {resume_ms:.1} ms to the first stroke");
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn pause_holds_with_the_stream_open_and_resume_redraws_the_interrupted_stroke() {
    let (agent, mut c) = start(config(4.0)).await;
    pause_resume_done(&mut c, "pause-1", &many_lines(4, 120.0)).await;
    let info = c.info(pb::InfoRequest::default()).await.unwrap().into_inner();
    assert_eq!(info.state, pb::AgentState::Idle as i32);
    agent.shutdown().await.unwrap();
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn resume_after_the_arm_was_moved_is_refused_and_the_drawing_stays_paused() {
    let mut cfg = config(4.0);
    // The simulated arm is pushed 0.05 rad on joint 1 once it has held for 0.3 s.
    cfg.sim.nudge_after_idle_s = Some(0.3);
    let (agent, mut c) = start(cfg).await;
    let mut live = LiveDraw::start(&mut c, draw_request("moved", &many_lines(4, 120.0))).await;
    live.until(|e| started_index(e) == Some(1)).await;
    c.pause(pause("moved")).await.expect("pause");
    live.until(is("paused")).await;
    tokio::time::sleep(Duration::from_millis(1000)).await;
    let e = c.resume(resume("moved")).await.unwrap_err();
    assert_eq!(e.code(), Code::FailedPrecondition, "{e:?}");
    assert!(
        e.message().contains("joint 1 is 0.05") && e.message().contains("tolerance 0.01 rad"),
        "{}",
        e.message()
    );
    // Still paused: a second Resume is refused the same way, Pause says it already is.
    assert!(c.pause(pause("moved")).await.unwrap().into_inner().already_paused);
    assert_eq!(c.resume(resume("moved")).await.unwrap_err().code(), Code::FailedPrecondition);
    let a = c
        .abort(pb::AbortRequest { job_id: "moved".into(), reason: "paper slipped".into() })
        .await
        .unwrap()
        .into_inner();
    assert!(a.aborted);
    let events = live.finish().await;
    match &events.last().unwrap().event {
        Some(Event::Aborted(a)) => {
            assert_eq!(a.reason, "paper slipped");
            assert_eq!(a.strokes_done, 1);
        }
        other => panic!("{other:?}"),
    }
    agent.shutdown().await.unwrap();
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_pause_longer_than_the_limit_ends_the_drawing_as_aborted() {
    let mut cfg = config(4.0);
    cfg.pause.max_pause = Duration::from_millis(400);
    let (agent, mut c) = start(cfg).await;
    let mut live = LiveDraw::start(&mut c, draw_request("long", &many_lines(3, 120.0))).await;
    live.until(|e| started_index(e) == Some(0)).await;
    c.pause(pause("long")).await.expect("pause");
    let events = live.finish().await;
    let names: Vec<_> = events.iter().map(event_name).collect();
    assert_eq!(names[names.len() - 2..], ["paused", "aborted"], "{names:?}");
    let Some(Event::Aborted(a)) = &events.last().unwrap().event else { unreachable!() };
    assert!(a.reason.contains("paused for longer than"), "{a:?}");
    assert_eq!(c.resume(resume("long")).await.unwrap_err().code(), Code::FailedPrecondition);
    let d =
        c.get_drawing(pb::GetDrawingRequest { job_id: "long".into() }).await.unwrap().into_inner();
    assert!(!d.complete);
    agent.shutdown().await.unwrap();
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn pause_and_resume_refuse_other_jobs_missing_ids_and_wrong_states() {
    let (agent, mut c) = start(config(4.0)).await;
    let e = c.pause(pause("nothing")).await.unwrap_err();
    assert_eq!(e.code(), Code::FailedPrecondition);
    assert!(e.message().contains("nothing is"), "{}", e.message());
    assert_eq!(c.pause(pause("")).await.unwrap_err().code(), Code::InvalidArgument);
    assert_eq!(c.resume(resume("bad id\n")).await.unwrap_err().code(), Code::InvalidArgument);
    let mut live = LiveDraw::start(&mut c, draw_request("real", &many_lines(3, 120.0))).await;
    live.until(|e| started_index(e) == Some(0)).await;
    let e = c.pause(pause("other")).await.unwrap_err();
    assert_eq!(e.code(), Code::FailedPrecondition);
    assert!(e.message().contains("job real is"), "{}", e.message());
    let e = c.resume(resume("real")).await.unwrap_err();
    assert_eq!(e.code(), Code::FailedPrecondition);
    assert!(e.message().contains("is not paused"), "{}", e.message());
    c.abort(pb::AbortRequest { job_id: "real".into(), reason: String::new() }).await.unwrap();
    assert_eq!(live.finish().await.last().map(event_name), Some("aborted"));
    agent.shutdown().await.unwrap();
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_draw_from_a_first_stroke_draws_the_rest_in_the_plans_numbering() {
    let (agent, mut c) = start(config(50.0)).await;
    let strokes = small_strokes();
    let mut req = draw_request("restart", &strokes);
    req.first_stroke = 1;
    let events = collect(c.draw(req.clone()).await.unwrap().into_inner()).await;
    let Some(Event::Planned(p)) = &events[0].event else { unreachable!() };
    assert_eq!((p.first_stroke, p.strokes_total), (1, 3));
    assert_eq!(finished_indexes(&events), vec![1, 2]);
    let Some(Event::Done(d)) = &events.last().unwrap().event else { unreachable!() };
    assert_eq!(d.strokes_done, 3);
    let png = c
        .get_drawing(pb::GetDrawingRequest { job_id: "restart".into() })
        .await
        .unwrap()
        .into_inner();
    let img = Drawing::decode(&png.png, 210.0);
    assert!(img.inked_near([160.0, 200.0], 1.0) && img.inked_near([145.0, 85.0], 1.0));
    assert!(!img.inked_near([65.0, 40.0], 1.5), "stroke 0 was not drawn again");
    req.first_stroke = 3;
    let e = c.draw(req).await.unwrap_err();
    assert_eq!(e.code(), Code::InvalidArgument);
    assert!(e.message().contains("first_stroke is 3"), "{}", e.message());
    agent.shutdown().await.unwrap();
}
