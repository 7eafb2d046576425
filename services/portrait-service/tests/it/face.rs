//! Decode and face-stage properties on real photos and on images built at test time: the chosen
//! face matches the ground truth (both detectors) and, for the Haar path, OpenCV's usual full
//! search; bad uploads get typed errors, EXIF orientation is honoured, big JPEGs are decoded
//! reduced.

use std::{path::PathBuf, sync::Arc};

use image::{GrayImage, ImageEncoder, Luma, codecs::jpeg::JpegEncoder};
use portrait_service::pipeline::{
    decode::{DecodeLimits, DecodedImage, ImageError, decode_image, sniff_image},
    face::{
        FaceBox, FaceConfig, FaceDetector, FaceError, HaarFaceDetector, LearnedFaceDetector,
        detect_face,
    },
};

fn fixture(name: &str) -> PathBuf {
    crate::support::fixture(name)
}

fn read(name: &str) -> Vec<u8> {
    std::fs::read(fixture(name)).unwrap_or_else(|e| panic!("fixture {name}: {e}"))
}

fn detector() -> HaarFaceDetector {
    HaarFaceDetector::new(FaceConfig::default()).expect("cascade")
}

/// Both detectors, for the properties that do not depend on how the face is found.
fn detectors() -> Vec<(&'static str, Arc<dyn FaceDetector>)> {
    vec![
        ("haar", Arc::new(detector())),
        ("learned", Arc::new(LearnedFaceDetector::new(FaceConfig::default()).expect("models"))),
    ]
}

/// Largest ground-truth box of a dlib/VOC photo.
fn largest_truth(file: &str) -> FaceBox {
    let csv = std::fs::read_to_string(fixture("dlib_voc_groundtruth.csv")).unwrap();
    csv.lines()
        .skip(1)
        .filter_map(|l| {
            let f: Vec<&str> = l.split(',').collect();
            (f[0] == file).then(|| FaceBox {
                x: f[2].parse().unwrap(),
                y: f[3].parse().unwrap(),
                width: f[4].parse().unwrap(),
                height: f[5].parse().unwrap(),
            })
        })
        .max_by(|a, b| a.area().total_cmp(&b.area()))
        .expect("ground truth row")
}

/// Photos whose largest face is big enough for a selfie/kiosk frame.
const PORTRAITS: &[&str] =
    &["dlib_voc_2008_001009.jpg", "dlib_voc_2008_002506.jpg", "dlib_voc_2009_004587.jpg"];

#[test]
fn chosen_face_overlaps_ground_truth() {
    for (name, det) in detectors() {
        for file in PORTRAITS {
            let face = detect_face(&read(file), &DecodeLimits::default(), det.as_ref())
                .unwrap_or_else(|e| panic!("{name} {file}: {e}"));
            let truth = largest_truth(file);
            let iou = face.face_box.iou(&truth);
            assert!(iou > 0.4, "{file}: chose {:?}, truth {truth:?}, IoU {iou:.2}", face.face_box);
            assert_eq!(face.crop.dimensions(), (512, 512));
            let fb = face.face_box;
            let cb = face.crop_box;
            assert!(cb.x <= fb.x && cb.y <= fb.y, "{file}: crop {cb:?} must contain face {fb:?}");
            assert!(cb.x + cb.width >= fb.x + fb.width && cb.y + cb.height >= fb.y + fb.height);
            assert!(cb.x + cb.width <= face.image_width && cb.y + cb.height <= face.image_height);
        }
    }
}

#[test]
fn bounded_search_finds_the_same_largest_face_as_opencv_baseline() {
    let det = detector();
    let files = [
        "dlib_voc_2008_001009.jpg",
        "dlib_voc_2008_002506.jpg",
        "dlib_voc_2009_004587.jpg",
        "matplotlib_grace_hopper.jpg",
        "skimage_astronaut_eileen_collins.jpg",
    ];
    for file in files {
        let img = decode_image(&read(file), &DecodeLimits::default()).unwrap();
        let ours = det.detect_boxes(&img).unwrap();
        let base = det.detect_boxes_baseline(&img).unwrap();
        let (o, b) = (ours.first().expect("ours found a face"), base.first().expect("baseline"));
        let iou = o.iou(b);
        assert!(iou > 0.6, "{file}: ours {o:?} vs baseline {b:?}: IoU {iou:.2}");
    }
}

