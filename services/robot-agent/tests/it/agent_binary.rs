//! The real `robot-agent` binary: `serve` on port 0 announces its port, draws over gRPC, stops
//! a drawing in a controlled way on SIGTERM, refuses a motorcortex driver it cannot connect
//! (no config, refused login) with one line; `probe` against the mock; `plan` errors.

use std::io::{BufRead as _, BufReader};
use std::process::{Child, Command, Stdio};
use std::time::Duration;

use crate::support::*;
use painter_proto::v1 as pb;
use painter_proto::v1::draw_event::Event;
use tokio_stream::StreamExt as _;

const BIN: &str = env!("CARGO_BIN_EXE_robot-agent");

struct Agent {
    child: Child,
    url: String,
}

impl Drop for Agent {
    fn drop(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

/// Starts `robot-agent serve --listen 127.0.0.1:0 ARGS` and reads the one stdout line.
fn serve(args: &[&str]) -> Agent {
    let mut child = Command::new(BIN)
        .arg("serve")
        .args(["--listen", "127.0.0.1:0", "--watchdog-ms", "1000"])
        .args(args)
        .env_remove("AGENT_TOKEN")
        .env("RUST_LOG", "warn")
        .stdout(Stdio::piped())
        .stderr(Stdio::inherit())
        .spawn()
        .expect("robot-agent starts");
    let mut line = String::new();
    BufReader::new(child.stdout.take().unwrap()).read_line(&mut line).expect("reads stdout");
    let addr = line
        .trim()
        .strip_prefix("listening on ")
        .unwrap_or_else(|| panic!("unexpected first line {line:?}"));
    assert!(addr.starts_with("127.0.0.1:") && !addr.ends_with(":0"), "{addr}");
    Agent { child, url: format!("http://{addr}") }
}

fn sigterm(child: &Child) {
    let ok =
        Command::new("kill").args(["-TERM", &child.id().to_string()]).status().unwrap().success();
    assert!(ok);
}

fn wait_exit(child: &mut Child) -> std::process::ExitStatus {
    for _ in 0..200 {
        if let Some(s) = child.try_wait().unwrap() {
            return s;
        }
        std::thread::sleep(Duration::from_millis(50));
    }
    panic!("robot-agent did not exit");
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn the_binary_draws_a_plan_end_to_end_with_a_token() {
    let agent = serve(&["--sim-speed", "50", "--token", "t0ken", "--robot-id", "bin-arm"]);
    let mut anon = client(&agent.url, None).await;
    assert_eq!(
        anon.info(pb::InfoRequest::default()).await.unwrap_err().code(),
        tonic::Code::Unauthenticated
    );
    let mut c = client(&agent.url, Some("t0ken")).await;
    let info = c.info(pb::InfoRequest::default()).await.unwrap().into_inner();
    assert_eq!(info.robot_id, "bin-arm");
    assert_eq!(info.driver, "sim");
    let strokes = small_strokes();
    let events = collect(c.draw(draw_request("bin-1", &strokes)).await.unwrap().into_inner()).await;
    assert_eq!(event_name(&events[0]), "planned");
    let Some(Event::Done(d)) = &events.last().unwrap().event else { panic!("{events:?}") };
    assert_eq!(d.strokes_done, strokes.len() as u32);
    let png =
        c.get_drawing(pb::GetDrawingRequest { job_id: "bin-1".into() }).await.unwrap().into_inner();
    assert!(png.complete);
    let img = Drawing::decode(&png.png, 210.0);
    for p in along(&strokes[0], 3.0) {
        assert!(img.inked_near(p, 1.0), "{p:?}");
    }
    assert!(!img.inked_near([105.0, 150.0], 2.0));
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn sigterm_stops_the_drawing_then_exits_cleanly() {
    let mut agent = serve(&["--sim-speed", "5"]);
    let mut c = client(&agent.url, None).await;
    let mut stream =
        c.draw(draw_request("term", &many_lines(6, 120.0))).await.unwrap().into_inner();
    loop {
        let ev = stream.next().await.unwrap().unwrap();
        if matches!(ev.event, Some(Event::StrokeStarted(_))) {
            break;
        }
    }
    sigterm(&agent.child);
    let rest = collect(stream).await;
    let Some(Event::Aborted(a)) = &rest.last().unwrap().event else { panic!("{rest:?}") };
    assert!(a.reason.contains("shutting down"), "{a:?}");
    assert!(a.strokes_done < 6);
    let status = wait_exit(&mut agent.child);
    assert!(status.success(), "{status:?}");
}

#[test]
fn the_motorcortex_driver_without_a_config_is_refused_at_start() {
    let out = Command::new(BIN)
        .args(["serve", "--listen", "127.0.0.1:0", "--driver", "motorcortex"])
        .env_remove("AGENT_CONFIG")
        .env("RUST_LOG", "off")
        .output()
        .unwrap();
    assert!(!out.status.success());
    assert!(out.stdout.is_empty(), "no `listening` line for an agent that cannot draw");
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains("needs --config"), "{err}");
    assert_eq!(err.lines().count(), 1, "one clear error line: {err}");
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn serve_with_a_refused_login_exits_with_one_clear_line_and_probe_reports() {
    let mock =
        motorcortex_mock::MockHandle::start(motorcortex_mock::MockConfig::default()).await.unwrap();
    let dir = tempfile::tempdir().unwrap();
    let bad = mcx_config(dir.path(), &mock.url(), "not-the-password");
    let out = tokio::process::Command::new(BIN)
        .args(["serve", "--listen", "127.0.0.1:0", "--driver", "motorcortex", "--config"])
        .arg(&bad)
        .env("RUST_LOG", "off")
        .output()
        .await
        .unwrap();
    assert!(!out.status.success());
    assert!(out.stdout.is_empty(), "never serves (and never falls back to the sim)");
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains("refused the login"), "{err}");
    assert!(!err.contains("not-the-password"), "{err}");
    assert_eq!(err.lines().count(), 1, "{err}");

    let out = tokio::process::Command::new(BIN)
        .args(["probe", "--config"])
        .arg(&bad)
        .env("RUST_LOG", "off")
        .output()
        .await
        .unwrap();
    assert!(!out.status.success());
    assert!(String::from_utf8_lossy(&out.stdout).contains("refused the login"));

    let good = mcx_config(dir.path(), &mock.url(), "mock-password");
    let out = tokio::process::Command::new(BIN)
        .args(["probe", "--config"])
        .arg(&good)
        .env("RUST_LOG", "off")
        .output()
        .await
        .unwrap();
    let text = String::from_utf8_lossy(&out.stdout);
    assert!(out.status.success(), "{text}{}", String::from_utf8_lossy(&out.stderr));
    for want in [
        "engine",
        "jointPositionsActual",
        "joints (rad)",
        "pose ours",
        "pose ctrl",
        "result       ok",
    ] {
        assert!(text.contains(want), "{want:?} missing:\n{text}");
    }
}

#[test]
fn bad_flags_and_bad_plans_fail_with_one_line() {
    let out = Command::new(BIN).args(["serve", "--sim-speed", "-3"]).output().unwrap();
    assert!(!out.status.success());
    let dir = tempfile::tempdir().unwrap();
    let plan = dir.path().join("plan.json");
    std::fs::write(&plan, "{ not json").unwrap();
    let out = Command::new(BIN)
        .args(["plan", plan.to_str().unwrap(), "--out", dir.path().join("out").to_str().unwrap()])
        .env("RUST_LOG", "off")
        .output()
        .unwrap();
    assert!(!out.status.success());
    let err = String::from_utf8_lossy(&out.stderr);
    assert_eq!(err.lines().count(), 1, "{err}");
    assert!(err.contains("plan.json"), "{err}");
}

#[test]
fn plan_writes_the_trajectory_and_drawing() {
    let dir = tempfile::tempdir().unwrap();
    let plan = dir.path().join("plan.json");
    let strokes = small_strokes();
    let json = serde_json::json!({
        "canvas": { "width_mm": 210.0, "height_mm": 297.0 },
        "home_mm": [105.0, 150.0],
        "sketch": { "width_px": 512, "height_px": 512, "mm_per_px": 0.3, "offset_mm": [0.0, 0.0] },
        "strokes": strokes,
        "stats": { "strokes": 3, "pen_lifts": 2, "pen_down_mm": 0.0, "pen_up_mm": 0.0,
                   "pen_up_mm_greedy": 0.0, "pen_up_mm_input": 0.0 }
    });
    std::fs::write(&plan, json.to_string()).unwrap();
    let out_dir = dir.path().join("out");
    let out = Command::new(BIN)
        .args(["plan", plan.to_str().unwrap(), "--out", out_dir.to_str().unwrap()])
        .env("RUST_LOG", "off")
        .output()
        .unwrap();
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    assert!(out_dir.join("drawing.png").exists());
    let t: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out_dir.join("trajectory.json")).unwrap())
            .unwrap();
    assert!(t["joints"].as_array().unwrap().len() > 10);
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn the_binary_pauses_resumes_and_refuses_a_resume_after_the_arm_moved() {
    let agent = serve(&["--sim-speed", "4", "--max-pause-s", "60"]);
    let mut c = client(&agent.url, None).await;
    crate::pause::pause_resume_done(&mut c, "bin-pause", &many_lines(4, 120.0)).await;
    drop(agent);
    // The arm is pushed while it holds: Resume is refused with the joint and the distance.
    let agent = serve(&["--sim-speed", "4", "--sim-nudge-after-idle-s", "0.3"]);
    let mut c = client(&agent.url, None).await;
    let mut live = LiveDraw::start(&mut c, draw_request("bin-moved", &many_lines(3, 120.0))).await;
    live.until(|e| crate::pause::started_index(e) == Some(1)).await;
    c.pause(crate::pause::pause("bin-moved")).await.expect("pause");
    live.until(is("paused")).await;
    tokio::time::sleep(Duration::from_millis(1000)).await;
    let e = c.resume(crate::pause::resume("bin-moved")).await.unwrap_err();
    assert_eq!(e.code(), tonic::Code::FailedPrecondition);
    assert!(e.message().contains("joint 1 is 0.05"), "{}", e.message());
    c.abort(pb::AbortRequest { job_id: "bin-moved".into(), reason: String::new() }).await.unwrap();
    assert_eq!(live.finish().await.last().map(event_name), Some("aborted"));
}
