//! Stroke extraction against synthetic sketches whose true centreline is known.

use portrait_service::pipeline::Polyline;
use portrait_service::pipeline::strokes::geom::{is_closed, length};
use portrait_service::pipeline::strokes::synth::{
    SynthSketch, arc, circle, portrait_like, separate_curves,
};
use portrait_service::pipeline::strokes::{StrokeConfig, StrokeMode, extract_strokes};

fn total(strokes: &[Polyline]) -> f64 {
    strokes.iter().map(|s| length(s)).sum()
}

fn centre(sk: &SynthSketch) -> Vec<Polyline> {
    extract_strokes(&sk.image(), &StrokeConfig::default())
}

fn contour(sk: &SynthSketch) -> Vec<Polyline> {
    let cfg = StrokeConfig { mode: StrokeMode::Contour, ..StrokeConfig::default() };
    extract_strokes(&sk.image(), &cfg)
}

fn assert_close(got: f64, want: f64, rel: f64, what: &str) {
    assert!(
        (got - want).abs() <= rel * want,
        "{what}: got {got:.1}, want {want:.1} ± {:.0}%",
        rel * 100.0
    );
}

#[test]
fn a_thick_straight_line_is_one_stroke_of_the_right_length() {
    for width in [2.0, 3.0, 5.0, 8.0] {
        for aa in [false, true] {
            for (a, b) in [
                ([20.0, 50.0], [280.0, 50.0]),
                ([30.0, 20.0], [260.0, 190.0]),
                ([40.0, 180.0], [90.0, 10.0]),
            ] {
                let mut sk = SynthSketch::new(300, 200);
                sk.polyline(&[a, b], width, aa);
                let s = centre(&sk);
                assert_eq!(s.len(), 1, "width {width} aa {aa} {a:?}->{b:?}: {s:?}");
                assert!(!is_closed(&s[0]));
                assert_close(total(&s), sk.true_length, 0.03, "line length");
                // The stroke runs along the middle: both ends near the true ends.
                let (p, q) = (s[0][0], s[0][s[0].len() - 1]);
                let near = |x: [f64; 2], y: [f64; 2]| {
                    ((x[0] - y[0]).powi(2) + (x[1] - y[1]).powi(2)).sqrt() < width + 1.0
                };
                assert!(
                    (near(p, a) && near(q, b)) || (near(p, b) && near(q, a)),
                    "ends {p:?} {q:?} for {a:?} {b:?} width {width}"
                );
            }
        }
    }
}

#[test]
fn a_circle_is_one_closed_stroke() {
    for width in [2.0, 4.0, 7.0] {
        for aa in [false, true] {
            let mut sk = SynthSketch::new(200, 200);
            sk.polyline(&circle([100.0, 100.0], 60.0), width, aa);
            let s = centre(&sk);
            assert_eq!(s.len(), 1, "width {width} aa {aa}");
            assert!(is_closed(&s[0]), "not closed: width {width} aa {aa}");
            assert_close(total(&s), sk.true_length, 0.03, "circle length");
        }
    }
}

#[test]
fn arcs_and_bends_are_single_strokes() {
    let mut sk = SynthSketch::new(400, 300);
    sk.polyline(&arc([120.0, 150.0], 80.0, 0.3, 2.8), 4.0, true);
    sk.polyline(&[[250.0, 40.0], [330.0, 150.0], [250.0, 260.0]], 5.0, true);
    let s = centre(&sk);
    assert_eq!(s.len(), 2, "{:?}", s.iter().map(|p| length(p)).collect::<Vec<_>>());
    assert_close(total(&s), sk.true_length, 0.03, "arc + chevron length");
}

#[test]
fn crossing_lines_pass_straight_through_the_junction() {
    for width in [3.0, 6.0] {
        let mut sk = SynthSketch::new(300, 300);
        sk.polyline(&[[30.0, 150.0], [270.0, 150.0]], width, true);
        sk.polyline(&[[150.0, 30.0], [150.0, 270.0]], width, true);
        let s = centre(&sk);
        assert_eq!(s.len(), 2, "width {width}: {s:?}");
        for p in &s {
            let (a, b) = (p[0], p[p.len() - 1]);
            let straight = ((a[0] - b[0]).powi(2) + (a[1] - b[1]).powi(2)).sqrt();
            assert!(straight > 220.0, "a stroke turned at the crossing: {p:?}");
        }
        assert_close(total(&s), sk.true_length, 0.03, "cross length");
    }
}