#[test]
fn marginal_largest_face_differs_from_baseline_but_is_a_real_face() {
    // In this photo the baseline's largest box (the right-hand man) is a marginal Haar hit: it
    // has 4 raw detections at full size and vanishes from the baseline itself once the photo is
    // shrunk to 80 %. Our reduced search picks another, confidently detected face. Check both
    // facts, so a change in either shows up here.
    let det = detector();
    let file = "dlib_voc_2008_001322.jpg";
    let img = decode_image(&read(file), &DecodeLimits::default()).unwrap();
    let base = det.detect_boxes_baseline(&img).unwrap();
    let small = image::imageops::resize(&img.gray, 400, 300, image::imageops::FilterType::Triangle);
    let base_small = det.detect_boxes_baseline(&DecodedImage::from_gray(small)).unwrap();
    let scaled = |b: &FaceBox| FaceBox {
        x: b.x * 5 / 4,
        y: b.y * 5 / 4,
        width: b.width * 5 / 4,
        height: b.height * 5 / 4,
    };
    assert!(
        base_small.iter().all(|b| scaled(b).iou(&base[0]) < 0.3),
        "baseline's largest face is no longer marginal: {base:?} / {base_small:?}"
    );
    let ours = det.detect_boxes(&img).unwrap();
    let chosen = ours.first().unwrap();
    assert!(base.iter().any(|b| b.iou(chosen) > 0.6), "{chosen:?} not among {base:?}");
    let csv = std::fs::read_to_string(fixture("dlib_voc_groundtruth.csv")).unwrap();
    let truth: Vec<FaceBox> = csv
        .lines()
        .filter(|l| l.starts_with(file))
        .map(|l| {
            let f: Vec<u32> = l.split(',').skip(2).map(|v| v.parse().unwrap()).collect();
            FaceBox { x: f[0], y: f[1], width: f[2], height: f[3] }
        })
        .collect();
    assert!(truth.iter().any(|t| t.iou(chosen) > 0.4), "{chosen:?} is not a real face");
}

#[test]
fn grace_hopper_face_is_in_the_upper_middle() {
    for (name, det) in detectors() {
        let face = detect_face(
            &read("matplotlib_grace_hopper.jpg"),
            &DecodeLimits::default(),
            det.as_ref(),
        )
        .unwrap();
        let b = face.face_box;
        // 512×600 portrait; her face is centred horizontally in the upper half.
        let cx = b.x + b.width / 2;
        let cy = b.y + b.height / 2;
        assert!((180..330).contains(&cx) && (120..330).contains(&cy), "{name}: {b:?}");
        assert!(b.width > 120, "{name}: {b:?}");
    }
}

#[test]
fn crowd_of_small_faces_is_too_small() {
    // Largest ground-truth face is 37 px in a 480×438 photo: 8 % of the shorter side.
    for (name, det) in detectors() {
        let err =
            detect_face(&read("dlib_voc_2008_004176.jpg"), &DecodeLimits::default(), det.as_ref())
                .unwrap_err();
        assert!(matches!(err, FaceError::FaceTooSmall { .. }), "{name}: {err:?}");
        assert_eq!(err.code(), "face_too_small");
        assert!(err.to_string().contains("closer"), "{err}");
    }
}

/// Grace Hopper's portrait (512×600) scaled to `width` px wide, as a PNG.
fn grace_hopper_at(width: u32) -> Vec<u8> {
    let img = image::load_from_memory(&read("matplotlib_grace_hopper.jpg")).unwrap();
    let h = (f64::from(img.height()) * f64::from(width) / f64::from(img.width())).round() as u32;
    let small = img.resize_exact(width, h, image::imageops::FilterType::Lanczos3);
    let mut out = Vec::new();
    small.write_to(&mut std::io::Cursor::new(&mut out), image::ImageFormat::Png).unwrap();
    out
}

