//! Calibration: plane fit and canvas mapping on a tilted board, rejection of non-planar,
//! mirrored, mis-scaled and malformed corner sets, TOML loading into a planner.

use nalgebra::{Rotation3, Vector3};
use robot_agent::{Board, CalibrationError, CalibrationFile};
use robot_agent::{MotionConfig, RobotModel};
use robot_agent::{MotionError, MotionPlanner, PenOverrides};

const SHOULDER: Vector3<f64> = Vector3::new(0.0, 0.0, 0.17);

/// Corners of a W×H mm board centred at `centre`, tilted by `tilt` rad about the base y axis
/// (top edge raised), with optional per-corner noise (m).
fn tilted(
    centre: Vector3<f64>,
    tilt: f64,
    w: f64,
    h: f64,
    noise: [[f64; 3]; 4],
) -> CalibrationFile {
    let r = Rotation3::from_axis_angle(&Vector3::y_axis(), -tilt);
    // Canvas x → −y (base), canvas y (down) → −x (towards the robot), before tilting.
    let ex = r * Vector3::new(0.0, -1.0, 0.0) * 1e-3;
    let ey = r * Vector3::new(-1.0, 0.0, 0.0) * 1e-3;
    let o = centre - ex * (w / 2.0) - ey * (h / 2.0);
    let c = |u: f64, v: f64, k: usize| -> [f64; 3] {
        let p = o + ex * u + ey * v + Vector3::from(noise[k]);
        [p.x, p.y, p.z]
    };
    CalibrationFile {
        top_left: c(0.0, 0.0, 0),
        top_right: c(w, 0.0, 1),
        bottom_right: c(w, h, 2),
        bottom_left: c(0.0, h, 3),
        canvas_width_mm: w,
        canvas_height_mm: h,
        lift_mm: 25.0,
        press_mm: 3.0,
        plane_tolerance_mm: 2.0,
        shape_tolerance_mm: 3.0,
        tool_offset_mm: None,
    }
}

#[test]
fn tilted_board_fit_recovers_plane_and_mapping() {
    let tilt = 30f64.to_radians();
    let noise = [
        [0.0004, -0.0003, 0.0005],
        [-0.0002, 0.0004, -0.0006],
        [0.0003, 0.0002, 0.0004],
        [-0.0005, -0.0001, -0.0003],
    ];
    let c = tilted(Vector3::new(0.45, 0.0, 0.10), tilt, 210.0, 297.0, noise);
    let b = Board::fit(&c, SHOULDER).unwrap();
    // Into the board: down and away from the robot, tilted by 30°.
    let want = Rotation3::from_axis_angle(&Vector3::y_axis(), -tilt) * Vector3::new(0.0, 0.0, -1.0);
    let angle = b.normal.angle(&want).to_degrees();
    assert!(angle < 0.3, "normal off by {angle}°");
    assert!(b.plane_residual_mm.iter().all(|&d| d < 1.0), "{:?}", b.plane_residual_mm);
    // The least-squares affine map lands each corner within the injected noise.
    for (mm, corner) in [([0.0, 0.0], c.top_left), ([210.0, 297.0], c.bottom_right)] {
        let d = (b.point(mm, 0.0) - Vector3::from(corner)).norm() * 1e3;
        assert!(d < 1.0, "corner mapped {d} mm away");
    }
    // Round trip board ↔ canvas, and depth along the normal.
    let (mm, depth) = b.locate(&b.point([37.0, 121.0], -12.5));
    assert!(
        (mm[0] - 37.0).abs() < 1e-9 && (mm[1] - 121.0).abs() < 1e-9 && (depth + 12.5).abs() < 1e-9
    );
}

#[test]
fn corner_off_the_plane_is_refused_by_name() {
    let mut noise = [[0.0; 3]; 4];
    noise[2] = [0.0, 0.0, 0.006]; // bottom_right 6 mm up: ±1.5 mm from the LS plane per corner
    let c = tilted(Vector3::new(0.45, 0.0, 0.0), 0.0, 210.0, 297.0, noise);
    let b = Board::fit(&c, SHOULDER).expect("1.5 mm off the plane is within the 2 mm tolerance");
    assert!(
        b.plane_residual_mm.iter().all(|d| (d - 1.5).abs() < 0.05),
        "{:?}",
        b.plane_residual_mm
    );
    let mut noise = [[0.0; 3]; 4];
    noise[2] = [0.0, 0.0, 0.010];
    let c = tilted(Vector3::new(0.45, 0.0, 0.0), 0.0, 210.0, 297.0, noise);
    let e = Board::fit(&c, SHOULDER).unwrap_err();
    match &e {
        CalibrationError::NotPlanar { distance_mm, tolerance_mm, .. } => {
            assert!((distance_mm - 2.5).abs() < 0.05 && *tolerance_mm == 2.0, "{e}");
        }
        other => panic!("expected NotPlanar, got {other}"),
    }
    assert!(e.to_string().contains("off the best-fit board plane"), "{e}");
}

