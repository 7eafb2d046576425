//! Helpers shared by the whole-system tests: start real binaries, wait for readiness.
//!
//! Every process listens on 127.0.0.1 port 0 and prints `listening on …` as its first stdout
//! line; we read that line instead of guessing ports or sleeping. Children are killed when
//! their handle drops, and their stderr goes to a log file that failing assertions quote.

use std::path::{Path, PathBuf};
use std::process::Stdio;
use std::time::{Duration, Instant};

use anyhow::{Context, bail};
use painter_proto::v1::robot_agent_client::RobotAgentClient;
use painter_proto::v1::{GetDrawingRequest, GetDrawingResponse, InfoRequest, InfoResponse};
use serde_json::Value;
use tokio::io::{AsyncBufReadExt, BufReader};
use tokio::process::{Child, Command};

pub use gemini_mock;

pub mod browser;

/// The photo most tests upload (public domain, see tests/fixtures/LICENSES.md).
pub const FACE_JPG: &[u8] = include_bytes!("../fixtures/matplotlib_grace_hopper.jpg");
/// A second face photo, so not every job is the same drawing.
pub const FACE2_JPG: &[u8] = include_bytes!("../fixtures/dlib_voc_2009_004587.jpg");

/// Directory holding the workspace's debug binaries (built by `make test` first).
pub fn bin_dir() -> PathBuf {
    if let Ok(dir) = std::env::var("CARGO_TARGET_DIR") {
        return PathBuf::from(dir).join("debug");
    }
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../target/debug")
}

pub fn bin(name: &str) -> PathBuf {
    let p = bin_dir().join(name);
    assert!(p.exists(), "{} is missing: run `cargo build --workspace --bins` first", p.display());
    p
}

/// A child process killed on drop, with its stderr in a log file.
#[derive(Debug)]
pub struct Proc {
    pub child: Child,
    pub log: PathBuf,
    pub name: String,
}

impl Proc {
    /// Starts `program args…` and waits for its first stdout line to start with `prefix`;
    /// returns the process and the rest of that line.
    pub async fn start(
        name: &str,
        program: &Path,
        args: &[String],
        envs: &[(String, String)],
        log_dir: &Path,
        prefix: &str,
    ) -> anyhow::Result<(Proc, String)> {
        let log = log_dir.join(format!("{name}.log"));
        let log_file = std::fs::OpenOptions::new().create(true).append(true).open(&log)?;
        let mut cmd = Command::new(program);
        cmd.args(args)
            .env("RUST_LOG", std::env::var("TEST_CHILD_LOG").unwrap_or_else(|_| "info".into()))
            .stdin(Stdio::null())
            .stdout(Stdio::piped())
            .stderr(Stdio::from(log_file))
            .kill_on_drop(true);
        for (k, v) in envs {
            cmd.env(k, v);
        }
        let mut child = cmd.spawn().with_context(|| format!("starting {}", program.display()))?;
        let stdout = child.stdout.take().context("no stdout")?;
        let mut lines = BufReader::new(stdout).lines();
        let line = tokio::time::timeout(Duration::from_secs(60), lines.next_line())
            .await
            .with_context(|| format!("{name} did not start within 60 s; log:\n{}", tail(&log)))??
            .with_context(|| format!("{name} exited before listening; log:\n{}", tail(&log)))?;
        let Some(rest) = line.strip_prefix(prefix) else {
            bail!("{name} printed {line:?}, expected {prefix:?}…");
        };
        // Keep draining stdout so the child never blocks on a full pipe.
        tokio::spawn(async move { while let Ok(Some(_)) = lines.next_line().await {} });
        Ok((Proc { child, log, name: name.to_string() }, rest.trim().to_string()))
    }

    /// SIGKILL: no cleanup, no shutdown handler.
    pub async fn kill9(&mut self) {
        let _ = self.child.start_kill();
        let _ = self.child.wait().await;
    }

    /// SIGTERM and wait for the exit status.
    pub async fn terminate(&mut self) -> anyhow::Result<std::process::ExitStatus> {
        let pid = self.child.id().context("already exited")?;
        let st = std::process::Command::new("kill").arg("-TERM").arg(pid.to_string()).status()?;
        anyhow::ensure!(st.success(), "kill -TERM failed");
        Ok(tokio::time::timeout(Duration::from_secs(30), self.child.wait()).await??)
    }

    pub fn log_tail(&self) -> String {
        tail(&self.log)
    }
}

/// The last lines of a log file (for failure messages).
pub fn tail(path: &Path) -> String {
    let text = std::fs::read_to_string(path).unwrap_or_default();
    let lines: Vec<&str> = text.lines().collect();
    lines[lines.len().saturating_sub(40)..].join("\n")
}

