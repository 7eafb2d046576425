//! Stroke ordering: exact on small cases (checked against an independent branch-and-bound
//! oracle over order × direction × loop entry), never worse than greedy or the input order,
//! deterministic, and a permutation of the input.

use portrait_service::pipeline::order::{OrderConfig, Ordered, order_strokes, travel};
use portrait_service::pipeline::strokes::synth::Rng;
use portrait_service::pipeline::{Point, Polyline};
use std::time::Duration;

fn dist(a: Point, b: Point) -> f64 {
    ((a[0] - b[0]).powi(2) + (a[1] - b[1]).powi(2)).sqrt()
}

fn closed(p: &Polyline) -> bool {
    p.len() > 2 && p[0] == p[p.len() - 1]
}

/// Random open polylines and closed polygons in a `size`² box.
fn random_strokes(rng: &mut Rng, n: usize, size: f64, loops: bool) -> Vec<Polyline> {
    (0..n)
        .map(|k| {
            let c = [rng.range(0.0, size), rng.range(0.0, size)];
            if loops && k % 3 == 0 {
                let m = 3 + (rng.next_u64() % 4) as usize;
                let r = rng.range(2.0, 0.08 * size);
                let mut p: Polyline = (0..m)
                    .map(|i| {
                        let a = std::f64::consts::TAU * i as f64 / m as f64 + rng.range(0.0, 0.5);
                        [c[0] + r * a.cos(), c[1] + r * a.sin()]
                    })
                    .collect();
                p.push(p[0]);
                p
            } else {
                let mut p = vec![c];
                for _ in 0..1 + rng.next_u64() % 3 {
                    let q = p[p.len() - 1];
                    p.push([
                        q[0] + rng.range(-0.1, 0.1) * size,
                        q[1] + rng.range(-0.1, 0.1) * size,
                    ]);
                }
                p
            }
        })
        .collect()
}

/// Entry options of a stroke: (entry, exit).
fn options(p: &Polyline) -> Vec<(Point, Point)> {
    if closed(p) {
        p[..p.len() - 1].iter().map(|&v| (v, v)).collect()
    } else {
        vec![(p[0], p[p.len() - 1]), (p[p.len() - 1], p[0])]
    }
}

/// Exact optimum by depth-first branch and bound.
fn oracle(strokes: &[Polyline], home: Point) -> f64 {
    fn go(opts: &[Vec<(Point, Point)>], used: &mut [bool], at: Point, acc: f64, best: &mut f64) {
        if acc >= *best {
            return;
        }
        let mut any = false;
        for s in 0..opts.len() {
            if used[s] {
                continue;
            }
            any = true;
            used[s] = true;
            for &(en, ex) in &opts[s] {
                go(opts, used, ex, acc + dist(at, en), best);
            }
            used[s] = false;
        }
        if !any {
            *best = acc;
        }
    }
    let opts: Vec<_> = strokes.iter().map(options).collect();
    let mut best = f64::INFINITY;
    go(&opts, &mut vec![false; strokes.len()], home, 0.0, &mut best);
    best
}

/// The output must be the input strokes, each once, possibly reversed / rotated.
fn assert_permutation(input: &[Polyline], out: &Ordered) {
    assert_eq!(input.len(), out.strokes.len());
    let key = |p: &Polyline| -> Vec<(i64, i64)> {
        let q = if closed(p) { &p[..p.len() - 1] } else { &p[..] };
        let mut v: Vec<(i64, i64)> =
            q.iter().map(|a| ((a[0] * 1e6) as i64, (a[1] * 1e6) as i64)).collect();
        v.sort();
        v
    };
    let mut a: Vec<_> = input.iter().map(key).collect();
    let mut b: Vec<_> = out.strokes.iter().map(key).collect();
    a.sort();
    b.sort();
    assert_eq!(a, b, "output is not a rearrangement of the input");
    for p in &out.strokes {
        let src = input.iter().find(|q| key(q) == key(p)).unwrap();
        assert_eq!(closed(src), closed(p));
        assert_eq!(src.len(), p.len());
    }
}

#[test]
fn small_cases_are_solved_exactly() {
    let mut rng = Rng(42);
    for case in 0..60 {
        let n = 2 + case % 8;
        let strokes = random_strokes(&mut rng, n, 100.0, true);
        let home = [rng.range(-10.0, 110.0), rng.range(-10.0, 110.0)];
        let out = order_strokes(strokes.clone(), home, &OrderConfig::default());
        assert_permutation(&strokes, &out);
        let best = oracle(&strokes, home);
        assert!(
            (out.pen_up - best).abs() < 1e-9,
            "case {case} n {n}: {} vs optimum {best}",
            out.pen_up
        );
        assert!((travel(&out.strokes, home) - out.pen_up).abs() < 1e-9);
    }
}

