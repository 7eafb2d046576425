//! Offline line-portrait generator: the stand-in for Gemini that needs no network,
//! deterministic for a given crop.
//!
//! By default ([`LocalStyle::Learned`]) it draws from learned geometry (see
//! [`super::portrait`]): face-mesh contours snapped to the photo's edges, the person mask's
//! outline, a few photo lines inside the person. When the crop holds no face the mesh confirms,
//! or with [`LocalStyle::Dog`], it falls back to the classical generator below.
//!
//! The classical generator aims at what the paper's prompt asks for — few, clean, continuous
//! lines of the eyes, nose, mouth and jaw — rather than an edge map: a difference of Gaussians
//! marks features darker than
//! their surroundings (lids, brows, nostrils, lip line, the shadow under the jaw) as single
//! ridges instead of the double contours Canny draws; an adaptive threshold with hysteresis keeps
//! a fixed share of ink whatever the lighting; a soft face ellipse drops background and most hair;
//! thinning and a uniform re-dilation give even, pen-like lines, and short fragments are removed.

use image::GrayImage;
use opencv::{
    core::{self, Mat, MatTraitConst, MatTraitConstManual, Size},
    imgproc,
};

use super::portrait::{self, Portrait, PortraitConfig};
use super::{Sketch, SketchBackend, SketchError};
use crate::pipeline::decode::gray_as_mat;
use crate::pipeline::dnn::models;

/// Which local drawing to make.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum LocalStyle {
    /// Learned face mesh and person mask (falls back to `Dog` when no face is confirmed).
    #[default]
    Learned,
    /// The classical difference-of-Gaussians generator only.
    Dog,
}

/// Tuning of the local generator; lengths are for a 512 px crop and scale with its size.
#[derive(Debug, Clone)]
pub struct LocalSketchConfig {
    pub style: LocalStyle,
    /// The learned drawing's tuning.
    pub portrait: PortraitConfig,
    /// Bilateral pre-filter: flattens skin texture while keeping feature edges.
    pub bilateral_sigma_color: f64,
    /// Inner Gaussian of the difference of Gaussians (px at 512).
    pub dog_sigma: f64,
    /// Ratio of the outer to the inner Gaussian.
    pub dog_k: f64,
    /// Share of the face ellipse that becomes strong ink before thinning.
    pub ink_fraction: f64,
    /// Hysteresis: weak ink threshold as a fraction of the strong one.
    pub hysteresis_low: f64,
    /// Below this DoG contrast (grey levels) nothing is ink, so flat images stay blank.
    pub min_contrast: f64,
    /// Ellipse semi-axes as fractions of the crop side (the face sits in the middle of the crop).
    pub ellipse_rx: f64,
    pub ellipse_ry: f64,
    /// Vertical centre of the ellipse as a fraction of the crop side.
    pub ellipse_cy: f64,
    /// Thinned line fragments shorter than this (px at 512) are dropped.
    pub min_line_px: f64,
    /// Only the strongest lines are kept (summed contrast along the line), which is what
    /// "minimise the number of strokes" asks for.
    pub max_lines: usize,
    /// Width of the output lines (px at 512).
    pub line_width: f64,
}

impl Default for LocalSketchConfig {
    fn default() -> Self {
        Self {
            style: LocalStyle::Learned,
            portrait: PortraitConfig::default(),
            bilateral_sigma_color: 30.0,
            dog_sigma: 2.0,
            dog_k: 1.8,
            ink_fraction: 0.045,
            hysteresis_low: 0.5,
            min_contrast: 2.5,
            ellipse_rx: 0.34,
            ellipse_ry: 0.45,
            ellipse_cy: 0.52,
            min_line_px: 36.0,
            max_lines: 28,
            line_width: 3.0,
        }
    }
}

/// The offline backend ("local").
#[derive(Debug, Clone, Default)]
pub struct LocalSketcher {
    cfg: LocalSketchConfig,
}

impl LocalSketcher {
    pub fn new(cfg: LocalSketchConfig) -> Self {
        Self { cfg }
    }
}

#[async_trait::async_trait]
impl SketchBackend for LocalSketcher {
    fn name(&self) -> &'static str {
        "local"
    }

    async fn sketch(&self, face: &GrayImage) -> Result<Sketch, SketchError> {
        let face = face.clone();
        let cfg = self.cfg.clone();
        // CPU-bound (tens of ms): keep it off the async executor.
        let image = tokio::task::spawn_blocking(move || try_local_sketch(&face, &cfg))
            .await
            .map_err(|e| SketchError::LocalFailed(format!("worker panicked: {e}")))??;
        Ok(Sketch { image, backend: "local".into(), fallback_reason: None })
    }
}

