//! Timing the drawing's stop-to-stop pieces. Each piece is timed from rest to rest and needs
//! nothing from any other, so a long drawing's pieces are timed on two threads, each piece into
//! its own part of the grid. The result is the same to the bit as timing them one after the
//! other. [`two_threads`] also decides when the planner samples a drawing in two halves at
//! once and measures its deviation beside the stop-and-go baseline.

use std::sync::{Mutex, OnceLock, PoisonError};

use super::Piece;
use crate::model::Joints;
use crate::motion::budget::PlanBudget;
use crate::timing::{self, Profile, SplineData, Stuck, TimingLimits};

/// Grid points from which a drawing is planned on two threads. Below it a second thread would
/// save little: a portrait has 2,000–4,300 grid points and is planned in a few milliseconds.
pub(super) const PARALLEL_GRID: usize = 8_000;

/// What timing reads, grid-wide.
pub(super) struct Grid<'a> {
    pub s: &'a [f64],
    pub q: &'a [Joints],
    /// dq/ds at grid point k, from the path's own tangent there (worked out while timing, so
    /// on both threads when there are two).
    pub joint_tangent: &'a (dyn Fn(usize) -> Joints + Sync),
    pub kappa: &'a [f64],
    pub cap: &'a [f64],
}

/// What timing writes, over the same grid points as [`Grid`] from `offset` on: the time of
/// each point from its piece's start, ṡ², dq/ds and the maximum velocity curve.
pub(super) struct Out<'a> {
    pub offset: usize,
    pub t: &'a mut [f64],
    pub x: &'a mut [f64],
    pub m: &'a mut [Joints],
    pub mvc: &'a mut [f64],
}

impl<'a> Out<'a> {
    /// The grid points from `at` (absolute) on, leaving `self` the ones before.
    fn split_off(&mut self, at: usize) -> Out<'a> {
        let k = at - self.offset;
        let (t, t2) = std::mem::take(&mut self.t).split_at_mut(k);
        let (x, x2) = std::mem::take(&mut self.x).split_at_mut(k);
        let (m, m2) = std::mem::take(&mut self.m).split_at_mut(k);
        let (mvc, mvc2) = std::mem::take(&mut self.mvc).split_at_mut(k);
        (self.t, self.x, self.m, self.mvc) = (t, x, m, mvc);
        Out { offset: at, t: t2, x: x2, m: m2, mvc: mvc2 }
    }
}

/// Why the pieces could not all be timed: the first piece, in drawing order, that could not.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(super) enum PiecesError {
    Stuck { piece: usize, stuck: Stuck },
    Cancelled,
}

/// Per-thread working memory of the timing pass.
#[derive(Debug, Default)]
pub(super) struct Scratch {
    pub spline: SplineData,
    pub profile: Profile,
}

/// Times every piece into `out`, on two threads if `two` ([`two_threads`] says when that
/// pays). `scratch` is the calling thread's working memory.
pub(super) fn time_all(
    pieces: &[Piece],
    grid: &Grid<'_>,
    mut out: Out<'_>,
    lim: &TimingLimits,
    budget: &PlanBudget<'_>,
    scratch: &mut Scratch,
    two: bool,
) -> Result<(), PiecesError> {
    if !two {
        for (i, pc) in pieces.iter().enumerate() {
            if budget.check_cancelled().is_err() {
                return Err(PiecesError::Cancelled);
            }
            time_one(i, pc, grid, &mut out, lim, scratch)?;
        }
        return Ok(());
    }
    // Each piece with its own part of the output, longest first, so that the two threads end
    // together whatever the mix of long and short pieces (one piece can hold a third of a
    // drawing's grid).
    let mut jobs = Vec::with_capacity(pieces.len());
    for (i, pc) in pieces.iter().enumerate().rev() {
        jobs.push((i, *pc, out.split_off(pc.start)));
    }
    jobs.sort_by_key(|(_, pc, _)| std::cmp::Reverse(pc.end - pc.start));
    let queue = Mutex::new(jobs.into_iter());
    let worker = |scratch: &mut Scratch| -> Result<(), PiecesError> {
        let mut first_stuck: Result<(), PiecesError> = Ok(());
        loop {
            let Some((i, pc, mut part)) =
                queue.lock().unwrap_or_else(PoisonError::into_inner).next()
            else {
                return first_stuck;
            };
            if budget.check_cancelled().is_err() {
                return Err(PiecesError::Cancelled);
            }
            // The error to report is the first piece's in drawing order, so the rest are
            // still timed.
            if let Err(e) = time_one(i, &pc, grid, &mut part, lim, scratch) {
                first_stuck = Err(match first_stuck {
                    Ok(()) => e,
                    Err(old) => earlier(old, e),
                });
            }
        }
    };
    let (mine, theirs) = both(|| worker(scratch), || worker(&mut Scratch::default()));
    match (mine, theirs) {
        (Err(PiecesError::Cancelled), _) | (_, Err(PiecesError::Cancelled)) => {
            Err(PiecesError::Cancelled)
        }
        (Err(a), Err(b)) => Err(earlier(a, b)),
        (r, Ok(())) | (Ok(()), r) => r,
    }
}

