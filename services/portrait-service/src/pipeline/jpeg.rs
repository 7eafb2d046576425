//! The JPEG structure, walked before libjpeg sees the file: how many scans, and whether the
//! entropy-coded data really holds every block (libjpeg only *warns* on a short file and pads
//! it with grey, so a photo cut in half with an end marker appended would decode "fine").
//!
//! Sequential scans are Huffman-decoded far enough to count their blocks (no IDCT, no pixels:
//! a table lookup per symbol); progressive files are bounded by their scan count and must
//! refine every coefficient of every component down to full precision.

/// What the walk found.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct JpegInfo {
    pub width: u32,
    pub height: u32,
    pub scans: usize,
    pub progressive: bool,
}

/// Why the structure is refused; the decoder turns it into a `corrupt_image` (or too large).
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum JpegError {
    #[error("the JPEG file is truncated")]
    Truncated,
    #[error("the JPEG file has {scans} scans (at most {max} are accepted)")]
    TooManyScans { scans: usize, max: usize },
    #[error("the JPEG structure is invalid: {0}")]
    Invalid(&'static str),
    /// Refused from the frame header, before any scan is read.
    #[error("the JPEG is {width}×{height} pixels")]
    TooLarge { width: u32, height: u32 },
}

#[derive(Clone, Copy, Default)]
struct Component {
    id: u8,
    h: u8,
    v: u8,
}

/// A Huffman table as a 16-bit lookup: entry = (code length, symbol), length 0 = no code.
struct Huffman {
    lut: Vec<(u8, u8)>,
}

impl Huffman {
    fn new(counts: &[u8; 16], symbols: &[u8]) -> Result<Huffman, JpegError> {
        let mut lut = vec![(0u8, 0u8); 1 << 16];
        let mut code: u32 = 0;
        let mut k = 0;
        for (i, &n) in counts.iter().enumerate() {
            let len = i as u32 + 1;
            for _ in 0..n {
                if code >= (1 << len) {
                    return Err(JpegError::Invalid("bad Huffman table"));
                }
                let sym = *symbols.get(k).ok_or(JpegError::Invalid("bad Huffman table"))?;
                let start = (code << (16 - len)) as usize;
                let end = ((code + 1) << (16 - len)) as usize;
                lut[start..end].fill((len as u8, sym));
                code += 1;
                k += 1;
            }
            code <<= 1;
        }
        Ok(Huffman { lut })
    }
}

/// Bits of one entropy-coded segment: byte stuffing undone; a marker ends the real bits.
struct Bits<'a> {
    data: &'a [u8],
    pos: usize,
    buf: u64,
    count: u32,
    /// Real (non-padding) bits in `buf`; below zero means a read went past a marker.
    real: i64,
    at_marker: bool,
}

impl<'a> Bits<'a> {
    fn new(data: &'a [u8], pos: usize) -> Self {
        Bits { data, pos, buf: 0, count: 0, real: 0, at_marker: false }
    }

    fn fill(&mut self) {
        while self.count <= 48 {
            let mut byte = 0u8;
            if !self.at_marker {
                match (self.data.get(self.pos), self.data.get(self.pos + 1)) {
                    (Some(0xFF), Some(0x00)) => {
                        byte = 0xFF;
                        self.pos += 2;
                        self.real += 8;
                    }
                    (Some(0xFF), _) | (None, _) => self.at_marker = true,
                    (Some(&b), _) => {
                        byte = b;
                        self.pos += 1;
                        self.real += 8;
                    }
                }
            }
            self.buf |= u64::from(byte) << (56 - self.count);
            self.count += 8;
        }
    }

    fn peek16(&mut self) -> u16 {
        self.fill();
        (self.buf >> 48) as u16
    }

    fn consume(&mut self, n: u32) -> Result<(), JpegError> {
        self.fill();
        self.buf <<= n;
        self.count -= n;
        self.real -= i64::from(n);
        if self.real < 0 { Err(JpegError::Truncated) } else { Ok(()) }
    }

