//! Synthetic sketches with a known centreline: thick, optionally anti-aliased polylines
//! rendered into a `GrayImage`. Tests and benches use them to check stroke extraction
//! against the true drawing (length, stroke count) without fixture files.

use crate::pipeline::{Point, Polyline};
use image::{GrayImage, Luma};

/// A white sheet that polylines are inked onto.
#[derive(Debug, Clone)]
pub struct SynthSketch {
    w: u32,
    h: u32,
    /// Ink coverage per pixel, 0..=1.
    ink: Vec<f32>,
    /// Sum of the drawn centrelines' lengths.
    pub true_length: f64,
}

impl SynthSketch {
    pub fn new(w: u32, h: u32) -> Self {
        SynthSketch { w, h, ink: vec![0.0; (w * h) as usize], true_length: 0.0 }
    }

    /// Inks a polyline `width` px wide with round caps and joins. `antialias` gives the
    /// soft edges real sketches have; otherwise pixels are fully in or out.
    pub fn polyline(&mut self, pts: &[Point], width: f64, antialias: bool) {
        let r = 0.5 * width;
        for s in pts.windows(2) {
            self.segment(s[0], s[1], r, antialias);
        }
        self.true_length += super::geom::length(pts);
    }

    fn segment(&mut self, a: Point, b: Point, r: f64, aa: bool) {
        let pad = r + 1.0;
        let x0 = (a[0].min(b[0]) - pad).floor().max(0.0) as u32;
        let y0 = (a[1].min(b[1]) - pad).floor().max(0.0) as u32;
        let x1 = ((a[0].max(b[0]) + pad).ceil() as u32).min(self.w);
        let y1 = ((a[1].max(b[1]) + pad).ceil() as u32).min(self.h);
        let (dx, dy) = (b[0] - a[0], b[1] - a[1]);
        let l2 = dx * dx + dy * dy;
        for y in y0..y1 {
            for x in x0..x1 {
                // Pixel centre at +0.5, matching the extractor's coordinates.
                let (px, py) = (f64::from(x) + 0.5, f64::from(y) + 0.5);
                let t = if l2 > 0.0 {
                    (((px - a[0]) * dx + (py - a[1]) * dy) / l2).clamp(0.0, 1.0)
                } else {
                    0.0
                };
                let d = ((a[0] + t * dx - px).powi(2) + (a[1] + t * dy - py).powi(2)).sqrt();
                let cov = if aa {
                    (r + 0.5 - d).clamp(0.0, 1.0)
                } else if d <= r {
                    1.0
                } else {
                    0.0
                };
                let k = (y * self.w + x) as usize;
                self.ink[k] = self.ink[k].max(cov as f32);
            }
        }
    }

    pub fn image(&self) -> GrayImage {
        GrayImage::from_fn(self.w, self.h, |x, y| {
            let c = self.ink[(y * self.w + x) as usize];
            Luma([(255.0 * (1.0 - c)).round() as u8])
        })
    }
}

/// Points on a circular arc from angle `a0` to `a1` (radians), about 1 px apart.
pub fn arc(c: Point, r: f64, a0: f64, a1: f64) -> Polyline {
    let n = ((r * (a1 - a0).abs()).ceil() as usize).max(2);
    (0..=n)
        .map(|k| {
            let a = a0 + (a1 - a0) * k as f64 / n as f64;
            [c[0] + r * a.cos(), c[1] + r * a.sin()]
        })
        .collect()
}

/// A closed circle (first == last).
pub fn circle(c: Point, r: f64) -> Polyline {
    let mut p = arc(c, r, 0.0, std::f64::consts::TAU);
    let first = p[0];
    *p.last_mut().expect("arc has points") = first;
    p
}

/// SplitMix64, so generated sketches are the same everywhere.
#[derive(Debug, Clone)]
pub struct Rng(pub u64);
impl Rng {
    pub fn next_u64(&mut self) -> u64 {
        self.0 = self.0.wrapping_add(0x9E37_79B9_7F4A_7C15);
        let mut z = self.0;
        z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
        z ^ (z >> 31)
    }
    /// Uniform in [lo, hi).
    pub fn range(&mut self, lo: f64, hi: f64) -> f64 {
        lo + (hi - lo) * (self.next_u64() >> 11) as f64 / (1u64 << 53) as f64
    }
}

/// A smooth wandering curve (a random walk on the heading) of about `len` px.
fn wander(rng: &mut Rng, start: Point, heading: f64, len: f64, bend: f64) -> Polyline {
    let mut p = start;
    let mut h = heading;
    let mut turn = 0.0;
    let mut out = vec![p];
    let steps = (len / 2.0) as usize;
    for _ in 0..steps {
        turn = 0.85 * turn + rng.range(-bend, bend);
        h += turn;
        p = [p[0] + 2.0 * h.cos(), p[1] + 2.0 * h.sin()];
        out.push(p);
    }
    out
}

