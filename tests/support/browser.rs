//! Debian's headless Chromium driven over WebDriver (`chromium-driver`), for the page tests.
//!
//! Each browser gets its own chromedriver on a free port and a fresh profile directory.
//! Pages are full-page captured through the DevTools protocol (chromedriver's
//! `goog/cdp/execute`), so a phone-sized screenshot shows the whole page, not one screen.

use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

use anyhow::{Context, bail};
use base64::Engine as _;
use fantoccini::{Client, ClientBuilder, Locator};
use serde_json::{Value, json};

use crate::Proc;

/// One Chromium at a time: the tests share two cores with everything else.
static BROWSER_LOCK: tokio::sync::Mutex<()> = tokio::sync::Mutex::const_new(());

/// Holds the machine for one browser test.
pub async fn browser_lock() -> tokio::sync::MutexGuard<'static, ()> {
    BROWSER_LOCK.lock().await
}

/// What kind of screen the browser pretends to be.
#[derive(Debug, Clone)]
pub struct BrowserOpts {
    /// CSS pixels.
    pub width: u32,
    pub height: u32,
    /// Phone emulation: touch, coarse pointer, mobile viewport, device pixel ratio 2.
    pub phone: bool,
    /// A Y4M file the browser's fake camera plays (and camera permission granted).
    pub fake_camera: Option<PathBuf>,
}

impl BrowserOpts {
    pub fn desktop() -> Self {
        BrowserOpts { width: 1280, height: 900, phone: false, fake_camera: None }
    }
    pub fn phone() -> Self {
        BrowserOpts { width: 360, height: 760, phone: true, fake_camera: None }
    }
}

/// A running chromedriver with one session.
#[derive(Debug)]
pub struct Browser {
    pub client: Client,
    driver: Proc,
    driver_url: String,
    session: String,
    http: reqwest::Client,
    _profile: tempfile::TempDir,
}

fn chromedriver() -> anyhow::Result<PathBuf> {
    if let Ok(p) = std::env::var("CHROMEDRIVER") {
        return Ok(PathBuf::from(p));
    }
    for p in ["/usr/bin/chromedriver", "/usr/lib/chromium/chromedriver"] {
        if Path::new(p).exists() {
            return Ok(PathBuf::from(p));
        }
    }
    bail!(
        "chromedriver not found: run deploy/install-browser.sh (Debian chromium + chromium-driver)"
    )
}

fn chromium() -> anyhow::Result<PathBuf> {
    if let Ok(p) = std::env::var("CHROMIUM") {
        return Ok(PathBuf::from(p));
    }
    // The real binary, not the /usr/bin/chromium wrapper script (it reads user config).
    for p in ["/usr/lib/chromium/chromium", "/usr/bin/chromium"] {
        if Path::new(p).exists() {
            return Ok(PathBuf::from(p));
        }
    }
    bail!("chromium not found: run deploy/install-browser.sh")
}

fn free_port() -> anyhow::Result<u16> {
    let l = std::net::TcpListener::bind("127.0.0.1:0")?;
    Ok(l.local_addr()?.port())
}

impl Browser {
    pub async fn start(log_dir: &Path, name: &str, opts: &BrowserOpts) -> anyhow::Result<Browser> {
        let profile = tempfile::tempdir()?;
        let port = free_port()?;
        let (driver, _) = Proc::start(
            &format!("chromedriver-{name}"),
            &chromedriver()?,
            &[format!("--port={port}"), "--allowed-ips=127.0.0.1".into()],
            &[],
            log_dir,
            "Starting ChromeDriver",
        )
        .await?;
        let driver_url = format!("http://127.0.0.1:{port}");
        let http = reqwest::Client::new();
        let start = Instant::now();
        loop {
            let ready = match http.get(format!("{driver_url}/status")).send().await {
                Ok(r) => r.json::<Value>().await.ok().is_some_and(|v| v["value"]["ready"] == true),
                Err(_) => false,
            };
            if ready {
                break;
            }
            if start.elapsed() > Duration::from_secs(30) {
                bail!("chromedriver not ready after 30 s; log:\n{}", driver.log_tail());
            }
            tokio::time::sleep(Duration::from_millis(100)).await;
        }
        let mut args = vec![
            "--headless".to_string(),
            "--no-sandbox".into(),
            "--disable-gpu".into(),
            "--disable-quic".into(),
            "--no-first-run".into(),
            "--disable-background-networking".into(),
            "--disable-component-update".into(),
            "--disable-sync".into(),
            "--disable-dev-shm-usage".into(),
            "--hide-scrollbars".into(),
            format!("--user-data-dir={}", profile.path().display()),
        ];
        if !opts.phone {
            args.push(format!("--window-size={},{}", opts.width, opts.height));
        }
        if let Some(cam) = &opts.fake_camera {
            args.push("--use-fake-device-for-media-stream".into());
            args.push("--use-fake-ui-for-media-stream".into());
            args.push(format!("--use-file-for-fake-video-capture={}", cam.display()));
        }
        let mut chrome = json!({ "binary": chromium()?.display().to_string(), "args": args });
        if opts.phone {
            chrome["mobileEmulation"] = json!({
                "deviceMetrics": { "width": opts.width, "height": opts.height, "pixelRatio": 2.0, "touch": true, "mobile": true },
                "userAgent": "Mozilla/5.0 (Linux; Android 14; Pixel 7) AppleWebKit/537.36 (KHTML, like Gecko) Chrome/156.0 Mobile Safari/537.36"
            });
        }
        let caps = json!({
            "browserName": "chrome",
            "goog:chromeOptions": chrome,
            "goog:loggingPrefs": { "browser": "ALL" },
        });
        let caps = caps.as_object().cloned().context("capabilities")?;
        let client = ClientBuilder::new(hyper_util::client::legacy::connect::HttpConnector::new())
            .capabilities(caps)
            .connect(&driver_url)
            .await
            .with_context(|| format!("new WebDriver session; log:\n{}", driver.log_tail()))?;
        let session = client.session_id().await?.context("no session id")?;
        Ok(Browser { client, driver, driver_url, session, http, _profile: profile })
    }