/// Runs `here` on this thread and `there` on a second one at the same time, and returns both
/// answers. Should no thread start (the process is at its limit), `there` runs here after
/// `here`: planning is slower then, never refused.
pub(super) fn both<A, B: Send>(
    here: impl FnOnce() -> A,
    there: impl FnOnce() -> B + Send,
) -> (A, B) {
    let slot = Mutex::new(Some(there));
    // Borrows `slot` only, so it is `Copy`: one copy goes to the thread, the other is kept for
    // the fallback, and whichever runs first takes `there`.
    let run = || slot.lock().unwrap_or_else(PoisonError::into_inner).take().map(|f| f());
    std::thread::scope(|sc| {
        let spawned = std::thread::Builder::new().name("plan-2".into()).spawn_scoped(sc, run);
        let a = here();
        let b = match spawned {
            // A panic on the second thread is a bug in the planner, not bad input: pass it on.
            Ok(h) => h.join().unwrap_or_else(|p| std::panic::resume_unwind(p)),
            Err(_) => run(),
        };
        (a, b.expect("`there` runs exactly once"))
    })
}

/// Of two pieces that could not be timed, the one drawn first.
fn earlier(a: PiecesError, b: PiecesError) -> PiecesError {
    match (a, b) {
        (PiecesError::Stuck { piece: pa, .. }, PiecesError::Stuck { piece: pb, .. }) if pb < pa => {
            b
        }
        _ => a,
    }
}

/// Whether a drawing of `grid_len` grid points is worth a second thread, and `budget` allows
/// one.
pub(super) fn two_threads(grid_len: usize, budget: &PlanBudget<'_>) -> bool {
    let two = !budget.one_thread && grid_len >= PARALLEL_GRID && threads() >= 2;
    #[cfg(test)]
    USED_TWO.with(|c| c.set(c.get() || two));
    two
}

#[cfg(test)]
thread_local! {
    /// Whether a plan made on this thread has used a second thread.
    pub(super) static USED_TWO: std::cell::Cell<bool> = const { std::cell::Cell::new(false) };
}

/// Cores this process may use, looked up once (the lookup reads cgroup files).
pub(super) fn threads() -> usize {
    static N: OnceLock<usize> = OnceLock::new();
    *N.get_or_init(|| std::thread::available_parallelism().map_or(1, |n| n.get()))
}