#[test]
fn a_thumbnail_face_is_too_small_however_much_of_the_photo_it_fills() {
    // 40 px wide, her face is about 19 px: 47 % of the shorter side, far above the share bound,
    // but a sketch of 19 px of face is noise. The learned detector finds it and names its size;
    // the cascade's 24 px window cannot see it at all.
    for (name, det) in detectors() {
        let err = detect_face(&grace_hopper_at(40), &DecodeLimits::default(), det.as_ref())
            .expect_err("a 19 px face is not drawn");
        match err {
            FaceError::FaceTooSmall { face_px, min_px } => {
                assert_eq!(min_px, 32, "{name}");
                assert!(face_px < 32, "{name}: {face_px} px");
                assert!(err.to_string().contains("full size"), "{err}");
            }
            FaceError::NoFace if name == "haar" => {}
            other => panic!("{name}: {other:?}"),
        }
    }
    // 130 px wide the face is about 64 px: drawn.
    let det = LearnedFaceDetector::new(FaceConfig::default()).expect("models");
    let face = detect_face(&grace_hopper_at(130), &DecodeLimits::default(), &det).unwrap();
    assert!(face.face_box.width >= 32, "{:?}", face.face_box);
}

#[test]
fn photos_with_a_side_under_the_least_face_are_refused_before_decoding() {
    let png = |w: u32, h: u32| {
        let mut out = Vec::new();
        GrayImage::from_pixel(w, h, Luma([128]))
            .write_to(&mut std::io::Cursor::new(&mut out), image::ImageFormat::Png)
            .unwrap();
        out
    };
    let limits = DecodeLimits::default();
    for (w, h) in [(1, 20_000), (20_000, 1), (31, 31), (31, 4000)] {
        let err = decode_image(&png(w, h), &limits).unwrap_err();
        assert!(matches!(err, ImageError::TooSmall { min_side: 32, .. }), "{w}×{h}: {err:?}");
        assert_eq!(err.code(), "image_too_small");
        assert!(err.to_string().contains(&format!("{w}×{h}")), "{err}");
    }
    // A long sliver at the least side decodes (reduced only as far as its short side allows)
    // instead of failing inside the decoder.
    for (w, h) in [(32, 32), (32, 20_000), (20_000, 40)] {
        let img = decode_image(&png(w, h), &limits).unwrap_or_else(|e| panic!("{w}×{h}: {e}"));
        assert!(img.gray.width().min(img.gray.height()) >= 32, "{w}×{h}");
    }
}

#[test]
fn dogs_are_never_a_portrait_for_the_learned_detector() {
    // Its small-face tiles may still see a dog's face below the bound ("move closer"), which is
    // harmless; what must not happen is a sketch of a dog.
    let det = LearnedFaceDetector::new(FaceConfig::default()).expect("models");
    let err = detect_face(&read("dlib_dogs_negative.jpg"), &DecodeLimits::default(), &det)
        .expect_err("two dogs are not a person");
    assert!(matches!(err, FaceError::NoFace | FaceError::FaceTooSmall { .. }), "{err:?}");
}

#[test]
fn a_too_small_refusal_always_names_a_size_below_the_bound() {
    // The advice "move closer" is only honest when the face found really is under the bound.
    let photos = [
        "dlib_dogs_negative.jpg",
        "dlib_voc_2008_004176.jpg",
        "dlib_voc_2008_001009.jpg",
        "dlib_voc_2008_001322.jpg",
        "dlib_voc_2008_002506.jpg",
        "dlib_voc_2009_004587.jpg",
        "matplotlib_grace_hopper.jpg",
        "skimage_astronaut_eileen_collins.jpg",
    ];
    for (name, det) in detectors() {
        for photo in photos {
            if let Err(FaceError::FaceTooSmall { face_px, min_px }) =
                detect_face(&read(photo), &DecodeLimits::default(), det.as_ref())
            {
                assert!(face_px < min_px, "{name} on {photo}: {face_px} px vs {min_px} px");
            }
        }
    }
}

#[test]
fn noise_and_blank_images_have_no_face() {
    for (name, det) in detectors() {
        let mut state = 0x2545F4914F6CDD1Du64;
        let noise = GrayImage::from_fn(640, 480, |_, _| {
            state ^= state << 13;
            state ^= state >> 7;
            state ^= state << 17;
            Luma([(state >> 56) as u8])
        });
        let blank = GrayImage::from_pixel(640, 480, Luma([200]));
        for img in [noise, blank] {
            let err = det.detect(&DecodedImage::from_gray(img)).unwrap_err();
            assert!(matches!(err, FaceError::NoFace), "{name}: {err:?}");
            assert_eq!(err.code(), "no_face");
            assert!(err.to_string().contains("couldn't find a face"));
        }
    }
}

