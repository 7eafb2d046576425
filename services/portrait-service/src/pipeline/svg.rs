//! SVG preview of a canvas plan in millimetres: the strokes in one layer, the pen-up
//! moves (home → first stroke → … ) dashed in another, so a person can check both.

use painter_proto::plan::CanvasPlan;
use std::fmt::Write;

/// Short decimal: 3 places (µm) without trailing zeros.
fn num(v: f64) -> String {
    let s = format!("{v:.3}");
    let s = s.trim_end_matches('0').trim_end_matches('.');
    if s == "-0" { "0".into() } else { s.into() }
}

pub fn plan_svg(plan: &CanvasPlan) -> String {
    let (w, h) = (plan.canvas.width_mm, plan.canvas.height_mm);
    let mut s =
        String::with_capacity(64 + plan.strokes.iter().map(|p| p.len() * 16).sum::<usize>());
    let _ = writeln!(s, r#"<?xml version="1.0" encoding="UTF-8"?>"#);
    let _ = writeln!(
        s,
        r#"<svg xmlns="http://www.w3.org/2000/svg" width="{w}mm" height="{h}mm" viewBox="0 0 {w} {h}">"#,
        w = num(w),
        h = num(h)
    );
    let _ = writeln!(
        s,
        r#"<rect id="paper" x="0" y="0" width="{}" height="{}" fill="white"/>"#,
        num(w),
        num(h)
    );
    let _ = writeln!(
        s,
        r#"<g id="strokes" fill="none" stroke="black" stroke-width="0.5" stroke-linecap="round" stroke-linejoin="round">"#
    );
    for p in &plan.strokes {
        s.push_str(r#"<polyline points=""#);
        for (k, q) in p.iter().enumerate() {
            if k > 0 {
                s.push(' ');
            }
            let _ = write!(s, "{},{}", num(q[0]), num(q[1]));
        }
        s.push_str("\"/>\n");
    }
    s.push_str("</g>\n");
    let _ = writeln!(
        s,
        r##"<g id="pen-up" fill="none" stroke="#d33" stroke-width="0.25" stroke-dasharray="1.5 1">"##
    );
    let mut at = plan.home_mm;
    for p in plan.strokes.iter().filter(|p| !p.is_empty()) {
        let _ = writeln!(
            s,
            r#"<line x1="{}" y1="{}" x2="{}" y2="{}"/>"#,
            num(at[0]),
            num(at[1]),
            num(p[0][0]),
            num(p[0][1])
        );
        at = p[p.len() - 1];
    }
    s.push_str("</g>\n");
    let _ = writeln!(
        s,
        r##"<circle id="home" cx="{}" cy="{}" r="1.5" fill="#d33"/>"##,
        num(plan.home_mm[0]),
        num(plan.home_mm[1])
    );
    s.push_str("</svg>\n");
    s
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn numbers_are_short() {
        assert_eq!(num(1.0), "1");
        assert_eq!(num(1.23456), "1.235");
        assert_eq!(num(-0.0001), "0");
        assert_eq!(num(210.5), "210.5");
    }
}
