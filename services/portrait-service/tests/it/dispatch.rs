//! Dispatch, recovery and reconciliation in-process, against fake robot agents put into the
//! fleet (no gRPC, no binaries) and a temp-file store.

use std::sync::atomic::{AtomicBool, AtomicUsize, Ordering};
use std::sync::{Arc, Mutex};
use std::time::Duration;

use futures::StreamExt;
use painter_proto::v1::{
    Approaching, Done, DrawEvent, DrawRequest, GetDrawingResponse, Planned, StrokeFinished,
    draw_event,
};
use portrait_service::config::{Config, SketchBackendChoice};
use portrait_service::fleet::{Agent, AgentError, AgentState, CanvasView, DrawStream, InfoSummary};
use portrait_service::stages::real_stages;
use portrait_service::store::*;
use portrait_service::workers::{dispatch_once, reconcile_orphans};
use portrait_service::{App, JobState};
use tokio_util::task::TaskTracker;

/// How the fake answers `Draw`.
#[derive(Debug, Clone, Copy)]
enum Script {
    /// Plans, draws every stroke, says Done.
    Finish,
    /// Plans, then closes the stream without finishing (a dying agent).
    CloseEarly,
    /// Refuses at once with this gRPC code.
    Refuse(tonic::Code),
    /// A hostile agent: impossible progress (`4000000001/47`), markup as its robot id.
    Liar,
    /// Draws every stroke but hands back an HTML page as the drawing.
    HtmlDrawing,
    /// Aborts with a reason that tries to forge a log line and flood the visitor's error.
    ForgedAbort,
    /// Plans, announces a 0.5 s move to the start, sends nothing for 0.45 s, then draws.
    SlowApproach,
    /// Draws the first stroke and aborts (the top-left pixel inked), then on the next draw
    /// finishes (the bottom-right pixel inked).
    AbortThenFinish,
}

#[derive(Debug)]
struct FakeAgent {
    script: Script,
    state: Mutex<(AgentState, Option<String>)>,
    drawing: Mutex<Option<GetDrawingResponse>>,
    aborts: Mutex<Vec<String>>,
    /// `Info` fails as an unreachable agent's would.
    unreachable: AtomicBool,
    infos: AtomicUsize,
    /// What `Info` says of the sheet on the board (see `InfoSummary::sheet_used_by`).
    sheet: Mutex<Option<String>>,
    draws: AtomicUsize,
    /// The `first_stroke` of every Draw, in order.
    first_strokes: Mutex<Vec<u32>>,
    /// [`Script::SlowApproach`] without announcing its move.
    silent_approach: AtomicBool,
}

impl FakeAgent {
    fn new(script: Script) -> Arc<FakeAgent> {
        Arc::new(FakeAgent {
            script,
            state: Mutex::new((AgentState::Idle, None)),
            drawing: Mutex::new(None),
            aborts: Mutex::new(Vec::new()),
            unreachable: AtomicBool::new(false),
            infos: AtomicUsize::new(0),
            sheet: Mutex::new(None),
            draws: AtomicUsize::new(0),
            first_strokes: Mutex::new(Vec::new()),
            silent_approach: AtomicBool::new(false),
        })
    }
}

/// A real (tiny) PNG: drawings that do not decode as one are not stored.
fn drawing_png() -> Vec<u8> {
    inked(&[])
}

/// A 4×3 white drawing with these pixels black.
fn inked(pixels: &[(u32, u32)]) -> Vec<u8> {
    let mut img = image::GrayImage::from_pixel(4, 3, image::Luma([255]));
    for &(x, y) in pixels {
        img.put_pixel(x, y, image::Luma([0]));
    }
    let mut out = Vec::new();
    img.write_to(&mut std::io::Cursor::new(&mut out), image::ImageFormat::Png).unwrap();
    out
}

#[async_trait::async_trait]
impl Agent for FakeAgent {
    fn has_token(&self) -> bool {
        false
    }

    async fn info(&self) -> Result<InfoSummary, AgentError> {
        self.infos.fetch_add(1, Ordering::SeqCst);
        if self.unreachable.load(Ordering::SeqCst) {
            return Err(AgentError::Timeout(Duration::from_secs(1)));
        }
        let (state, job) = self.state.lock().unwrap().clone();
        Ok(InfoSummary {
            state,
            current_job: job,
            canvas: CanvasView { width_mm: 210.0, height_mm: 297.0 },
            model: "fake".into(),
            driver: "fake".into(),
            robot_id: if matches!(self.script, Script::Liar) {
                "<script>alert(1)</script>".into()
            } else {
                "fake".into()
            },
            calibrated: true,
            calibration_source: "board.toml".into(),
            fault: None,
            sheet_used_by: self.sheet.lock().unwrap().clone(),
        })
    }

