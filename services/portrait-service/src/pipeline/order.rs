//! Stroke ordering: minimise pen-up travel from the pen's home through every stroke.
//!
//! The problem is an open-path generalised TSP: each stroke is visited once, open strokes
//! in either direction, closed strokes (first == last) entered at any of their vertices.
//! The return home is **not** counted (the robot parks wherever it finishes).
//!
//! 1. Greedy nearest neighbour from home over all possible entry points (spatial grid).
//! 2. Local search with neighbour lists and a work queue: 2-opt with orientation
//!    (reversing a segment flips its strokes; prefix and suffix reversals for the open
//!    ends), Or-opt (move 1–3 strokes, either orientation, next to a near stroke), and
//!    choosing the best entry vertex of every closed loop for its current neighbours.
//! 3. Iterated local search: local double-bridge kicks, kept only when they improve.
//! 4. Up to [`OrderConfig::exact_max_strokes`] strokes: exact Held–Karp DP instead.
//!
//! **Determinism.** The search is bounded by a count of move evaluations, derived from
//! `time_budget` at a fixed nominal rate ([`NOMINAL_EVALS_PER_MS`]) and capped per stroke,
//! so the same input gives the same output on any machine. The wall clock only aborts a
//! run that exceeds `SAFETY_FACTOR × time_budget` (a much slower or overloaded machine,
//! or an unoptimised build; see [`OrderConfig::wall_clock_cap`]);
//! then, and only then, the result depends on timing (it is still valid and never worse
//! than greedy or the input order).

use crate::pipeline::{Point, Polyline};
use std::collections::VecDeque;
use std::time::{Duration, Instant};

/// Move evaluations per millisecond assumed when turning `time_budget` into a
/// deterministic work budget: what the shared 2-core bench VM did under load (release);
/// an idle machine does several times more, so the budget then finishes early.
pub const NOMINAL_EVALS_PER_MS: u64 = 12_000;
/// Work floor of the search (a few ms at most), unless `time_budget` allows less.
pub const MIN_EVALS: u64 = 20_000;
/// By default the wall clock aborts the search only after this multiple of `time_budget`.
pub const SAFETY_FACTOR: u32 = 10;

#[derive(Debug, Clone, PartialEq)]
pub struct OrderConfig {
    /// Work budget of the search (see the module docs: deterministic, not wall clock).
    pub time_budget: Duration,
    /// Consecutive strokes whose ends are closer than this are merged with a pen-down
    /// connector (one lift fewer). Same unit as the points.
    pub join_tolerance: Option<f64>,
    /// Wall-clock safety cap; `None` = `SAFETY_FACTOR × time_budget`. Only when it binds
    /// does the result depend on the machine.
    pub wall_clock_cap: Option<Duration>,
    /// Neighbour-list size of the local search.
    pub neighbours: usize,
    /// Upper bound on move evaluations per stroke (small inputs stop early).
    pub max_evals_per_stroke: u64,
    /// Inputs up to this many strokes are solved exactly (Held–Karp).
    pub exact_max_strokes: usize,
    /// Seed of the perturbation sequence.
    pub seed: u64,
}

impl Default for OrderConfig {
    fn default() -> Self {
        OrderConfig {
            time_budget: Duration::from_millis(40),
            join_tolerance: None,
            wall_clock_cap: None,
            neighbours: 6,
            max_evals_per_stroke: 150,
            exact_max_strokes: 10,
            seed: 0x9E37_79B9_7F4A_7C15,
        }
    }
}

#[derive(Debug, Clone, PartialEq)]
pub struct Ordered {
    /// In drawing order and direction (closed loops rotated to their entry vertex).
    pub strokes: Vec<Polyline>,
    /// Pen-up travel of the strokes as given.
    pub pen_up_input: f64,
    /// Pen-up travel of greedy nearest neighbour with reversal.
    pub pen_up_greedy: f64,
    /// Pen-up travel of `strokes` (pen-down connectors excluded).
    pub pen_up: f64,
    /// Lifts between strokes: `strokes.len() - 1` (0 when empty).
    pub pen_lifts: usize,
}

#[inline]
fn dist(a: Point, b: Point) -> f64 {
    ((a[0] - b[0]).powi(2) + (a[1] - b[1]).powi(2)).sqrt()
}

#[inline]
fn dopt(a: Point, b: Option<Point>) -> f64 {
    b.map_or(0.0, |b| dist(a, b))
}

fn is_closed(p: &[Point]) -> bool {
    p.len() > 2 && p[0] == p[p.len() - 1]
}

/// Orders `strokes` (empty polylines are dropped) starting from `home`.
pub fn order_strokes(strokes: Vec<Polyline>, home: Point, cfg: &OrderConfig) -> Ordered {
    let strokes: Vec<Polyline> = strokes.into_iter().filter(|s| !s.is_empty()).collect();
    let n = strokes.len();
    let prob = Problem::new(&strokes, home);
    let input = Tour::identity(&prob);
    let pen_up_input = input.cost();
    if n == 0 {
        return Ordered {
            strokes,
            pen_up_input: 0.0,
            pen_up_greedy: 0.0,
            pen_up: 0.0,
            pen_lifts: 0,
        };
    }
    let greedy = greedy(&prob);
    let pen_up_greedy = greedy.cost();
    let best = if n <= cfg.exact_max_strokes && prob.options() <= 64 {
        held_karp(&prob)
    } else {
        let mut t = greedy.clone();
        improve(&mut t, cfg);
        t
    };
    // Keep the guarantees exact whatever floating-point rounding did in the deltas.
    let mut chosen = best;
    for cand in [greedy, input] {
        if cand.cost() < chosen.cost() {
            chosen = cand;
        }
    }
    let mut out = chosen.emit();
    if let Some(tol) = cfg.join_tolerance {
        out = join_close(out, tol);
    }
    let pen_up = travel(&out, home);
    let pen_lifts = out.len().saturating_sub(1);
    Ordered { strokes: out, pen_up_input, pen_up_greedy, pen_up, pen_lifts }
}

