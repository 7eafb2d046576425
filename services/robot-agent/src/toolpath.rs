//! Tool-path geometry: stroke simplification within a tolerance, corner blends on polylines
//! (Pilz-style radius rules, typed errors), the sampled path grid (position, arc length,
//! curvature) that IK and timing run on, and the distance of a drawn path from its polyline.
//!
//! A blend radius `r` at a corner is the distance from the corner at which the blend leaves the
//! incoming segment and joins the outgoing one (UR / Pilz "blend sphere" semantics); the blend
//! itself is the circular arc tangent to both segments there.

use nalgebra::Vector3;

/// Why a set of blend radii is refused.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum BlendError {
    #[error("blend radius {radius_mm} mm at point {point} is negative or not finite")]
    Negative { point: usize, radius_mm: f64 },
    #[error("blend radius at end point {point} must be 0, is {radius_mm} mm")]
    EndNotZero { point: usize, radius_mm: f64 },
    #[error(
        "blends at points {point} and {} overlap: {radius_mm} + {next_radius_mm} mm > segment {segment_mm} mm",
        point + 1
    )]
    Overlap { point: usize, radius_mm: f64, next_radius_mm: f64, segment_mm: f64 },
    #[error("radius list has {got} entries for {points} points")]
    Count { got: usize, points: usize },
}

impl BlendError {
    /// The (0-based) polyline point the error is about.
    pub fn point(&self) -> usize {
        match *self {
            BlendError::Negative { point, .. }
            | BlendError::EndNotZero { point, .. }
            | BlendError::Overlap { point, .. } => point,
            BlendError::Count { .. } => 0,
        }
    }
}

/// Turning angles above this are treated as reversals: a stop, no arc (the arc would have ~0
/// radius and an undefined plane).
pub const REVERSAL_RAD: f64 = 179.0 * std::f64::consts::PI / 180.0;
/// Turning angles below this are straight-through (no arc, no stop).
pub const STRAIGHT_RAD: f64 = 1e-3;

/// Checks radii (mm, one per point): r ≥ 0, r = 0 at both ends and r_i + r_{i+1} ≤ segment
/// length, so neighbouring blends never overlap (the Pilz/UR rule also asks r ≤ half of each
/// segment, which is stricter than the geometry needs: `share_segments` gives a sharp corner
/// more of a segment its gentler neighbour does not need).
pub fn validate_radii(points_m: &[Vector3<f64>], radii_mm: &[f64]) -> Result<(), BlendError> {
    let n = points_m.len();
    if radii_mm.len() != n {
        return Err(BlendError::Count { got: radii_mm.len(), points: n });
    }
    for (i, &r) in radii_mm.iter().enumerate() {
        if !(r.is_finite() && r >= 0.0) {
            return Err(BlendError::Negative { point: i, radius_mm: r });
        }
    }
    if n == 0 {
        return Ok(());
    }
    for &i in &[0, n - 1] {
        if radii_mm[i] != 0.0 {
            return Err(BlendError::EndNotZero { point: i, radius_mm: radii_mm[i] });
        }
    }
    const EPS: f64 = 1e-9;
    for i in 0..n.saturating_sub(1) {
        let seg = (points_m[i + 1] - points_m[i]).norm() * 1000.0;
        if radii_mm[i] + radii_mm[i + 1] > seg + EPS {
            return Err(BlendError::Overlap {
                point: i,
                radius_mm: radii_mm[i],
                next_radius_mm: radii_mm[i + 1],
                segment_mm: seg,
            });
        }
    }
    Ok(())
}

/// Radii (mm) the planner uses: as large as `max_mm`, at most half of each neighbouring segment,
/// and small enough that the arc passes within `tolerance_mm` of the corner (deviation
/// = r·tan(φ/4) for turning angle φ). Ends and reversals get 0.
pub fn auto_radii(points_m: &[Vector3<f64>], max_mm: f64, tolerance_mm: f64, out: &mut Vec<f64>) {
    out.clear();
    let n = points_m.len();
    out.resize(n, 0.0);
    for i in 1..n.saturating_sub(1) {
        let a = points_m[i] - points_m[i - 1];
        let b = points_m[i + 1] - points_m[i];
        let (la, lb) = (a.norm(), b.norm());
        let cos = (a.dot(&b) / (la * lb)).clamp(-1.0, 1.0);
        let phi = cos.acos();
        if !(STRAIGHT_RAD..=REVERSAL_RAD).contains(&phi) {
            continue;
        }
        let by_tol = tolerance_mm / (phi / 4.0).tan();
        out[i] = max_mm.min(by_tol).min(la * 500.0).min(lb * 500.0).max(0.0);
    }
}