/// A running `robot-agent serve` (sim driver).
#[derive(Debug)]
pub struct Agent {
    pub proc: Proc,
    pub addr: String,
    pub id: String,
    pub token: Option<String>,
}

impl Agent {
    pub async fn start(
        log_dir: &Path,
        id: &str,
        sim_speed: f64,
        token: Option<&str>,
    ) -> anyhow::Result<Agent> {
        Self::start_with(log_dir, id, sim_speed, token, &[]).await
    }

    /// Like [`Agent::start`], with more `serve` flags (e.g. failure injection).
    pub async fn start_with(
        log_dir: &Path,
        id: &str,
        sim_speed: f64,
        token: Option<&str>,
        extra: &[&str],
    ) -> anyhow::Result<Agent> {
        let mut args = vec![
            "serve".to_string(),
            "--listen".into(),
            "127.0.0.1:0".into(),
            "--sim-speed".into(),
            sim_speed.to_string(),
            "--robot-id".into(),
            id.into(),
            // The simulated controller runs on a loaded 2-core CI machine beside a dozen other
            // processes; the production 150 ms watchdog would fault it on a scheduling stall,
            // which is not what these tests are about.
            "--watchdog-ms".into(),
            "2000".into(),
        ];
        if let Some(t) = token {
            args.push("--token".into());
            args.push(t.into());
        }
        args.extend(extra.iter().map(|a| a.to_string()));
        let (proc, addr) =
            Proc::start(id, &bin("robot-agent"), &args, &[], log_dir, "listening on ").await?;
        Ok(Agent { proc, addr, id: id.into(), token: token.map(Into::into) })
    }

    /// `robot-agent serve --driver motorcortex --config CONFIG` (plus `extra` flags).
    pub async fn start_motorcortex(
        log_dir: &Path,
        id: &str,
        config: &Path,
        extra: &[&str],
    ) -> anyhow::Result<Agent> {
        let mut args = vec![
            "serve".to_string(),
            "--listen".into(),
            "127.0.0.1:0".into(),
            "--driver".into(),
            "motorcortex".into(),
            "--config".into(),
            config.display().to_string(),
            "--robot-id".into(),
            id.into(),
        ];
        args.extend(extra.iter().map(|s| s.to_string()));
        let (proc, addr) =
            Proc::start(id, &bin("robot-agent"), &args, &[], log_dir, "listening on ").await?;
        Ok(Agent { proc, addr, id: id.into(), token: None })
    }

    /// `--robot` value for the service.
    pub fn robot_flag(&self) -> String {
        match &self.token {
            Some(t) => format!("http://{}#{t}", self.addr),
            None => format!("http://{}", self.addr),
        }
    }

    async fn client(&self) -> anyhow::Result<RobotAgentClient<tonic::transport::Channel>> {
        Ok(RobotAgentClient::connect(format!("http://{}", self.addr)).await?)
    }

    fn req<T>(&self, msg: T) -> tonic::Request<T> {
        let mut r = tonic::Request::new(msg);
        if let Some(t) = &self.token {
            r.metadata_mut().insert("authorization", format!("Bearer {t}").parse().unwrap());
        }
        r
    }

    pub async fn info(&self) -> anyhow::Result<InfoResponse> {
        Ok(self.client().await?.info(self.req(InfoRequest::default())).await?.into_inner())
    }

    pub async fn drawing(&self, job_id: &str) -> anyhow::Result<GetDrawingResponse> {
        Ok(self
            .client()
            .await?
            .get_drawing(self.req(GetDrawingRequest { job_id: job_id.into() }))
            .await?
            .into_inner())
    }
}

/// A running `portrait-service serve`.
#[derive(Debug)]
pub struct Service {
    pub proc: Proc,
    pub base: String,
    pub http: reqwest::Client,
    pub key: Option<String>,
}

/// How to start a service.
#[derive(Debug, Clone, Default)]
pub struct ServiceOpts {
    pub robots: Vec<String>,
    pub args: Vec<String>,
    pub envs: Vec<(String, String)>,
}

impl Service {
    pub async fn start(log_dir: &Path, db: &Path, opts: &ServiceOpts) -> anyhow::Result<Service> {
        let url = format!("sqlite://{}", db.display());
        Self::start_on(log_dir, "portrait-service", &url, opts).await
    }