/// Pen-up travel of polylines drawn in the given order and direction from `home`.
pub fn travel(strokes: &[Polyline], home: Point) -> f64 {
    let mut at = home;
    let mut sum = 0.0;
    for s in strokes.iter().filter(|s| !s.is_empty()) {
        sum += dist(at, s[0]);
        at = s[s.len() - 1];
    }
    sum
}

fn join_close(strokes: Vec<Polyline>, tol: f64) -> Vec<Polyline> {
    let mut out: Vec<Polyline> = Vec::with_capacity(strokes.len());
    for s in strokes {
        if let Some(last) = out.last_mut()
            && dist(last[last.len() - 1], s[0]) <= tol
        {
            if last[last.len() - 1] == s[0] {
                last.extend_from_slice(&s[1..]);
            } else {
                last.extend_from_slice(&s);
            }
            continue;
        }
        out.push(s);
    }
    out
}

struct Problem<'a> {
    pts: &'a [Polyline],
    closed: Vec<bool>,
    home: Point,
}

impl<'a> Problem<'a> {
    fn new(pts: &'a [Polyline], home: Point) -> Self {
        Problem { pts, closed: pts.iter().map(|p| is_closed(p)).collect(), home }
    }
    /// Distinct entry vertices of a closed stroke (the duplicate last point excluded).
    fn loop_len(&self, s: usize) -> usize {
        self.pts[s].len() - 1
    }
    /// Entry options summed over strokes (2 per open stroke, one per loop vertex).
    fn options(&self) -> usize {
        (0..self.pts.len()).map(|s| if self.closed[s] { self.loop_len(s) } else { 2 }).sum()
    }
    /// Candidate entry points: (point, stroke, option); option = 0/1 (forward/reversed)
    /// for open strokes, the vertex index for loops.
    fn candidates(&self) -> Vec<(Point, u32, u32)> {
        let mut c = Vec::new();
        for (s, p) in self.pts.iter().enumerate() {
            if self.closed[s] {
                for (v, &q) in p[..self.loop_len(s)].iter().enumerate() {
                    c.push((q, s as u32, v as u32));
                }
            } else {
                c.push((p[0], s as u32, 0));
                if p.len() > 1 {
                    c.push((p[p.len() - 1], s as u32, 1));
                }
            }
        }
        c
    }
}

#[derive(Clone)]
struct Tour<'a> {
    p: &'a Problem<'a>,
    order: Vec<u32>,
    pos: Vec<u32>,
    /// Open: drawn last → first. Loops: traversal reversed (cost-neutral).
    flip: Vec<bool>,
    /// Loops: entry vertex.
    entry_v: Vec<u32>,
    /// Cached (first, last) point as drawn forward; for loops both are the entry vertex.
    /// The search reads only this contiguous array, not the polylines.
    ends: Vec<[Point; 2]>,
}

impl<'a> Tour<'a> {
    fn identity(p: &'a Problem<'a>) -> Self {
        let n = p.pts.len();
        Tour {
            p,
            order: (0..n as u32).collect(),
            pos: (0..n as u32).collect(),
            flip: vec![false; n],
            entry_v: vec![0; n],
            ends: p.pts.iter().map(|q| [q[0], q[q.len() - 1]]).collect(),
        }
    }
    /// Sets the entry vertex of loop `s`.
    #[inline]
    fn set_entry(&mut self, s: usize, v: u32) {
        self.entry_v[s] = v;
        let q = self.p.pts[s][v as usize];
        self.ends[s] = [q, q];
    }
    #[inline]
    fn entry(&self, s: u32) -> Point {
        let s = s as usize;
        self.ends[s][usize::from(self.flip[s])]
    }
    #[inline]
    fn exit(&self, s: u32) -> Point {
        let s = s as usize;
        self.ends[s][1 - usize::from(self.flip[s])]
    }
    /// Exit point at tour position `k`; position −1 is home.
    #[inline]
    fn ex_at(&self, k: isize) -> Point {
        if k < 0 { self.p.home } else { self.exit(self.order[k as usize]) }
    }
    /// Entry point at tour position `k`; past the end there is none (open path).
    #[inline]
    fn en_at(&self, k: isize) -> Option<Point> {
        if k < 0 { None } else { self.order.get(k as usize).map(|&s| self.entry(s)) }
    }
    fn cost(&self) -> f64 {
        let mut at = self.p.home;
        let mut sum = 0.0;
        for &s in &self.order {
            sum += dist(at, self.entry(s));
            at = self.exit(s);
        }
        sum
    }
    fn fix_pos(&mut self, from: usize, to: usize) {
        for k in from..=to {
            self.pos[self.order[k] as usize] = k as u32;
        }
    }
    fn emit(&self) -> Vec<Polyline> {
        self.order
            .iter()
            .map(|&s| {
                let su = s as usize;
                let pts = &self.p.pts[su];
                if self.p.closed[su] {
                    let m = pts.len() - 1;
                    let v = self.entry_v[su] as usize;
                    let mut out: Polyline = (0..=m).map(|k| pts[(v + k) % m]).collect();
                    if self.flip[su] {
                        out.reverse();
                    }
                    out
                } else if self.flip[su] {
                    pts.iter().rev().copied().collect()
                } else {
                    pts.clone()
                }
            })
            .collect()
    }

