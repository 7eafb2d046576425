//! Four-point board calibration: taught corners (robot base frame) → board plane, canvas-mm ↔
//! board-point mapping and the pen's lift and press offsets along the board normal.
//!
//! Mapping choice: an affine map fitted by least squares over the four corners (after projecting
//! them onto the least-squares plane). The board is a rigid flat rectangle, so the true map is a
//! similarity; teaching error is what makes the four points disagree. Least squares averages that
//! error over all corners instead of baking each corner's error into a local distortion (as a
//! bilinear or homography map through all four would), keeps straight lines straight and blend
//! arcs planar, and has an exact, cheap inverse for the contact/ink computation. The residual
//! (how far the corners are from a parallelogram) is reported and bounded.

use nalgebra::{Matrix3, SymmetricEigen, Vector3};
use serde::{Deserialize, Serialize};
use std::path::Path;

/// Default bound on a corner's distance from the fitted plane (mm).
pub const DEFAULT_PLANE_TOLERANCE_MM: f64 = 2.0;
/// Default bound on the corners' distance from a parallelogram (mm).
pub const DEFAULT_SHAPE_TOLERANCE_MM: f64 = 3.0;
/// Taught edge lengths may differ from the stated canvas size by at most this fraction.
pub const SCALE_TOLERANCE: f64 = 0.05;

/// The calibration TOML (`--calibration FILE`): corners in metres, robot base frame.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CalibrationFile {
    pub top_left: [f64; 3],
    pub top_right: [f64; 3],
    pub bottom_right: [f64; 3],
    pub bottom_left: [f64; 3],
    pub canvas_width_mm: f64,
    pub canvas_height_mm: f64,
    /// Pen lift above the board surface for travel (mm).
    #[serde(default = "default_lift")]
    pub lift_mm: f64,
    /// How far the tip is driven into the board while drawing (mm; the holder has a spring).
    #[serde(default = "default_press")]
    pub press_mm: f64,
    #[serde(default = "default_plane_tol")]
    pub plane_tolerance_mm: f64,
    #[serde(default = "default_shape_tol")]
    pub shape_tolerance_mm: f64,
    /// The pen length (mm) the corners were taught with (`robot-agent teach` writes it). An arm
    /// running a pen of another length would put the tip that much deeper into the board or
    /// short of it, so the planner refuses the file then; absent in files written by hand.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub tool_offset_mm: Option<f64>,
}

/// How far (mm) the pen length may differ from the one the corners were taught with: well
/// inside the press depth, far below the holder's spring travel.
pub const TOOL_OFFSET_TOLERANCE_MM: f64 = 0.5;

fn default_lift() -> f64 {
    25.0
}
fn default_press() -> f64 {
    3.0
}
fn default_plane_tol() -> f64 {
    DEFAULT_PLANE_TOLERANCE_MM
}
fn default_shape_tol() -> f64 {
    DEFAULT_SHAPE_TOLERANCE_MM
}

/// Spring travel of the pen holder (mm): pressing deeper would bottom it out.
pub const SPRING_TRAVEL_MM: f64 = 15.0;

#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum CalibrationError {
    #[error("calibration file {path}: {message}")]
    File { path: String, message: String },
    #[error("calibration: {0}")]
    Invalid(String),
    #[error(
        "calibration: corner {corner} is {distance_mm:.2} mm off the best-fit board plane (tolerance {tolerance_mm} mm); re-teach it"
    )]
    NotPlanar { corner: &'static str, distance_mm: f64, tolerance_mm: f64 },
    #[error(
        "calibration: the four corners are {residual_mm:.2} mm from a parallelogram (tolerance {tolerance_mm} mm); are they taught in the order top_left, top_right, bottom_right, bottom_left?"
    )]
    NotRectangular { residual_mm: f64, tolerance_mm: f64 },
    #[error(
        "calibration: taught {edge} is {taught_mm:.1} mm but the canvas says {stated_mm:.1} mm (more than {pct}% off)"
    )]
    Scale { edge: &'static str, taught_mm: f64, stated_mm: f64, pct: f64 },
    #[error(
        "calibration: the corners were taught with a {taught_mm} mm pen but the arm runs a {running_mm} mm one (--tool-offset-mm); the pen would meet the board {:.1} mm off: teach the board again with this pen, or set the pen length it was taught with",
        (taught_mm - running_mm).abs()
    )]
    ToolOffset { taught_mm: f64, running_mm: f64 },
}

