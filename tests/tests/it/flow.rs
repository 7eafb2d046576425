//! Whole system, happy paths and refusals: real `portrait-service`, real `robot-agent`s (sim),
//! a fresh SQLite file, the Gemini mock.

use std::time::Duration;

use painter_system_tests::*;
use serde_json::json;

const T: Duration = Duration::from_secs(90);

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn upload_to_done_with_drawing_over_two_robots_and_a_token() {
    let dir = tempfile::tempdir().unwrap();
    let a = Agent::start(dir.path(), "arm-a", 200.0, Some("agent-secret")).await.unwrap();
    let b = Agent::start(dir.path(), "arm-b", 200.0, None).await.unwrap();
    let opts = ServiceOpts { robots: vec![a.robot_flag(), b.robot_flag()], ..Default::default() };
    let svc = Service::start(dir.path(), &dir.path().join("p.db"), &opts).await.unwrap();
    svc.wait_robots_idle(2, T).await.unwrap();
    let (_, robots) = svc.get_json("/v1/robots").await.unwrap();
    let ids: Vec<&str> =
        robots["robots"].as_array().unwrap().iter().map(|r| r["id"].as_str().unwrap()).collect();
    assert_eq!(ids, ["arm-a", "arm-b"], "robot ids come from the agents: {robots}");
    assert!(robots["robots"][0]["canvas"]["width_mm"].as_f64().unwrap() > 0.0);

    let (s, h, job) = svc.upload(FACE_JPG, None).await.unwrap();
    assert_eq!(s, 202, "{job}");
    let id = job["id"].as_str().unwrap().to_string();
    assert_eq!(h["location"], format!("/v1/jobs/{id}").as_str());
    let drawing = svc
        .wait_job(&id, T, "drawing with progress", |j| {
            j["state"] == "done"
                || (j["state"] == "drawing" && j["progress"]["strokes_total"].as_i64() > Some(0))
        })
        .await
        .unwrap();
    assert!(drawing["robot_id"].is_string(), "{drawing}");
    let done = svc.wait_state(&id, "done", T).await.unwrap();
    let robot = done["robot_id"].as_str().unwrap().to_string();
    assert_eq!(done["progress"]["strokes_done"], done["progress"]["strokes_total"], "{done}");
    for stage in ["face", "sketch", "strokes", "planning", "ik"] {
        assert!(done["timings_ms"][stage].as_f64().is_some(), "timing {stage} missing: {done}");
    }
    assert!(done["error"].is_null());
    assert_eq!(done["links"]["drawing"], format!("/v1/jobs/{id}/drawing.png").as_str());
    let (s, png) = svc.get_bytes(&format!("/v1/jobs/{id}/drawing.png")).await.unwrap();
    assert_eq!(s, 200);
    assert!(png.starts_with(b"\x89PNG"));
    // The stored drawing is the one the agent rendered for this job.
    let agent = if robot == "arm-a" { &a } else { &b };
    let d = agent.drawing(&id).await.unwrap();
    assert!(d.complete);
    assert_eq!(d.png, png);
    let events = svc.events(&id).await.unwrap();
    let kinds: Vec<&str> = events.iter().map(|e| e["kind"].as_str().unwrap()).collect();
    assert_eq!(kinds, ["created", "sketched", "planned", "dispatched", "drawn"], "{events:?}");
    for art in ["sketch.png", "plan.svg", "plan.json"] {
        assert_eq!(svc.get_bytes(&format!("/v1/jobs/{id}/{art}")).await.unwrap().0, 200, "{art}");
    }
    let (s, m) = svc.get_bytes("/metrics").await.unwrap();
    assert_eq!(s, 200);
    let m = String::from_utf8(m).unwrap();
    assert!(m.contains("painter_jobs{state=\"done\"} 1"), "{m}");
    assert!(m.contains("painter_drawings_total{outcome=\"done\"} 1"), "{m}");
    assert!(m.contains("painter_robots{state=\"idle\"}"), "{m}");
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn refusals_over_http_and_idempotent_retry() {
    let dir = tempfile::tempdir().unwrap();
    let opts = ServiceOpts {
        args: ["--max-upload-bytes", "200000", "--admin-key", "root"]
            .iter()
            .map(|s| s.to_string())
            .collect(),
        ..Default::default()
    };
    let mut svc = Service::start(dir.path(), &dir.path().join("p.db"), &opts).await.unwrap();
    let (s, _, v) = svc.upload(&blank_png(), None).await.unwrap();
    assert_eq!(s, 422, "{v}");
    assert_eq!(v["error"]["code"], "no_face");
    let (s, _, v) = svc.upload(b"%PDF-1.4 not a photo", None).await.unwrap();
    assert_eq!(s, 415, "{v}");
    assert_eq!(v["error"]["code"], "not_an_image");
    let (s, _, v) = svc.upload(&vec![0xFFu8; 300_000], None).await.unwrap();
    assert_eq!(s, 413, "{v}");
    assert_eq!(v["error"]["code"], "image_too_large");
    let (s1, _, j1) = svc.upload(FACE_JPG, Some("retry-me")).await.unwrap();
    let (s2, _, j2) = svc.upload(FACE_JPG, Some("retry-me")).await.unwrap();
    assert_eq!((s1, s2), (202, 200));
    assert_eq!(j1["id"], j2["id"]);
    // With client keys off, listing is the admin's.
    assert_eq!(svc.get_json("/v1/jobs").await.unwrap().0, 403);
    svc.key = Some("root".into());
    let (_, list) = svc.get_json("/v1/jobs").await.unwrap();
    assert_eq!(list["jobs"].as_array().unwrap().len(), 1, "{list}");
    // No robot: the job waits in `ready` with a queue position.
    let id = j1["id"].as_str().unwrap();
    let ready = svc.wait_state(id, "ready", T).await.unwrap();
    assert_eq!(ready["queue_position"], 1);
    assert!(ready["links"]["plan"].is_string());
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn auth_and_rate_limit_over_http() {
    let dir = tempfile::tempdir().unwrap();
    let opts = ServiceOpts {
        args: [
            "--api-key",
            "k1",
            "--api-key",
            "k2",
            "--admin-key",
            "root",
            "--upload-rate",
            "2",
            "--upload-burst",
            "1",
        ]
        .iter()
        .map(|s| s.to_string())
        .collect(),
        ..Default::default()
    };
    let mut svc = Service::start(dir.path(), &dir.path().join("p.db"), &opts).await.unwrap();
    let (s, v) = svc.get_json("/v1/jobs").await.unwrap();
    assert_eq!(s, 401, "{v}");
    assert_eq!(v["error"]["code"], "unauthorized");
    svc.key = Some("k2".into());
    assert_eq!(svc.get_json("/v1/jobs").await.unwrap().0, 200);
    let (s, v) =
        svc.post_json("/v1/robots", Some(json!({"address": "127.0.0.1:9"}))).await.unwrap();
    assert_eq!(s, 403, "{v}");
    assert_eq!(v["error"]["code"], "forbidden");
    let (s, _, _) = svc.upload(FACE_JPG, None).await.unwrap();
    assert_eq!(s, 202);
    let (s, h, v) = svc.upload(FACE_JPG, None).await.unwrap();
    assert_eq!(s, 429, "{v}");
    assert_eq!(v["error"]["code"], "rate_limited");
    let wait: u64 = h["retry-after"].to_str().unwrap().parse().unwrap();
    assert!((1..=60).contains(&wait));
    // Another client has its own bucket.
    svc.key = Some("k1".into());
    assert_eq!(svc.upload(FACE_JPG, None).await.unwrap().0, 202);
    svc.key = Some("root".into());
    assert_eq!(svc.get_json("/v1/robots").await.unwrap().0, 200);
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn gemini_sketches_and_falls_back_to_local_when_it_fails() {
    let dir = tempfile::tempdir().unwrap();
    let mock = gemini_mock::spawn(gemini_mock::MockConfig::default()).await.unwrap();
    mock.set_script(vec![
        gemini_mock::Scenario::Image,
        gemini_mock::Scenario::ImageSafety,
        gemini_mock::Scenario::Unavailable,
        gemini_mock::Scenario::Unavailable,
        gemini_mock::Scenario::Unavailable,
        gemini_mock::Scenario::Unavailable,
        gemini_mock::Scenario::Unavailable,
        gemini_mock::Scenario::Unavailable,
    ]);
    let agent = Agent::start(dir.path(), "arm-g", 200.0, None).await.unwrap();
    let opts = ServiceOpts {
        robots: vec![agent.robot_flag()],
        args: vec!["--sketch-concurrency".into(), "1".into()],
        envs: vec![
            ("GEMINI_API_KEY".into(), "test-key".into()),
            ("GOOGLE_GEMINI_BASE_URL".into(), mock.base_url()),
        ],
    };
    let svc = Service::start(dir.path(), &dir.path().join("p.db"), &opts).await.unwrap();
    let ok = svc.submit(FACE_JPG).await.unwrap();
    let ok = svc.wait_final(&ok, T).await.unwrap();
    assert_eq!(ok["state"], "done", "{ok}");
    assert_eq!(ok["sketch_backend"], "gemini", "{ok}");
    assert!(ok["fallback_reason"].is_null());

    let safety = svc.submit(FACE2_JPG).await.unwrap();
    let safety = svc.wait_final(&safety, T).await.unwrap();
    assert_eq!(safety["state"], "done", "{safety}");
    assert_eq!(safety["sketch_backend"], "local");
    let why = safety["fallback_reason"].as_str().unwrap().to_lowercase();
    assert!(why.contains("safety"), "{why}");

    let down = svc.submit(FACE_JPG).await.unwrap();
    let down = svc.wait_final(&down, T).await.unwrap();
    assert_eq!(down["state"], "done", "{down}");
    assert_eq!(down["sketch_backend"], "local");
    assert!(down["fallback_reason"].as_str().unwrap().contains("503"), "{down}");
    assert!(mock.requests() >= 3);
    let (_, m) = svc.get_bytes("/metrics").await.unwrap();
    let m = String::from_utf8(m).unwrap();
    assert!(m.contains("painter_gemini_errors_total 2"), "{m}");
    assert!(m.contains("painter_gemini_calls_total 3"), "{m}");
}