/// Fits wanted blend radii (mm, one per point: the distance from the corner at which each
/// blend would like to start) to the polyline: where two neighbouring blends want more of a
/// segment than it has, it is split so that both arcs get the same radius (ρ = r / tan(φ/2),
/// so the sharper corner takes the larger share), and what one of them needs less of goes to
/// the other. `half_tan[i]` is tan(φ_i / 2) of corner i's turning angle. Never more than
/// wanted; the result passes [`validate_radii`] whenever `wanted` is 0 at both ends.
pub fn share_segments(
    points_m: &[Vector3<f64>],
    wanted_mm: &[f64],
    half_tan: &[f64],
    out: &mut Vec<f64>,
) {
    let n = points_m.len();
    out.clear();
    out.extend_from_slice(wanted_mm);
    for i in 0..n.saturating_sub(1) {
        let len = (points_m[i + 1] - points_m[i]).norm() * 1e3;
        let (wi, wj) = (wanted_mm[i], wanted_mm[i + 1]);
        if wi + wj <= len {
            continue;
        }
        let rho = len / (half_tan[i] + half_tan[i + 1]).max(1e-12);
        let (mut ai, mut aj) = (wi.min(half_tan[i] * rho), wj.min(half_tan[i + 1] * rho));
        let spare = (len - ai - aj).max(0.0);
        if ai < wi {
            ai = wi.min(ai + spare);
        } else {
            aj = wj.min(aj + spare);
        }
        out[i] = out[i].min(ai);
        out[i + 1] = out[i + 1].min(aj);
    }
}

/// The path of one timed piece: positions (m), arc length (m) and curvature (1/m) per grid
/// point, and the index of the source polyline point each grid point belongs to.
#[derive(Debug, Clone, Default)]
pub struct PathGrid {
    pub p: Vec<Vector3<f64>>,
    pub s: Vec<f64>,
    pub kappa: Vec<f64>,
    pub source: Vec<u32>,
    /// Unit tangent of the path at each grid point (a line's direction, an arc's tangent).
    pub tangent: Vec<Vector3<f64>>,
}

impl PathGrid {
    pub fn clear(&mut self) {
        self.p.clear();
        self.s.clear();
        self.kappa.clear();
        self.source.clear();
        self.tangent.clear();
    }
    pub fn len(&self) -> usize {
        self.p.len()
    }
    pub fn is_empty(&self) -> bool {
        self.p.is_empty()
    }
    pub fn length(&self) -> f64 {
        self.s.last().copied().unwrap_or(0.0)
    }

    fn push(&mut self, p: Vector3<f64>, kappa: f64, source: usize, tangent: Vector3<f64>) {
        if let Some(last) = self.p.last() {
            let d = (p - last).norm();
            if d < 1e-9 {
                let k = self.kappa.len() - 1;
                self.kappa[k] = self.kappa[k].max(kappa);
                return;
            }
            let s = self.s[self.s.len() - 1] + d;
            self.s.push(s);
        } else {
            self.s.push(0.0);
        }
        self.p.push(p);
        self.kappa.push(kappa);
        self.source.push(source as u32);
        self.tangent.push(tangent);
    }

    fn line_to(&mut self, to: Vector3<f64>, ds_max: f64, source: usize, min_intervals: usize) {
        let from = *self.p.last().expect("line_to needs a start point");
        let len = (to - from).norm();
        let n = ((len / ds_max).ceil() as usize).max(min_intervals).max(1);
        let dir = if len > 0.0 { (to - from) / len } else { *self.tangent.last().expect("start") };
        for k in 1..=n {
            self.push(from + (to - from) * (k as f64 / n as f64), 0.0, source, dir);
        }
    }
}

