//! Whole system under faults: cancels in every state, a busy fleet, kill -9 of the service,
//! an agent killed mid-drawing, graceful shutdown. Real processes on 127.0.0.1.

use std::collections::{HashMap, HashSet};
use std::time::Duration;

use painter_system_tests::*;
use serde_json::Value;

const T: Duration = Duration::from_secs(120);

fn is_final(j: &Value) -> bool {
    matches!(j["state"].as_str(), Some("done" | "failed" | "canceled"))
}

async fn cancel(svc: &Service, id: &str) -> (u16, Value) {
    svc.post_json(&format!("/v1/jobs/{id}/cancel"), None).await.unwrap()
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn cancel_while_queued_and_sketching() {
    let dir = tempfile::tempdir().unwrap();
    let mock = gemini_mock::spawn(gemini_mock::MockConfig {
        default_scenario: gemini_mock::Scenario::Slow { delay: Duration::from_secs(20) },
        ..Default::default()
    })
    .await
    .unwrap();
    let opts = ServiceOpts {
        args: vec!["--sketch-concurrency".into(), "1".into()],
        envs: vec![
            ("GEMINI_API_KEY".into(), "test-key".into()),
            ("GOOGLE_GEMINI_BASE_URL".into(), mock.base_url()),
        ],
        ..Default::default()
    };
    let svc = Service::start(dir.path(), &dir.path().join("p.db"), &opts).await.unwrap();
    let first = svc.submit(FACE_JPG).await.unwrap();
    svc.wait_state(&first, "sketching", T).await.unwrap();
    let second = svc.submit(FACE2_JPG).await.unwrap();
    let q = svc.job(&second).await.unwrap();
    assert_eq!(q["state"], "queued", "one sketch at a time: {q}");
    assert_eq!(q["queue_position"], 2);
    let (s, v) = cancel(&svc, &second).await;
    assert_eq!((s, v["state"].as_str()), (200, Some("canceled")), "{v}");
    let (s, v) = cancel(&svc, &first).await;
    assert_eq!((s, v["state"].as_str()), (200, Some("canceled")), "{v}");
    let (s, v) = cancel(&svc, &first).await;
    assert_eq!(s, 409, "{v}");
    assert_eq!(v["error"]["code"], "job_final");
    // The slow sketch worker gives up its lease: the canceled jobs stay canceled.
    tokio::time::sleep(Duration::from_millis(500)).await;
    for id in [&first, &second] {
        let j = svc.job(id).await.unwrap();
        assert_eq!(j["state"], "canceled", "{j}");
        assert!(j["links"]["sketch"].is_null(), "{j}");
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn cancel_while_ready_and_while_drawing_aborts_the_robot() {
    let dir = tempfile::tempdir().unwrap();
    // Slow arm: the drawing lasts long enough to be canceled in the middle.
    let agent = Agent::start(dir.path(), "arm-slow", 5.0, None).await.unwrap();
    let opts = ServiceOpts { robots: vec![agent.robot_flag()], ..Default::default() };
    let svc = Service::start(dir.path(), &dir.path().join("p.db"), &opts).await.unwrap();
    svc.wait_robots_idle(1, T).await.unwrap();
    let drawing = svc.submit(FACE_JPG).await.unwrap();
    svc.wait_job(&drawing, T, "drawing a stroke", |j| {
        j["state"] == "drawing" && j["progress"]["strokes_total"].as_i64() > Some(0)
    })
    .await
    .unwrap();
    let waiting = svc.submit(FACE2_JPG).await.unwrap();
    let ready = svc.wait_state(&waiting, "ready", T).await.unwrap();
    assert_eq!(ready["queue_position"], 1);
    let (s, v) = cancel(&svc, &waiting).await;
    assert_eq!((s, v["state"].as_str()), (200, Some("canceled")), "{v}");

    let info = agent.info().await.unwrap();
    assert_eq!(info.current_job_id, drawing, "the agent is drawing our job");
    let (s, v) = cancel(&svc, &drawing).await;
    assert_eq!((s, v["state"].as_str()), (200, Some("canceled")), "{v}");
    // The arm stops: the agent goes idle and its drawing is incomplete.
    let start = std::time::Instant::now();
    loop {
        let info = agent.info().await.unwrap();
        if info.current_job_id.is_empty() {
            break;
        }
        assert!(start.elapsed() < Duration::from_secs(20), "agent still drawing: {info:?}");
        tokio::time::sleep(Duration::from_millis(50)).await;
    }
    let d = agent.drawing(&drawing).await.unwrap();
    assert!(!d.complete, "a canceled drawing is not complete");
    // Canceled stays canceled, and the canceled `ready` job is never drawn.
    tokio::time::sleep(Duration::from_secs(1)).await;
    assert_eq!(svc.job(&drawing).await.unwrap()["state"], "canceled");
    assert_eq!(svc.job(&waiting).await.unwrap()["state"], "canceled");
    assert!(agent.drawing(&waiting).await.is_err(), "the canceled ready job was drawn");
    assert!(agent.info().await.unwrap().current_job_id.is_empty());
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn twenty_jobs_on_three_robots_none_drawn_twice() {
    let dir = tempfile::tempdir().unwrap();
    let mut agents = Vec::new();
    for i in 0..3 {
        agents.push(Agent::start(dir.path(), &format!("arm-{i}"), 400.0, None).await.unwrap());
    }
    let db = dir.path().join("p.db");
    let opts = ServiceOpts {
        robots: agents.iter().map(Agent::robot_flag).collect(),
        ..Default::default()
    };
    let svc = Service::start(dir.path(), &db, &opts).await.unwrap();
    svc.wait_robots_idle(3, T).await.unwrap();
    let uploads = (0..20).map(|i| {
        let svc = &svc;
        async move { svc.submit(if i % 2 == 0 { FACE_JPG } else { FACE2_JPG }).await.unwrap() }
    });
    let ids: Vec<String> = futures::future::join_all(uploads).await;
    assert_eq!(ids.iter().collect::<HashSet<_>>().len(), 20);
    let mut per_robot: HashMap<String, usize> = HashMap::new();
    for id in &ids {
        let j = svc.wait_final(id, T).await.unwrap();
        assert_eq!(j["state"], "done", "{j}");
        let robot = j["robot_id"].as_str().unwrap().to_string();
        let agent = agents.iter().find(|a| a.id == robot).unwrap();
        assert!(
            agent.drawing(id).await.unwrap().complete,
            "{robot} has no complete drawing of {id}"
        );
        // No other robot drew it.
        for other in agents.iter().filter(|a| a.id != robot) {
            assert!(other.drawing(id).await.is_err(), "{id} was also drawn by {}", other.id);
        }
        *per_robot.entry(robot).or_default() += 1;
    }
    assert_eq!(per_robot.len(), 3, "every robot got work: {per_robot:?}");
    // The events table: one dispatch and one drawing per job, and per robot the drawings
    // never overlap in time.
    let pool =
        sqlx::SqlitePool::connect(&format!("sqlite://{}?mode=ro", db.display())).await.unwrap();
    let rows: Vec<(String, i64, String, Option<String>)> =
        sqlx::query_as("SELECT job_id, at, kind, robot_id FROM events WHERE kind IN ('dispatched','drawn','requeued') ORDER BY id")
            .fetch_all(&pool)
            .await
            .unwrap();
    let mut open: HashMap<String, String> = HashMap::new();
    let mut dispatches: HashMap<String, usize> = HashMap::new();
    for (job, _, kind, robot) in rows {
        let robot = robot.unwrap();
        match kind.as_str() {
            "dispatched" => {
                *dispatches.entry(job.clone()).or_default() += 1;
                assert!(
                    !open.contains_key(&robot),
                    "{robot} got {job} while drawing {:?}",
                    open.get(&robot)
                );
                open.insert(robot, job);
            }
            _ => {
                assert_eq!(
                    open.remove(&robot).as_deref(),
                    Some(job.as_str()),
                    "{kind} of {job} on {robot}"
                );
            }
        }
    }
    assert!(dispatches.values().all(|&n| n == 1), "{dispatches:?}");
    assert_eq!(dispatches.len(), 20);
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn kill9_of_the_service_mid_queue_then_restart_finishes_every_job() {
    let dir = tempfile::tempdir().unwrap();
    let a = Agent::start(dir.path(), "arm-a", 40.0, None).await.unwrap();
    let b = Agent::start(dir.path(), "arm-b", 40.0, None).await.unwrap();
    let db = dir.path().join("p.db");
    let opts = ServiceOpts { robots: vec![a.robot_flag(), b.robot_flag()], ..Default::default() };
    let mut svc = Service::start(dir.path(), &db, &opts).await.unwrap();
    svc.wait_robots_idle(2, T).await.unwrap();
    let mut ids = Vec::new();
    for i in 0..6 {
        ids.push(svc.submit(if i % 2 == 0 { FACE_JPG } else { FACE2_JPG }).await.unwrap());
    }
    // Kill it while something is drawing and the rest waits.
    svc.wait_job(&ids[0], T, "drawing", |j| j["state"] == "drawing" || is_final(j)).await.unwrap();
    svc.proc.kill9().await;
    let svc = Service::start(dir.path(), &db, &opts).await.unwrap();
    for id in &ids {
        let j = svc.wait_final(id, T).await.unwrap();
        assert_eq!(j["state"], "done", "{j}");
    }
    // A job interrupted mid-drawing went back to the queue (or was found finished); none was
    // dispatched while an earlier attempt was still open.
    for id in &ids {
        let ev = svc.events(id).await.unwrap();
        let mut open = false;
        for e in &ev {
            match e["kind"].as_str().unwrap() {
                "dispatched" => {
                    assert!(!open, "{id} dispatched twice concurrently: {ev:?}");
                    open = true;
                }
                "drawn" | "requeued" | "failed" => open = false,
                _ => {}
            }
        }
    }
    assert!(a.info().await.unwrap().current_job_id.is_empty());
    assert!(b.info().await.unwrap().current_job_id.is_empty());
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn agent_killed_mid_drawing_job_requeued_to_the_other_robot() {
    let dir = tempfile::tempdir().unwrap();
    let mut a = Agent::start(dir.path(), "arm-a", 8.0, None).await.unwrap();
    let mut b = Agent::start(dir.path(), "arm-b", 8.0, None).await.unwrap();
    let opts = ServiceOpts { robots: vec![a.robot_flag(), b.robot_flag()], ..Default::default() };
    let svc = Service::start(dir.path(), &dir.path().join("p.db"), &opts).await.unwrap();
    svc.wait_robots_idle(2, T).await.unwrap();
    let id = svc.submit(FACE_JPG).await.unwrap();
    let j = svc
        .wait_job(&id, T, "drawing a stroke", |j| {
            j["state"] == "drawing" && j["progress"]["strokes_total"].as_i64() > Some(0)
        })
        .await
        .unwrap();
    let first = j["robot_id"].as_str().unwrap().to_string();
    let (victim, survivor) = if first == "arm-a" { (&mut a, &b) } else { (&mut b, &a) };
    victim.proc.kill9().await;
    let done = svc.wait_state(&id, "done", T).await.unwrap();
    assert_eq!(done["robot_id"], survivor.id.as_str(), "{done}");
    assert_eq!(done["attempts"], 2);
    assert!(survivor.drawing(&id).await.unwrap().complete);
    let ev = svc.events(&id).await.unwrap();
    let requeued: Vec<&Value> = ev.iter().filter(|e| e["kind"] == "requeued").collect();
    assert_eq!(requeued.len(), 1, "{ev:?}");
    assert_eq!(requeued[0]["robot_id"], first.as_str());
    assert!(requeued[0]["detail"].as_str().unwrap().starts_with("robot_lost"), "{ev:?}");
    let (_, robots) = svc.get_json(&format!("/v1/robots/{first}")).await.unwrap();
    assert_eq!(robots["state"], "unhealthy", "{robots}");
    assert_eq!(robots["healthy"], false);
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn sigterm_stops_cleanly_and_a_restart_carries_on() {
    let dir = tempfile::tempdir().unwrap();
    let db = dir.path().join("p.db");
    let mut svc = Service::start(dir.path(), &db, &ServiceOpts::default()).await.unwrap();
    let id = svc.submit(FACE_JPG).await.unwrap();
    svc.wait_state(&id, "ready", T).await.unwrap();
    let status = svc.proc.terminate().await.unwrap();
    assert!(status.success(), "exit status {status:?}\n{}", svc.proc.log_tail());
    let agent = Agent::start(dir.path(), "arm-late", 400.0, None).await.unwrap();
    let opts = ServiceOpts { robots: vec![agent.robot_flag()], ..Default::default() };
    let svc = Service::start(dir.path(), &db, &opts).await.unwrap();
    let j = svc.wait_state(&id, "done", T).await.unwrap();
    assert_eq!(j["robot_id"], "arm-late");
}