#[test]
fn local_search_alone_finds_the_optimum_of_small_cases() {
    // Exact DP switched off: the heuristic has to get there by itself.
    let cfg = OrderConfig { exact_max_strokes: 0, ..OrderConfig::default() };
    let mut rng = Rng(7);
    let (mut exact, mut worst_gap, cases) = (0, 0.0f64, 40);
    for case in 0..cases {
        let n = 6 + case % 4;
        let strokes = random_strokes(&mut rng, n, 100.0, true);
        let home = [0.0, 0.0];
        let out = order_strokes(strokes.clone(), home, &cfg);
        assert_permutation(&strokes, &out);
        let best = oracle(&strokes, home);
        assert!(out.pen_up >= best - 1e-9);
        let gap = out.pen_up / best - 1.0;
        worst_gap = worst_gap.max(gap);
        if gap < 1e-9 {
            exact += 1;
        }
    }
    assert!(exact >= cases * 9 / 10, "optimal in {exact}/{cases} cases, worst gap {worst_gap}");
    assert!(worst_gap < 0.05, "worst gap {worst_gap}");
}

#[test]
fn never_worse_than_greedy_or_the_input_order() {
    let mut rng = Rng(3);
    for (case, n) in [1usize, 5, 12, 40, 150, 600].into_iter().cycle().take(18).enumerate() {
        let mut strokes = random_strokes(&mut rng, n, 200.0, case % 2 == 0);
        if case % 3 == 0 {
            // An input order that is already good: sorted along x.
            strokes.sort_by(|a, b| a[0][0].total_cmp(&b[0][0]));
        }
        for budget in [Duration::ZERO, Duration::from_millis(1), Duration::from_millis(20)] {
            let cfg = OrderConfig { time_budget: budget, ..OrderConfig::default() };
            let home = [0.0, 0.0];
            let out = order_strokes(strokes.clone(), home, &cfg);
            assert_permutation(&strokes, &out);
            assert!(out.pen_up <= out.pen_up_greedy + 1e-9, "case {case}");
            assert!(out.pen_up <= out.pen_up_input + 1e-9, "case {case}");
            assert!((travel(&strokes, home) - out.pen_up_input).abs() < 1e-6);
            assert!((travel(&out.strokes, home) - out.pen_up).abs() < 1e-6);
            assert_eq!(out.pen_lifts, out.strokes.len().saturating_sub(1));
        }
    }
}

#[test]
fn local_search_improves_clearly_on_greedy() {
    let mut rng = Rng(5);
    let strokes = random_strokes(&mut rng, 300, 200.0, true);
    let out = order_strokes(strokes, [0.0, 0.0], &OrderConfig::default());
    assert!(out.pen_up < 0.9 * out.pen_up_greedy, "{} vs greedy {}", out.pen_up, out.pen_up_greedy);
}

#[test]
fn ordering_is_deterministic() {
    let mut rng = Rng(9);
    let strokes = random_strokes(&mut rng, 800, 300.0, true);
    // The wall-clock cap is the one documented source of machine dependence; an
    // unoptimised test build on a busy machine could hit it, so lift it here.
    let cfg =
        OrderConfig { wall_clock_cap: Some(Duration::from_secs(60)), ..OrderConfig::default() };
    let a = order_strokes(strokes.clone(), [5.0, 5.0], &cfg);
    let b = order_strokes(strokes, [5.0, 5.0], &cfg);
    assert_eq!(a, b);
}

#[test]
fn join_tolerance_only_bridges_short_gaps() {
    let mut rng = Rng(13);
    let strokes = random_strokes(&mut rng, 200, 100.0, false);
    let tol = 1.0;
    let cfg = OrderConfig { join_tolerance: Some(tol), ..OrderConfig::default() };
    let joined = order_strokes(strokes.clone(), [0.0, 0.0], &cfg);
    let plain = order_strokes(strokes, [0.0, 0.0], &OrderConfig::default());
    assert!(joined.strokes.len() <= plain.strokes.len());
    for w in joined.strokes.windows(2) {
        assert!(dist(w[0][w[0].len() - 1], w[1][0]) > tol);
    }
}