    // ---- moves -------------------------------------------------------------------------

    /// Δ of reversing positions i..=j.
    #[inline]
    fn two_opt_delta(&self, i: usize, j: usize) -> f64 {
        let a = self.ex_at(i as isize - 1);
        let ti = self.order[i];
        let tj = self.order[j];
        let d = self.en_at(j as isize + 1);
        dist(a, self.exit(tj)) + dopt(self.entry(ti), d)
            - dist(a, self.entry(ti))
            - dopt(self.exit(tj), d)
    }
    fn two_opt_apply(&mut self, i: usize, j: usize) {
        self.order[i..=j].reverse();
        for k in i..=j {
            let s = self.order[k] as usize;
            self.flip[s] = !self.flip[s];
        }
        self.fix_pos(i, j);
    }
    /// Δ of moving positions i..=j into the gap after position `p` (−1 = right after
    /// home), reversed if `rev`. The gap must not touch the segment.
    #[inline]
    fn or_delta(&self, i: usize, j: usize, p: isize, rev: bool) -> f64 {
        let a = self.ex_at(i as isize - 1);
        let b = self.en_at(j as isize + 1);
        let s_en = self.entry(self.order[i]);
        let s_ex = self.exit(self.order[j]);
        let removal = dist(a, s_en) + dopt(s_ex, b) - dopt(a, b);
        let c = self.ex_at(p);
        let e = self.en_at(p + 1);
        let insert =
            if rev { dist(c, s_ex) + dopt(s_en, e) } else { dist(c, s_en) + dopt(s_ex, e) }
                - dopt(c, e);
        insert - removal
    }
    fn or_apply(&mut self, i: usize, j: usize, p: isize, rev: bool) {
        let len = j - i + 1;
        let (lo, hi, start) = if p < i as isize {
            let lo = (p + 1) as usize;
            self.order[lo..=j].rotate_right(len);
            (lo, j, lo)
        } else {
            let p = p as usize;
            self.order[i..=p].rotate_left(len);
            (i, p, p + 1 - len)
        };
        if rev {
            self.two_opt_apply(start, start + len - 1);
        }
        self.fix_pos(lo, hi);
    }
    /// Best entry vertex of loop `s` for its current neighbours; returns the gain.
    fn rotate_loop(&mut self, s: u32) -> f64 {
        let su = s as usize;
        let k = self.pos[su] as isize;
        let a = self.ex_at(k - 1);
        let b = self.en_at(k + 1);
        let pts = &self.p.pts[su];
        let cur = self.entry_v[su] as usize;
        let old = dist(a, pts[cur]) + dopt(pts[cur], b);
        let mut best = (old, cur);
        for (v, &q) in pts[..pts.len() - 1].iter().enumerate() {
            let c = dist(a, q) + dopt(q, b);
            if c < best.0 - 1e-12 {
                best = (c, v);
            }
        }
        self.set_entry(su, best.1 as u32);
        old - best.0
    }
}

// ---- spatial grid ----------------------------------------------------------------------

struct Grid {
    min: Point,
    inv: f64,
    nx: usize,
    ny: usize,
    cells: Vec<Vec<u32>>,
}

impl Grid {
    fn new(points: impl Iterator<Item = Point> + Clone, per_cell: f64) -> Self {
        let (mut lo, mut hi) = ([f64::MAX; 2], [f64::MIN; 2]);
        let mut count = 0usize;
        for p in points.clone() {
            for d in 0..2 {
                lo[d] = lo[d].min(p[d]);
                hi[d] = hi[d].max(p[d]);
            }
            count += 1;
        }
        let (w, h) = ((hi[0] - lo[0]).max(1e-9), (hi[1] - lo[1]).max(1e-9));
        let cells_wanted = (count as f64 / per_cell).max(1.0);
        let cell = ((w * h) / cells_wanted).sqrt().max(w.max(h) / 4000.0);
        let nx = (w / cell) as usize + 1;
        let ny = (h / cell) as usize + 1;
        let mut g = Grid { min: lo, inv: 1.0 / cell, nx, ny, cells: vec![Vec::new(); nx * ny] };
        for (k, p) in points.enumerate() {
            let c = g.cell_of(p);
            g.cells[c.1 * nx + c.0].push(k as u32);
        }
        g
    }
    #[inline]
    fn cell_of(&self, p: Point) -> (usize, usize) {
        let x = ((p[0] - self.min[0]) * self.inv).floor().clamp(0.0, (self.nx - 1) as f64);
        let y = ((p[1] - self.min[1]) * self.inv).floor().clamp(0.0, (self.ny - 1) as f64);
        (x as usize, y as usize)
    }
    /// Calls `f` for every item in cells at Chebyshev ring `r` around `c`.
    fn ring(&self, c: (usize, usize), r: usize, mut f: impl FnMut(u32)) {
        let (cx, cy) = (c.0 as isize, c.1 as isize);
        let r = r as isize;
        let (x0, x1) = ((cx - r).max(0), (cx + r).min(self.nx as isize - 1));
        let (y0, y1) = ((cy - r).max(0), (cy + r).min(self.ny as isize - 1));
        for y in y0..=y1 {
            let edge_row = y == cy - r || y == cy + r;
            let mut x = x0;
            while x <= x1 {
                if edge_row || x == cx - r || x == cx + r {
                    for &k in &self.cells[y as usize * self.nx + x as usize] {
                        f(k);
                    }
                    x += 1;
                } else {
                    // Interior of the ring's bounding box: jump to its right edge.
                    x = (cx + r).max(x + 1);
                }
            }
        }
    }
    /// Distance below which everything outside ring `r` lies.
    #[inline]
    fn ring_reach(&self, r: usize) -> f64 {
        r as f64 / self.inv
    }
    fn max_ring(&self) -> usize {
        self.nx.max(self.ny)
    }
}