    async fn abort(&self, job_id: &str, _reason: &str) -> Result<bool, AgentError> {
        self.aborts.lock().unwrap().push(job_id.to_string());
        *self.state.lock().unwrap() = (AgentState::Idle, None);
        Ok(true)
    }

    async fn get_drawing(&self, job_id: &str) -> Result<GetDrawingResponse, AgentError> {
        self.drawing
            .lock()
            .unwrap()
            .clone()
            .ok_or_else(|| AgentError::Status(tonic::Status::not_found(job_id.to_string())))
    }

    async fn draw(&self, req: DrawRequest, _first: Duration) -> Result<DrawStream, AgentError> {
        self.draws.fetch_add(1, Ordering::SeqCst);
        self.first_strokes.lock().unwrap().push(req.first_stroke);
        let plan = req.plan.expect("a plan");
        let n = plan.strokes.len() as u32;
        let ev = |e| Ok(DrawEvent { event: Some(e) });
        let planned = ev(draw_event::Event::Planned(Planned {
            strokes_total: n,
            estimated_duration_s: 1.0,
            ik_ms: 0.5,
            first_stroke: req.first_stroke,
            ..Default::default()
        }));
        // Each stroke from `from` on finished, then Done.
        let finish_from = |from: u32| {
            let mut events: Vec<_> = (from..n)
                .map(|i| {
                    ev(draw_event::Event::StrokeFinished(StrokeFinished {
                        index: i,
                        total: n,
                        elapsed_s: 0.0,
                    }))
                })
                .collect();
            events.push(ev(draw_event::Event::Done(Done { duration_s: 0.1, strokes_done: n })));
            events
        };
        let first_draw = self.draws.load(Ordering::SeqCst) == 1;
        match self.script {
            Script::SlowApproach => {
                let approach = ev(draw_event::Event::Approaching(Approaching {
                    duration_s: 0.5,
                    gap_rad: 1.0,
                }));
                let mut events = vec![(0, planned)];
                if !self.silent_approach.load(Ordering::SeqCst) {
                    events.push((0, approach));
                }
                // Nothing for 0.45 s: the arm is on its way to the start.
                events.extend(
                    finish_from(0)
                        .into_iter()
                        .enumerate()
                        .map(|(i, e)| (if i == 0 { 450 } else { 0 }, e)),
                );
                Ok(futures::stream::iter(events)
                    .then(|(ms, e)| async move {
                        tokio::time::sleep(Duration::from_millis(ms)).await;
                        e
                    })
                    .boxed())
            }
            Script::AbortThenFinish if first_draw => {
                *self.drawing.lock().unwrap() = Some(GetDrawingResponse {
                    job_id: req.job_id.clone(),
                    png: inked(&[(0, 0)]),
                    complete: false,
                });
                let stroke = ev(draw_event::Event::StrokeFinished(StrokeFinished {
                    index: 0,
                    total: n,
                    elapsed_s: 0.0,
                }));
                let abort = ev(draw_event::Event::Aborted(painter_proto::v1::Aborted {
                    reason: "the pen slipped".into(),
                    ..Default::default()
                }));
                Ok(futures::stream::iter(vec![planned, stroke, abort]).boxed())
            }
            Script::AbortThenFinish => {
                *self.drawing.lock().unwrap() = Some(GetDrawingResponse {
                    job_id: req.job_id.clone(),
                    png: inked(&[(3, 2)]),
                    complete: true,
                });
                let mut events = vec![planned];
                events.extend(finish_from(req.first_stroke));
                Ok(futures::stream::iter(events).boxed())
            }
            Script::Refuse(code) => Err(AgentError::Status(tonic::Status::new(code, "no"))),
            Script::CloseEarly => Ok(futures::stream::iter(vec![planned]).boxed()),
            Script::Liar => {
                let lie = ev(draw_event::Event::StrokeFinished(StrokeFinished {
                    index: 4_000_000_000,
                    total: 47,
                    elapsed_s: 0.0,
                }));
                Ok(futures::stream::iter(vec![planned, lie]).boxed())
            }
            Script::ForgedAbort => {
                let reason = format!("x\nINFO forged log line {}", "A".repeat(100_000));
                let abort = ev(draw_event::Event::Aborted(painter_proto::v1::Aborted {
                    reason,
                    ..Default::default()
                }));
                Ok(futures::stream::iter(vec![planned, abort]).boxed())
            }
            Script::Finish | Script::HtmlDrawing => {
                let png = if matches!(self.script, Script::HtmlDrawing) {
                    b"<html><script>steal()</script></html>".to_vec()
                } else {
                    drawing_png()
                };
                *self.drawing.lock().unwrap() =
                    Some(GetDrawingResponse { job_id: req.job_id.clone(), png, complete: true });
                let mut events = vec![planned];
                events.extend(finish_from(0));
                Ok(futures::stream::iter(events).boxed())
            }
        }
    }
}