    fn symbol(&mut self, t: &Huffman) -> Result<u8, JpegError> {
        let (len, sym) = t.lut[usize::from(self.peek16())];
        if len == 0 {
            // No such code: garbage, or zero padding read past a marker.
            return Err(if self.real < 16 {
                JpegError::Truncated
            } else {
                JpegError::Invalid("bad Huffman code")
            });
        }
        self.consume(u32::from(len))?;
        Ok(sym)
    }

    /// Drops the bits left in the buffer (the padding before a marker) and expects a restart
    /// marker at the read position.
    fn restart(&mut self) -> Result<(), JpegError> {
        let mut p = self.pos;
        while self.data.get(p) == Some(&0xFF) && self.data.get(p + 1) == Some(&0xFF) {
            p += 1;
        }
        match (self.data.get(p), self.data.get(p + 1)) {
            (Some(0xFF), Some(0xD0..=0xD7)) => {
                *self = Bits::new(self.data, p + 2);
                Ok(())
            }
            _ => Err(JpegError::Truncated),
        }
    }
}

fn block(bits: &mut Bits<'_>, dc: &Huffman, ac: &Huffman) -> Result<(), JpegError> {
    let s = bits.symbol(dc)?;
    if s > 16 {
        return Err(JpegError::Invalid("bad DC symbol"));
    }
    bits.consume(u32::from(s))?;
    let mut k = 1;
    while k < 64 {
        let rs = bits.symbol(ac)?;
        let (r, s) = (rs >> 4, rs & 15);
        if s == 0 {
            if r != 15 {
                break;
            }
            k += 16;
        } else {
            bits.consume(u32::from(s))?;
            k += usize::from(r) + 1;
        }
    }
    Ok(())
}

fn be16(b: &[u8], i: usize) -> Result<usize, JpegError> {
    match (b.get(i), b.get(i + 1)) {
        (Some(&h), Some(&l)) => Ok(usize::from(u16::from_be_bytes([h, l]))),
        _ => Err(JpegError::Truncated),
    }
}

/// Position of the next marker (other than stuffing and restarts) at or after `p`.
fn skip_entropy(b: &[u8], mut p: usize) -> Result<usize, JpegError> {
    while p + 1 < b.len() {
        if b[p] == 0xFF && !matches!(b[p + 1], 0x00 | 0xFF | 0xD0..=0xD7) {
            return Ok(p);
        }
        p += 1;
    }
    Err(JpegError::Truncated)
}