#[test]
fn a_t_junction_keeps_the_bar_whole() {
    let mut sk = SynthSketch::new(300, 300);
    sk.polyline(&[[30.0, 80.0], [270.0, 80.0]], 4.0, true);
    sk.polyline(&[[150.0, 80.0], [150.0, 270.0]], 4.0, true);
    let s = centre(&sk);
    assert_eq!(s.len(), 2, "{s:?}");
    assert!(s.iter().any(|p| length(p) > 230.0));
    assert_close(total(&s), sk.true_length, 0.03, "T length");
}

#[test]
fn small_gaps_are_bridged_and_specks_dropped() {
    let mut sk = SynthSketch::new(300, 100);
    sk.polyline(&[[20.0, 50.0], [140.0, 50.0]], 3.0, true);
    sk.polyline(&[[143.0, 50.0], [280.0, 50.0]], 3.0, true);
    let specks_before = sk.true_length;
    sk.polyline(&[[60.0, 85.0], [60.5, 85.0]], 2.0, false);
    let s = centre(&sk);
    assert_eq!(s.len(), 1, "{s:?}");
    assert_close(total(&s), specks_before + 3.0, 0.03, "bridged length");
}

#[test]
fn contour_mode_draws_every_line_twice() {
    // Why centreline exists: outline tracing goes round each line, ≈ 2× the pen-down
    // length (plus the caps) and two strokes where the sketch has one.
    let mut sk = SynthSketch::new(400, 300);
    sk.polyline(&[[20.0, 50.0], [380.0, 60.0]], 5.0, true);
    sk.polyline(&arc([200.0, 200.0], 70.0, 0.2, 3.0), 5.0, true);
    let c = contour(&sk);
    let ratio = total(&c) / sk.true_length;
    assert!((1.8..2.3).contains(&ratio), "contour / true = {ratio}");
    assert!(c.iter().all(|p| is_closed(p)));
    let centre_ratio = total(&centre(&sk)) / sk.true_length;
    assert!((0.97..1.03).contains(&centre_ratio), "centre / true = {centre_ratio}");
}

#[test]
fn many_random_curves_keep_their_length_and_count() {
    for (width, seed) in [(2.0, 1), (3.0, 2), (5.0, 3), (8.0, 4)] {
        let (img, truth) = separate_curves(768, 96, width, seed);
        let s = extract_strokes(&img, &StrokeConfig::default());
        let ratio = total(&s) / truth;
        assert!((0.97..1.03).contains(&ratio), "width {width}: centre / true = {ratio}");
        // A wandering curve may cross itself (a junction splits it); never worse than that.
        assert!(s.len() >= 60 && s.len() <= 64 + 64 / 4, "width {width}: {} strokes", s.len());
    }
}

#[test]
fn a_dense_portrait_like_sketch_keeps_its_length() {
    let (img, truth) = portrait_like(1024, 11);
    let s = extract_strokes(&img, &StrokeConfig::default());
    let ratio = total(&s) / truth;
    // Overlapping curves share ink, so the skeleton can only be shorter there.
    assert!((0.85..1.03).contains(&ratio), "centre / true = {ratio}");
    let c = extract_strokes(
        &img,
        &StrokeConfig { mode: StrokeMode::Contour, ..StrokeConfig::default() },
    );
    assert!(total(&c) > 1.6 * total(&s));
}

#[test]
fn blank_and_empty_sketches_give_no_strokes() {
    let white = image::GrayImage::from_pixel(64, 64, image::Luma([255]));
    assert!(extract_strokes(&white, &StrokeConfig::default()).is_empty());
    let empty = image::GrayImage::new(0, 0);
    assert!(extract_strokes(&empty, &StrokeConfig::default()).is_empty());
}

#[test]
fn extraction_is_deterministic() {
    let (img, _) = portrait_like(256, 3);
    let a = extract_strokes(&img, &StrokeConfig::default());
    let b = extract_strokes(&img, &StrokeConfig::default());
    assert_eq!(a, b);
}

#[test]
#[ignore = "writes /tmp/portrait_like.png for eyeballing"]
fn dump_portrait_like() {
    let (img, truth) = portrait_like(1024, 1);
    img.save("/tmp/portrait_like.png").unwrap();
    let s = extract_strokes(&img, &StrokeConfig::default());
    eprintln!("strokes {} len {} truth {}", s.len(), total(&s), truth);
}
