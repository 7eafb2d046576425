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

/// The upload endpoint over multipart bodies built from a model (parts, names, headers,
/// boundaries, request content types), then damaged: whatever arrives, the answer is JSON, a
/// 2xx job or an error whose code is one of [`ErrorCode`] with the status that code carries,
/// never a 5xx and never a panic. One app serves every case (as one service serves many
/// visitors), so a case that broke shared state would fail the ones after it.
mod multipart {
    use axum::body::Body;
    use http::{Request, StatusCode, header};
    use portrait_service::config::{Config, SketchBackendChoice};
    use portrait_service::stages::real_stages;
    use portrait_service::store::Store;
    use portrait_service::{App, ErrorCode};
    use proptest::prelude::*;
    use proptest::test_runner::{Config as RunnerConfig, TestCaseError, TestRunner};

    use super::face_jpeg;

    #[derive(Debug, Clone)]
    enum Data {
        Face,
        Bytes(Vec<u8>),
    }

    #[derive(Debug, Clone)]
    struct Part {
        /// `None`: no `name` parameter at all.
        name: Option<&'static str>,
        filename: Option<&'static str>,
        content_type: Option<&'static str>,
        /// Bytes of one extra part header (0: none): big ones probe the part-header limit.
        pad_header: usize,
        data: Data,
    }

    #[derive(Debug, Clone)]
    enum RequestType {
        Right,
        Quoted,
        Uppercase,
        OtherBoundary,
        NoBoundary,
        EmptyBoundary,
        Mixed,
        NotMultipart(&'static str),
        Missing,
    }

    #[derive(Debug, Clone)]
    struct Upload {
        boundary: String,
        request_type: RequestType,
        parts: Vec<Part>,
        /// Whether the closing `--boundary--` is written.
        closed: bool,
        /// Line ends of the envelope: `\r\n` (right) or a bare `\n`.
        crlf: bool,
        /// Bytes overwritten, then where the body is cut (`None`: whole).
        damage: Vec<(prop::sample::Index, u8)>,
        cut: Option<prop::sample::Index>,
    }

    fn part(image_first: bool) -> impl Strategy<Value = Part> {
        let name = prop::sample::select(vec![
            Some("image"),
            Some("image"),
            Some("photo"),
            Some(""),
            Some("imäge"),
            None,
        ]);
        let filename =
            prop::sample::select(vec![None, Some("me.jpg"), Some("../../etc/passwd"), Some("")]);
        let ct = prop::sample::select(vec![
            None,
            Some("image/jpeg"),
            Some("application/octet-stream"),
            Some("text/plain"),
            Some("multipart/mixed; boundary=x"),
        ]);
        let pad = prop_oneof![4 => Just(0usize), 1 => 1usize..512, 1 => 8_000usize..40_000];
        let data = prop_oneof![
            2 => Just(Data::Face),
            3 => prop::collection::vec(any::<u8>(), 0..2048).prop_map(Data::Bytes),
        ];
        (name, filename, ct, pad, data).prop_map(
            move |(name, filename, content_type, pad_header, data)| {
                let name = if image_first { Some("image") } else { name };
                Part { name, filename, content_type, pad_header, data }
            },
        )
    }

    fn boundary() -> impl Strategy<Value = String> {
        prop_oneof![
            "[A-Za-z0-9'()+_,./:=?-]{1,70}",
            Just("----WebKitFormBoundary7MA4YWxkTrZu0gW".to_string()),
            // Not allowed by RFC 2046, sent anyway.
            "[ -~]{1,90}",
        ]
    }