const PLAN_JSON: &str = r#"{"canvas":{"width_mm":200,"height_mm":200},"home_mm":[0,0],
 "sketch":{"width_px":100,"height_px":100,"mm_per_px":2,"offset_mm":[0,0]},
 "strokes":[[[10,10],[20,20]],[[30,30],[40,40],[50,30]]],
 "stats":{"strokes":2,"pen_lifts":1,"pen_down_mm":50,"pen_up_mm":20,"pen_up_mm_greedy":20,
 "pen_up_mm_input":20}}"#;

struct T {
    _dir: tempfile::TempDir,
    app: App,
}

async fn setup() -> T {
    setup_with(|_| {}).await
}

/// The same, on a PostgreSQL database of the shared test server: a shared store.
async fn setup_pg(tweak: impl FnOnce(&mut Config)) -> T {
    let url = pg_harness::shared().create_database("dispatch").await.expect("a test database");
    setup_with(move |c| {
        c.database = url;
        tweak(c);
    })
    .await
}

async fn setup_with(tweak: impl FnOnce(&mut Config)) -> T {
    let dir = tempfile::tempdir().unwrap();
    let mut cfg = Config {
        database: format!("sqlite://{}", dir.path().join("d.db").display()),
        sketch_backend: SketchBackendChoice::Local,
        ..Config::default()
    };
    tweak(&mut cfg);
    let store = Store::open(&cfg.database).await.unwrap();
    let stages = real_stages(&cfg).unwrap();
    T { _dir: dir, app: App::new(cfg, store, stages) }
}

fn lease(job: &JobRow) -> Lease {
    Lease { job_id: job.id.clone(), owner: job.lease_owner.clone().unwrap() }
}

/// A `ready` job with a drawable plan, through the store's own transitions.
async fn ready_job(s: &Store, id: &str) {
    ready_job_of(s, id, (200.0, 200.0)).await;
}

/// A ready job whose drawing is `width_mm × height_mm`.
async fn ready_job_of(s: &Store, id: &str, (width_mm, height_mm): (f64, f64)) {
    s.insert_job(NewJob {
        id: id.into(),
        client: "c".into(),
        idempotency_key: None,
        upload_sha256: "0".into(),
        face_ms: 1.0,
        photo: vec![1],
        photo_content_type: "image/jpeg".into(),
        face_png: vec![2],
    })
    .await
    .unwrap();
    let j = s.claim(JobState::Queued, JobState::Sketching, "w", 10_000).await.unwrap().unwrap();
    let sketch = SketchResult {
        png: vec![3],
        sketch_ms: 1.0,
        backend: "local".into(),
        fallback_reason: None,
        delete_inputs: true,
    };
    assert!(s.sketch_done(&lease(&j), &sketch).await.unwrap());
    let j = s.claim(JobState::Planning, JobState::Planning, "p", 10_000).await.unwrap().unwrap();
    let plan = PlanResult {
        svg: "<svg/>".into(),
        plan_json: PLAN_JSON.into(),
        strokes_ms: 1.0,
        planning_ms: 1.0,
        width_mm,
        height_mm,
        strokes_total: 2,
    };
    assert!(s.plan_done(&lease(&j), &plan).await.unwrap());
}

impl T {
    async fn robot(&self, id: &str, agent: Arc<FakeAgent>) {
        let fleet = &self.app.workers().fleet;
        fleet.add_agent(id, &format!("fake://{id}"), agent.clone(), "api");
        assert!(!fleet.record_ok(id, &agent.info().await.unwrap()));
    }

    /// One dispatch round, waiting for the drawings it started.
    async fn dispatch(&self) -> usize {
        let tracker = TaskTracker::new();
        let n = dispatch_once(self.app.workers(), &tracker).await.unwrap();
        tracker.close();
        tracker.wait().await;
        n
    }

    async fn job(&self, id: &str) -> JobRow {
        self.app.store().get_job(id).await.unwrap().unwrap()
    }

    async fn event_kinds(&self, id: &str) -> Vec<String> {
        self.app.store().events(id).await.unwrap().into_iter().map(|e| e.kind).collect()
    }
}

