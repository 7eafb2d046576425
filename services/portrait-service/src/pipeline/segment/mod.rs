//! Person segmentation (MediaPipe's selfie segmenter): which pixels are the person (hair,
//! face, neck, shoulders, clothes) and which are background.

use image::GrayImage;
use opencv::{
    core::{self, Mat, MatTraitConst, Rect, Size},
    imgproc,
};

use crate::pipeline::decode::mat_to_gray;
use crate::pipeline::dnn::{DnnError, Model};
use crate::pipeline::landmarks::warp::{Window, cut};

/// Person probability per pixel of `gray` (0–255), from one 256×256 pass over the whole
/// (square-padded) image, upsampled bilinearly.
pub fn person_mask(model: &Model, gray: &GrayImage) -> Result<GrayImage, DnnError> {
    let name = model.spec().name;
    let cv_err = |e: opencv::Error| DnnError::Run { model: name, message: e.message };
    let side = model.spec().side;
    let (w, h) = (f64::from(gray.width()), f64::from(gray.height()));
    let win = Window { cx: w / 2.0, cy: h / 2.0, side: w.max(h), angle: 0.0 };
    let input = cut(gray, &win, side).map_err(cv_err)?;
    let out = model.run(&input)?;
    let prob = &out[0];
    let n_in = (side * side) as usize;
    if prob.len() < n_in {
        return Err(DnnError::Run {
            model: name,
            message: format!("unexpected output size {}", prob.len()),
        });
    }
    // Upsampled as probabilities (one OpenCV pass), quantised once at the end.
    let small =
        Mat::new_rows_cols_with_data(side as i32, side as i32, &prob[..n_in]).map_err(cv_err)?;
    let n = w.max(h).round() as i32;
    let mut square = Mat::default();
    imgproc::resize(&small, &mut square, Size::new(n, n), 0.0, 0.0, imgproc::INTER_LINEAR)
        .map_err(cv_err)?;
    let x0 = ((f64::from(n) - w) / 2.0).round() as i32;
    let y0 = ((f64::from(n) - h) / 2.0).round() as i32;
    let roi = Mat::roi(&square, Rect::new(x0, y0, gray.width() as i32, gray.height() as i32))
        .map_err(cv_err)?;
    let mut bytes = Mat::default();
    // Saturating conversion: clamps to [0, 255] and rounds to nearest.
    roi.convert_to(&mut bytes, core::CV_8U, 255.0, 0.0).map_err(cv_err)?;
    mat_to_gray(&bytes).map_err(cv_err)
}
