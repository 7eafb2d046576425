//! Fast binary thinning (Guo–Hall A1) to a one-pixel, 8-connected skeleton.
//!
//! OpenCV's `ximgproc::thinning` rescans the whole image, pixel by pixel, on every
//! sub-iteration, which is what makes it cost ~140 ms on a 1024² sketch. Here the rule is
//! evaluated 64 pixels at a time on bit-packed rows, and only on words next to a word
//! that changed in the last two sub-iterations (dense hair, where lines overlap, needs
//! ~20 sub-iterations; the rest of the sketch is done after ~6). A table-driven
//! pixel-at-a-time version of the same rule is kept as the test reference.

/// A binary image with a one-pixel background frame so neighbour reads need no bounds
/// checks. Bit 0 of `data[i]` is ink; the graph tracer keeps its flags in bits 1–7.
#[derive(Debug, Clone)]
pub struct Padded {
    pub width: usize,
    pub height: usize,
    pub data: Vec<u8>,
}

impl Padded {
    /// Ink = luminance strictly below `threshold` (dark lines on white paper).
    pub fn from_gray(img: &image::GrayImage, threshold: u8) -> Self {
        let (w, h) = (img.width() as usize, img.height() as usize);
        let pw = w + 2;
        let mut data = vec![0u8; pw * (h + 2)];
        let raw = img.as_raw();
        for y in 0..h {
            let src = &raw[y * w..(y + 1) * w];
            let dst = &mut data[(y + 1) * pw + 1..(y + 1) * pw + 1 + w];
            for (d, &s) in dst.iter_mut().zip(src) {
                *d = u8::from(s < threshold);
            }
        }
        Padded { width: pw, height: h + 2, data }
    }

    /// Offsets of P2..P9 (N, NE, E, SE, S, SW, W, NW), the order the thinning papers use.
    #[inline]
    pub fn ring(&self) -> [isize; 8] {
        let w = self.width as isize;
        [-w, -w + 1, 1, w + 1, w, w - 1, -1, -w - 1]
    }

    /// Bit k of the code is neighbour P(k+2).
    #[inline]
    pub fn code(&self, i: usize, ring: &[isize; 8]) -> u8 {
        let mut c = 0u8;
        for (k, &o) in ring.iter().enumerate() {
            c |= (self.data[(i as isize + o) as usize] & 1) << k;
        }
        c
    }

    pub fn count(&self) -> usize {
        self.data.iter().map(|&v| v as usize).sum()
    }
}

#[cfg(test)]
fn bit(code: u8, p: usize) -> bool {
    // p is the thinning papers' neighbour name 2..=9.
    code >> (p - 2) & 1 == 1
}

/// Guo–Hall algorithm A1 deletion tables for the two sub-iterations. Guo–Hall rather than
/// Zhang–Suen: Zhang–Suen erases 2×2 blocks and two-pixel diagonal lines completely, which
/// anti-aliased sketches produce at stroke ends.
#[cfg(test)]
fn guo_hall_tables() -> [[bool; 256]; 2] {
    let mut t = [[false; 256]; 2];
    for (sub, table) in t.iter_mut().enumerate() {
        for (code, slot) in table.iter_mut().enumerate() {
            let code = code as u8;
            let p = |k| u8::from(bit(code, k));
            let c = (!bit(code, 2) & (bit(code, 3) | bit(code, 4))) as u8
                + (!bit(code, 4) & (bit(code, 5) | bit(code, 6))) as u8
                + (!bit(code, 6) & (bit(code, 7) | bit(code, 8))) as u8
                + (!bit(code, 8) & (bit(code, 9) | bit(code, 2))) as u8;
            let n1 = (p(9) | p(2)) + (p(3) | p(4)) + (p(5) | p(6)) + (p(7) | p(8));
            let n2 = (p(2) | p(3)) + (p(4) | p(5)) + (p(6) | p(7)) + (p(8) | p(9));
            let n = n1.min(n2);
            let m = if sub == 0 {
                (p(6) | p(7) | (1 - p(9))) & p(8)
            } else {
                (p(2) | p(3) | (1 - p(5))) & p(4)
            };
            *slot = c == 1 && (2..=3).contains(&n) && m == 0;
        }
    }
    t
}