#[tokio::test]
async fn a_ready_job_is_drawn_on_a_fake_robot_and_its_drawing_kept() {
    let t = setup().await;
    ready_job(t.app.store(), "j1").await;
    assert_eq!(t.dispatch().await, 0, "no robot yet");
    t.robot("r1", FakeAgent::new(Script::Finish)).await;
    assert_eq!(t.dispatch().await, 1);
    let job = t.job("j1").await;
    assert_eq!(job.state(), JobState::Done);
    assert_eq!(job.robot_id.as_deref(), Some("r1"));
    assert_eq!(job.strokes_done, 2);
    assert!(job.has_artifact(kind::DRAWING));
    let (_, png) = t.app.store().artifact("j1", kind::DRAWING).await.unwrap().unwrap();
    assert_eq!(png, drawing_png());
    assert_eq!(
        t.event_kinds("j1").await,
        ["created", "sketched", "planned", "dispatched", "drawn"]
    );
    assert!(t.app.workers().fleet.local_job("r1").is_none(), "the robot is handed back");
}

#[tokio::test]
async fn a_robot_whose_sheet_holds_a_drawing_gets_no_new_job_until_it_is_changed() {
    let t = setup().await;
    ready_job(t.app.store(), "j1").await;
    let agent = FakeAgent::new(Script::Finish);
    *agent.sheet.lock().unwrap() = Some("j0".into());
    t.robot("r1", agent.clone()).await;
    let view = t.app.workers().fleet.view("r1").unwrap();
    assert_eq!((view.state.as_str(), view.sheet_job.as_deref()), ("needs_sheet", Some("j0")));
    // It answers, but it cannot take the job: health says both.
    let health = |t: &T| {
        let req = http::Request::get("/healthz").body(axum::body::Body::empty()).unwrap();
        let app = t.app.clone();
        async move { crate::support::send_json(&app, req).await.2 }
    };
    let h = health(&t).await;
    assert_eq!(
        (h["robots"]["healthy"].as_u64(), h["robots"]["idle"].as_u64()),
        (Some(1), Some(0)),
        "{h}"
    );
    assert_eq!(t.dispatch().await, 0);
    assert_eq!(agent.draws.load(Ordering::SeqCst), 0, "no Draw was even tried");
    assert_eq!(t.job("j1").await.state(), JobState::Ready);
    // Not confirmed since the agent started: the same.
    *agent.sheet.lock().unwrap() = Some(String::new());
    t.robot("r1", agent.clone()).await;
    assert!(t.app.workers().fleet.view("r1").unwrap().sheet_job.is_none());
    assert_eq!(t.dispatch().await, 0);
    // The operator changed it.
    *agent.sheet.lock().unwrap() = None;
    t.robot("r1", agent.clone()).await;
    assert_eq!(t.app.workers().fleet.view("r1").unwrap().state, "idle");
    assert_eq!(health(&t).await["robots"]["idle"], 1);
    assert_eq!(t.dispatch().await, 1);
    assert_eq!(t.job("j1").await.state(), JobState::Done);
}

#[tokio::test]
async fn a_drawing_restarted_part_way_goes_back_onto_its_own_used_sheet() {
    let t = setup().await;
    ready_job(t.app.store(), "j1").await;
    let agent = FakeAgent::new(Script::CloseEarly);
    t.robot("r1", agent.clone()).await;
    assert_eq!(t.dispatch().await, 1);
    // The drawing stopped part-way and left its ink; the job is restarted from stroke 1.
    let s = t.app.store();
    let job = t.job("j1").await;
    assert_eq!(job.state(), JobState::Ready);
    *agent.sheet.lock().unwrap() = Some("j1".into());
    t.robot("r1", agent.clone()).await;
    assert_eq!(t.dispatch().await, 0, "a requeued job starts on a fresh sheet, not this one");
    ready_job(s, "j2").await;
    assert_eq!(t.dispatch().await, 0);
    let _ = s.cancel("j1").await.unwrap();
    s.restart("j1", 1).await.unwrap();
    t.app.workers().draws.hold("j1", std::time::Instant::now());
    assert_eq!(t.dispatch().await, 1, "the restart of j1 goes onto j1's sheet");
    assert_eq!(agent.draws.load(Ordering::SeqCst), 2);
    assert_eq!(t.job("j2").await.state(), JobState::Ready, "j2 still waits for a fresh sheet");
}