/// The calibrated board: an affine canvas map on a plane, plus pen offsets.
#[derive(Debug, Clone, PartialEq)]
pub struct Board {
    /// Board point of canvas (0, 0) (m).
    pub origin: Vector3<f64>,
    /// Board displacement per canvas mm along x (right) and y (down) (m/mm).
    pub ex: Vector3<f64>,
    pub ey: Vector3<f64>,
    /// Unit normal pointing INTO the board (the pen's drawing direction).
    pub normal: Vector3<f64>,
    pub width_mm: f64,
    pub height_mm: f64,
    pub lift_mm: f64,
    pub press_mm: f64,
    /// Distance of each corner (TL, TR, BR, BL) from the fitted plane (mm).
    pub plane_residual_mm: [f64; 4],
    /// Distance of the corners from the fitted affine map (mm; the same for all four).
    pub shape_residual_mm: f64,
    /// The pen length the corners were taught with, when the file says.
    pub taught_tool_offset_mm: Option<f64>,
    // Inverse of the 2×2 Gram matrix of (ex, ey), for board → canvas.
    gram_inv: [[f64; 2]; 2],
}

const CORNERS: [&str; 4] = ["top_left", "top_right", "bottom_right", "bottom_left"];

impl Board {
    /// Fits a board to taught corners. `shoulder` is a point on the robot's side (the J2 axis
    /// origin), used to reject corner sets taught mirrored.
    pub fn fit(c: &CalibrationFile, shoulder: Vector3<f64>) -> Result<Board, CalibrationError> {
        let all = [c.top_left, c.top_right, c.bottom_right, c.bottom_left];
        if all.iter().flatten().any(|v| !v.is_finite()) {
            return Err(CalibrationError::Invalid(
                "a corner coordinate is not a finite number".into(),
            ));
        }
        let (w, h) = (c.canvas_width_mm, c.canvas_height_mm);
        if !(w.is_finite() && h.is_finite() && w > 0.0 && h > 0.0) {
            return Err(CalibrationError::Invalid(format!(
                "canvas size {w} × {h} mm must be positive"
            )));
        }
        if !(c.lift_mm.is_finite() && c.lift_mm > 0.0) {
            return Err(CalibrationError::Invalid(format!("lift_mm {} must be > 0", c.lift_mm)));
        }
        if !(c.press_mm.is_finite() && c.press_mm >= 0.0 && c.press_mm < SPRING_TRAVEL_MM) {
            return Err(CalibrationError::Invalid(format!(
                "press_mm {} must be in [0, {SPRING_TRAVEL_MM}) mm (the pen holder's spring travel)",
                c.press_mm
            )));
        }
        if c.lift_mm <= c.press_mm {
            tracing::warn!(lift_mm = c.lift_mm, "lift is not above the spring's press depth");
        }
        let p: Vec<Vector3<f64>> = all.iter().map(|v| Vector3::new(v[0], v[1], v[2])).collect();
        let centroid = (p[0] + p[1] + p[2] + p[3]) / 4.0;
        let mut cov = Matrix3::zeros();
        for v in &p {
            let d = v - centroid;
            cov += d * d.transpose();
        }
        let eig = SymmetricEigen::new(cov);
        let imin = eig.eigenvalues.imin();
        let mut normal: Vector3<f64> = eig.eigenvectors.column(imin).into();
        // Canvas x right and y down: x × y points into the board, seen from the drawing side.
        let handed = (p[1] - p[0] + p[2] - p[3]).cross(&(p[3] - p[0] + p[2] - p[1]));
        if handed.norm() < 1e-9 {
            return Err(CalibrationError::Invalid("the corners are collinear or coincide".into()));
        }
        if normal.dot(&handed) < 0.0 {
            normal = -normal;
        }
        let mut plane_residual_mm = [0.0; 4];
        for (k, v) in p.iter().enumerate() {
            let dist = (v - centroid).dot(&normal).abs() * 1000.0;
            plane_residual_mm[k] = dist;
            if dist > c.plane_tolerance_mm {
                return Err(CalibrationError::NotPlanar {
                    corner: CORNERS[k],
                    distance_mm: dist,
                    tolerance_mm: c.plane_tolerance_mm,
                });
            }
        }
        let q: Vec<Vector3<f64>> =
            p.iter().map(|v| v - normal * (v - centroid).dot(&normal)).collect();
        // Least squares over the 2×2 factorial design (0|W) × (0|H) has this closed form.
        let ex = ((q[1] - q[0]) + (q[2] - q[3])) / (2.0 * w);
        let ey = ((q[3] - q[0]) + (q[2] - q[1])) / (2.0 * h);
        let origin = centroid - ex * (w / 2.0) - ey * (h / 2.0);
        let shape_residual_mm = ((q[0] - q[1] + q[2] - q[3]) / 4.0).norm() * 1000.0;
        if shape_residual_mm > c.shape_tolerance_mm {
            return Err(CalibrationError::NotRectangular {
                residual_mm: shape_residual_mm,
                tolerance_mm: c.shape_tolerance_mm,
            });
        }
        for (edge, taught, stated) in
            [("width", ex.norm() * w * 1000.0, w), ("height", ey.norm() * h * 1000.0, h)]
        {
            if (taught - stated).abs() > SCALE_TOLERANCE * stated {
                return Err(CalibrationError::Scale {
                    edge,
                    taught_mm: taught,
                    stated_mm: stated,
                    pct: SCALE_TOLERANCE * 100.0,
                });
            }
        }
        if (shoulder - centroid).dot(&normal) > 0.0 {
            return Err(CalibrationError::Invalid(
                "the robot is behind the board: seen from the robot the corners run mirrored \
                 (expected top_left → top_right → bottom_right → bottom_left clockwise as seen from the pen side)"
                    .into(),
            ));
        }
        let skew = ex.normalize().dot(&ey.normalize()).abs();
        if skew > 0.035 {
            tracing::warn!(skew_deg = skew.asin().to_degrees(), "taught board is skewed");
        }
        Ok(Board::from_parts(
            origin,
            ex,
            ey,
            normal,
            w,
            h,
            c.lift_mm,
            c.press_mm,
            plane_residual_mm,
            shape_residual_mm,
        )
        .taught_with(c.tool_offset_mm))
    }

