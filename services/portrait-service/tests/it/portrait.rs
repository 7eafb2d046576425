//! The learned face stage and local portrait on real photos: groups, tight crops and tilted
//! heads are detected; every feature's landmarks have ink near them; nothing is drawn outside
//! the person; the drawing stays within the stroke and ink budget of an A4 sheet.

use std::path::PathBuf;

use image::{GrayImage, ImageEncoder, codecs::jpeg::JpegEncoder};
use portrait_service::pipeline::{
    canvas::{PlanConfig, plan_from_sketch},
    decode::{DecodeLimits, DecodedImage, decode_image},
    face::{Face, FaceBox, FaceConfig, FaceDetector, LearnedFaceDetector, detect_face},
    landmarks::mesh::contour as c,
    sketch::{LocalSketchConfig, learned_portrait, local_sketch},
};

fn fixture(name: &str) -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../../tests/fixtures").join(name)
}

fn read(name: &str) -> Vec<u8> {
    std::fs::read(fixture(name)).unwrap_or_else(|e| panic!("fixture {name}: {e}"))
}

fn learned() -> LearnedFaceDetector {
    LearnedFaceDetector::new(FaceConfig::default()).expect("models")
}

fn truths(file: &str) -> Vec<FaceBox> {
    let csv = std::fs::read_to_string(fixture("dlib_voc_groundtruth.csv")).unwrap();
    csv.lines()
        .filter(|l| l.starts_with(file))
        .map(|l| {
            let f: Vec<u32> = l.split(',').skip(2).map(|v| v.parse().unwrap()).collect();
            FaceBox { x: f[0], y: f[1], width: f[2], height: f[3] }
        })
        .collect()
}

fn jpeg(img: &GrayImage) -> Vec<u8> {
    let mut out = Vec::new();
    JpegEncoder::new_with_quality(&mut out, 92)
        .write_image(img.as_raw(), img.width(), img.height(), image::ExtendedColorType::L8)
        .unwrap();
    out
}

const PORTRAITS: &[&str] = &[
    "matplotlib_grace_hopper.jpg",
    "skimage_astronaut_eileen_collins.jpg",
    "dlib_voc_2008_002506.jpg",
    "dlib_voc_2008_001009.jpg",
    "dlib_voc_2009_004587.jpg",
    "dlib_voc_2008_001322.jpg",
];

#[test]
fn group_photos_give_a_real_face() {
    let det = learned();
    for file in ["dlib_voc_2008_001322.jpg", "dlib_voc_2008_002506.jpg", "dlib_voc_2009_004587.jpg"]
    {
        let face = detect_face(&read(file), &DecodeLimits::default(), &det)
            .unwrap_or_else(|e| panic!("{file}: {e}"));
        let best = truths(file).iter().map(|t| t.iou(&face.face_box)).fold(0.0, f64::max);
        assert!(best > 0.4, "{file}: {:?} matches no face (IoU {best:.2})", face.face_box);
        assert!(face.faces_found >= 2, "{file}: {face:?}");
    }
}

#[test]
fn tight_crop_and_tilted_head_are_detected() {
    let det = learned();
    let img = image::load_from_memory(&read("matplotlib_grace_hopper.jpg")).unwrap().to_luma8();
    // The face fills the frame: forehead to chin, cheek to cheek.
    let tight = image::imageops::crop_imm(&img, 150, 150, 220, 220).to_image();
    let face = detect_face(&jpeg(&tight), &DecodeLimits::default(), &det)
        .unwrap_or_else(|e| panic!("tight crop: {e}"));
    assert!(face.face_box.width > 130, "{:?}", face.face_box);
    // Rolled by 50°, well past an upright detector's tolerance.
    let astro = image::load_from_memory(&read("skimage_astronaut_eileen_collins.jpg")).unwrap();
    let rolled = rotate(&astro.to_luma8(), 50f64.to_radians());
    let face = detect_face(&jpeg(&rolled), &DecodeLimits::default(), &det)
        .unwrap_or_else(|e| panic!("rolled: {e}"));
    assert!(face.face_box.width > 60, "{:?}", face.face_box);
}

fn rotate(img: &GrayImage, a: f64) -> GrayImage {
    let (w, h) = img.dimensions();
    let (cx, cy) = (f64::from(w) / 2.0, f64::from(h) / 2.0);
    let (s, c) = a.sin_cos();
    GrayImage::from_fn(w, h, |x, y| {
        let (dx, dy) = (f64::from(x) - cx, f64::from(y) - cy);
        let (sx, sy) = (c * dx + s * dy + cx, -s * dx + c * dy + cy);
        if sx >= 0.0 && sy >= 0.0 && sx < f64::from(w) - 1.0 && sy < f64::from(h) - 1.0 {
            *img.get_pixel(sx as u32, sy as u32)
        } else {
            image::Luma([0])
        }
    })
}

