//! The calibration test pattern: what an operator draws on a fresh sheet before the first
//! visitor, to see on paper that the board is where the arm thinks it is. A frame 10 mm inside
//! the canvas edge (each side drawn on its own, so a corner that does not close shows the
//! board's skew), a cross at the centre, a circle (a squashed one means the canvas map is not
//! square) and a 100 mm scale bar with a tick every 10 mm to check with a ruler.

use super::Polyline;

/// Inset of the frame from the canvas edge (mm).
pub const FRAME_INSET_MM: f64 = 10.0;
/// Length of the scale bar (mm), when the canvas is wide enough for it.
pub const SCALE_BAR_MM: f64 = 100.0;

/// The pattern's strokes on a `width_mm` × `height_mm` canvas, in drawing order. Empty when
/// the canvas is too small for a frame.
pub fn test_pattern(width_mm: f64, height_mm: f64) -> Vec<Polyline> {
    let (w, h, m) = (width_mm, height_mm, FRAME_INSET_MM);
    if !(w.is_finite() && h.is_finite()) || w <= 3.0 * m || h <= 3.0 * m {
        return Vec::new();
    }
    let mut out: Vec<Polyline> = vec![
        vec![[m, m], [w - m, m]],
        vec![[w - m, m], [w - m, h - m]],
        vec![[w - m, h - m], [m, h - m]],
        vec![[m, h - m], [m, m]],
    ];
    let (cx, cy) = (w / 2.0, h / 2.0);
    let r = ((w.min(h) - 2.0 * m) / 4.0).max(1.0);
    out.push(vec![[cx - r / 2.0, cy], [cx + r / 2.0, cy]]);
    out.push(vec![[cx, cy - r / 2.0], [cx, cy + r / 2.0]]);
    // One point every 2 degrees: well within the drawing's fidelity at these radii.
    out.push(
        (0..=180)
            .map(|k| {
                let a = std::f64::consts::TAU * k as f64 / 180.0;
                [cx + r * a.cos(), cy + r * a.sin()]
            })
            .collect(),
    );
    let bar = SCALE_BAR_MM.min(w - 4.0 * m);
    let (x0, y) = (cx - bar / 2.0, h - 2.0 * m);
    if y - m > cy + r {
        out.push(vec![[x0, y], [x0 + bar, y]]);
        let ticks = (bar / 10.0).floor() as usize;
        for k in 0..=ticks {
            let x = x0 + 10.0 * k as f64;
            let len = if k % 5 == 0 { 4.0 } else { 2.0 };
            out.push(vec![[x, y], [x, y - len]]);
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_pattern_stays_inside_the_canvas_and_measures_what_it_says() {
        for (w, h) in [(210.0, 297.0), (297.0, 210.0), (148.0, 105.0), (60.0, 60.0)] {
            let p = test_pattern(w, h);
            assert!(p.len() >= 7, "{w}×{h}: {} strokes", p.len());
            for s in &p {
                assert!(s.len() >= 2);
                for [x, y] in s {
                    assert!((0.0..=w).contains(x) && (0.0..=h).contains(y), "{w}×{h}: {x},{y}");
                }
            }
            // The frame's top side is the canvas width less twice the inset.
            let top = &p[0];
            assert!((top[1][0] - top[0][0] - (w - 2.0 * FRAME_INSET_MM)).abs() < 1e-9);
        }
        // On A4 the scale bar is 100 mm with 11 ticks.
        let a4 = test_pattern(210.0, 297.0);
        let bar = &a4[7];
        assert!((bar[1][0] - bar[0][0] - 100.0).abs() < 1e-9);
        assert_eq!(a4.len(), 8 + 11);
        assert!(test_pattern(20.0, 200.0).is_empty());
        assert!(test_pattern(f64::NAN, 200.0).is_empty());
    }
}