#[test]
fn detector_is_shared_across_threads() {
    for (_, det) in detectors() {
        let bytes = Arc::new(read("dlib_voc_2008_002506.jpg"));
        let expected = detect_face(&bytes, &DecodeLimits::default(), &*det).unwrap().face_box;
        let handles: Vec<_> = (0..4)
            .map(|_| {
                let (det, bytes) = (det.clone(), bytes.clone());
                std::thread::spawn(move || {
                    (0..3)
                        .map(|_| {
                            detect_face(&bytes, &DecodeLimits::default(), &*det).unwrap().face_box
                        })
                        .collect::<Vec<_>>()
                })
            })
            .collect();
        for h in handles {
            for b in h.join().unwrap() {
                assert_eq!(b, expected);
            }
        }
    }
}

#[test]
fn text_is_not_an_image() {
    for (_, det) in detectors() {
        let err = detect_face(b"definitely not a photo", &DecodeLimits::default(), det.as_ref())
            .unwrap_err();
        assert_eq!(err.code(), "not_an_image");
        assert!(matches!(err, FaceError::Image(ImageError::NotAnImage)));
    }
}

#[test]
fn truncated_jpeg_is_corrupt() {
    let bytes = read("matplotlib_grace_hopper.jpg");
    for cut in [bytes.len() * 6 / 10, bytes.len() - 2, 300] {
        let err = decode_image(&bytes[..cut], &DecodeLimits::default()).unwrap_err();
        assert_eq!(err.code(), "corrupt_image", "cut at {cut}: {err:?}");
    }
}

fn crc32(data: &[u8]) -> u32 {
    let mut crc = 0xFFFF_FFFFu32;
    for &b in data {
        crc ^= u32::from(b);
        for _ in 0..8 {
            crc = if crc & 1 != 0 { (crc >> 1) ^ 0xEDB8_8320 } else { crc >> 1 };
        }
    }
    !crc
}

fn png_chunk(out: &mut Vec<u8>, kind: &[u8; 4], data: &[u8]) {
    out.extend_from_slice(&(data.len() as u32).to_be_bytes());
    let mut body = kind.to_vec();
    body.extend_from_slice(data);
    out.extend_from_slice(&body);
    out.extend_from_slice(&crc32(&body).to_be_bytes());
}

#[test]
fn decompression_bomb_is_refused_from_the_header() {
    // A valid PNG header claiming 100 000 × 100 000 pixels with one tiny IDAT: decoding it would
    // need 10 GB; the bound must trigger before any pixel is touched.
    let mut png = b"\x89PNG\r\n\x1a\n".to_vec();
    let mut ihdr = Vec::new();
    ihdr.extend_from_slice(&100_000u32.to_be_bytes());
    ihdr.extend_from_slice(&100_000u32.to_be_bytes());
    ihdr.extend_from_slice(&[8, 0, 0, 0, 0]);
    png_chunk(&mut png, b"IHDR", &ihdr);
    png_chunk(&mut png, b"IDAT", &[0x78, 0x9C, 0x03, 0x00, 0x00, 0x00, 0x00, 0x01]);
    png_chunk(&mut png, b"IEND", &[]);
    assert_eq!(sniff_image(&png), Some("image/png"));
    let err = decode_image(&png, &DecodeLimits::default()).unwrap_err();
    assert!(matches!(err, ImageError::TooLarge { width: 100_000, height: 100_000, .. }), "{err:?}");
    assert_eq!(err.code(), "image_too_large");
}

#[test]
fn oversized_upload_is_refused() {
    let bytes = read("matplotlib_grace_hopper.jpg");
    let limits = DecodeLimits { max_bytes: 1000, ..DecodeLimits::default() };
    assert_eq!(decode_image(&bytes, &limits).unwrap_err().code(), "image_too_large");
}