    /// The same board, taught with a pen `tool_offset_mm` long (when known).
    fn taught_with(self, tool_offset_mm: Option<f64>) -> Board {
        Board { taught_tool_offset_mm: tool_offset_mm, ..self }
    }

    fn from_parts(
        origin: Vector3<f64>,
        ex: Vector3<f64>,
        ey: Vector3<f64>,
        normal: Vector3<f64>,
        width_mm: f64,
        height_mm: f64,
        lift_mm: f64,
        press_mm: f64,
        plane_residual_mm: [f64; 4],
        shape_residual_mm: f64,
    ) -> Board {
        let (a, b, d) = (ex.dot(&ex), ex.dot(&ey), ey.dot(&ey));
        let det = a * d - b * b;
        let gram_inv = [[d / det, -b / det], [-b / det, a / det]];
        Board {
            origin,
            ex,
            ey,
            normal,
            width_mm,
            height_mm,
            lift_mm,
            press_mm,
            plane_residual_mm,
            shape_residual_mm,
            taught_tool_offset_mm: None,
            gram_inv,
        }
    }

    /// Reads and fits a calibration TOML.
    pub fn load(path: &Path, shoulder: Vector3<f64>) -> Result<Board, CalibrationError> {
        let text = std::fs::read_to_string(path).map_err(|e| CalibrationError::File {
            path: path.display().to_string(),
            message: e.to_string(),
        })?;
        let file: CalibrationFile = toml::from_str(&text).map_err(|e| CalibrationError::File {
            path: path.display().to_string(),
            message: e.to_string(),
        })?;
        Board::fit(&file, shoulder)
    }

    /// The board point (m) of a canvas point (mm), `depth_mm` along the normal into the board
    /// (negative = above it).
    #[inline]
    pub fn point(&self, mm: [f64; 2], depth_mm: f64) -> Vector3<f64> {
        self.origin + self.ex * mm[0] + self.ey * mm[1] + self.normal * (depth_mm * 1e-3)
    }