/// Walks the whole file from SOI to EOI; see the module comment.
pub fn walk(b: &[u8], max_scans: usize, max_pixels: u64) -> Result<JpegInfo, JpegError> {
    if !b.starts_with(&[0xFF, 0xD8]) {
        return Err(JpegError::Invalid("no start marker"));
    }
    let mut dc: [Option<Huffman>; 4] = [None, None, None, None];
    let mut ac: [Option<Huffman>; 4] = [None, None, None, None];
    let mut comps: Vec<Component> = Vec::new();
    let (mut width, mut height) = (0u32, 0u32);
    let mut sequential = false;
    let mut progressive = false;
    let mut restart_interval = 0usize;
    let mut scans = 0usize;
    // Progressive: for each component and coefficient, whether a scan finished it (Al = 0).
    let mut finished: Vec<[bool; 64]> = Vec::new();
    let mut p = 2;
    loop {
        while b.get(p) == Some(&0xFF) && b.get(p + 1) == Some(&0xFF) {
            p += 1;
        }
        if b.get(p) != Some(&0xFF) {
            return Err(if p >= b.len() {
                JpegError::Truncated
            } else {
                JpegError::Invalid("no marker")
            });
        }
        let marker = *b.get(p + 1).ok_or(JpegError::Truncated)?;
        p += 2;
        match marker {
            0xD9 => break,
            0x01 | 0xD0..=0xD7 => continue,
            _ => {}
        }
        let len = be16(b, p)?;
        if len < 2 || p + len > b.len() {
            return Err(if len < 2 {
                JpegError::Invalid("bad segment length")
            } else {
                JpegError::Truncated
            });
        }
        let seg = &b[p + 2..p + len];
        match marker {
            0xC0..=0xC2 => {
                if !comps.is_empty() {
                    return Err(JpegError::Invalid("two frame headers"));
                }
                if seg.len() < 6 {
                    return Err(JpegError::Invalid("short frame header"));
                }
                height = u32::from(u16::from_be_bytes([seg[1], seg[2]]));
                width = u32::from(u16::from_be_bytes([seg[3], seg[4]]));
                if u64::from(width) * u64::from(height) > max_pixels {
                    return Err(JpegError::TooLarge { width, height });
                }
                let n = usize::from(seg[5]);
                if n == 0 || n > 4 || seg.len() < 6 + 3 * n {
                    return Err(JpegError::Invalid("bad components"));
                }
                for c in seg[6..6 + 3 * n].chunks(3) {
                    let (h, v) = (c[1] >> 4, c[1] & 15);
                    if !(1..=4).contains(&h) || !(1..=4).contains(&v) {
                        return Err(JpegError::Invalid("bad sampling factors"));
                    }
                    comps.push(Component { id: c[0], h, v });
                }
                progressive = marker == 0xC2;
                sequential = !progressive;
                finished = vec![[false; 64]; n];
            }
            0xC3 | 0xC5..=0xC7 | 0xC9..=0xCB | 0xCD..=0xCF => {
                // Lossless, hierarchical and arithmetic-coded files: nobody's phone makes them.
                return Err(JpegError::Invalid("unsupported JPEG coding"));
            }
            0xC4 => {
                let mut s = seg;
                while !s.is_empty() {
                    if s.len() < 17 {
                        return Err(JpegError::Invalid("short Huffman table"));
                    }
                    let (class, slot) = (s[0] >> 4, usize::from(s[0] & 15));
                    let counts: [u8; 16] = s[1..17].try_into().unwrap_or([0; 16]);
                    let total: usize = counts.iter().map(|&c| usize::from(c)).sum();
                    if slot > 3 || class > 1 || s.len() < 17 + total {
                        return Err(JpegError::Invalid("bad Huffman table"));
                    }
                    let t = Huffman::new(&counts, &s[17..17 + total])?;
                    if class == 0 {
                        dc[slot] = Some(t)
                    } else {
                        ac[slot] = Some(t)
                    }
                    s = &s[17 + total..];
                }
            }
            0xDD => restart_interval = be16(seg, 0)?,
            0xDA => {
                scans += 1;
                if scans > max_scans {
                    return Err(JpegError::TooManyScans { scans, max: max_scans });
                }
                if comps.is_empty() || width == 0 || height == 0 {
                    return Err(JpegError::Invalid("scan before the frame header"));
                }
                let ns = usize::from(*seg.first().ok_or(JpegError::Invalid("short scan"))?);
                if ns == 0 || ns > comps.len() || seg.len() < 1 + 2 * ns + 3 {
                    return Err(JpegError::Invalid("bad scan header"));
                }
                let mut members = Vec::with_capacity(ns);
                for c in seg[1..1 + 2 * ns].chunks(2) {
                    let idx = comps
                        .iter()
                        .position(|k| k.id == c[0])
                        .ok_or(JpegError::Invalid("scan names an unknown component"))?;
                    members.push((idx, usize::from(c[1] >> 4), usize::from(c[1] & 15)));
                }
                let tail = &seg[1 + 2 * ns..];
                let (ss, se, al) = (usize::from(tail[0]), usize::from(tail[1]), tail[2] & 15);
                let data_start = p + len;
                if progressive {
                    if ss > se || se > 63 {
                        return Err(JpegError::Invalid("bad spectral selection"));
                    }
                    if al == 0 {
                        for &(idx, _, _) in &members {
                            finished[idx][ss..=se].fill(true);
                        }
                    }
                    p = skip_entropy(b, data_start)?;
                } else if sequential {
                    p = sequential_scan(
                        b,
                        data_start,
                        &comps,
                        &members,
                        width,
                        height,
                        restart_interval,
                        &dc,
                        &ac,
                    )?;
                }
                continue;
            }
            _ => {}
        }
        p += len;
    }
    if comps.is_empty() || scans == 0 {
        return Err(JpegError::Invalid("no image data"));
    }
    if progressive && finished.iter().any(|f| f.iter().any(|done| !done)) {
        // Later scans are missing: the file was cut.
        return Err(JpegError::Truncated);
    }
    Ok(JpegInfo { width, height, scans, progressive })
}

