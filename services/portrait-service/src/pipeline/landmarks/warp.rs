//! Rotated square windows: cut a square of a gray image, at any angle, into a model-sized RGB
//! input, and map points of that input back to the image.

use image::{GrayImage, RgbImage};
use opencv::{
    core::{self, Mat, Size},
    imgproc,
};

use crate::pipeline::decode::{gray_as_mat, mat_to_gray};

/// A square window of an image: centre and side in image pixels, rotated by `angle` radians
/// (y down, so positive turns the window's x axis clockwise on screen).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Window {
    pub cx: f64,
    pub cy: f64,
    pub side: f64,
    pub angle: f64,
}

impl Window {
    /// Image point of window point `(u, v)` of an `out`-pixel model input.
    pub fn to_image(&self, u: f64, v: f64, out: f64) -> [f64; 2] {
        let k = self.side / out;
        let (x, y) = ((u - out / 2.0) * k, (v - out / 2.0) * k);
        let (s, c) = self.angle.sin_cos();
        [self.cx + c * x - s * y, self.cy + s * x + c * y]
    }

    /// Inverse of [`Window::to_image`].
    pub fn to_window(&self, p: [f64; 2], out: f64) -> [f64; 2] {
        let (dx, dy) = (p[0] - self.cx, p[1] - self.cy);
        let (s, c) = self.angle.sin_cos();
        let (x, y) = (c * dx + s * dy, -s * dx + c * dy);
        let k = out / self.side;
        [x * k + out / 2.0, y * k + out / 2.0]
    }
}

/// The window resampled to `out`×`out`, gray replicated to RGB (the models were trained on
/// colour; the face stage keeps gray only). Outside the image is black, as MediaPipe pads.
pub fn cut(gray: &GrayImage, win: &Window, out: u32) -> opencv::Result<RgbImage> {
    let g = cut_gray(gray, win, out)?;
    let mut rgb = RgbImage::new(out, out);
    for (d, s) in rgb.pixels_mut().zip(g.pixels()) {
        *d = image::Rgb([s[0]; 3]);
    }
    Ok(rgb)
}

/// [`cut`] without the RGB replication.
pub fn cut_gray(gray: &GrayImage, win: &Window, out: u32) -> opencv::Result<GrayImage> {
    let src = gray_as_mat(gray)?;
    // A big reduction by bilinear warping aliases: shrink by area first so the warp itself
    // scales by at most 2.
    let shrink = (2.0 * f64::from(out) / win.side).min(1.0);
    let small;
    let (img, k): (&Mat, f64) = if shrink < 0.99 {
        let w = ((f64::from(gray.width()) * shrink).round() as i32).max(1);
        let h = ((f64::from(gray.height()) * shrink).round() as i32).max(1);
        let mut m = Mat::default();
        imgproc::resize(&src, &mut m, Size::new(w, h), 0.0, 0.0, imgproc::INTER_AREA)?;
        small = m;
        // Exact per-axis factors of the rounded size.
        (&small, f64::from(w) / f64::from(gray.width()))
    } else {
        (&src, 1.0)
    };
    let w = Window { cx: win.cx * k, cy: win.cy * k, side: win.side * k, angle: win.angle };
    // Matrix from output to source pixels (used with WARP_INVERSE_MAP); output pixel centres
    // are at integer + 0.5 in window coordinates.
    let o = f64::from(out);
    let a = w.to_image(0.5, 0.5, o);
    let ax = w.to_image(1.5, 0.5, o);
    let ay = w.to_image(0.5, 1.5, o);
    let (m00, m10) = (ax[0] - a[0], ax[1] - a[1]);
    let (m01, m11) = (ay[0] - a[0], ay[1] - a[1]);
    // Source pixel centres are at integer coordinates in OpenCV: shift by half a pixel.
    let m02 = a[0] - 0.5;
    let m12 = a[1] - 0.5;
    let m = Mat::from_slice_2d(&[[m00, m01, m02], [m10, m11, m12]])?;
    let mut dst = Mat::default();
    imgproc::warp_affine(
        img,
        &mut dst,
        &m,
        Size::new(out as i32, out as i32),
        imgproc::INTER_LINEAR | imgproc::WARP_INVERSE_MAP,
        core::BORDER_CONSTANT,
        core::Scalar::all(0.0),
    )?;
    mat_to_gray(&dst)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn window_maps_round_trip() {
        let w = Window { cx: 100.0, cy: 80.0, side: 64.0, angle: 0.4 };
        for p in [[0.0, 0.0], [12.5, 100.0], [192.0, 3.0]] {
            let q = w.to_image(p[0], p[1], 192.0);
            let r = w.to_window(q, 192.0);
            assert!((r[0] - p[0]).abs() < 1e-9 && (r[1] - p[1]).abs() < 1e-9);
        }
        let c = w.to_image(96.0, 96.0, 192.0);
        assert!((c[0] - 100.0).abs() < 1e-9 && (c[1] - 80.0).abs() < 1e-9);
    }

    #[test]
    fn cut_without_rotation_is_a_resize() {
        let img = GrayImage::from_fn(64, 64, |x, _| image::Luma([(x * 4) as u8]));
        let w = Window { cx: 32.0, cy: 32.0, side: 64.0, angle: 0.0 };
        let out = cut_gray(&img, &w, 64).unwrap();
        assert_eq!(out.get_pixel(10, 30)[0], 40);
        // Rotated by 90° the window's x axis runs down the image: the gradient runs up the
        // output (row v shows image column 64 - v - 0.5).
        let w = Window { angle: std::f64::consts::FRAC_PI_2, ..w };
        let out = cut_gray(&img, &w, 64).unwrap();
        let v = i32::from(out.get_pixel(30, 54)[0]);
        assert!((v - 38).abs() <= 2, "{v}");
    }
}
