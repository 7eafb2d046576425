//! The 468-point face mesh: where it is cut from the image, how its points come back, and the
//! named contours (jaw, eyes, brows, nose, lips) the sketch draws.

use image::GrayImage;

use super::blazeface::Detection;
use super::warp::{Window, cut};
use crate::pipeline::dnn::{DnnError, Model};

const SIDE: f64 = 192.0;
pub const POINTS: usize = 468;

/// Face mesh points in image pixels (x, y; z in the same scale, negative towards the camera).
#[derive(Debug, Clone)]
pub struct FaceMesh {
    pub points: Vec<[f64; 3]>,
    /// Face presence probability from the mesh model's own head.
    pub presence: f32,
    /// The window the mesh was computed in.
    pub window: Window,
}

impl FaceMesh {
    pub fn xy(&self, i: usize) -> [f64; 2] {
        [self.points[i][0], self.points[i][1]]
    }

    /// Head roll from the outer eye corners (radians, y down).
    pub fn roll(&self) -> f64 {
        let (r, l) = (self.xy(33), self.xy(263));
        (l[1] - r[1]).atan2(l[0] - r[0])
    }

    /// Distance between the outer eye corners: the face's scale.
    pub fn eye_span(&self) -> f64 {
        let (r, l) = (self.xy(33), self.xy(263));
        ((l[0] - r[0]).powi(2) + (l[1] - r[1]).powi(2)).sqrt()
    }
}

/// The mesh model's window for a detection: centred on the box, rolled with the eyes, 1.5× the
/// box (MediaPipe's own rule).
pub fn window_from_detection(d: &Detection) -> Window {
    Window { cx: d.cx, cy: d.cy, side: 1.5 * d.side(), angle: d.roll() }
}

/// The window for the next pass, from a previous mesh: its points' box in the rolled frame,
/// 1.5× (MediaPipe's tracking rule), which centres the face better than the detector's box.
pub fn window_from_mesh(m: &FaceMesh) -> Window {
    let angle = m.roll();
    let (s, c) = angle.sin_cos();
    let (mut x0, mut y0, mut x1, mut y1) = (f64::MAX, f64::MAX, f64::MIN, f64::MIN);
    for p in &m.points {
        let (u, v) = (c * p[0] + s * p[1], -s * p[0] + c * p[1]);
        x0 = x0.min(u);
        x1 = x1.max(u);
        y0 = y0.min(v);
        y1 = y1.max(v);
    }
    let (u, v) = ((x0 + x1) / 2.0, (y0 + y1) / 2.0);
    Window { cx: c * u - s * v, cy: s * u + c * v, side: 1.5 * (x1 - x0).max(y1 - y0), angle }
}

/// Runs the mesh model in `win`.
pub fn mesh(model: &Model, gray: &GrayImage, win: &Window) -> Result<FaceMesh, DnnError> {
    let input = cut(gray, win, SIDE as u32)
        .map_err(|e| DnnError::Run { model: model.spec().name, message: e.message })?;
    let out = model.run(&input)?;
    let (raw, flag) = (&out[0], &out[1]);
    if raw.len() < POINTS * 3 || flag.is_empty() {
        return Err(DnnError::Run {
            model: model.spec().name,
            message: format!("unexpected output sizes {} and {}", raw.len(), flag.len()),
        });
    }
    let k = win.side / SIDE;
    let points = (0..POINTS)
        .map(|i| {
            let p = win.to_image(f64::from(raw[3 * i]), f64::from(raw[3 * i + 1]), SIDE);
            [p[0], p[1], f64::from(raw[3 * i + 2]) * k]
        })
        .collect();
    let presence = 1.0 / (1.0 + (-flag[0].clamp(-100.0, 100.0)).exp());
    Ok(FaceMesh { points, presence, window: *win })
}

/// Detection → mesh, refined once from its own points.
pub fn mesh_for(model: &Model, gray: &GrayImage, d: &Detection) -> Result<FaceMesh, DnnError> {
    let first = mesh(model, gray, &window_from_detection(d))?;
    if first.presence < 0.5 {
        return Ok(first);
    }
    let second = mesh(model, gray, &window_from_mesh(&first))?;
    Ok(if second.presence >= first.presence * 0.8 { second } else { first })
}

/// Named contours, as mesh indices in drawing order (MediaPipe's published topology). "Right"
/// is the person's right (the image's left).
pub mod contour {
    /// Face outline from the right temple over the jaw and chin to the left temple.
    pub const JAW: &[usize] = &[
        127, 234, 93, 132, 58, 172, 136, 150, 149, 176, 148, 152, 377, 400, 378, 379, 365, 397,
        288, 361, 323, 454, 356,
    ];
    /// The forehead part of the outline (right temple over the top to the left temple).
    pub const FOREHEAD: &[usize] =
        &[127, 162, 21, 54, 103, 67, 109, 10, 338, 297, 332, 284, 251, 389, 356];
    pub const RIGHT_EYE_UPPER: &[usize] = &[33, 246, 161, 160, 159, 158, 157, 173, 133];
    pub const RIGHT_EYE_LOWER: &[usize] = &[33, 7, 163, 144, 145, 153, 154, 155, 133];
    pub const LEFT_EYE_UPPER: &[usize] = &[263, 466, 388, 387, 386, 385, 384, 398, 362];
    pub const LEFT_EYE_LOWER: &[usize] = &[263, 249, 390, 373, 374, 380, 381, 382, 362];
    /// Brows, outer end first: upper and lower edges.
    pub const RIGHT_BROW_UPPER: &[usize] = &[70, 63, 105, 66, 107];
    pub const RIGHT_BROW_LOWER: &[usize] = &[46, 53, 52, 65, 55];
    pub const LEFT_BROW_UPPER: &[usize] = &[300, 293, 334, 296, 336];
    pub const LEFT_BROW_LOWER: &[usize] = &[276, 283, 282, 295, 285];
    /// Nose base: right ala, under the tip, left ala.
    pub const NOSE_BASE: &[usize] = &[48, 64, 98, 97, 2, 326, 327, 294, 278];
    /// Nose ridge from between the eyes to the tip.
    pub const NOSE_RIDGE: &[usize] = &[168, 6, 197, 195, 5, 4, 1];
    /// Inner corners of the eyes (the ridge line starts beside them).
    pub const RIGHT_EYE_INNER: usize = 133;
    pub const LEFT_EYE_INNER: usize = 362;
    pub const RIGHT_ALA: usize = 129;
    pub const LEFT_ALA: usize = 358;
    pub const LIPS_UPPER_OUTER: &[usize] = &[61, 185, 40, 39, 37, 0, 267, 269, 270, 409, 291];
    pub const LIPS_LOWER_OUTER: &[usize] = &[61, 146, 91, 181, 84, 17, 314, 405, 321, 375, 291];
    pub const LIPS_UPPER_INNER: &[usize] = &[78, 191, 80, 81, 82, 13, 312, 311, 310, 415, 308];
    pub const LIPS_LOWER_INNER: &[usize] = &[78, 95, 88, 178, 87, 14, 317, 402, 318, 324, 308];
    /// Temple points at ear level (where an ear would attach), right and left.
    pub const RIGHT_TEMPLE: usize = 234;
    pub const LEFT_TEMPLE: usize = 454;
    pub const CHIN: usize = 152;
    pub const FOREHEAD_TOP: usize = 10;
}