    fn damaged_upload() -> impl Strategy<Value = Upload> {
        let request_type = prop_oneof![
            6 => Just(RequestType::Right),
            1 => Just(RequestType::Quoted),
            1 => Just(RequestType::Uppercase),
            1 => Just(RequestType::OtherBoundary),
            1 => Just(RequestType::NoBoundary),
            1 => Just(RequestType::EmptyBoundary),
            1 => Just(RequestType::Mixed),
            1 => prop::sample::select(vec!["text/plain", "application/json", "image/jpeg"]).prop_map(RequestType::NotMultipart),
            1 => Just(RequestType::Missing),
        ];
        (
            boundary(),
            request_type,
            prop::collection::vec(part(false), 0..4),
            any::<bool>(),
            prop::bool::weighted(0.8),
            prop::collection::vec((any::<prop::sample::Index>(), any::<u8>()), 0..4),
            prop::option::weighted(0.4, any::<prop::sample::Index>()),
        )
            .prop_map(|(boundary, request_type, parts, closed, crlf, damage, cut)| {
                Upload { boundary, request_type, parts, closed, crlf, damage, cut }
            })
    }

    /// Right envelope, the photo in the first field named `image`, other fields around it.
    fn good_upload() -> impl Strategy<Value = Upload> {
        (
            "[A-Za-z0-9_-]{1,70}",
            prop::sample::select(vec![
                RequestType::Right,
                RequestType::Quoted,
                RequestType::Uppercase,
            ]),
            prop::collection::vec(
                part(false)
                    .prop_filter("not an image field", |p| p.name != Some("image"))
                    .prop_map(|p| Part { pad_header: p.pad_header.min(512), ..p }),
                0..3,
            ),
            part(true).prop_map(|p| Part {
                data: Data::Face,
                pad_header: p.pad_header.min(512),
                ..p
            }),
            prop::collection::vec(part(false), 0..2),
        )
            .prop_map(|(boundary, request_type, before, image, after)| {
                let mut parts = before;
                parts.push(image);
                parts.extend(after);
                Upload {
                    boundary,
                    request_type,
                    parts,
                    closed: true,
                    crlf: true,
                    damage: vec![],
                    cut: None,
                }
            })
    }

    fn render(u: &Upload, face: &[u8]) -> (Option<String>, Vec<u8>) {
        let nl: &[u8] = if u.crlf { b"\r\n" } else { b"\n" };
        let b = u.boundary.as_bytes();
        let mut body = Vec::new();
        for p in &u.parts {
            body.extend_from_slice(b"--");
            body.extend_from_slice(b);
            body.extend_from_slice(nl);
            body.extend_from_slice(b"Content-Disposition: form-data");
            if let Some(n) = p.name {
                body.extend_from_slice(format!("; name=\"{n}\"").as_bytes());
            }
            if let Some(f) = p.filename {
                body.extend_from_slice(format!("; filename=\"{f}\"").as_bytes());
            }
            body.extend_from_slice(nl);
            if let Some(ct) = p.content_type {
                body.extend_from_slice(format!("Content-Type: {ct}").as_bytes());
                body.extend_from_slice(nl);
            }
            if p.pad_header > 0 {
                body.extend_from_slice(b"X-Pad: ");
                body.extend(std::iter::repeat_n(b'a', p.pad_header));
                body.extend_from_slice(nl);
            }
            body.extend_from_slice(nl);
            match &p.data {
                Data::Face => body.extend_from_slice(face),
                Data::Bytes(d) => body.extend_from_slice(d),
            }
            body.extend_from_slice(nl);
        }
        if u.closed {
            body.extend_from_slice(b"--");
            body.extend_from_slice(b);
            body.extend_from_slice(b"--");
            body.extend_from_slice(nl);
        }
        if !body.is_empty() {
            for (at, v) in &u.damage {
                let i = at.index(body.len());
                body[i] = *v;
            }
            if let Some(cut) = &u.cut {
                body.truncate(cut.index(body.len()));
            }
        }
        let bd = &u.boundary;
        let ct = match &u.request_type {
            RequestType::Right => Some(format!("multipart/form-data; boundary={bd}")),
            RequestType::Quoted => Some(format!("multipart/form-data; boundary=\"{bd}\"")),
            RequestType::Uppercase => Some(format!("Multipart/Form-Data; boundary={bd}")),
            RequestType::OtherBoundary => Some(format!("multipart/form-data; boundary=x{bd}")),
            RequestType::NoBoundary => Some("multipart/form-data".into()),
            RequestType::EmptyBoundary => Some("multipart/form-data; boundary=".into()),
            RequestType::Mixed => Some(format!("multipart/mixed; boundary={bd}")),
            RequestType::NotMultipart(t) => Some((*t).into()),
            RequestType::Missing => None,
        };
        (ct, body)
    }