/// Relaxes a stroke towards a smooth curve without leaving a tube around it: the polyline
/// (segments longer than `max_step_m` subdivided) is diffused `iterations` times, each point
/// moving half-way to the mean of its neighbours and then pulled back to within `tol_m` of where it
/// started (a point of the original polyline). The ends stay put. Every point, and so every
/// chord between neighbours, stays within `tol_m` of the original polyline, while the pixel
/// staircase of a traced stroke becomes a curve whose curvature is that of the feature it
/// traces, which is what lets the pen keep its speed. `origins[k]` is the index of the input
/// point at or before the one `out[k]` started from.
pub fn relax(
    points_m: &[Vector3<f64>],
    tol_m: f64,
    max_step_m: f64,
    iterations: usize,
    anchors: &mut Vec<Vector3<f64>>,
    origins: &mut Vec<usize>,
    out: &mut Vec<Vector3<f64>>,
) {
    anchors.clear();
    origins.clear();
    out.clear();
    let Some(first) = points_m.first() else { return };
    anchors.push(*first);
    origins.push(0);
    for (i, w) in points_m.windows(2).enumerate() {
        let n = ((w[1] - w[0]).norm() / max_step_m).ceil().max(1.0) as usize;
        for k in 1..=n {
            anchors.push(w[0] + (w[1] - w[0]) * (k as f64 / n as f64));
            origins.push(if k == n { i + 1 } else { i });
        }
    }
    out.extend_from_slice(anchors);
    let n = out.len();
    if n < 3 {
        return;
    }
    let tol2 = tol_m * tol_m;
    let mut prev_old;
    for _ in 0..iterations {
        // In place, Jacobi-style: `prev_old` keeps the left neighbour's value of this sweep.
        prev_old = out[0];
        for i in 1..n - 1 {
            let cur = out[i];
            // Half a step towards the neighbours' mean: a full step would keep the
            // alternating (pixel) mode forever instead of damping it.
            let mut p = cur * 0.5 + (prev_old + out[i + 1]) * 0.25;
            let d = p - anchors[i];
            let d2 = d.norm_squared();
            if d2 > tol2 {
                p = anchors[i] + d * (tol_m / d2.sqrt());
            }
            prev_old = cur;
            out[i] = p;
        }
    }
}

/// Indices of the points Douglas–Peucker keeps of `points_m` at tolerance `eps_m` (both ends
/// always). Every dropped point lies within `eps_m` of the kept chord spanning it, and every
/// point of a chord lies within `eps_m` of the original chain it replaces (the chain runs
/// continuously from one chord end to the other, so it passes every chord point's normal
/// plane within the tolerance): the simplified polyline stays within `eps_m` of the original
/// both ways. Traced strokes are pixel staircases; their chords are what can be drawn fast.
pub fn simplify(points_m: &[Vector3<f64>], eps_m: f64, out: &mut Vec<usize>) {
    out.clear();
    let n = points_m.len();
    if n <= 2 {
        out.extend(0..n);
        return;
    }
    let mut keep = vec![false; n];
    keep[0] = true;
    keep[n - 1] = true;
    let mut stack = vec![(0usize, n - 1)];
    let eps2 = eps_m * eps_m;
    while let Some((a, z)) = stack.pop() {
        if z <= a + 1 {
            continue;
        }
        let (pa, pz) = (points_m[a], points_m[z]);
        let mut worst = (0.0, a);
        for (i, p) in points_m.iter().enumerate().take(z).skip(a + 1) {
            let d2 = segment_distance2(p, &pa, &pz);
            if d2 > worst.0 {
                worst = (d2, i);
            }
        }
        if worst.0 > eps2 {
            keep[worst.1] = true;
            stack.push((a, worst.1));
            stack.push((worst.1, z));
        }
    }
    out.extend((0..n).filter(|&i| keep[i]));
}

/// Squared distance of `p` from the segment `a`–`b`.
#[inline]
pub fn segment_distance2(p: &Vector3<f64>, a: &Vector3<f64>, b: &Vector3<f64>) -> f64 {
    let ab = b - a;
    let l2 = ab.norm_squared();
    let t = if l2 > 0.0 { ((p - a).dot(&ab) / l2).clamp(0.0, 1.0) } else { 0.0 };
    (a + ab * t - p).norm_squared()
}