#[test]
fn no_face_in_noise_or_blank() {
    let det = learned();
    let mut state = 0x2545F4914F6CDD1Du64;
    let noise = GrayImage::from_fn(640, 480, |_, _| {
        state ^= state << 13;
        state ^= state >> 7;
        state ^= state << 17;
        image::Luma([(state >> 56) as u8])
    });
    for img in [noise, GrayImage::from_pixel(640, 480, image::Luma([200]))] {
        let err = det.detect(&DecodedImage::from_gray(img)).unwrap_err();
        assert_eq!(err.code(), "no_face");
    }
}

#[test]
fn crowd_of_small_faces_is_too_small() {
    let err = detect_face(&read("dlib_voc_2008_004176.jpg"), &DecodeLimits::default(), &learned())
        .unwrap_err();
    assert_eq!(err.code(), "face_too_small", "{err}");
}

fn face(file: &str) -> Face {
    detect_face(&read(file), &DecodeLimits::default(), &learned())
        .unwrap_or_else(|e| panic!("{file}: {e}"))
}

/// Share of `pts` with an ink pixel within `r` px.
fn inked_share(sketch: &GrayImage, pts: &[[f64; 2]], r: i64) -> f64 {
    let (w, h) = (i64::from(sketch.width()), i64::from(sketch.height()));
    let near = |p: &[f64; 2]| {
        let (x0, y0) = (p[0].round() as i64, p[1].round() as i64);
        (-r..=r).any(|dy| {
            (-r..=r).any(|dx| {
                let (x, y) = (x0 + dx, y0 + dy);
                dx * dx + dy * dy <= r * r
                    && x >= 0
                    && y >= 0
                    && x < w
                    && y < h
                    && sketch.get_pixel(x as u32, y as u32)[0] < 128
            })
        })
    };
    pts.iter().filter(|p| near(p)).count() as f64 / pts.len() as f64
}

#[test]
fn every_feature_has_ink_where_its_landmarks_are() {
    let cfg = LocalSketchConfig::default();
    for file in PORTRAITS {
        let f = face(file);
        let p = learned_portrait(&f.crop, &cfg).unwrap().unwrap_or_else(|| panic!("{file}"));
        let sketch = local_sketch(&f.crop, &cfg);
        let m = &p.mesh;
        let at = |idx: &[usize]| idx.iter().map(|&i| m.xy(i)).collect::<Vec<_>>();
        let r = (0.08 * m.eye_span()).max(4.0).round() as i64;
        let features: Vec<(&str, Vec<[f64; 2]>, f64)> = vec![
            ("right eye", at(c::RIGHT_EYE_UPPER), 0.7),
            ("left eye", at(c::LEFT_EYE_UPPER), 0.7),
            ("right brow", at(c::RIGHT_BROW_LOWER), 0.6),
            ("left brow", at(c::LEFT_BROW_LOWER), 0.6),
            ("nose", at(c::NOSE_BASE), 0.7),
            ("mouth", at(&c::LIPS_UPPER_INNER[2..9]), 0.7),
            ("jaw and chin", at(&c::JAW[6..17]), 0.5),
        ];
        for (name, pts, min) in features {
            let share = inked_share(&sketch, &pts, r);
            assert!(share >= min, "{file}: {name}: {share:.2} of its landmarks inked (r {r})");
        }
    }
}

#[test]
fn nothing_is_drawn_outside_the_person() {
    let cfg = LocalSketchConfig::default();
    for file in PORTRAITS {
        let f = face(file);
        let p = learned_portrait(&f.crop, &cfg).unwrap().unwrap();
        let sketch = local_sketch(&f.crop, &cfg);
        let (w, h) = sketch.dimensions();
        // Within a pen width of the mask counts as on it (the outline is drawn on its edge).
        let pen = 4i64;
        let mut outside = 0usize;
        let mut ink = 0usize;
        for (x, y, px) in sketch.enumerate_pixels() {
            if px[0] >= 128 {
                continue;
            }
            ink += 1;
            let on_person = (-pen..=pen).any(|dy| {
                (-pen..=pen).any(|dx| {
                    let (xx, yy) = (i64::from(x) + dx, i64::from(y) + dy);
                    xx >= 0
                        && yy >= 0
                        && xx < i64::from(w)
                        && yy < i64::from(h)
                        && p.mask.get_pixel(xx as u32, yy as u32)[0] >= 128
                })
            });
            if !on_person {
                outside += 1;
            }
        }
        assert!(ink > 2000, "{file}: only {ink} ink pixels");
        assert_eq!(outside, 0, "{file}: {outside} ink pixels outside the person");
    }
}

