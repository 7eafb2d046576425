//! BlazeFace (MediaPipe's short-range face detector): SSD anchors, box and keypoint decoding,
//! weighted non-maximum suppression, and a multi-window search that finds small faces in group
//! photos, faces larger than the frame (tight crops) and strongly tilted heads.

use std::sync::OnceLock;

use image::GrayImage;

use super::warp::{Window, cut};
use crate::pipeline::dnn::{DnnError, Model};

const SIDE: f64 = 128.0;
const ANCHORS: usize = 896;

/// One detected face in image pixels.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Detection {
    /// Face probability.
    pub score: f32,
    /// Box centre and size (image px); the box spans about brows to chin, ear to ear.
    pub cx: f64,
    pub cy: f64,
    pub width: f64,
    pub height: f64,
    /// Right eye, left eye, nose tip, mouth centre, right ear tragion, left ear tragion (the
    /// person's right is the image's left).
    pub keypoints: [[f64; 2]; 6],
}

impl Detection {
    /// Head roll: angle of the line from the right to the left eye (radians, y down).
    pub fn roll(&self) -> f64 {
        let [r, l] = [self.keypoints[0], self.keypoints[1]];
        (l[1] - r[1]).atan2(l[0] - r[0])
    }

    pub fn side(&self) -> f64 {
        self.width.max(self.height)
    }

    fn iou(&self, o: &Detection) -> f64 {
        let (ax0, ay0, ax1, ay1) = self.corners();
        let (bx0, by0, bx1, by1) = o.corners();
        let iw = (ax1.min(bx1) - ax0.max(bx0)).max(0.0);
        let ih = (ay1.min(by1) - ay0.max(by0)).max(0.0);
        let inter = iw * ih;
        let union = self.width * self.height + o.width * o.height - inter;
        if union <= 0.0 { 0.0 } else { inter / union }
    }

    fn corners(&self) -> (f64, f64, f64, f64) {
        (
            self.cx - self.width / 2.0,
            self.cy - self.height / 2.0,
            self.cx + self.width / 2.0,
            self.cy + self.height / 2.0,
        )
    }
}

/// Anchor centres in [0, 1] model coordinates: MediaPipe's short-range layout (strides 8, 16,
/// 16, 16; two anchors per cell on the 16×16 map, six on the 8×8 one; fixed unit size).
fn anchors() -> &'static [[f64; 2]] {
    static A: OnceLock<Vec<[f64; 2]>> = OnceLock::new();
    A.get_or_init(|| {
        let mut a = Vec::with_capacity(ANCHORS);
        for (grid, per_cell) in [(16usize, 2usize), (8, 6)] {
            for y in 0..grid {
                for x in 0..grid {
                    for _ in 0..per_cell {
                        a.push([(x as f64 + 0.5) / grid as f64, (y as f64 + 0.5) / grid as f64]);
                    }
                }
            }
        }
        a
    })
}

/// Raw model outputs → detections above `min_score` in window (model pixel) coordinates.
pub fn decode(regressors: &[f32], scores: &[f32], min_score: f32) -> Vec<Detection> {
    let anchors = anchors();
    let mut out = Vec::new();
    for (i, a) in anchors.iter().enumerate().take(scores.len().min(regressors.len() / 16)) {
        let logit = scores[i].clamp(-100.0, 100.0);
        let score = 1.0 / (1.0 + (-logit).exp());
        if score < min_score {
            continue;
        }
        let r = &regressors[i * 16..i * 16 + 16];
        let px = |k: usize, anchor: f64| (f64::from(r[k]) / SIDE + anchor) * SIDE;
        let mut keypoints = [[0.0; 2]; 6];
        for (k, kp) in keypoints.iter_mut().enumerate() {
            *kp = [px(4 + 2 * k, a[0]), px(5 + 2 * k, a[1])];
        }
        out.push(Detection {
            score,
            cx: px(0, a[0]),
            cy: px(1, a[1]),
            width: f64::from(r[2]),
            height: f64::from(r[3]),
            keypoints,
        });
    }
    out
}