/// Squared distance of a 2-D point from the segment `a`–`b` (canvas millimetres).
#[inline]
pub fn segment_distance2_2d(p: [f64; 2], a: [f64; 2], b: [f64; 2]) -> f64 {
    let ab = [b[0] - a[0], b[1] - a[1]];
    let ap = [p[0] - a[0], p[1] - a[1]];
    let l2 = ab[0] * ab[0] + ab[1] * ab[1];
    let t = if l2 > 0.0 { ((ap[0] * ab[0] + ap[1] * ab[1]) / l2).clamp(0.0, 1.0) } else { 0.0 };
    let d = [a[0] + ab[0] * t - p[0], a[1] + ab[1] * t - p[1]];
    d[0] * d[0] + d[1] * d[1]
}

/// Exact nearest distance (mm) of drawn canvas points from one stroke polyline: a bounding-box
/// tree over the segments (an implicit complete binary tree, leaves in stroke order), searched
/// branch and bound from the segment nearest the previous point. The pen follows the stroke, so
/// that first guess is usually the answer and only a few boxes are visited; a stroke that comes
/// back near itself is still measured against its nearest part.
#[derive(Debug, Clone, Default)]
pub struct PolylineIndex {
    /// `[min x, min y, max x, max y]` per tree node; node 1 is the root, leaf i is `leaves + i`.
    boxes: Vec<[f64; 4]>,
    leaves: usize,
    segs: usize,
    cursor: usize,
    stack: Vec<usize>,
}

impl PolylineIndex {
    /// Indexes `stroke` (reusing the allocation of the previous one).
    pub fn reset(&mut self, stroke: &[[f64; 2]]) {
        self.segs = stroke.len().saturating_sub(1);
        self.leaves = self.segs.max(1).next_power_of_two();
        self.cursor = 0;
        self.boxes.clear();
        self.boxes.resize(
            2 * self.leaves,
            [f64::INFINITY, f64::INFINITY, f64::NEG_INFINITY, f64::NEG_INFINITY],
        );
        for i in 0..self.segs {
            let (a, b) = (stroke[i], stroke[i + 1]);
            self.boxes[self.leaves + i] =
                [a[0].min(b[0]), a[1].min(b[1]), a[0].max(b[0]), a[1].max(b[1])];
        }
        for n in (1..self.leaves).rev() {
            let (l, r) = (self.boxes[2 * n], self.boxes[2 * n + 1]);
            self.boxes[n] = [l[0].min(r[0]), l[1].min(r[1]), l[2].max(r[2]), l[3].max(r[3])];
        }
    }

    /// Distance (mm) of `p` from the indexed `stroke` (the one given to [`Self::reset`]).
    pub fn distance_mm(&mut self, stroke: &[[f64; 2]], p: [f64; 2]) -> f64 {
        if self.segs == 0 {
            let q = stroke.first().copied().unwrap_or(p);
            return ((p[0] - q[0]).powi(2) + (p[1] - q[1]).powi(2)).sqrt();
        }
        let d2 = |i: usize| segment_distance2_2d(p, stroke[i], stroke[i + 1]);
        let mut best = (d2(self.cursor), self.cursor);
        for i in [self.cursor.saturating_sub(1), self.cursor + 1] {
            if i < self.segs {
                let d = d2(i);
                if d < best.0 {
                    best = (d, i);
                }
            }
        }
        let box_d2 = |b: &[f64; 4]| {
            let dx = (b[0] - p[0]).max(p[0] - b[2]).max(0.0);
            let dy = (b[1] - p[1]).max(p[1] - b[3]).max(0.0);
            dx * dx + dy * dy
        };
        self.stack.clear();
        self.stack.push(1);
        while let Some(n) = self.stack.pop() {
            if box_d2(&self.boxes[n]) >= best.0 {
                continue;
            }
            if n >= self.leaves {
                let i = n - self.leaves;
                let d = d2(i);
                if d < best.0 {
                    best = (d, i);
                }
            } else {
                // The nearer child is searched first (pushed last).
                let (l, r) = (2 * n, 2 * n + 1);
                if box_d2(&self.boxes[l]) <= box_d2(&self.boxes[r]) {
                    self.stack.extend([r, l]);
                } else {
                    self.stack.extend([l, r]);
                }
            }
        }
        self.cursor = best.1;
        best.0.sqrt()
    }
}

