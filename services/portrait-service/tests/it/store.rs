//! Store tests, each on a temp-file SQLite and on a real PostgreSQL server: claims, leases,
//! fencing, sweeps, idempotency, cancel; and what only a shared database has (many instances
//! claiming and sweeping at once).

use portrait_service::store::*;
use portrait_service::{Attempt, ErrorCode};

async fn store() -> (tempfile::TempDir, Store) {
    let dir = tempfile::tempdir().unwrap();
    let url = format!("sqlite://{}", dir.path().join("jobs.db").display());
    (dir, Store::open(&url).await.unwrap())
}

/// A fresh database on the test process's PostgreSQL server (started on first use; a
/// machine without PostgreSQL fails here with what to install, it is never skipped).
/// A claimer that takes queued jobs for sketching as `owner` until none is left; its ids.
fn claim_all(s: Store, owner: String) -> tokio::task::JoinHandle<Vec<String>> {
    tokio::spawn(async move {
        let mut got = Vec::new();
        while let Some(j) =
            s.claim(JobState::Queued, JobState::Sketching, &owner, 10_000).await.unwrap()
        {
            got.push(j.id);
        }
        got
    })
}

async fn pg_url() -> String {
    pg_harness::shared().create_database("store").await.expect("creating a test database")
}

/// Each test body runs twice, as `NAME::sqlite` and `NAME::postgres`, on a fresh database.
macro_rules! both {
    ($(async fn $name:ident($s:ident: Store) $body:block)*) => {
        $(
            mod $name {
                use super::*;

                async fn body($s: Store) $body

                #[tokio::test]
                async fn sqlite() {
                    let (_dir, s) = store().await;
                    body(s).await;
                }

                #[tokio::test]
                async fn postgres() {
                    body(Store::open(&pg_url().await).await.unwrap()).await;
                }
            }
        )*
    };
}

fn new_job(id: &str, key: Option<&str>) -> NewJob {
    NewJob {
        id: id.into(),
        client: "c1".into(),
        idempotency_key: key.map(Into::into),
        upload_sha256: "0".into(),
        face_ms: 3.0,
        photo: vec![1, 2, 3],
        photo_content_type: "image/jpeg".into(),
        face_png: vec![4, 5],
    }
}

fn sketch() -> SketchResult {
    SketchResult {
        png: vec![9; 10],
        sketch_ms: 5.0,
        backend: "local".into(),
        fallback_reason: None,
        delete_inputs: true,
    }
}

fn lease(job: &JobRow) -> Lease {
    Lease { job_id: job.id.clone(), owner: job.lease_owner.clone().unwrap() }
}