// ---- greedy --------------------------------------------------------------------------

fn greedy<'a>(p: &'a Problem<'a>) -> Tour<'a> {
    let n = p.pts.len();
    let cands = p.candidates();
    let mut grid = Grid::new(cands.iter().map(|c| c.0), 2.0);
    let mut t = Tour::identity(p);
    t.order.clear();
    let mut used = vec![false; n];
    let mut remaining_cands = cands.len();
    // Candidates of each stroke, to take them out of the grid once it is drawn.
    let mut of_stroke: Vec<Vec<u32>> = vec![Vec::new(); n];
    for (k, c) in cands.iter().enumerate() {
        of_stroke[c.1 as usize].push(k as u32);
    }
    let mut at = p.home;
    for _ in 0..n {
        let c = grid.cell_of(at);
        let mut best: Option<(f64, u32)> = None;
        let mut scanned_cells = 0usize;
        let mut r = 0;
        loop {
            grid.ring(c, r, |k| {
                let d = dist(at, cands[k as usize].0);
                if best.is_none_or(|b| d < b.0 || (d == b.0 && k < b.1)) {
                    best = Some((d, k));
                }
            });
            scanned_cells += 8 * r.max(1);
            if let Some(b) = best
                && b.0 <= grid.ring_reach(r)
            {
                break;
            }
            r += 1;
            if r > grid.max_ring() || scanned_cells > 4 * remaining_cands + 64 {
                // Sparse leftovers: a linear scan is cheaper than more empty rings.
                for (k, cand) in cands.iter().enumerate() {
                    if !used[cand.1 as usize] {
                        let d = dist(at, cand.0);
                        if best.is_none_or(|b| d < b.0 || (d == b.0 && (k as u32) < b.1)) {
                            best = Some((d, k as u32));
                        }
                    }
                }
                break;
            }
        }
        let (_, k) = best.expect("a stroke remains");
        let (_, s, opt) = cands[k as usize];
        used[s as usize] = true;
        if p.closed[s as usize] {
            t.set_entry(s as usize, opt);
        } else {
            t.flip[s as usize] = opt == 1;
        }
        t.order.push(s);
        at = t.exit(s);
        for &ck in &of_stroke[s as usize] {
            let cc = grid.cell_of(cands[ck as usize].0);
            let nx = grid.nx;
            grid.cells[cc.1 * nx + cc.0].retain(|&x| x != ck);
            remaining_cands -= 1;
        }
    }
    t.fix_pos(0, n - 1);
    t
}

// ---- local search --------------------------------------------------------------------

/// K nearest other strokes of each stroke, by their closest entry candidates.
fn neighbour_lists(p: &Problem<'_>, k: usize) -> Vec<Vec<u32>> {
    // Long loops (a head outline) would dominate the queries; up to 16 evenly spaced
    // vertices per loop locate them well enough for proposing moves (greedy and the
    // loop-entry moves still use every vertex).
    let cands: Vec<(Point, u32, u32)> = {
        let mut c = Vec::new();
        for (s, q) in p.pts.iter().enumerate() {
            if p.closed[s] {
                let m = p.loop_len(s);
                let step = m.div_ceil(16);
                c.extend((0..m).step_by(step).map(|v| (q[v], s as u32, v as u32)));
            } else {
                c.push((q[0], s as u32, 0));
                c.push((q[q.len() - 1], s as u32, 1));
            }
        }
        c
    };
    let grid = Grid::new(cands.iter().map(|c| c.0), 2.0);
    let n = p.pts.len();
    let mut best: Vec<Vec<(f64, u32)>> = vec![Vec::new(); n];
    // Per query point: the k nearest other strokes, kept sorted by insertion.
    let mut local: Vec<(f64, u32)> = Vec::with_capacity(k + 1);
    for c in &cands {
        let s = c.1;
        let cell = grid.cell_of(c.0);
        local.clear();
        let mut r = 0;
        loop {
            grid.ring(cell, r, |j| {
                let o = &cands[j as usize];
                if o.1 == s {
                    return;
                }
                let d = dist(c.0, o.0);
                if local.len() == k && d >= local[k - 1].0 {
                    return;
                }
                if let Some(e) = local.iter().position(|e| e.1 == o.1) {
                    if d >= local[e].0 {
                        return;
                    }
                    local.remove(e);
                }
                let at = local.partition_point(|e| (e.0, e.1) < (d, o.1));
                local.insert(at, (d, o.1));
                local.truncate(k);
            });
            if (local.len() == k && local[k - 1].0 <= grid.ring_reach(r)) || r > grid.max_ring() {
                break;
            }
            r += 1;
        }
        let list = &mut best[s as usize];
        for &(d, o) in &local {
            match list.iter_mut().find(|e| e.1 == o) {
                Some(e) => e.0 = e.0.min(d),
                None => list.push((d, o)),
            }
        }
    }
    best.into_iter()
        .map(|mut l| {
            l.sort_by(|a, b| a.0.total_cmp(&b.0).then(a.1.cmp(&b.1)));
            l.truncate(k);
            l.into_iter().map(|e| e.1).collect()
        })
        .collect()
}

