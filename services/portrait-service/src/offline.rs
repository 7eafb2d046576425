//! `portrait-service plan PHOTO --out DIR`: the whole pipeline offline for one photo.
//!
//! Writes `face.png`, `sketch.png`, `plan.svg`, `plan.json` (the `CanvasPlan` contract)
//! and `timings.json` (`{"face", "sketch", "strokes", "planning"}` in ms) to DIR. A photo
//! that cannot be used (not an image, no face, …) is an error whose message says why.

use crate::model::SketchBackendChoice;
use crate::pipeline::canvas::{CanvasConfig, PlanConfig, plan_from_sketch};
use crate::pipeline::decode::DecodeLimits;
use crate::pipeline::face::{FaceConfig, HaarFaceDetector, detect_face};
use crate::pipeline::order::OrderConfig;
use crate::pipeline::sketch::{LocalSketchConfig, sketch_backend_from_env};
use crate::pipeline::strokes::{StrokeConfig, StrokeMode};
use anyhow::{Context, anyhow};
use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum StrokesArg {
    /// One stroke along the middle of each line (thinning + skeleton tracing).
    Centerline,
    /// The paper's outline tracing (findContours); draws each line twice.
    Contour,
}

#[derive(Debug, Clone, clap::Args)]
pub struct PlanArgs {
    /// The photo: JPEG, PNG or WebP.
    pub photo: PathBuf,
    /// Directory for face.png, sketch.png, plan.svg, plan.json and timings.json (created).
    #[arg(long, short)]
    pub out: PathBuf,
    /// Sketch backend: auto (Gemini if GEMINI_API_KEY is set, else local), local, or gemini
    /// (needs the key). A failed Gemini call falls back to local; timings.json says why.
    #[arg(long, value_enum)]
    pub backend: Option<SketchBackendChoice>,
    /// Stroke extraction.
    #[arg(long, value_enum, default_value_t = StrokesArg::Centerline)]
    pub strokes: StrokesArg,
    /// Canvas width in mm.
    #[arg(long, default_value_t = 210.0)]
    pub width_mm: f64,
    /// Canvas height in mm.
    #[arg(long, default_value_t = 297.0)]
    pub height_mm: f64,
    /// Blank margin on every side, in mm.
    #[arg(long, default_value_t = 15.0)]
    pub margin_mm: f64,
    /// Pen home, x in mm (canvas origin top-left).
    #[arg(long, default_value_t = 0.0)]
    pub home_x_mm: f64,
    /// Pen home, y in mm (y down).
    #[arg(long, default_value_t = 0.0)]
    pub home_y_mm: f64,
    /// Work budget of the stroke-order search in ms (deterministic; see pipeline::order).
    #[arg(long, default_value_t = 40)]
    pub order_budget_ms: u64,
    /// Haar cascade XML for face detection.
    #[arg(long, env = "PAINTER_FACE_CASCADE")]
    pub cascade: Option<PathBuf>,
}

impl PlanArgs {
    fn plan_config(&self) -> PlanConfig {
        let base = PlanConfig::default();
        PlanConfig {
            strokes: StrokeConfig {
                mode: match self.strokes {
                    StrokesArg::Centerline => StrokeMode::Centerline,
                    StrokesArg::Contour => StrokeMode::Contour,
                },
                ..base.strokes
            },
            order: OrderConfig {
                time_budget: Duration::from_millis(self.order_budget_ms),
                ..base.order
            },
            canvas: CanvasConfig {
                width_mm: self.width_mm,
                height_mm: self.height_mm,
                margin_mm: self.margin_mm,
                home_mm: [self.home_x_mm, self.home_y_mm],
            },
        }
    }
}

fn ms(since: Instant) -> f64 {
    since.elapsed().as_secs_f64() * 1e3
}

async fn write(path: &Path, bytes: impl AsRef<[u8]>) -> anyhow::Result<()> {
    tokio::fs::write(path, bytes).await.with_context(|| format!("writing {}", path.display()))
}

fn png(img: &image::GrayImage) -> anyhow::Result<Vec<u8>> {
    let mut buf = std::io::Cursor::new(Vec::new());
    img.write_to(&mut buf, image::ImageFormat::Png).context("encoding PNG")?;
    Ok(buf.into_inner())
}

/// Runs photo → face → sketch → strokes → order → canvas plan and writes the artifacts.
pub async fn plan_command(args: PlanArgs) -> anyhow::Result<()> {
    let cfg = args.plan_config();
    // Refuse a bad canvas before spending a Gemini call on it.
    cfg.canvas.validate().map_err(|e| anyhow!("invalid canvas: {e}"))?;
    let photo = args.photo.clone();
    let bytes = tokio::fs::read(&photo)
        .await
        .with_context(|| format!("cannot read {}", photo.display()))?;
    tokio::fs::create_dir_all(&args.out)
        .await
        .with_context(|| format!("cannot create {}", args.out.display()))?;

    let mut face_cfg = FaceConfig::default();
    if let Some(c) = &args.cascade {
        face_cfg.cascade_path = c.clone();
    }
    let t = Instant::now();
    let face = tokio::task::spawn_blocking(move || {
        let detector = HaarFaceDetector::new(face_cfg)?;
        detect_face(&bytes, &DecodeLimits::default(), &detector)
    })
    .await
    .context("face detection task")?
    .map_err(|e| anyhow!("{}: {e}", photo.display()))?;
    let face_ms = ms(t);
    write(&args.out.join("face.png"), png(&face.crop)?).await?;

    let choice = args.backend.unwrap_or_default();
    let setup = sketch_backend_from_env(choice, LocalSketchConfig::default())
        .map_err(|e| anyhow!("sketch backend: {e}"))?;
    let t = Instant::now();
    let sketch = setup
        .backend
        .sketch(&face.crop)
        .await
        .map_err(|e| anyhow!("sketch ({}): {e}", setup.backend.name()))?;
    let sketch_ms = ms(t);
    if let Some(reason) = &sketch.fallback_reason {
        tracing::warn!(%reason, "sketch came from the local fallback");
    }
    write(&args.out.join("sketch.png"), png(&sketch.image)?).await?;

    let image = sketch.image.clone();
    let planned = tokio::task::spawn_blocking(move || plan_from_sketch(&image, &cfg))
        .await
        .context("planning task")?
        .map_err(|e| anyhow!("planning failed ({}): {e}", e.code()))?;
    write(&args.out.join("plan.svg"), &planned.svg).await?;
    write(
        &args.out.join("plan.json"),
        serde_json::to_string_pretty(&planned.plan).context("serialising plan.json")?,
    )
    .await?;
    let timings = serde_json::json!({
        "face": face_ms,
        "sketch": sketch_ms,
        "strokes": planned.strokes_ms,
        "planning": planned.planning_ms,
    });
    write(
        &args.out.join("timings.json"),
        serde_json::to_string_pretty(&timings).context("serialising timings.json")?,
    )
    .await?;
    let st = &planned.plan.stats;
    tracing::info!(
        out = %args.out.display(),
        backend = %sketch.backend,
        strokes = st.strokes,
        pen_lifts = st.pen_lifts,
        pen_down_mm = st.pen_down_mm,
        pen_up_mm = st.pen_up_mm,
        pen_up_mm_greedy = st.pen_up_mm_greedy,
        face_ms,
        sketch_ms,
        strokes_ms = planned.strokes_ms,
        planning_ms = planned.planning_ms,
        "plan written"
    );
    Ok(())
}