    /// A DevTools command through chromedriver.
    pub async fn cdp(&self, cmd: &str, params: Value) -> anyhow::Result<Value> {
        let url = format!("{}/session/{}/goog/cdp/execute", self.driver_url, self.session);
        let v: Value = self
            .http
            .post(url)
            .json(&json!({ "cmd": cmd, "params": params }))
            .send()
            .await?
            .json()
            .await?;
        if v["value"]["error"].is_string() {
            bail!("cdp {cmd}: {}", v["value"]);
        }
        Ok(v["value"].clone())
    }

    pub async fn goto(&self, url: &str) -> anyhow::Result<()> {
        Ok(self.client.goto(url).await?)
    }

    pub async fn js(&self, script: &str) -> anyhow::Result<Value> {
        Ok(self.client.execute(script, vec![]).await?)
    }

    /// Clicks the element `css` finds. A page that re-renders a table on its own (the
    /// operator page refreshes every few seconds) can replace the element between the find and
    /// the click: then it is found again, a few times.
    pub async fn click(&self, css: &str) -> anyhow::Result<()> {
        let mut tries = 0;
        loop {
            let el = self.client.find(Locator::Css(css)).await.with_context(|| css.to_string())?;
            match el.click().await {
                Ok(()) => return Ok(()),
                Err(e) if tries < 5 && e.to_string().contains("stale element") => {
                    tries += 1;
                    tokio::time::sleep(Duration::from_millis(50)).await;
                }
                Err(e) => return Err(e).with_context(|| format!("click {css}")),
            }
        }
    }

    pub async fn text(&self, css: &str) -> anyhow::Result<String> {
        Ok(self
            .client
            .find(Locator::Css(css))
            .await
            .with_context(|| css.to_string())?
            .text()
            .await?)
    }

    pub async fn is_displayed(&self, css: &str) -> anyhow::Result<bool> {
        match self.client.find(Locator::Css(css)).await {
            Ok(el) => Ok(el.is_displayed().await?),
            Err(_) => Ok(false),
        }
    }

    /// Sets the file of an `<input type=file>`, as a visitor picking a photo does.
    pub async fn choose_file(&self, css: &str, path: &Path) -> anyhow::Result<()> {
        let el = self.client.find(Locator::Css(css)).await.with_context(|| css.to_string())?;
        el.send_keys(&path.display().to_string()).await.context("choosing the file")?;
        Ok(())
    }

    /// Waits until `script` (a JS expression) is truthy; returns its value.
    pub async fn wait_js(
        &self,
        what: &str,
        script: &str,
        timeout: Duration,
    ) -> anyhow::Result<Value> {
        let start = Instant::now();
        let body = format!("return ({script});");
        loop {
            let v = self.js(&body).await?;
            if !(v.is_null() || v == false || v == "" || v == 0) {
                return Ok(v);
            }
            if start.elapsed() > timeout {
                let state = self.js("return document.body.innerText").await.unwrap_or_default();
                bail!(
                    "page never showed {what} within {timeout:?}; page text:\n{}",
                    state.as_str().unwrap_or("")
                );
            }
            tokio::time::sleep(Duration::from_millis(100)).await;
        }
    }

    /// Waits until the visitor page's job section is in `state` (its `data-state`).
    pub async fn wait_state(&self, state: &str, timeout: Duration) -> anyhow::Result<()> {
        let q = serde_json::to_string(state)?;
        self.wait_js(
            &format!("state {state}"),
            &format!("document.getElementById('job').dataset.state === {q}"),
            timeout,
        )
        .await
        .map(|_| ())
    }

    pub async fn job_state(&self) -> anyhow::Result<String> {
        let v = self.js("return document.getElementById('job').dataset.state || ''").await?;
        Ok(v.as_str().unwrap_or("").to_string())
    }