/// How to take back an applied move (iterated local search rejects most kicks).
#[derive(Clone, Copy)]
enum Undo {
    TwoOpt(usize, usize),
    Or(usize, usize, isize, bool),
    Entry(u32, u32),
    Kick(usize, usize, usize),
}

struct Search<'t, 'a> {
    t: &'t mut Tour<'a>,
    near: Vec<Vec<u32>>,
    queue: VecDeque<u32>,
    queued: Vec<bool>,
    /// Work done, in move evaluations (applying a move counts its length / 8).
    evals: u64,
    max_evals: u64,
    checks: u32,
    deadline: Instant,
    out_of_time: bool,
    /// Sum of the deltas applied since the last checkpoint, and how to undo them.
    gained: f64,
    journal: Vec<Undo>,
    journaling: bool,
}

const EPS: f64 = 1e-9;

impl Search<'_, '_> {
    fn push(&mut self, s: u32) {
        if !self.queued[s as usize] {
            self.queued[s as usize] = true;
            self.queue.push_back(s);
        }
    }
    fn push_pos(&mut self, k: isize) {
        if k >= 0 && (k as usize) < self.t.order.len() {
            let s = self.t.order[k as usize];
            self.push(s);
        }
    }
    fn push_around(&mut self, k: isize) {
        for d in -1..=1 {
            self.push_pos(k + d);
        }
    }
    fn exhausted(&mut self) -> bool {
        if self.evals >= self.max_evals || self.out_of_time {
            return true;
        }
        self.checks = self.checks.wrapping_add(1);
        if self.checks.is_multiple_of(128) && Instant::now() > self.deadline {
            self.out_of_time = true;
        }
        self.out_of_time
    }
    fn log(&mut self, u: Undo, delta: f64) {
        self.gained += delta;
        if self.journaling {
            self.journal.push(u);
        }
    }
    fn rollback(&mut self) {
        while let Some(u) = self.journal.pop() {
            match u {
                Undo::TwoOpt(i, j) => self.t.two_opt_apply(i, j),
                Undo::Or(i, j, p, rev) => self.t.or_apply(i, j, p, rev),
                Undo::Entry(s, v) => self.t.set_entry(s as usize, v),
                Undo::Kick(a, l1, l2) => {
                    self.t.order[a..a + l1 + l2].rotate_right(l1);
                    self.t.fix_pos(a, a + l1 + l2 - 1);
                }
            }
        }
        self.gained = 0.0;
        while let Some(x) = self.queue.pop_front() {
            self.queued[x as usize] = false;
        }
    }

    /// Double bridge on positions a..a+l1+l2: the two segments swap places.
    fn kick(&mut self, a: usize, l1: usize, l2: usize) {
        let end = a + l1 + l2 - 1;
        let before = local_cost(self.t, a, end + 1);
        self.t.order[a..=end].rotate_left(l1);
        self.t.fix_pos(a, end);
        let kick = local_cost(self.t, a, end + 1) - before;
        self.log(Undo::Kick(a, l1, l2), kick);
        self.evals += (l1 + l2) as u64 / 4 + 1;
        for k in [a, a + l2 - 1, a + l2, end] {
            self.push_around(k as isize);
        }
    }

    /// Runs moves from the queue until it is empty (local optimum) or work runs out.
    fn descend(&mut self) {
        while let Some(x) = self.queue.pop_front() {
            self.queued[x as usize] = false;
            if self.exhausted() {
                return;
            }
            if self.improve_from(x) {
                self.push(x);
            }
        }
    }

    fn try_two_opt(&mut self, i: usize, j: usize) -> bool {
        self.evals += 1;
        if i > j {
            return false;
        }
        let d = self.t.two_opt_delta(i, j);
        if d < -EPS {
            self.t.two_opt_apply(i, j);
            self.evals += ((j - i) / 8) as u64;
            self.log(Undo::TwoOpt(i, j), d);
            self.push_around(i as isize - 1);
            self.push_around(j as isize + 1);
            self.push_pos(i as isize);
            self.push_pos(j as isize);
            return true;
        }
        false
    }