/// MediaPipe's weighted NMS: overlapping detections (IoU > `iou`) are averaged by score into
/// the strongest one, which steadies the box and keypoints.
pub fn weighted_nms(mut dets: Vec<Detection>, iou: f64) -> Vec<Detection> {
    dets.sort_by(|a, b| b.score.total_cmp(&a.score));
    let mut out = Vec::new();
    let mut used = vec![false; dets.len()];
    for i in 0..dets.len() {
        if used[i] {
            continue;
        }
        let mut acc = Detection { cx: 0.0, cy: 0.0, width: 0.0, height: 0.0, ..dets[i] };
        acc.keypoints = [[0.0; 2]; 6];
        let mut total = 0.0;
        for j in i..dets.len() {
            if used[j] || dets[i].iou(&dets[j]) <= iou {
                continue;
            }
            used[j] = true;
            let w = f64::from(dets[j].score);
            total += w;
            acc.cx += w * dets[j].cx;
            acc.cy += w * dets[j].cy;
            acc.width += w * dets[j].width;
            acc.height += w * dets[j].height;
            for k in 0..6 {
                acc.keypoints[k][0] += w * dets[j].keypoints[k][0];
                acc.keypoints[k][1] += w * dets[j].keypoints[k][1];
            }
        }
        acc.cx /= total;
        acc.cy /= total;
        acc.width /= total;
        acc.height /= total;
        for kp in &mut acc.keypoints {
            kp[0] /= total;
            kp[1] /= total;
        }
        out.push(acc);
    }
    out
}

/// Runs the detector on one window of the image; detections in image pixels.
pub fn detect_window(
    model: &Model,
    gray: &GrayImage,
    win: &Window,
    min_score: f32,
) -> Result<Vec<Detection>, DnnError> {
    let input = cut(gray, win, SIDE as u32)
        .map_err(|e| DnnError::Run { model: model.spec().name, message: e.message })?;
    let out = model.run(&input)?;
    let dets = decode(&out[0], &out[1], min_score);
    let k = win.side / SIDE;
    Ok(dets
        .into_iter()
        .map(|d| {
            let c = win.to_image(d.cx, d.cy, SIDE);
            let mut kp = d.keypoints;
            for p in &mut kp {
                *p = win.to_image(p[0], p[1], SIDE);
            }
            // A rotated window's box is re-fitted axis-aligned around the same square.
            let rot = win.angle.cos().abs() + win.angle.sin().abs();
            Detection {
                cx: c[0],
                cy: c[1],
                width: d.width * k * if win.angle == 0.0 { 1.0 } else { rot.min(1.2) },
                height: d.height * k * if win.angle == 0.0 { 1.0 } else { rot.min(1.2) },
                keypoints: kp,
                ..d
            }
        })
        .collect())
}

/// How hard to look.
#[derive(Debug, Clone)]
pub struct SearchConfig {
    pub min_score: f32,
    pub nms_iou: f64,
    /// Faces smaller than this share of the image's shorter side are not looked for with
    /// tiles (the face-size gate refuses them anyway).
    pub min_face_fraction: f64,
    /// Tile sides (fractions of the shorter side) tried in turn until a big enough face is
    /// found.
    pub tile_fractions: Vec<f64>,
    /// Roll angles (radians) tried when upright windows find nothing.
    pub rolls: Vec<f64>,
}

impl Default for SearchConfig {
    fn default() -> Self {
        Self {
            min_score: 0.5,
            nms_iou: 0.3,
            min_face_fraction: 0.15,
            tile_fractions: vec![1.0, 0.6],
            rolls: vec![-0.7, 0.7],
        }
    }
}

/// Square tiles of side `frac` × the shorter side, half overlapping, over the whole image.
pub fn search_tiles(
    model: &Model,
    gray: &GrayImage,
    frac: f64,
    min_score: f32,
) -> Result<Vec<Detection>, DnnError> {
    let (w, h) = (f64::from(gray.width()), f64::from(gray.height()));
    let t = frac * w.min(h);
    if (w - h).abs() < 1.0 && frac >= 1.0 {
        return Ok(Vec::new()); // a square frame's only full-side tile is the frame itself
    }
    let step = t / 2.0;
    let nx = (((w - t) / step).ceil().max(0.0) as usize) + 1;
    let ny = (((h - t) / step).ceil().max(0.0) as usize) + 1;
    let mut all = Vec::new();
    for iy in 0..ny {
        for ix in 0..nx {
            let x0 = if nx == 1 { (w - t) / 2.0 } else { (w - t) * ix as f64 / (nx - 1) as f64 };
            let y0 = if ny == 1 { (h - t) / 2.0 } else { (h - t) * iy as f64 / (ny - 1) as f64 };
            let win = Window { cx: x0 + t / 2.0, cy: y0 + t / 2.0, side: t, angle: 0.0 };
            all.extend(detect_window(model, gray, &win, min_score)?);
        }
    }
    Ok(all)
}