    /// A service named `name` (its log is `name.log`) on the database at `database` (any URL
    /// `--database` takes: several instances may share one PostgreSQL database).
    pub async fn start_on(
        log_dir: &Path,
        name: &str,
        database: &str,
        opts: &ServiceOpts,
    ) -> anyhow::Result<Service> {
        let mut args = vec![
            "serve".to_string(),
            "--listen".into(),
            "127.0.0.1:0".into(),
            "--database".into(),
            database.to_string(),
        ];
        // Test defaults: fast health checks and short leases; a test's own flag wins.
        for (flag, value) in [
            ("--health-interval", "0.3"),
            ("--rpc-timeout", "2"),
            ("--lease-secs", "3"),
            ("--upload-rate", "0"),
            ("--max-uploads-per-ip", "64"),
        ] {
            if !opts.args.iter().any(|a| a == flag) {
                args.push(flag.into());
                args.push(value.into());
            }
        }
        for r in &opts.robots {
            args.push("--robot".into());
            args.push(r.clone());
        }
        args.extend(opts.args.iter().cloned());
        let mut envs = opts.envs.clone();
        // Tests never reach Google: without a mock, no key at all.
        if !envs.iter().any(|(k, _)| k == "GEMINI_API_KEY") {
            envs.push(("GEMINI_API_KEY".into(), String::new()));
        }
        let (proc, base) =
            Proc::start(name, &bin("portrait-service"), &args, &envs, log_dir, "listening on ")
                .await?;
        Ok(Service { proc, base, http: reqwest::Client::new(), key: None })
    }

    pub fn url(&self, path: &str) -> String {
        format!("{}{path}", self.base)
    }

    fn auth(&self, rb: reqwest::RequestBuilder) -> reqwest::RequestBuilder {
        match &self.key {
            Some(k) => rb.bearer_auth(k),
            None => rb,
        }
    }

    /// Raw-body upload; returns status, headers and JSON.
    pub async fn upload(
        &self,
        photo: &[u8],
        idempotency_key: Option<&str>,
    ) -> anyhow::Result<(u16, reqwest::header::HeaderMap, Value)> {
        let mut rb = self.auth(self.http.post(self.url("/v1/jobs"))).body(photo.to_vec());
        if let Some(k) = idempotency_key {
            rb = rb.header("Idempotency-Key", k);
        }
        let resp = rb.send().await?;
        let status = resp.status().as_u16();
        let headers = resp.headers().clone();
        Ok((status, headers, resp.json().await?))
    }

    /// Uploads and expects 202; returns the job id.
    pub async fn submit(&self, photo: &[u8]) -> anyhow::Result<String> {
        let (s, _, v) = self.upload(photo, None).await?;
        anyhow::ensure!(s == 202, "upload answered {s}: {v}");
        Ok(v["id"].as_str().context("no id")?.to_string())
    }

    pub async fn get_json(&self, path: &str) -> anyhow::Result<(u16, Value)> {
        let resp = self.auth(self.http.get(self.url(path))).send().await?;
        let s = resp.status().as_u16();
        Ok((s, resp.json().await?))
    }

    pub async fn post_json(&self, path: &str, body: Option<Value>) -> anyhow::Result<(u16, Value)> {
        let mut rb = self.auth(self.http.post(self.url(path)));
        if let Some(b) = body {
            rb = rb.json(&b);
        }
        let resp = rb.send().await?;
        let s = resp.status().as_u16();
        Ok((s, resp.json().await?))
    }

    pub async fn get_bytes(&self, path: &str) -> anyhow::Result<(u16, Vec<u8>)> {
        let resp = self.auth(self.http.get(self.url(path))).send().await?;
        let s = resp.status().as_u16();
        Ok((s, resp.bytes().await?.to_vec()))
    }

    pub async fn job(&self, id: &str) -> anyhow::Result<Value> {
        let (s, v) = self.get_json(&format!("/v1/jobs/{id}")).await?;
        anyhow::ensure!(s == 200, "GET job answered {s}: {v}");
        Ok(v)
    }

    /// Polls the job until `pred` holds; fails with the job and the service log on timeout.
    pub async fn wait_job(
        &self,
        id: &str,
        timeout: Duration,
        what: &str,
        pred: impl Fn(&Value) -> bool,
    ) -> anyhow::Result<Value> {
        let start = Instant::now();
        loop {
            let j = self.job(id).await?;
            if pred(&j) {
                return Ok(j);
            }
            if start.elapsed() > timeout {
                bail!(
                    "job {id} not {what} after {timeout:?}: {j}\n--- service log ---\n{}",
                    self.proc.log_tail()
                );
            }
            tokio::time::sleep(Duration::from_millis(50)).await;
        }
    }

    pub async fn wait_state(
        &self,
        id: &str,
        state: &str,
        timeout: Duration,
    ) -> anyhow::Result<Value> {
        self.wait_job(id, timeout, state, |j| j["state"] == state).await
    }

