//! FK against reference vectors (the ARM-95 URDF, the UR5e DH), IK round trips on all
//! branches, wrap and singular configurations, for the ARM-95 and UR5e presets.

use nalgebra::Vector3;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use robot_agent::{FK_CHECK_M, UrArm, joint_distance};
use std::f64::consts::{FRAC_PI_2, PI};

fn close(a: Vector3<f64>, b: [f64; 3], tol: f64) -> bool {
    (a - Vector3::from(b)).norm() <= tol
}

#[test]
fn arm95_fk_matches_urdf_vectors() {
    let arm = UrArm::arm95(0.0);
    let f = arm.fk_flange(&[0.0; 6]);
    assert!(close(f.pos, [0.0, -0.196, 1.120], 5e-4), "q=0 flange {:?}", f.pos);
    let f = arm.fk_flange(&[0.0, 0.0, FRAC_PI_2, 0.0, FRAC_PI_2, 0.0]);
    assert!(close(f.pos, [0.490, -0.135, 0.569], 5e-4), "start pose flange {:?}", f.pos);
    let z = f.rot.column(2);
    assert!((z - Vector3::z()).norm() < 1e-9, "flange z {:?}", z);
}

#[test]
fn ur5e_fk_matches_official_dh_vectors() {
    let arm = UrArm::ur5e(0.0);
    let f = arm.fk_flange(&[0.0; 6]);
    assert!(close(f.pos, [-0.8172, -0.2329, 0.0628], 1e-4), "{:?}", f.pos);
    let want = nalgebra::Matrix3::new(1.0, 0.0, 0.0, 0.0, 0.0, -1.0, 0.0, 1.0, 0.0);
    assert!((f.rot - want).abs().max() < 1e-9, "{}", f.rot);
    let f = arm.fk_flange(&[0.0, -FRAC_PI_2, 0.0, -FRAC_PI_2, 0.0, 0.0]);
    assert!(close(f.pos, [0.0, -0.2329, 1.0794], 1e-4), "{:?}", f.pos);
    let f = arm.fk_flange(&[0.1, -1.2, 1.5, -1.9, -1.57, 0.3]);
    assert!(close(f.pos, [-0.614781, -0.195733, 0.346067], 1e-6), "{:?}", f.pos);
}

#[test]
fn tool_offset_runs_along_flange_z() {
    for arm in [UrArm::arm95(0.15), UrArm::ur5e(0.15)] {
        let q = [0.3, -0.7, 1.1, 0.2, 0.9, -0.4];
        let f = arm.fk_flange(&q);
        let tip = arm.fk_tip(&q);
        assert!((tip - (f.pos + f.rot.column(2) * 0.15)).norm() < 1e-12);
    }
}

fn random_q(rng: &mut ChaCha8Rng) -> [f64; 6] {
    let mut q = [0.0; 6];
    for v in q.iter_mut() {
        *v = rng.random_range(-3.0..3.0);
    }
    q
}

#[test]
fn ik_round_trips_on_random_poses_and_finds_the_original_branch() {
    let mut rng = ChaCha8Rng::seed_from_u64(7);
    for arm in [UrArm::arm95(0.15), UrArm::ur5e(0.12)] {
        let mut tested = 0;
        while tested < 500 {
            let q = random_q(&mut rng);
            let target = arm.fk_dh(&q);
            let sols = arm.ik_all(&target, &q);
            // Skip near-singular samples where the round trip is ill-conditioned.
            let th = arm.theta(&q);
            if th[4].sin().abs() < 1e-3 || th[2].sin().abs() < 1e-3 {
                continue;
            }
            tested += 1;
            assert!(!sols.is_empty(), "{}: no IK for reachable q {q:?}", arm.name);
            for s in &sols {
                let f = arm.fk_dh(&s.q);
                assert!((f.pos - target.pos).norm() <= FK_CHECK_M);
                assert!((f.rot - target.rot).abs().max() <= 1e-5);
            }
            let best = sols.iter().map(|s| joint_distance(&s.q, &q)).fold(f64::INFINITY, f64::min);
            assert!(
                best < 1e-6,
                "{}: original q {q:?} not among the answers (best {best})",
                arm.name
            );
        }
    }
}

