//! The sheet on the board, with `--sheet-change operator`: refused at start and after a
//! drawing that inked it until SheetChanged says a fresh one is on, a part-way restart of the
//! drawing on it still allowed, SheetChanged refused while drawing; with `auto` none of it.

use painter_proto::v1 as pb;

use crate::support::*;
use robot_agent::SheetChange;

fn operator_agent() -> robot_agent::ServeConfig {
    let mut cfg = sim_config(50.0, "sheet-arm");
    cfg.sheet_change = Some(SheetChange::Operator);
    cfg
}

async fn info(c: &mut Client) -> pb::InfoResponse {
    c.info(pb::InfoRequest::default()).await.unwrap().into_inner()
}

async fn refused(c: &mut Client, req: pb::DrawRequest) -> tonic::Status {
    match c.draw(req).await {
        Ok(_) => panic!("the draw was accepted"),
        Err(s) => s,
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_used_sheet_takes_no_new_job_until_the_operator_changes_it() {
    let (agent, mut c) = start(operator_agent()).await;
    let strokes = small_strokes();
    // At start nobody has said what is on the board.
    let i = info(&mut c).await;
    assert!(i.sheet_used && i.sheet_job_id.is_empty(), "{i:?}");
    let s = refused(&mut c, draw_request("j1", &strokes)).await;
    assert_eq!(s.code(), tonic::Code::FailedPrecondition);
    assert!(s.message().contains("no fresh sheet confirmed since the agent started"), "{s:?}");

    let r = c.sheet_changed(pb::SheetChangedRequest {}).await.unwrap().into_inner();
    assert!(r.was_used && r.previous_job_id.is_empty(), "{r:?}");
    assert!(!info(&mut c).await.sheet_used);
    let events = collect(c.draw(draw_request("j1", &strokes)).await.unwrap().into_inner()).await;
    assert_eq!(events.last().map(event_name), Some("done"));
    let i = wait_info(&mut c, |i| i.state == pb::AgentState::Idle as i32).await;
    assert!(i.sheet_used && i.sheet_job_id == "j1", "{i:?}");

    // The next visitor's portrait waits for a fresh sheet.
    let s = refused(&mut c, draw_request("j2", &strokes)).await;
    assert_eq!(s.code(), tonic::Code::FailedPrecondition);
    assert!(s.message().contains("job j1's drawing"), "{s:?}");
    // j1 drawn again from its first stroke would go over itself: refused too. From stroke 1
    // it is a restart on its own sheet.
    assert_eq!(
        refused(&mut c, draw_request("j1", &strokes)).await.code(),
        tonic::Code::FailedPrecondition
    );
    let restart = pb::DrawRequest { first_stroke: 1, ..draw_request("j1", &strokes) };
    let events = collect(c.draw(restart).await.unwrap().into_inner()).await;
    assert_eq!(events.last().map(event_name), Some("done"));

    // Changing the sheet while the arm draws is refused; after the drawing it frees the arm.
    wait_info(&mut c, |i| i.state == pb::AgentState::Idle as i32).await;
    c.sheet_changed(pb::SheetChangedRequest {}).await.unwrap();
    let mut live = LiveDraw::start(&mut c, draw_request("j2", &many_lines(3, 80.0))).await;
    live.until(is("started")).await;
    let s = c.sheet_changed(pb::SheetChangedRequest {}).await.unwrap_err();
    assert_eq!(s.code(), tonic::Code::FailedPrecondition, "{s:?}");
    let events = live.finish().await;
    assert_eq!(events.last().map(event_name), Some("done"));
    let i = wait_info(&mut c, |i| i.state == pb::AgentState::Idle as i32).await;
    assert_eq!(i.sheet_job_id, "j2");
    let r = c.sheet_changed(pb::SheetChangedRequest {}).await.unwrap().into_inner();
    assert_eq!((r.was_used, r.previous_job_id.as_str()), (true, "j2"));
    let r = c.sheet_changed(pb::SheetChangedRequest {}).await.unwrap().into_inner();
    assert!(!r.was_used, "already fresh");
    agent.shutdown().await.unwrap();
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_drawing_stopped_before_any_ink_leaves_the_sheet_fresh_and_auto_never_waits() {
    let (agent, mut c) = start(operator_agent()).await;
    c.sheet_changed(pb::SheetChangedRequest {}).await.unwrap();
    // Aborted while still travelling to the first stroke: nothing on the paper.
    let mut live = LiveDraw::start(&mut c, draw_request("j1", &small_strokes())).await;
    live.until(is("planned")).await;
    c.abort(pb::AbortRequest { job_id: "j1".into(), reason: "test".into() }).await.unwrap();
    let events = live.finish().await;
    assert_eq!(events.last().map(event_name), Some("aborted"), "{events:?}");
    let i = wait_info(&mut c, |i| i.state == pb::AgentState::Idle as i32).await;
    let inked = c
        .get_drawing(pb::GetDrawingRequest { job_id: "j1".into() })
        .await
        .map(|d| Drawing::decode(&d.into_inner().png, 210.0).ink_pixels() > 0)
        .unwrap_or(false);
    assert_eq!(i.sheet_used, inked, "the sheet is used exactly when the pen inked it: {i:?}");
    agent.shutdown().await.unwrap();

    let (agent, mut c) = start(sim_config(50.0, "auto-arm")).await;
    assert!(!info(&mut c).await.sheet_used, "the simulated arm defaults to auto");
    for job in ["a1", "a2"] {
        let events =
            collect(c.draw(draw_request(job, &small_strokes())).await.unwrap().into_inner()).await;
        assert_eq!(events.last().map(event_name), Some("done"));
        wait_info(&mut c, |i| i.state == pb::AgentState::Idle as i32 && !i.sheet_used).await;
    }
    agent.shutdown().await.unwrap();
}