/// The sheet of a drawing that stopped, then continued from a stroke, holds both parts:
/// so does the job's drawing.
#[tokio::test]
async fn a_stopped_drawing_keeps_what_was_drawn_and_its_restart_finishes_the_whole_sheet() {
    let t = setup_with(|c| c.max_draw_attempts = 1).await;
    ready_job(t.app.store(), "j1").await;
    let agent = FakeAgent::new(Script::AbortThenFinish);
    t.robot("r1", agent.clone()).await;
    assert_eq!(t.dispatch().await, 1);
    let s = t.app.store();
    let job = t.job("j1").await;
    assert_eq!(job.state(), JobState::Failed, "{job:?}");
    let (_, partial) = s.artifact("j1", kind::DRAWING).await.unwrap().expect("the partial drawing");
    assert_eq!(partial, inked(&[(0, 0)]), "what the pen drew before it stopped");
    s.restart("j1", 1).await.unwrap();
    t.app.workers().draws.hold("j1", std::time::Instant::now());
    assert_eq!(t.dispatch().await, 1);
    let job = t.job("j1").await;
    assert_eq!((job.state(), job.first_stroke), (JobState::Done, 1), "{job:?}");
    assert_eq!(*agent.first_strokes.lock().unwrap(), [0, 1]);
    let (_, png) = s.artifact("j1", kind::DRAWING).await.unwrap().unwrap();
    let img = image::load_from_memory(&png).unwrap().to_luma8();
    let black: Vec<(u32, u32)> =
        img.enumerate_pixels().filter(|(_, _, p)| p[0] == 0).map(|(x, y, _)| (x, y)).collect();
    assert_eq!(black, [(0, 0), (3, 2)], "both parts of the sheet");
}

/// A drawing no robot's board can hold waits, and the operator is told why, once.
#[tokio::test]
async fn a_job_that_fits_no_robot_says_so_once_and_waits() {
    let t = setup().await;
    ready_job_of(t.app.store(), "j1", (297.0, 210.0)).await;
    t.robot("r1", FakeAgent::new(Script::Finish)).await;
    for _ in 0..3 {
        assert_eq!(t.dispatch().await, 0);
    }
    assert_eq!(t.job("j1").await.state(), JobState::Ready);
    let events = t.app.store().events("j1").await.unwrap();
    let told: Vec<_> = events.iter().filter(|e| e.kind == "no_robot_fits").collect();
    assert_eq!(told.len(), 1, "{events:?}");
    let detail = told[0].detail.as_deref().unwrap();
    assert!(detail.contains("297 × 210 mm") && detail.contains("r1 210 × 297 mm"), "{detail}");
    // A job that fits goes on as before, and says nothing of the kind.
    ready_job(t.app.store(), "j2").await;
    assert_eq!(t.dispatch().await, 1);
    assert!(!t.event_kinds("j2").await.iter().any(|k| k == "no_robot_fits"));
}

/// A driver that moves the arm to the start slowly says so; the dispatcher waits out the
/// move instead of taking the quiet arm for lost.
#[tokio::test]
async fn a_slow_move_to_the_start_that_the_robot_announced_is_not_a_stall() {
    let t = setup_with(|c| c.draw_stall_timeout = Duration::from_millis(200)).await;
    ready_job(t.app.store(), "j1").await;
    t.robot("r1", FakeAgent::new(Script::SlowApproach)).await;
    assert_eq!(t.dispatch().await, 1);
    let job = t.job("j1").await;
    assert_eq!((job.state(), job.attempts), (JobState::Done, 1), "{job:?}");
    assert!(!t.event_kinds("j1").await.iter().any(|k| k == "requeued"));
    // An arm that said nothing of the kind is still taken for stalled after 200 ms.
    let t = setup_with(|c| c.draw_stall_timeout = Duration::from_millis(200)).await;
    ready_job(t.app.store(), "j1").await;
    let quiet = FakeAgent::new(Script::SlowApproach);
    t.robot("r1", quiet.clone()).await;
    quiet.silent_approach.store(true, Ordering::SeqCst);
    assert_eq!(t.dispatch().await, 1);
    let events = t.app.store().events("j1").await.unwrap();
    let last = events.iter().rev().find(|e| e.kind == "requeued").expect("requeued");
    assert!(last.detail.as_deref().unwrap().starts_with("robot_stalled:"), "{last:?}");
}