#[test]
fn mirrored_misscaled_and_garbled_corners_are_refused() {
    let base = tilted(Vector3::new(0.45, 0.0, 0.0), 0.0, 210.0, 297.0, [[0.0; 3]; 4]);
    let mut c = base.clone();
    std::mem::swap(&mut c.top_left, &mut c.top_right);
    std::mem::swap(&mut c.bottom_left, &mut c.bottom_right);
    assert!(Board::fit(&c, SHOULDER).unwrap_err().to_string().contains("behind the board"));
    let mut c = base.clone();
    c.canvas_width_mm = 250.0;
    assert!(matches!(
        Board::fit(&c, SHOULDER).unwrap_err(),
        CalibrationError::Scale { edge: "width", .. }
    ));
    let mut c = base.clone();
    std::mem::swap(&mut c.top_right, &mut c.bottom_right); // crossed order
    assert!(Board::fit(&c, SHOULDER).is_err());
    let mut c = base.clone();
    c.press_mm = 20.0;
    assert!(Board::fit(&c, SHOULDER).unwrap_err().to_string().contains("spring"));
    let mut c = base;
    c.top_left[0] = f64::NAN;
    assert!(Board::fit(&c, SHOULDER).is_err());
}

#[test]
fn toml_calibration_drives_the_planner() {
    let dir = tempfile::tempdir().unwrap();
    let c = tilted(Vector3::new(0.45, 0.0, 0.05), 20f64.to_radians(), 210.0, 297.0, [[0.0; 3]; 4]);
    let path = dir.path().join("cal.toml");
    std::fs::write(&path, toml::to_string(&c).unwrap()).unwrap();
    let p = MotionPlanner::new(&MotionConfig {
        calibration: Some(path.clone()),
        ..MotionConfig::default()
    })
    .unwrap();
    assert!(p.calibrated());
    assert_eq!(p.calibration_source(), path.display().to_string());
    assert_eq!(p.canvas_coverage().0, p.canvas_coverage().1);
    let plan = vec![vec![[20.0, 20.0], [190.0, 20.0], [190.0, 270.0], [20.0, 270.0], [20.0, 40.0]]];
    let t = p.plan(&plan, [0.0, 0.0], &PenOverrides::default()).unwrap();
    // Pressed samples sit 3 mm into the tilted board and map back onto the square.
    let mut pressed = 0;
    for (q, &down) in t.joints.iter().zip(&t.pen_down) {
        let c = p.contact(q);
        if down {
            pressed += 1;
            assert!(c.depth_mm <= 3.05, "{}", c.depth_mm);
        }
    }
    assert!(pressed > 100);
    // Unknown keys and broken files are refused with the path in the message.
    std::fs::write(&path, "top_left = [0, 0, 0]\nbogus = 1\n").unwrap();
    let e = MotionPlanner::new(&MotionConfig {
        calibration: Some(path.clone()),
        ..MotionConfig::default()
    })
    .unwrap_err();
    assert!(matches!(e, MotionError::Calibration(_)) && e.to_string().contains("cal.toml"), "{e}");
}

#[test]
fn example_calibration_files_load() {
    let root = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../../deploy/examples");
    for (file, model) in
        [("calibration-arm95.toml", RobotModel::Arm95), ("calibration-ur5e.toml", RobotModel::Ur5e)]
    {
        let path = root.join(file);
        let p = MotionPlanner::new(&MotionConfig {
            robot_model: model,
            calibration: Some(path),
            ..MotionConfig::default()
        })
        .unwrap_or_else(|e| panic!("{file}: {e}"));
        assert_eq!(p.canvas_coverage().0, p.canvas_coverage().1, "{file}");
    }
}
