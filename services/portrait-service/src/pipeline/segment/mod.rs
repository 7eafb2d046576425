//! Person segmentation (MediaPipe's selfie segmenter): which pixels are the person (hair,
//! face, neck, shoulders, clothes) and which are background.

use image::{GrayImage, imageops::FilterType};

use crate::pipeline::dnn::{DnnError, Model};
use crate::pipeline::landmarks::warp::{Window, cut};

/// Person probability per pixel of `gray` (0–255), from one 256×256 pass over the whole
/// (square-padded) image, upsampled bilinearly.
pub fn person_mask(model: &Model, gray: &GrayImage) -> Result<GrayImage, DnnError> {
    let side = model.spec().side;
    let (w, h) = (f64::from(gray.width()), f64::from(gray.height()));
    let win = Window { cx: w / 2.0, cy: h / 2.0, side: w.max(h), angle: 0.0 };
    let input = cut(gray, &win, side)
        .map_err(|e| DnnError::Run { model: model.spec().name, message: e.message })?;
    let out = model.run(&input)?;
    let prob = &out[0];
    let small = GrayImage::from_fn(side, side, |x, y| {
        let p = prob.get((y * side + x) as usize).copied().unwrap_or(0.0);
        image::Luma([(p.clamp(0.0, 1.0) * 255.0).round() as u8])
    });
    let n = w.max(h).round() as u32;
    let square = image::imageops::resize(&small, n, n, FilterType::Triangle);
    let x0 = ((f64::from(n) - w) / 2.0).round() as u32;
    let y0 = ((f64::from(n) - h) / 2.0).round() as u32;
    Ok(image::imageops::crop_imm(&square, x0, y0, gray.width(), gray.height()).to_image())
}