/// Line portrait of a face crop: black lines on white, same size as the input.
///
/// Never fails on a valid image; an OpenCV error (not expected) yields a blank sheet.
pub fn local_sketch(face: &GrayImage, cfg: &LocalSketchConfig) -> GrayImage {
    try_local_sketch(face, cfg).unwrap_or_else(|e| {
        tracing::error!(error = %e, "local sketch failed");
        GrayImage::from_pixel(face.width(), face.height(), image::Luma([255]))
    })
}

/// The learned geometry and lines for a crop; `None` when it holds no face the mesh confirms.
pub fn learned_portrait(
    face: &GrayImage,
    cfg: &LocalSketchConfig,
) -> Result<Option<Portrait>, SketchError> {
    let (w, h) = face.dimensions();
    if w < 16 || h < 16 {
        return Err(SketchError::LocalFailed(format!("face crop too small ({w}×{h})")));
    }
    let models = models().map_err(|e| SketchError::LocalFailed(e.to_string()))?;
    let Some((det, mesh, mask)) =
        portrait::analyse(models, face).map_err(SketchError::LocalFailed)?
    else {
        return Ok(None);
    };
    portrait::draw(face, det, mesh, mask, &cfg.portrait)
        .map(Some)
        .map_err(|e| SketchError::LocalFailed(e.message))
}

fn try_local_sketch(face: &GrayImage, cfg: &LocalSketchConfig) -> Result<GrayImage, SketchError> {
    let (w, h) = face.dimensions();
    if w < 16 || h < 16 {
        return Err(SketchError::LocalFailed(format!("face crop too small ({w}×{h})")));
    }
    if cfg.style == LocalStyle::Learned {
        let s = f64::from(w.min(h)) / 512.0;
        if let Some(p) = learned_portrait(face, cfg)? {
            return portrait::render(&p, w, h, (cfg.line_width * s).max(1.0))
                .map_err(|e| SketchError::LocalFailed(e.message));
        }
        tracing::debug!("no face confirmed in the crop; classical local sketch");
    }
    dog_sketch(face, cfg)
}

/// The classical generator (difference of Gaussians in a face ellipse).
pub fn dog_sketch(face: &GrayImage, cfg: &LocalSketchConfig) -> Result<GrayImage, SketchError> {
    let (w, h) = face.dimensions();
    if w < 16 || h < 16 {
        return Err(SketchError::LocalFailed(format!("face crop too small ({w}×{h})")));
    }
    let (ink, score) = ink_mask(face, cfg).map_err(|e| SketchError::LocalFailed(e.message))?;
    let s = f64::from(w.min(h)) / 512.0;
    let mut lines = ink;
    thin(&mut lines, w as usize, h as usize);
    let min_len = (cfg.min_line_px * s).round().max(1.0) as usize;
    keep_strong_components(&mut lines, &score, w as usize, h as usize, min_len, cfg.max_lines);
    let out = draw_lines(&lines, w, h, (cfg.line_width * s).max(1.0))
        .map_err(|e| SketchError::LocalFailed(e.message))?;
    Ok(out)
}

