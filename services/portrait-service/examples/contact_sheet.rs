//! Contact sheet of the local generator: one row per photo with the photo, the classical local
//! sketch on the Haar crop (the generator before the learned one), the learned local sketch,
//! and the robot's drawing of the learned sketch (`robot-agent plan` on its plan.json).
//!
//! usage: contact_sheet OUT.png WORK_DIR ROBOT_AGENT_BIN PHOTO...
//! A photo without a usable face gets its row with the refusal shown as grey cells.

use std::path::{Path, PathBuf};
use std::process::Command;

use anyhow::{Context, bail};
use image::{GrayImage, Rgb, RgbImage, imageops::FilterType};
use portrait_service::pipeline::{
    canvas::{PlanConfig, plan_from_sketch},
    decode::DecodeLimits,
    face::{FaceConfig, HaarFaceDetector, LearnedFaceDetector, detect_face},
    sketch::{LocalSketchConfig, LocalStyle, local_sketch},
};

const CELL: u32 = 300;
const GAP: u32 = 6;

fn fit(img: &RgbImage) -> RgbImage {
    let (w, h) = img.dimensions();
    let k = f64::from(CELL) / f64::from(w.max(h));
    let (nw, nh) = (((f64::from(w) * k) as u32).max(1), ((f64::from(h) * k) as u32).max(1));
    let small = image::imageops::resize(img, nw, nh, FilterType::Triangle);
    let mut cell = RgbImage::from_pixel(CELL, CELL, Rgb([255, 255, 255]));
    image::imageops::overlay(
        &mut cell,
        &small,
        i64::from((CELL - nw) / 2),
        i64::from((CELL - nh) / 2),
    );
    cell
}

fn gray_cell(g: &GrayImage) -> RgbImage {
    fit(&image::DynamicImage::ImageLuma8(g.clone()).to_rgb8())
}

fn refused() -> RgbImage {
    RgbImage::from_pixel(CELL, CELL, Rgb([205, 205, 205]))
}

fn robot_drawing(robot: &Path, work: &Path, sketch: &GrayImage) -> anyhow::Result<RgbImage> {
    let planned = plan_from_sketch(sketch, &PlanConfig::default()).context("planning")?;
    std::fs::create_dir_all(work)?;
    let plan = work.join("plan.json");
    std::fs::write(&plan, serde_json::to_vec(&planned.plan)?)?;
    let st = Command::new(robot)
        .arg("plan")
        .arg(&plan)
        .arg("--out")
        .arg(work)
        .status()
        .with_context(|| format!("running {}", robot.display()))?;
    if !st.success() {
        bail!("robot-agent plan failed: {st}");
    }
    let s = &planned.plan.stats;
    tracing::info!(strokes = s.strokes, pen_down_mm = s.pen_down_mm, "planned");
    Ok(image::open(work.join("drawing.png")).context("drawing.png")?.to_rgb8())
}

fn main() -> anyhow::Result<()> {
    tracing_subscriber::fmt().with_writer(std::io::stderr).init();
    let args: Vec<String> = std::env::args().skip(1).collect();
    if args.len() < 4 {
        bail!("usage: contact_sheet OUT.png WORK_DIR ROBOT_AGENT_BIN PHOTO...");
    }
    let (out, work, robot) =
        (PathBuf::from(&args[0]), PathBuf::from(&args[1]), PathBuf::from(&args[2]));
    let haar = HaarFaceDetector::new(FaceConfig::default())?;
    let learned = LearnedFaceDetector::new(FaceConfig::default())?;
    let dog = LocalSketchConfig { style: LocalStyle::Dog, ..LocalSketchConfig::default() };
    let new = LocalSketchConfig::default();
    let limits = DecodeLimits::default();
    let mut rows = Vec::new();
    for (i, photo) in args[3..].iter().enumerate() {
        let bytes = std::fs::read(photo).with_context(|| photo.clone())?;
        let shown = image::load_from_memory(&bytes).with_context(|| photo.clone())?.to_rgb8();
        let old = match detect_face(&bytes, &limits, &haar) {
            Ok(f) => gray_cell(&local_sketch(&f.crop, &dog)),
            Err(e) => {
                tracing::info!(photo, error = %e, "haar: refused");
                refused()
            }
        };
        let (newc, robotc) = match detect_face(&bytes, &limits, &learned) {
            Ok(f) => {
                let s = local_sketch(&f.crop, &new);
                let r = robot_drawing(&robot, &work.join(format!("{i}")), &s)?;
                (gray_cell(&s), fit(&r))
            }
            Err(e) => {
                tracing::info!(photo, error = %e, "learned: refused");
                (refused(), refused())
            }
        };
        rows.push([fit(&shown), old, newc, robotc]);
    }
    let n = rows.len() as u32;
    let mut sheet =
        RgbImage::from_pixel(4 * CELL + 5 * GAP, n * CELL + (n + 1) * GAP, Rgb([60, 60, 60]));
    for (r, row) in rows.iter().enumerate() {
        for (c, cell) in row.iter().enumerate() {
            let x = GAP + c as u32 * (CELL + GAP);
            let y = GAP + r as u32 * (CELL + GAP);
            image::imageops::overlay(&mut sheet, cell, i64::from(x), i64::from(y));
        }
    }
    sheet.save(&out).with_context(|| out.display().to_string())?;
    Ok(())
}
