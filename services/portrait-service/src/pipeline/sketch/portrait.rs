//! The learned local portrait: face-mesh contours drawn as smooth curves and snapped to the
//! photo's own edges, the person mask's outline for the hair silhouette, neck and shoulders,
//! and a few long photo lines inside the person (hair flow, glasses, beard) where no feature
//! line already is.
//!
//! Everything is drawn from this photo's geometry: a feature whose line finds no support in the
//! image (a hairline hidden under a fringe, an ear behind hair) is left out rather than drawn
//! from the template, and nothing is drawn outside the person.

use image::GrayImage;
use opencv::{
    core::{self, Mat, MatTraitConst, MatTraitConstManual, Point as CvPoint, Scalar, Size, Vector},
    imgproc,
};

use crate::pipeline::Polyline;
use crate::pipeline::decode::gray_as_mat;
use crate::pipeline::dnn::Models;
use crate::pipeline::landmarks::{
    Detection, FaceMesh, SearchConfig, mesh::contour as c, mesh_for, search,
};
use crate::pipeline::segment::person_mask;

/// What the learned stage found in a crop, and the lines it drew (crop pixels).
#[derive(Debug, Clone)]
pub struct Portrait {
    pub detection: Detection,
    pub mesh: FaceMesh,
    /// Person probability, 0–255, crop size.
    pub mask: GrayImage,
    /// Named vector lines, before rasterising.
    pub lines: Vec<(&'static str, Polyline)>,
    /// Extra photo lines (skeleton pixels, 1 = ink) kept inside the person.
    pub detail: Vec<u8>,
}

/// Tuning of the learned drawing; lengths are for a 512 px crop and scale with it.
#[derive(Debug, Clone)]
pub struct PortraitConfig {
    /// How far (px) a contour point may move to meet the photo's edge.
    pub snap_px: f64,
    /// Below this share of the strongest edge a contour piece is unsupported.
    pub min_support: f32,
    /// At most this many extra photo lines, each at least `detail_min_px` long.
    pub detail_lines: usize,
    pub detail_min_px: f64,
    /// Extra lines closer than this (px) to a feature line are dropped (they repeat it).
    pub detail_clearance_px: f64,
}

impl Default for PortraitConfig {
    fn default() -> Self {
        Self {
            snap_px: 5.0,
            min_support: 0.12,
            detail_lines: 10,
            detail_min_px: 40.0,
            detail_clearance_px: 9.0,
        }
    }
}

type P = [f64; 2];

fn lerp(a: P, b: P, t: f64) -> P {
    [a[0] + (b[0] - a[0]) * t, a[1] + (b[1] - a[1]) * t]
}

fn dist(a: P, b: P) -> f64 {
    ((a[0] - b[0]).powi(2) + (a[1] - b[1]).powi(2)).sqrt()
}

/// Scalar field over the crop with bilinear lookup.
struct Field {
    w: usize,
    h: usize,
    v: Vec<f32>,
}

impl Field {
    fn at(&self, p: P) -> f32 {
        let x = p[0].clamp(0.0, (self.w - 1) as f64);
        let y = p[1].clamp(0.0, (self.h - 1) as f64);
        let (x0, y0) = (x.floor() as usize, y.floor() as usize);
        let (x1, y1) = ((x0 + 1).min(self.w - 1), (y0 + 1).min(self.h - 1));
        let (fx, fy) = ((x - x0 as f64) as f32, (y - y0 as f64) as f32);
        let g = |x: usize, y: usize| self.v[y * self.w + x];
        let top = g(x0, y0) * (1.0 - fx) + g(x1, y0) * fx;
        let bot = g(x0, y1) * (1.0 - fx) + g(x1, y1) * fx;
        top * (1.0 - fy) + bot * fy
    }

