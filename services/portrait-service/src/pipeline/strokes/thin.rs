//! Fast binary thinning (Guo–Hall, table driven) to a one-pixel, 8-connected skeleton.
//!
//! OpenCV's `ximgproc::thinning` rescans the whole image on every sub-iteration, which is
//! what makes it cost ~140 ms on a 1024² sketch. Here only *border* pixels are ever
//! examined: a pixel whose 8 neighbours are all ink can never be deleted, so the work
//! list starts as the ink boundary and grows only by the pixels that a deletion exposes.
//! Each pixel's deletability is one lookup in a 256-entry table per sub-iteration.

/// A binary image with a one-pixel background frame so neighbour reads need no bounds
/// checks. `data[i]` is 1 for ink.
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
            c |= self.data[(i as isize + o) as usize] << k;
        }
        c
    }

    pub fn count(&self) -> usize {
        self.data.iter().map(|&v| v as usize).sum()
    }
}

fn bit(code: u8, p: usize) -> bool {
    // p is the thinning papers' neighbour name 2..=9.
    code >> (p - 2) & 1 == 1
}

/// Guo–Hall algorithm A1 deletion tables for the two sub-iterations. Guo–Hall rather than
/// Zhang–Suen: Zhang–Suen erases 2×2 blocks and two-pixel diagonal lines completely, which
/// anti-aliased sketches produce at stroke ends.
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
                for b in 0..8 {
                    if code >> b & 1 == 1 && seen >> b & 1 == 0 {
                        let (dx, dy) = (POS[a].0 - POS[b].0, POS[a].1 - POS[b].1);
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

/// Thins `img` in place to a one-pixel wide skeleton. Returns the number of ink pixels
/// before thinning (the ink area, used to estimate the line width) and the skeleton
/// pixels in raster order.
pub fn thin(img: &mut Padded) -> (usize, Vec<u32>) {
    let tables = guo_hall_tables();
    let ring = img.ring();
    let w = img.width;
    let h = img.height;
    // Border list: ink pixels with at least one background 8-neighbour.
    let mut border: Vec<u32> = Vec::new();
    let mut listed = vec![false; img.data.len()];
    let mut ink = 0usize;
    for y in 1..h - 1 {
        for x in 1..w - 1 {
            let i = y * w + x;
            if img.data[i] == 1 {
                ink += 1;
                if img.code(i, &ring) != 0xFF {
                    border.push(i as u32);
                    listed[i] = true;
                }
            }
        }
    }
    let mut delete: Vec<u32> = Vec::new();
    let mut idle_subiterations = 0;
    let mut sub = 0;
    while idle_subiterations < 2 {
        let table = &tables[sub];
        delete.clear();
        // Decide on the state before this sub-iteration (parallel semantics), keep the
        // survivors in the list.
        border.retain(|&i| {
            let i = i as usize;
            if table[img.code(i, &ring) as usize] {
                delete.push(i as u32);
                false
            } else {
                true
            }
        });
        for &i in &delete {
            img.data[i as usize] = 0;
        }
        for &i in &delete {
            for &o in &ring {
                let j = (i as isize + o) as usize;
                if img.data[j] == 1 && !listed[j] {
                    listed[j] = true;
                    border.push(j as u32);
                }
            }
        }
        idle_subiterations = if delete.is_empty() { idle_subiterations + 1 } else { 0 };
        sub ^= 1;
    }
    border.sort_unstable();
    remove_staircases(img, &border);
    border.retain(|&i| img.data[i as usize] == 1);
    (ink, border)
}

/// Deletes skeleton pixels that only make a 4-connected "staircase" (two 4-neighbours that
/// touch each other diagonally), so every remaining pixel of a curve has exactly two
/// neighbours and junctions are real ones. Only simple points (one neighbour component)
/// go, so connectivity is kept.
fn remove_staircases(img: &mut Padded, skeleton: &[u32]) {
    // `skeleton` is sorted, so the result does not depend on how the list grew.
    let comps = ring_components_table();
    let ring = img.ring();
    // 4-neighbour pairs that touch: N&E, E&S, S&W, W&N (bits 0,2,4,6 of the code).
    const PAIRS: [u8; 4] = [0b0000_0101, 0b0001_0100, 0b0101_0000, 0b0100_0001];
    for &i in skeleton {
        let i = i as usize;
        if img.data[i] == 0 {
            continue;
        }
        let code = img.code(i, &ring);
        if comps[code as usize] == 1 && PAIRS.iter().any(|&p| code & p == p) {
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