/// Binary ink mask (1 = ink) from the DoG response, thresholded adaptively with hysteresis.
fn ink_mask(face: &GrayImage, cfg: &LocalSketchConfig) -> opencv::Result<(Vec<u8>, Vec<f32>)> {
    let (w, h) = (face.width() as usize, face.height() as usize);
    let s = (w.min(h) as f64) / 512.0;
    let src = gray_as_mat(face)?;
    let mut smooth = Mat::default();
    let d = ((9.0 * s).round() as i32) | 1;
    imgproc::bilateral_filter(
        &src,
        &mut smooth,
        d,
        cfg.bilateral_sigma_color,
        4.0 * s,
        core::BORDER_REPLICATE,
    )?;
    let mut f = Mat::default();
    smooth.convert_to(&mut f, core::CV_32F, 1.0, 0.0)?;
    let mut g1 = Mat::default();
    let mut g2 = Mat::default();
    let s1 = cfg.dog_sigma * s;
    imgproc::gaussian_blur(&f, &mut g1, Size::new(0, 0), s1, s1, core::BORDER_REPLICATE)?;
    imgproc::gaussian_blur(
        &f,
        &mut g2,
        Size::new(0, 0),
        s1 * cfg.dog_k,
        s1 * cfg.dog_k,
        core::BORDER_REPLICATE,
    )?;
    let g1 = g1.data_typed::<f32>()?;
    let g2 = g2.data_typed::<f32>()?;

    // Darker-than-surroundings response, weighted by a soft face ellipse.
    let (cx, cy) = (w as f64 / 2.0, cfg.ellipse_cy * h as f64);
    let (rx, ry) = (cfg.ellipse_rx * w as f64, cfg.ellipse_ry * h as f64);
    let mut score = vec![0f32; w * h];
    let mut inside = Vec::with_capacity(w * h / 2);
    for y in 0..h {
        for x in 0..w {
            let dx = (x as f64 - cx) / rx;
            let dy = (y as f64 - cy) / ry;
            let r = (dx * dx + dy * dy).sqrt();
            // Full weight inside, fading to zero at 1.1 radii so the jaw and chin line survive.
            let wgt = ((1.1 - r) / 0.1).clamp(0.0, 1.0) as f32;
            let i = y * w + x;
            let v = (g2[i] - g1[i]) * wgt;
            score[i] = v;
            if r <= 1.0 {
                inside.push(v);
            }
        }
    }
    let strong_t = if inside.is_empty() {
        f32::INFINITY
    } else {
        let k = ((1.0 - cfg.ink_fraction) * inside.len() as f64) as usize;
        let k = k.min(inside.len() - 1);
        let (_, t, _) = inside.select_nth_unstable_by(k, |a, b| a.total_cmp(b));
        t.max(cfg.min_contrast as f32)
    };
    let weak_t = strong_t * cfg.hysteresis_low as f32;

    // Hysteresis: weak pixels survive when 8-connected to a strong one.
    let mut mask = vec![0u8; w * h];
    let mut stack = Vec::new();
    for i in 0..w * h {
        if score[i] >= strong_t && mask[i] == 0 {
            mask[i] = 1;
            stack.push(i);
            while let Some(j) = stack.pop() {
                let (x, y) = ((j % w) as isize, (j / w) as isize);
                for (dx, dy) in NEIGHBOURS {
                    let (nx, ny) = (x + dx, y + dy);
                    if nx < 0 || ny < 0 || nx >= w as isize || ny >= h as isize {
                        continue;
                    }
                    let n = ny as usize * w + nx as usize;
                    if mask[n] == 0 && score[n] >= weak_t {
                        mask[n] = 1;
                        stack.push(n);
                    }
                }
            }
        }
    }
    Ok((mask, score))
}

const NEIGHBOURS: [(isize, isize); 8] =
    [(-1, -1), (0, -1), (1, -1), (-1, 0), (1, 0), (-1, 1), (0, 1), (1, 1)];

/// Zhang–Suen thinning to one-pixel-wide lines (in place, 1 = ink).
pub(super) fn thin(img: &mut [u8], w: usize, h: usize) {
    if w < 3 || h < 3 {
        return;
    }
    let mut to_clear = Vec::new();
    loop {
        let mut changed = false;
        for step in 0..2 {
            to_clear.clear();
            for y in 1..h - 1 {
                for x in 1..w - 1 {
                    let i = y * w + x;
                    if img[i] == 0 {
                        continue;
                    }
                    // p2..p9 clockwise from north.
                    let p = [
                        img[i - w],
                        img[i - w + 1],
                        img[i + 1],
                        img[i + w + 1],
                        img[i + w],
                        img[i + w - 1],
                        img[i - 1],
                        img[i - w - 1],
                    ];
                    let b: u8 = p.iter().sum();
                    if !(2..=6).contains(&b) {
                        continue;
                    }
                    let a = (0..8).filter(|&k| p[k] == 0 && p[(k + 1) % 8] == 1).count();
                    if a != 1 {
                        continue;
                    }
                    let (c1, c2) = if step == 0 {
                        (p[0] * p[2] * p[4], p[2] * p[4] * p[6])
                    } else {
                        (p[0] * p[2] * p[6], p[0] * p[4] * p[6])
                    };
                    if c1 == 0 && c2 == 0 {
                        to_clear.push(i);
                    }
                }
            }
            if !to_clear.is_empty() {
                changed = true;
                for &i in &to_clear {
                    img[i] = 0;
                }
            }
        }
        if !changed {
            break;
        }
    }
}