    /// How deep a base-frame point is into the board along its normal (m; negative above it).
    #[inline]
    pub fn depth(&self, p: &Vector3<f64>) -> f64 {
        (p - self.origin).dot(&self.normal)
    }

    /// A base-frame point → (canvas mm of its projection, depth into the board in mm).
    #[inline]
    pub fn locate(&self, p: &Vector3<f64>) -> ([f64; 2], f64) {
        let d = p - self.origin;
        let depth = d.dot(&self.normal);
        let (bx, by) = (d.dot(&self.ex), d.dot(&self.ey));
        let g = &self.gram_inv;
        ([g[0][0] * bx + g[0][1] * by, g[1][0] * bx + g[1][1] * by], depth * 1000.0)
    }

    /// Canvas corners (mm) as a closed list TL, TR, BR, BL.
    pub fn canvas_corners(&self) -> [[f64; 2]; 4] {
        [[0.0, 0.0], [self.width_mm, 0.0], [self.width_mm, self.height_mm], [0.0, self.height_mm]]
    }
}

/// A corner of the sheet, in the order the calibration file lists them (as seen from the pen
/// side).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Corner {
    TopLeft,
    TopRight,
    BottomRight,
    BottomLeft,
}

impl Corner {
    pub const ALL: [Corner; 4] =
        [Corner::TopLeft, Corner::TopRight, Corner::BottomRight, Corner::BottomLeft];

    /// Its key in the calibration file.
    pub fn key(self) -> &'static str {
        CORNERS[self as usize]
    }

    /// Its name on a command line.
    pub fn flag(self) -> &'static str {
        ["top-left", "top-right", "bottom-right", "bottom-left"][self as usize]
    }
}

impl std::fmt::Display for Corner {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.flag())
    }
}

/// Keys of the calibration file in the order a new one lists them.
const FILE_KEYS: [&str; 11] = [
    "top_left",
    "top_right",
    "bottom_right",
    "bottom_left",
    "canvas_width_mm",
    "canvas_height_mm",
    "lift_mm",
    "press_mm",
    "plane_tolerance_mm",
    "shape_tolerance_mm",
    "tool_offset_mm",
];

/// A calibration file with no corner taught yet, for a `width_mm` × `height_mm` sheet.
pub fn calibration_template(width_mm: f64, height_mm: f64) -> String {
    format!(
        "# Board calibration (robot-agent --calibration FILE), taught with `robot-agent teach`:\n\
         # the pen tip's position (robot base frame, metres) with the tip just touching each\n\
         # corner of the sheet, as seen from the pen side.\n\
         canvas_width_mm = {width_mm:?}\n\
         canvas_height_mm = {height_mm:?}\n\
         # Travel this far above the paper; press this far into it (the holder's spring).\n\
         lift_mm = {:?}\n\
         press_mm = {:?}\n\
         # Refuse a corner further than this from the best-fit plane, and corners further than\n\
         # this from a parallelogram (mm).\n\
         plane_tolerance_mm = {DEFAULT_PLANE_TOLERANCE_MM:?}\n\
         shape_tolerance_mm = {DEFAULT_SHAPE_TOLERANCE_MM:?}\n\
         # The pen length (mm) the corners were taught with: an agent running another pen\n\
         # refuses this file, since its tip would meet the board that much off.\n",
        default_lift(),
        default_press(),
    )
}

/// The corners a calibration file's text holds so far, in [`Corner::ALL`] order; an error
/// says what is wrong with the text.
pub fn taught_corners(text: &str) -> Result<[Option<[f64; 3]>; 4], String> {
    let table: toml::Table = toml::from_str(text).map_err(|e| toml_error(text, &e))?;
    let mut out = [None; 4];
    for (k, c) in Corner::ALL.iter().enumerate() {
        let Some(v) = table.get(c.key()) else { continue };
        let xyz = v
            .as_array()
            .filter(|a| a.len() == 3)
            .and_then(|a| {
                let f: Vec<f64> = a
                    .iter()
                    .filter_map(|x| x.as_float().or_else(|| x.as_integer().map(|i| i as f64)))
                    .collect();
                (f.len() == 3 && f.iter().all(|x| x.is_finite())).then(|| [f[0], f[1], f[2]])
            })
            .ok_or_else(|| format!("{} must be three numbers (metres)", c.key()))?;
        out[k] = Some(xyz);
    }
    Ok(out)
}

