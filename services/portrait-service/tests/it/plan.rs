//! Planning end to end: sketch → plan (canvas fit, stats, SVG), and the offline `plan`
//! command from a photo to the five artifacts.

use painter_proto::plan::CanvasPlan;
use portrait_service::SketchBackendChoice;
use portrait_service::offline::{PlanArgs, StrokesArg, plan_command};
use portrait_service::pipeline::canvas::{CanvasConfig, PlanConfig, PlanError, plan_from_sketch};
use portrait_service::pipeline::order::travel;
use portrait_service::pipeline::strokes::geom::length;
use portrait_service::pipeline::strokes::synth::{SynthSketch, circle, portrait_like};
use portrait_service::pipeline::svg::plan_svg;
use std::path::PathBuf;

/// Minimal well-formedness check: tags nest and close, attributes are quoted.
fn assert_xmlish(svg: &str) -> Vec<String> {
    let mut stack: Vec<String> = Vec::new();
    let mut ids = Vec::new();
    let mut rest = svg;
    while let Some(start) = rest.find('<') {
        let end = rest[start..].find('>').expect("unclosed tag") + start;
        let tag = &rest[start + 1..end];
        rest = &rest[end + 1..];
        if tag.starts_with('?') {
            assert!(tag.ends_with('?'));
            continue;
        }
        assert_eq!(tag.matches('"').count() % 2, 0, "unbalanced quotes in <{tag}>");
        if let Some(name) = tag.strip_prefix('/') {
            assert_eq!(stack.pop().as_deref(), Some(name.trim()), "mismatched </{name}>");
            continue;
        }
        let name = tag.split_whitespace().next().unwrap().trim_end_matches('/').to_string();
        if let Some(i) = tag.find("id=\"") {
            let v = &tag[i + 4..];
            ids.push(v[..v.find('"').unwrap()].to_string());
        }
        if !tag.ends_with('/') {
            stack.push(name);
        }
    }
    assert!(stack.is_empty(), "unclosed: {stack:?}");
    ids
}

fn check_plan(plan: &CanvasPlan, cfg: &CanvasConfig) {
    let m = cfg.margin_mm;
    for p in &plan.strokes {
        for q in p {
            assert!(q[0] >= m - 1e-9 && q[0] <= cfg.width_mm - m + 1e-9, "{q:?}");
            assert!(q[1] >= m - 1e-9 && q[1] <= cfg.height_mm - m + 1e-9, "{q:?}");
        }
    }
    let s = &plan.stats;
    assert_eq!(s.strokes, plan.strokes.len());
    assert_eq!(s.pen_lifts, plan.strokes.len() - 1);
    let down: f64 = plan.strokes.iter().map(|p| length(p)).sum();
    assert!((s.pen_down_mm - down).abs() < 1e-6);
    assert!((s.pen_up_mm - travel(&plan.strokes, plan.home_mm)).abs() < 1e-6);
    assert!(s.pen_up_mm <= s.pen_up_mm_greedy + 1e-9);
    assert!(s.pen_up_mm <= s.pen_up_mm_input + 1e-9);
}