/// Separate wandering curves, one per `cell`² tile, kept inside their tile so no two
/// touch: the true centreline length is then exactly what extraction should find.
pub fn separate_curves(size: u32, cell: u32, width: f64, seed: u64) -> (GrayImage, f64) {
    let mut rng = Rng(seed);
    let mut sk = SynthSketch::new(size, size);
    let m = 2.0 + width;
    for ty in 0..size / cell {
        for tx in 0..size / cell {
            let (x0, y0) = (f64::from(tx * cell), f64::from(ty * cell));
            let c = f64::from(cell);
            let start = [x0 + 0.5 * c, y0 + 0.5 * c];
            let heading = rng.range(0.0, 6.3);
            let p = wander(&mut rng, start, heading, 1.5 * c, 0.04);
            let p: Polyline = p
                .into_iter()
                .take_while(|q| {
                    q[0] > x0 + m && q[1] > y0 + m && q[0] < x0 + c - m && q[1] < y0 + c - m
                })
                .collect();
            if p.len() >= 8 {
                sk.polyline(&p, width, true);
            }
        }
    }
    let len = sk.true_length;
    (sk.image(), len)
}

/// A dense line-portrait-like sketch: a head outline, eyes (circles), brows, nose,
/// mouth, and many hair and shading curves, 3–5 px wide, anti-aliased, on `size`².
/// Returns the sketch and its true centreline length.
pub fn portrait_like(size: u32, seed: u64) -> (GrayImage, f64) {
    let mut rng = Rng(seed);
    let mut sk = SynthSketch::new(size, size);
    let s = f64::from(size);
    let c = [0.5 * s, 0.52 * s];
    let keep_in = |p: &Polyline| -> Polyline {
        p.iter()
            .take_while(|q| q[0] > 6.0 && q[1] > 6.0 && q[0] < s - 6.0 && q[1] < s - 6.0)
            .copied()
            .collect()
    };
    let draw = |sk: &mut SynthSketch, p: Polyline, w: f64| {
        if p.len() >= 2 {
            sk.polyline(&p, w, true);
        }
    };
    // Head outline: an ellipse-ish closed curve.
    let head: Polyline = {
        let mut h: Polyline = (0..=400)
            .map(|k| {
                let a = std::f64::consts::TAU * f64::from(k) / 400.0;
                let rx = 0.30 * s * (1.0 + 0.04 * (3.0 * a).sin());
                [c[0] + rx * a.cos(), c[1] + 0.38 * s * a.sin()]
            })
            .collect();
        let f = h[0];
        *h.last_mut().expect("points") = f;
        h
    };
    draw(&mut sk, head, 5.0);
    for side in [-1.0, 1.0] {
        let e = [c[0] + side * 0.12 * s, c[1] - 0.06 * s];
        draw(&mut sk, circle(e, 0.035 * s), 4.0);
        draw(&mut sk, circle(e, 0.012 * s), 3.0);
        let brow = arc([e[0], e[1] + 0.05 * s], 0.1 * s, -2.2, -0.95);
        draw(&mut sk, brow, 5.0);
        let lid = arc([e[0], e[1] + 0.03 * s], 0.07 * s, -2.4, -0.7);
        draw(&mut sk, lid, 3.0);
    }
    draw(
        &mut sk,
        vec![
            [c[0] - 0.01 * s, c[1] - 0.02 * s],
            [c[0] - 0.035 * s, c[1] + 0.1 * s],
            [c[0] + 0.02 * s, c[1] + 0.11 * s],
        ],
        4.0,
    );
    draw(&mut sk, arc([c[0], c[1] + 0.05 * s], 0.14 * s, 0.95, 2.2), 4.0);
    draw(&mut sk, arc([c[0], c[1] + 0.12 * s], 0.08 * s, 0.9, 2.25), 3.0);
    // Hair: long wandering curves from the top of the head outwards and down.
    for k in 0..140 {
        let a = std::f64::consts::PI * (1.05 + 0.9 * f64::from(k) / 140.0);
        // Start just outside the outline so hair does not run along it.
        let start = [c[0] + 0.33 * s * a.cos(), c[1] + 0.41 * s * a.sin()];
        let len = rng.range(0.08, 0.35) * s;
        let heading = a + rng.range(-0.6, 0.6);
        let p = wander(&mut rng, start, heading, len, 0.03);
        let w = rng.range(3.0, 5.0);
        draw(&mut sk, keep_in(&p), w);
    }
    // Shading and detail strokes scattered over the face and shoulders.
    for _ in 0..220 {
        let start = [rng.range(0.1, 0.9) * s, rng.range(0.1, 0.95) * s];
        let len = rng.range(0.02, 0.12) * s;
        let heading = rng.range(0.0, 6.3);
        let p = wander(&mut rng, start, heading, len, 0.05);
        let w = rng.range(3.0, 5.0);
        draw(&mut sk, keep_in(&p), w);
    }
    // Shoulders.
    for side in [-1.0, 1.0] {
        let p = wander(
            &mut rng,
            [c[0] + side * 0.12 * s, c[1] + 0.38 * s],
            if side > 0.0 { 0.35 } else { std::f64::consts::PI - 0.35 },
            0.4 * s,
            0.01,
        );
        draw(&mut sk, keep_in(&p), 5.0);
    }
    let len = sk.true_length;
    (sk.image(), len)
}