    /// Applies an Or-opt move and journals its inverse; returns the segment's new start.
    fn apply_or(&mut self, i: usize, j: usize, p: isize, rev: bool, delta: f64) -> usize {
        let len = j - i + 1;
        self.t.or_apply(i, j, p, rev);
        let (lo, hi) = if p < i as isize { ((p + 1) as usize, j) } else { (i, p as usize) };
        self.evals += ((hi - lo) / 8) as u64;
        let (new_i, inverse) = if p < i as isize {
            let ni = (p + 1) as usize;
            (ni, Undo::Or(ni, ni + len - 1, j as isize, rev))
        } else {
            let ni = p as usize + 1 - len;
            (ni, Undo::Or(ni, p as usize, i as isize - 1, rev))
        };
        self.log(inverse, delta);
        new_i
    }

    /// Or-opt into the gap after `p`; `only` restricts the orientation tried.
    fn try_or(&mut self, i: usize, j: usize, p: isize, only: Option<bool>) -> bool {
        let n = self.t.order.len() as isize;
        if p >= i as isize - 1 && p <= j as isize || p < -1 || p >= n {
            return false;
        }
        if i == j && self.t.p.closed[self.t.order[i] as usize] {
            return self.try_move_loop(i, p);
        }
        for rev in [false, true] {
            if only.is_some_and(|r| r != rev) {
                continue;
            }
            self.evals += 1;
            let d = self.t.or_delta(i, j, p, rev);
            if d < -EPS {
                let len = j - i + 1;
                let old_gap = if p < i as isize { j as isize + 1 } else { i as isize - 1 };
                let new_i = self.apply_or(i, j, p, rev, d);
                self.push_around(new_i as isize - 1);
                self.push_around((new_i + len) as isize);
                self.push_around(old_gap);
                return true;
            }
        }
        false
    }

    /// Moves the loop at position `i` into the gap after `p`, entering it at the vertex
    /// best for its new neighbours (moving and rotating separately can miss this).
    fn try_move_loop(&mut self, i: usize, p: isize) -> bool {
        let s = self.t.order[i] as usize;
        let pts = &self.t.p.pts[s];
        let a = self.t.ex_at(i as isize - 1);
        let b = self.t.en_at(i as isize + 1);
        let cur = pts[self.t.entry_v[s] as usize];
        let removal = dist(a, cur) + dopt(cur, b) - dopt(a, b);
        let c = self.t.ex_at(p);
        let e = self.t.en_at(p + 1);
        let mut best = (f64::INFINITY, 0usize);
        for (v, &q) in pts[..pts.len() - 1].iter().enumerate() {
            let d = dist(c, q) + dopt(q, e);
            if d < best.0 {
                best = (d, v);
            }
        }
        self.evals += 1 + pts.len() as u64 / 8;
        let delta = best.0 - dopt(c, e) - removal;
        if delta < -EPS {
            let old_v = self.t.entry_v[s];
            self.log(Undo::Entry(s as u32, old_v), 0.0);
            self.t.set_entry(s, best.1 as u32);
            let old_gap = if p < i as isize { i as isize + 1 } else { i as isize - 1 };
            let new_i = self.apply_or(i, i, p, false, delta);
            self.push_around(new_i as isize);
            self.push_around(old_gap);
            return true;
        }
        false
    }

    fn improve_from(&mut self, x: u32) -> bool {
        let n = self.t.order.len();
        let k = self.t.pos[x as usize] as usize;
        // Open-path end moves: prefix reversal (home → exit(x)), suffix reversals.
        if self.try_two_opt(0, k) || self.try_two_opt(k + 1, n - 1) || self.try_two_opt(k, n - 1) {
            return true;
        }
        if self.t.p.closed[x as usize] {
            let old_v = self.t.entry_v[x as usize];
            let gain = self.t.rotate_loop(x);
            self.evals += 1 + self.t.p.pts[x as usize].len() as u64 / 8;
            if gain > EPS {
                self.log(Undo::Entry(x, old_v), -gain);
                self.push_around(k as isize);
                return true;
            }
            self.t.set_entry(x as usize, old_v);
        }
        for ci in 0..self.near[x as usize].len() {
            let c = self.near[x as usize][ci];
            let k = self.t.pos[x as usize] as usize;
            let m = self.t.pos[c as usize] as usize;
            // 2-opt making x and c adjacent through their exits, then their entries.
            let moved = if k < m {
                self.try_two_opt(k + 1, m) || (m > 0 && self.try_two_opt(k, m - 1))
            } else {
                self.try_two_opt(m + 1, k) || (k > 0 && self.try_two_opt(m, k - 1))
            };
            if moved {
                return true;
            }
            // Or-opt: segments of 1–3 strokes starting or ending at x, into a gap next to c.
            for len in 1..=3usize {
                for (which, (i, j)) in
                    [(k, k + len - 1), (k.wrapping_sub(len - 1), k)].into_iter().enumerate()
                {
                    if j >= n || i > j || (len == 1 && which == 1) {
                        continue;
                    }
                    if m >= i && m <= j {
                        continue;
                    }
                    // Only the insertions that make x's free end touch c: x first →
                    // after c forward or before c reversed; x last → the other two.
                    let m = m as isize;
                    let first = which == 0;
                    if self.try_or(i, j, m, Some(!first)) || self.try_or(i, j, m - 1, Some(first)) {
                        return true;
                    }
                }
            }
        }
        false
    }
}

/// SplitMix64: a tiny, seedable generator so the perturbations are reproducible.
struct Rng(u64);
impl Rng {
    fn next(&mut self) -> u64 {
        self.0 = self.0.wrapping_add(0x9E37_79B9_7F4A_7C15);
        let mut z = self.0;
        z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
        z ^ (z >> 31)
    }
    fn below(&mut self, n: usize) -> usize {
        (self.next() % n as u64) as usize
    }
}