#[test]
fn a_sketch_becomes_a_plan_inside_the_margins() {
    let (img, truth_px) = portrait_like(768, 21);
    let cfg = PlanConfig::default();
    let planned = plan_from_sketch(&img, &cfg).unwrap();
    let plan = &planned.plan;
    check_plan(plan, &cfg.canvas);
    assert_eq!(plan.canvas.width_mm, 210.0);
    assert_eq!((plan.sketch.width_px, plan.sketch.height_px), (768, 768));
    // Square sketch on A4 portrait: width-limited, centred vertically.
    assert!((plan.sketch.mm_per_px - 180.0 / 768.0).abs() < 1e-12);
    assert!((plan.sketch.offset_mm[1] - (297.0 - 180.0) / 2.0).abs() < 1e-9);
    // Pen-down close to the drawing's own length (overlaps only shorten it).
    let ratio = plan.stats.pen_down_mm / (truth_px * plan.sketch.mm_per_px);
    assert!((0.8..1.05).contains(&ratio), "pen-down / true = {ratio}");
    // Real-ish sketch: the search beats greedy by a clear margin.
    assert!(
        plan.stats.pen_up_mm < 0.9 * plan.stats.pen_up_mm_greedy,
        "{} vs greedy {}",
        plan.stats.pen_up_mm,
        plan.stats.pen_up_mm_greedy
    );
    let ids = assert_xmlish(&planned.svg);
    assert!(ids.contains(&"strokes".to_string()) && ids.contains(&"pen-up".to_string()));
    assert!(planned.svg.contains(r#"width="210mm""#));
    assert!(planned.svg.contains(r#"viewBox="0 0 210 297""#));
    assert_eq!(planned.svg.matches("<polyline").count(), plan.strokes.len());
    assert_eq!(planned.svg.matches("<line").count(), plan.strokes.len());
    // plan.json round-trips (to the last bit or so: serde_json parses floats fast, not exactly).
    let back = CanvasPlan::from_json(&serde_json::to_string(plan).unwrap()).unwrap();
    assert_eq!(back.strokes.len(), plan.strokes.len());
    assert_eq!(back.stats.strokes, plan.stats.strokes);
    for (a, b) in back.strokes.iter().zip(&plan.strokes) {
        assert_eq!(a.len(), b.len());
        for (p, q) in a.iter().zip(b) {
            assert!((p[0] - q[0]).abs() < 1e-9 && (p[1] - q[1]).abs() < 1e-9);
        }
    }
    // No degenerate strokes: every stroke is at least the speck length.
    let min_mm = cfg.strokes.min_stroke_len_px * plan.sketch.mm_per_px;
    assert!(plan.strokes.iter().all(|p| length(p) >= min_mm - 1e-9));
}

#[test]
fn the_aspect_ratio_is_kept_on_any_canvas() {
    let mut sk = SynthSketch::new(400, 100);
    sk.polyline(&[[10.0, 10.0], [390.0, 90.0]], 4.0, true);
    sk.polyline(&circle([200.0, 50.0], 30.0), 3.0, true);
    let img = sk.image();
    for canvas in [
        CanvasConfig::default(),
        CanvasConfig { width_mm: 600.0, height_mm: 400.0, margin_mm: 40.0, home_mm: [600.0, 0.0] },
    ] {
        let cfg = PlanConfig { canvas, ..PlanConfig::default() };
        let plan = plan_from_sketch(&img, &cfg).unwrap().plan;
        check_plan(&plan, &canvas);
        let f = plan.sketch;
        let (w, h) = (400.0 * f.mm_per_px, 100.0 * f.mm_per_px);
        let (aw, ah) =
            (canvas.width_mm - 2.0 * canvas.margin_mm, canvas.height_mm - 2.0 * canvas.margin_mm);
        assert!((w - aw).abs() < 1e-9 || (h - ah).abs() < 1e-9, "one side fills the area");
        assert!(w <= aw + 1e-9 && h <= ah + 1e-9);
        assert!((f.offset_mm[0] - (canvas.width_mm - w) / 2.0).abs() < 1e-9);
        assert!((f.offset_mm[1] - (canvas.height_mm - h) / 2.0).abs() < 1e-9);
        assert_eq!(plan.home_mm, canvas.home_mm);
        // The first stroke starts nearest the home corner it can.
        assert_eq!(plan.strokes.len(), 2);
    }
}

#[test]
fn blank_sketches_and_bad_canvases_are_typed_errors() {
    let white = image::GrayImage::from_pixel(300, 300, image::Luma([255]));
    let e = plan_from_sketch(&white, &PlanConfig::default()).unwrap_err();
    assert!(matches!(e, PlanError::EmptySketch));
    assert_eq!(e.code(), "empty_sketch");
    let (img, _) = portrait_like(128, 1);
    let bad = PlanConfig {
        canvas: CanvasConfig { margin_mm: 200.0, ..CanvasConfig::default() },
        ..PlanConfig::default()
    };
    let e = plan_from_sketch(&img, &bad).unwrap_err();
    assert_eq!(e.code(), "invalid_canvas");
}

#[test]
fn svg_of_an_empty_plan_is_still_valid() {
    let plan = CanvasPlan {
        canvas: painter_proto::plan::Canvas { width_mm: 100.0, height_mm: 50.0 },
        home_mm: [0.0, 0.0],
        sketch: painter_proto::plan::SketchFrame {
            width_px: 1,
            height_px: 1,
            mm_per_px: 1.0,
            offset_mm: [0.0, 0.0],
        },
        strokes: vec![],
        stats: Default::default(),
    };
    let ids = assert_xmlish(&plan_svg(&plan));
    assert!(ids.contains(&"strokes".to_string()) && ids.contains(&"pen-up".to_string()));
}

fn fixture(name: &str) -> PathBuf {
    crate::support::fixture(name)
}

fn args(photo: PathBuf, out: PathBuf) -> PlanArgs {
    PlanArgs {
        photo,
        out,
        backend: Some(SketchBackendChoice::Local),
        strokes: StrokesArg::Centerline,
        width_mm: 210.0,
        height_mm: 297.0,
        margin_mm: 15.0,
        home_x_mm: 0.0,
        home_y_mm: 0.0,
        order_budget_ms: 40,
        cascade: None,
    }
}

#[tokio::test]
async fn the_plan_command_writes_all_artifacts() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("out");
    plan_command(args(fixture("matplotlib_grace_hopper.jpg"), out.clone())).await.unwrap();
    for f in ["face.png", "sketch.png", "plan.svg", "plan.json", "timings.json"] {
        assert!(out.join(f).is_file(), "{f} missing");
    }
    let plan =
        CanvasPlan::from_json(&std::fs::read_to_string(out.join("plan.json")).unwrap()).unwrap();
    check_plan(&plan, &CanvasConfig::default());
    assert!(plan.stats.strokes > 10);
    let t: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("timings.json")).unwrap()).unwrap();
    for k in ["face", "sketch", "strokes", "planning"] {
        assert!(t[k].as_f64().is_some_and(|v| v >= 0.0), "timings.{k}: {t}");
    }
    assert_eq!(t.as_object().unwrap().len(), 4);
    let svg = std::fs::read_to_string(out.join("plan.svg")).unwrap();
    assert_xmlish(&svg);
    image::open(out.join("sketch.png")).unwrap();
    image::open(out.join("face.png")).unwrap();
}

#[tokio::test]
async fn a_bad_photo_is_a_clear_error() {
    let dir = tempfile::tempdir().unwrap();
    let text = dir.path().join("notes.jpg");
    std::fs::write(&text, "not a photo at all").unwrap();
    let e = plan_command(args(text, dir.path().join("out"))).await.unwrap_err();
    let msg = format!("{e:#}");
    assert!(msg.contains("notes.jpg") && msg.to_lowercase().contains("photo"), "{msg}");
    let missing =
        plan_command(args(dir.path().join("nope.jpg"), dir.path().join("o2"))).await.unwrap_err();
    assert!(format!("{missing:#}").contains("nope.jpg"));
}