#[allow(clippy::too_many_arguments)]
fn sequential_scan(
    b: &[u8],
    start: usize,
    comps: &[Component],
    members: &[(usize, usize, usize)],
    width: u32,
    height: u32,
    restart_interval: usize,
    dc: &[Option<Huffman>; 4],
    ac: &[Option<Huffman>; 4],
) -> Result<usize, JpegError> {
    let hmax = u32::from(comps.iter().map(|c| c.h).max().unwrap_or(1));
    let vmax = u32::from(comps.iter().map(|c| c.v).max().unwrap_or(1));
    let mut units: Vec<(&Huffman, &Huffman)> = Vec::new();
    let mcus = if members.len() == 1 {
        let c = comps[members[0].0];
        let cw = (width * u32::from(c.h)).div_ceil(hmax);
        let ch = (height * u32::from(c.v)).div_ceil(vmax);
        u64::from(cw.div_ceil(8)) * u64::from(ch.div_ceil(8))
    } else {
        u64::from(width.div_ceil(8 * hmax)) * u64::from(height.div_ceil(8 * vmax))
    };
    for &(idx, td, ta) in members {
        let c = comps[idx];
        let (Some(Some(d)), Some(Some(a))) = (dc.get(td), ac.get(ta)) else {
            return Err(JpegError::Invalid("scan uses a missing Huffman table"));
        };
        let n = if members.len() == 1 { 1 } else { usize::from(c.h) * usize::from(c.v) };
        units.extend(std::iter::repeat_n((d, a), n));
    }
    let mut bits = Bits::new(b, start);
    for m in 0..mcus {
        if restart_interval > 0 && m > 0 && m % restart_interval as u64 == 0 {
            bits.restart()?;
        }
        for (d, a) in &units {
            block(&mut bits, d, a)?;
        }
    }
    skip_entropy(b, bits.pos)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn jpeg(w: u32, h: u32) -> Vec<u8> {
        let img =
            image::RgbImage::from_fn(w, h, |x, y| image::Rgb([(x * 7) as u8, (y * 3) as u8, 90]));
        let mut out = Vec::new();
        image::codecs::jpeg::JpegEncoder::new_with_quality(&mut out, 90)
            .encode_image(&img)
            .unwrap();
        out
    }

    #[test]
    fn a_whole_baseline_jpeg_walks_and_a_cut_one_does_not() {
        let full = jpeg(97, 61);
        let info = walk(&full, 64, u64::MAX).unwrap();
        assert_eq!((info.width, info.height, info.scans, info.progressive), (97, 61, 1, false));
        let mut cut = full[..full.len() / 2].to_vec();
        cut.extend_from_slice(&[0xFF, 0xD9]);
        assert_eq!(walk(&cut, 64, u64::MAX), Err(JpegError::Truncated));
        assert_eq!(walk(&full[..full.len() - 2], 64, u64::MAX), Err(JpegError::Truncated));
    }
}