/// A grayscale JPEG with the dark square in its top-left corner, optionally tagged with an EXIF
/// orientation (APP1 inserted right after SOI).
fn marked_jpeg(w: u32, h: u32, orientation: Option<u16>) -> Vec<u8> {
    let img =
        GrayImage::from_fn(
            w,
            h,
            |x, y| {
                if x < w / 4 && y < h / 4 { Luma([10]) } else { Luma([240]) }
            },
        );
    let mut jpeg = Vec::new();
    JpegEncoder::new_with_quality(&mut jpeg, 90)
        .write_image(img.as_raw(), w, h, image::ExtendedColorType::L8)
        .unwrap();
    let Some(o) = orientation else { return jpeg };
    let mut exif = b"Exif\0\0MM\0\x2a\0\0\0\x08".to_vec();
    exif.extend_from_slice(&[0, 1]); // one IFD entry
    exif.extend_from_slice(&[0x01, 0x12, 0, 3, 0, 0, 0, 1]); // Orientation, SHORT, count 1
    exif.extend_from_slice(&o.to_be_bytes());
    exif.extend_from_slice(&[0, 0]);
    exif.extend_from_slice(&[0, 0, 0, 0]); // no next IFD
    let mut out = jpeg[..2].to_vec();
    out.extend_from_slice(&[0xFF, 0xE1]);
    out.extend_from_slice(&((exif.len() + 2) as u16).to_be_bytes());
    out.extend_from_slice(&exif);
    out.extend_from_slice(&jpeg[2..]);
    out
}

fn dark_corner(img: &GrayImage) -> (bool, bool) {
    // (is the dark square on the left, is it at the top)
    let (w, h) = img.dimensions();
    let mean = |x0: u32, y0: u32| {
        let mut s = 0u64;
        for y in y0..y0 + h / 8 {
            for x in x0..x0 + w / 8 {
                s += u64::from(img.get_pixel(x, y)[0]);
            }
        }
        s / u64::from((w / 8) * (h / 8))
    };
    let corners = [
        (mean(0, 0), (true, true)),
        (mean(w - w / 8, 0), (false, true)),
        (mean(0, h - h / 8), (true, false)),
        (mean(w - w / 8, h - h / 8), (false, false)),
    ];
    corners.iter().min_by_key(|c| c.0).unwrap().1
}

#[test]
fn exif_orientation_is_applied_full_size_and_reduced() {
    // 400×200 decodes at full size; 2800×1400 decodes at 1/4 through libjpeg scaling.
    for (w, h, factor) in [(400u32, 200u32, 1u32), (2800, 1400, 4)] {
        let plain = decode_image(&marked_jpeg(w, h, None), &DecodeLimits::default()).unwrap();
        assert_eq!(plain.gray.dimensions(), (w / factor, h / factor));
        assert_eq!(dark_corner(&plain.gray), (true, true));

        // 6 = rotate 90° clockwise to display: the top-left corner ends up top-right.
        let rot = decode_image(&marked_jpeg(w, h, Some(6)), &DecodeLimits::default()).unwrap();
        assert_eq!((rot.original_width, rot.original_height), (h, w));
        assert_eq!(rot.gray.dimensions(), (h / factor, w / factor), "{w}×{h}");
        assert_eq!(dark_corner(&rot.gray), (false, true), "{w}×{h} orientation 6");
        assert!((rot.scale - 1.0 / f64::from(factor)).abs() < 1e-9);

        // 3 = rotate 180°: dark square bottom-right.
        let r180 = decode_image(&marked_jpeg(w, h, Some(3)), &DecodeLimits::default()).unwrap();
        assert_eq!(r180.gray.dimensions(), (w / factor, h / factor));
        assert_eq!(dark_corner(&r180.gray), (false, false), "{w}×{h} orientation 3");

        // 8 = rotate 270° clockwise: top-left ends up bottom-left.
        let r270 = decode_image(&marked_jpeg(w, h, Some(8)), &DecodeLimits::default()).unwrap();
        assert_eq!(r270.gray.dimensions(), (h / factor, w / factor));
        assert_eq!(dark_corner(&r270.gray), (true, false), "{w}×{h} orientation 8");
    }
}