/// Number of 8-connected components formed by the set neighbours of a pixel, per code.
fn ring_components_table() -> [u8; 256] {
    // Ring positions as (dx, dy) in P2..P9 order.
    const POS: [(i32, i32); 8] =
        [(0, -1), (1, -1), (1, 0), (1, 1), (0, 1), (-1, 1), (-1, 0), (-1, -1)];
    let mut t = [0u8; 256];
    for (code, slot) in t.iter_mut().enumerate() {
        let mut seen = 0u8;
        let mut comps = 0;
        for start in 0..8 {
            if code >> start & 1 == 0 || seen >> start & 1 == 1 {
                continue;
            }
            comps += 1;
            let mut stack = vec![start];
            seen |= 1 << start;
            while let Some(a) = stack.pop() {
                for (b, pb) in POS.iter().enumerate() {
                    if code >> b & 1 == 1 && seen >> b & 1 == 0 {
                        let (dx, dy) = (POS[a].0 - pb.0, POS[a].1 - pb.1);
                        if dx.abs() <= 1 && dy.abs() <= 1 {
                            seen |= 1 << b;
                            stack.push(b);
                        }
                    }
                }
            }
        }
        *slot = comps;
    }
    t
}

/// Thins `img` in place to a one-pixel wide skeleton (Guo–Hall A1, parallel
/// sub-iterations). Returns the number of ink pixels before thinning (the ink area, used
/// to estimate the line width) and the skeleton pixels in raster order.
///
/// Bit-parallel: 64 pixels per `u64`, the deletion rule evaluated as boolean algebra on
/// shifted neighbour words. A pixel's deletability depends only on its 8-neighbourhood
/// and the sub-iteration's parity, so only words next to a word that changed in one of
/// the last two sub-iterations are evaluated again: after the first passes only the
/// thick blobs (where lines overlap) are still being peeled.
pub fn thin(img: &mut Padded) -> (usize, Vec<u32>) {
    let (w, h) = (img.width, img.height);
    let ww = w.div_ceil(64);
    let mut bits = vec![0u64; ww * h];
    let mut ink = 0usize;
    let mut active: Vec<u32> = Vec::new();
    for y in 1..h - 1 {
        let row = &img.data[y * w..(y + 1) * w];
        for (k, chunk) in row.chunks(64).enumerate() {
            let mut word = 0u64;
            for (b, &v) in chunk.iter().enumerate() {
                word |= u64::from(v) << b;
            }
            if word != 0 {
                bits[y * ww + k] = word;
                ink += word.count_ones() as usize;
                active.push((y * ww + k) as u32);
            }
        }
    }
    let mut stamp = vec![u32::MAX; bits.len()];
    let mut changed_prev: Vec<(u32, u64)> = active.iter().map(|&w| (w, u64::MAX)).collect();
    let mut changed: Vec<(u32, u64)> = Vec::new();
    let mut dels: Vec<(u32, u64)> = Vec::new();
    let mut t: u32 = 0;
    while !active.is_empty() {
        dels.clear();
        for &wi in &active {
            let m = deletable(&bits, ww, wi as usize, t & 1);
            if m != 0 {
                dels.push((wi, m));
            }
        }
        changed.clear();
        for &(wi, m) in &dels {
            bits[wi as usize] &= !m;
            changed.push((wi, m));
        }
        t += 1;
        active.clear();
        for &(wi, m) in changed.iter().chain(&changed_prev) {
            let (y, k) = ((wi as usize) / ww, (wi as usize) % ww);
            // Neighbour words to the side only see this change through the edge bits.
            let k0 = if m & 1 != 0 { k.saturating_sub(1) } else { k };
            let k1 = if m >> 63 != 0 { (k + 1).min(ww - 1) } else { k };
            for yy in y - 1..=y + 1 {
                for kk in k0..=k1 {
                    let j = yy * ww + kk;
                    if bits[j] != 0 && stamp[j] != t {
                        stamp[j] = t;
                        active.push(j as u32);
                    }
                }
            }
        }
        std::mem::swap(&mut changed, &mut changed_prev);
    }
    // Back to bytes for the sequential clean-up and the graph tracer.
    img.data.fill(0);
    let mut skeleton = Vec::new();
    for (wi, &word) in bits.iter().enumerate() {
        let mut m = word;
        while m != 0 {
            let b = m.trailing_zeros() as usize;
            m &= m - 1;
            let (y, x) = (wi / ww, (wi % ww) * 64 + b);
            let i = y * w + x;
            img.data[i] = 1;
            skeleton.push(i as u32);
        }
    }
    remove_staircases(img, &skeleton);
    skeleton.retain(|&i| img.data[i as usize] == 1);
    (ink, skeleton)
}