    /// Scales so the 99th percentile is 1.
    fn normalise(mut self) -> Self {
        let mut s: Vec<f32> = self.v.iter().copied().filter(|v| *v > 0.0).collect();
        if s.is_empty() {
            return self;
        }
        let k = (s.len() as f64 * 0.99) as usize;
        let k = k.min(s.len() - 1);
        let (_, p, _) = s.select_nth_unstable_by(k, |a, b| a.total_cmp(b));
        let p = p.max(1e-3);
        for v in &mut self.v {
            *v = (*v / p).clamp(0.0, 1.5);
        }
        self
    }
}

/// Edge fields of the crop: intensity-edge strength and dark-ridge strength (DoG).
struct Fields {
    edge: Field,
    ridge: Field,
    gray: Field,
}

fn fields(face: &GrayImage) -> opencv::Result<Fields> {
    let (w, h) = (face.width() as usize, face.height() as usize);
    let s = (w.min(h) as f64) / 512.0;
    let src = gray_as_mat(face)?;
    let mut f = Mat::default();
    src.convert_to(&mut f, core::CV_32F, 1.0, 0.0)?;
    let blur = |m: &Mat, sigma: f64| -> opencv::Result<Mat> {
        let mut o = Mat::default();
        imgproc::gaussian_blur(m, &mut o, Size::new(0, 0), sigma, sigma, core::BORDER_REPLICATE)?;
        Ok(o)
    };
    let g1 = blur(&f, 1.6 * s)?;
    let g2 = blur(&f, 1.6 * s * 1.8)?;
    let mut gx = Mat::default();
    let mut gy = Mat::default();
    imgproc::sobel(&g1, &mut gx, core::CV_32F, 1, 0, 3, 1.0, 0.0, core::BORDER_REPLICATE)?;
    imgproc::sobel(&g1, &mut gy, core::CV_32F, 0, 1, 3, 1.0, 0.0, core::BORDER_REPLICATE)?;
    let (a, b) = (g1.data_typed::<f32>()?, g2.data_typed::<f32>()?);
    let (x, y) = (gx.data_typed::<f32>()?, gy.data_typed::<f32>()?);
    let edge = (0..w * h).map(|i| (x[i] * x[i] + y[i] * y[i]).sqrt()).collect();
    let ridge = (0..w * h).map(|i| (b[i] - a[i]).max(0.0)).collect();
    Ok(Fields {
        edge: Field { w, h, v: edge }.normalise(),
        ridge: Field { w, h, v: ridge }.normalise(),
        gray: Field { w, h, v: a.to_vec() },
    })
}

/// Uniform Catmull–Rom spline through `pts`, sampled about every `step` px.
fn spline(pts: &[P], step: f64) -> Vec<P> {
    if pts.len() < 3 {
        return pts.to_vec();
    }
    let n = pts.len();
    let get = |i: isize| pts[i.clamp(0, n as isize - 1) as usize];
    let mut out = Vec::new();
    for i in 0..n - 1 {
        let (p0, p1, p2, p3) =
            (get(i as isize - 1), get(i as isize), get(i as isize + 1), get(i as isize + 2));
        let k = (dist(p1, p2) / step).ceil().max(1.0) as usize;
        for j in 0..k {
            let t = j as f64 / k as f64;
            let (t2, t3) = (t * t, t * t * t);
            let f = |a: f64, b: f64, c: f64, d: f64| {
                0.5 * (2.0 * b
                    + (-a + c) * t
                    + (2.0 * a - 5.0 * b + 4.0 * c - d) * t2
                    + (-a + 3.0 * b - 3.0 * c + d) * t3)
            };
            out.push([f(p0[0], p1[0], p2[0], p3[0]), f(p0[1], p1[1], p2[1], p3[1])]);
        }
    }
    out.push(pts[n - 1]);
    out
}

/// Moving average of a polyline (ends kept).
fn smooth(pts: &[P], radius: usize) -> Vec<P> {
    let n = pts.len();
    if n < 3 || radius == 0 {
        return pts.to_vec();
    }
    (0..n)
        .map(|i| {
            if i == 0 || i == n - 1 {
                return pts[i];
            }
            let r = radius.min(i).min(n - 1 - i);
            let (mut x, mut y) = (0.0, 0.0);
            for p in &pts[i - r..=i + r] {
                x += p[0];
                y += p[1];
            }
            let k = (2 * r + 1) as f64;
            [x / k, y / k]
        })
        .collect()
}

/// Moves each point of a dense curve along its normal, by at most `radius`, to the strongest
/// response of `field` (a mild pull to zero keeps it from jumping to a neighbouring feature),
/// then smooths the offsets. Returns the curve and each point's support (field value there).
fn snap(pts: &[P], field: &Field, radius: f64) -> (Vec<P>, Vec<f32>) {
    let n = pts.len();
    if n < 2 || radius <= 0.0 {
        return (pts.to_vec(), pts.iter().map(|p| field.at(*p)).collect());
    }
    let normal = |i: usize| {
        let a = pts[i.saturating_sub(1)];
        let b = pts[(i + 1).min(n - 1)];
        let (dx, dy) = (b[0] - a[0], b[1] - a[1]);
        let l = (dx * dx + dy * dy).sqrt().max(1e-9);
        [-dy / l, dx / l]
    };
    let mut off = vec![0.0; n];
    for (i, o) in off.iter_mut().enumerate() {
        let nv = normal(i);
        let (mut best, mut best_t) = (f64::MIN, 0.0);
        let mut t = -radius;
        while t <= radius + 1e-9 {
            let q = [pts[i][0] + t * nv[0], pts[i][1] + t * nv[1]];
            let v = f64::from(field.at(q)) - 0.25 * (t.abs() / radius);
            if v > best {
                best = v;
                best_t = t;
            }
            t += 0.5;
        }
        *o = best_t;
    }
    // Median of 5 then mean of 5: one stray jump does not bend the line.
    let med: Vec<f64> = (0..n)
        .map(|i| {
            let mut w: Vec<f64> = off[i.saturating_sub(2)..(i + 3).min(n)].to_vec();
            w.sort_by(f64::total_cmp);
            w[w.len() / 2]
        })
        .collect();
    let out: Vec<P> = (0..n)
        .map(|i| {
            let w = &med[i.saturating_sub(2)..(i + 3).min(n)];
            let t = w.iter().sum::<f64>() / w.len() as f64;
            let nv = normal(i);
            [pts[i][0] + t * nv[0], pts[i][1] + t * nv[1]]
        })
        .collect();
    let support = out.iter().map(|p| field.at(*p)).collect();
    (out, support)
}

/// Keeps the runs of a curve whose (smoothed) support is at least `min`, each at least
/// `min_len` px long.
fn supported_runs(pts: &[P], support: &[f32], min: f32, min_len: f64) -> Vec<Polyline> {
    let n = pts.len();
    let sm: Vec<f32> = (0..n)
        .map(|i| {
            let w = &support[i.saturating_sub(3)..(i + 4).min(n)];
            w.iter().sum::<f32>() / w.len() as f32
        })
        .collect();
    let mut runs = Vec::new();
    let mut cur: Polyline = Vec::new();
    for i in 0..n {
        if sm[i] >= min {
            cur.push(pts[i]);
        } else if !cur.is_empty() {
            runs.push(std::mem::take(&mut cur));
        }
    }
    if !cur.is_empty() {
        runs.push(cur);
    }
    runs.retain(|r| length(r) >= min_len);
    runs
}

fn length(p: &[P]) -> f64 {
    p.windows(2).map(|w| dist(w[0], w[1])).sum()
}

fn mean(v: &[f32]) -> f32 {
    if v.is_empty() { 0.0 } else { v.iter().sum::<f32>() / v.len() as f32 }
}

/// Is point `p` inside polygon `poly` (even–odd rule)?
fn inside(poly: &[P], p: P) -> bool {
    let mut c = false;
    let n = poly.len();
    for i in 0..n {
        let (a, b) = (poly[i], poly[(i + 1) % n]);
        if (a[1] > p[1]) != (b[1] > p[1]) {
            let x = a[0] + (p[1] - a[1]) / (b[1] - a[1]) * (b[0] - a[0]);
            if p[0] < x {
                c = !c;
            }
        }
    }
    c
}

/// Finds the learned geometry in a face crop; `None` when the crop holds no face the mesh
/// confirms.
pub fn analyse(
    models: &Models,
    face: &GrayImage,
) -> Result<Option<(Detection, FaceMesh, GrayImage)>, String> {
    let cfg =
        SearchConfig { min_face_fraction: 0.1, tile_fractions: vec![], ..SearchConfig::default() };
    let dets = search(&models.detector, face, &cfg).map_err(|e| e.to_string())?;
    let Some(det) = dets.first().copied() else { return Ok(None) };
    let mesh = mesh_for(&models.mesh, face, &det).map_err(|e| e.to_string())?;
    if mesh.presence < 0.5 {
        return Ok(None);
    }
    let mask = person_mask(&models.segmenter, face).map_err(|e| e.to_string())?;
    Ok(Some((det, mesh, mask)))
}

/// Draws the portrait's lines from the learned geometry.
pub fn draw(
    face: &GrayImage,
    det: Detection,
    mesh: FaceMesh,
    mask: GrayImage,
    cfg: &PortraitConfig,
) -> opencv::Result<Portrait> {
    let (w, h) = (face.width() as usize, face.height() as usize);
    let s = (w.min(h) as f64) / 512.0;
    let region = PersonRegion::new(&mesh);
    let mask = region.clip(mask);
    let f = fields(face)?;
    let pt = |i: usize| mesh.xy(i);
    let pts = |idx: &[usize]| idx.iter().map(|&i| pt(i)).collect::<Vec<P>>();
    let es = mesh.eye_span().max(8.0);
    let step = 3.0 * s;
    let snap_r = cfg.snap_px * s;
    let mut lines: Vec<(&'static str, Polyline)> = Vec::new();
    let bin: Vec<bool> = mask.as_raw().iter().map(|&v| v >= 128).collect();
    let in_mask = |p: P| {
        let (x, y) = (p[0].round() as isize, p[1].round() as isize);
        x >= 0 && y >= 0 && (x as usize) < w && (y as usize) < h && bin[y as usize * w + x as usize]
    };

    // Jaw and chin: an intensity edge (skin against neck shadow or background).
    let jaw = spline(&pts(c::JAW), step);
    let (jaw_s, sup) = snap(&jaw, &f.edge, snap_r * 1.4);
    for r in supported_runs(&jaw_s, &sup, cfg.min_support, 20.0 * s) {
        lines.push(("jaw", smooth(&r, 2)));
    }

    // Eyes: upper lid always; lower lid, iris and pupil when the eye is open.
    for (upper, lower, name) in [
        (c::RIGHT_EYE_UPPER, c::RIGHT_EYE_LOWER, "right_eye"),
        (c::LEFT_EYE_UPPER, c::LEFT_EYE_LOWER, "left_eye"),
    ] {
        let up = pts(upper);
        let lo = pts(lower);
        let width = dist(up[0], up[up.len() - 1]).max(1.0);
        let open = dist(up[4], lo[4]) / width;
        let (u, _) = snap(&spline(&up, step), &f.ridge, snap_r * 0.5);
        lines.push((name, smooth(&u, 1)));
        if open > 0.18 {
            // The lower lid is drawn shorter: the lash line fades towards the corners.
            let inner: Vec<P> = lo[2..lo.len() - 1].to_vec();
            let (l, _) = snap(&spline(&inner, step), &f.ridge, snap_r * 0.4);
            lines.push((name, smooth(&l, 1)));
            let poly: Vec<P> = up.iter().chain(lo.iter().rev()).copied().collect();
            if let Some(iris) = iris(&f.gray, &poly, width, s) {
                lines.extend(iris.into_iter().map(|l| (name, l)));
            }
        }
    }

    // Brows: the midline between their upper and lower edges, pulled to the dark ridge.
    for (upper, lower) in
        [(c::RIGHT_BROW_UPPER, c::RIGHT_BROW_LOWER), (c::LEFT_BROW_UPPER, c::LEFT_BROW_LOWER)]
    {
        let mid: Vec<P> =
            upper.iter().zip(lower.iter()).map(|(&a, &b)| lerp(pt(a), pt(b), 0.5)).collect();
        let (b, _) = snap(&spline(&mid, step), &f.ridge, snap_r * 0.6);
        lines.push(("brow", smooth(&b, 2)));
    }

    // Nose: one line down the shaded side of the ridge into the nostrils and under the tip.
    {
        let side_mean = |eye: usize, ala: usize| {
            let mut v = Vec::new();
            for k in 1..8 {
                let t = f64::from(k) / 8.0;
                let a = lerp(pt(6), pt(4), t);
                let b = lerp(pt(eye), pt(ala), t);
                v.push(f.gray.at(lerp(a, b, 0.35)));
            }
            mean(&v)
        };
        let right_dark = side_mean(c::RIGHT_EYE_INNER, c::RIGHT_ALA)
            <= side_mean(c::LEFT_EYE_INNER, c::LEFT_ALA);
        let (eye, ala) = if right_dark {
            (c::RIGHT_EYE_INNER, c::RIGHT_ALA)
        } else {
            (c::LEFT_EYE_INNER, c::LEFT_ALA)
        };
        let ridge = vec![
            lerp(pt(6), pt(eye), 0.45),
            lerp(pt(197), lerp(pt(eye), pt(ala), 0.5), 0.35),
            lerp(pt(5), pt(ala), 0.45),
        ];
        let base = pts(c::NOSE_BASE);
        let mut line: Vec<P> = if right_dark {
            ridge.into_iter().chain(base).collect()
        } else {
            base.into_iter().chain(ridge.into_iter().rev()).collect()
        };
        line.dedup_by(|a, b| dist(*a, *b) < 1.0);
        let (n, _) = snap(&spline(&line, step), &f.ridge, snap_r * 0.5);
        lines.push(("nose", smooth(&n, 2)));
    }

    // Lips: the line where they meet (two when the mouth is open), the upper lip's outline
    // and the middle of the lower lip.
    {
        let ui = pts(c::LIPS_UPPER_INNER);
        let li = pts(c::LIPS_LOWER_INNER);
        let width = dist(pt(61), pt(291)).max(1.0);
        let gap = dist(pt(13), pt(14)) / width;
        if gap > 0.08 {
            let (a, _) = snap(&spline(&ui, step), &f.ridge, snap_r * 0.4);
            let (b, _) = snap(&spline(&li, step), &f.ridge, snap_r * 0.4);
            lines.push(("mouth", smooth(&a, 1)));
            lines.push(("mouth", smooth(&b, 1)));
        } else {
            let mid: Vec<P> = ui.iter().zip(li.iter()).map(|(a, b)| lerp(*a, *b, 0.5)).collect();
            let (m, _) = snap(&spline(&mid, step), &f.ridge, snap_r * 0.6);
            lines.push(("mouth", smooth(&m, 1)));
        }
        let uo = pts(&c::LIPS_UPPER_OUTER[1..c::LIPS_UPPER_OUTER.len() - 1]);
        let (a, _) = snap(&spline(&uo, step), &f.edge, snap_r * 0.4);
        lines.push(("lips", smooth(&a, 1)));
        let lo = pts(&c::LIPS_LOWER_OUTER[3..c::LIPS_LOWER_OUTER.len() - 3]);
        let (b, _) = snap(&spline(&lo, step), &f.edge, snap_r * 0.5);
        lines.push(("lips", smooth(&b, 1)));
    }

    // Moustache: the skin between nose and lip much darker than the cheeks; its upper edge,
    // from one mouth corner under the nose to the other, is drawn where the photo has it.
    {
        let disc = |p: P, r: f64| {
            let mut v = Vec::new();
            let n = r.ceil() as i32;
            for dy in -n..=n {
                for dx in -n..=n {
                    if f64::from(dx * dx + dy * dy) <= r * r {
                        v.push(f.gray.at([p[0] + f64::from(dx), p[1] + f64::from(dy)]));
                    }
                }
            }
            mean(&v)
        };
        let r = 0.05 * es;
        let cheeks = 0.5 * (disc(pt(50), r) + disc(pt(280), r));
        let lip_top =
            [lerp(pt(2), pt(0), 0.5), lerp(pt(98), pt(39), 0.5), lerp(pt(327), pt(269), 0.5)];
        let upper_lip = mean(&lip_top.iter().map(|p| disc(*p, r * 0.7)).collect::<Vec<_>>());
        // Under the nose there is always some shadow (on the sheet's clean-shaven faces the
        // skin there is 20–45 % darker than the cheeks); a moustache is more than half.
        if cheeks - upper_lip > 0.5 * cheeks {
            let out = |corner: usize, other: usize| {
                let (a, b) = (pt(corner), pt(other));
                lerp(a, [a[0] + (a[0] - b[0]) * 0.12, a[1] + (a[1] - b[1]) * 0.12 + 0.05 * es], 1.0)
            };
            let top = vec![
                out(61, 291),
                lerp(pt(98), pt(40), 0.3),
                lerp(pt(2), pt(0), 0.25),
                lerp(pt(327), pt(270), 0.3),
                out(291, 61),
            ];
            let (m, sup) = snap(&spline(&top, step), &f.edge, snap_r);
            if mean(&sup) >= cfg.min_support * 2.0 {
                lines.push(("moustache", smooth(&m, 2)));
            }
        }
    }

    // Hairline: the mesh's forehead outline, drawn only where the photo has an edge near it.
    {
        let fh = spline(&pts(c::FOREHEAD), step);
        let (hl, sup) = snap(&fh, &f.edge, snap_r * 2.5);
        let sup: Vec<f32> =
            hl.iter().zip(sup).map(|(p, v)| if in_mask(*p) { v } else { 0.0 }).collect();
        for r in supported_runs(&hl, &sup, cfg.min_support * 2.5, 25.0 * s) {
            lines.push(("hairline", smooth(&r, 3)));
        }
    }

    // Ears: beside the temple, outside the face outline, inside the person, where the photo
    // has an edge that curves like one.
    let jaw_poly = pts(c::JAW);
    for (tragion, temple, out_sign) in
        [(det.keypoints[4], pt(c::RIGHT_TEMPLE), -1.0), (det.keypoints[5], pt(c::LEFT_TEMPLE), 1.0)]
    {
        let roll = mesh.roll();
        let (sn, cs) = roll.sin_cos();
        // Face-aligned axes: x out of the face on this side, y down the face.
        let ax = [cs * out_sign, sn * out_sign];
        let ay = [-sn, cs];
        let base = lerp(temple, tragion, 0.5);
        let off =
            |a: f64, b: f64| [base[0] + ax[0] * a + ay[0] * b, base[1] + ax[1] * a + ay[1] * b];
        let ear = vec![
            off(0.0, -0.32 * es),
            off(0.16 * es, -0.30 * es),
            off(0.24 * es, -0.12 * es),
            off(0.20 * es, 0.10 * es),
            off(0.10 * es, 0.28 * es),
            off(0.0, 0.34 * es),
        ];
        let outside_face = ear[2..4].iter().all(|p| !inside(&jaw_poly, *p));
        let in_person = ear.iter().all(|p| in_mask(*p));
        if !(outside_face && in_person) {
            continue;
        }
        let (e, sup) = snap(&spline(&ear, step), &f.edge, snap_r * 1.2);
        if mean(&sup) >= cfg.min_support * 3.0 {
            lines.push(("ear", smooth(&e, 2)));
        }
    }

    // Glasses: a rim around each eye that the photo supports all the way round, and the
    // bridge between them.
    let rims: Vec<Polyline> =
        [(c::RIGHT_EYE_UPPER, c::RIGHT_EYE_LOWER), (c::LEFT_EYE_UPPER, c::LEFT_EYE_LOWER)]
            .iter()
            .filter_map(|(u, l)| glasses_rim(&f, &pts(u), &pts(l), mesh.roll(), cfg.min_support))
            .collect();
    if rims.len() == 2 {
        let inner = |r: &Polyline, toward: P| {
            *r.iter()
                .min_by(|a, b| dist(**a, toward).total_cmp(&dist(**b, toward)))
                .expect("rim has points")
        };
        let mid = pt(168);
        let (a, b) = (inner(&rims[0], mid), inner(&rims[1], mid));
        let bridge = vec![a, lerp(lerp(a, b, 0.5), mid, 0.3), b];
        let (br, sup) = snap(&spline(&bridge, step), &f.ridge, snap_r);
        if mean(&sup) >= cfg.min_support * 2.0 {
            lines.push(("glasses", smooth(&br, 1)));
        }
        lines.extend(rims.into_iter().map(|r| ("glasses", r)));
    }

    // Person outline: hair silhouette, neck and shoulders.
    for r in mask_outline(&mask, &region, s)? {
        lines.push(("outline", r));
    }

    let detail = detail_lines(face, &f, &bin, &lines, &mesh, cfg, s);
    Ok(Portrait { detection: det, mesh, mask, lines, detail })
}

/// The region this face's person can occupy, so a neighbour in a group photo (who is in the
/// segmenter's mask too) is not drawn: in face-aligned coordinates, the head and hair within a
/// face width of the face's centre line and not far above the forehead, widening below the
/// chin to the shoulders.
struct PersonRegion {
    centre: P,
    sin: f64,
    cos: f64,
    fw: f64,
    chin_v: f64,
    top_v: f64,
}

impl PersonRegion {
    fn new(mesh: &FaceMesh) -> Self {
        let fw = dist(mesh.xy(c::RIGHT_TEMPLE), mesh.xy(c::LEFT_TEMPLE)).max(8.0);
        let (sin, cos) = mesh.roll().sin_cos();
        let mut r = Self { centre: mesh.xy(168), sin, cos, fw, chin_v: 0.0, top_v: 0.0 };
        r.chin_v = r.to_face(mesh.xy(c::CHIN)).1;
        r.top_v = r.to_face(mesh.xy(c::FOREHEAD_TOP)).1 - 0.75 * fw;
        r
    }

    fn to_face(&self, p: P) -> (f64, f64) {
        let (dx, dy) = (p[0] - self.centre[0], p[1] - self.centre[1]);
        (self.cos * dx + self.sin * dy, -self.sin * dx + self.cos * dy)
    }

    /// Inside the region by at least `margin` px.
    fn inside(&self, p: P, margin: f64) -> bool {
        let (u, v) = self.to_face(p);
        let half = if v < self.chin_v {
            1.05 * self.fw
        } else {
            (1.05 * self.fw + 1.3 * (v - self.chin_v)).min(2.3 * self.fw)
        };
        v >= self.top_v + margin && u.abs() <= half - margin
    }

    fn clip(&self, mut mask: GrayImage) -> GrayImage {
        for (x, y, px) in mask.enumerate_pixels_mut() {
            if !self.inside([f64::from(x), f64::from(y)], 0.0) {
                px[0] = 0;
            }
        }
        mask
    }
}

/// Iris and pupil of an open eye: the darkest disc of iris size inside the lids, drawn as the
/// visible arcs of its circle and a small pupil ring.
fn iris(gray: &Field, poly: &[P], eye_w: f64, s: f64) -> Option<Vec<Polyline>> {
    let r = 0.21 * eye_w;
    if r < 2.5 * s {
        return None;
    }
    let (mut x0, mut y0, mut x1, mut y1) = (f64::MAX, f64::MAX, f64::MIN, f64::MIN);
    for p in poly {
        x0 = x0.min(p[0]);
        x1 = x1.max(p[0]);
        y0 = y0.min(p[1]);
        y1 = y1.max(p[1]);
    }
    // Every candidate centre lies on one lattice (integer steps from the first), so the
    // samples of all discs are points of that lattice: look each up (and test it against the
    // lids) once instead of once per disc that covers it.
    let n = (r.ceil() as i32).max(1);
    let (ox, oy) = (x0 + r * 0.6, y0);
    let nx = ((x1 - r * 0.6 - ox).floor().max(-1.0) as i32) + 1;
    let ny = ((y1 - oy).floor().max(-1.0) as i32) + 1;
    if nx <= 0 || ny <= 0 {
        return None;
    }
    let (lw, lh) = ((nx + 2 * n) as usize, (ny + 2 * n) as usize);
    let mut val = vec![0f32; lw * lh];
    let mut ins = vec![false; lw * lh];
    for j in 0..lh {
        for i in 0..lw {
            let q = [ox + f64::from(i as i32 - n), oy + f64::from(j as i32 - n)];
            ins[j * lw + i] = inside(poly, q);
            if ins[j * lw + i] {
                val[j * lw + i] = gray.at(q);
            }
        }
    }
    let disc: Vec<usize> = (-n..=n)
        .flat_map(|dy| (-n..=n).map(move |dx| (dx, dy)))
        .filter(|&(dx, dy)| f64::from(dx * dx + dy * dy) <= r * r)
        .map(|(dx, dy)| ((dy + n) as usize) * lw + (dx + n) as usize)
        .collect();
    let mut best: Option<(f32, P)> = None;
    for cy in 0..ny as usize {
        for cx in 0..nx as usize {
            let base = cy * lw + cx;
            if !ins[base + n as usize * lw + n as usize] {
                continue;
            }
            let (mut sum, mut count) = (0f32, 0usize);
            for &o in &disc {
                if ins[base + o] {
                    sum += val[base + o];
                    count += 1;
                }
            }
            let m = sum / count.max(1) as f32;
            if count > 3 && best.is_none_or(|(b, _)| m < b) {
                best = Some((m, [ox + cx as f64, oy + cy as f64]));
            }
        }
    }
    let (dark, c) = best?;
    // The iris must be darker than the white of the eye around it, or there is nothing to draw.
    let mut around = Vec::new();
    for p in poly {
        around.push(gray.at(lerp(*p, c, 0.25)));
    }
    if mean(&around) - dark < 6.0 {
        return None;
    }
    let mut arcs = Vec::new();
    let mut cur: Polyline = Vec::new();
    let k = 36;
    for i in 0..=k {
        let a = std::f64::consts::TAU * f64::from(i) / f64::from(k);
        let q = [c[0] + r * a.cos(), c[1] + r * a.sin()];
        if inside(poly, q) {
            cur.push(q);
        } else if cur.len() > 1 {
            arcs.push(std::mem::take(&mut cur));
        } else {
            cur.clear();
        }
    }
    if cur.len() > 1 {
        arcs.push(cur);
    }
    let pr = (0.4 * r).max(1.5 * s);
    let pupil: Polyline = (0..=12)
        .map(|i| {
            let a = std::f64::consts::TAU * f64::from(i) / 12.0;
            [c[0] + pr * a.cos(), c[1] + pr * a.sin()]
        })
        .collect();
    arcs.push(pupil);
    Some(arcs)
}

/// A spectacle rim around one eye: along rays from the eye's centre, the strongest dark line
/// between 0.6 and 1.5 eye-widths out (an ellipse, wider than tall); kept only when most rays,
/// and most rays below the eye (where a bare face is smooth), find one.
fn glasses_rim(
    f: &Fields,
    upper: &[P],
    lower: &[P],
    roll: f64,
    min_support: f32,
) -> Option<Polyline> {
    let ew = dist(upper[0], upper[upper.len() - 1]);
    let centre =
        lerp(lerp(upper[0], upper[upper.len() - 1], 0.5), lerp(upper[4], lower[4], 0.5), 0.5);
    let (sn, cs) = roll.sin_cos();
    let n = 32;
    let mut rim = Vec::with_capacity(n);
    let mut hits = 0;
    let mut low_hits = 0;
    let mut low = 0;
    for k in 0..n {
        let th = std::f64::consts::TAU * k as f64 / n as f64;
        // Face-aligned direction (x along the eyes, y down the face).
        let (dx, dy) = (th.cos(), th.sin() * 0.72);
        let d = [cs * dx - sn * dy, sn * dx + cs * dy];
        let (mut best, mut best_t) = (f32::MIN, 0.0);
        let mut t = 0.6;
        while t <= 1.5 {
            let q = [centre[0] + d[0] * t * ew, centre[1] + d[1] * t * ew];
            let v = f.ridge.at(q);
            if v > best {
                best = v;
                best_t = t;
            }
            t += 0.04;
        }
        let q = [centre[0] + d[0] * best_t * ew, centre[1] + d[1] * best_t * ew];
        let hit = best >= min_support * 3.5;
        hits += usize::from(hit);
        if th.sin() > 0.35 {
            low += 1;
            low_hits += usize::from(hit);
        }
        rim.push(q);
    }
    if hits * 10 < n * 8 || low_hits * 10 < low * 8 {
        return None;
    }
    // The radii jitter between neighbouring rays: smooth them as a closed loop.
    let m = rim.len();
    let sm: Vec<P> = (0..m)
        .map(|i| {
            let (mut x, mut y) = (0.0, 0.0);
            for j in 0..5 {
                let p = rim[(i + m + j - 2) % m];
                x += p[0];
                y += p[1];
            }
            [x / 5.0, y / 5.0]
        })
        .collect();
    let mut closed = sm.clone();
    closed.push(sm[0]);
    let mut out = spline(&closed, 3.0);
    if let Some(first) = out.first().copied() {
        out.push(first);
    }
    Some(out)
}

/// Outline of the largest person region, smoothed, without the stretches that run along the
/// crop's border or the region's cut (those are the crop, not the person).
fn mask_outline(mask: &GrayImage, region: &PersonRegion, s: f64) -> opencv::Result<Vec<Polyline>> {
    let (w, h) = (mask.width() as f64, mask.height() as f64);
    let m = gray_as_mat(mask)?;
    let mut bin = Mat::default();
    imgproc::threshold(&m, &mut bin, 127.0, 255.0, imgproc::THRESH_BINARY)?;
    let mut contours = Vector::<Vector<CvPoint>>::new();
    imgproc::find_contours(
        &bin,
        &mut contours,
        imgproc::RETR_EXTERNAL,
        imgproc::CHAIN_APPROX_NONE,
        CvPoint::new(0, 0),
    )?;
    let mut best: Option<(f64, Vector<CvPoint>)> = None;
    for cnt in contours.iter() {
        let a = imgproc::contour_area(&cnt, false)?;
        if best.as_ref().is_none_or(|(b, _)| a > *b) {
            best = Some((a, cnt));
        }
    }
    let Some((_, cnt)) = best else { return Ok(Vec::new()) };
    let pts: Vec<P> = cnt.iter().map(|p| [f64::from(p.x), f64::from(p.y)]).collect();
    let sm = smooth(&pts, (6.0 * s).round().max(1.0) as usize);
    let margin = 4.0 * s;
    // The region's cut is not the person's outline either.
    let on_border = |p: &P| {
        p[0] < margin
            || p[1] < margin
            || p[0] > w - 1.0 - margin
            || p[1] > h - 1.0 - margin
            || !region.inside(*p, margin)
    };
    // Start the walk at a border point so a run is not split at the array's seam.
    let start = sm.iter().position(on_border).unwrap_or(0);
    let mut runs = Vec::new();
    let mut cur: Polyline = Vec::new();
    for k in 0..=sm.len() {
        let p = sm[(start + k) % sm.len()];
        if on_border(&p) {
            if cur.len() > 1 {
                runs.push(std::mem::take(&mut cur));
            }
            cur.clear();
        } else {
            cur.push(p);
        }
    }
    if cur.len() > 1 {
        runs.push(cur);
    }
    // Resample: every 3 px is plenty for the plotter.
    Ok(runs
        .into_iter()
        .filter(|r| length(r) > 30.0 * s)
        .map(|r| {
            let mut out = vec![r[0]];
            for p in r.iter().skip(1) {
                if dist(*p, *out.last().expect("non-empty")) >= 3.0 * s {
                    out.push(*p);
                }
            }
            if let Some(l) = r.last()
                && out.last() != Some(l)
            {
                out.push(*l);
            }
            out
        })
        .collect())
}

/// A few long dark lines of the photo inside the person that no feature line covers: hair
/// strands and partings, glasses frames, beard and collar edges.
fn detail_lines(
    face: &GrayImage,
    f: &Fields,
    mask: &[bool],
    lines: &[(&'static str, Polyline)],
    mesh: &FaceMesh,
    cfg: &PortraitConfig,
    s: f64,
) -> Vec<u8> {
    let (w, h) = (face.width() as usize, face.height() as usize);
    // Pixels near a feature line, or inside the eyes and the mouth, are covered already.
    let mut covered = vec![false; w * h];
    let clear = cfg.detail_clearance_px * s;
    let mark = |covered: &mut [bool], p: P, r: f64| {
        let ri = r.ceil() as isize;
        for dy in -ri..=ri {
            for dx in -ri..=ri {
                if (dx * dx + dy * dy) as f64 > r * r {
                    continue;
                }
                let (x, y) = (p[0].round() as isize + dx, p[1].round() as isize + dy);
                if x >= 0 && y >= 0 && (x as usize) < w && (y as usize) < h {
                    covered[y as usize * w + x as usize] = true;
                }
            }
        }
    };
    for (_, l) in lines {
        for seg in l.windows(2) {
            let n = (dist(seg[0], seg[1]) / 2.0).ceil().max(1.0) as usize;
            for k in 0..=n {
                mark(&mut covered, lerp(seg[0], seg[1], k as f64 / n as f64), clear);
            }
        }
    }
    let es = mesh.eye_span();
    for centre in [mesh.xy(159), mesh.xy(386), mesh.xy(13), mesh.xy(4)] {
        mark(&mut covered, centre, 0.22 * es);
    }
    // Strong ridge pixels inside the person, uncovered.
    let mut ink = vec![0u8; w * h];
    let t = 0.45f32;
    for i in 0..w * h {
        if mask[i] && !covered[i] && f.ridge.v[i] >= t {
            ink[i] = 1;
        }
    }
    super::local::thin(&mut ink, w, h);
    let min_len = (cfg.detail_min_px * s).round().max(1.0) as usize;
    super::local::keep_strong_components(&mut ink, &f.ridge.v, w, h, min_len, cfg.detail_lines);
    ink
}

/// Rasterises the portrait: black lines of `width` px on white, only inside the person.
pub fn render(p: &Portrait, w: u32, h: u32, width: f64) -> opencv::Result<GrayImage> {
    let mut canvas =
        Mat::new_rows_cols_with_default(h as i32, w as i32, core::CV_8UC1, Scalar::all(0.0))?;
    let thick = (width.round() as i32).max(1);
    let mut polys = Vector::<Vector<CvPoint>>::new();
    for (_, l) in &p.lines {
        let v: Vector<CvPoint> =
            l.iter().map(|q| CvPoint::new(q[0].round() as i32, q[1].round() as i32)).collect();
        polys.push(v);
    }
    imgproc::polylines(&mut canvas, &polys, false, Scalar::all(255.0), thick, imgproc::LINE_8, 0)?;
    // Detail skeleton, re-inked with the same pen.
    let det: Vec<u8> = p.detail.iter().map(|&v| if v != 0 { 255 } else { 0 }).collect();
    let det = Mat::new_rows_cols_with_data(h as i32, w as i32, &det)?.try_clone()?;
    let kernel = imgproc::get_structuring_element(
        imgproc::MORPH_ELLIPSE,
        Size::new(thick, thick),
        CvPoint::new(-1, -1),
    )?;
    let mut det_thick = Mat::default();
    imgproc::dilate(
        &det,
        &mut det_thick,
        &kernel,
        CvPoint::new(-1, -1),
        1,
        core::BORDER_CONSTANT,
        Scalar::all(0.0),
    )?;
    let mut both = Mat::default();
    core::bitwise_or(&canvas, &det_thick, &mut both, &core::no_array())?;
    // Nothing outside the person: the mask, grown by a pen width so the outline itself stays.
    let m = gray_as_mat(&p.mask)?;
    let mut bin = Mat::default();
    imgproc::threshold(&m, &mut bin, 127.0, 255.0, imgproc::THRESH_BINARY)?;
    let grow = imgproc::get_structuring_element(
        imgproc::MORPH_ELLIPSE,
        Size::new(2 * thick + 1, 2 * thick + 1),
        CvPoint::new(-1, -1),
    )?;
    let mut grown = Mat::default();
    imgproc::dilate(
        &bin,
        &mut grown,
        &grow,
        CvPoint::new(-1, -1),
        1,
        core::BORDER_CONSTANT,
        Scalar::all(0.0),
    )?;
    let mut clipped = Mat::default();
    core::bitwise_and(&both, &grown, &mut clipped, &core::no_array())?;
    let data = clipped.data_bytes()?;
    let out: Vec<u8> = data.iter().map(|&v| if v > 0 { 0 } else { 255 }).collect();
    Ok(GrayImage::from_raw(w, h, out).expect("size matches"))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn spline_passes_through_its_points() {
        let pts = vec![[0.0, 0.0], [10.0, 5.0], [20.0, 0.0], [30.0, 8.0]];
        let s = spline(&pts, 1.0);
        for p in &pts {
            assert!(s.iter().any(|q| dist(*p, *q) < 1e-9), "{p:?}");
        }
        assert!(s.windows(2).all(|w| dist(w[0], w[1]) < 2.0));
    }

    #[test]
    fn snap_moves_a_line_onto_a_nearby_ridge() {
        let (w, h) = (40usize, 40usize);
        let v = (0..w * h).map(|i| if i / w == 23 { 1.0 } else { 0.0 }).collect();
        let field = Field { w, h, v };
        let line: Vec<P> = (5..35).map(|x| [f64::from(x), 20.0]).collect();
        let (out, support) = snap(&line, &field, 5.0);
        assert!(out[10..20].iter().all(|p| (p[1] - 23.0).abs() < 0.6), "{:?}", &out[10..20]);
        assert!(support[15] > 0.9);
    }

    #[test]
    fn unsupported_pieces_are_dropped() {
        let pts: Vec<P> = (0..100).map(|x| [f64::from(x), 0.0]).collect();
        let sup: Vec<f32> = (0..100).map(|x| if x < 50 { 1.0 } else { 0.0 }).collect();
        let runs = supported_runs(&pts, &sup, 0.5, 10.0);
        assert_eq!(runs.len(), 1);
        assert!(runs[0].len() >= 45 && runs[0].len() <= 55);
    }
}
