//! Shared helpers of the robot-agent integration tests: clients, plans, event collection,
//! PNG ink checks, portrait-like random plans (`portrait`) and hostile ones (`hostile`).
#![allow(dead_code)]

pub mod hostile;
pub mod portrait;

use std::time::Duration;

use painter_proto::v1 as pb;
use painter_proto::v1::robot_agent_client::RobotAgentClient;
use tokio_stream::StreamExt as _;
use tonic::metadata::MetadataValue;
use tonic::service::Interceptor;
use tonic::transport::Channel;
use tonic::{Request, Status};

/// Adds `authorization: Bearer <token>` when a token is set.
#[derive(Clone)]
pub struct Token(pub Option<String>);

impl Interceptor for Token {
    fn call(&mut self, mut req: Request<()>) -> Result<Request<()>, Status> {
        if let Some(t) = &self.0 {
            let v: MetadataValue<_> = format!("Bearer {t}").parse().expect("ascii token");
            req.metadata_mut().insert("authorization", v);
        }
        Ok(req)
    }
}

/// A simulated arm's agent at sim `speed`, named `robot_id`. A loaded 2-core CI machine can
/// starve a thread for longer than the production 150 ms watchdog; tests of the watchdog only
/// need it to fire eventually.
pub fn sim_config(speed: f64, robot_id: &str) -> robot_agent::ServeConfig {
    let mut cfg = robot_agent::ServeConfig::new(robot_agent::MotionConfig::default());
    cfg.sim.speed = speed;
    cfg.robot_id = Some(robot_id.into());
    cfg.watchdog = Duration::from_millis(1000);
    cfg
}

/// A `[motorcortex]` agent config for the mock at `url`, the password in a file beside it,
/// for the real binary's `--config`.
pub fn mcx_config(dir: &std::path::Path, url: &str, password: &str) -> std::path::PathBuf {
    std::fs::write(dir.join("pw"), format!("{password}\n")).unwrap();
    let cfg = dir.join("agent.toml");
    let text = format!(
        "[motorcortex]\nurl = \"{url}\"\nlogin = \"operator\"\npassword_file = \"{}\"\n",
        dir.join("pw").display()
    );
    std::fs::write(&cfg, text).unwrap();
    cfg
}

/// The agent in this process on 127.0.0.1:0, and a client of it without a token.
pub async fn start(cfg: robot_agent::ServeConfig) -> (robot_agent::RunningAgent, Client) {
    let agent = robot_agent::spawn(cfg).await.expect("agent starts");
    let c = client(&agent.url(), None).await;
    (agent, c)
}

pub type Client = RobotAgentClient<tonic::service::interceptor::InterceptedService<Channel, Token>>;

pub async fn channel(url: &str) -> Channel {
    let endpoint = tonic::transport::Endpoint::from_shared(url.to_string()).unwrap();
    for _ in 0..100 {
        if let Ok(c) = endpoint.connect().await {
            return c;
        }
        tokio::time::sleep(Duration::from_millis(50)).await;
    }
    panic!("cannot connect to {url}");
}

pub async fn client(url: &str, token: Option<&str>) -> Client {
    RobotAgentClient::with_interceptor(channel(url).await, Token(token.map(str::to_string)))
}

/// Canvas plan from point lists (mm) on the default A4 board.
pub fn plan(strokes: &[Vec<[f64; 2]>]) -> pb::CanvasPlan {
    pb::CanvasPlan {
        width_mm: 210.0,
        height_mm: 297.0,
        strokes: strokes
            .iter()
            .map(|s| pb::Stroke { xy_mm: s.iter().flat_map(|p| [p[0], p[1]]).collect() })
            .collect(),
        home_x_mm: 105.0,
        home_y_mm: 150.0,
    }
}

pub fn draw_request(job_id: &str, strokes: &[Vec<[f64; 2]>]) -> pb::DrawRequest {
    pb::DrawRequest {
        job_id: job_id.into(),
        plan: Some(plan(strokes)),
        pen: None,
        first_stroke: 0,
        fence_token: 0,
    }
}

/// A Draw whose events arrive on a channel while the test calls other RPCs.
pub struct LiveDraw {
    pub events: tokio::sync::mpsc::UnboundedReceiver<pb::DrawEvent>,
    pub seen: Vec<pb::DrawEvent>,
}

impl LiveDraw {
    pub async fn start(c: &mut Client, req: pb::DrawRequest) -> LiveDraw {
        let mut stream = c.draw(req).await.expect("draw accepted").into_inner();
        let (tx, events) = tokio::sync::mpsc::unbounded_channel();
        tokio::spawn(async move {
            while let Some(ev) = stream.next().await {
                if tx.send(ev.expect("stream error")).is_err() {
                    return;
                }
            }
        });
        LiveDraw { events, seen: Vec::new() }
    }

    /// Waits (bounded) for the next event that `pred` accepts; every event is kept in `seen`.
    pub async fn until(&mut self, pred: impl Fn(&pb::DrawEvent) -> bool) -> pb::DrawEvent {
        let wait = async {
            while let Some(ev) = self.events.recv().await {
                self.seen.push(ev.clone());
                if pred(&ev) {
                    return ev;
                }
            }
            panic!(
                "the stream ended first: {:?}",
                self.seen.iter().map(event_name).collect::<Vec<_>>()
            )
        };
        tokio::time::timeout(Duration::from_secs(180), wait).await.expect("event within 180 s")
    }

