//! Face-stage benchmarks, one OpenCV thread: OpenCV's usual full `detectMultiScale` (scale 1.1,
//! 3 neighbours, min 30 px) against our bounded search on the same 640×480 frames; the whole
//! upload path (decode + detect + crop + CLAHE) for a 12-megapixel JPEG; the local sketch.

use std::{hint::black_box, path::PathBuf};

use criterion::{Criterion, criterion_group, criterion_main};
use image::{ImageEncoder, codecs::jpeg::JpegEncoder, imageops::FilterType};
use portrait_service::pipeline::{
    decode::{DecodeLimits, DecodedImage, decode_image},
    face::{FaceConfig, FaceDetector, HaarFaceDetector, detect_face},
    sketch::{LocalSketchConfig, local_sketch},
};

fn fixture(name: &str) -> Vec<u8> {
    let p = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../../tests/fixtures").join(name);
    std::fs::read(p).expect("fixture")
}

/// A fixture photo resized to `w`×`h` (4:3 photos stay undistorted).
fn frame(name: &str, w: u32, h: u32) -> image::GrayImage {
    let img = image::load_from_memory(&fixture(name)).expect("decodes").to_luma8();
    image::imageops::resize(&img, w, h, FilterType::Triangle)
}

fn jpeg(img: &image::GrayImage) -> Vec<u8> {
    let mut out = Vec::new();
    JpegEncoder::new_with_quality(&mut out, 90)
        .write_image(img.as_raw(), img.width(), img.height(), image::ExtendedColorType::L8)
        .expect("encodes");
    out
}

fn benches(c: &mut Criterion) {
    opencv::core::set_num_threads(1).expect("opencv threads");
    let det = HaarFaceDetector::new(FaceConfig::default()).expect("cascade");

    let mut g = c.benchmark_group("face");
    for name in ["dlib_voc_2008_002506.jpg", "dlib_voc_2008_001322.jpg"] {
        let img = DecodedImage::from_gray(frame(name, 640, 480));
        let short = name.trim_start_matches("dlib_voc_").trim_end_matches(".jpg");
        g.bench_function(format!("baseline_detect_multiscale_640x480/{short}"), |b| {
            b.iter(|| black_box(det.detect_boxes_baseline(black_box(&img)).unwrap()))
        });
        g.bench_function(format!("bounded_detect_640x480/{short}"), |b| {
            b.iter(|| black_box(det.detect_boxes(black_box(&img)).unwrap()))
        });
        g.bench_function(format!("detect_crop_clahe_640x480/{short}"), |b| {
            b.iter(|| black_box(det.detect(black_box(&img)).unwrap()))
        });
    }

    // A 12-megapixel (4000×3000) JPEG of the same scene: decode reduced + detect + crop.
    let big = jpeg(&frame("dlib_voc_2008_002506.jpg", 4000, 3000));
    let limits = DecodeLimits::default();
    g.sample_size(30);
    g.bench_function("decode_12mp_jpeg", |b| {
        b.iter(|| black_box(decode_image(black_box(&big), &limits).unwrap()))
    });
    g.bench_function("detect_face_12mp_jpeg_incl_decode", |b| {
        b.iter(|| black_box(detect_face(black_box(&big), &limits, &det).unwrap()))
    });
    let full = image::load_from_memory(&big).unwrap().to_luma8();
    let full = DecodedImage::from_gray(full);
    g.sample_size(10);
    g.bench_function("baseline_detect_multiscale_12mp_full_decode", |b| {
        b.iter(|| black_box(det.detect_boxes_baseline(black_box(&full)).unwrap()))
    });
    g.finish();

    let mut g = c.benchmark_group("sketch");
    let face = detect_face(&fixture("matplotlib_grace_hopper.jpg"), &limits, &det).unwrap();
    let cfg = LocalSketchConfig::default();
    g.bench_function("local_sketch_512", |b| {
        b.iter(|| black_box(local_sketch(black_box(&face.crop), &cfg)))
    });
    g.finish();
}

criterion_group!(face, benches);
criterion_main!(face);