/// Keeps the `max_lines` 8-connected components with the most summed contrast, among those
/// with at least `min_px` pixels (in place).
pub(super) fn keep_strong_components(
    img: &mut [u8],
    score: &[f32],
    w: usize,
    h: usize,
    min_px: usize,
    max_lines: usize,
) {
    let mut seen = vec![false; w * h];
    let mut comps: Vec<(f64, Vec<usize>)> = Vec::new();
    let mut stack = Vec::new();
    for start in 0..w * h {
        if img[start] == 0 || seen[start] {
            continue;
        }
        let mut comp = Vec::new();
        seen[start] = true;
        stack.push(start);
        while let Some(j) = stack.pop() {
            comp.push(j);
            let (x, y) = ((j % w) as isize, (j / w) as isize);
            for (dx, dy) in NEIGHBOURS {
                let (nx, ny) = (x + dx, y + dy);
                if nx < 0 || ny < 0 || nx >= w as isize || ny >= h as isize {
                    continue;
                }
                let n = ny as usize * w + nx as usize;
                if img[n] != 0 && !seen[n] {
                    seen[n] = true;
                    stack.push(n);
                }
            }
        }
        let strength: f64 = comp.iter().map(|&j| f64::from(score[j].max(0.0))).sum();
        comps.push((strength, comp));
    }
    // Scan order makes ties deterministic; sort_by is stable.
    comps.sort_by(|a, b| b.0.total_cmp(&a.0));
    for (rank, (_, comp)) in comps.iter().enumerate() {
        if rank >= max_lines || comp.len() < min_px {
            for &j in comp {
                img[j] = 0;
            }
        }
    }
}

/// Re-inks the one-pixel skeleton with a round pen of `width` px: black on white.
fn draw_lines(skel: &[u8], w: u32, h: u32, width: f64) -> opencv::Result<GrayImage> {
    let ink: Vec<u8> = skel.iter().map(|&v| if v != 0 { 255 } else { 0 }).collect();
    let src = Mat::new_rows_cols_with_data(h as i32, w as i32, &ink)?.try_clone()?;
    let k = (width.round() as i32).max(1);
    let kernel = imgproc::get_structuring_element(
        imgproc::MORPH_ELLIPSE,
        Size::new(k, k),
        core::Point::new(-1, -1),
    )?;
    let mut thick = Mat::default();
    imgproc::dilate(
        &src,
        &mut thick,
        &kernel,
        core::Point::new(-1, -1),
        1,
        core::BORDER_CONSTANT,
        core::Scalar::all(0.0),
    )?;
    let data = thick.data_bytes()?;
    let out: Vec<u8> = data.iter().map(|&v| 255 - v).collect();
    Ok(GrayImage::from_raw(w, h, out).expect("size matches"))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn thinning_makes_one_pixel_lines() {
        let (w, h) = (40, 20);
        let mut img = vec![0u8; w * h];
        for y in 8..13 {
            for x in 5..35 {
                img[y * w + x] = 1;
            }
        }
        thin(&mut img, w, h);
        // Every column of the bar keeps at most one ink pixel … and the bar is not erased.
        for x in 8..32 {
            let n: u8 = (0..h).map(|y| img[y * w + x]).sum();
            assert_eq!(n, 1, "column {x}");
        }
    }

    #[test]
    fn short_fragments_are_dropped() {
        let (w, h) = (30, 10);
        let mut img = vec![0u8; w * h];
        for x in 0..5 {
            img[2 * w + x] = 1;
        }
        for x in 0..25 {
            img[7 * w + x] = 1;
        }
        let score = vec![1.0; w * h];
        keep_strong_components(&mut img, &score, w, h, 10, 10);
        assert_eq!(img.iter().map(|&v| v as usize).sum::<usize>(), 25);
        // With room for one line only the stronger survives.
        for x in 0..12 {
            img[2 * w + x] = 1;
        }
        let mut score = vec![1.0; w * h];
        for x in 0..12 {
            score[2 * w + x] = 10.0;
        }
        keep_strong_components(&mut img, &score, w, h, 10, 1);
        assert_eq!(img.iter().map(|&v| v as usize).sum::<usize>(), 12);
    }

    #[test]
    fn blank_face_gives_blank_sheet() {
        let img = GrayImage::from_pixel(256, 256, image::Luma([120]));
        let out = local_sketch(&img, &LocalSketchConfig::default());
        assert!(out.pixels().all(|p| p[0] == 255));
    }
}