/// Max angle (rad) one arc grid interval may subtend. Fine enough that the three-point tangent
/// where an arc meets a long line step barely leans off the line: at a touch-down corner that
/// lean is what pushes the interpolated pen past the press depth.
const ARC_STEP_RAD: f64 = 0.1;

/// Splits a polyline into runs at its stop corners (r = 0 with a real turn): each run is timed
/// from rest to rest. Returns `[start, end]` point index pairs (inclusive).
pub fn runs(points_m: &[Vector3<f64>], radii_mm: &[f64], out: &mut Vec<(usize, usize)>) {
    out.clear();
    let n = points_m.len();
    if n < 2 {
        out.push((0, n.saturating_sub(1)));
        return;
    }
    let mut start = 0;
    for i in 1..n - 1 {
        if radii_mm[i] > 0.0 {
            continue;
        }
        let a = points_m[i] - points_m[i - 1];
        let b = points_m[i + 1] - points_m[i];
        let phi = (a.dot(&b) / (a.norm() * b.norm())).clamp(-1.0, 1.0).acos();
        if phi > STRAIGHT_RAD {
            out.push((start, i));
            start = i;
        }
    }
    out.push((start, n - 1));
}

/// The grid of a blended run `points[first..=last]` (radii already validated). Arcs are sampled
/// every ≤ 6° and ≤ `ds_max`; lines every ≤ `ds_max`.
pub fn blended_grid(
    points_m: &[Vector3<f64>],
    radii_mm: &[f64],
    first: usize,
    last: usize,
    ds_max: f64,
    out: &mut PathGrid,
) {
    blended_grid_spaced(points_m, radii_mm, first, last, &|_| ds_max, out);
}

