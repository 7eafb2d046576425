#[path = "../tests/it/support/portrait.rs"]
mod portrait;
use robot_agent::{MotionConfig, MotionPlanner, PenOverrides};
fn main() {
    let planner = MotionPlanner::new(&MotionConfig::default()).unwrap();
    let [w, h] = planner.canvas_mm();
    let mut fails = 0;
    let mut n = 0;
    let mut total = 0.0;
    let mut worst = 0.0f64;
    for seed in 0..60u64 {
        for (s, p) in [(30usize, 1200usize), (60, 2500), (120, 4000)] {
            n += 1;
            let plan = portrait::portrait(s, p, w, h, seed);
            match planner.plan(&plan, [0.0, 0.0], &PenOverrides::default()) {
                Ok(t) => {
                    total += t.duration_s;
                    let l = planner.limits();
                    let q = &t.joints;
                    let inv = 1.0 / (t.dt_s * t.dt_s);
                    for i in 1..q.len() - 1 {
                        for j in 0..6 {
                            let a = ((q[i + 1][j] - 2.0 * q[i][j] + q[i - 1][j]) * inv).abs()
                                / l.acceleration[j];
                            if a > worst {
                                worst = a;
                            }
                        }
                    }
                }
                Err(e) => {
                    fails += 1;
                    eprintln!("seed {seed} {s}/{p}: {e}");
                }
            }
        }
    }
    for lim in [0.3, 1.0] {
        let pl = MotionPlanner::new(&MotionConfig { limit_scale: lim, ..MotionConfig::default() })
            .unwrap();
        for seed in 100..120u64 {
            n += 1;
            let plan = portrait::portrait(40, 1500, w, h, seed);
            if let Err(e) = pl.plan(&plan, [105.0, 150.0], &PenOverrides::default()) {
                fails += 1;
                eprintln!("scale {lim} seed {seed}: {e}");
            }
        }
    }
    println!(
        "{fails} of {n} refused; total duration {total:.1} s; worst sample acceleration {worst:.4} of the limit"
    );
}