/// Guo–Hall deletion mask of word `wi` for sub-iteration parity `sub`.
#[inline]
fn deletable(bits: &[u64], ww: usize, wi: usize, sub: u32) -> u64 {
    let p = bits[wi];
    if p == 0 {
        return 0;
    }
    let k = wi % ww;
    let at = |j: usize| bits[j];
    // Row words: the word itself and its left/right neighbours (0 past the row ends).
    let row = |j: usize| -> (u64, u64, u64) {
        let l = if k > 0 { at(j - 1) } else { 0 };
        let r = if k + 1 < ww { at(j + 1) } else { 0 };
        (l, at(j), r)
    };
    // Bit x of west(...) is pixel x−1, of east(...) pixel x+1.
    let west = |(l, c, _): (u64, u64, u64)| (c << 1) | (l >> 63);
    let east = |(_, c, r): (u64, u64, u64)| (c >> 1) | (r << 63);
    let up = row(wi - ww);
    let mid = row(wi);
    let down = row(wi + ww);
    let (p2, p3, p4, p5) = (up.1, east(up), east(mid), east(down));
    let (p6, p7, p8, p9) = (down.1, west(down), west(mid), west(up));
    let exactly_one = |a: u64, b: u64, c: u64, d: u64| {
        let any = a | b | c | d;
        let two = (a & b) | (a & c) | (a & d) | (b & c) | (b & d) | (c & d);
        any & !two
    };
    let at_least_two =
        |a: u64, b: u64, c: u64, d: u64| (a & b) | (a & c) | (a & d) | (b & c) | (b & d) | (c & d);
    let c1 = exactly_one(!p2 & (p3 | p4), !p4 & (p5 | p6), !p6 & (p7 | p8), !p8 & (p9 | p2));
    let (a1, a2, a3, a4) = (p9 | p2, p3 | p4, p5 | p6, p7 | p8);
    let (b1, b2, b3, b4) = (p2 | p3, p4 | p5, p6 | p7, p8 | p9);
    // min(N1, N2) ∈ {2, 3}.
    let n_ok = at_least_two(a1, a2, a3, a4)
        & at_least_two(b1, b2, b3, b4)
        & !((a1 & a2 & a3 & a4) & (b1 & b2 & b3 & b4));
    let m = if sub == 0 { (p6 | p7 | !p9) & p8 } else { (p2 | p3 | !p5) & p4 };
    p & c1 & n_ok & !m
}

/// Pixel-at-a-time reference for [`thin`] (same algorithm, same result).
/// Returns the number of ink pixels
/// before thinning (the ink area, used to estimate the line width) and the skeleton
/// pixels in raster order.
///
/// A pixel's deletability depends only on its 8-neighbourhood and the sub-iteration's
/// parity, so once it has survived one sub-iteration of each parity it only needs another
/// look after a neighbour goes: candidates of sub-iteration t+1 are the ink neighbours of
/// the pixels deleted in sub-iterations t and t−1.
#[cfg(test)]
fn thin_scalar(img: &mut Padded) -> (usize, Vec<u32>) {
    let tables = guo_hall_tables();
    let ring = img.ring();
    let w = img.width;
    let h = img.height;
    // Start with the border: ink pixels with at least one background 8-neighbour.
    let mut border: Vec<u32> = Vec::new();
    let mut ink = 0usize;
    for y in 1..h - 1 {
        let row = &img.data[y * w..(y + 1) * w];
        for (x, &v) in row.iter().enumerate().take(w - 1).skip(1) {
            if v == 1 {
                ink += 1;
                let i = y * w + x;
                if img.code(i, &ring) != 0xFF {
                    border.push(i as u32);
                }
            }
        }
    }
    let mut stamp = vec![u32::MAX; img.data.len()];
    let mut touched_prev: Vec<u32> = border.clone();
    let mut touched: Vec<u32> = Vec::new();
    let mut cand: Vec<u32> = border;
    let mut delete: Vec<u32> = Vec::new();
    let mut t: u32 = 0;
    while !cand.is_empty() {
        let table = &tables[(t & 1) as usize];
        delete.clear();
        // Decide on the state before this sub-iteration (parallel semantics).
        for &i in &cand {
            if table[img.code(i as usize, &ring) as usize] {
                delete.push(i);
            }
        }
        for &i in &delete {
            img.data[i as usize] = 0;
        }
        touched.clear();
        for &i in &delete {
            for &o in &ring {
                let j = (i as isize + o) as usize;
                if img.data[j] == 1 {
                    touched.push(j as u32);
                }
            }
        }
        t += 1;
        cand.clear();
        for &j in touched.iter().chain(&touched_prev) {
            let ju = j as usize;
            if img.data[ju] == 1 && stamp[ju] != t {
                stamp[ju] = t;
                cand.push(j);
            }
        }
        std::mem::swap(&mut touched, &mut touched_prev);
    }
    let mut skeleton = pixels(img);
    remove_staircases(img, &skeleton);
    skeleton.retain(|&i| img.data[i as usize] == 1);
    (ink, skeleton)
}

