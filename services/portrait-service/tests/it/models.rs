//! The embedded ONNX models, run by OpenCV's dnn module, against the reference runtimes'
//! outputs on the same inputs (tests/fixtures/models, written by tools/models/build.sh):
//! TensorFlow Lite for the face detector and the face mesh, MediaPipe itself for the segmenter.
//! Tolerance: 2e-3 of each output's largest magnitude (float32 rounding in a different
//! convolution order is about 1e-6 of it; a wrong layout or weight is far above).

use std::path::PathBuf;

use portrait_service::pipeline::dnn::{FACE_DETECTOR, FACE_MESH, Model, Models, SEGMENTER};

fn dir() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../../tests/fixtures/models")
}

fn read_f32(name: &str) -> Vec<f32> {
    let bytes = std::fs::read(dir().join(name)).unwrap_or_else(|e| panic!("{name}: {e}"));
    bytes.chunks_exact(4).map(|c| f32::from_le_bytes([c[0], c[1], c[2], c[3]])).collect()
}

#[test]
fn opencv_outputs_match_the_reference_runtimes() {
    let manifest: serde_json::Value =
        serde_json::from_slice(&std::fs::read(dir().join("manifest.json")).unwrap()).unwrap();
    let tol = manifest["tolerance"].as_f64().unwrap();
    let models = [
        Model::load(FACE_DETECTOR).unwrap(),
        Model::load(FACE_MESH).unwrap(),
        Model::load(SEGMENTER).unwrap(),
    ];
    let cases = manifest["cases"].as_array().unwrap();
    assert!(cases.len() >= 6, "two photos × three models");
    for case in cases {
        let name = case["model"].as_str().unwrap();
        let model = models.iter().find(|m| m.spec().name == name).unwrap();
        let input = case["input"].as_str().unwrap();
        let rgb = image::open(dir().join(input)).unwrap().to_rgb8();
        let got = model.run(&rgb).unwrap();
        for (o, want) in case["outputs"].as_array().unwrap().iter().enumerate() {
            let reference = read_f32(want["file"].as_str().unwrap());
            assert_eq!(got[o].len(), reference.len(), "{input} output {o}");
            let scale = want["scale"].as_f64().unwrap();
            let worst = got[o]
                .iter()
                .zip(&reference)
                .map(|(a, b)| f64::from((a - b).abs()))
                .fold(0.0, f64::max);
            assert!(
                worst <= tol * scale,
                "{input} {}: max |Δ| {worst:.3e} > {:.3e}",
                want["name"],
                tol * scale
            );
        }
    }
}

#[test]
fn wrong_input_size_is_a_typed_error() {
    let m = Model::load(FACE_DETECTOR).unwrap();
    let err = m.run(&image::RgbImage::new(64, 64)).unwrap_err();
    assert!(err.to_string().contains("128×128"), "{err}");
}

#[test]
fn all_models_load_from_the_binary() {
    let m = Models::load().unwrap();
    assert_eq!(m.detector.spec().side, 128);
    assert_eq!(m.mesh.spec().side, 192);
    assert_eq!(m.segmenter.spec().side, 256);
}