/// Merges detections of the same face from several windows (weighted NMS, then a box that
/// lies inside a larger one is dropped: the same face cut by a tile edge). Largest first.
pub fn merge(all: Vec<Detection>, iou: f64) -> Vec<Detection> {
    let mut faces = weighted_nms(all, iou);
    faces.sort_by(|a, b| b.side().total_cmp(&a.side()));
    let mut kept: Vec<Detection> = Vec::new();
    for f in faces {
        let inside = kept
            .iter()
            .any(|k| (f.cx - k.cx).abs() < k.width / 2.0 && (f.cy - k.cy).abs() < k.height / 2.0);
        if !inside {
            kept.push(f);
        }
    }
    kept
}

/// All faces found (image px), largest first.
///
/// Windows, cheapest first, stopping as soon as a face big enough to draw is found: the whole
/// frame letterboxed; the frame zoomed out (a face filling or overflowing a tight crop); square
/// tiles at the shorter side and at 0.6 of it, half overlapping (small faces in a group photo);
/// finally the whole frame rolled both ways (heads tilted past the detector's own tolerance).
pub fn search(
    model: &Model,
    gray: &GrayImage,
    cfg: &SearchConfig,
) -> Result<Vec<Detection>, DnnError> {
    let (w, h) = (f64::from(gray.width()), f64::from(gray.height()));
    let (long, short) = (w.max(h), w.min(h));
    let centre = Window { cx: w / 2.0, cy: h / 2.0, side: long, angle: 0.0 };
    let min_side = cfg.min_face_fraction * short;
    let mut all = Vec::new();
    let good = |dets: &[Detection]| dets.iter().any(|d| d.side() >= min_side * 1.5);

    all.extend(detect_window(model, gray, &centre, cfg.min_score)?);
    if !good(&all) {
        let zoomed = Window { side: long / 0.6, ..centre };
        all.extend(detect_window(model, gray, &zoomed, cfg.min_score)?);
    }
    for &frac in &cfg.tile_fractions {
        if good(&all) {
            break;
        }
        all.extend(search_tiles(model, gray, frac, cfg.min_score)?);
    }
    if all.is_empty() {
        for &roll in &cfg.rolls {
            for side in [long, long / 0.6] {
                let win = Window { side, angle: roll, ..centre };
                all.extend(detect_window(model, gray, &win, cfg.min_score)?);
            }
        }
    }
    Ok(merge(all, cfg.nms_iou))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn anchor_layout_matches_the_model() {
        let a = anchors();
        assert_eq!(a.len(), ANCHORS);
        assert_eq!(a[0], [1.0 / 32.0, 1.0 / 32.0]);
        assert_eq!(a[1], a[0]);
        assert_eq!(a[512], [1.0 / 16.0, 1.0 / 16.0]);
        assert_eq!(a[895], [15.0 / 16.0, 15.0 / 16.0]);
    }

    #[test]
    fn decode_places_boxes_relative_to_anchors() {
        let mut reg = vec![0f32; ANCHORS * 16];
        let mut sc = vec![-10f32; ANCHORS];
        sc[512] = 3.0;
        reg[512 * 16] = 4.0; // 4 px right of the anchor
        reg[512 * 16 + 2] = 30.0;
        reg[512 * 16 + 3] = 20.0;
        let d = decode(&reg, &sc, 0.5);
        assert_eq!(d.len(), 1);
        assert!((d[0].cx - (8.0 + 4.0)).abs() < 1e-9 && (d[0].cy - 8.0).abs() < 1e-9);
        assert_eq!((d[0].width, d[0].height), (30.0, 20.0));
        assert!((d[0].score - 0.952_574_1).abs() < 1e-5);
    }

    #[test]
    fn weighted_nms_merges_overlaps_only() {
        let d = |cx: f64, score: f32| Detection {
            score,
            cx,
            cy: 50.0,
            width: 20.0,
            height: 20.0,
            keypoints: [[cx, 50.0]; 6],
        };
        let out = weighted_nms(vec![d(50.0, 0.9), d(52.0, 0.9), d(100.0, 0.6)], 0.3);
        assert_eq!(out.len(), 2);
        assert!((out[0].cx - 51.0).abs() < 1e-9);
        assert_eq!(out[1].cx, 100.0);
    }
}