#[test]
fn twelve_megapixel_jpeg_decodes_reduced() {
    let (w, h) = (4000u32, 3000u32);
    let img = GrayImage::from_fn(w, h, |x, y| Luma([((x / 50 + y / 50) % 2 * 200) as u8 + 20]));
    let mut jpeg = Vec::new();
    JpegEncoder::new_with_quality(&mut jpeg, 85)
        .write_image(img.as_raw(), w, h, image::ExtendedColorType::L8)
        .unwrap();
    let d = decode_image(&jpeg, &DecodeLimits::default()).unwrap();
    assert_eq!((d.original_width, d.original_height), (w, h));
    // Longest side ≥ 640 keeps the 1/4 reduction: 1000×750 rather than 4000×3000.
    assert_eq!(d.gray.dimensions(), (1000, 750));
    assert!((d.scale - 0.25).abs() < 1e-9);
    assert_eq!(d.format, "image/jpeg");
    // The checkerboard survives the DCT scaling (it is a decode, not a blank buffer).
    assert!(d.gray.get_pixel(5, 5)[0] < 60 && d.gray.get_pixel(17, 5)[0] > 180);
}

#[test]
fn png_and_webp_decode() {
    let img = GrayImage::from_fn(64, 48, |x, _| Luma([(x * 4) as u8]));
    let mut png = Vec::new();
    image::codecs::png::PngEncoder::new(&mut png)
        .write_image(img.as_raw(), 64, 48, image::ExtendedColorType::L8)
        .unwrap();
    let d = decode_image(&png, &DecodeLimits::default()).unwrap();
    assert_eq!(d.format, "image/png");
    assert_eq!(d.gray.dimensions(), (64, 48));
    assert_eq!(d.gray.get_pixel(10, 10)[0], 40);

    let rgb = image::DynamicImage::ImageLuma8(img).to_rgb8();
    let mut webp = Vec::new();
    image::codecs::webp::WebPEncoder::new_lossless(&mut webp)
        .write_image(rgb.as_raw(), 64, 48, image::ExtendedColorType::Rgb8)
        .unwrap();
    let d = decode_image(&webp, &DecodeLimits::default()).unwrap();
    assert_eq!(d.format, "image/webp");
    assert_eq!(d.gray.dimensions(), (64, 48));
    assert!((i32::from(d.gray.get_pixel(10, 10)[0]) - 40).abs() <= 2);
}

#[test]
fn reduced_decode_maps_the_face_back_to_original_pixels() {
    // The same photo at 500×375 and upscaled to 4000×3000 (decoded at 1/4): the face box must
    // come back in original pixels, 8× the small one.
    let det = detector();
    let small_bytes = read("dlib_voc_2008_002506.jpg");
    let small = detect_face(&small_bytes, &DecodeLimits::default(), &det).unwrap();
    let img = image::load_from_memory(&small_bytes).unwrap().to_luma8();
    let big = image::imageops::resize(&img, 4000, 3000, image::imageops::FilterType::Triangle);
    let mut jpeg = Vec::new();
    JpegEncoder::new_with_quality(&mut jpeg, 90)
        .write_image(big.as_raw(), 4000, 3000, image::ExtendedColorType::L8)
        .unwrap();
    let face = detect_face(&jpeg, &DecodeLimits::default(), &det).unwrap();
    assert_eq!((face.image_width, face.image_height), (4000, 3000));
    let s = small.face_box;
    let expect = FaceBox { x: s.x * 8, y: s.y * 8, width: s.width * 8, height: s.height * 8 };
    let iou = face.face_box.iou(&expect);
    assert!(iou > 0.6, "{:?} vs {expect:?}: IoU {iou:.2}", face.face_box);
    assert!(face.crop_box.x + face.crop_box.width <= 4000);
    assert_eq!(face.crop.dimensions(), (512, 512));
    // Three people in the photo; all are counted, the largest is used.
    assert_eq!(small.faces_found, 3, "{small:?}");
}

/// Segments of a JPEG up to (not including) its first SOS: `(marker, whole segment bytes)`.
fn segments_before_scan(jpeg: &[u8]) -> Vec<(u8, Vec<u8>)> {
    let mut out = Vec::new();
    let mut p = 2;
    while jpeg[p + 1] != 0xDA {
        let len = usize::from(u16::from_be_bytes([jpeg[p + 2], jpeg[p + 3]]));
        out.push((jpeg[p + 1], jpeg[p..p + 2 + len].to_vec()));
        p += 2 + len;
    }
    out
}

