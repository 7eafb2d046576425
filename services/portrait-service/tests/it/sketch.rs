//! Local sketch generator on real face crops: deterministic, mostly white, with lines where the
//! eyes and mouth are, and usable through the `SketchBackend` trait.

use image::GrayImage;
use portrait_service::pipeline::{
    decode::DecodeLimits,
    face::{Face, FaceConfig, HaarFaceDetector, detect_face},
    sketch::{LocalSketchConfig, LocalSketcher, SketchBackend, local_sketch},
};

fn face(name: &str) -> Face {
    let path = crate::support::fixture(name);
    let det = HaarFaceDetector::new(FaceConfig::default()).unwrap();
    detect_face(&std::fs::read(path).unwrap(), &DecodeLimits::default(), &det).unwrap()
}

const FACES: &[&str] = &[
    "matplotlib_grace_hopper.jpg",
    "dlib_voc_2008_002506.jpg",
    "dlib_voc_2009_004587.jpg",
    "dlib_voc_2008_001009.jpg",
];

/// Share of ink (< 128) pixels in a rectangle given as fractions of the image.
fn ink(img: &GrayImage, x0: f64, y0: f64, x1: f64, y1: f64) -> f64 {
    let (w, h) = (f64::from(img.width()), f64::from(img.height()));
    let (xa, xb) = ((x0 * w) as u32, (x1 * w) as u32);
    let (ya, yb) = ((y0 * h) as u32, (y1 * h) as u32);
    let mut n = 0usize;
    for y in ya..yb {
        for x in xa..xb {
            if img.get_pixel(x, y)[0] < 128 {
                n += 1;
            }
        }
    }
    n as f64 / f64::from((xb - xa) * (yb - ya))
}

#[test]
fn local_sketch_is_deterministic_and_binary_line_art() {
    let cfg = LocalSketchConfig::default();
    for name in FACES {
        let f = face(name);
        let a = local_sketch(&f.crop, &cfg);
        let b = local_sketch(&f.crop, &cfg);
        assert_eq!(a.as_raw(), b.as_raw(), "{name}: same input, different output");
        assert_eq!(a.dimensions(), f.crop.dimensions());
        let total = ink(&a, 0.0, 0.0, 1.0, 1.0);
        assert!(total > 0.01 && total < 0.12, "{name}: ink share {total:.3}");
        assert!(a.pixels().all(|p| p[0] == 0 || p[0] == 255), "{name}: pure black on white");
    }
}

#[test]
fn lines_are_where_the_eyes_and_mouth_are() {
    let cfg = LocalSketchConfig::default();
    for name in FACES {
        let f = face(name);
        let s = local_sketch(&f.crop, &cfg);
        // Face box in crop fractions; Haar boxes span brows to mouth, eyes about 40 % down.
        let (cb, fb) = (f.crop_box, f.face_box);
        let fx0 = f64::from(fb.x - cb.x) / f64::from(cb.width);
        let fy0 = f64::from(fb.y - cb.y) / f64::from(cb.height);
        let fw = f64::from(fb.width) / f64::from(cb.width);
        let fh = f64::from(fb.height) / f64::from(cb.height);
        let eyes = ink(&s, fx0 + 0.1 * fw, fy0 + 0.2 * fh, fx0 + 0.9 * fw, fy0 + 0.55 * fh);
        let mouth = ink(&s, fx0 + 0.2 * fw, fy0 + 0.65 * fh, fx0 + 0.8 * fw, fy0 + 1.0 * fh);
        let corner = ink(&s, 0.0, 0.0, 0.12, 0.12);
        assert!(eyes > 0.03, "{name}: eye band ink {eyes:.3}");
        assert!(mouth > 0.02, "{name}: mouth band ink {mouth:.3}");
        assert!(corner < 0.01, "{name}: background corner ink {corner:.3}");
    }
}

#[test]
fn lines_are_pen_width() {
    // Horizontal runs of ink across lines are 2–5 px at 512 px, never wide blobs.
    let s = local_sketch(&face("matplotlib_grace_hopper.jpg").crop, &LocalSketchConfig::default());
    let mut runs = Vec::new();
    for y in 0..s.height() {
        let mut run = 0;
        for x in 0..s.width() {
            if s.get_pixel(x, y)[0] == 0 {
                run += 1;
            } else if run > 0 {
                runs.push(run);
                run = 0;
            }
        }
    }
    runs.sort_unstable();
    let median = runs[runs.len() / 2];
    assert!((2..=5).contains(&median), "median run {median}");
}

#[tokio::test]
async fn local_backend_through_the_trait() {
    let f = face("dlib_voc_2008_002506.jpg");
    let backend = LocalSketcher::new(LocalSketchConfig::default());
    assert_eq!(backend.name(), "local");
    let s = backend.sketch(&f.crop).await.unwrap();
    assert_eq!(s.backend, "local");
    assert!(s.fallback_reason.is_none());
    assert_eq!(s.image.as_raw(), local_sketch(&f.crop, &LocalSketchConfig::default()).as_raw());
}
