//! Portrait-like test plans: smooth random curves with RDP-like point spacing, greedily ordered.
//! Shared by the motion tests and the motion benchmark.

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

/// Smooth random curves (a random walk on the heading with momentum, RDP-like 1–3 mm point
/// spacing), greedily ordered from the top-left like the portrait-service does.
pub fn portrait(strokes: usize, points: usize, w: f64, h: f64, seed: u64) -> Vec<Vec<[f64; 2]>> {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let mut lens: Vec<usize> = (0..strokes).map(|_| rng.random_range(5..60)).collect();
    let total: usize = lens.iter().sum();
    for l in lens.iter_mut() {
        *l = (*l * points / total).max(2);
    }
    let mut diff = points as i64 - lens.iter().sum::<usize>() as i64;
    let mut i = 0;
    while diff != 0 {
        if diff > 0 {
            lens[i % strokes] += 1;
            diff -= 1;
        } else if lens[i % strokes] > 2 {
            lens[i % strokes] -= 1;
            diff += 1;
        }
        i += 1;
    }
    let mut out: Vec<Vec<[f64; 2]>> = Vec::new();
    for &n in &lens {
        let (mut x, mut y) = (rng.random_range(30.0..w - 30.0), rng.random_range(30.0..h - 30.0));
        let mut heading: f64 = rng.random_range(0.0..std::f64::consts::TAU);
        let mut turn: f64 = 0.0;
        let mut s = Vec::with_capacity(n);
        for _ in 0..n {
            s.push([x.clamp(5.0, w - 5.0), y.clamp(5.0, h - 5.0)]);
            turn = 0.9 * turn + rng.random_range(-0.06..0.06);
            heading += turn;
            let step = rng.random_range(1.0..3.0);
            x += step * heading.cos();
            y += step * heading.sin();
            if !(5.0..w - 5.0).contains(&x) || !(5.0..h - 5.0).contains(&y) {
                heading += std::f64::consts::PI;
            }
        }
        out.push(s);
    }
    // Greedy nearest-neighbour order with reversal.
    let mut ordered = Vec::with_capacity(out.len());
    let mut cur = [0.0, 0.0];
    while !out.is_empty() {
        let (mut best, mut rev, mut bd) = (0, false, f64::INFINITY);
        for (k, s) in out.iter().enumerate() {
            let d0 = (s[0][0] - cur[0]).hypot(s[0][1] - cur[1]);
            let d1 = (s[s.len() - 1][0] - cur[0]).hypot(s[s.len() - 1][1] - cur[1]);
            if d0 < bd {
                (best, rev, bd) = (k, false, d0);
            }
            if d1 < bd {
                (best, rev, bd) = (k, true, d1);
            }
        }
        let mut s = out.swap_remove(best);
        if rev {
            s.reverse();
        }
        cur = s[s.len() - 1];
        ordered.push(s);
    }
    ordered
}
