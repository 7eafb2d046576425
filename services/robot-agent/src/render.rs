//! Ink rendering: a canvas-sized bitmap that the pen marks wherever its tip is pressed.

use crate::model::Trajectory;
use crate::motion::MotionPlanner;

/// Pen line width (mm).
pub const PEN_WIDTH_MM: f64 = 0.7;

/// A white sheet in canvas millimetres (origin top-left, y down) that collects ink.
#[derive(Debug, Clone)]
pub struct InkCanvas {
    width_mm: f64,
    height_mm: f64,
    px_per_mm: f64,
    w: usize,
    h: usize,
    /// true = inked
    ink: Vec<bool>,
    pen_width_mm: f64,
}

impl InkCanvas {
    pub fn new(width_mm: f64, height_mm: f64, px_per_mm: f64) -> Self {
        let w = ((width_mm * px_per_mm).ceil().max(1.0)) as usize;
        let h = ((height_mm * px_per_mm).ceil().max(1.0)) as usize;
        InkCanvas {
            width_mm,
            height_mm,
            px_per_mm,
            w,
            h,
            ink: vec![false; w * h],
            pen_width_mm: PEN_WIDTH_MM,
        }
    }

    pub fn size_px(&self) -> (usize, usize) {
        (self.w, self.h)
    }

    pub fn size_mm(&self) -> [f64; 2] {
        [self.width_mm, self.height_mm]
    }

    /// Inks a pen stroke (a capsule of the pen's width) from `a` to `b` (canvas mm).
    pub fn ink_segment(&mut self, a: [f64; 2], b: [f64; 2]) {
        let s = self.px_per_mm;
        let r = self.pen_width_mm * 0.5 * s;
        let (ax, ay, bx, by) = (a[0] * s, a[1] * s, b[0] * s, b[1] * s);
        if ![ax, ay, bx, by].iter().all(|v| v.is_finite()) {
            return;
        }
        let x0 = ((ax.min(bx) - r).floor().max(0.0)) as usize;
        let y0 = ((ay.min(by) - r).floor().max(0.0)) as usize;
        let x1 = ((ax.max(bx) + r).ceil().max(0.0) as usize).min(self.w);
        let y1 = ((ay.max(by) + r).ceil().max(0.0) as usize).min(self.h);
        let (dx, dy) = (bx - ax, by - ay);
        let len2 = dx * dx + dy * dy;
        for y in y0..y1 {
            let py = y as f64 + 0.5;
            for x in x0..x1 {
                let px = x as f64 + 0.5;
                let t = if len2 > 0.0 {
                    (((px - ax) * dx + (py - ay) * dy) / len2).clamp(0.0, 1.0)
                } else {
                    0.0
                };
                let (ex, ey) = (ax + t * dx - px, ay + t * dy - py);
                if ex * ex + ey * ey <= r * r {
                    self.ink[y * self.w + x] = true;
                }
            }
        }
    }

    /// Whether the pixel under a canvas point carries ink.
    pub fn is_inked(&self, mm: [f64; 2]) -> bool {
        let x = (mm[0] * self.px_per_mm).floor();
        let y = (mm[1] * self.px_per_mm).floor();
        if x < 0.0 || y < 0.0 || x as usize >= self.w || y as usize >= self.h {
            return false;
        }
        self.ink[y as usize * self.w + x as usize]
    }

    /// Whether any pixel within `radius_mm` of a canvas point carries ink.
    pub fn is_inked_near(&self, mm: [f64; 2], radius_mm: f64) -> bool {
        let s = self.px_per_mm;
        let r = (radius_mm * s).ceil() as i64;
        let (cx, cy) = ((mm[0] * s).floor() as i64, (mm[1] * s).floor() as i64);
        for y in cy - r..=cy + r {
            for x in cx - r..=cx + r {
                if x >= 0
                    && y >= 0
                    && (x as usize) < self.w
                    && (y as usize) < self.h
                    && self.ink[y as usize * self.w + x as usize]
                {
                    return true;
                }
            }
        }
        false
    }

    /// Share of inked pixels.
    pub fn ink_fraction(&self) -> f64 {
        self.ink.iter().filter(|&&b| b).count() as f64 / self.ink.len() as f64
    }

    /// PNG: white sheet, dark ink.
    pub fn to_png(&self) -> Vec<u8> {
        let mut img = image::GrayImage::new(self.w as u32, self.h as u32);
        for (i, px) in img.pixels_mut().enumerate() {
            px.0[0] = if self.ink[i] { 24 } else { 255 };
        }
        let mut out = std::io::Cursor::new(Vec::new());
        img.write_to(&mut out, image::ImageFormat::Png)
            .expect("PNG encoding into memory cannot fail");
        out.into_inner()
    }
}

/// Default render resolution (px per mm).
pub const RENDER_PX_PER_MM: f64 = 4.0;

/// Inks wherever the pen tip is pressed into the board between consecutive samples.
pub fn render_trajectory(planner: &MotionPlanner, traj: &Trajectory) -> InkCanvas {
    let [w, h] = planner.canvas_mm();
    let mut canvas = InkCanvas::new(w, h, RENDER_PX_PER_MM);
    let mut prev = None;
    for q in &traj.joints {
        let c = planner.contact(q);
        let cur = if c.depth_mm > 0.0 { Some(c.canvas_mm) } else { None };
        if let (Some(a), Some(b)) = (prev, cur) {
            canvas.ink_segment(a, b);
        } else if let (None, Some(b)) = (prev, cur) {
            canvas.ink_segment(b, b);
        }
        prev = cur;
    }
    canvas
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn segment_inks_a_line_of_pen_width() {
        let mut c = InkCanvas::new(20.0, 10.0, 10.0);
        c.ink_segment([2.0, 5.0], [18.0, 5.0]);
        assert!(c.is_inked([10.0, 5.0]));
        assert!(c.is_inked([10.0, 5.3]));
        assert!(!c.is_inked([10.0, 5.5]));
        assert!(!c.is_inked([1.0, 5.0]));
        let f = c.ink_fraction();
        assert!((f - 16.7 * 0.7 / 200.0).abs() < 0.01, "{f}");
        let png = c.to_png();
        assert_eq!(&png[1..4], b"PNG");
    }
}