    pub async fn wait_final(&self, id: &str, timeout: Duration) -> anyhow::Result<Value> {
        self.wait_job(id, timeout, "final", |j| {
            matches!(j["state"].as_str(), Some("done" | "failed" | "canceled"))
        })
        .await
    }

    pub async fn events(&self, id: &str) -> anyhow::Result<Vec<Value>> {
        let (s, v) = self.get_json(&format!("/v1/jobs/{id}/events")).await?;
        anyhow::ensure!(s == 200, "events answered {s}: {v}");
        Ok(v["events"].as_array().cloned().unwrap_or_default())
    }

    /// Waits until `n` robots are healthy and idle.
    pub async fn wait_robots_idle(&self, n: usize, timeout: Duration) -> anyhow::Result<()> {
        self.wait_robots_in("idle", n, timeout).await
    }

    /// A simulated arm `id` at `sim_speed` that waits for fresh paper (`--sheet-change
    /// operator`, a real arm's default) and the service driving it with the admin key `root`,
    /// once the service shows the arm waiting for its first sheet.
    pub async fn with_paper_arm(
        dir: &Path,
        id: &str,
        sim_speed: f64,
    ) -> anyhow::Result<(Agent, Service)> {
        let arm =
            Agent::start_with(dir, id, sim_speed, None, &["--sheet-change", "operator"]).await?;
        let opts = ServiceOpts {
            robots: vec![arm.robot_flag()],
            args: vec!["--admin-key".into(), "root".into()],
            ..Default::default()
        };
        let mut svc = Service::start(dir, &dir.join("p.db"), &opts).await?;
        svc.key = Some("root".into());
        svc.wait_robots_in("needs_sheet", 1, Duration::from_secs(120)).await?;
        Ok((arm, svc))
    }

    /// Waits until at least `n` robots show `state` in `GET /v1/robots`.
    pub async fn wait_robots_in(
        &self,
        state: &str,
        n: usize,
        timeout: Duration,
    ) -> anyhow::Result<()> {
        let start = Instant::now();
        loop {
            let (_, v) = self.get_json("/v1/robots").await?;
            let idle = v["robots"]
                .as_array()
                .map(|a| a.iter().filter(|r| r["state"] == state).count())
                .unwrap_or(0);
            if idle >= n {
                return Ok(());
            }
            if start.elapsed() > timeout {
                bail!(
                    "only {idle} robots {state} after {timeout:?}: {v}\n{}",
                    self.proc.log_tail()
                );
            }
            tokio::time::sleep(Duration::from_millis(50)).await;
        }
    }
}

/// A flat image without a face.
pub fn blank_png() -> Vec<u8> {
    let img = image::GrayImage::from_pixel(320, 320, image::Luma([180]));
    let mut out = Vec::new();
    img.write_to(&mut std::io::Cursor::new(&mut out), image::ImageFormat::Png).unwrap();
    out
}

/// A running `motorcortex-mock` (loopback controller) and its command log.
#[derive(Debug)]
pub struct McMock {
    pub proc: Proc,
    pub url: String,
    pub command_log: PathBuf,
}

impl McMock {
    pub async fn start(log_dir: &Path, extra: &[&str]) -> anyhow::Result<McMock> {
        let command_log = log_dir.join("mock-commands.jsonl");
        let mut args = vec!["--command-log".to_string(), command_log.display().to_string()];
        args.extend(extra.iter().map(|s| s.to_string()));
        let (proc, rest) =
            Proc::start("motorcortex-mock", &bin("motorcortex-mock"), &args, &[], log_dir, "")
                .await?;
        let line: Value = serde_json::from_str(&rest).context("the mock's JSON line")?;
        let url = line["url"].as_str().context("no url in the mock's line")?.to_string();
        Ok(McMock { proc, url, command_log })
    }

    /// Every write the mock received, oldest first.
    pub fn commands(&self) -> Vec<Value> {
        std::fs::read_to_string(&self.command_log)
            .unwrap_or_default()
            .lines()
            .filter_map(|l| serde_json::from_str(l).ok())
            .collect()
    }

    /// An agent config for this mock; the password is in a file beside it.
    pub fn agent_config(&self, dir: &Path, password: &str) -> PathBuf {
        let pw = dir.join("mcx-password");
        std::fs::write(&pw, format!("{password}\n")).expect("password file");
        let cfg = dir.join("agent-motorcortex.toml");
        let text = format!(
            "[motorcortex]\nurl = \"{}\"\nlogin = \"operator\"\npassword_file = \"{}\"\n\
             watchdog_ms = 500\nmove_to_start = true\nmove_to_start_speed_scale = 1.0\n",
            self.url,
            pw.display()
        );
        std::fs::write(&cfg, text).expect("agent config");
        cfg
    }
}