/// A progressive 7000×7000 gray JPEG whose DC scan is repeated `scans` times: small on the
/// wire, one pass over the whole coefficient buffer per scan for libjpeg.
pub fn progressive_scan_bomb(scans: usize) -> Vec<u8> {
    let base = marked_jpeg(64, 64, None);
    let mut out = vec![0xFF, 0xD8];
    for (marker, mut seg) in segments_before_scan(&base) {
        if marker == 0xC0 {
            seg[1] = 0xC2;
            seg[5..7].copy_from_slice(&7000u16.to_be_bytes());
            seg[7..9].copy_from_slice(&7000u16.to_be_bytes());
        }
        out.extend_from_slice(&seg);
    }
    for _ in 0..scans {
        // SOS: one component (id 1, tables 0/0), Ss=0 Se=0 Ah=0 Al=0, then a few data bytes.
        out.extend_from_slice(&[0xFF, 0xDA, 0, 8, 1, 1, 0x00, 0, 0, 0]);
        out.extend_from_slice(&[0x00; 16]);
    }
    out.extend_from_slice(&[0xFF, 0xD9]);
    out
}

#[test]
fn a_jpeg_with_thousands_of_scans_is_refused_before_decoding() {
    let bomb = progressive_scan_bomb(3000);
    let err = decode_image(&bomb, &DecodeLimits::default()).unwrap_err();
    assert_eq!(err.code(), "corrupt_image", "{err}");
    assert!(err.to_string().contains("scans"), "{err}");
}

#[test]
fn a_jpeg_cut_in_half_with_an_end_marker_is_refused() {
    let whole = read("matplotlib_grace_hopper.jpg");
    assert!(decode_image(&whole, &DecodeLimits::default()).is_ok());
    let mut cut = whole[..whole.len() / 2].to_vec();
    cut.extend_from_slice(&[0xFF, 0xD9]);
    let err = decode_image(&cut, &DecodeLimits::default()).unwrap_err();
    assert_eq!(err.code(), "corrupt_image", "{err}");
    // And a progressive file that lost its later scans.
    let mut prog = progressive_scan_bomb(1);
    prog.truncate(prog.len() - 2);
    prog.extend_from_slice(&[0xFF, 0xD9]);
    assert_eq!(decode_image(&prog, &DecodeLimits::default()).unwrap_err().code(), "corrupt_image");
}

#[test]
fn every_fixture_photo_walks_whole() {
    for name in [
        "matplotlib_grace_hopper.jpg",
        "skimage_astronaut_eileen_collins.jpg",
        "dlib_voc_2008_001009.jpg",
        "dlib_voc_2008_001322.jpg",
        "dlib_voc_2008_002506.jpg",
        "dlib_voc_2008_004176.jpg",
        "dlib_voc_2009_004587.jpg",
    ] {
        let info = portrait_service::pipeline::jpeg::walk(&read(name), 32, u64::MAX)
            .unwrap_or_else(|e| panic!("{name}: {e}"));
        assert!(info.width > 0 && info.scans >= 1, "{name}");
    }
}

/// Prints what refusing a hostile JPEG costs (numbers for docs/benchmarks.md; no assertion on
/// time): `cargo test -p portrait-service --test it hostile_jpeg_cost -- --ignored --nocapture`.
#[test]
#[ignore]
fn hostile_jpeg_cost() {
    use opencv::core::Vector;
    // ~15 MB: 3000 scans of 5 KB each.
    let mut bomb = progressive_scan_bomb(0);
    bomb.truncate(bomb.len() - 2);
    for _ in 0..3000 {
        bomb.extend_from_slice(&[0xFF, 0xDA, 0, 8, 1, 1, 0x00, 0, 0, 0]);
        bomb.extend_from_slice(&[0x00; 5000]);
    }
    bomb.extend_from_slice(&[0xFF, 0xD9]);
    let t = std::time::Instant::now();
    let err = decode_image(&bomb, &DecodeLimits::default()).unwrap_err();
    eprintln!("refused {} bytes in {:?}: {err}", bomb.len(), t.elapsed());
    // What the decoder alone costs on 100 of those scans (the old path handed all to it).
    let small = progressive_scan_bomb(100);
    let t = std::time::Instant::now();
    let _ = opencv::imgcodecs::imdecode(
        &Vector::<u8>::from_slice(&small),
        opencv::imgcodecs::IMREAD_REDUCED_GRAYSCALE_8,
    );
    eprintln!("libjpeg on 100 scans of 7000×7000: {:?}", t.elapsed());
}