/// Pen-up cost of the edges entering positions `from..=to` (position −1 = home side).
fn local_cost(t: &Tour<'_>, from: usize, to: usize) -> f64 {
    (from..=to.min(t.order.len() - 1))
        .map(|k| dist(t.ex_at(k as isize - 1), t.entry(t.order[k])))
        .sum()
}

fn improve(t: &mut Tour<'_>, cfg: &OrderConfig) {
    let n = t.order.len();
    if n < 2 {
        return;
    }
    let budget_ms = cfg.time_budget.as_secs_f64() * 1e3;
    // Small inputs get a floor: their moves are cheap and their optimum is within reach.
    let max_evals = ((budget_ms * NOMINAL_EVALS_PER_MS as f64) as u64)
        .min(cfg.max_evals_per_stroke.saturating_mul(n as u64).max(MIN_EVALS));
    let start = Instant::now();
    let near = if max_evals > 0 {
        neighbour_lists(t.p, cfg.neighbours.max(1))
    } else {
        vec![Vec::new(); n]
    };
    let near_ms = start.elapsed().as_secs_f64() * 1e3;
    let mut s = Search {
        near,
        queue: t.order.iter().copied().collect(),
        queued: vec![true; n],
        evals: 0,
        max_evals,
        checks: 0,
        deadline: start + cfg.wall_clock_cap.unwrap_or(cfg.time_budget * SAFETY_FACTOR),
        out_of_time: false,
        gained: 0.0,
        journal: Vec::new(),
        journaling: false,
        t,
    };
    s.descend();
    let descent_evals = s.evals;
    // Iterated local search: a local double bridge (swap two adjacent short segments),
    // re-optimise around it, keep it only if the whole tour got shorter.
    let mut rng = Rng(cfg.seed);
    let (mut kicks, mut kept) = (0u64, 0u64);
    if n >= 4 {
        let max_seg = 10.min(n / 3).max(1);
        s.journaling = true;
        while !s.exhausted() {
            let l1 = 1 + rng.below(max_seg);
            let l2 = 1 + rng.below(max_seg);
            if l1 + l2 > n {
                continue;
            }
            let a = rng.below(n - l1 - l2 + 1);
            kicks += 1;
            s.journal.clear();
            s.gained = 0.0;
            s.kick(a, l1, l2);
            s.descend();
            if s.gained < -EPS {
                kept += 1;
            } else {
                s.rollback();
            }
        }
    }
    tracing::debug!(
        strokes = n,
        evals = s.evals,
        descent_evals,
        kicks,
        kept,
        near_ms,
        out_of_time = s.out_of_time,
        ms = start.elapsed().as_secs_f64() * 1e3,
        "stroke order search"
    );
}

// ---- exact ----------------------------------------------------------------------------

/// Held–Karp over (set of drawn strokes, last stroke × entry option). Exact for the same
/// move set as the heuristic: any order, either direction, any loop entry vertex.
fn held_karp<'a>(p: &'a Problem<'a>) -> Tour<'a> {
    let n = p.pts.len();
    // Options: (stroke, entry point, exit point, option).
    let mut opts: Vec<(usize, Point, Point, u32)> = Vec::new();
    for (s, pts) in p.pts.iter().enumerate() {
        if p.closed[s] {
            for (v, &q) in pts[..p.loop_len(s)].iter().enumerate() {
                opts.push((s, q, q, v as u32));
            }
        } else {
            opts.push((s, pts[0], pts[pts.len() - 1], 0));
            opts.push((s, pts[pts.len() - 1], pts[0], 1));
        }
    }
    let no = opts.len();
    let full = (1usize << n) - 1;
    let mut dp = vec![f64::INFINITY; (full + 1) * no];
    let mut from = vec![u32::MAX; (full + 1) * no];
    for (o, opt) in opts.iter().enumerate() {
        dp[(1 << opt.0) * no + o] = dist(p.home, opt.1);
    }
    for mask in 1..=full {
        for o in 0..no {
            let cur = dp[mask * no + o];
            if !cur.is_finite() || mask & (1 << opts[o].0) == 0 {
                continue;
            }
            for (q, qo) in opts.iter().enumerate() {
                if mask & (1 << qo.0) != 0 {
                    continue;
                }
                let nm = mask | (1 << qo.0);
                let c = cur + dist(opts[o].2, qo.1);
                if c < dp[nm * no + q] {
                    dp[nm * no + q] = c;
                    from[nm * no + q] = o as u32;
                }
            }
        }
    }
    let mut best = (f64::INFINITY, 0usize);
    for o in 0..no {
        if dp[full * no + o] < best.0 {
            best = (dp[full * no + o], o);
        }
    }
    let mut seq = Vec::with_capacity(n);
    let (mut mask, mut o) = (full, best.1);
    loop {
        seq.push(o);
        let prev = from[mask * no + o];
        mask &= !(1 << opts[o].0);
        if prev == u32::MAX {
            break;
        }
        o = prev as usize;
    }
    seq.reverse();
    let mut t = Tour::identity(p);
    t.order = seq.iter().map(|&o| opts[o].0 as u32).collect();
    for &o in &seq {
        let (s, _, _, opt) = opts[o];
        if p.closed[s] {
            t.set_entry(s, opt);
        } else {
            t.flip[s] = opt == 1;
        }
    }
    t.fix_pos(0, n - 1);
    t
}

