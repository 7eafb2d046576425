//! Stroke ordering on strokes extracted from portrait-like sketches, in canvas mm:
//! 300 strokes (one portrait) and 3,000 strokes (a sheet of seven). One thread.

use criterion::{Criterion, criterion_group, criterion_main};
use portrait_service::pipeline::Polyline;
use portrait_service::pipeline::canvas::{CanvasConfig, fit, to_mm};
use portrait_service::pipeline::order::{OrderConfig, order_strokes};
use portrait_service::pipeline::strokes::synth::portrait_like;
use portrait_service::pipeline::strokes::{StrokeConfig, extract_strokes};
use std::hint::black_box;
use std::time::Duration;

/// `n` strokes in mm from `tiles` portrait-like sketches laid side by side.
fn instance(n: usize, tiles: u32) -> Vec<Polyline> {
    let mut all = Vec::new();
    for t in 0..tiles {
        let (img, _) = portrait_like(1024, 100 + u64::from(t));
        let mut s = extract_strokes(&img, &StrokeConfig::default());
        let (dx, dy) = (f64::from(t % 3) * 1024.0, f64::from(t / 3) * 1024.0);
        for p in &mut s {
            for q in p.iter_mut() {
                q[0] += dx;
                q[1] += dy;
            }
        }
        all.extend(s);
    }
    all.truncate(n);
    let cols = tiles.min(3);
    let rows = tiles.div_ceil(3);
    let frame = fit(1024 * cols, 1024 * rows, &CanvasConfig::default());
    to_mm(&frame, &all)
}

fn bench(c: &mut Criterion) {
    let cases = [(300usize, 1u32), (3000, 7)];
    let mut g = c.benchmark_group("order");
    g.sample_size(20);
    for (n, tiles) in cases {
        let strokes = instance(n, tiles);
        let cfg = OrderConfig::default();
        let o = order_strokes(strokes.clone(), [0.0, 0.0], &cfg);
        let long = order_strokes(
            strokes.clone(),
            [0.0, 0.0],
            &OrderConfig {
                time_budget: Duration::from_secs(5),
                max_evals_per_stroke: u64::MAX,
                ..OrderConfig::default()
            },
        );
        eprintln!(
            "{n} strokes: input {:.0} mm, greedy {:.0} mm, ours {:.0} mm ({:+.1}% vs greedy), \
             5 s budget {:.0} mm (ours {:+.1}% above it), lifts {}",
            o.pen_up_input,
            o.pen_up_greedy,
            o.pen_up,
            100.0 * (o.pen_up / o.pen_up_greedy - 1.0),
            long.pen_up,
            100.0 * (o.pen_up / long.pen_up - 1.0),
            o.pen_lifts
        );
        g.bench_function(format!("ours_{n}"), |b| {
            b.iter(|| order_strokes(black_box(strokes.clone()), [0.0, 0.0], &cfg))
        });
        let greedy_only = OrderConfig { time_budget: Duration::ZERO, ..OrderConfig::default() };
        g.bench_function(format!("greedy_{n}"), |b| {
            b.iter(|| order_strokes(black_box(strokes.clone()), [0.0, 0.0], &greedy_only))
        });
    }
    g.finish();
}

criterion_group!(benches, bench);
criterion_main!(benches);
