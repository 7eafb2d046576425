//! Learned face stage and local portrait, one OpenCV thread: BlazeFace search (+ mesh check)
//! on 640×480 frames, the whole upload path for a 12-megapixel JPEG, the learned local sketch
//! on a 512 px crop (detector, mesh, segmentation, drawing), and loading the three models.

use std::{hint::black_box, path::PathBuf};

use criterion::{Criterion, criterion_group, criterion_main};
use image::{ImageEncoder, codecs::jpeg::JpegEncoder, imageops::FilterType};
use portrait_service::pipeline::{
    decode::{DecodeLimits, DecodedImage},
    dnn::Models,
    face::{FaceConfig, FaceDetector, LearnedFaceDetector, detect_face},
    sketch::{LocalSketchConfig, LocalStyle, local_sketch},
};

fn fixture(name: &str) -> Vec<u8> {
    let p = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../../tests/fixtures").join(name);
    std::fs::read(p).expect("fixture")
}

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
    let mut g = c.benchmark_group("learned");
    g.sample_size(10);
    g.bench_function("load_models", |b| b.iter(|| black_box(Models::load().unwrap())));
    g.finish();

    let det = LearnedFaceDetector::new(FaceConfig::default()).expect("models");
    let mut g = c.benchmark_group("learned");
    for name in ["dlib_voc_2008_002506.jpg", "matplotlib_grace_hopper.jpg"] {
        let img = DecodedImage::from_gray(frame(name, 640, 480));
        let short = name.trim_end_matches(".jpg");
        g.bench_function(format!("detect_faces_640x480/{short}"), |b| {
            b.iter(|| black_box(det.detect_faces(black_box(&img)).unwrap()))
        });
        g.bench_function(format!("detect_crop_clahe_640x480/{short}"), |b| {
            b.iter(|| black_box(det.detect(black_box(&img)).unwrap()))
        });
    }
    let big = jpeg(&frame("dlib_voc_2008_002506.jpg", 4000, 3000));
    let limits = DecodeLimits::default();
    g.sample_size(20);
    g.bench_function("detect_face_12mp_jpeg_incl_decode", |b| {
        b.iter(|| black_box(detect_face(black_box(&big), &limits, &det).unwrap()))
    });

    let face = detect_face(&fixture("matplotlib_grace_hopper.jpg"), &limits, &det).unwrap();
    let learned = LocalSketchConfig::default();
    let dog = LocalSketchConfig { style: LocalStyle::Dog, ..LocalSketchConfig::default() };
    g.bench_function("local_sketch_learned_512", |b| {
        b.iter(|| black_box(local_sketch(black_box(&face.crop), &learned)))
    });
    g.bench_function("local_sketch_dog_512", |b| {
        b.iter(|| black_box(local_sketch(black_box(&face.crop), &dog)))
    });
    g.finish();
}

criterion_group!(learned, benches);
criterion_main!(learned);