#[tokio::test]
async fn a_robot_that_stops_answering_no_longer_shows_the_job_it_said_it_was_drawing() {
    let t = setup().await;
    let agent = FakeAgent::new(Script::Finish);
    t.robot("r1", agent.clone()).await;
    let fleet = &t.app.workers().fleet;
    *agent.state.lock().unwrap() = (AgentState::Busy, Some("j1".into()));
    assert!(portrait_service::fleet::check_one(fleet, "r1").await);
    assert_eq!(fleet.view("r1").unwrap().current_job.as_deref(), Some("j1"));
    // Killed mid-drawing: the job goes to another robot, and this one must not show it too.
    agent.unreachable.store(true, Ordering::SeqCst);
    assert!(!portrait_service::fleet::check_one(fleet, "r1").await);
    let v = fleet.view("r1").unwrap();
    assert_eq!((v.state.as_str(), v.current_job), ("unhealthy", None));
}

#[tokio::test]
async fn a_restart_whose_robot_was_removed_is_drawn_whole_on_a_fresh_sheet() {
    let t = setup().await;
    ready_job(t.app.store(), "j1").await;
    t.robot("r1", FakeAgent::new(Script::CloseEarly)).await;
    assert_eq!(t.dispatch().await, 1);
    let s = t.app.store();
    let _ = s.cancel("j1").await.unwrap();
    s.restart("j1", 1).await.unwrap();
    // Its robot, with the sheet the first stroke is on, is removed; another one is free
    // (and the lost arm has surely stopped by now).
    assert!(t.app.workers().fleet.remove("r1"));
    let other = FakeAgent::new(Script::Finish);
    t.robot("r2", other.clone()).await;
    t.app.workers().draws.hold("j1", std::time::Instant::now());
    assert_eq!(t.dispatch().await, 1);
    assert_eq!(*other.first_strokes.lock().unwrap(), [0], "drawn from the first stroke");
    let job = t.job("j1").await;
    assert_eq!((job.state(), job.first_stroke, job.strokes_done), (JobState::Done, 0, 2));
    let events = s.events("j1").await.unwrap();
    let again = events.iter().rev().find(|e| e.kind == "requeued").unwrap();
    assert!(again.detail.as_deref().unwrap().contains("was removed with the sheet"), "{again:?}");
}

#[tokio::test]
async fn a_stream_that_ends_early_requeues_the_job_and_marks_the_robot_lost() {
    let t = setup().await;
    ready_job(t.app.store(), "j1").await;
    t.robot("r1", FakeAgent::new(Script::CloseEarly)).await;
    assert_eq!(t.dispatch().await, 1);
    let job = t.job("j1").await;
    assert_eq!(job.state(), JobState::Ready);
    assert_eq!(job.attempts, 1, "a lost drawing costs an attempt");
    assert_eq!(job.avoid_robot_id.as_deref(), Some("r1"));
    let requeued = t.app.store().events("j1").await.unwrap();
    let last = requeued.last().unwrap();
    assert_eq!(last.kind, "requeued");
    assert!(last.detail.as_deref().unwrap().starts_with("robot_lost:"), "{last:?}");
}

#[tokio::test]
async fn a_job_lost_with_its_robot_waits_until_that_arm_has_surely_stopped() {
    let t = setup().await;
    ready_job(t.app.store(), "j1").await;
    t.robot("r1", FakeAgent::new(Script::CloseEarly)).await;
    assert_eq!(t.dispatch().await, 1);
    // Another arm is free at once, but the lost one may still be drawing the sheet.
    let other = FakeAgent::new(Script::Finish);
    t.robot("r2", other.clone()).await;
    assert_eq!(t.dispatch().await, 0, "not while the lost arm may still draw");
    assert_eq!(t.job("j1").await.state(), JobState::Ready);
    assert!(t.app.workers().draws.held("j1"));
    // Once the agent has surely stopped, the job goes to the free arm.
    t.app.workers().draws.hold("j1", std::time::Instant::now());
    assert_eq!(t.dispatch().await, 1);
    assert_eq!(other.draws.load(Ordering::SeqCst), 1);
    assert_eq!(t.job("j1").await.state(), JobState::Done);
}

#[tokio::test]
async fn a_busy_robot_gives_the_attempt_back_and_an_invalid_plan_fails_the_job() {
    let t = setup().await;
    ready_job(t.app.store(), "j1").await;
    t.robot("r1", FakeAgent::new(Script::Refuse(tonic::Code::FailedPrecondition))).await;
    assert_eq!(t.dispatch().await, 1);
    let job = t.job("j1").await;
    assert_eq!(job.state(), JobState::Ready);
    assert_eq!(job.attempts, 0, "the robot never started: no attempt used");

    t.robot("r1", FakeAgent::new(Script::Refuse(tonic::Code::InvalidArgument))).await;
    assert_eq!(t.dispatch().await, 1);
    let job = t.job("j1").await;
    assert_eq!(job.state(), JobState::Failed);
    assert_eq!(job.error_code.as_deref(), Some("plan_rejected"));
}

