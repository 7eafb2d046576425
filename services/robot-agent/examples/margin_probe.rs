//! How much headroom the planning margin leaves: plans 220 random portrait-like plans (180 at
//! the default limit scale in three sizes, 20 more each at limit scale 0.3 and 1 from another
//! home) and prints how many were refused, their total drawing time and the highest joint
//! acceleration of any sample as a share of its limit. `cargo run --release --example
//! margin_probe` after changing `ACC_MARGIN` or a grid spacing (numbers in docs/benchmarks.md).

// Joint loops index several parallel arrays at once.
#![allow(clippy::needless_range_loop)]

#[path = "../tests/it/support/portrait.rs"]
mod portrait;

use robot_agent::{JOINTS, MotionConfig, MotionPlanner, PenOverrides, Trajectory};

/// The highest |Δ²q/dt²| of any joint and sample as a share of that joint's limit.
fn peak_acceleration_share(planner: &MotionPlanner, t: &Trajectory) -> f64 {
    let lim = planner.limits();
    let q = &t.joints;
    let inv = 1.0 / (t.dt_s * t.dt_s);
    let mut worst = 0.0f64;
    for i in 1..q.len().saturating_sub(1) {
        for j in 0..JOINTS {
            let a = ((q[i + 1][j] - 2.0 * q[i][j] + q[i - 1][j]) * inv).abs();
            worst = worst.max(a / lim.acceleration[j]);
        }
    }
    worst
}

fn main() {
    let pen = PenOverrides::default();
    let planner = MotionPlanner::new(&MotionConfig::default()).expect("default planner");
    let [w, h] = planner.canvas_mm();
    let (mut refused, mut plans, mut total_s, mut worst) = (0, 0, 0.0, 0.0f64);
    for seed in 0..60u64 {
        for (strokes, points) in [(30usize, 1200usize), (60, 2500), (120, 4000)] {
            plans += 1;
            let plan = portrait::portrait(strokes, points, w, h, seed);
            match planner.plan(&plan, [0.0, 0.0], &pen) {
                Ok(t) => {
                    total_s += t.duration_s;
                    worst = worst.max(peak_acceleration_share(&planner, &t));
                }
                Err(e) => {
                    refused += 1;
                    eprintln!("seed {seed}, {strokes} strokes / {points} points: {e}");
                }
            }
        }
    }
    for scale in [0.3, 1.0] {
        let cfg = MotionConfig { limit_scale: scale, ..MotionConfig::default() };
        let scaled = MotionPlanner::new(&cfg).expect("scaled planner");
        for seed in 100..120u64 {
            plans += 1;
            let plan = portrait::portrait(40, 1500, w, h, seed);
            match scaled.plan(&plan, [105.0, 150.0], &pen) {
                Ok(t) => worst = worst.max(peak_acceleration_share(&scaled, &t)),
                Err(e) => {
                    refused += 1;
                    eprintln!("limit scale {scale}, seed {seed}: {e}");
                }
            }
        }
    }
    eprintln!(
        "{refused} of {plans} refused; drawing time of the first 180: {total_s:.1} s; \
         highest sample joint acceleration {worst:.4} of its limit"
    );
}
