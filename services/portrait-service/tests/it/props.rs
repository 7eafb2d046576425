//! Property tests, bounded in cases so `make test` stays quick: the image decoder front never
//! panics and never exceeds its limits whatever the bytes, and the canvas fit always lands the
//! whole sketch inside the margins of any valid canvas.

use painter_proto::plan::SketchFrame;
use portrait_service::pipeline::canvas::{CanvasConfig, fit, to_mm};
use portrait_service::pipeline::decode::{DecodeLimits, decode_image, sniff_image};
use portrait_service::pipeline::jpeg::walk;
use proptest::prelude::*;

use crate::support::fixture;

fn face_jpeg() -> Vec<u8> {
    std::fs::read(fixture("matplotlib_grace_hopper.jpg")).expect("fixture")
}

/// A decode either refuses with a typed error or yields an image inside the limits.
fn check_decode(bytes: &[u8]) {
    let limits = DecodeLimits::default();
    let _ = sniff_image(bytes);
    let _ = walk(bytes, limits.max_scans, limits.max_pixels);
    if let Ok(img) = decode_image(bytes, &limits) {
        let (w, h) = (img.gray.width(), img.gray.height());
        assert!(w > 0 && h > 0, "an accepted image has pixels");
        assert!(u64::from(w) * u64::from(h) <= limits.max_pixels, "{w}×{h} over the pixel limit");
    }
}

proptest! {
    #![proptest_config(ProptestConfig { cases: 64, ..ProptestConfig::default() })]

    #[test]
    fn random_bytes_never_panic_the_decoder_front(
        head in prop::sample::select(vec![
            &b"\xFF\xD8\xFF"[..], &b"\x89PNG\r\n\x1a\n"[..], &b"RIFF\0\0\0\0WEBP"[..], &b""[..],
        ]),
        tail in prop::collection::vec(any::<u8>(), 0..4096),
    ) {
        let mut bytes = head.to_vec();
        bytes.extend_from_slice(&tail);
        check_decode(&bytes);
    }

    #[test]
    fn a_damaged_real_jpeg_is_decoded_or_refused_never_a_panic(
        cuts in prop::collection::vec((any::<prop::sample::Index>(), any::<u8>()), 1..16),
        keep in any::<prop::sample::Index>(),
    ) {
        let mut bytes = face_jpeg();
        for (at, v) in cuts {
            let i = at.index(bytes.len());
            bytes[i] = v;
        }
        let keep = keep.index(bytes.len()).max(2);
        bytes.truncate(keep);
        check_decode(&bytes);
    }

    #[test]
    fn the_fit_keeps_every_point_inside_the_margins(
        w in 1u32..5000, h in 1u32..5000,
        width_mm in 20.0f64..2000.0, height_mm in 20.0f64..2000.0,
        margin_frac in 0.0f64..0.49,
        pts in prop::collection::vec((0.0f64..1.0, 0.0f64..1.0), 1..64),
    ) {
        let margin_mm = margin_frac * width_mm.min(height_mm);
        let cfg = CanvasConfig { width_mm, height_mm, margin_mm, ..CanvasConfig::default() };
        prop_assume!(cfg.validate().is_ok());
        let frame: SketchFrame = fit(w, h, &cfg);
        prop_assert!(frame.mm_per_px > 0.0 && frame.mm_per_px.is_finite());
        let stroke: Vec<[f64; 2]> =
            pts.iter().map(|&(x, y)| [x * f64::from(w), y * f64::from(h)]).collect();
        let eps = 1e-9 * width_mm.max(height_mm);
        for p in &to_mm(&frame, &[stroke])[0] {
            prop_assert!(p[0] >= margin_mm - eps && p[0] <= width_mm - margin_mm + eps, "x {}", p[0]);
            prop_assert!(p[1] >= margin_mm - eps && p[1] <= height_mm - margin_mm + eps, "y {}", p[1]);
        }
    }
}