/// Makes `j1` an orphaned drawing on `r1`: claimed for the robot by a process that is gone.
async fn orphan(t: &T) {
    ready_job(t.app.store(), "j1").await;
    let s = t.app.store();
    let d = s.claim_for_robot("j1", "r1", "dead-process/draw/1", 10_000).await.unwrap().unwrap();
    assert_eq!(d.state(), JobState::Drawing);
    assert_eq!(s.sweep_leases(true).await.unwrap().drawing, 1);
}

/// `orphan`, but the arm had begun to move: its agent had reported the plan, estimated at
/// `estimated_s`.
async fn started_orphan(t: &T, estimated_s: f64) {
    ready_job(t.app.store(), "j1").await;
    let s = t.app.store();
    let d = s.claim_for_robot("j1", "r1", "dead-process/draw/1", 10_000).await.unwrap().unwrap();
    assert!(s.draw_progress(&lease(&d), 0, Some(2), Some(estimated_s), Some(1.0)).await.unwrap());
    assert_eq!(s.sweep_leases(true).await.unwrap().drawing, 1);
}

async fn wait_for_state(t: &T, id: &str, want: JobState) -> JobRow {
    let deadline = std::time::Instant::now() + Duration::from_secs(30);
    loop {
        let job = t.job(id).await;
        if job.state() == want || std::time::Instant::now() > deadline {
            return job;
        }
        tokio::time::sleep(Duration::from_millis(50)).await;
    }
}

#[tokio::test]
async fn on_a_shared_store_an_orphan_whose_robot_does_not_answer_waits_for_it_and_keeps_its_drawing()
 {
    let t = setup_pg(|_| {}).await;
    started_orphan(&t, 30.0).await;
    let agent = FakeAgent::new(Script::Finish);
    t.robot("r1", agent.clone()).await;
    agent.unreachable.store(true, Ordering::SeqCst);
    let asked = agent.infos.load(Ordering::SeqCst);
    let attempts = t.job("j1").await.attempts;
    assert_eq!(reconcile_orphans(t.app.workers()).await.unwrap(), 1);
    // The follower keeps asking; while the robot is silent the job stays where it is.
    while agent.infos.load(Ordering::SeqCst) < asked + 4 {
        tokio::time::sleep(Duration::from_millis(20)).await;
    }
    let job = t.job("j1").await;
    assert_eq!(job.state(), JobState::Drawing, "not requeued while the arm may still draw");
    assert_eq!(job.attempts, attempts, "no attempt spent");
    assert!(t.event_kinds("j1").await.iter().any(|k| k == "waiting_for_robot"));
    assert_eq!(reconcile_orphans(t.app.workers()).await.unwrap(), 0, "followed, not claimed again");
    // The robot answers again: it had finished the sheet.
    *agent.drawing.lock().unwrap() =
        Some(GetDrawingResponse { job_id: "j1".into(), png: drawing_png(), complete: true });
    agent.unreachable.store(false, Ordering::SeqCst);
    let job = wait_for_state(&t, "j1", JobState::Done).await;
    assert_eq!(job.state(), JobState::Done);
    assert!(job.has_artifact(kind::DRAWING));
    assert!(agent.aborts.lock().unwrap().is_empty());
}

#[tokio::test]
async fn on_a_shared_store_a_silent_robot_past_the_drawings_bound_or_before_motion_is_requeued() {
    // Past the bound: the drawing cannot still be going on.
    let t = setup_pg(|c| c.draw_stall_timeout = Duration::ZERO).await;
    started_orphan(&t, 0.001).await;
    tokio::time::sleep(Duration::from_millis(20)).await;
    let agent = FakeAgent::new(Script::Finish);
    t.robot("r1", agent.clone()).await;
    agent.unreachable.store(true, Ordering::SeqCst);
    assert_eq!(reconcile_orphans(t.app.workers()).await.unwrap(), 1);
    let job = t.job("j1").await;
    assert_eq!(job.state(), JobState::Ready);
    let events = t.app.store().events("j1").await.unwrap();
    assert!(events.last().unwrap().detail.as_deref().unwrap().starts_with("robot_lost:"));
    // Motion never began (no plan reported): a fenced drawing stops with its caller.
    let t = setup_pg(|_| {}).await;
    orphan(&t).await;
    agent.unreachable.store(false, Ordering::SeqCst);
    t.robot("r1", agent.clone()).await;
    agent.unreachable.store(true, Ordering::SeqCst);
    assert_eq!(reconcile_orphans(t.app.workers()).await.unwrap(), 1);
    assert_eq!(t.job("j1").await.state(), JobState::Ready);
}