#[test]
fn generic_pose_has_eight_distinct_branches() {
    // Many poses have only 4 answers (the other wrist flip is out of elbow reach); compact
    // poses have all 8.
    let mut rng = ChaCha8Rng::seed_from_u64(3);
    let arm = UrArm::ur5e(0.0);
    let mut found = 0;
    for _ in 0..2000 {
        let q = random_q(&mut rng);
        let sols = arm.ik_all(&arm.fk_dh(&q), &q);
        if sols.len() < 8
            || sols.iter().any(|s| s.shoulder_m < 0.01 || s.sin5 < 0.01 || s.sin3 < 0.01)
        {
            continue;
        }
        found += 1;
        let branches: Vec<u8> = sols.iter().map(|s| s.branch).collect();
        assert_eq!(branches, (0..8).collect::<Vec<u8>>());
        for i in 0..8 {
            for k in i + 1..8 {
                assert!(
                    joint_distance(&sols[i].q, &sols[k].q) > 1e-3,
                    "branches {i} and {k} coincide"
                );
            }
        }
    }
    assert!(found > 50, "only {found} of 2000 random poses had 8 answers");
}

#[test]
fn wrist_singularity_keeps_reference_q6() {
    let arm = UrArm::ur5e(0.0);
    let q = [0.2, -1.0, 1.2, -1.5, 0.0, 0.7];
    let target = arm.fk_dh(&q);
    let mut reference = q;
    reference[5] = 0.7;
    let s = arm.ik_all(&target, &reference);
    assert!(!s.is_empty());
    for sol in &s {
        let f = arm.fk_dh(&sol.q);
        assert!((f.pos - target.pos).norm() <= FK_CHECK_M);
    }
    let same_shoulder: Vec<_> = s.iter().filter(|sol| (sol.q[0] - q[0]).abs() < 1e-9).collect();
    assert!(!same_shoulder.is_empty());
    for sol in same_shoulder {
        assert!(sol.sin5 < 1e-6, "{sol:?}");
        assert!((sol.q[5] - 0.7).abs() < 1e-9, "q6 must stay at the reference: {sol:?}");
    }
}

#[test]
fn near_singular_poses_report_small_margins() {
    let arm = UrArm::arm95(0.0);
    let mut q = [0.1, 0.2, 0.4, 0.3, 0.02, 0.5];
    let s = arm.ik_nearest(&arm.fk_dh(&q), &q).unwrap();
    assert!(s.sin5 < 0.03 && joint_distance(&s.q, &q) < 1e-6);
    assert!(arm.condition_number(&q) > 30.0);
    q[4] = 1.2;
    q[2] = 0.01; // elbow nearly straight (θ3 = −q3)
    let s = arm.ik_nearest(&arm.fk_dh(&q), &q).unwrap();
    assert!(s.sin3 < 0.02);
}

#[test]
fn unreachable_pose_is_refused() {
    let arm = UrArm::arm95(0.15);
    let mut t = arm.fk_dh(&[0.0, 0.0, 1.0, 0.0, 1.0, 0.0]);
    t.pos = Vector3::new(1.5, 0.0, 0.3);
    assert!(arm.ik_all(&t, &[0.0; 6]).is_empty());
    // Inside the shoulder cylinder: the wrist point on the J1 axis.
    let mut t = arm.fk_dh(&[0.0, 0.0, 1.0, 0.0, 1.0, 0.0]);
    t.pos = t.rot.column(2) * arm.dh.d6 + Vector3::new(0.0, 0.0, 0.5);
    assert!(arm.ik_all(&t, &[0.0; 6]).is_empty());
}

#[test]
fn jacobian_matches_finite_differences_of_the_tip() {
    let arm = UrArm::arm95(0.15);
    let q = [0.3, -0.4, 1.2, 0.4, 1.0, -0.5];
    let j = arm.jacobian(&q);
    for i in 0..6 {
        let mut a = q;
        let mut b = q;
        a[i] += 1e-6;
        b[i] -= 1e-6;
        let d = (arm.fk_tip(&a) - arm.fk_tip(&b)) / 2e-6;
        for k in 0..3 {
            assert!((j[(k, i)] - d[k]).abs() < 1e-6, "J[{k},{i}] {} vs {}", j[(k, i)], d[k]);
        }
    }
    let _ = PI;
}