    /// Reads to the end of the stream and returns every event seen.
    pub async fn finish(mut self) -> Vec<pb::DrawEvent> {
        let read = async {
            while let Some(ev) = self.events.recv().await {
                self.seen.push(ev);
            }
        };
        tokio::time::timeout(Duration::from_secs(180), read).await.expect("stream ended");
        self.seen
    }
}

pub fn is(name: &'static str) -> impl Fn(&pb::DrawEvent) -> bool {
    move |e| event_name(e) == name
}

/// A small drawing: a square, a diagonal and a horizontal line, well apart.
pub fn small_strokes() -> Vec<Vec<[f64; 2]>> {
    vec![
        vec![[40.0, 40.0], [90.0, 40.0], [90.0, 90.0], [40.0, 90.0], [40.0, 40.0]],
        vec![[120.0, 60.0], [170.0, 110.0]],
        vec![[50.0, 200.0], [160.0, 200.0]],
    ]
}

/// `n` horizontal lines, 20 mm apart from y = 30 mm, each `len` mm long.
pub fn many_lines(n: usize, len: f64) -> Vec<Vec<[f64; 2]>> {
    (0..n)
        .map(|i| vec![[30.0, 30.0 + 20.0 * i as f64], [30.0 + len, 30.0 + 20.0 * i as f64]])
        .collect()
}

pub fn event_name(e: &pb::DrawEvent) -> &'static str {
    use pb::draw_event::Event;
    match e.event {
        Some(Event::Planned(_)) => "planned",
        Some(Event::StrokeStarted(_)) => "started",
        Some(Event::StrokeFinished(_)) => "finished",
        Some(Event::Done(_)) => "done",
        Some(Event::Aborted(_)) => "aborted",
        Some(Event::Failed(_)) => "failed",
        Some(Event::Paused(_)) => "paused",
        Some(Event::Resumed(_)) => "resumed",
        Some(Event::Approaching(_)) => "approaching",
        None => "none",
    }
}

/// Reads a Draw stream to its end (bounded).
pub async fn collect(mut stream: tonic::Streaming<pb::DrawEvent>) -> Vec<pb::DrawEvent> {
    let mut out = Vec::new();
    let read = async {
        while let Some(ev) = stream.next().await {
            out.push(ev.expect("stream error"));
        }
    };
    tokio::time::timeout(Duration::from_secs(120), read).await.expect("draw stream did not end");
    out
}

/// Polls Info until `pred` holds (bounded).
pub async fn wait_info(
    c: &mut Client,
    pred: impl Fn(&pb::InfoResponse) -> bool,
) -> pb::InfoResponse {
    for _ in 0..200 {
        let info = c.info(pb::InfoRequest::default()).await.unwrap().into_inner();
        if pred(&info) {
            return info;
        }
        tokio::time::sleep(Duration::from_millis(50)).await;
    }
    panic!("agent never reached the expected state");
}

/// The finished drawing of `job` from GetDrawing, checked complete and inked along every
/// stroke (every 2 mm, within 1 mm), for the tests' further checks.
pub async fn complete_drawing(c: &mut Client, job: &str, strokes: &[Vec<[f64; 2]>]) -> Drawing {
    let d = c.get_drawing(pb::GetDrawingRequest { job_id: job.into() }).await.unwrap().into_inner();
    assert!(d.complete, "{job}: the drawing is not complete");
    assert_eq!(d.job_id, job);
    let img = Drawing::decode(&d.png, 210.0);
    for s in strokes {
        for p in along(s, 2.0) {
            assert!(img.inked_near(p, 1.0), "{job}: no ink at {p:?}");
        }
    }
    img
}

/// A decoded drawing with canvas-mm ink queries.
pub struct Drawing {
    img: image::GrayImage,
    px_per_mm: f64,
}

impl Drawing {
    pub fn decode(png: &[u8], width_mm: f64) -> Drawing {
        let img = image::load_from_memory_with_format(png, image::ImageFormat::Png)
            .expect("drawing is a PNG")
            .to_luma8();
        let px_per_mm = img.width() as f64 / width_mm;
        Drawing { img, px_per_mm }
    }

    /// Any dark pixel within `r_mm` of the canvas point.
    pub fn inked_near(&self, p: [f64; 2], r_mm: f64) -> bool {
        let (cx, cy) = (p[0] * self.px_per_mm, p[1] * self.px_per_mm);
        let r = (r_mm * self.px_per_mm).ceil() as i64;
        for dy in -r..=r {
            for dx in -r..=r {
                let (x, y) = (cx as i64 + dx, cy as i64 + dy);
                if x < 0 || y < 0 || x >= self.img.width() as i64 || y >= self.img.height() as i64 {
                    continue;
                }
                if self.img.get_pixel(x as u32, y as u32)[0] < 128 {
                    return true;
                }
            }
        }
        false
    }

    pub fn ink_pixels(&self) -> usize {
        self.img.pixels().filter(|p| p[0] < 128).count()
    }
}

/// Points every `step` mm along a polyline.
pub fn along(stroke: &[[f64; 2]], step: f64) -> Vec<[f64; 2]> {
    let mut out = vec![stroke[0]];
    for w in stroke.windows(2) {
        let d = ((w[1][0] - w[0][0]).powi(2) + (w[1][1] - w[0][1]).powi(2)).sqrt();
        let n = (d / step).ceil().max(1.0) as usize;
        for i in 1..=n {
            let t = i as f64 / n as f64;
            out.push([w[0][0] + t * (w[1][0] - w[0][0]), w[0][1] + t * (w[1][1] - w[0][1])]);
        }
    }
    out
}
