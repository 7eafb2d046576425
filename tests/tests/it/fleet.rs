//! Several service instances on one PostgreSQL database driving one shared fleet: jobs
//! uploaded through any instance, one instance killed with SIGKILL mid-run and restarted.
//! The robots are spread over the instances; nothing is lost, no job's drawing is started
//! twice (the killed instance's drawing is adopted, not redrawn), and no robot ever has two
//! drawings open at once, whoever drives it (the agents' own logs and the shared event
//! history prove it).

use std::collections::HashMap;
use std::time::{Duration, Instant};

use painter_system_tests::*;

const T: Duration = Duration::from_secs(300);
const JOBS: usize = 50;

/// `job_id`s of the agent's log lines containing `what` (ANSI colours stripped).
fn logged_drawings(log: &str, what: &str) -> Vec<String> {
    let mut plain = String::with_capacity(log.len());
    let mut chars = log.chars();
    while let Some(c) = chars.next() {
        if c == '\u{1b}' {
            // ESC [ … letter
            for d in chars.by_ref() {
                if d.is_ascii_alphabetic() {
                    break;
                }
            }
        } else {
            plain.push(c);
        }
    }
    plain
        .lines()
        .filter(|l| l.contains(what))
        .filter_map(|l| {
            let rest = &l[l.find("job_id=")? + "job_id=".len()..];
            let id: String = rest
                .chars()
                .take_while(|c| c.is_ascii_alphanumeric() || *c == '-' || *c == '_')
                .collect();
            (!id.is_empty()).then_some(id)
        })
        .collect()
}

/// Robots this instance says it drives.
async fn driven_here(svc: &Service) -> usize {
    match svc.get_json("/v1/robots").await {
        Ok((200, v)) => v["robots"]
            .as_array()
            .map(|a| a.iter().filter(|r| r["driven_here"] == true).count())
            .unwrap_or(0),
        _ => 0,
    }
}