/// [`blended_grid`] with a grid spacing per segment (`ds_of(i)` for the segment starting at
/// point i; an arc at corner i uses the finer of its two segments).
pub fn blended_grid_spaced(
    points_m: &[Vector3<f64>],
    radii_mm: &[f64],
    first: usize,
    last: usize,
    ds_of: &dyn Fn(usize) -> f64,
    out: &mut PathGrid,
) {
    out.clear();
    let t0 = (last > first)
        .then(|| (points_m[first + 1] - points_m[first]).try_normalize(0.0))
        .flatten()
        .unwrap_or_else(Vector3::zeros);
    out.push(points_m[first], 0.0, first, t0);
    if last == first {
        return;
    }
    let min_int = if last - first == 1 { 2 } else { 1 };
    for i in first + 1..last {
        let r = radii_mm[i] * 1e-3;
        let c = points_m[i];
        let a = c - points_m[i - 1];
        let b = points_m[i + 1] - c;
        let (ua, ub) = (a.normalize(), b.normalize());
        let phi = ua.dot(&ub).clamp(-1.0, 1.0).acos();
        let ds_in = ds_of(i - 1);
        if r <= 0.0 || phi < STRAIGHT_RAD {
            out.line_to(c, ds_in, i - 1, 1);
            continue;
        }
        let ds_max = ds_in.min(ds_of(i));
        let t1 = c - ua * r;
        let rho = r / (phi / 2.0).tan();
        out.line_to(t1, ds_in, i - 1, 1);
        let k = out.kappa.len() - 1;
        out.kappa[k] = out.kappa[k].max(1.0 / rho);
        // Centre is ρ from T1 along the in-plane normal towards the turn.
        let inward = (ub - ua * ua.dot(&ub)).normalize();
        let centre = t1 + inward * rho;
        let e1 = (t1 - centre) / rho;
        let steps = ((phi / ARC_STEP_RAD).ceil() as usize)
            .max(((rho * phi) / ds_max).ceil() as usize)
            .max(1);
        for s in 1..=steps {
            let th = phi * s as f64 / steps as f64;
            let (sn, cs) = th.sin_cos();
            let p = centre + (e1 * cs + ua * sn) * rho;
            out.push(p, 1.0 / rho, i, ua * cs - e1 * sn);
        }
    }
    out.line_to(points_m[last], ds_of(last - 1), last - 1, min_int);
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_polyline_index_finds_the_nearest_segment_of_the_whole_stroke() {
        // Pseudo-random strokes that wander and come back near themselves, and points along
        // and across them: the index must agree with a scan of every segment.
        let mut seed = 0x2545_f491_4f6c_dd1d_u64;
        let mut rnd = move || {
            seed ^= seed << 13;
            seed ^= seed >> 7;
            seed ^= seed << 17;
            (seed >> 11) as f64 / (1u64 << 53) as f64
        };
        let mut index = PolylineIndex::default();
        for len in [1usize, 2, 3, 7, 33, 64, 65, 200] {
            let mut stroke = vec![[50.0, 50.0]];
            let mut heading: f64 = 0.0;
            for _ in 1..len {
                heading += (rnd() - 0.5) * 1.5;
                let l = stroke[stroke.len() - 1];
                let step = 0.5 + 2.5 * rnd();
                stroke.push([l[0] + step * heading.cos(), l[1] + step * heading.sin()]);
            }
            index.reset(&stroke);
            for k in 0..400 {
                let base = stroke[(k * stroke.len() / 400).min(stroke.len() - 1)];
                let p = [base[0] + (rnd() - 0.5) * 8.0, base[1] + (rnd() - 0.5) * 8.0];
                let brute = if stroke.len() < 2 {
                    ((p[0] - stroke[0][0]).powi(2) + (p[1] - stroke[0][1]).powi(2)).sqrt()
                } else {
                    stroke
                        .windows(2)
                        .map(|w| segment_distance2_2d(p, w[0], w[1]))
                        .fold(f64::INFINITY, f64::min)
                        .sqrt()
                };
                let d = index.distance_mm(&stroke, p);
                assert!((d - brute).abs() < 1e-12, "len {len}, point {k}: {d} vs {brute}");
            }
        }
    }

    fn v(x: f64, y: f64) -> Vector3<f64> {
        Vector3::new(x * 1e-3, y * 1e-3, 0.0)
    }

    /// Distance (m) of `p` from the polyline `line`.
    fn off(line: &[Vector3<f64>], p: &Vector3<f64>) -> f64 {
        line.windows(2)
            .map(|w| segment_distance2(p, &w[0], &w[1]))
            .fold(f64::INFINITY, f64::min)
            .sqrt()
    }

    /// A pixel staircase: unit steps of `px` mm in x or y, drawn from the strategy's choices.
    fn staircase(steps: &[(bool, bool)], px: f64) -> Vec<Vector3<f64>> {
        let mut p = vec![v(50.0, 50.0)];
        for &(horizontal, sign) in steps {
            let d = if sign { px } else { -px };
            let l = *p.last().unwrap();
            p.push(if horizontal { l + v(d, 0.0) } else { l + v(0.0, d) });
        }
        p
    }

    #[test]
    fn a_sharp_corner_takes_the_larger_share_of_a_short_segment() {
        // A 90° corner (tan 45° = 1) and a 20° one (tan 10°) both want 2 mm of a 2 mm segment:
        // equal arc radii give the sharp one 2 / (1 + 0.176) mm.
        let pts = [v(0.0, -10.0), v(0.0, 0.0), v(2.0, 0.0), v(12.0, 1.8), v(20.0, 1.8)];
        let (k90, k20) = (1.0, (10f64).to_radians().tan());
        let mut out = Vec::new();
        share_segments(&pts, &[0.0, 2.0, 2.0, 0.0, 0.0], &[0.0, k90, k20, 0.0, 0.0], &mut out);
        let expect = 2.0 / (k90 + k20);
        assert!((out[1] - expect).abs() < 1e-12, "{out:?}");
        assert!((out[1] / k90 - out[2] / k20).abs() < 1e-9, "equal arc radii: {out:?}");
        assert!((out[1] + out[2] - 2.0).abs() < 1e-12);
        // A neighbour that wants little leaves the rest: 0.1 mm wanted, 1.9 mm to the corner.
        share_segments(&pts, &[0.0, 2.0, 0.1, 0.0, 0.0], &[0.0, k90, k20, 0.0, 0.0], &mut out);
        assert!((out[1] - 1.9).abs() < 1e-12 && (out[2] - 0.1).abs() < 1e-12, "{out:?}");
        // Room for both: untouched.
        share_segments(&pts, &[0.0, 0.5, 0.5, 0.0, 0.0], &[0.0, k90, k20, 0.0, 0.0], &mut out);
        assert_eq!(out, [0.0, 0.5, 0.5, 0.0, 0.0]);
    }

    proptest::proptest! {
        #[test]
        fn shared_radii_never_overlap_nor_exceed_what_was_wanted(
            pts in proptest::collection::vec((-50.0f64..50.0, -50.0f64..50.0), 3..40),
            wanted in proptest::collection::vec(0.0f64..20.0, 40),
            angles in proptest::collection::vec(0.0f64..3.1, 40),
        ) {
            let line: Vec<Vector3<f64>> = pts.iter().map(|&(x, y)| v(x, y)).collect();
            let n = line.len();
            let mut w: Vec<f64> = wanted[..n].to_vec();
            w[0] = 0.0;
            w[n - 1] = 0.0;
            let k: Vec<f64> = angles[..n].iter().map(|a| (a / 2.0).tan()).collect();
            let mut out = Vec::new();
            share_segments(&line, &w, &k, &mut out);
            proptest::prop_assert!(validate_radii(&line, &out).is_ok(), "{:?}", validate_radii(&line, &out));
            for i in 0..n {
                proptest::prop_assert!(out[i] >= 0.0 && out[i] <= w[i] + 1e-12);
            }
        }

        #[test]
        fn relaxed_and_simplified_strokes_stay_within_their_budget(
            steps in proptest::collection::vec((proptest::bool::ANY, proptest::bool::ANY), 2..120),
            px in 0.2f64..1.5,
            tol_mm in 0.05f64..0.3,
            eps_mm in 0.0f64..0.1,
            sweeps in 0usize..60,
        ) {
            let line = staircase(&steps, px);
            let (mut anchors, mut origins, mut relaxed, mut keep) = (vec![], vec![], vec![], vec![]);
            relax(&line, tol_mm * 1e-3, 1e-3, sweeps, &mut anchors, &mut origins, &mut relaxed);
            proptest::prop_assert_eq!(relaxed.first(), line.first());
            proptest::prop_assert_eq!(relaxed.last(), line.last());
            simplify(&relaxed, eps_mm * 1e-3, &mut keep);
            let bound = (tol_mm + eps_mm) * 1e-3 * (1.0 + 1e-9) + 1e-12;
            // Both the kept points and the chords between them (checked at 11 points each).
            for w in keep.windows(2) {
                let (a, b) = (relaxed[w[0]], relaxed[w[1]]);
                for k in 0..=10 {
                    let p = a + (b - a) * (k as f64 / 10.0);
                    let d = off(&line, &p);
                    proptest::prop_assert!(d <= bound, "{} mm off, budget {} mm", d * 1e3, bound * 1e3);
                }
            }
            for (k, &o) in origins.iter().enumerate() {
                proptest::prop_assert!(o < line.len());
                proptest::prop_assert!((relaxed[k] - anchors[k]).norm() <= tol_mm * 1e-3 * (1.0 + 1e-9));
            }
        }

        #[test]
        fn blended_simplified_strokes_stay_within_the_sum_of_budgets(
            steps in proptest::collection::vec((proptest::bool::ANY, proptest::bool::ANY), 2..80),
            px in 0.2f64..1.5,
        ) {
            let line = staircase(&steps, px);
            let (mut anchors, mut origins, mut relaxed, mut keep) = (vec![], vec![], vec![], vec![]);
            relax(&line, 0.13e-3, 1e-3, 40, &mut anchors, &mut origins, &mut relaxed);
            simplify(&relaxed, 0.03e-3, &mut keep);
            let pts: Vec<_> = keep.iter().map(|&k| relaxed[k]).collect();
            let mut r = Vec::new();
            auto_radii(&pts, 2.0, 0.10, &mut r);
            validate_radii(&pts, &r).unwrap();
            let mut runs_ = Vec::new();
            runs(&pts, &r, &mut runs_);
            let mut g = PathGrid::default();
            for &(a, z) in &runs_ {
                blended_grid(&pts, &r, a, z, 0.2e-3, &mut g);
                for p in &g.p {
                    let d = off(&line, p);
                    proptest::prop_assert!(d <= 0.26e-3, "{} mm off", d * 1e3);
                }
            }
        }
    }

    #[test]
    fn relaxing_a_staircase_straightens_it() {
        // A 45° staircase of 0.35 mm pixels relaxes onto (nearly) its diagonal.
        let steps: Vec<(bool, bool)> = (0..60).map(|k| (k % 2 == 0, true)).collect();
        let line = staircase(&steps, 0.35);
        let (mut anchors, mut origins, mut relaxed, mut keep) = (vec![], vec![], vec![], vec![]);
        relax(&line, 0.2e-3, 1e-3, 40, &mut anchors, &mut origins, &mut relaxed);
        simplify(&relaxed, 0.03e-3, &mut keep);
        assert!(keep.len() < line.len() / 4, "{} of {} points kept", keep.len(), line.len());
    }

    #[test]
    fn auto_radii_respect_half_segments_and_tolerance() {
        let pts = [v(0.0, 0.0), v(10.0, 0.0), v(10.0, 3.0), v(20.0, 3.0)];
        let mut r = Vec::new();
        auto_radii(&pts, 5.0, 10.0, &mut r);
        assert_eq!(r[0], 0.0);
        assert_eq!(r[3], 0.0);
        assert!((r[1] - 1.5).abs() < 1e-9 && (r[2] - 1.5).abs() < 1e-9, "{r:?}");
        validate_radii(&pts, &r).unwrap();
        auto_radii(&pts, 5.0, 0.1, &mut r);
        // 90° turn: deviation r·tan(22.5°) ≤ 0.1 mm.
        assert!((r[1] - 0.1 / (std::f64::consts::FRAC_PI_8).tan()).abs() < 1e-9);
    }

    #[test]
    fn grid_tangents_are_the_lines_directions_and_the_arcs_tangents() {
        // Corners of every size, some blended, one a stop (r = 0), and one out of the plane.
        let pts = [
            v(0.0, 0.0),
            v(10.0, 0.0),
            v(14.0, 6.0),
            v(14.5, 20.0),
            v(3.0, 21.0),
            Vector3::new(2.0e-3, 30.0e-3, 4.0e-3),
        ];
        let r = [0.0, 3.0, 0.8, 0.0, 5.0, 0.0];
        let mut g = PathGrid::default();
        blended_grid(&pts, &r, 0, 5, 1e-3, &mut g);
        assert_eq!(g.tangent.len(), g.len());
        let stop = (pts[3] - pts[2]).normalize();
        for k in 0..g.len() - 1 {
            let (a, b) = (g.tangent[k], g.tangent[k + 1]);
            assert!((a.norm() - 1.0).abs() < 1e-12, "{k}: {a:?}");
            let chord = (g.p[k + 1] - g.p[k]).normalize();
            if (g.p[k] - pts[3]).norm() < 1e-12 {
                // A stop corner ends one segment and starts the next: its tangent is the
                // incoming line's.
                assert!((a - stop).norm() < 1e-12);
                continue;
            }
            // On a line the chord is the tangent; on a circle it bisects the tangents at its
            // ends: either way, every interval lies on one line or one arc.
            assert!(((a + b).normalize() - chord).norm() < 1e-9, "{k}: {a:?} {b:?} {chord:?}");
        }
        assert!((g.tangent[0] - v(1.0, 0.0) * 1e3).norm() < 1e-12);
        assert!((g.tangent[g.len() - 1] - (pts[5] - pts[4]).normalize()).norm() < 1e-12);
    }

    #[test]
    fn arc_is_tangent_and_within_radius_of_corner() {
        let pts = [v(0.0, 0.0), v(10.0, 0.0), v(10.0, 10.0)];
        let r = [0.0, 2.0, 0.0];
        let mut g = PathGrid::default();
        blended_grid(&pts, &r, 0, 2, 1e-3, &mut g);
        let corner = pts[1];
        for p in &g.p {
            // Nothing may cut inside the blend sphere further than the arc itself.
            let d = (p - corner).norm();
            assert!(d >= 2e-3 * (1.0 - 1.0 / 2f64.sqrt()) * 0.99 - 1e-12 || d > 2e-3);
        }
        let rho = 2e-3;
        assert!(g.kappa.iter().any(|k| (k - 1.0 / rho).abs() < 1e-6));
        assert!((g.p.last().unwrap() - pts[2]).norm() < 1e-12);
    }
}