/// A TOML error on one line: where, and what.
fn toml_error(text: &str, e: &toml::de::Error) -> String {
    let message = e.message().trim().replace('\n', "; ");
    match e.span() {
        Some(span) => {
            let line = text[..span.start.min(text.len())].matches('\n').count() + 1;
            format!("not valid TOML at line {line}: {message}")
        }
        None => format!("not valid TOML: {message}"),
    }
}

/// `text` with `corner` set to `xyz` (m, to the micrometre), everything else as it was (see
/// `with_entry`).
pub fn with_corner(text: &str, corner: Corner, xyz: [f64; 3]) -> Result<String, String> {
    let rounded = |v: f64| (v * 1e6).round() / 1e6;
    let value = toml::Value::Array(xyz.iter().map(|v| toml::Value::Float(rounded(*v))).collect());
    let line = format!("{} = [{:.6}, {:.6}, {:.6}]", corner.key(), xyz[0], xyz[1], xyz[2]);
    with_entry(text, corner as usize, value, line)
}

/// `text` with the pen length the corners are taught with set to `mm` (to the micrometre).
pub fn with_tool_offset(text: &str, mm: f64) -> Result<String, String> {
    let mm = (mm * 1e3).round() / 1e3;
    let at = FILE_KEYS.len() - 1;
    with_entry(text, at, toml::Value::Float(mm), format!("{} = {mm:?}", FILE_KEYS[at]))
}

/// The pen length a calibration file's text says its corners were taught with.
pub fn taught_tool_offset(text: &str) -> Result<Option<f64>, String> {
    let table: toml::Table = toml::from_str(text).map_err(|e| toml_error(text, &e))?;
    match table.get("tool_offset_mm") {
        None => Ok(None),
        Some(v) => v
            .as_float()
            .or_else(|| v.as_integer().map(|i| i as f64))
            .filter(|x| x.is_finite())
            .map(Some)
            .ok_or_else(|| "tool_offset_mm must be a number (mm)".to_string()),
    }
}

