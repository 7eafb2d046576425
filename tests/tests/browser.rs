//! The web pages in a real browser: Debian's headless Chromium over WebDriver, against the
//! real `portrait-service` and `robot-agent` binaries (sim driver).
//!
//! The pages are served under a strict Content-Security-Policy, and each test ends by checking
//! the browser logged no error (a refused inline script, a 404, a script exception).
//! Screenshots land in the target directory, or in docs/screenshots with `SCREENSHOTS=docs`.

use std::path::Path;
use std::time::Duration;

use painter_system_tests::browser::*;
use painter_system_tests::*;
use serde_json::{Value, json};

const T: Duration = Duration::from_secs(90);

/// A simulated arm (its watchdog already tolerates a loaded test machine: see `Agent::start`).
async fn agent(dir: &Path, id: &str, sim_speed: f64) -> Agent {
    Agent::start(dir, id, sim_speed, None).await.unwrap()
}

fn shot(name: &str) -> std::path::PathBuf {
    screenshot_dir().join(format!("{name}.png"))
}

async fn no_console_errors(b: &Browser) {
    let errors = b.console_errors().await.unwrap();
    assert!(errors.is_empty(), "the page logged errors: {errors:#?}");
}

/// Consent, then a photo chosen from the file picker.
async fn agree_and_choose(b: &Browser, svc: &Service, photo: &Path) {
    if b.js("return location.pathname").await.unwrap().as_str().is_none_or(|p| p != "/") {
        b.goto(&svc.url("/")).await.unwrap();
    }
    b.wait_js(
        "the consent text from /v1/config",
        "document.getElementById('consent-text').children.length > 3",
        T,
    )
    .await
    .unwrap();
    assert!(!b.is_displayed("#capture").await.unwrap(), "the photo step waits for consent");
    b.click("#agree").await.unwrap();
    assert!(b.is_displayed("#capture").await.unwrap());
    b.choose_file("#photo", photo).await.unwrap();
    b.wait_js("the photo preview", "!document.getElementById('review').hidden", T).await.unwrap();
}