    /// A PNG of the whole page (beyond the viewport), saved to `path`.
    pub async fn screenshot(&self, path: &Path) -> anyhow::Result<()> {
        let size = self
            .js("return [document.documentElement.scrollWidth, Math.max(document.documentElement.scrollHeight, document.body.scrollHeight)]")
            .await?;
        let w = size[0].as_f64().unwrap_or(1280.0);
        let h = size[1].as_f64().unwrap_or(900.0);
        let v = self
            .cdp(
                "Page.captureScreenshot",
                json!({ "format": "png", "captureBeyondViewport": true,
                        "clip": { "x": 0, "y": 0, "width": w, "height": h, "scale": 1 } }),
            )
            .await?;
        let png = base64::engine::general_purpose::STANDARD
            .decode(v["data"].as_str().context("no screenshot data")?)?;
        if let Some(dir) = path.parent() {
            std::fs::create_dir_all(dir)?;
        }
        std::fs::write(path, png)?;
        Ok(())
    }

    /// Messages the page logged to the console at level SEVERE (script errors, failed loads,
    /// CSP refusals).
    pub async fn console_errors(&self) -> anyhow::Result<Vec<String>> {
        let url = format!("{}/session/{}/se/log", self.driver_url, self.session);
        let v: Value =
            self.http.post(url).json(&json!({ "type": "browser" })).send().await?.json().await?;
        Ok(v["value"]
            .as_array()
            .map(|a| {
                a.iter()
                    .filter(|e| e["level"] == "SEVERE")
                    .filter_map(|e| e["message"].as_str().map(str::to_string))
                    .collect()
            })
            .unwrap_or_default())
    }

    pub fn driver_log(&self) -> String {
        self.driver.log_tail()
    }

    pub async fn close(self) -> anyhow::Result<()> {
        self.client.close().await?;
        Ok(())
    }
}

/// Where screenshots go: `docs/screenshots/` when `SCREENSHOTS=docs` (what `make screenshots`
/// sets), else the target directory, so an ordinary test run leaves the repository alone.
pub fn screenshot_dir() -> PathBuf {
    if std::env::var("SCREENSHOTS").is_ok_and(|v| v == "docs") {
        return Path::new(env!("CARGO_MANIFEST_DIR")).join("../docs/screenshots");
    }
    crate::bin_dir().join("screenshots")
}

pub fn fixture(name: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("fixtures").join(name)
}

/// A Y4M video (the format Chromium's fake camera plays) of `photo` centred in a 640×480
/// grey frame, as a webcam would see a visitor.
pub fn camera_y4m(photo: &[u8], out: &Path) -> anyhow::Result<()> {
    let (w, h) = (640u32, 480u32);
    let img = image::load_from_memory(photo)?.to_rgb8();
    let scale = (f64::from(h) / f64::from(img.height())).min(f64::from(w) / f64::from(img.width()));
    let (sw, sh) =
        ((f64::from(img.width()) * scale) as u32, (f64::from(img.height()) * scale) as u32);
    let small = image::imageops::resize(&img, sw, sh, image::imageops::FilterType::Triangle);
    let mut frame = image::RgbImage::from_pixel(w, h, image::Rgb([120, 120, 120]));
    image::imageops::overlay(&mut frame, &small, i64::from((w - sw) / 2), i64::from((h - sh) / 2));
    let mut y = Vec::with_capacity((w * h) as usize);
    let mut u = Vec::with_capacity((w * h / 4) as usize);
    let mut v = Vec::with_capacity((w * h / 4) as usize);
    for p in frame.pixels() {
        let [r, g, b] = p.0.map(f64::from);
        y.push((0.299 * r + 0.587 * g + 0.114 * b).round().clamp(0.0, 255.0) as u8);
    }
    for cy in 0..h / 2 {
        for cx in 0..w / 2 {
            let mut acc = [0.0f64; 3];
            for (dx, dy) in [(0, 0), (1, 0), (0, 1), (1, 1)] {
                let p = frame.get_pixel(cx * 2 + dx, cy * 2 + dy).0;
                for k in 0..3 {
                    acc[k] += f64::from(p[k]) / 4.0;
                }
            }
            let [r, g, b] = acc;
            u.push((128.0 - 0.168736 * r - 0.331264 * g + 0.5 * b).round().clamp(0.0, 255.0) as u8);
            v.push((128.0 + 0.5 * r - 0.418688 * g - 0.081312 * b).round().clamp(0.0, 255.0) as u8);
        }
    }
    let mut out_bytes = format!("YUV4MPEG2 W{w} H{h} F30:1 Ip A1:1 C420jpeg\n").into_bytes();
    for _ in 0..2 {
        out_bytes.extend_from_slice(b"FRAME\n");
        out_bytes.extend_from_slice(&y);
        out_bytes.extend_from_slice(&u);
        out_bytes.extend_from_slice(&v);
    }
    std::fs::write(out, out_bytes)?;
    Ok(())
}