    struct Harness {
        rt: tokio::runtime::Runtime,
        app: App,
        face: Vec<u8>,
        _dir: tempfile::TempDir,
    }

    fn harness() -> Harness {
        let rt = tokio::runtime::Builder::new_multi_thread()
            .worker_threads(2)
            .enable_all()
            .build()
            .unwrap();
        let dir = tempfile::tempdir().unwrap();
        let cfg = Config {
            database: format!("sqlite://{}", dir.path().join("mp.db").display()),
            sketch_backend: SketchBackendChoice::Local,
            upload_rate_per_min: 0,
            ..Config::default()
        };
        let app = rt.block_on(async {
            let store = Store::open(&cfg.database).await.unwrap();
            let stages = real_stages(&cfg).unwrap();
            App::new(cfg, store, stages)
        });
        Harness { rt, app, face: face_jpeg(), _dir: dir }
    }

    /// Sends `u`; the status and the JSON body, after checking the answer's shape.
    fn post(h: &Harness, u: &Upload) -> Result<(StatusCode, serde_json::Value), TestCaseError> {
        let (ct, body) = render(u, &h.face);
        let mut req = Request::post("/v1/jobs");
        if let Some(ct) = &ct {
            // A boundary with bytes a header cannot carry is refused by the client library;
            // such a request never reaches a server, so there is nothing to test.
            if http::HeaderValue::from_str(ct).is_err() {
                return Err(TestCaseError::reject("content type not a header value"));
            }
            req = req.header(header::CONTENT_TYPE, ct);
        }
        let req = req.body(Body::from(body)).unwrap();
        let (status, _, bytes) = h.rt.block_on(crate::support::send(&h.app, req));
        let v: serde_json::Value = serde_json::from_slice(&bytes).map_err(|_| {
            TestCaseError::fail(format!("{status}: not JSON: {}", String::from_utf8_lossy(&bytes)))
        })?;
        prop_assert!(!status.is_server_error(), "{status}: {v}");
        if status.is_success() {
            prop_assert!(v["id"].is_string() && v["state"].is_string(), "{status}: {v}");
        } else {
            let code = v["error"]["code"].as_str().unwrap_or_default();
            let known = ErrorCode::ALL.iter().find(|c| c.as_str() == code);
            prop_assert!(known.is_some(), "{status}: unknown code in {v}");
            prop_assert_eq!(known.unwrap().http_status(), status.as_u16(), "{}", v);
            prop_assert!(v["error"]["message"].is_string(), "{}", v);
        }
        Ok((status, v))
    }

    #[test]
    fn damaged_multipart_bodies_get_a_json_answer_never_a_5xx() {
        let h = harness();
        let mut runner = TestRunner::new(RunnerConfig { cases: 96, ..RunnerConfig::default() });
        runner.run(&damaged_upload(), |u| post(&h, &u).map(|_| ())).unwrap();
    }

    #[test]
    fn a_well_formed_multipart_upload_is_accepted() {
        let h = harness();
        let mut runner = TestRunner::new(RunnerConfig { cases: 16, ..RunnerConfig::default() });
        runner
            .run(&good_upload(), |u| {
                let (status, v) = post(&h, &u)?;
                prop_assert_eq!(status, StatusCode::ACCEPTED, "{}", v);
                Ok(())
            })
            .unwrap();
    }
}