fn job_id_of(path: &Value) -> String {
    let p = path.as_str().unwrap();
    p.strip_prefix("/jobs/").unwrap_or_else(|| panic!("not a job URL: {p}")).to_string()
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn upload_follow_reload_reopen_elsewhere_and_download() {
    let _lock = browser_lock().await;
    let dir = tempfile::tempdir().unwrap();
    // The operator part at the end needs the admin key: listing jobs is the admin's.
    let opts =
        ServiceOpts { args: vec!["--admin-key".into(), "root".into()], ..Default::default() };
    let mut svc = Service::start(dir.path(), &dir.path().join("p.db"), &opts).await.unwrap();
    svc.key = Some("root".into());
    let desk = Browser::start(dir.path(), "desk", &BrowserOpts::desktop()).await.unwrap();
    desk.goto(&svc.url("/")).await.unwrap();
    agree_and_choose(&desk, &svc, &fixture("matplotlib_grace_hopper.jpg")).await;
    let consent = desk.text("#consent-text").await.unwrap();
    assert!(consent.contains("deleted as soon as the sketch exists"), "retention 0: {consent}");
    assert!(consent.contains("nothing is sent to anyone else"), "local sketches: {consent}");
    desk.screenshot(&shot("visitor-photo-desktop")).await.unwrap();

    desk.click("#send").await.unwrap();
    // No robot yet: the job waits, ready, with its plan on screen.
    desk.wait_state("ready", T).await.unwrap();
    let id = job_id_of(&desk.js("return location.pathname").await.unwrap());
    assert_eq!(svc.job(&id).await.unwrap()["state"], "ready");
    desk.wait_js(
        "the planned strokes",
        "document.querySelectorAll('#live-svg polyline').length > 0",
        T,
    )
    .await
    .unwrap();
    assert!(desk.text("#status").await.unwrap().contains("Waiting for a free robot"));
    assert!(desk.text("#job-link").await.unwrap().ends_with(&format!("/jobs/{id}")));

    // A reload keeps the job: the URL is the job.
    desk.client.refresh().await.unwrap();
    desk.wait_state("ready", T).await.unwrap();
    assert!(!desk.is_displayed("#consent").await.unwrap(), "a job link skips the consent step");
    desk.wait_js(
        "the sketch after reload",
        "document.getElementById('sketch').naturalWidth > 0",
        T,
    )
    .await
    .unwrap();
    desk.screenshot(&shot("visitor-waiting-desktop")).await.unwrap();

    // A slow arm, so the drawing is watched in progress.
    let arm = agent(dir.path(), "arm-1", 40.0).await;
    let (s, v) = svc.post_json("/v1/robots", Some(json!({ "address": arm.addr }))).await.unwrap();
    assert_eq!(s, 201, "{v}");
    desk.wait_js(
        "inked strokes",
        "document.querySelectorAll('#live-svg polyline.done').length > 0 || document.getElementById('job').dataset.state === 'done'",
        T,
    )
    .await
    .unwrap();
    if desk.job_state().await.unwrap() == "drawing" {
        desk.screenshot(&shot("visitor-drawing-desktop")).await.unwrap();
        // Reloading mid-drawing shows the drawing again, not a fresh start.
        desk.client.refresh().await.unwrap();
        desk.wait_js(
            "the job after a reload mid-drawing",
            "['drawing', 'done'].includes(document.getElementById('job').dataset.state)",
            T,
        )
        .await
        .unwrap();
    }

    // The same link on a phone shows the same job as it is now.
    let phone = Browser::start(dir.path(), "phone", &BrowserOpts::phone()).await.unwrap();
    phone.goto(&svc.url(&format!("/jobs/{id}"))).await.unwrap();
    phone
        .wait_js(
            "the job on the phone",
            "['drawing', 'done'].includes(document.getElementById('job').dataset.state)",
            T,
        )
        .await
        .unwrap();
    let vw = phone.js("return window.innerWidth").await.unwrap();
    assert_eq!(vw, 360, "phone viewport");
    if phone.job_state().await.unwrap() == "drawing" {
        phone
            .wait_js("inked strokes on the phone", "document.querySelectorAll('#live-svg polyline.done').length > 0 || document.getElementById('job').dataset.state === 'done'", T)
            .await
            .unwrap();
    }

    desk.wait_state("done", 2 * T).await.unwrap();
    let done = svc.job(&id).await.unwrap();
    assert_eq!(done["state"], "done");
    desk.wait_js("the drawing", "document.getElementById('drawing').naturalWidth > 0", T)
        .await
        .unwrap();
    assert!(desk.text("#status").await.unwrap().contains("Done"));
    // Both downloads hold the real files: the PNG is the drawing on screen, the SVG renders.
    let (png_href, img_src) = (
        desk.js("return document.getElementById('dl-png').href").await.unwrap(),
        desk.js("return document.getElementById('drawing').src").await.unwrap(),
    );
    assert!(png_href.as_str().unwrap().starts_with("blob:"), "{png_href}");
    assert_eq!(png_href, img_src, "the PNG download is the drawing shown");
    let svg_width = desk
        .js("return new Promise((done) => { const i = new Image(); i.onload = () => done(i.naturalWidth); i.onerror = () => done(0); i.src = document.getElementById('dl-svg').href; })")
        .await
        .unwrap();
    assert!(svg_width.as_f64().unwrap() > 0.0, "the SVG download renders: {svg_width}");
    let name = desk.js("return document.getElementById('dl-svg').download").await.unwrap();
    assert!(name.as_str().unwrap().ends_with(".svg"), "{name}");
    desk.screenshot(&shot("visitor-done-desktop")).await.unwrap();
    phone.wait_state("done", T).await.unwrap();
    phone
        .wait_js(
            "the drawing on the phone",
            "document.getElementById('drawing').naturalWidth > 0",
            T,
        )
        .await
        .unwrap();
    phone.screenshot(&shot("visitor-done-phone")).await.unwrap();
    // Nothing wider than the phone: no sideways scrolling at 360 px.
    let sw = phone.js("return document.documentElement.scrollWidth").await.unwrap();
    assert!(sw.as_i64().unwrap() <= 360, "page is {sw} px wide at 360 px");
    no_console_errors(&desk).await;
    no_console_errors(&phone).await;

    // The operator sees the day's numbers from the same service.
    desk.goto(&svc.url("/operator")).await.unwrap();
    desk.client
        .find(fantoccini::Locator::Css("#admin-key"))
        .await
        .unwrap()
        .send_keys("root")
        .await
        .unwrap();
    desk.click("#login-form button").await.unwrap();
    desk.wait_js("the operator data", "document.body.dataset.loaded === '1'", T).await.unwrap();
    desk.wait_js(
        "the robot row",
        "document.querySelector('#fleet tr[data-robot=\"arm-1\"] .pill.idle')",
        T,
    )
    .await
    .unwrap();
    let stats = desk.text("#stats").await.unwrap();
    assert!(stats.contains("1\nPortraits done"), "{stats}");
    let (_, api_stats) = svc.get_json("/v1/stats").await.unwrap();
    assert_eq!(api_stats["portraits_done"], 1, "{api_stats}");
    assert_eq!(api_stats["drawings_by_robot"]["arm-1"], 1, "{api_stats}");
    let row = desk.text("#fleet tr[data-robot=\"arm-1\"]").await.unwrap();
    assert!(row.contains("sim") && row.contains("1"), "driver and drawings today: {row}");
    desk.screenshot(&shot("operator-desktop")).await.unwrap();
    no_console_errors(&desk).await;
    phone.close().await.unwrap();
    desk.close().await.unwrap();
}

async fn type_into(b: &Browser, css: &str, text: &str) {
    let el = b.client.find(fantoccini::Locator::Css(css)).await.unwrap();
    el.clear().await.unwrap();
    el.send_keys(text).await.unwrap();
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn operator_page_needs_the_key_then_resets_removes_retries_cancels_and_adds() {
    let _lock = browser_lock().await;
    let dir = tempfile::tempdir().unwrap();
    // An arm whose joints fault a moment into its first drawing.
    let faulty = Agent::start_with(
        dir.path(),
        "arm-faulty",
        20.0,
        None,
        &["--sim-joint-fault-after-s", "0.5"],
    )
    .await
    .unwrap();
    let spare = agent(dir.path(), "arm-spare", 200.0).await;
    let opts = ServiceOpts {
        robots: vec![faulty.robot_flag()],
        args: ["--admin-key", "root", "--max-draw-attempts", "1"]
            .iter()
            .map(|s| s.to_string())
            .collect(),
        ..Default::default()
    };
    let mut svc = Service::start(dir.path(), &dir.path().join("p.db"), &opts).await.unwrap();
    let b = Browser::start(dir.path(), "desk", &BrowserOpts::desktop()).await.unwrap();
    b.goto(&svc.url("/operator")).await.unwrap();
    assert!(b.is_displayed("#login").await.unwrap());
    assert!(!b.is_displayed("#dash").await.unwrap());
    type_into(&b, "#admin-key", "not-the-key").await;
    b.click("#login-form button").await.unwrap();
    b.wait_js("the refusal", "!document.getElementById('login-error').hidden", T).await.unwrap();
    let refusal = b.text("#login-error").await.unwrap();
    assert!(refusal.contains("admin key"), "{refusal}");
    assert!(!b.is_displayed("#dash").await.unwrap(), "nothing shown without the key");
    b.screenshot(&shot("operator-login-refused")).await.unwrap();

    type_into(&b, "#admin-key", "root").await;
    b.click("#login-form button").await.unwrap();
    b.wait_js("the operator data", "document.body.dataset.loaded === '1'", T).await.unwrap();
    b.wait_js(
        "arm-faulty idle",
        "document.querySelector('#fleet tr[data-robot=\"arm-faulty\"] .pill.idle')",
        T,
    )
    .await
    .unwrap();

    // A drawing on the faulty arm: the arm faults, the job fails (one attempt allowed).
    let (s, _, v) = svc.upload(FACE_JPG, None).await.unwrap();
    assert_eq!(s, 202, "{v}");
    let id = v["id"].as_str().unwrap().to_string();
    b.wait_js(
        "the failure",
        &format!("document.querySelector('#failures tr[data-job=\"{id}\"]')"),
        T,
    )
    .await
    .unwrap();
    b.wait_js(
        "the fault",
        "document.querySelector('#fleet tr[data-robot=\"arm-faulty\"] .pill.fault')",
        T,
    )
    .await
    .unwrap();
    let failure = b.text(&format!("#failures tr[data-job=\"{id}\"]")).await.unwrap();
    assert!(failure.contains("robot"), "the reason is shown: {failure}");
    b.screenshot(&shot("operator-fault-desktop")).await.unwrap();

    b.click("button[aria-label=\"Reset arm-faulty\"]").await.unwrap();
    b.wait_js(
        "arm-faulty reset",
        "document.querySelector('#fleet tr[data-robot=\"arm-faulty\"] .pill.idle')",
        T,
    )
    .await
    .unwrap();
    b.click("button[aria-label=\"Remove arm-faulty\"]").await.unwrap();
    b.client.accept_alert().await.unwrap();
    b.wait_js(
        "arm-faulty gone",
        "!document.querySelector('#fleet tr[data-robot=\"arm-faulty\"]')",
        T,
    )
    .await
    .unwrap();
    svc.key = Some("root".into());
    let (_, robots) = svc.get_json("/v1/robots").await.unwrap();
    assert_eq!(robots["robots"].as_array().unwrap().len(), 0, "{robots}");

    // Retry: with no robot left the job waits in the queue, where it is canceled.
    b.click(&format!("button[aria-label=\"Retry job {id}\"]")).await.unwrap();
    b.wait_js(
        "the job back in the queue",
        &format!("document.querySelector('#queue tr[data-job=\"{id}\"]')"),
        T,
    )
    .await
    .unwrap();
    let kinds: Vec<String> = svc
        .events(&id)
        .await
        .unwrap()
        .iter()
        .map(|e| e["kind"].as_str().unwrap().to_string())
        .collect();
    assert!(kinds.contains(&"retried".to_string()), "{kinds:?}");
    assert_eq!(svc.job(&id).await.unwrap()["state"], "ready");
    b.screenshot(&shot("operator-queue-desktop")).await.unwrap();
    b.click(&format!("button[aria-label=\"Cancel job {id}\"]")).await.unwrap();
    b.wait_js(
        "the queue empty",
        &format!("!document.querySelector('#queue tr[data-job=\"{id}\"]')"),
        T,
    )
    .await
    .unwrap();
    assert_eq!(svc.job(&id).await.unwrap()["state"], "canceled");

    type_into(&b, "#add-address", &spare.addr).await;
    b.click("#add-form button").await.unwrap();
    b.wait_js(
        "arm-spare listed",
        "document.querySelector('#fleet tr[data-robot=\"arm-spare\"] .pill.idle')",
        T,
    )
    .await
    .unwrap();
    assert!(b.text("#add-result").await.unwrap().contains("Added arm-spare"));
    let (_, robots) = svc.get_json("/v1/robots").await.unwrap();
    assert_eq!(robots["robots"][0]["id"], "arm-spare", "{robots}");

    // A phone-sized operator screen: tables scroll inside their boxes, the page does not.
    b.client.set_window_size(360, 800).await.unwrap();
    let vw = b.js("return window.innerWidth").await.unwrap();
    if vw.as_i64() == Some(360) {
        let sw = b.js("return document.documentElement.scrollWidth").await.unwrap();
        assert!(sw.as_i64().unwrap() <= 360, "operator page is {sw} px wide at 360 px");
        b.screenshot(&shot("operator-phone")).await.unwrap();
    }
    let errors: Vec<String> = b
        .console_errors()
        .await
        .unwrap()
        .into_iter()
        .filter(|e| !(e.contains("401") || e.contains("403")))
        .collect();
    assert!(errors.is_empty(), "{errors:#?}");
    b.close().await.unwrap();
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn refusals_each_show_their_own_message_on_a_phone() {
    let _lock = browser_lock().await;
    let dir = tempfile::tempdir().unwrap();
    // Four uploads in a burst, then the limiter; one waiting job fills the queue.
    let opts = ServiceOpts {
        args: [
            "--upload-rate",
            "1",
            "--upload-burst",
            "4",
            "--max-backlog",
            "1",
            "--admin-key",
            "root",
        ]
        .iter()
        .map(|s| s.to_string())
        .collect(),
        ..Default::default()
    };
    let mut svc = Service::start(dir.path(), &dir.path().join("p.db"), &opts).await.unwrap();
    let blank = dir.path().join("wall.png");
    std::fs::write(&blank, blank_png()).unwrap();
    let b = Browser::start(dir.path(), "phone", &BrowserOpts::phone()).await.unwrap();
    b.goto(&svc.url("/")).await.unwrap();
    // Phones get the system camera through the file input.
    let capture =
        b.js("return document.getElementById('photo').getAttribute('capture')").await.unwrap();
    assert_eq!(capture, "user");
    b.wait_js("the consent text", "document.getElementById('consent-text').children.length > 3", T)
        .await
        .unwrap();
    b.screenshot(&shot("visitor-consent-phone")).await.unwrap();

    agree_and_choose(&b, &svc, &blank).await;
    b.click("#send").await.unwrap();
    b.wait_state("error:no_face", T).await.unwrap();
    let text = b.text("#upload-error").await.unwrap();
    assert!(text.contains("No face found"), "{text}");
    assert!(text.contains("good light"), "the server's advice is shown: {text}");
    assert!(b.is_displayed("#retake").await.unwrap(), "another photo is one tap away");
    assert!(!b.is_displayed("#send").await.unwrap(), "the same photo would fail again");
    b.screenshot(&shot("visitor-no-face-phone")).await.unwrap();

    b.choose_file("#photo", &fixture("dlib_voc_2008_004176.jpg")).await.unwrap();
    b.click("#send").await.unwrap();
    b.wait_state("error:face_too_small", T).await.unwrap();
    let text = b.text("#upload-error").await.unwrap();
    assert!(text.contains("too small") && text.contains("closer"), "{text}");

    b.choose_file("#photo", &fixture("matplotlib_grace_hopper.jpg")).await.unwrap();
    b.click("#send").await.unwrap();
    b.wait_state("ready", T).await.unwrap();
    // The next visitor opens the page afresh while that job waits.
    b.goto(&svc.url("/")).await.unwrap();
    agree_and_choose(&b, &svc, &fixture("matplotlib_grace_hopper.jpg")).await;
    b.click("#send").await.unwrap();
    b.wait_state("error:no_capacity", T).await.unwrap();
    let text = b.text("#upload-error").await.unwrap();
    assert!(text.contains("queue is full"), "{text}");
    assert!(b.is_displayed("#send").await.unwrap(), "a full queue is worth another try");
    b.screenshot(&shot("visitor-queue-full-phone")).await.unwrap();

    // The fifth upload within the minute: the page counts down, and cancel stops it.
    b.click("#send").await.unwrap();
    b.wait_state("rate_limited", T).await.unwrap();
    let text = b.text("#status").await.unwrap();
    assert!(text.contains("send yours again in"), "{text}");
    b.screenshot(&shot("visitor-rate-limited-phone")).await.unwrap();
    b.click("#cancel").await.unwrap();
    b.wait_state("canceled", T).await.unwrap();
    assert!(b.text("#status").await.unwrap().contains("not sent"));
    svc.key = Some("root".into());
    let (_, list) = svc.get_json("/v1/jobs").await.unwrap();
    assert_eq!(list["jobs"].as_array().unwrap().len(), 1, "only the one accepted job: {list}");
    let sw = b.js("return document.documentElement.scrollWidth").await.unwrap();
    assert!(sw.as_i64().unwrap() <= 360, "page is {sw} px wide at 360 px");
    // The refusals are answers the page expects; only real failures count as errors.
    let errors: Vec<String> = b
        .console_errors()
        .await
        .unwrap()
        .into_iter()
        .filter(|e| {
            !(e.contains("/v1/jobs")
                && (e.contains("422") || e.contains("503") || e.contains("429")))
        })
        .collect();
    assert!(errors.is_empty(), "{errors:#?}");
    b.close().await.unwrap();
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn cancel_while_waiting_and_while_drawing() {
    let _lock = browser_lock().await;
    let dir = tempfile::tempdir().unwrap();
    let svc = Service::start(dir.path(), &dir.path().join("p.db"), &ServiceOpts::default())
        .await
        .unwrap();
    let b = Browser::start(dir.path(), "desk", &BrowserOpts::desktop()).await.unwrap();
    b.goto(&svc.url("/")).await.unwrap();
    agree_and_choose(&b, &svc, &fixture("matplotlib_grace_hopper.jpg")).await;
    b.click("#send").await.unwrap();
    b.wait_state("ready", T).await.unwrap();
    let first = job_id_of(&b.js("return location.pathname").await.unwrap());
    b.click("#cancel").await.unwrap();
    b.wait_state("canceled", T).await.unwrap();
    assert_eq!(svc.job(&first).await.unwrap()["state"], "canceled");
    assert!(!b.is_displayed("#cancel").await.unwrap());
    b.screenshot(&shot("visitor-canceled-desktop")).await.unwrap();

    // A very slow arm: cancel lands mid-drawing and stops the robot.
    let arm = agent(dir.path(), "arm-slow", 2.0).await;
    let (s, v) = svc.post_json("/v1/robots", Some(json!({ "address": arm.addr }))).await.unwrap();
    assert_eq!(s, 201, "{v}");
    svc.wait_robots_idle(1, T).await.unwrap();
    b.click("#again").await.unwrap();
    agree_and_choose(&b, &svc, &fixture("matplotlib_grace_hopper.jpg")).await;
    b.click("#send").await.unwrap();
    b.wait_state("drawing", T).await.unwrap();
    let second = job_id_of(&b.js("return location.pathname").await.unwrap());
    assert_ne!(first, second);
    b.click("#cancel").await.unwrap();
    b.wait_state("canceled", T).await.unwrap();
    assert_eq!(svc.job(&second).await.unwrap()["state"], "canceled");
    svc.wait_robots_idle(1, T).await.unwrap();
    no_console_errors(&b).await;
    b.close().await.unwrap();
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn robot_lost_mid_drawing_says_it_will_retry() {
    let _lock = browser_lock().await;
    let dir = tempfile::tempdir().unwrap();
    let mut arm = agent(dir.path(), "arm-doomed", 2.0).await;
    let opts = ServiceOpts { robots: vec![arm.robot_flag()], ..Default::default() };
    let svc = Service::start(dir.path(), &dir.path().join("p.db"), &opts).await.unwrap();
    svc.wait_robots_idle(1, T).await.unwrap();
    let b = Browser::start(dir.path(), "phone", &BrowserOpts::phone()).await.unwrap();
    b.goto(&svc.url("/")).await.unwrap();
    agree_and_choose(&b, &svc, &fixture("matplotlib_grace_hopper.jpg")).await;
    b.click("#send").await.unwrap();
    b.wait_state("drawing", T).await.unwrap();
    arm.proc.kill9().await;
    b.wait_state("ready:retrying", T).await.unwrap();
    b.wait_js(
        "the reason from the job's events",
        "document.getElementById('status').textContent.includes('lost contact')",
        T,
    )
    .await
    .unwrap();
    let text = b.text("#status").await.unwrap();
    assert!(text.contains("attempt 2 of 3"), "{text}");
    b.screenshot(&shot("visitor-robot-lost-phone")).await.unwrap();
    no_console_errors(&b).await;
    b.close().await.unwrap();
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn camera_view_counts_down_and_sends_the_frame() {
    let _lock = browser_lock().await;
    let dir = tempfile::tempdir().unwrap();
    let svc = Service::start(dir.path(), &dir.path().join("p.db"), &ServiceOpts::default())
        .await
        .unwrap();
    let cam = dir.path().join("visitor.y4m");
    camera_y4m(FACE_JPG, &cam).unwrap();
    let opts = BrowserOpts { fake_camera: Some(cam), ..BrowserOpts::desktop() };
    let b = Browser::start(dir.path(), "kiosk", &opts).await.unwrap();
    b.goto(&svc.url("/")).await.unwrap();
    b.wait_js("the consent text", "document.getElementById('consent-text').children.length > 3", T)
        .await
        .unwrap();
    b.click("#agree").await.unwrap();
    assert!(b.is_displayed("#camera-btn").await.unwrap(), "laptops get the live camera");
    b.click("#camera-btn").await.unwrap();
    b.wait_js("the live camera", "document.getElementById('video').videoWidth > 0", T)
        .await
        .unwrap();
    let mirrored =
        b.js("return getComputedStyle(document.getElementById('video')).transform").await.unwrap();
    assert!(mirrored.as_str().unwrap().starts_with("matrix(-1"), "preview is mirrored: {mirrored}");
    b.screenshot(&shot("visitor-camera-desktop")).await.unwrap();
    b.click("#shoot").await.unwrap();
    b.wait_js("the countdown", "!document.getElementById('countdown').hidden", T).await.unwrap();
    b.wait_js("the taken photo", "!document.getElementById('review').hidden", T).await.unwrap();
    // Retake opens the camera again; the second frame is the one sent.
    b.click("#retake").await.unwrap();
    b.wait_js("the camera again", "document.getElementById('video').videoWidth > 0", T)
        .await
        .unwrap();
    b.click("#shoot").await.unwrap();
    b.wait_js("the taken photo", "!document.getElementById('review').hidden", T).await.unwrap();
    assert_eq!(
        b.js("return document.getElementById('video').srcObject").await.unwrap(),
        Value::Null,
        "the camera is released once the photo is taken"
    );
    b.click("#send").await.unwrap();
    // The face in the camera frame was found: the job exists and is planned.
    b.wait_state("ready", T).await.unwrap();
    let id = job_id_of(&b.js("return location.pathname").await.unwrap());
    let events = svc.events(&id).await.unwrap();
    assert_eq!(events[0]["kind"], "created", "{events:?}");
    no_console_errors(&b).await;
    b.close().await.unwrap();
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn gemini_failure_is_explained_and_consent_names_google() {
    let _lock = browser_lock().await;
    let dir = tempfile::tempdir().unwrap();
    let mock = gemini_mock::spawn(gemini_mock::MockConfig {
        default_scenario: gemini_mock::Scenario::BadKey,
        ..Default::default()
    })
    .await
    .unwrap();
    let opts = ServiceOpts {
        envs: vec![
            ("GEMINI_API_KEY".into(), "wrong-key".into()),
            ("GOOGLE_GEMINI_BASE_URL".into(), mock.base_url()),
        ],
        args: vec!["--photo-retention-secs".into(), "3600".into()],
        ..Default::default()
    };
    let svc = Service::start(dir.path(), &dir.path().join("p.db"), &opts).await.unwrap();
    let b = Browser::start(dir.path(), "desk", &BrowserOpts::desktop()).await.unwrap();
    b.goto(&svc.url("/")).await.unwrap();
    agree_and_choose(&b, &svc, &fixture("matplotlib_grace_hopper.jpg")).await;
    let consent = b.text("#consent-text").await.unwrap();
    assert!(consent.contains("Google's Gemini"), "{consent}");
    assert!(consent.contains("kept for 1 hour after"), "{consent}");
    b.click("#send").await.unwrap();
    b.wait_state("ready", T).await.unwrap();
    b.wait_js("the sketch", "document.getElementById('sketch').naturalWidth > 0", T).await.unwrap();
    let caption = b.text("#sketch-cap").await.unwrap();
    assert!(caption.contains("Gemini") && caption.contains("built-in"), "{caption}");
    no_console_errors(&b).await;
    b.close().await.unwrap();
}

/// The operator's desk browser, logged in with the admin key.
async fn operator_desk(dir: &Path, svc: &Service, key: &str) -> Browser {
    let b = Browser::start(dir, "operator", &BrowserOpts::desktop()).await.unwrap();
    b.goto(&svc.url("/operator")).await.unwrap();
    type_into(&b, "#admin-key", key).await;
    b.click("#login-form button").await.unwrap();
    b.wait_js("the operator data", "document.body.dataset.loaded === '1'", T).await.unwrap();
    b
}

/// The board calibration shipped for the sim's default model, so the robot has a named one.
fn arm95_calibration() -> String {
    let p = Path::new(env!("CARGO_MANIFEST_DIR")).join("../deploy/examples/calibration-arm95.toml");
    std::fs::canonicalize(&p).unwrap_or(p).display().to_string()
}

/// A log as plain text: the children colour their fields (ESC [ … m).
fn without_ansi(text: &str) -> String {
    let mut out = String::with_capacity(text.len());
    let mut chars = text.chars();
    while let Some(c) = chars.next() {
        if c == '\u{1b}' {
            for c in chars.by_ref() {
                if c.is_ascii_alphabetic() {
                    break;
                }
            }
        } else {
            out.push(c);
        }
    }
    out
}

fn event_kinds(events: &[Value]) -> Vec<String> {
    events.iter().filter_map(|e| e["kind"].as_str().map(str::to_string)).collect()
}

/// The service with one robot and the admin key `root`, the robot idle.
async fn keyed_service(dir: &Path, arm: &Agent) -> Service {
    let opts = ServiceOpts {
        robots: vec![arm.robot_flag()],
        args: vec!["--admin-key".into(), "root".into()],
        ..Default::default()
    };
    let mut svc = Service::start(dir, &dir.join("p.db"), &opts).await.unwrap();
    svc.key = Some("root".into());
    svc.wait_robots_idle(1, T).await.unwrap();
    svc
}

/// A visitor's phone sends a photo and waits until the arm has drawn `strokes` strokes of it;
/// the phone stays on the job's page.
async fn drawing_on_a_phone(dir: &Path, svc: &Service, strokes: i64) -> (Browser, String) {
    let phone = Browser::start(dir, "phone", &BrowserOpts::phone()).await.unwrap();
    phone.goto(&svc.url("/")).await.unwrap();
    agree_and_choose(&phone, svc, &fixture("matplotlib_grace_hopper.jpg")).await;
    phone.click("#send").await.unwrap();
    phone.wait_state("drawing", T).await.unwrap();
    let id = job_id_of(&phone.js("return location.pathname").await.unwrap());
    svc.wait_job(&id, T, "strokes drawn", |j| {
        j["state"] == "drawing" && j["progress"]["strokes_done"].as_i64() >= Some(strokes)
    })
    .await
    .unwrap();
    (phone, id)
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn operator_pauses_the_visitor_sees_it_and_resume_finishes_the_drawing() {
    let _lock = browser_lock().await;
    let dir = tempfile::tempdir().unwrap();
    let calibration = arm95_calibration();
    let arm =
        Agent::start_with(dir.path(), "arm-hold", 5.0, None, &["--calibration", &calibration])
            .await
            .unwrap();
    let svc = keyed_service(dir.path(), &arm).await;

    // The visitor sends a photo from a phone and watches the arm start.
    let (phone, id) = drawing_on_a_phone(dir.path(), &svc, 1).await;

    // The slow arm leaves time to see the drawing in progress on the phone.
    phone
        .wait_js(
            "inked strokes on the phone",
            "document.querySelectorAll('#live-svg polyline.done').length > 0",
            T,
        )
        .await
        .unwrap();
    phone.screenshot(&shot("visitor-drawing-phone")).await.unwrap();

    let desk = operator_desk(dir.path(), &svc, "root").await;
    // The robot's calibration is the file it was started with, as the API reports it.
    desk.wait_js(
        "arm-hold drawing",
        "document.querySelector('#fleet tr[data-robot=\"arm-hold\"] td:nth-child(6)')",
        T,
    )
    .await
    .unwrap();
    let (_, robots) = svc.get_json("/v1/robots").await.unwrap();
    let api_calib = robots["robots"][0]["calibration_source"].as_str().unwrap_or("").to_string();
    assert!(api_calib.ends_with("calibration-arm95.toml"), "{robots}");
    let calib_header = desk.text("#fleet thead th:nth-child(6)").await.unwrap();
    assert_eq!(calib_header, "Calibration");
    let calib_cell = desk.text("#fleet tr[data-robot=\"arm-hold\"] td:nth-child(6)").await.unwrap();
    assert_eq!(calib_cell, api_calib, "the operator sees the robot's calibration source");

    let pause = format!("button[aria-label=\"Pause job {id}\"]");
    let resume = format!("button[aria-label=\"Resume job {id}\"]");
    desk.wait_js(
        "the Pause button",
        &format!("document.querySelector({})", serde_json::to_string(&pause).unwrap()),
        T,
    )
    .await
    .unwrap();
    desk.click(&pause).await.unwrap();
    desk.wait_js(
        "the paused drawing",
        &format!(
            "document.querySelector('#queue tr[data-job=\"{id}\"] .pill.paused') && document.querySelector({})",
            serde_json::to_string(&resume).unwrap()
        ),
        T,
    )
    .await
    .unwrap();
    let held = svc.job(&id).await.unwrap();
    assert_eq!(held["state"], "drawing", "{held}");
    let stroke = held["paused"]["stroke"].as_i64().expect("the job is paused");
    let total = held["progress"]["strokes_total"].as_i64().unwrap();
    assert!(stroke >= 1 && stroke < total, "{held}");
    let row = desk.text(&format!("#queue tr[data-job=\"{id}\"]")).await.unwrap();
    assert!(row.contains("paused"), "{row}");
    assert!(row.contains(&format!("next stroke {}", stroke + 1)), "{row}");
    assert!(!desk.is_displayed(&pause).await.unwrap(), "no Pause on a paused drawing");
    let robot_row = desk.text("#fleet tr[data-robot=\"arm-hold\"]").await.unwrap();
    assert!(robot_row.contains("(paused, pen up)"), "the robot's row says it holds: {robot_row}");
    desk.screenshot(&shot("operator-paused-desktop")).await.unwrap();

    // The visitor's page says who stopped the arm and where it stands.
    phone
        .wait_js(
            "the paused state",
            "document.getElementById('job').dataset.paused === '1' && document.getElementById('status').textContent.includes('Paused by the operator')",
            T,
        )
        .await
        .unwrap();
    assert_eq!(phone.job_state().await.unwrap(), "drawing");
    let status = phone.text("#status").await.unwrap();
    assert!(status.contains(&format!("after {stroke} of {total} strokes")), "{status}");
    assert!(!status.contains("left"), "no time left is counted while the arm holds: {status}");
    let bar = phone
        .js("return [document.getElementById('bar').value, document.getElementById('bar').max]")
        .await
        .unwrap();
    let bar: Vec<f64> = bar.as_array().unwrap().iter().filter_map(Value::as_f64).collect();
    assert_eq!(bar, [stroke as f64, total as f64], "the progress bar stands at the paused stroke");
    assert!(phone.is_displayed("#cancel").await.unwrap(), "the visitor can still cancel");
    let sw = phone.js("return document.documentElement.scrollWidth").await.unwrap();
    assert!(sw.as_i64().unwrap() <= 360, "page is {sw} px wide at 360 px");
    phone.screenshot(&shot("visitor-paused-phone")).await.unwrap();

    desk.click(&resume).await.unwrap();
    desk.wait_js(
        "the drawing going on",
        &format!(
            "!document.querySelector('#fleet tr[data-robot=\"arm-hold\"]').textContent.includes('paused') || !document.querySelector('#queue tr[data-job=\"{id}\"]')"
        ),
        T,
    )
    .await
    .unwrap();
    phone.wait_state("done", 2 * T).await.unwrap();
    phone
        .wait_js("the drawing", "document.getElementById('drawing').naturalWidth > 0", T)
        .await
        .unwrap();
    assert!(phone.text("#status").await.unwrap().contains("Done"));
    assert_eq!(phone.js("return document.getElementById('job').dataset.paused").await.unwrap(), "");
    let done = svc.job(&id).await.unwrap();
    assert_eq!(done["state"], "done", "{done}");
    assert!(done["paused"].is_null(), "{done}");
    assert_eq!(
        done["progress"]["strokes_done"].as_i64(),
        Some(total),
        "every stroke drawn: {done}"
    );
    assert_eq!(done["first_stroke"].as_i64(), Some(0), "{done}");
    // Every planned stroke, and the agent's own word that its drawing is complete.
    let (s, plan) = svc.get_json(&format!("/v1/jobs/{id}/plan.json")).await.unwrap();
    assert_eq!(s, 200, "{plan}");
    assert_eq!(plan["strokes"].as_array().map(|a| a.len() as i64), Some(total), "plan strokes");
    let drawing = arm.drawing(&id).await.unwrap();
    assert!(drawing.complete, "the agent's drawing is complete");
    let (s, png) = svc.get_bytes(&format!("/v1/jobs/{id}/drawing.png")).await.unwrap();
    assert_eq!(s, 200);
    assert!(png.starts_with(b"\x89PNG"));
    let kinds = event_kinds(&svc.events(&id).await.unwrap());
    let p = kinds.iter().position(|k| k == "paused").expect("a paused event");
    let r = kinds.iter().position(|k| k == "resumed").expect("a resumed event");
    let d = kinds.iter().position(|k| k == "drawn").expect("a drawn event");
    assert!(p < r && r < d, "{kinds:?}");
    no_console_errors(&phone).await;
    no_console_errors(&desk).await;
    phone.close().await.unwrap();
    desk.close().await.unwrap();
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn operator_restarts_an_aborted_drawing_from_a_chosen_stroke() {
    let _lock = browser_lock().await;
    let dir = tempfile::tempdir().unwrap();
    let arm = agent(dir.path(), "arm-restart", 5.0).await;
    let svc = keyed_service(dir.path(), &arm).await;
    // The visitor keeps the page open on a phone throughout.
    let (phone, id) = drawing_on_a_phone(dir.path(), &svc, 3).await;

    // The paper slipped: the operator stops the drawing from the queue.
    let b = operator_desk(dir.path(), &svc, "root").await;
    let cancel = format!("button[aria-label=\"Cancel job {id}\"]");
    b.wait_js(
        "the drawing in the queue",
        &format!("document.querySelector({})", serde_json::to_string(&cancel).unwrap()),
        T,
    )
    .await
    .unwrap();
    b.click(&cancel).await.unwrap();
    let row = format!("#failures tr[data-job=\"{id}\"]");
    b.wait_js(
        "the stopped drawing",
        &format!("document.querySelector({})", serde_json::to_string(&row).unwrap()),
        T,
    )
    .await
    .unwrap();
    let stopped = svc.job(&id).await.unwrap();
    assert_eq!(stopped["state"], "canceled", "{stopped}");
    let total = stopped["progress"]["strokes_total"].as_i64().unwrap();
    let done_then = stopped["progress"]["strokes_done"].as_i64().unwrap();
    assert!(done_then >= 3 && done_then < total, "{stopped}");
    phone.wait_state("canceled", T).await.unwrap();
    // What the pen drew before the stop is kept with the job.
    svc.wait_job(&id, T, "the partial drawing", |j| j["links"]["drawing"].is_string())
        .await
        .unwrap();
    let ink = |png: &[u8]| {
        let img = image::load_from_memory(png).unwrap().to_luma8();
        img.pixels().filter(|p| p[0] < 128).count()
    };
    let (status, partial) = svc.get_bytes(&format!("/v1/jobs/{id}/drawing.png")).await.unwrap();
    assert_eq!(status, 200);
    let partial_ink = ink(&partial);
    assert!(partial_ink > 0, "the partial drawing has ink");
    let text = b.text(&row).await.unwrap();
    assert!(text.contains(&format!("Canceled after {done_then} of {total} strokes")), "{text}");
    // The page proposes the stroke after the last one drawn (1-based on screen).
    let input = format!("#failures tr[data-job=\"{id}\"] input.stroke-input");
    let proposed = b
        .js(&format!(
            "return document.querySelector({}).value",
            serde_json::to_string(&input).unwrap()
        ))
        .await
        .unwrap();
    assert_eq!(proposed, json!((done_then + 1).to_string()));
    // The number is labelled on screen, not only for a screen reader.
    let label = b
        .js(&format!(
            "const l = document.querySelector({}).labels; return l.length ? l[0].textContent : ''",
            serde_json::to_string(&input).unwrap()
        ))
        .await
        .unwrap();
    let label = label.as_str().unwrap_or("");
    assert!(label.contains("From stroke") && label.contains(&format!("of {total}")), "{label:?}");

    // An impossible stroke is refused on the page and changes nothing.
    let restart = format!("button[aria-label=\"Restart job {id} from the stroke given\"]");
    type_into(&b, &input, &(total + 1).to_string()).await;
    b.click(&restart).await.unwrap();
    b.wait_js("the refusal", "!document.getElementById('banner').hidden", T).await.unwrap();
    let banner = b.text("#banner").await.unwrap();
    assert!(banner.contains(&format!("1 to {total}")), "{banner}");
    assert_eq!(svc.job(&id).await.unwrap()["state"], "canceled");

    // The last two strokes are drawn again on the straightened sheet: stroke N on screen is
    // index N - 1, so the drawing continues at index done_then - 2.
    let from = done_then - 2;
    let before = b.text("#updated").await.unwrap();
    type_into(&b, &input, &(from + 1).to_string()).await;
    // The page refreshes every 2 s; the number being typed survives it, and so does the focus.
    b.wait_js(
        "a refresh while typing",
        &format!("document.getElementById('updated').textContent !== {}", json!(before)),
        T,
    )
    .await
    .unwrap();
    let kept = b
        .js(&format!(
            "const i = document.querySelector({}); return [i.value, document.activeElement === i]",
            serde_json::to_string(&input).unwrap()
        ))
        .await
        .unwrap();
    assert_eq!(kept, json!([(from + 1).to_string(), true]), "what the operator typed");
    b.click(&restart).await.unwrap();
    b.wait_js(
        "the stopped drawing gone from the list",
        &format!("!document.querySelector({})", serde_json::to_string(&row).unwrap()),
        T,
    )
    .await
    .unwrap();
    assert!(!b.is_displayed("#banner").await.unwrap(), "{}", b.text("#banner").await.unwrap());
    let restarted = svc.job(&id).await.unwrap();
    assert_eq!(restarted["first_stroke"].as_i64(), Some(from), "{restarted}");
    // The visitor's open page notices the drawing going on again and follows it to the end.
    phone.wait_state("done", 2 * T).await.unwrap();
    phone
        .wait_js("the drawing", "document.getElementById('drawing').naturalWidth > 0", T)
        .await
        .unwrap();
    assert!(phone.text("#status").await.unwrap().contains("Done"));
    let end = svc.wait_final(&id, 2 * T).await.unwrap();
    assert_eq!(end["state"], "done", "{end}");
    assert_eq!(end["robot_id"], "arm-restart", "the same sheet on the same robot");
    assert_eq!(end["first_stroke"].as_i64(), Some(from), "{end}");
    assert_eq!(end["progress"]["strokes_done"].as_i64(), Some(total), "{end}");
    assert!(arm.drawing(&id).await.unwrap().complete, "the agent's drawing is complete");
    // The job's drawing is the whole sheet: the strokes before the stop and those after.
    let (_, whole) = svc.get_bytes(&format!("/v1/jobs/{id}/drawing.png")).await.unwrap();
    let rest_ink = ink(&arm.drawing(&id).await.unwrap().png);
    assert!(
        ink(&whole) > partial_ink.max(rest_ink),
        "{} vs {partial_ink} and {rest_ink}",
        ink(&whole)
    );

    // The restart is in the job's history, with the stroke chosen.
    let events = svc.events(&id).await.unwrap();
    let kinds = event_kinds(&events);
    let c = kinds.iter().position(|k| k == "canceled").expect("a canceled event");
    let r = kinds.iter().position(|k| k == "restarted").expect("a restarted event");
    let d = kinds.iter().position(|k| k == "drawn").expect("a drawn event");
    assert!(c < r && r < d, "{kinds:?}");
    let detail = events[r]["detail"].as_str().unwrap_or("");
    assert!(detail.contains(&format!("continues from stroke {from}")), "{detail}");
    // The agent drew the rest from the chosen stroke on: its second drawing held
    // total - from strokes (the first held them all).
    let log = without_ansi(&std::fs::read_to_string(&arm.proc.log).unwrap());
    let started: Vec<&str> = log.lines().filter(|l| l.contains("drawing started")).collect();
    assert_eq!(started.len(), 2, "two drawings on the arm:\n{log}");
    assert!(started[0].contains(&format!("strokes={total}")), "{}", started[0]);
    assert!(started[1].contains(&format!("strokes={}", total - from)), "{}", started[1]);

    no_console_errors(&phone).await;
    phone.close().await.unwrap();
    no_console_errors(&b).await;
    b.close().await.unwrap();
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn the_operator_draws_the_test_pattern_and_confirms_a_fresh_sheet_before_each_portrait() {
    let _lock = browser_lock().await;
    let dir = tempfile::tempdir().unwrap();
    let (_arm, svc) = Service::with_paper_arm(dir.path(), "arm-paper", 50.0).await.unwrap();

    let desk = operator_desk(dir.path(), &svc, "root").await;
    let row = "#fleet tr[data-robot='arm-paper']";
    let row_says = |text: &str| {
        format!("(document.querySelector(\"{row}\")?.textContent || '').includes({text:?})")
    };
    desk.wait_js("the robot waiting for paper", &row_says("sheet not confirmed since start"), T)
        .await
        .unwrap();
    assert!(desk.text(&format!("{row} .pill")).await.unwrap().contains("needs_sheet"));
    let fresh = format!("{row} button[aria-label='Fresh sheet on arm-paper']");
    desk.click(&fresh).await.unwrap();

    // Before the first visitor: the test pattern, and what the arm drew of it.
    let test = format!("{row} button[aria-label='Test pattern on arm-paper']");
    desk.wait_js("the test pattern button", &format!("!!document.querySelector(\"{test}\")"), T)
        .await
        .unwrap();
    desk.click(&test).await.unwrap();
    desk.wait_js("the test pattern drawn", &row_says("test pattern done"), T).await.unwrap();
    desk.click(&format!("{row} button[aria-label='View the test pattern of arm-paper']"))
        .await
        .unwrap();
    desk.wait_js(
        "the test drawing shown",
        &format!("document.querySelector(\"{row} img.test-drawing\")?.naturalWidth > 0"),
        T,
    )
    .await
    .unwrap();
    desk.wait_js("the test sheet to change", &row_says("sheet holds test-"), T).await.unwrap();
    desk.screenshot(&shot("operator-test-pattern-desktop")).await.unwrap();

    // A visitor's portrait waits until the test sheet is off the board.
    let id = svc.submit(FACE_JPG).await.unwrap();
    svc.wait_state(&id, "ready", T).await.unwrap();
    tokio::time::sleep(Duration::from_millis(1500)).await;
    assert_eq!(svc.job(&id).await.unwrap()["state"], "ready", "not drawn over the test pattern");
    desk.click(&fresh).await.unwrap();
    let done = svc.wait_final(&id, T).await.unwrap();
    assert_eq!(done["state"], "done", "{done}");

    // The portrait is on the board now: the button comes back, naming it.
    desk.wait_js(
        "the finished portrait's sheet",
        &row_says(&format!("sheet holds {id}'s drawing")),
        T,
    )
    .await
    .unwrap();
    desk.screenshot(&shot("operator-sheet-desktop")).await.unwrap();
    let next = svc.submit(FACE_JPG).await.unwrap();
    svc.wait_state(&next, "ready", T).await.unwrap();
    desk.click(&fresh).await.unwrap();
    assert_eq!(svc.wait_final(&next, T).await.unwrap()["state"], "done");
    no_console_errors(&desk).await;
    desk.close().await.unwrap();
}

/// `make run`'s service has no admin key: the operator page on this machine opens without one
/// (listing the failed drawings included) instead of asking for a key that does not exist.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn without_an_admin_key_the_operator_page_opens_on_this_machine() {
    let _lock = browser_lock().await;
    let dir = tempfile::tempdir().unwrap();
    let arm = agent(dir.path(), "arm-local", 5.0).await;
    let opts = ServiceOpts { robots: vec![arm.robot_flag()], ..Default::default() };
    let svc = Service::start(dir.path(), &dir.path().join("p.db"), &opts).await.unwrap();
    svc.wait_robots_idle(1, T).await.unwrap();
    let b = Browser::start(dir.path(), "operator-local", &BrowserOpts::desktop()).await.unwrap();
    b.goto(&svc.url("/operator")).await.unwrap();
    b.wait_js("the operator data", "document.body.dataset.loaded === '1'", T).await.unwrap();
    assert!(!b.is_displayed("#login").await.unwrap(), "no key asked for");
    assert!(!b.is_displayed("#banner").await.unwrap(), "{}", b.text("#banner").await.unwrap());
    let fleet = b.text("#fleet").await.unwrap();
    assert!(fleet.contains("arm-local"), "{fleet}");
    no_console_errors(&b).await;
    b.close().await.unwrap();
}