/// `text` with key `FILE_KEYS[key]` set to `value`, written as `line`: an existing line of the
/// key is replaced, a new one goes where a new file would list it, and comments stay. A value
/// the line edit cannot replace cleanly (an array over several lines) is set by rewriting the
/// file from its keys, without its comments.
fn with_entry(text: &str, key: usize, value: toml::Value, line: String) -> Result<String, String> {
    let before: toml::Table = toml::from_str(text).map_err(|e| toml_error(text, &e))?;
    let key_of = |l: &str| {
        let t = l.trim_start();
        FILE_KEYS
            .iter()
            .position(|k| t.strip_prefix(k).is_some_and(|rest| rest.trim_start().starts_with('=')))
    };
    let mut lines: Vec<String> = text.lines().map(str::to_string).collect();
    if let Some(i) = lines.iter().position(|l| key_of(l) == Some(key)) {
        lines[i] = line;
    } else {
        let at =
            lines.iter().position(|l| key_of(l).is_some_and(|k| k > key)).unwrap_or(lines.len());
        lines.insert(at, line);
    }
    let mut edited = lines.join("\n");
    edited.push('\n');
    // The edit is right when the file still parses to the same keys with the new value.
    let mut want = before.clone();
    want.insert(FILE_KEYS[key].to_string(), value);
    match toml::from_str::<toml::Table>(&edited) {
        Ok(got) if got == want => Ok(edited),
        _ => toml::to_string(&want).map_err(|e| e.to_string()),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn flat() -> CalibrationFile {
        CalibrationFile {
            top_left: [0.6, 0.105, 0.0],
            top_right: [0.6, -0.105, 0.0],
            bottom_right: [0.303, -0.105, 0.0],
            bottom_left: [0.303, 0.105, 0.0],
            canvas_width_mm: 210.0,
            canvas_height_mm: 297.0,
            lift_mm: 25.0,
            press_mm: 3.0,
            plane_tolerance_mm: 2.0,
            shape_tolerance_mm: 3.0,
            tool_offset_mm: None,
        }
    }

    #[test]
    fn horizontal_board_normal_points_down() {
        let b = Board::fit(&flat(), Vector3::new(0.0, 0.0, 0.17)).unwrap();
        assert!((b.normal - Vector3::new(0.0, 0.0, -1.0)).norm() < 1e-9);
        let (mm, depth) = b.locate(&b.point([10.0, 20.0], 3.0));
        assert!(
            (mm[0] - 10.0).abs() < 1e-9
                && (mm[1] - 20.0).abs() < 1e-9
                && (depth - 3.0).abs() < 1e-9
        );
    }

    #[test]
    fn mirrored_corners_are_refused() {
        let mut c = flat();
        std::mem::swap(&mut c.top_left, &mut c.top_right);
        std::mem::swap(&mut c.bottom_left, &mut c.bottom_right);
        let e = Board::fit(&c, Vector3::new(0.0, 0.0, 0.17)).unwrap_err();
        assert!(e.to_string().contains("behind the board"), "{e}");
    }

    #[test]
    fn corners_are_taught_into_a_new_file_in_order_and_it_loads_when_complete() {
        let shoulder = Vector3::new(0.0, 0.0, 0.17);
        let c = flat();
        let mut text = calibration_template(210.0, 297.0);
        assert_eq!(taught_corners(&text).unwrap(), [None; 4]);
        // Taught out of order, and one of them twice (the first try was off).
        let order = [
            (Corner::BottomRight, [0.1, 0.1, 0.1]),
            (Corner::TopLeft, c.top_left),
            (Corner::BottomRight, c.bottom_right),
            (Corner::BottomLeft, c.bottom_left),
            (Corner::TopRight, c.top_right),
        ];
        for (corner, xyz) in order {
            text = with_corner(&text, corner, xyz).unwrap();
        }
        let keys: Vec<&str> =
            text.lines().filter_map(|l| l.split_once(" = ").map(|(k, _)| k)).collect();
        assert_eq!(&keys[..4], &CORNERS, "{text}");
        assert!(text.starts_with("# Board calibration"), "comments stay: {text}");
        let file: CalibrationFile = toml::from_str(&text).unwrap();
        assert_eq!(file, c);
        assert_eq!(Board::fit(&file, shoulder).unwrap(), Board::fit(&c, shoulder).unwrap());
    }

    #[test]
    fn teaching_a_corner_keeps_the_operators_edits_and_comments() {
        let text = "# our easel\ncanvas_width_mm = 148\ncanvas_height_mm = 210.0\n\
                    lift_mm = 20.0 # low ceiling\ntop_left = [1, 2, 3]\n";
        let out = with_corner(text, Corner::TopLeft, [0.5, -0.1234564, 0.0]).unwrap();
        assert!(out.contains("# our easel") && out.contains("lift_mm = 20.0 # low ceiling"));
        assert!(out.contains("top_left = [0.500000, -0.123456, 0.000000]"), "{out}");
        assert_eq!(out.lines().count(), text.lines().count());
        // An array over several lines is replaced by rewriting the keys, comments lost.
        let multi = "top_left = [\n  1.0,\n  2.0,\n  3.0,\n]\ncanvas_width_mm = 210.0\n";
        let out = with_corner(multi, Corner::TopLeft, [0.25, 0.5, 0.75]).unwrap();
        assert_eq!(taught_corners(&out).unwrap()[0], Some([0.25, 0.5, 0.75]));
        let table: toml::Table = toml::from_str(&out).unwrap();
        assert_eq!(table.get("canvas_width_mm").and_then(|v| v.as_float()), Some(210.0));
    }

    #[test]
    fn a_broken_calibration_file_is_named_not_overwritten() {
        assert!(with_corner("top_left = [", Corner::TopLeft, [0.0; 3]).is_err());
        let e = taught_corners("top_right = [1.0, \"x\", 2.0]\n").unwrap_err();
        assert!(e.contains("top_right"), "{e}");
    }
}
