//! The paper's Algorithm 1, kept as the baseline: threshold → OpenCV `findContours` →
//! area filter → RDP. It traces ink *outlines*, so every line comes out as a closed loop
//! around it (about twice the pen-down length of the centreline); see `Centerline`.

use super::StrokeError;
use crate::pipeline::Polyline;
use opencv::core::{Mat, Point as CvPoint, Vector};
use opencv::imgproc;

pub fn contours(
    sketch: &image::GrayImage,
    threshold: u8,
    min_area_px: f64,
    epsilon: f64,
) -> Result<Vec<Polyline>, StrokeError> {
    let (w, h) = (sketch.width() as i32, sketch.height() as i32);
    let src = Mat::new_rows_cols_with_data(h, w, sketch.as_raw().as_slice())?;
    let mut bin = Mat::default();
    // Ink (dark) becomes 255: `findContours` traces non-zero regions.
    imgproc::threshold(
        &src,
        &mut bin,
        f64::from(threshold) - 0.5,
        255.0,
        imgproc::THRESH_BINARY_INV,
    )?;
    let mut found: Vector<Vector<CvPoint>> = Vector::new();
    imgproc::find_contours(
        &bin,
        &mut found,
        imgproc::RETR_LIST,
        imgproc::CHAIN_APPROX_NONE,
        CvPoint::new(0, 0),
    )?;
    let mut out = Vec::new();
    for c in found.iter() {
        // Tiny or one-pixel-wide blobs have ~zero area but still need drawing; use the
        // bounding size as a floor so only real specks are dropped.
        let area = imgproc::contour_area(&c, false)?;
        if area <= min_area_px && c.len() < 8 {
            continue;
        }
        let mut approx: Vector<CvPoint> = Vector::new();
        imgproc::approx_poly_dp(&c, &mut approx, epsilon, true)?;
        if approx.len() < 2 {
            continue;
        }
        let mut p: Polyline =
            approx.iter().map(|q| [f64::from(q.x) + 0.5, f64::from(q.y) + 0.5]).collect();
        p.push(p[0]);
        out.push(p);
    }
    Ok(out)
}
