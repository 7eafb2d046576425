//! Whole system on the Motorcortex path: the real `portrait-service` dispatches a real plan to a
//! real `robot-agent serve --driver motorcortex`, connected to the real `motorcortex-mock`
//! binary; the job ends `done` and its drawing is the ink of the joints the mock arm reported.
//! A real arm waits for the operator's fresh sheet: at start, and after each drawing.

use std::time::Duration;

use painter_system_tests::*;

const T: Duration = Duration::from_secs(600);
const SETPOINT: &str = "root/ManipulatorControl/hostInJointPosition";

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_portrait_is_drawn_through_the_mock_controller() {
    let dir = tempfile::tempdir().unwrap();
    let mock = McMock::start(dir.path(), &[]).await.unwrap();
    let cfg = mock.agent_config(dir.path(), "mock-password");
    let agent = Agent::start_motorcortex(dir.path(), "arm-mcx", &cfg, &["--watchdog-ms", "1000"])
        .await
        .unwrap();
    assert_eq!(agent.info().await.unwrap().driver, "motorcortex");
    let opts = ServiceOpts { robots: vec![agent.robot_flag()], ..Default::default() };
    let svc = Service::start(dir.path(), &dir.path().join("p.db"), &opts).await.unwrap();
    // Nobody has said what is on the board yet: the portrait waits for the operator.
    svc.wait_robots_in("needs_sheet", 1, T).await.unwrap();
    let id = svc.submit(FACE_JPG).await.unwrap();
    svc.wait_state(&id, "ready", T).await.unwrap();
    tokio::time::sleep(Duration::from_secs(2)).await;
    assert_eq!(
        svc.job(&id).await.unwrap()["state"],
        "ready",
        "not drawn before the sheet is confirmed"
    );
    let (s, r) = svc.post_json("/v1/robots/arm-mcx/sheet", None).await.unwrap();
    assert_eq!(s, 200, "{r}");
    assert_eq!((r["was_used"].as_bool(), r["previous_job"].is_null()), (Some(true), true), "{r}");
    let done = svc.wait_final(&id, T).await.unwrap();
    assert_eq!(done["state"], "done", "{done}\nagent log:\n{}", agent.proc.log_tail());
    assert_eq!(done["progress"]["strokes_done"], done["progress"]["strokes_total"], "{done}");

    let (s, png) = svc.get_bytes(&format!("/v1/jobs/{id}/drawing.png")).await.unwrap();
    assert_eq!(s, 200);
    let d = agent.drawing(&id).await.unwrap();
    assert!(d.complete);
    assert_eq!(d.png, png, "the service stores the drawing the agent rendered");
    let img = image::load_from_memory(&png).unwrap().to_luma8();
    let ink = img.pixels().filter(|p| p[0] < 128).count();
    assert!(ink > 1000, "the mock arm drew: {ink} inked pixels");

    // The controller saw the stream: engaged, then every set-point taken while ENGAGED.
    let log = mock.commands();
    let sp: Vec<_> = log.iter().filter(|c| c["path"] == SETPOINT).collect();
    assert!(sp.len() > 1000, "{} set-points", sp.len());
    assert!(sp.iter().all(|c| c["accepted"] == true && c["state"] == 4));
    assert!(log.iter().all(|c| c["after_fault"] == false), "no fault on the happy path");

    // The next visitor's portrait waits until the drawing is taken off and fresh paper is on.
    svc.wait_robots_in("needs_sheet", 1, T).await.unwrap();
    let (_, robots) = svc.get_json("/v1/robots").await.unwrap();
    assert_eq!(robots["robots"][0]["sheet_job"], id.as_str(), "{robots}");
    let next = svc.submit(FACE_JPG).await.unwrap();
    svc.wait_state(&next, "ready", T).await.unwrap();
    tokio::time::sleep(Duration::from_secs(2)).await;
    assert_eq!(svc.job(&next).await.unwrap()["state"], "ready");
    let (s, r) = svc.post_json("/v1/robots/arm-mcx/sheet", None).await.unwrap();
    assert_eq!(s, 200, "{r}");
    assert_eq!(r["previous_job"], id.as_str(), "{r}");
    svc.wait_state(&next, "drawing", T).await.unwrap();
    // Confirming a sheet while the arm draws on it is refused.
    let (s, r) = svc.post_json("/v1/robots/arm-mcx/sheet", None).await.unwrap();
    assert_eq!((s, r["error"]["code"].as_str()), (409, Some("robot_busy")), "{r}");
    let (s, r) = svc.post_json(&format!("/v1/jobs/{next}/cancel"), None).await.unwrap();
    assert_eq!(s, 200, "{r}");
}
