//! The operator's Pause, Resume and Restart-from-stroke through the service's admin API, with
//! the real binaries: a paused drawing shows `paused` and its events, resumes and finishes;
//! a resume after the arm was moved is refused with the agent's reason; a failed or
//! stopped drawing continues on its robot from a chosen stroke; wrong states and strokes get
//! JSON errors.

use std::time::Duration;

use painter_system_tests::*;
use serde_json::{Value, json};

const T: Duration = Duration::from_secs(120);

fn kinds(events: &[Value]) -> Vec<String> {
    events.iter().filter_map(|e| e["kind"].as_str().map(str::to_string)).collect()
}

async fn drawing_a_stroke(svc: &Service, id: &str) -> Value {
    svc.wait_job(id, T, "drawing its second stroke", |j| {
        j["state"] == "drawing" && j["progress"]["strokes_done"].as_i64() >= Some(1)
    })
    .await
    .unwrap()
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn pause_holds_the_drawing_and_resume_finishes_it() {
    let dir = tempfile::tempdir().unwrap();
    let agent = Agent::start(dir.path(), "arm-hold", 5.0, None).await.unwrap();
    let opts = ServiceOpts { robots: vec![agent.robot_flag()], ..Default::default() };
    let svc = Service::start(dir.path(), &dir.path().join("p.db"), &opts).await.unwrap();
    svc.wait_robots_idle(1, T).await.unwrap();
    let id = svc.submit(FACE_JPG).await.unwrap();

    let (s, v) = svc.post_json(&format!("/v1/jobs/{id}/resume"), None).await.unwrap();
    assert_eq!(s, 409, "{v}");
    assert!(matches!(v["error"]["code"].as_str(), Some("job_not_drawing")), "{v}");

    drawing_a_stroke(&svc, &id).await;
    let (s, v) = svc.post_json(&format!("/v1/jobs/{id}/pause"), None).await.unwrap();
    assert_eq!(s, 200, "{v}");
    assert_eq!(v["state"], "drawing");
    let stroke = v["paused"]["stroke"].as_i64().expect("paused with a stroke");
    assert!(stroke >= 1, "{v}");
    assert_eq!(v["progress"]["strokes_done"].as_i64(), Some(stroke));
    let eta = v["eta_s"].as_f64();
    tokio::time::sleep(Duration::from_millis(800)).await;
    let held = svc.job(&id).await.unwrap();
    assert_eq!(held["progress"]["strokes_done"].as_i64(), Some(stroke), "no progress: {held}");
    assert_eq!(held["eta_s"].as_f64(), eta, "the time left stands still while paused");
    let info = agent.info().await.unwrap();
    assert_eq!(info.current_job_id, id);
    // Pausing twice is harmless.
    let (s, v) = svc.post_json(&format!("/v1/jobs/{id}/pause"), None).await.unwrap();
    assert_eq!(s, 200, "{v}");

    let (s, v) = svc.post_json(&format!("/v1/jobs/{id}/resume"), None).await.unwrap();
    assert_eq!(s, 200, "{v}");
    assert!(v["paused"].is_null(), "{v}");
    let (s, v) = svc.post_json(&format!("/v1/jobs/{id}/resume"), None).await.unwrap();
    assert_eq!(s, 409, "{v}");
    assert_eq!(v["error"]["code"], "job_not_paused");
    let done = svc.wait_final(&id, T).await.unwrap();
    assert_eq!(done["state"], "done", "{done}");
    assert_eq!(done["progress"]["strokes_done"], done["progress"]["strokes_total"]);
    let k = kinds(&svc.events(&id).await.unwrap());
    let p = k.iter().position(|k| k == "paused").expect("a paused event");
    let r = k.iter().position(|k| k == "resumed").expect("a resumed event");
    assert!(p < r && k.iter().filter(|k| *k == "paused").count() == 1, "{k:?}");
    let (s, png) = svc.get_bytes(&format!("/v1/jobs/{id}/drawing.png")).await.unwrap();
    assert_eq!(s, 200);
    assert!(png.starts_with(b"\x89PNG"));
    let (s, v) = svc.post_json(&format!("/v1/jobs/{id}/pause"), None).await.unwrap();
    assert_eq!((s, v["error"]["code"].as_str()), (409, Some("job_not_drawing")), "{v}");
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_resume_after_the_arm_moved_is_refused_with_the_agents_reason() {
    let dir = tempfile::tempdir().unwrap();
    let agent =
        Agent::start_with(dir.path(), "arm-moved", 5.0, None, &["--sim-nudge-after-idle-s", "0.3"])
            .await
            .unwrap();
    let opts = ServiceOpts { robots: vec![agent.robot_flag()], ..Default::default() };
    let svc = Service::start(dir.path(), &dir.path().join("p.db"), &opts).await.unwrap();
    svc.wait_robots_idle(1, T).await.unwrap();
    let id = svc.submit(FACE_JPG).await.unwrap();
    drawing_a_stroke(&svc, &id).await;
    let (s, v) = svc.post_json(&format!("/v1/jobs/{id}/pause"), None).await.unwrap();
    assert_eq!(s, 200, "{v}");
    tokio::time::sleep(Duration::from_millis(1000)).await;
    let (s, v) = svc.post_json(&format!("/v1/jobs/{id}/resume"), None).await.unwrap();
    assert_eq!(s, 409, "{v}");
    assert_eq!(v["error"]["code"], "resume_refused");
    let msg = v["error"]["message"].as_str().unwrap();
    assert!(msg.contains("joint 1") && msg.contains("tolerance"), "{msg}");
    assert!(svc.job(&id).await.unwrap()["paused"].is_object(), "still paused");
    let (s, v) = svc.post_json(&format!("/v1/jobs/{id}/cancel"), None).await.unwrap();
    assert_eq!((s, v["state"].as_str()), (200, Some("canceled")), "{v}");
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_stopped_drawing_restarts_on_its_robot_from_a_chosen_stroke() {
    let dir = tempfile::tempdir().unwrap();
    let agent = Agent::start(dir.path(), "arm-restart", 5.0, None).await.unwrap();
    let opts = ServiceOpts { robots: vec![agent.robot_flag()], ..Default::default() };
    let svc = Service::start(dir.path(), &dir.path().join("p.db"), &opts).await.unwrap();
    svc.wait_robots_idle(1, T).await.unwrap();
    let id = svc.submit(FACE_JPG).await.unwrap();
    let restart = format!("/v1/jobs/{id}/restart");
    drawing_a_stroke(&svc, &id).await;
    let (s, v) = svc.post_json(&restart, Some(json!({ "from_stroke": 0 }))).await.unwrap();
    assert_eq!((s, v["error"]["code"].as_str()), (409, Some("job_not_restartable")), "{v}");
    // The paper slipped: the operator stops the drawing, straightens the sheet and continues.
    let (s, v) = svc.post_json(&format!("/v1/jobs/{id}/cancel"), None).await.unwrap();
    assert_eq!((s, v["state"].as_str()), (200, Some("canceled")), "{v}");
    let stopped = svc.job(&id).await.unwrap();
    let total = stopped["progress"]["strokes_total"].as_i64().unwrap();
    let from = stopped["progress"]["strokes_done"].as_i64().unwrap();
    assert!(from >= 1 && from < total, "{stopped}");

    let (s, v) = svc.post_json(&restart, Some(json!({ "from_stroke": total }))).await.unwrap();
    assert_eq!((s, v["error"]["code"].as_str()), (400, Some("bad_stroke")), "{v}");
    let (s, v) = svc.post_json(&restart, Some(json!({ "stroke": 1 }))).await.unwrap();
    assert_eq!((s, v["error"]["code"].as_str()), (400, Some("bad_request")), "{v}");
    svc.wait_robots_idle(1, T).await.unwrap();
    let (s, v) = svc.post_json(&restart, Some(json!({ "from_stroke": from }))).await.unwrap();
    assert_eq!(s, 200, "{v}");
    assert_eq!(v["state"], "ready");
    assert_eq!(v["first_stroke"].as_i64(), Some(from));
    assert_eq!(v["progress"]["strokes_done"].as_i64(), Some(from));
    let done = svc.wait_final(&id, T).await.unwrap();
    assert_eq!(done["state"], "done", "{done}");
    assert_eq!(done["robot_id"], "arm-restart");
    assert_eq!(done["first_stroke"].as_i64(), Some(from));
    assert_eq!(done["progress"]["strokes_done"].as_i64(), Some(total));
    let k = kinds(&svc.events(&id).await.unwrap());
    assert!(k.iter().any(|k| k == "restarted"), "{k:?}");
    let (s, png) = svc.get_bytes(&format!("/v1/jobs/{id}/drawing.png")).await.unwrap();
    assert_eq!(s, 200);
    assert!(png.starts_with(b"\x89PNG"));
    let (s, v) = svc.post_json(&restart, Some(json!({ "from_stroke": 0 }))).await.unwrap();
    assert_eq!((s, v["error"]["code"].as_str()), (409, Some("job_not_restartable")), "{v}");
}

/// The robot's record as the service shows it.
async fn robot(svc: &Service, id: &str) -> Value {
    svc.get_json(&format!("/v1/robots/{id}")).await.unwrap().1
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn the_test_pattern_is_drawn_on_a_free_robot_before_any_portrait() {
    let dir = tempfile::tempdir().unwrap();
    let (_arm, svc) = Service::with_paper_arm(dir.path(), "arm-test", 20.0).await.unwrap();
    // Not on a sheet nobody confirmed.
    let (s, v) = svc.post_json("/v1/robots/arm-test/test", None).await.unwrap();
    assert_eq!((s, v["error"]["code"].as_str()), (409, Some("robot_busy")), "{v}");
    assert!(v["error"]["message"].as_str().unwrap().contains("fresh sheet"), "{v}");
    assert_eq!(svc.post_json("/v1/robots/arm-test/sheet", None).await.unwrap().0, 200);
    svc.wait_robots_idle(1, T).await.unwrap();

    let (s, v) = svc.post_json("/v1/robots/arm-test/test", None).await.unwrap();
    assert_eq!(s, 202, "{v}");
    let test_id = v["test"]["id"].as_str().unwrap().to_string();
    assert!(test_id.starts_with("test-"), "{v}");
    assert!(v["test"]["strokes_total"].as_u64() > Some(6), "{v}");
    // The arm is taken: a portrait waits, a second test is refused.
    let job = svc.submit(FACE_JPG).await.unwrap();
    let (s, v) = svc.post_json("/v1/robots/arm-test/test", None).await.unwrap();
    assert_eq!(s, 409, "{v}");
    let start = std::time::Instant::now();
    let r = loop {
        let r = robot(&svc, "arm-test").await;
        if r["test"]["state"] != "drawing" {
            break r;
        }
        assert_ne!(
            svc.job(&job).await.unwrap()["state"],
            "drawing",
            "nothing else draws meanwhile"
        );
        assert!(start.elapsed() < T, "{r}");
        tokio::time::sleep(Duration::from_millis(100)).await;
    };
    assert_eq!(r["test"]["state"], "done", "{r}");
    assert_eq!(r["test"]["strokes_done"], r["test"]["strokes_total"], "{r}");

    // The agent's rendering: ink along the frame 10 mm inside the A4 canvas, none outside it.
    let (s, png) = svc.get_bytes("/v1/robots/arm-test/test.png").await.unwrap();
    assert_eq!(s, 200);
    let img = image::load_from_memory(&png).unwrap().to_luma8();
    let px_per_mm = img.width() as f64 / 210.0;
    let dark = |x_mm: f64, y_mm: f64| {
        let (cx, cy) = ((x_mm * px_per_mm) as i64, (y_mm * px_per_mm) as i64);
        (-3..=3).any(|dx| {
            (-3..=3).any(|dy| {
                let (x, y) = (cx + dx, cy + dy);
                x >= 0
                    && y >= 0
                    && (x as u32) < img.width()
                    && (y as u32) < img.height()
                    && img.get_pixel(x as u32, y as u32)[0] < 128
            })
        })
    };
    for (x, y) in
        [(10.0, 10.0), (200.0, 10.0), (200.0, 287.0), (10.0, 287.0), (105.0, 10.0), (10.0, 150.0)]
    {
        assert!(dark(x, y), "no ink at ({x}, {y}) mm");
    }
    assert!(!dark(3.0, 3.0) && !dark(105.0, 4.0), "ink outside the frame");
    // The test used the sheet: the visitor's portrait waits for a fresh one, then is drawn.
    svc.wait_robots_in("needs_sheet", 1, T).await.unwrap();
    assert_eq!(robot(&svc, "arm-test").await["sheet_job"], test_id.as_str());
    svc.wait_state(&job, "ready", T).await.unwrap();
    assert_eq!(svc.post_json("/v1/robots/arm-test/sheet", None).await.unwrap().0, 200);
    assert_eq!(svc.wait_final(&job, T).await.unwrap()["state"], "done");
    let (s, v) = svc.get_json("/v1/robots/nope/test.png").await.unwrap();
    assert_eq!((s, v["error"]["code"].as_str()), (404, Some("not_found")), "{v}");
}
