//! Motion benchmarks: full planning of a 300-stroke, 10,000-point portrait-like plan (path,
//! relaxation, blends, IK, timing, sampling, safety pass, the honest stop-and-go baseline and the
//! deviation measurement), single IK and FK calls. Numbers go to docs/benchmarks.md.

use criterion::{Criterion, criterion_group, criterion_main};
use robot_agent::MotionConfig;
use robot_agent::{MotionPlanner, PenOverrides};
use std::hint::black_box;

#[path = "../tests/it/support/portrait.rs"]
mod portrait;
use portrait::portrait;

fn bench(c: &mut Criterion) {
    let planner = MotionPlanner::new(&MotionConfig::default()).expect("planner");
    let [w, h] = planner.canvas_mm();
    let plan = portrait(300, 10_000, w, h, 42);
    let t = planner
        .plan(&plan, [0.0, 0.0], &PenOverrides::default())
        .expect("bench plan must be drawable");
    eprintln!(
        "portrait: {} strokes, {} points, {} samples; duration {:.1} s, pen-down {:.1} s, lower bound {:.1} s, stop-and-go {:.1} s; \
         pen-down {:.0} mm, pen-up {:.0} mm; ratio to lower bound {:.2}, stop-and-go / blended {:.2}; \
         deviation {:.3} mm max, {:.3} mm RMS",
        plan.len(),
        plan.iter().map(|s| s.len()).sum::<usize>(),
        t.joints.len(),
        t.duration_s,
        t.pen_down_s,
        t.lower_bound_s,
        t.stop_and_go_s,
        t.pen_down_mm,
        t.pen_up_mm,
        t.duration_s / t.lower_bound_s,
        t.stop_and_go_s / t.duration_s,
        t.deviation_max_mm,
        t.deviation_rms_mm
    );
    // CPU time per plan (this thread's on-CPU ns from schedstat): the machine is shared, so wall
    // time overstates the single-core cost.
    let cpu_ns = || -> Option<u64> {
        std::fs::read_to_string("/proc/thread-self/schedstat")
            .ok()?
            .split_whitespace()
            .next()?
            .parse()
            .ok()
    };
    // The whole process's CPU (ms; utime + stime at USER_HZ = 100): the timing pass may use a
    // second thread, whose time the planning thread's own count leaves out.
    let process_cpu_ms = || -> Option<f64> {
        let stat = std::fs::read_to_string("/proc/self/stat").ok()?;
        let rest = stat.rsplit_once(')')?.1;
        let f: Vec<&str> = rest.split_whitespace().collect();
        Some((f.get(11)?.parse::<f64>().ok()? + f.get(12)?.parse::<f64>().ok()?) * 10.0)
    };
    if let (Some(before), Some(proc_before)) = (cpu_ns(), process_cpu_ms()) {
        let runs = 20;
        // Each plan's wall time too: on a shared machine the least and the median are
        // steadier than the mean, which a neighbour's burst drags up.
        let mut each = Vec::with_capacity(runs);
        for _ in 0..runs {
            let t = std::time::Instant::now();
            black_box(planner.plan(&plan, [0.0, 0.0], &PenOverrides::default()).unwrap());
            each.push(t.elapsed().as_secs_f64() * 1e3);
        }
        let mean_wall = each.iter().sum::<f64>() / runs as f64;
        each.sort_by(f64::total_cmp);
        if let (Some(after), Some(proc_after)) = (cpu_ns(), process_cpu_ms()) {
            eprintln!(
                "plan: {:.2} ms wall per plan (median {:.2}, least {:.2}); CPU {:.2} ms on the planning thread, {:.1} ms on all threads; over {runs} runs",
                mean_wall,
                each[runs / 2],
                each[0],
                (after - before) as f64 / 1e6 / runs as f64,
                (proc_after - proc_before) / runs as f64
            );
        }
    }
    // Planned ahead of the arm (what the agent does with a plan this large): the first whole
    // strokes up to 1,000 points before the arm starts, the rest while it draws them.
    let k = robot_agent::head_strokes(&plan, robot_agent::PLAN_AHEAD_POINTS)
        .expect("the bench plan is large enough to be planned ahead");
    let points: usize = plan[..k].iter().map(Vec::len).sum();
    let (pen, unlimited) = (PenOverrides::default(), robot_agent::PlanBudget::UNLIMITED);
    let (head, hover) =
        planner.plan_head(&plan[..k], plan[k][0], [0.0, 0.0], &pen, &unlimited).expect("head");
    let rest = planner.plan_after(&plan[k..], &hover, [0.0, 0.0], &pen, &unlimited).expect("rest");
    if let Some(before) = cpu_ns() {
        let runs = 20;
        for _ in 0..runs {
            black_box(
                planner.plan_head(&plan[..k], plan[k][0], [0.0, 0.0], &pen, &unlimited).unwrap(),
            );
        }
        if let Some(after) = cpu_ns() {
            eprintln!(
                "planned ahead: head {k} strokes, {points} points, {:.2} ms CPU per plan; drawing {:.1} s + {:.1} s = {:.1} s (whole {:.1} s), deviation {:.3} / {:.3} mm max",
                (after - before) as f64 / 1e6 / runs as f64,
                head.duration_s,
                rest.duration_s,
                head.duration_s + rest.duration_s,
                t.duration_s,
                head.deviation_max_mm,
                rest.deviation_max_mm,
            );
        }
    }
    // The same plan with the full nominal joint limits (--limit-scale 1): shorter drawing,
    // fewer controller samples.
    let full = MotionPlanner::new(&MotionConfig { limit_scale: 1.0, ..MotionConfig::default() })
        .expect("planner");
    let tf = full.plan(&plan, [0.0, 0.0], &PenOverrides::default()).expect("plan at full limits");
    if let (Some(before), Some(proc_before)) = (cpu_ns(), process_cpu_ms()) {
        let runs = 20;
        let wall = std::time::Instant::now();
        for _ in 0..runs {
            black_box(full.plan(&plan, [0.0, 0.0], &PenOverrides::default()).unwrap());
        }
        let wall = wall.elapsed().as_secs_f64() * 1e3 / runs as f64;
        if let (Some(after), Some(proc_after)) = (cpu_ns(), process_cpu_ms()) {
            eprintln!(
                "limit-scale 1: {} samples, duration {:.1} s (lower bound {:.1} s, stop-and-go {:.1} s, ratio {:.2}); {wall:.2} ms wall per plan, CPU {:.2} ms on the planning thread, {:.1} ms on all threads",
                tf.joints.len(),
                tf.duration_s,
                tf.lower_bound_s,
                tf.stop_and_go_s,
                tf.stop_and_go_s / tf.duration_s,
                (after - before) as f64 / 1e6 / runs as f64,
                (proc_after - proc_before) / runs as f64
            );
        }
    }
    c.bench_function("plan_portrait_300_strokes_10k_points", |b| {
        b.iter(|| planner.plan(black_box(&plan), [0.0, 0.0], &PenOverrides::default()).unwrap())
    });
    let arm = planner.arm().clone();
    let q = planner.home_joints();
    let target = arm.fk_dh(&q);
    let branch = planner.branch();
    if let Some(before) = cpu_ns() {
        let n = 200_000;
        for _ in 0..n {
            black_box(arm.ik_branch(black_box(&target), branch, &q).unwrap());
        }
        let mid = cpu_ns().unwrap_or(before);
        for _ in 0..n {
            black_box(arm.fk_tip(black_box(&q)));
        }
        let end = cpu_ns().unwrap_or(mid);
        eprintln!(
            "ik_branch (with its FK check): {:.0} ns CPU per pose; fk_tip {:.0} ns CPU",
            (mid - before) as f64 / n as f64,
            (end - mid) as f64 / n as f64
        );
    }
    c.bench_function("ik_branch_one_pose", |b| {
        b.iter(|| arm.ik_branch(black_box(&target), branch, &q).unwrap())
    });
    c.bench_function("ik_all_8_branches", |b| b.iter(|| arm.ik_all(black_box(&target), &q)));
    c.bench_function("fk_tip", |b| b.iter(|| arm.fk_tip(black_box(&q))));
}

criterion_group! {
    name = benches;
    config = Criterion::default().sample_size(30);
    targets = bench
}
criterion_main!(benches);