/// Jobs done among `ids`, asked of `svc`.
async fn done_count(svc: &Service, ids: &[String]) -> usize {
    let mut n = 0;
    for id in ids {
        if let Ok(j) = svc.job(id).await
            && j["state"] == "done"
        {
            n += 1;
        }
    }
    n
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn three_instances_share_one_fleet_through_a_kill9_and_a_restart() {
    let dir = tempfile::tempdir().unwrap();
    let pg = pg_harness::PgServer::start().expect("this test needs a local PostgreSQL server");
    let db = pg.create_database("fleet").await.unwrap();
    let mut agents = Vec::new();
    // arm-a is slower: its drawings outlast a lease, so one interrupted by the kill is still
    // under way when a survivor takes the robot over, and must be adopted. At 3× real time
    // the three quarters of a 22 s portrait still to draw at the kill take 5.5 s, above the
    // 3 s takeover and the reconciling after it (at 10× a faster planner's drawings ended
    // just before it).
    for (name, speed) in [("arm-a", 3.0), ("arm-b", 40.0), ("arm-c", 40.0)] {
        agents.push(Agent::start(dir.path(), name, speed, None).await.unwrap());
    }
    let opts = ServiceOpts {
        robots: agents.iter().map(Agent::robot_flag).collect(),
        ..Default::default()
    };
    let mut svcs = Vec::new();
    for i in 0..3 {
        svcs.push(Some(
            Service::start_on(dir.path(), &format!("svc-{i}"), &db, &opts).await.unwrap(),
        ));
    }
    let svc = |i: usize, svcs: &[Option<Service>]| -> usize {
        // The first live instance at or after `i`.
        (0..3).map(|k| (i + k) % 3).find(|k| svcs[*k].is_some()).unwrap()
    };
    // The leases spread: each instance drives its fair part, one robot of the three.
    let start = Instant::now();
    loop {
        let mut each = Vec::new();
        for s in svcs.iter().flatten() {
            each.push(driven_here(s).await);
        }
        let held: usize = each.iter().sum();
        assert!(held <= 3, "a robot driven by two instances ({each:?} for 3 robots)");
        if each == [1, 1, 1] {
            break;
        }
        assert!(start.elapsed() < T, "robots not spread after {T:?}: {each:?}");
        tokio::time::sleep(Duration::from_millis(100)).await;
    }
    // An instance that does not drive a robot shows it as its driver last saw it.
    let start = Instant::now();
    'shared: loop {
        let (status, v) = svcs[0].as_ref().unwrap().get_json("/v1/robots").await.unwrap();
        assert_eq!(status, 200, "{v}");
        let robots = v["robots"].as_array().unwrap();
        assert_eq!(robots.len(), 3, "{v}");
        if robots.iter().all(|r| r["state"] == "idle" && r["healthy"] == true) {
            assert_eq!(robots.iter().filter(|r| r["driven_here"] == false).count(), 2, "{v}");
            break 'shared;
        }
        assert!(start.elapsed() < T, "robots driven elsewhere not shown: {v}");
        tokio::time::sleep(Duration::from_millis(100)).await;
    }

    let mut ids = Vec::new();
    for i in 0..JOBS {
        let s = svcs[i % 3].as_ref().unwrap();
        ids.push(s.submit(if i % 2 == 0 { FACE_JPG } else { FACE2_JPG }).await.unwrap());
    }
    // Any instance answers for any job: all three see the same queue.
    for s in svcs.iter().flatten() {
        let j = s.job(&ids[JOBS - 1]).await.unwrap();
        assert_eq!(j["id"], ids[JOBS - 1].as_str(), "{j}");
    }

    // Kill the instance that drives the most robots once some drawings are done.
    let start = Instant::now();
    while done_count(svcs[0].as_ref().unwrap(), &ids).await < 5 {
        assert!(start.elapsed() < T, "fewer than 5 jobs done after {T:?}");
        tokio::time::sleep(Duration::from_millis(200)).await;
    }
    // The victim is the instance driving arm-a, killed early in one of its drawings.
    let (victim, interrupted) = loop {
        let mut found = None;
        for (i, s) in svcs.iter().enumerate() {
            let s = s.as_ref().unwrap();
            let (_, v) = s.get_json("/v1/robots").await.unwrap();
            let robots = v["robots"].as_array().cloned().unwrap_or_default();
            if let Some(r) = robots
                .iter()
                .find(|r| r["id"] == "arm-a" && r["driven_here"] == true && r["state"] == "drawing")
            {
                let job = r["current_job"].as_str().unwrap_or_default().to_string();
                if let Ok(j) = s.job(&job).await {
                    let p = &j["progress"];
                    let (done, total) = (p["strokes_done"].as_i64(), p["strokes_total"].as_i64());
                    // At least one stroke drawn: the agent has the drawing under way (a kill
                    // while it still plans cancels it, and the job is rightly drawn again).
                    if let (Some(d), Some(t)) = (done, total)
                        && d >= 1
                        && d * 4 < t
                    {
                        found = Some((i, job));
                    }
                }
                break;
            }
        }
        if let Some(f) = found {
            break f;
        }
        assert!(start.elapsed() < T, "no instance drawing after {T:?}");
        tokio::time::sleep(Duration::from_millis(20)).await;
    };
    let mut killed = svcs[victim].take().unwrap();
    killed.proc.kill9().await;
    let killed_at = Instant::now();
    // The survivors take the dead instance's robots over once its leases expire.
    loop {
        let mut held = 0;
        for s in svcs.iter().flatten() {
            held += driven_here(s).await;
        }
        if held == 3 {
            break;
        }
        assert!(killed_at.elapsed() < T, "robots of the killed instance not taken over");
        tokio::time::sleep(Duration::from_millis(50)).await;
    }
    eprintln!(
        "takeover: the survivors drive all robots {:.2} s after the kill (lease 3 s)",
        killed_at.elapsed().as_secs_f64()
    );

    // Restart it (a new process on the same database) while the rest is still drawing.
    let watcher = svc(victim + 1, &svcs);
    let start = Instant::now();
    while done_count(svcs[watcher].as_ref().unwrap(), &ids).await < 20 {
        assert!(start.elapsed() < T, "fewer than 20 jobs done after {T:?}");
        tokio::time::sleep(Duration::from_millis(200)).await;
    }
    svcs[victim] = Some(
        Service::start_on(dir.path(), &format!("svc-{victim}-restarted"), &db, &opts)
            .await
            .unwrap(),
    );

    // Every job ends done, whichever instance is asked.
    let mut events = HashMap::new();
    for (i, id) in ids.iter().enumerate() {
        let s = svcs[i % 3].as_ref().unwrap();
        let j = s.wait_final(id, T).await.unwrap();
        assert_eq!(j["state"], "done", "{j}");
        let (status, drawing) = s.get_bytes(&format!("/v1/jobs/{id}/drawing.png")).await.unwrap();
        assert_eq!(status, 200, "drawing of {id} through {i}");
        assert!(drawing.starts_with(b"\x89PNG"));
        events.insert(id.clone(), s.events(id).await.unwrap());
    }

    // The restarted instance gets its part of the fleet back once the robots are idle: the
    // others let one go each round while they hold more than ceil(robots / instances).
    let start = Instant::now();
    loop {
        let mut each = Vec::new();
        for s in svcs.iter().flatten() {
            each.push(driven_here(s).await);
        }
        if each == [1, 1, 1] {
            break;
        }
        assert!(start.elapsed() < T, "robot leases not spread again after the restart: {each:?}");
        tokio::time::sleep(Duration::from_millis(200)).await;
    }

    // No plan drawn twice: on the agents, each job's drawing was started exactly once and
    // ended exactly once, done (an interrupted one would have been started again).
    let mut logged: HashMap<&str, HashMap<String, Vec<String>>> = HashMap::new();
    let whats = ["drawing started", "drawing done", "drawing aborted", "drawing failed"];
    for a in &agents {
        let log = std::fs::read_to_string(&a.proc.log).unwrap();
        for what in whats {
            for job in logged_drawings(&log, what) {
                logged.entry(what).or_default().entry(job).or_default().push(a.id.clone());
            }
        }
    }
    let of = |what: &str, id: &str| logged.get(what).and_then(|m| m.get(id)).cloned();
    for id in &ids {
        let started = of("drawing started", id);
        assert_eq!(started.as_ref().map(Vec::len), Some(1), "{id} started on {started:?}");
        let done = of("drawing done", id);
        assert_eq!(done, started, "{id} started on {started:?}, done on {done:?}");
        assert_eq!(of("drawing aborted", id), None, "{id} aborted: {started:?}");
        assert_eq!(of("drawing failed", id), None, "{id} failed: {started:?}");
    }
    for what in whats {
        let n = logged.get(what).map_or(0, HashMap::len);
        assert!(n <= JOBS, "{what}: drawings of jobs nobody uploaded: {:?}", logged.get(what));
    }
    // The drawing under way at the kill was carried on, not started again: a survivor adopted
    // it and kept the drawing.
    let adopted = events.values().filter(|ev| ev.iter().any(|e| e["kind"] == "adopted")).count();
    let ev = &events[&interrupted];
    let kinds: Vec<&str> = ev.iter().filter_map(|e| e["kind"].as_str()).collect();
    eprintln!("drawing at the kill: {interrupted} {kinds:?}; adopted drawings: {adopted}");
    assert_eq!(kinds.iter().filter(|k| **k == "dispatched").count(), 1, "{interrupted}: {ev:?}");
    assert!(!kinds.contains(&"requeued"), "{interrupted} went back to the queue: {ev:?}");
    assert!(kinds.contains(&"adopted"), "{interrupted} was not adopted: {ev:?}");

    // No robot driven by two instances at once: per robot, the drawings (dispatch to its end,
    // in the shared history) never overlap, and no job is dispatched while its last attempt
    // is open.
    let pool = sqlx::PgPool::connect(&db).await.unwrap();
    let rows: Vec<(String, i64, String, Option<String>, Option<String>)> = sqlx::query_as(
        "SELECT job_id, at, kind, robot_id, detail FROM events \
         WHERE kind IN ('dispatched', 'drawn', 'requeued', 'failed') ORDER BY id",
    )
    .fetch_all(&pool)
    .await
    .unwrap();
    let mut open: HashMap<String, (String, i64)> = HashMap::new();
    let mut spans: HashMap<String, Vec<(i64, i64, String)>> = HashMap::new();
    for (job, at, kind, robot, detail) in rows {
        if kind == "dispatched" {
            let before = open.insert(job.clone(), (robot.unwrap_or_default(), at));
            assert!(before.is_none(), "{job} dispatched twice concurrently: {:?}", events[&job]);
        } else if let Some((r, from)) = open.remove(&job) {
            // A drawing of the killed instance stays open in the history until a survivor
            // adopts it and records it drawn (the arm drew on meanwhile, so that is robot
            // time too); a requeue after a restart is no interval of the robot's time.
            if kind == "drawn" || detail.as_deref().is_none_or(|d| !d.contains("restart")) {
                spans.entry(r).or_default().push((from, at, job));
            }
        }
    }
    assert!(open.is_empty(), "drawings never closed: {open:?}");
    for (robot, mut s) in spans {
        s.sort();
        for w in s.windows(2) {
            let (a, b) = (&w[0].2, &w[1].2);
            assert!(
                w[1].0 >= w[0].1,
                "{robot} drew {a} and {b} at once: {w:?} {:?} {:?}",
                events[a],
                events[b]
            );
        }
    }
    for a in &agents {
        assert!(a.info().await.unwrap().current_job_id.is_empty());
    }
    drop(killed);
}