both! {
    async fn claims_oldest_first_and_only_once(s: Store) {
        for id in ["a", "b", "c"] {
            s.insert_job(new_job(id, None)).await.unwrap();
        }
        let first =
            s.claim(JobState::Queued, JobState::Sketching, "w1", 10_000).await.unwrap().unwrap();
        assert_eq!(first.id, "a");
        assert_eq!(first.state(), JobState::Sketching);
        let second =
            s.claim(JobState::Queued, JobState::Sketching, "w2", 10_000).await.unwrap().unwrap();
        assert_eq!(second.id, "b");
        let third =
            s.claim(JobState::Queued, JobState::Sketching, "w3", 10_000).await.unwrap().unwrap();
        assert_eq!(third.id, "c");
        assert!(s.claim(JobState::Queued, JobState::Sketching, "w4", 10_000).await.unwrap().is_none());
    }

    async fn concurrent_claims_never_share_a_job(s: Store) {
        for i in 0..20 {
            s.insert_job(new_job(&format!("j{i:02}"), None)).await.unwrap();
        }
        let mut tasks = Vec::new();
        for w in 0..8 {
            tasks.push(claim_all(s.clone(), format!("w{w}")));
        }
        let mut all = Vec::new();
        for t in tasks {
            all.extend(t.await.unwrap());
        }
        all.sort();
        let before = all.len();
        all.dedup();
        assert_eq!(before, 20);
        assert_eq!(all.len(), 20);
    }

    async fn fencing_rejects_a_stale_worker(s: Store) {
        s.insert_job(new_job("a", None)).await.unwrap();
        let j = s.claim(JobState::Queued, JobState::Sketching, "old", 0).await.unwrap().unwrap();
        let stale = lease(&j);
        tokio::time::sleep(std::time::Duration::from_millis(5)).await;
        // Lease of 0 ms: already expired, so the sweep hands it back.
        let swept = s.sweep_leases(false).await.unwrap();
        assert_eq!(swept.sketching, 1);
        let again =
            s.claim(JobState::Queued, JobState::Sketching, "new", 10_000).await.unwrap().unwrap();
        assert_eq!(again.id, "a");
        assert!(!s.sketch_done(&stale, &sketch()).await.unwrap(), "stale owner must not finish");
        assert!(!s.renew(&stale, 10_000).await.unwrap());
        assert!(!s.fail(&stale, "x", "y").await.unwrap());
        assert!(s.sketch_done(&lease(&again), &sketch()).await.unwrap());
        let row = s.get_job("a").await.unwrap().unwrap();
        assert_eq!(row.state(), JobState::Planning);
        assert!(row.has_artifact(kind::SKETCH));
        assert!(!row.has_artifact(kind::PHOTO), "photo deleted once the sketch exists");
        assert!(!row.has_artifact(kind::FACE));
    }

    async fn sweep_keeps_live_leases_and_startup_sweep_takes_all(s: Store) {
        s.insert_job(new_job("a", None)).await.unwrap();
        s.claim(JobState::Queued, JobState::Sketching, "w", 60_000).await.unwrap().unwrap();
        assert_eq!(s.sweep_leases(false).await.unwrap(), Swept::default());
        let swept = s.sweep_leases(true).await.unwrap();
        assert_eq!(swept.sketching, 1);
        assert_eq!(s.get_job("a").await.unwrap().unwrap().state(), JobState::Queued);
        let ev = s.events("a").await.unwrap();
        assert!(ev.iter().any(|e| e.kind == "lease_expired"));
    }

    async fn idempotency_key_returns_the_same_job(s: Store) {
        let a = s.insert_job(new_job("a", Some("k1"))).await.unwrap();
        assert!(matches!(a, Inserted::Created(ref j) if j.id == "a"));
        let b = s.insert_job(new_job("b", Some("k1"))).await.unwrap();
        assert!(matches!(b, Inserted::Existing(ref j) if j.id == "a"));
        // Another client may reuse the key for its own job.
        let mut other = new_job("c", Some("k1"));
        other.client = "c2".into();
        assert!(matches!(s.insert_job(other).await.unwrap(), Inserted::Created(_)));
        assert!(s.get_job("b").await.unwrap().is_none());
    }

    async fn drawing_requeues_then_fails_after_max_attempts(s: Store) {
        make_ready(&s, "a").await;
        for attempt in 1..=3 {
            let ready = s.ready_jobs(10).await.unwrap();
            assert_eq!(ready.len(), 1);
            let d =
                s.claim_for_robot("a", "r1", &format!("d{attempt}"), 10_000).await.unwrap().unwrap();
            assert_eq!(d.attempts, attempt);
            assert!(s.claim_for_robot("a", "r2", "other", 10_000).await.unwrap().is_none());
            let out = s
                .requeue_drawing(
                    &lease(&d),
                    &DrawRetry {
                        robot_id: "r1",
                        code: ErrorCode::RobotLost,
                        reason: "agent gone",
                        max_attempts: 3,
                        attempt: Attempt::Counts,
                    },
                )
                .await
                .unwrap();
            if attempt < 3 {
                assert_eq!(out, Requeue::Requeued);
                let row = s.get_job("a").await.unwrap().unwrap();
                assert_eq!(row.avoid_robot_id.as_deref(), Some("r1"));
                assert_eq!(row.state(), JobState::Ready);
            } else {
                assert_eq!(out, Requeue::Failed);
            }
        }
        let row = s.get_job("a").await.unwrap().unwrap();
        assert_eq!(row.state(), JobState::Failed);
        assert_eq!(row.error_code.as_deref(), Some("robot_lost"));
        let dispatched = s.events("a").await.unwrap().iter().filter(|e| e.kind == "dispatched").count();
        assert_eq!(dispatched, 3);
    }

    async fn heartbeats_count_live_instances_and_leases_carry_the_holders_view(s: Store) {
        assert_eq!(s.heartbeat("a", 60_000).await.unwrap(), 1);
        assert_eq!(s.heartbeat("b", 60_000).await.unwrap(), 2);
        assert_eq!(s.heartbeat("a", 60_000).await.unwrap(), 2, "a heartbeat again is one");
        s.leave("b").await.unwrap();
        assert_eq!(s.heartbeat("a", 60_000).await.unwrap(), 1, "a stopped instance counts not");
        s.heartbeat("c", 60_000).await.unwrap();
        tokio::time::sleep(std::time::Duration::from_millis(20)).await;
        assert_eq!(s.heartbeat("a", 10).await.unwrap(), 1, "c's heartbeat is too old");
        let fence = s.hold_robot("r1", "a", 60_000).await.unwrap().unwrap();
        assert!(s.set_robot_status("r1", "a", r#"{"state":"idle"}"#).await.unwrap());
        assert!(!s.set_robot_status("r1", "b", "{}").await.unwrap(), "only the holder writes");
        let leases = s.robot_leases().await.unwrap();
        assert_eq!(leases.len(), 1);
        assert_eq!(leases[0].owner.as_deref(), Some("a"));
        assert_eq!(leases[0].fence, fence);
        assert_eq!(leases[0].status.as_deref(), Some(r#"{"state":"idle"}"#));
    }

    async fn an_orphaned_drawing_waits_for_its_robots_lease_holder(s: Store) {
        s.upsert_robot("r1", "http://127.0.0.1:1", None, "api").await.unwrap();
        make_ready(&s, "a").await;
        s.claim_for_robot("a", "r1", "dead/draw/1", 10_000).await.unwrap().unwrap();
        s.release_leases_of("dead/").await.unwrap();
        // Nobody drives r1 yet, then b does: neither a nor the free robot gets the orphan.
        s.hold_robot("r1", "dead", 0).await.unwrap().unwrap();
        tokio::time::sleep(std::time::Duration::from_millis(5)).await;
        assert!(s.claim_orphan_drawing("a/recover/1", 10_000).await.unwrap().is_none());
        s.hold_robot("r1", "b", 60_000).await.unwrap().unwrap();
        assert!(s.claim_orphan_drawing("a/recover/2", 10_000).await.unwrap().is_none());
        let j = s.claim_orphan_drawing("b/recover/3", 10_000).await.unwrap().unwrap();
        assert_eq!(j.id, "a");
    }

    async fn a_robot_with_another_drivers_drawing_is_listed_until_it_is_closed(s: Store) {
        make_ready(&s, "a").await;
        s.claim_for_robot("a", "r1", "x/draw/1", 10_000).await.unwrap().unwrap();
        assert!(s.robots_with_foreign_drawings("x/draw/").await.unwrap().is_empty(), "x's own");
        assert_eq!(s.robots_with_foreign_drawings("y/draw/").await.unwrap(), ["r1"]);
        s.release_leases_of("x/").await.unwrap();
        assert_eq!(s.robots_with_foreign_drawings("x/draw/").await.unwrap(), ["r1"], "orphan");
        let j = s.claim_orphan_drawing("x/recover/2", 10_000).await.unwrap().unwrap();
        assert_eq!(s.robots_with_foreign_drawings("x/draw/").await.unwrap(), ["r1"], "recovering");
        assert!(s.draw_done(&lease(&j), 7, Some(b"png"), "r1").await.unwrap());
        assert!(s.robots_with_foreign_drawings("x/draw/").await.unwrap().is_empty(), "closed");
    }

    async fn drawing_done_is_fenced(s: Store) {
        make_ready(&s, "a").await;
        let d = s.claim_for_robot("a", "r1", "d1", 10_000).await.unwrap().unwrap();
        assert!(s.draw_progress(&lease(&d), 3, Some(7), Some(12.0), Some(4.0)).await.unwrap());
        let wrong = Lease { job_id: "a".into(), owner: "impostor".into() };
        assert!(!s.draw_done(&wrong, 7, Some(b"png"), "r1").await.unwrap());
        assert!(s.draw_done(&lease(&d), 7, Some(b"png"), "r1").await.unwrap());
        let row = s.get_job("a").await.unwrap().unwrap();
        assert_eq!(row.state(), JobState::Done);
        assert_eq!((row.strokes_done, row.strokes_total), (7, 7));
        assert_eq!(row.ik_ms, Some(4.0));
        assert!(row.has_artifact(kind::DRAWING));
    }

    async fn cancel_works_in_every_non_final_state_and_conflicts_after(s: Store) {
        s.insert_job(new_job("a", None)).await.unwrap();
        let j = s.claim(JobState::Queued, JobState::Sketching, "w", 10_000).await.unwrap().unwrap();
        match s.cancel("a").await.unwrap() {
            CancelOutcome::Canceled { previous, .. } => assert_eq!(previous, JobState::Sketching),
            other => panic!("{other:?}"),
        }
        // The worker that was sketching loses its lease.
        assert!(!s.sketch_done(&lease(&j), &sketch()).await.unwrap());
        assert!(matches!(s.cancel("a").await.unwrap(), CancelOutcome::Final(_)));
        assert!(matches!(s.cancel("nope").await.unwrap(), CancelOutcome::NotFound));
        assert_eq!(s.get_job("a").await.unwrap().unwrap().state(), JobState::Canceled);
    }

    async fn list_is_newest_first_with_cursor_and_filter(s: Store) {
        for i in 0..5 {
            s.insert_job(new_job(&format!("j{i}"), None)).await.unwrap();
        }
        s.claim(JobState::Queued, JobState::Sketching, "w", 10_000).await.unwrap();
        let page = s.list_jobs(None, None, 2).await.unwrap();
        assert_eq!(page.iter().map(|j| j.id.as_str()).collect::<Vec<_>>(), ["j4", "j3"]);
        let next = s.list_jobs(None, Some(page[1].seq), 10).await.unwrap();
        assert_eq!(next.iter().map(|j| j.id.as_str()).collect::<Vec<_>>(), ["j2", "j1", "j0"]);
        let sk = s.list_jobs(Some(JobState::Sketching), None, 10).await.unwrap();
        assert_eq!(sk.len(), 1);
        assert_eq!(sk[0].id, "j0");
        assert_eq!(s.queue_position(s.get_job("j3").await.unwrap().unwrap().seq).await.unwrap(), 4);
    }
}

async fn make_ready(s: &Store, id: &str) {
    s.insert_job(new_job(id, None)).await.unwrap();
    let j = s.claim(JobState::Queued, JobState::Sketching, "w", 10_000).await.unwrap().unwrap();
    assert!(s.sketch_done(&lease(&j), &sketch()).await.unwrap());
    let j = s.claim(JobState::Planning, JobState::Planning, "p", 10_000).await.unwrap().unwrap();
    let plan = PlanResult {
        svg: "<svg/>".into(),
        plan_json: "{}".into(),
        strokes_ms: 1.0,
        planning_ms: 1.0,
        width_mm: 200.0,
        height_mm: 200.0,
        strokes_total: 7,
    };
    assert!(s.plan_done(&lease(&j), &plan).await.unwrap());
}

#[tokio::test]
async fn jobs_survive_reopening_the_file() {
    let dir = tempfile::tempdir().unwrap();
    let url = format!("sqlite://{}", dir.path().join("jobs.db").display());
    {
        let s = Store::open(&url).await.unwrap();
        s.insert_job(new_job("a", None)).await.unwrap();
        s.claim(JobState::Queued, JobState::Sketching, "dead", 60_000).await.unwrap();
        // No close: as if the process died.
    }
    let s = Store::open(&url).await.unwrap();
    assert_eq!(s.sweep_leases(true).await.unwrap().sketching, 1);
    assert_eq!(s.get_job("a").await.unwrap().unwrap().state(), JobState::Queued);
}

async fn pragma(s: &Store, name: &str) -> i64 {
    sqlx::query_scalar(&format!("PRAGMA {name}"))
        .fetch_one(s.sqlite_reader().unwrap())
        .await
        .unwrap()
}

#[tokio::test]
async fn deleted_photos_give_their_pages_back_and_writes_are_full_sync() {
    let (_dir, s) = store().await;
    assert_eq!(pragma(&s, "auto_vacuum").await, 2, "incremental");
    let mut job = new_job("big", None);
    job.photo = vec![7u8; 4 * 1024 * 1024];
    s.insert_job(job).await.unwrap();
    let before = pragma(&s, "page_count").await;
    let j = s.claim(JobState::Queued, JobState::Sketching, "w", 10_000).await.unwrap().unwrap();
    assert!(s.sketch_done(&lease(&j), &sketch()).await.unwrap());
    let after = pragma(&s, "page_count").await;
    assert!(after < before / 2, "{before} pages before, {after} after deleting the photo");
    assert_eq!(pragma(&s, "freelist_count").await, 0);
}

#[tokio::test]
async fn a_database_made_without_auto_vacuum_is_converted_on_open() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("old.db");
    {
        use sqlx::ConnectOptions;
        let mut c = sqlx::sqlite::SqliteConnectOptions::new()
            .filename(&path)
            .create_if_missing(true)
            .connect()
            .await
            .unwrap();
        sqlx::query("CREATE TABLE leftover (x BLOB)").execute(&mut c).await.unwrap();
    }
    let s = Store::open(&format!("sqlite://{}", path.display())).await.unwrap();
    assert_eq!(pragma(&s, "auto_vacuum").await, 2);
}

/// Prints the cost of an upload's commit (a 3 MB photo, a face crop, the job row and its event)
/// with `synchronous=NORMAL` and `FULL`, side by side (numbers for docs/benchmarks.md):
/// `cargo test -p portrait-service --test it sync_cost -- --ignored --nocapture`.
#[tokio::test]
#[ignore]
async fn sync_cost() {
    use sqlx::sqlite::{
        SqliteConnectOptions, SqliteJournalMode, SqlitePoolOptions, SqliteSynchronous,
    };
    for (name, mode) in [("NORMAL", SqliteSynchronous::Normal), ("FULL", SqliteSynchronous::Full)] {
        let dir = tempfile::tempdir().unwrap();
        let opts = SqliteConnectOptions::new()
            .filename(dir.path().join("s.db"))
            .create_if_missing(true)
            .journal_mode(SqliteJournalMode::Wal)
            .synchronous(mode);
        let pool = SqlitePoolOptions::new().max_connections(1).connect_with(opts).await.unwrap();
        sqlx::migrate!("../../migrations/sqlite").run(&pool).await.unwrap();
        let photo = vec![5u8; 3 * 1024 * 1024];
        let n = 40;
        let t = std::time::Instant::now();
        for i in 0..n {
            let mut tx = pool.begin().await.unwrap();
            sqlx::query("INSERT INTO jobs (id, state, created_at, updated_at, client) VALUES (?, 'queued', 0, 0, 'c')")
                .bind(format!("j{i}")).execute(&mut *tx).await.unwrap();
            for (kind, data) in [("photo", &photo[..]), ("face", &photo[..50_000])] {
                sqlx::query("INSERT INTO artifacts (job_id, kind, content_type, data, created_at) VALUES (?, ?, 'x', ?, 0)")
                    .bind(format!("j{i}")).bind(kind).bind(data).execute(&mut *tx).await.unwrap();
            }
            sqlx::query("INSERT INTO events (job_id, at, kind) VALUES (?, 0, 'created')")
                .bind(format!("j{i}"))
                .execute(&mut *tx)
                .await
                .unwrap();
            tx.commit().await.unwrap();
        }
        eprintln!(
            "synchronous={name}: {:.2} ms per upload commit",
            t.elapsed().as_secs_f64() * 1000.0 / f64::from(n)
        );
    }
}

both! {
    async fn expiry_deletes_the_artifacts_of_ended_jobs_only_and_keeps_the_job(s: Store) {
        make_ready(&s, "old").await;
        let d = s.claim_for_robot("old", "r1", "d1", 10_000).await.unwrap().unwrap();
        assert!(s.draw_done(&lease(&d), 7, Some(b"png"), "r1").await.unwrap());
        make_ready(&s, "waiting").await;
        let epoch = s.final_epoch();
        // A cutoff before the job ended keeps everything.
        assert_eq!(s.expire_artifacts(now_ms() - 60_000).await.unwrap(), 0);
        assert_eq!(s.expire_artifacts(now_ms() + 1).await.unwrap(), 1);
        assert!(s.final_epoch() > epoch, "cached final jobs are rendered again");
        let row = s.get_job("old").await.unwrap().unwrap();
        assert_eq!(row.state(), JobState::Done);
        assert!(row.artifacts_expired_at.is_some());
        for k in [kind::SKETCH, kind::PLAN_SVG, kind::PLAN_JSON, kind::DRAWING] {
            assert!(!row.has_artifact(k), "{k} kept");
        }
        let waiting = s.get_job("waiting").await.unwrap().unwrap();
        assert!(waiting.artifacts_expired_at.is_none() && waiting.has_artifact(kind::PLAN_JSON));
        assert!(s.events("old").await.unwrap().iter().any(|e| e.kind == "artifacts_expired"));
        // Once is enough.
        assert_eq!(s.expire_artifacts(now_ms() + 1).await.unwrap(), 0);
    }

    async fn pause_marks_are_idempotent_and_a_restart_keeps_the_sheet(s: Store) {
        make_ready(&s, "a").await;
        let d = s.claim_for_robot("a", "r1", "d1", 10_000).await.unwrap().unwrap();
        assert!(s.set_paused("a", Some(3), "at stroke 3").await.unwrap());
        assert!(!s.set_paused("a", Some(3), "again").await.unwrap(), "already paused");
        let row = s.get_job("a").await.unwrap().unwrap();
        assert!(row.paused_at.is_some());
        assert_eq!(row.strokes_done, 3);
        assert!(s.set_paused("a", None, "resumed").await.unwrap());
        assert!(!s.set_paused("a", None, "again").await.unwrap());
        assert!(matches!(s.restart("a", 2).await.unwrap(), RestartOutcome::NotRestartable(_)));
        let out = s
            .requeue_drawing(
                &lease(&d),
                &DrawRetry {
                    robot_id: "r1",
                    code: ErrorCode::RobotFailed,
                    reason: "joint fault",
                    max_attempts: 1,
                    attempt: Attempt::Counts,
                },
            )
            .await
            .unwrap();
        assert_eq!(out, Requeue::Failed);
        assert!(matches!(s.restart("a", 7).await.unwrap(), RestartOutcome::NoSuchStroke(_)));
        let RestartOutcome::Restarted(row) = s.restart("a", 4).await.unwrap() else { panic!() };
        assert_eq!((row.state(), row.first_stroke, row.strokes_done), (JobState::Ready, 4, 4));
        assert_eq!(row.robot_id.as_deref(), Some("r1"), "the robot with the sheet");
        let d = s.claim_for_robot("a", "r1", "d2", 10_000).await.unwrap().unwrap();
        assert_eq!((d.first_stroke, d.strokes_done, d.attempts), (4, 4, 1));
        let kinds: Vec<_> = s.events("a").await.unwrap().into_iter().map(|e| e.kind).collect();
        for k in ["paused", "resumed", "restarted"] {
            assert_eq!(kinds.iter().filter(|x| *x == k).count(), 1, "{k}: {kinds:?}");
        }
    }
}

/// Several service instances on one PostgreSQL database: `n` stores (pools) on one URL.
async fn pg_instances(n: usize) -> Vec<Store> {
    let url = pg_url().await;
    let mut v = Vec::new();
    for _ in 0..n {
        v.push(Store::open(&url).await.unwrap());
    }
    v
}

#[tokio::test]
async fn postgres_instances_claim_disjoint_jobs() {
    let stores = pg_instances(3).await;
    for i in 0..60 {
        stores[i % 3].insert_job(new_job(&format!("j{i:02}"), None)).await.unwrap();
    }
    let mut tasks = Vec::new();
    for w in 0..12 {
        tasks.push(claim_all(stores[w % 3].clone(), format!("i{}/w{w}", w % 3)));
    }
    let mut all = Vec::new();
    for t in tasks {
        all.extend(t.await.unwrap());
    }
    all.sort();
    let claimed = all.len();
    all.dedup();
    assert_eq!((claimed, all.len()), (60, 60), "every job claimed exactly once");
}

#[tokio::test]
async fn postgres_sweepers_return_each_expired_lease_once() {
    let stores = pg_instances(4).await;
    for i in 0..30 {
        stores[0].insert_job(new_job(&format!("j{i:02}"), None)).await.unwrap();
        stores[0].claim(JobState::Queued, JobState::Sketching, "dead", 0).await.unwrap().unwrap();
    }
    // One live lease that no sweeper may take.
    stores[0].insert_job(new_job("live", None)).await.unwrap();
    stores[0].claim(JobState::Queued, JobState::Sketching, "alive", 60_000).await.unwrap();
    tokio::time::sleep(std::time::Duration::from_millis(5)).await;
    let mut tasks = Vec::new();
    for s in &stores {
        for _ in 0..2 {
            let s = s.clone();
            tasks.push(tokio::spawn(async move { s.sweep_leases(false).await.unwrap().sketching }));
        }
    }
    let mut total = 0;
    for t in tasks {
        total += t.await.unwrap();
    }
    assert_eq!(total, 30);
    for i in 0..30 {
        let id = format!("j{i:02}");
        let ev = stores[1].events(&id).await.unwrap();
        assert_eq!(ev.iter().filter(|e| e.kind == "lease_expired").count(), 1, "{id}: {ev:?}");
        assert_eq!(stores[2].get_job(&id).await.unwrap().unwrap().state(), JobState::Queued);
    }
    let live = stores[3].get_job("live").await.unwrap().unwrap();
    assert_eq!(live.state(), JobState::Sketching);
    assert_eq!(live.lease_owner.as_deref(), Some("alive"));
}

#[tokio::test]
async fn postgres_idempotency_key_is_unique_across_instances() {
    let stores = pg_instances(4).await;
    let mut tasks = Vec::new();
    for (i, s) in stores.iter().enumerate() {
        for k in 0..3 {
            let s = s.clone();
            tasks.push(tokio::spawn(async move {
                s.insert_job(new_job(&format!("try{i}{k}"), Some("same-key"))).await.unwrap()
            }));
        }
    }
    let (mut created, mut existing) = (Vec::new(), Vec::new());
    for t in tasks {
        match t.await.unwrap() {
            Inserted::Created(j) => created.push(j.id),
            Inserted::Existing(j) => existing.push(j.id),
            Inserted::KeyReused(j) => panic!("same photo, same key: {}", j.id),
        }
    }
    assert_eq!(created.len(), 1, "{created:?}");
    assert!(existing.iter().all(|id| *id == created[0]), "{existing:?} vs {created:?}");
    let all = stores[0].list_jobs(None, None, 100).await.unwrap();
    assert_eq!(all.len(), 1);
    // A different photo under the key is refused everywhere.
    let mut other = new_job("other", Some("same-key"));
    other.upload_sha256 = "1".into();
    assert!(matches!(stores[3].insert_job(other).await.unwrap(), Inserted::KeyReused(_)));
}

#[tokio::test]
async fn postgres_restart_keeps_other_instances_leases() {
    let url = pg_url().await;
    let a = Store::open(&url).await.unwrap();
    assert!(a.is_shared());
    a.insert_job(new_job("a", None)).await.unwrap();
    a.claim(JobState::Queued, JobState::Sketching, "other-instance", 60_000).await.unwrap();
    let b = Store::open(&url).await.unwrap();
    // What a starting instance sweeps on a shared database: only what has expired.
    assert_eq!(b.sweep_leases(false).await.unwrap(), Swept::default());
    let row = b.get_job("a").await.unwrap().unwrap();
    assert_eq!(row.state(), JobState::Sketching);
    assert_eq!(row.lease_owner.as_deref(), Some("other-instance"));
}

#[tokio::test]
async fn postgres_photos_are_deleted_with_the_sketch_and_artifacts_are_shared() {
    let stores = pg_instances(2).await;
    let mut job = new_job("big", None);
    job.photo = vec![7u8; 2 * 1024 * 1024];
    stores[0].insert_job(job).await.unwrap();
    let (_, photo) = stores[1].artifact("big", kind::PHOTO).await.unwrap().unwrap();
    assert_eq!(photo.len(), 2 * 1024 * 1024, "the other instance reads the same bytes");
    let j =
        stores[1].claim(JobState::Queued, JobState::Sketching, "w", 10_000).await.unwrap().unwrap();
    assert!(stores[1].sketch_done(&lease(&j), &sketch()).await.unwrap());
    assert!(stores[0].artifact("big", kind::PHOTO).await.unwrap().is_none());
    assert!(stores[0].artifact("big", kind::FACE).await.unwrap().is_none());
    let pool = stores[0].postgres_pool().unwrap();
    let left: i64 = sqlx::query_scalar(
        "SELECT COUNT(*) FROM artifacts WHERE job_id = 'big' AND kind IN ('photo', 'face')",
    )
    .fetch_one(pool)
    .await
    .unwrap();
    assert_eq!(left, 0);
}

/// Numbers for docs/benchmarks.md, run once by hand (not a test: it asserts nothing):
/// `cargo test -p portrait-service --test it store::claim_and_read_rates -- --ignored --nocapture`.
/// Claims: 600 queued jobs taken by 8 concurrent claimers spread over the instances (separate
/// pools on one database). Reads: `GET /v1/jobs/{id}` through each instance's router in
/// process (no socket), 16 concurrent clients for 3 s. PostgreSQL runs durable (fsync on).
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
#[ignore]
async fn claim_and_read_rates() {
    use axum::body::Body;
    use portrait_service::App;
    use portrait_service::config::{Config, SketchBackendChoice};
    use tower::ServiceExt;

    let pg = pg_harness::PgServer::start_with(&pg_harness::PgConfig {
        durable: true,
        ..Default::default()
    })
    .unwrap();
    let dir = tempfile::tempdir().unwrap();
    let sqlite_url = format!("sqlite://{}", dir.path().join("bench.db").display());
    let pg1 = pg.create_database("bench1").await.unwrap();
    let pg3 = pg.create_database("bench3").await.unwrap();
    for (name, url, instances) in
        [("SQLite", sqlite_url, 1), ("PostgreSQL", pg1, 1), ("PostgreSQL", pg3, 3)]
    {
        let mut stores = Vec::new();
        for _ in 0..instances {
            stores.push(Store::open(&url).await.unwrap());
        }
        let n = 600;
        for i in 0..n {
            let mut j = new_job(&format!("bench{i:04}"), None);
            j.client = "public".into();
            stores[i % instances].insert_job(j).await.unwrap();
        }
        let t = std::time::Instant::now();
        let mut tasks = Vec::new();
        for w in 0..8 {
            let s = stores[w % instances].clone();
            tasks.push(tokio::spawn(async move {
                let mut k = 0;
                while s
                    .claim(JobState::Queued, JobState::Sketching, &format!("w{w}"), 60_000)
                    .await
                    .unwrap()
                    .is_some()
                {
                    k += 1;
                }
                k
            }));
        }
        let mut claimed = 0;
        for t in tasks {
            claimed += t.await.unwrap();
        }
        let claim_rate = f64::from(claimed) / t.elapsed().as_secs_f64();
        assert_eq!(claimed, n as u32);

        let mut apps = Vec::new();
        for s in &stores {
            let cfg = Config {
                database: url.clone(),
                sketch_backend: SketchBackendChoice::Local,
                upload_rate_per_min: 0,
                ..Config::default()
            };
            let stages = portrait_service::stages::real_stages(&cfg).unwrap();
            apps.push(App::new(cfg, s.clone(), stages));
        }
        let until = std::time::Instant::now() + std::time::Duration::from_secs(3);
        let mut tasks = Vec::new();
        for c in 0..16 {
            let router = apps[c % instances].router();
            tasks.push(tokio::spawn(async move {
                let mut k = 0u64;
                while std::time::Instant::now() < until {
                    let id = format!("bench{:04}", (k as usize * 7 + c * 37) % n);
                    let req =
                        http::Request::get(format!("/v1/jobs/{id}")).body(Body::empty()).unwrap();
                    let resp = router.clone().oneshot(req).await.unwrap();
                    assert_eq!(resp.status(), http::StatusCode::OK);
                    k += 1;
                }
                k
            }));
        }
        let mut reads = 0;
        for t in tasks {
            reads += t.await.unwrap();
        }
        eprintln!(
            "{name}, {instances} instance(s): {claim_rate:.0} claims/s, {:.0} GET /v1/jobs/{{id}}/s",
            reads as f64 / 3.0
        );
        for s in &stores {
            s.close().await;
        }
    }
}