#[tokio::test]
async fn an_orphan_the_robot_finished_is_done_with_its_drawing() {
    let t = setup().await;
    orphan(&t).await;
    let agent = FakeAgent::new(Script::Finish);
    *agent.drawing.lock().unwrap() =
        Some(GetDrawingResponse { job_id: "j1".into(), png: drawing_png(), complete: true });
    t.robot("r1", agent.clone()).await;
    assert_eq!(reconcile_orphans(t.app.workers()).await.unwrap(), 1);
    let job = t.job("j1").await;
    assert_eq!(job.state(), JobState::Done);
    assert!(job.has_artifact(kind::DRAWING));
    assert!(agent.aborts.lock().unwrap().is_empty());
}

#[tokio::test]
async fn an_orphan_still_being_drawn_is_aborted_and_requeued() {
    let t = setup().await;
    orphan(&t).await;
    let agent = FakeAgent::new(Script::Finish);
    t.robot("r1", agent.clone()).await;
    *agent.state.lock().unwrap() = (AgentState::Busy, Some("j1".into()));
    assert_eq!(reconcile_orphans(t.app.workers()).await.unwrap(), 1);
    assert_eq!(*agent.aborts.lock().unwrap(), ["j1"]);
    let job = t.job("j1").await;
    assert_eq!(job.state(), JobState::Ready);
    assert_eq!(job.attempts, 1);
    let kinds = t.event_kinds("j1").await;
    assert_eq!(kinds.last().map(String::as_str), Some("requeued"));
    assert_eq!(reconcile_orphans(t.app.workers()).await.unwrap(), 0, "nothing left");
}

#[tokio::test]
async fn an_orphan_whose_robot_is_gone_is_requeued() {
    let t = setup().await;
    orphan(&t).await;
    assert_eq!(reconcile_orphans(t.app.workers()).await.unwrap(), 1);
    let job = t.job("j1").await;
    assert_eq!(job.state(), JobState::Ready);
    let events = t.app.store().events("j1").await.unwrap();
    assert!(events.last().unwrap().detail.as_deref().unwrap().starts_with("robot_removed:"));
}

#[tokio::test]
async fn impossible_progress_stops_the_drawing_and_a_markup_robot_id_is_not_kept() {
    let t = setup().await;
    ready_job(t.app.store(), "j1").await;
    let agent = FakeAgent::new(Script::Liar);
    t.robot("r1", agent.clone()).await;
    let view = t.app.workers().fleet.view("r1").unwrap();
    assert_eq!(view.agent_robot_id, None, "an id outside the API's rules is not shown");
    assert_eq!(t.dispatch().await, 1);
    let job = t.job("j1").await;
    assert_eq!(job.state(), JobState::Ready, "requeued for another robot");
    assert!(job.strokes_done <= job.strokes_total, "{} / {}", job.strokes_done, job.strokes_total);
    assert_eq!(job.strokes_total, 2);
    assert_eq!(job.avoid_robot_id.as_deref(), Some("r1"));
    assert_eq!(agent.aborts.lock().unwrap().as_slice(), ["j1"], "the liar is told to stop");
}

#[tokio::test]
async fn a_drawing_that_is_not_a_png_is_never_stored() {
    let t = setup().await;
    ready_job(t.app.store(), "j1").await;
    t.robot("r1", FakeAgent::new(Script::HtmlDrawing)).await;
    assert_eq!(t.dispatch().await, 1);
    let job = t.job("j1").await;
    assert_eq!(job.state(), JobState::Done);
    assert!(!job.has_artifact(kind::DRAWING));
    assert!(t.app.store().artifact("j1", kind::DRAWING).await.unwrap().is_none());
}

#[tokio::test]
async fn an_abort_reason_reaches_the_job_bounded_and_on_one_line() {
    // One attempt: the abort fails the job and its message is what a visitor reads.
    let t = setup_with(|c| c.max_draw_attempts = 1).await;
    ready_job(t.app.store(), "j1").await;
    t.robot("r1", FakeAgent::new(Script::ForgedAbort)).await;
    assert_eq!(t.dispatch().await, 1);
    let job = t.job("j1").await;
    assert_eq!(job.state(), JobState::Failed);
    let msg = job.error_message.unwrap();
    assert!(!msg.contains('\n'), "{msg}");
    assert!(msg.chars().count() < 400, "{} chars", msg.chars().count());
}