#[test]
fn a4_drawing_is_few_long_strokes() {
    let cfg = LocalSketchConfig::default();
    for file in PORTRAITS {
        let sketch = local_sketch(&face(file).crop, &cfg);
        let plan = plan_from_sketch(&sketch, &PlanConfig::default()).unwrap().plan;
        let st = &plan.stats;
        assert!(st.strokes <= 60, "{file}: {} strokes", st.strokes);
        assert!(st.strokes >= 12, "{file}: {} strokes is not a portrait", st.strokes);
        assert!(st.pen_down_mm < 6000.0, "{file}: {:.0} mm of ink", st.pen_down_mm);
    }
}

#[test]
fn learned_sketch_is_deterministic() {
    let f = face("dlib_voc_2008_002506.jpg");
    let cfg = LocalSketchConfig::default();
    assert_eq!(local_sketch(&f.crop, &cfg).as_raw(), local_sketch(&f.crop, &cfg).as_raw());
}

#[test]
fn twelve_megapixel_photo_maps_the_face_back() {
    let det = learned();
    let bytes = read("dlib_voc_2008_002506.jpg");
    let small = detect_face(&bytes, &DecodeLimits::default(), &det).unwrap();
    let img = image::load_from_memory(&bytes).unwrap().to_luma8();
    let big = image::imageops::resize(&img, 4000, 3000, image::imageops::FilterType::Triangle);
    let face = detect_face(&jpeg(&big), &DecodeLimits::default(), &det).unwrap();
    let s = small.face_box;
    let expect = FaceBox { x: s.x * 8, y: s.y * 8, width: s.width * 8, height: s.height * 8 };
    assert!(face.face_box.iou(&expect) > 0.6, "{:?} vs {expect:?}", face.face_box);
    let d = decode_image(&jpeg(&big), &DecodeLimits::default()).unwrap();
    assert!(d.gray.width() <= 1000);
}

/// The named lines of the learned portrait of a fixture.
fn lines_named(file: &str, name: &str) -> (Vec<Vec<[f64; 2]>>, Vec<[f64; 2]>, f64) {
    let p = learned_portrait(&face(file).crop, &LocalSketchConfig::default())
        .unwrap()
        .unwrap_or_else(|| panic!("{file}: no portrait"));
    let jaw = c::JAW.iter().map(|&i| p.mesh.xy(i)).collect();
    let es = p.mesh.eye_span();
    (p.lines.into_iter().filter(|(n, _)| *n == name).map(|(_, l)| l).collect(), jaw, es)
}

#[test]
fn beard_is_drawn_on_the_bearded_face_only() {
    let (beard, jaw, es) = lines_named("dlib_voc_2008_002506.jpg", "beard");
    assert!(!beard.is_empty(), "goatee and stubble: no beard line");
    // Its lines run over the lower face: below the nose and inside the jaw's bounding box.
    let (x0, x1) = jaw.iter().fold((f64::MAX, f64::MIN), |(a, b), p| (a.min(p[0]), b.max(p[0])));
    let chin_y = jaw.iter().map(|p| p[1]).fold(f64::MIN, f64::max);
    for l in &beard {
        for p in l {
            assert!(p[0] > x0 - 0.2 * es && p[0] < x1 + 0.2 * es, "beard point {p:?} off the face");
            assert!(p[1] < chin_y + 0.2 * es, "beard point {p:?} below the chin");
        }
    }
    // Clean-shaven faces, a moustache without a beard, and women's faces get none.
    for file in [
        "dlib_voc_2008_001322.jpg",
        "dlib_voc_2008_001009.jpg",
        "dlib_voc_2009_004587.jpg",
        "matplotlib_grace_hopper.jpg",
        "skimage_astronaut_eileen_collins.jpg",
    ] {
        let (beard, _, _) = lines_named(file, "beard");
        assert!(beard.is_empty(), "{file}: {} beard lines on a clean chin", beard.len());
    }
}

#[test]
fn ears_are_drawn_where_they_show_beside_the_face() {
    // The person's right ear (the image's left) stands out beside a short haircut.
    let (ears, jaw, es) = lines_named("dlib_voc_2009_004587.jpg", "ear");
    let jaw_left = jaw.iter().map(|p| p[0]).fold(f64::MAX, f64::min);
    let right: Vec<_> =
        ears.iter().filter(|l| l.iter().all(|p| p[0] < jaw_left + 0.1 * es)).collect();
    assert!(!right.is_empty(), "no ear beside the face's left edge: {ears:?}");
    for l in right {
        let len: f64 = l.windows(2).map(|w| (w[1][0] - w[0][0]).hypot(w[1][1] - w[0][1])).sum();
        assert!(len > 0.3 * es && len < 2.0 * es, "ear stroke {len:.0} px (eye span {es:.0})");
    }
    // Long black hair over both ears: nothing there.
    let (ears, _, _) = lines_named("dlib_voc_2008_001009.jpg", "ear");
    assert!(ears.is_empty(), "ear drawn over hair: {ears:?}");
}