/// Two 4-neighbours that touch each other: N&E, E&S, S&W or W&N (code bits 0, 2, 4, 6).
fn is_staircase(code: u8) -> bool {
    let (n, e, s, w) = (code & 1 != 0, code & 4 != 0, code & 16 != 0, code & 64 != 0);
    // Any vertical neighbour with any horizontal one.
    (n || s) && (e || w)
}

/// Deletes skeleton pixels that only make a 4-connected "staircase" (two 4-neighbours that
/// touch each other diagonally), so every remaining pixel of a curve has exactly two
/// neighbours and junctions are real ones. Only simple points (one neighbour component)
/// go, so connectivity is kept.
fn remove_staircases(img: &mut Padded, skeleton: &[u32]) {
    // `skeleton` is sorted, so the result does not depend on how the list grew.
    let comps = ring_components_table();
    let ring = img.ring();
    for &i in skeleton {
        let i = i as usize;
        if img.data[i] == 0 {
            continue;
        }
        let code = img.code(i, &ring);
        if comps[code as usize] == 1 && is_staircase(code) {
            img.data[i] = 0;
        }
    }
}

/// The skeleton pixels left by [`thin`], in raster order.
pub fn pixels(img: &Padded) -> Vec<u32> {
    img.data.iter().enumerate().filter(|(_, v)| **v == 1).map(|(i, _)| i as u32).collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    fn from_rows(rows: &[&str]) -> Padded {
        let h = rows.len() as u32;
        let w = rows[0].len() as u32;
        let img = image::GrayImage::from_fn(w, h, |x, y| {
            let c = rows[y as usize].as_bytes()[x as usize];
            image::Luma([if c == b'#' { 0 } else { 255 }])
        });
        Padded::from_gray(&img, 128)
    }

    #[test]
    fn bit_parallel_thinning_matches_the_pixel_reference() {
        let (img, _) = super::super::synth::portrait_like(300, 5);
        let mut a = Padded::from_gray(&img, 128);
        let mut b = a.clone();
        let ra = thin(&mut a);
        let rb = thin_scalar(&mut b);
        assert_eq!(ra, rb);
        assert_eq!(a.data, b.data);
        // Widths that straddle word boundaries.
        for w in [63u32, 64, 65, 130] {
            let img = image::GrayImage::from_fn(w, 20, |x, y| {
                image::Luma([if (5..15).contains(&y) && x > 1 && x + 2 < w { 0 } else { 255 }])
            });
            let mut a = Padded::from_gray(&img, 128);
            let mut b = a.clone();
            assert_eq!(thin(&mut a), thin_scalar(&mut b), "width {w}");
        }
    }

    #[test]
    fn thick_bar_thins_to_one_pixel_line() {
        let mut img = from_rows(&[
            "..............",
            ".############.",
            ".############.",
            ".############.",
            ".############.",
            ".############.",
            "..............",
        ]);
        let (ink, px) = thin(&mut img);
        assert_eq!(ink, 60);
        assert_eq!(px, pixels(&img));
        assert!(px.len() >= 8, "skeleton too short: {}", px.len());
        // One pixel thick: no column holds two skeleton pixels.
        let mut cols = std::collections::HashMap::new();
        for &i in &px {
            *cols.entry(i as usize % img.width).or_insert(0) += 1;
        }
        assert!(cols.values().all(|&c| c == 1), "{cols:?}");
    }

    #[test]
    fn small_blocks_and_thin_diagonals_survive() {
        let mut block = from_rows(&["....", ".##.", ".##.", "...."]);
        thin(&mut block);
        assert!(block.count() >= 1);
        let mut diag =
            from_rows(&["........", ".##.....", "..##....", "...##...", "....##..", "........"]);
        thin(&mut diag);
        assert!(diag.count() >= 4, "diagonal eroded to {}", diag.count());
    }

    #[test]
    fn skeleton_pixels_of_a_curve_have_two_neighbours() {
        let mut img = from_rows(&[
            "...........",
            ".###.......",
            ".####......",
            "..####.....",
            "...######..",
            ".....#####.",
            "...........",
        ]);
        thin(&mut img);
        let ring = img.ring();
        let px = pixels(&img);
        let degrees: Vec<u32> =
            px.iter().map(|&i| img.code(i as usize, &ring).count_ones()).collect();
        assert_eq!(degrees.iter().filter(|&&d| d == 1).count(), 2, "{degrees:?}");
        assert!(degrees.iter().all(|&d| d <= 2), "{degrees:?}");
    }
}
