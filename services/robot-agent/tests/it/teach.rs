//! `robot-agent teach` against the loopback Motorcortex controller: an operator jogs the arm
//! onto each corner of a tilted easel and teaches it, and the agent then loads the board the
//! four corners make; a corner taught twice at the same pose, a moving arm and a broken file
//! are refused with the file left as it was.

use std::path::{Path, PathBuf};
use std::time::Duration;

use crate::support::mcx_config;
use motorcortex_mock::{MockConfig, MockHandle};
use robot_agent::{Corner, MotionConfig, MotionPlanner, PenOverrides, taught_corners};

const BIN: &str = env!("CARGO_BIN_EXE_robot-agent");

/// The example easel calibration the corners are taught on (tilted 20°, top edge raised).
fn easel() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../../deploy/examples/calibration-arm95.toml")
}

fn planner_on(calibration: PathBuf) -> MotionPlanner {
    MotionPlanner::new(&MotionConfig { calibration: Some(calibration), ..MotionConfig::default() })
        .unwrap()
}

/// Joints with the pen tip just touching `corner` of the easel's sheet.
fn joints_at(p: &MotionPlanner, corner: Corner) -> [f64; 6] {
    let b = p.board();
    let mm = match corner {
        Corner::TopLeft => [0.0, 0.0],
        Corner::TopRight => [b.width_mm, 0.0],
        Corner::BottomRight => [b.width_mm, b.height_mm],
        Corner::BottomLeft => [0.0, b.height_mm],
    };
    let arm = p.arm();
    let target = arm.dh_target(&b.point(mm, 0.0), &p.flange_rotation());
    arm.ik_branch(&target, p.branch(), &p.home_joints()).unwrap().q
}

async fn teach(cfg: &Path, corner: &str, file: &Path) -> (bool, String) {
    teach_with(cfg, corner, file, &[]).await
}

/// `robot-agent teach` with more flags; whether it succeeded, and stdout then stderr.
async fn teach_with(cfg: &Path, corner: &str, file: &Path, extra: &[&str]) -> (bool, String) {
    let out = tokio::process::Command::new(BIN)
        .args(["teach", "--corner", corner])
        .args(extra)
        .arg("--config")
        .arg(cfg)
        .arg("--calibration")
        .arg(file)
        .env("RUST_LOG", "off")
        .env_remove("AGENT_CALIBRATION")
        .output()
        .await
        .unwrap();
    let text =
        format!("{}{}", String::from_utf8_lossy(&out.stdout), String::from_utf8_lossy(&out.stderr));
    (out.status.success(), text)
}

