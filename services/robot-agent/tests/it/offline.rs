//! `robot-agent plan` as a library call: plan.json in, trajectory.json + drawing.png out, and
//! precise errors for plans that cannot be drawn.

use painter_proto::plan::{Canvas, CanvasPlan, PlanStats, SketchFrame};
use robot_agent::MotionConfig;
use robot_agent::{PlanJob, PlanLimits, plan_command};

fn job(plan: std::path::PathBuf, out: std::path::PathBuf) -> PlanJob {
    PlanJob { plan, out, motion: MotionConfig::default(), limits: PlanLimits::default() }
}

fn plan_json(strokes: Vec<Vec<[f64; 2]>>, w: f64, h: f64) -> String {
    let plan = CanvasPlan {
        canvas: Canvas { width_mm: w, height_mm: h },
        home_mm: [0.0, 0.0],
        sketch: SketchFrame {
            width_px: 512,
            height_px: 512,
            mm_per_px: 0.4,
            offset_mm: [0.0, 0.0],
        },
        strokes,
        stats: PlanStats::default(),
    };
    serde_json::to_string(&plan).unwrap()
}

#[test]
fn plan_command_writes_the_trajectory_contract_and_the_drawing() {
    let dir = tempfile::tempdir().unwrap();
    let input = dir.path().join("plan.json");
    let strokes = vec![
        vec![[30.0, 30.0], [100.0, 40.0], [150.0, 90.0], [120.0, 160.0]],
        vec![[60.0, 200.0], [140.0, 220.0]],
    ];
    std::fs::write(&input, plan_json(strokes, 210.0, 297.0)).unwrap();
    let out = dir.path().join("out");
    plan_command(&job(input, out.clone())).unwrap();
    let png = std::fs::read(out.join("drawing.png")).unwrap();
    let img = image::load_from_memory(&png).unwrap().to_luma8();
    assert_eq!((img.width(), img.height()), (840, 1188));
    let dark = img.pixels().filter(|p| p.0[0] < 128).count();
    assert!(dark > 1000, "drawing has {dark} dark pixels");
    let j: serde_json::Value =
        serde_json::from_slice(&std::fs::read(out.join("trajectory.json")).unwrap()).unwrap();
    assert_eq!(j["model"], "arm95");
    let dt = j["dt_s"].as_f64().unwrap();
    assert!((dt - 0.004).abs() < 1e-12);
    let n = j["joints"].as_array().unwrap().len();
    assert!(n > 100);
    assert_eq!(j["joints"][0].as_array().unwrap().len(), 6);
    assert_eq!(j["tcp"].as_array().unwrap().len(), n);
    assert_eq!(j["tcp"][0].as_array().unwrap().len(), 3);
    assert_eq!(j["pen_down"].as_array().unwrap().len(), n);
    let duration = j["duration_s"].as_f64().unwrap();
    assert!((duration - (n - 1) as f64 * dt).abs() < 1e-9);
    assert!(j["lower_bound_s"].as_f64().unwrap() <= duration);
    // An optimistic stop-and-go estimate: few long segments gain little from blending.
    assert!(j["stop_and_go_s"].as_f64().unwrap() > j["lower_bound_s"].as_f64().unwrap());
    let normal: Vec<f64> =
        j["board"]["normal"].as_array().unwrap().iter().map(|v| v.as_f64().unwrap()).collect();
    assert!((normal[2] + 1.0).abs() < 1e-9, "default board normal points down into the table");
    assert_eq!(j["board"]["origin"].as_array().unwrap().len(), 3);
    assert_eq!(j["calibrated"], false);
}

#[test]
fn undrawable_plans_fail_with_the_reason() {
    let dir = tempfile::tempdir().unwrap();
    let input = dir.path().join("plan.json");
    std::fs::write(
        &input,
        plan_json(vec![vec![[10.0, 10.0]], vec![[10.0, 10.0], [10.0, 400.0]]], 210.0, 297.0),
    )
    .unwrap();
    let e = plan_command(&PlanJob {
        plan: input.clone(),
        out: dir.path().join("o"),
        motion: MotionConfig::default(),
        limits: PlanLimits::default(),
    })
    .map_err(anyhow::Error::from)
    .unwrap_err();
    let msg = format!("{e:#}");
    assert!(msg.contains("stroke 1 point 1") && msg.contains("outside"), "{msg}");
    assert!(!dir.path().join("o").join("trajectory.json").exists());

    std::fs::write(&input, plan_json(vec![vec![[10.0, 10.0]]], 400.0, 297.0)).unwrap();
    let e = plan_command(&PlanJob {
        plan: input.clone(),
        out: dir.path().join("o"),
        motion: MotionConfig::default(),
        limits: PlanLimits::default(),
    })
    .map_err(anyhow::Error::from)
    .unwrap_err();
    assert!(format!("{e:#}").contains("does not fit"), "{e:#}");

    std::fs::write(&input, "{ not json").unwrap();
    let e = plan_command(&PlanJob {
        plan: input,
        out: dir.path().join("o"),
        motion: MotionConfig::default(),
        limits: PlanLimits::default(),
    })
    .map_err(anyhow::Error::from)
    .unwrap_err();
    assert!(format!("{e:#}").contains("parsing"), "{e:#}");
}

/// A plan `serve` would refuse is refused here too, before any planning work or before any
/// sample, naming the flag: checked offline, it is what the arm will take.
#[test]
fn plans_over_the_serve_limits_are_refused_with_the_flag() {
    let dir = tempfile::tempdir().unwrap();
    let input = dir.path().join("plan.json");
    let out = dir.path().join("o");
    let short = |i: usize| vec![[10.0 + i as f64 % 150.0, 10.0], [10.0 + i as f64 % 150.0, 20.0]];
    std::fs::write(&input, plan_json((0..12).map(short).collect(), 210.0, 297.0)).unwrap();
    let strict = |limits: PlanLimits| PlanJob { limits, ..job(input.clone(), out.clone()) };
    let e = plan_command(&strict(PlanLimits { max_strokes: 10, ..PlanLimits::default() }))
        .unwrap_err()
        .to_string();
    assert!(e.contains("strokes: 12") && e.contains("--max-strokes"), "{e}");
    let e = plan_command(&strict(PlanLimits { max_points: 20, ..PlanLimits::default() }))
        .unwrap_err()
        .to_string();
    assert!(e.contains("points: 24") && e.contains("--max-points"), "{e}");
    let e = plan_command(&strict(PlanLimits { max_duration_s: 1.0, ..PlanLimits::default() }))
        .map_err(anyhow::Error::from)
        .unwrap_err();
    assert!(format!("{e:#}").contains("too long"), "{e:#}");
    assert!(!out.join("trajectory.json").exists(), "nothing written for a refused plan");
    // Within the defaults, the same plan is planned.
    plan_command(&job(input, out.clone())).unwrap();
    assert!(out.join("trajectory.json").exists());
}
