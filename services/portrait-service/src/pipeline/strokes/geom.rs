//! Polyline helpers shared by the stroke extractors: length, smoothing, Ramer–Douglas–Peucker.

use crate::pipeline::{Point, Polyline};

#[inline]
pub fn dist(a: Point, b: Point) -> f64 {
    ((a[0] - b[0]).powi(2) + (a[1] - b[1]).powi(2)).sqrt()
}

pub fn length(p: &[Point]) -> f64 {
    p.windows(2).map(|w| dist(w[0], w[1])).sum()
}

/// First == last (and more than one point).
pub fn is_closed(p: &[Point]) -> bool {
    p.len() > 2 && p[0] == p[p.len() - 1]
}

/// Binomial [1 2 1]/4 smoothing, `passes` times. It removes the pixel staircase (which
/// overstates length by up to 8 %) and gives sub-pixel centrelines. Open ends stay put so
/// strokes that meet at a junction still meet; closed loops wrap around.
pub fn smooth(p: &mut Polyline, passes: usize) {
    let n = p.len();
    if n < 3 {
        return;
    }
    let closed = is_closed(p);
    let mut tmp = p.clone();
    for _ in 0..passes {
        if closed {
            // Indices 0..n-1 are distinct; n-1 duplicates 0.
            let m = n - 1;
            for i in 0..m {
                let a = p[(i + m - 1) % m];
                let b = p[i];
                let c = p[(i + 1) % m];
                tmp[i] = [0.25 * (a[0] + 2.0 * b[0] + c[0]), 0.25 * (a[1] + 2.0 * b[1] + c[1])];
            }
            tmp[m] = tmp[0];
        } else {
            for i in 1..n - 1 {
                let (a, b, c) = (p[i - 1], p[i], p[i + 1]);
                tmp[i] = [0.25 * (a[0] + 2.0 * b[0] + c[0]), 0.25 * (a[1] + 2.0 * b[1] + c[1])];
            }
        }
        std::mem::swap(p, &mut tmp);
        if !closed {
            tmp[0] = p[0];
            tmp[n - 1] = p[n - 1];
        }
    }
}

fn seg_dist2(p: Point, a: Point, b: Point) -> f64 {
    let (dx, dy) = (b[0] - a[0], b[1] - a[1]);
    let l2 = dx * dx + dy * dy;
    let t = if l2 > 0.0 {
        (((p[0] - a[0]) * dx + (p[1] - a[1]) * dy) / l2).clamp(0.0, 1.0)
    } else {
        0.0
    };
    let (qx, qy) = (a[0] + t * dx - p[0], a[1] + t * dy - p[1]);
    qx * qx + qy * qy
}

fn rdp_open(p: &[Point], eps: f64, out: &mut Polyline) {
    let n = p.len();
    if n <= 2 {
        out.extend_from_slice(p);
        return;
    }
    let eps2 = eps * eps;
    let mut keep = vec![false; n];
    keep[0] = true;
    keep[n - 1] = true;
    let mut stack = vec![(0usize, n - 1)];
    while let Some((a, b)) = stack.pop() {
        let mut best = (0.0, 0usize);
        for i in a + 1..b {
            let d = seg_dist2(p[i], p[a], p[b]);
            if d > best.0 {
                best = (d, i);
            }
        }
        if best.0 > eps2 {
            keep[best.1] = true;
            stack.push((a, best.1));
            stack.push((best.1, b));
        }
    }
    out.extend(p.iter().zip(&keep).filter(|(_, k)| **k).map(|(q, _)| *q));
}

/// Ramer–Douglas–Peucker. A closed loop is split at its first point and the vertex
/// farthest from it, so the result stays closed and symmetric.
pub fn rdp(p: &[Point], eps: f64) -> Polyline {
    let mut out = Vec::with_capacity(p.len() / 4 + 2);
    if is_closed(p) {
        let far = (1..p.len() - 1)
            .max_by(|&i, &j| dist(p[0], p[i]).total_cmp(&dist(p[0], p[j])))
            .unwrap_or(1);
        rdp_open(&p[..=far], eps, &mut out);
        out.pop();
        rdp_open(&p[far..], eps, &mut out);
    } else {
        rdp_open(p, eps, &mut out);
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn rdp_keeps_corners_and_drops_collinear_points() {
        let p: Polyline =
            (0..=10).map(|i| [i as f64, 0.0]).chain((1..=10).map(|i| [10.0, i as f64])).collect();
        assert_eq!(rdp(&p, 0.5), vec![[0.0, 0.0], [10.0, 0.0], [10.0, 10.0]]);
    }

    #[test]
    fn rdp_keeps_a_square_closed() {
        let sq = vec![[0.0, 0.0], [5.0, 0.0], [10.0, 0.0], [10.0, 10.0], [0.0, 10.0], [0.0, 0.0]];
        let r = rdp(&sq, 0.5);
        assert!(is_closed(&r));
        assert_eq!(r.len(), 5);
        assert!((length(&r) - 40.0).abs() < 1e-9);
    }

    #[test]
    fn smoothing_fixes_open_ends_and_keeps_loops_closed() {
        let mut p = vec![[0.0, 0.0], [1.0, 1.0], [2.0, 0.0], [3.0, 1.0]];
        smooth(&mut p, 3);
        assert_eq!(p[0], [0.0, 0.0]);
        assert_eq!(p[3], [3.0, 1.0]);
        let mut c = vec![[0.0, 0.0], [1.0, 0.0], [1.0, 1.0], [0.0, 1.0], [0.0, 0.0]];
        smooth(&mut c, 2);
        assert!(is_closed(&c));
    }
}