async fn mock() -> MockHandle {
    MockHandle::start(MockConfig::default()).await.expect("mock starts")
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn an_operator_teaches_four_corners_from_the_arm_and_the_agent_loads_the_board() {
    let m = mock().await;
    let dir = tempfile::tempdir().unwrap();
    let cfg = mcx_config(dir.path(), &m.url(), "mock-password");
    let file = dir.path().join("board.toml");
    let on_easel = planner_on(easel());
    // Out of order, and the first corner taught again after a jog that missed it.
    let steps = [
        (Corner::TopLeft, "top-left"),
        (Corner::BottomRight, "bottom-right"),
        (Corner::TopLeft, "top-left"),
        (Corner::TopRight, "top-right"),
        (Corner::BottomLeft, "bottom-left"),
    ];
    for (i, (corner, name)) in steps.iter().enumerate() {
        let mut q = joints_at(&on_easel, *corner);
        if i == 0 {
            // The first try at top-left is 5 mrad off on the base joint.
            q[0] += 0.005;
        }
        m.jog_to(q);
        let (ok, out) = teach(&cfg, name, &file).await;
        assert!(ok, "{name}: {out}");
        assert!(out.contains(&format!("corner       {name}")), "{out}");
        assert_eq!(out.contains("(created)"), i == 0, "{out}");
        assert_eq!(out.contains("result       ok"), i + 1 == steps.len(), "{out}");
        if i == 1 {
            assert!(out.contains("still to teach top-right, bottom-left"), "{out}");
        }
    }
    // The file holds the tip of each pose, to the micrometre.
    let taught = taught_corners(&std::fs::read_to_string(&file).unwrap()).unwrap();
    let want: robot_agent::CalibrationFile =
        toml::from_str(&std::fs::read_to_string(easel()).unwrap()).unwrap();
    for (got, want) in
        taught.iter().zip([want.top_left, want.top_right, want.bottom_right, want.bottom_left])
    {
        let got = got.unwrap();
        let gap = (0..3).map(|i| (got[i] - want[i]).powi(2)).sum::<f64>().sqrt();
        assert!(gap < 2e-6, "{got:?} vs {want:?}");
    }
    // It says which pen it was taught with, and an arm running another pen refuses it.
    let text = std::fs::read_to_string(&file).unwrap();
    assert_eq!(robot_agent::taught_tool_offset(&text).unwrap(), Some(150.0), "{text}");
    let other = MotionPlanner::new(&MotionConfig {
        calibration: Some(file.clone()),
        tool_offset_mm: 130.0,
        ..MotionConfig::default()
    });
    let Err(e) = other else { panic!("a 130 mm pen on a board taught with 150 mm") };
    let e = e.to_string();
    assert!(e.contains("taught with a 150 mm pen") && e.contains("20.0 mm off"), "{e}");
    // The agent loads it as the easel and draws on it.
    let board = planner_on(file.clone());
    assert!((board.board().normal - on_easel.board().normal).norm() < 1e-5);
    assert!((board.board().origin - on_easel.board().origin).norm() < 1e-5);
    let t = board.plan(&[vec![[50.0, 50.0], [150.0, 200.0]]], [0.0, 0.0], &PenOverrides::default());
    assert!(t.is_ok(), "{t:?}");
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn the_same_pose_twice_a_moving_arm_and_a_broken_file_are_refused_and_change_nothing() {
    let m = mock().await;
    let dir = tempfile::tempdir().unwrap();
    let cfg = mcx_config(dir.path(), &m.url(), "mock-password");
    let file = dir.path().join("board.toml");
    let on_easel = planner_on(easel());
    m.jog_to(joints_at(&on_easel, Corner::TopLeft));
    let (ok, out) = teach(&cfg, "top-left", &file).await;
    assert!(ok, "{out}");
    let before = std::fs::read(&file).unwrap();

    // Another pen for the next corner: the board would not be one plane of tips.
    m.jog_to(joints_at(&on_easel, Corner::TopRight));
    let (ok, err) = teach_with(&cfg, "top-right", &file, &["--tool-offset-mm", "120"]).await;
    assert!(!ok);
    assert!(err.contains("taught with a 150 mm pen, this one with 120 mm"), "{err}");
    assert_eq!(std::fs::read(&file).unwrap(), before);

    // Forgot to move the arm: the pen is still on top-left.
    m.jog_to(joints_at(&on_easel, Corner::TopLeft));
    let (ok, out) = teach(&cfg, "top-right", &file).await;
    assert!(!ok);
    assert!(out.contains("mm from the taught top-left") && out.contains("unchanged"), "{out}");
    assert_eq!(std::fs::read(&file).unwrap(), before);

    // Still jogging: the joints change while they are read.
    m.jog_to(joints_at(&on_easel, Corner::TopRight));
    let nudging = async {
        loop {
            m.nudge(0, 2e-4);
            tokio::time::sleep(Duration::from_millis(2)).await;
        }
    };
    let (ok, out) = tokio::select! {
        r = teach(&cfg, "top-right", &file) => r,
        () = nudging => unreachable!(),
    };
    assert!(!ok);
    assert!(out.contains("the arm is moving (joint 1 moved"), "{out}");
    assert_eq!(std::fs::read(&file).unwrap(), before);

    // A file that is not TOML is named and left alone.
    let broken = dir.path().join("broken.toml");
    std::fs::write(&broken, "top_left = [\n").unwrap();
    let (ok, out) = teach(&cfg, "top-right", &broken).await;
    assert!(!ok);
    assert!(out.contains("broken.toml"), "{out}");
    assert_eq!(std::fs::read_to_string(&broken).unwrap(), "top_left = [\n");
    assert_eq!(out.lines().count(), 1, "one clear line: {out}");
}