/// Times piece `i`, `pc`, into `out` (which holds at least its grid points).
fn time_one(
    i: usize,
    pc: &Piece,
    grid: &Grid<'_>,
    out: &mut Out<'_>,
    lim: &TimingLimits,
    scratch: &mut Scratch,
) -> Result<(), PiecesError> {
    let Scratch { spline, profile } = scratch;
    let r = pc.start..pc.end;
    let tangents = r.clone().map(grid.joint_tangent);
    timing::spline_with_tangents(&grid.s[r.clone()], &grid.q[r.clone()], tangents, spline);
    timing::time_piece(
        &grid.s[r.clone()],
        &grid.kappa[r.clone()],
        spline,
        lim,
        &grid.cap[r.clone()],
        profile,
    )
    .map_err(|stuck| PiecesError::Stuck { piece: i, stuck })?;
    let o = pc.start - out.offset..pc.end - out.offset;
    out.t[o.clone()].copy_from_slice(&profile.t);
    out.x[o.clone()].copy_from_slice(&profile.x);
    out.m[o.clone()].copy_from_slice(&spline.m);
    // A piece of one point has no curve (and no interval to count it in).
    if profile.mvc.len() == o.len() {
        out.mvc[o].copy_from_slice(&profile.mvc);
    } else {
        out.mvc[o].fill(0.0);
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::model::JOINTS;

    type Drawing = (Vec<Piece>, Vec<f64>, Vec<Joints>, Vec<Joints>);

    /// Pieces of 3 to 3,000 points along curved joint paths, with their tangents; the ones in
    /// `stuck` jump in q halfway, which no speed above zero can pass.
    fn drawing(stuck: &[usize]) -> Drawing {
        let (mut pieces, mut s, mut q, mut mq) = (Vec::new(), Vec::new(), Vec::new(), Vec::new());
        for (i, n) in [3000, 3, 700, 1, 2500, 40, 1800, 900].into_iter().enumerate() {
            let start = s.len();
            for k in 0..n {
                let v = k as f64 * 0.002;
                s.push(v);
                let jump = if stuck.contains(&i) && k >= n / 2 { 1e10 } else { 0.0 };
                let c = |j: usize| 9.0 + j as f64 + i as f64;
                q.push(std::array::from_fn(|j| (v * c(j)).sin() * 0.3 + v * 0.1 * j as f64 + jump));
                mq.push(std::array::from_fn(|j| (v * c(j)).cos() * 0.3 * c(j) + 0.1 * j as f64));
            }
            pieces.push(Piece { start, end: s.len() });
        }
        (pieces, s, q, mq)
    }

    type Timed = (Vec<f64>, Vec<f64>, Vec<Joints>, Vec<f64>);

    fn time(two: bool, stuck: &[usize]) -> (Result<(), PiecesError>, Timed) {
        let (pieces, s, q, mq) = drawing(stuck);
        let n = s.len();
        let (kappa, cap) = (vec![5.0; n], vec![0.25; n]);
        let lim = TimingLimits {
            velocity: [1.0; JOINTS],
            acceleration: [2.0; JOINTS],
            speed: 0.25,
            tool_accel: 2.0,
        };
        let mut o: Timed = (vec![0.0; n], vec![0.0; n], vec![[0.0; JOINTS]; n], vec![0.0; n]);
        let joint_tangent = |k: usize| mq[k];
        let grid = Grid { s: &s, q: &q, joint_tangent: &joint_tangent, kappa: &kappa, cap: &cap };
        let out = Out { offset: 0, t: &mut o.0, x: &mut o.1, m: &mut o.2, mvc: &mut o.3 };
        let r = time_all(
            &pieces,
            &grid,
            out,
            &lim,
            &PlanBudget::UNLIMITED,
            &mut Scratch::default(),
            two,
        );
        (r, o)
    }

    #[test]
    fn two_threads_time_every_piece_as_one_does_to_the_bit() {
        let (one, a) = time(false, &[]);
        let (two, b) = time(true, &[]);
        assert_eq!((one, two), (Ok(()), Ok(())));
        assert!(a.0.iter().zip(&b.0).all(|(x, y)| x.to_bits() == y.to_bits()), "times differ");
        assert!(a.1.iter().zip(&b.1).all(|(x, y)| x.to_bits() == y.to_bits()), "speeds differ");
        assert_eq!((a.2, a.3), (b.2, b.3));
        // Every piece was timed: each of more than one point ends after its start.
        let (pieces, ..) = drawing(&[]);
        assert!(pieces.iter().filter(|pc| pc.end - pc.start > 1).all(|pc| b.0[pc.end - 1] > 0.0));
    }

    #[test]
    fn the_first_piece_in_drawing_order_that_cannot_be_timed_is_the_one_reported() {
        // Piece 6 is long and is timed first on two threads; piece 2 is drawn before it.
        for two in [false, true] {
            let (r, _) = time(two, &[6, 2]);
            let Err(PiecesError::Stuck { piece, .. }) = r else { panic!("{r:?}") };
            assert_eq!(piece, 2, "two threads: {two}");
        }
    }
}
