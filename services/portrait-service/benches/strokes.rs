//! Stroke extraction on a dense, line-portrait-like 1024² sketch (3–5 px anti-aliased
//! lines): centreline (ours) against the paper's contour baseline. One thread.

use criterion::{Criterion, criterion_group, criterion_main};
use portrait_service::pipeline::strokes::synth::portrait_like;
use portrait_service::pipeline::strokes::{StrokeConfig, StrokeMode, extract_strokes, thin};
use std::hint::black_box;

fn bench(c: &mut Criterion) {
    let _ = opencv::core::set_num_threads(1);
    let (img, truth) = portrait_like(1024, 1);
    let centre = StrokeConfig::default();
    let contour = StrokeConfig { mode: StrokeMode::Contour, ..StrokeConfig::default() };
    let s = extract_strokes(&img, &centre);
    let len: f64 = s.iter().map(|p| portrait_service::pipeline::strokes::geom::length(p)).sum();
    let cs = extract_strokes(&img, &contour);
    let clen: f64 = cs.iter().map(|p| portrait_service::pipeline::strokes::geom::length(p)).sum();
    eprintln!(
        "portrait_like 1024: true length {truth:.0} px; centreline {} strokes {len:.0} px \
         ({:.3}×); contour {} strokes {clen:.0} px ({:.3}×)",
        s.len(),
        len / truth,
        cs.len(),
        clen / truth
    );
    if std::env::var_os("CPU_PROFILE").is_some() {
        // CPU time (not wall time) per stage: the shared VM's load makes wall time noisy.
        fn cpu_ms() -> f64 {
            let s = std::fs::read_to_string("/proc/thread-self/stat").unwrap();
            let f: Vec<&str> = s.rsplit(')').next().unwrap().split_whitespace().collect();
            (f[11].parse::<f64>().unwrap() + f[12].parse::<f64>().unwrap()) * 10.0
        }
        let reps = 40;
        let t0 = cpu_ms();
        let mut last = None;
        for _ in 0..reps {
            let mut p = thin::Padded::from_gray(&img, 128);
            let r = thin::thin(&mut p);
            last = Some((p, r));
        }
        let t1 = cpu_ms();
        let (p, (ink, sk)) = last.unwrap();
        let g = portrait_service::pipeline::strokes::graph::GraphConfig {
            width: ink as f64 / sk.len() as f64,
            spur_widths: 1.5,
            min_spur_px: 3.0,
            max_turn_deg: 45.0,
            join_gap_px: 4.0,
        };
        for _ in 0..reps {
            let mut q = p.clone();
            black_box(portrait_service::pipeline::strokes::graph::trace(&mut q, &sk, &g));
        }
        let t2 = cpu_ms();
        for _ in 0..reps {
            black_box(extract_strokes(&img, &centre));
        }
        let t3 = cpu_ms();
        eprintln!(
            "CPU ms/iter: thin {:.2} trace {:.2} full {:.2}",
            (t1 - t0) / reps as f64,
            (t2 - t1) / reps as f64,
            (t3 - t2) / reps as f64
        );
    }
    let mut g = c.benchmark_group("strokes_1024");
    g.sample_size(30);
    g.bench_function("centerline", |b| b.iter(|| extract_strokes(black_box(&img), &centre)));
    g.bench_function("thinning_only", |b| {
        b.iter(|| {
            let mut p = thin::Padded::from_gray(black_box(&img), 128);
            thin::thin(&mut p)
        })
    });
    g.bench_function("contour_paper", |b| b.iter(|| extract_strokes(black_box(&img), &contour)));
    g.finish();
}

criterion_group!(benches, bench);
criterion_main!(benches);
