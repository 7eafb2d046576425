//! Exports the 300-stroke benchmark instance for the offline LKH-3 comparison
//! (`docs/bench-notes/lkh_compare.py`) and prints our results on it. Ignored: it writes a
//! file and runs a long-budget search; run with `--ignored --nocapture`.

use portrait_service::pipeline::canvas::{CanvasConfig, fit, to_mm};
use portrait_service::pipeline::order::{OrderConfig, order_strokes};
use portrait_service::pipeline::strokes::synth::portrait_like;
use portrait_service::pipeline::strokes::{StrokeConfig, extract_strokes};
use std::time::Duration;

#[test]
#[ignore = "writes target/order_instance_300.json for the LKH comparison"]
fn export_instance_for_lkh() {
    // Same instance as benches/order.rs (`ours_300`).
    let (img, _) = portrait_like(1024, 100);
    let mut s = extract_strokes(&img, &StrokeConfig::default());
    s.truncate(300);
    let frame = fit(1024, 1024, &CanvasConfig::default());
    let strokes = to_mm(&frame, &s);
    let ours = order_strokes(strokes.clone(), [0.0, 0.0], &OrderConfig::default());
    let long = order_strokes(
        strokes.clone(),
        [0.0, 0.0],
        &OrderConfig {
            time_budget: Duration::from_secs(10),
            max_evals_per_stroke: u64::MAX,
            ..OrderConfig::default()
        },
    );
    let ends: Vec<[[f64; 2]; 2]> = strokes.iter().map(|p| [p[0], p[p.len() - 1]]).collect();
    let closed = strokes.iter().filter(|p| p.len() > 2 && p[0] == p[p.len() - 1]).count();
    assert_eq!(closed, 0, "the LKH model below handles open strokes only");
    let json = serde_json::json!({
        "home": [0.0, 0.0],
        "ends": ends,
        "greedy_mm": ours.pen_up_greedy,
        "ours_mm": ours.pen_up,
        "ours_10s_mm": long.pen_up,
    });
    let path = std::path::Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("../../target/order_instance_300.json");
    std::fs::write(&path, serde_json::to_string(&json).unwrap()).unwrap();
    eprintln!(
        "wrote {}: greedy {:.1} mm, ours {:.1} mm, ours 10 s {:.1} mm",
        path.display(),
        ours.pen_up_greedy,
        ours.pen_up,
        long.pen_up
    );
}