#[cfg(test)]
mod tests {
    use super::*;

    fn seg(a: Point, b: Point) -> Polyline {
        vec![a, b]
    }

    #[test]
    fn empty_and_single() {
        let o = order_strokes(vec![], [0.0, 0.0], &OrderConfig::default());
        assert!(o.strokes.is_empty());
        assert_eq!(o.pen_lifts, 0);
        let o =
            order_strokes(vec![seg([10.0, 0.0], [1.0, 0.0])], [0.0, 0.0], &OrderConfig::default());
        assert_eq!(o.strokes, vec![seg([1.0, 0.0], [10.0, 0.0])]);
        assert_eq!(o.pen_up, 1.0);
        assert_eq!(o.pen_up_input, 10.0);
    }

    #[test]
    fn loop_is_entered_at_its_nearest_vertex() {
        let sq = vec![[10.0, 10.0], [20.0, 10.0], [20.0, 20.0], [10.0, 20.0], [10.0, 10.0]];
        let o = order_strokes(vec![sq], [25.0, 25.0], &OrderConfig::default());
        assert_eq!(o.strokes[0][0], [20.0, 20.0]);
        assert_eq!(o.strokes[0][4], [20.0, 20.0]);
        assert_eq!(o.strokes[0].len(), 5);
    }

    #[test]
    fn join_tolerance_merges_touching_strokes() {
        let strokes = vec![seg([0.0, 0.0], [5.0, 0.0]), seg([5.1, 0.0], [9.0, 0.0])];
        let cfg = OrderConfig { join_tolerance: Some(0.5), ..OrderConfig::default() };
        let o = order_strokes(strokes, [0.0, 0.0], &cfg);
        assert_eq!(o.strokes.len(), 1);
        assert_eq!(o.pen_lifts, 0);
        assert!(o.pen_up.abs() < 1e-12);
    }

    #[test]
    fn rejected_kicks_roll_back_exactly() {
        let mut rng = Rng(11);
        let mut strokes = Vec::new();
        for k in 0..60 {
            let mut f = || (rng.next() % 1000) as f64 / 10.0;
            if k % 4 == 0 {
                let (x, y) = (f(), f());
                strokes.push(vec![[x, y], [x + 3.0, y], [x + 3.0, y + 3.0], [x, y]]);
            } else {
                strokes.push(vec![[f(), f()], [f(), f()]]);
            }
        }
        let p = Problem::new(&strokes, [0.0, 0.0]);
        let mut t = greedy(&p);
        let n = t.order.len();
        let mut s = Search {
            near: neighbour_lists(&p, 8),
            queue: VecDeque::new(),
            queued: vec![false; n],
            evals: 0,
            max_evals: u64::MAX,
            checks: 0,
            deadline: Instant::now() + Duration::from_secs(60),
            out_of_time: false,
            gained: 0.0,
            journal: Vec::new(),
            journaling: true,
            t: &mut t,
        };
        for (a, l1, l2) in [(0, 5, 7), (10, 1, 1), (30, 20, 10), (50, 3, 7)] {
            let saved = (s.t.order.clone(), s.t.flip.clone(), s.t.entry_v.clone());
            let before = s.t.cost();
            s.journal.clear();
            s.gained = 0.0;
            s.kick(a, l1, l2);
            s.descend();
            assert!((s.t.cost() - before - s.gained).abs() < 1e-6, "journaled gain is exact");
            s.rollback();
            assert_eq!((s.t.order.clone(), s.t.flip.clone(), s.t.entry_v.clone()), saved);
            for (k, &x) in s.t.order.iter().enumerate() {
                assert_eq!(s.t.pos[x as usize] as usize, k);
            }
        }
    }

    #[test]
    fn local_search_moves_are_consistent_with_cost() {
        // Random open and closed strokes; every applied delta must match the recomputed cost.
        let mut rng = Rng(7);
        let mut strokes = Vec::new();
        for k in 0..40 {
            let mut f = || (rng.next() % 1000) as f64 / 10.0;
            if k % 5 == 0 {
                let (x, y) = (f(), f());
                strokes.push(vec![[x, y], [x + 3.0, y], [x + 3.0, y + 3.0], [x, y]]);
            } else {
                strokes.push(vec![[f(), f()], [f(), f()]]);
            }
        }
        let p = Problem::new(&strokes, [0.0, 0.0]);
        let mut t = Tour::identity(&p);
        for (i, j) in [(0, 5), (3, 39), (10, 10), (0, 39)] {
            let before = t.cost();
            let d = t.two_opt_delta(i, j);
            t.two_opt_apply(i, j);
            assert!((t.cost() - before - d).abs() < 1e-9);
        }
        for (i, j, q, rev) in
            [(2, 4, 20, false), (30, 31, 5, true), (0, 0, 39, true), (7, 9, -1, false)]
        {
            let before = t.cost();
            let d = t.or_delta(i, j, q, rev);
            t.or_apply(i, j, q, rev);
            assert!((t.cost() - before - d).abs() < 1e-9, "or-opt {i} {j} {q} {rev}");
            for (k, &s) in t.order.iter().enumerate() {
                assert_eq!(t.pos[s as usize] as usize, k);
            }
        }
    }
}
