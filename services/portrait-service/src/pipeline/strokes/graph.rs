//! Skeleton → stroke graph → polylines: split at junctions, prune spurs, contract the
//! doubled junctions thinning leaves at crossings, pass straight through junctions where
//! two branches continue each other, and bridge small gaps between stroke ends.

use super::geom::dist;
use super::thin::Padded;
use crate::pipeline::Point;

const NONE: u32 = u32::MAX;
const INK: u8 = 1;
const NODE: u8 = 2;
const VISITED: u8 = 4;

/// Tuning of the graph stage, in sketch pixels / degrees.
#[derive(Debug, Clone, Copy)]
pub struct GraphConfig {
    /// Line width estimate (ink area / skeleton length), drives spur and junction sizes.
    pub width: f64,
    /// Spurs (end branches at a junction) shorter than `max(min_spur_px, spur_widths * width)` go.
    pub spur_widths: f64,
    pub min_spur_px: f64,
    /// Two branches pass straight through a junction when they bend by less than this.
    pub max_turn_deg: f64,
    /// Stroke ends closer than this are joined when they point at each other.
    pub join_gap_px: f64,
}

/// A traced stroke before smoothing: pixel-centre points, closed when first == last.
pub type Chain = Vec<Point>;

struct Edge {
    a: u32,
    b: u32,
    pts: Vec<Point>,
    len: f64,
    alive: bool,
}

#[inline]
fn centre(i: usize, w: usize) -> Point {
    // Padded index → sketch px; pixel centres sit at +0.5.
    [(i % w) as f64 - 0.5, (i / w) as f64 - 0.5]
}

/// Traces a thinned image (`skeleton` = its pixels in raster order) into chains. Leaves
/// tracing flags in `img` (bit 0 still marks the skeleton).
pub fn trace(img: &mut Padded, skeleton: &[u32], cfg: &GraphConfig) -> Vec<Chain> {
    let w = img.width;
    let ring = img.ring();
    // Per-pixel state lives in flag bits of the image itself: no image-sized side arrays
    // (allocating and faulting in ~6 MB of them cost more than the tracing).
    let deg_of = |img: &Padded, i: usize| img.code(i, &ring).count_ones();
    // Nodes: end pixels (degree 1) and clusters of junction pixels (degree ≥ 3).
    // `node_px` is sorted (raster order) so a node pixel's id is a binary search away.
    let mut node_px: Vec<(u32, u32)> = Vec::new();
    let mut node_pos: Vec<Point> = Vec::new();
    let mut stack = Vec::new();
    let mut cluster = Vec::new();
    for &i in skeleton {
        let i = i as usize;
        let d = deg_of(img, i);
        if d == 2 || d == 0 || img.data[i] & NODE != 0 {
            continue;
        }
        let id = node_pos.len() as u32;
        img.data[i] |= NODE;
        if d == 1 {
            node_px.push((i as u32, id));
            node_pos.push(centre(i, w));
            continue;
        }
        let (mut sx, mut sy, mut cnt) = (0.0, 0.0, 0.0);
        stack.push(i);
        cluster.clear();
        while let Some(p) = stack.pop() {
            cluster.push(p as u32);
            let c = centre(p, w);
            sx += c[0];
            sy += c[1];
            cnt += 1.0;
            for &o in &ring {
                let q = (p as isize + o) as usize;
                if img.data[q] & (INK | NODE) == INK && deg_of(img, q) >= 3 {
                    img.data[q] |= NODE;
                    stack.push(q);
                }
            }
        }
        node_px.extend(cluster.iter().map(|&p| (p, id)));
        node_pos.push([sx / cnt, sy / cnt]);
    }
    node_px.sort_unstable();
    let node_of = |img: &Padded, i: usize| -> u32 {
        if img.data[i] & NODE == 0 {
            return NONE;
        }
        let k = node_px.binary_search_by_key(&(i as u32), |e| e.0).expect("node pixel is indexed");
        node_px[k].1
    };

    // Edges between nodes along degree-2 pixels.
    let mut edges: Vec<Edge> = Vec::new();
    for &i in skeleton {
        let i = i as usize;
        let ni = node_of(img, i);
        if ni == NONE {
            continue;
        }
        for &o in &ring {
            let j = (i as isize + o) as usize;
            if img.data[j] & INK == 0 {
                continue;
            }
            let nj = node_of(img, j);
            if nj != NONE {
                if nj != ni && i < j {
                    push_edge(&mut edges, &node_pos, ni, nj, vec![i, j], w);
                }
                continue;
            }
            if img.data[j] & VISITED != 0 {
                continue;
            }
            let mut path = vec![i, j];
            img.data[j] |= VISITED;
            let (mut prev, mut cur) = (i, j);
            let end_node = loop {
                let next = ring
                    .iter()
                    .map(|&o| (cur as isize + o) as usize)
                    .find(|&k| img.data[k] & INK != 0 && k != prev);
                let Some(next) = next else {
                    // A degree-2 pixel always has a second neighbour; be safe anyway.
                    let id = node_pos.len() as u32;
                    node_pos.push(centre(cur, w));
                    break id;
                };
                let nn = node_of(img, next);
                if nn != NONE {
                    path.push(next);
                    break nn;
                }
                if img.data[next] & VISITED != 0 {
                    let id = node_pos.len() as u32;
                    node_pos.push(centre(cur, w));
                    break id;
                }
                img.data[next] |= VISITED;
                path.push(next);
                prev = cur;
                cur = next;
            };
            push_edge(&mut edges, &node_pos, ni, end_node, path, w);
        }
    }

    let mut chains: Vec<Chain> = Vec::new();
    // Pure loops (every pixel degree 2) never met a node.
    for &i in skeleton {
        let i = i as usize;
        if img.data[i] & (NODE | VISITED) != 0 || deg_of(img, i) != 2 {
            continue;
        }
        let mut pts = vec![centre(i, w)];
        img.data[i] |= VISITED;
        let (mut prev, mut cur) = (usize::MAX, i);
        loop {
            let next = ring.iter().map(|&o| (cur as isize + o) as usize).find(|&k| {
                img.data[k] & INK != 0 && k != prev && (img.data[k] & VISITED == 0 || k == i)
            });
            match next {
                Some(k) if k == i => {
                    pts.push(pts[0]);
                    break;
                }
                Some(k) => {
                    img.data[k] |= VISITED;
                    pts.push(centre(k, w));
                    prev = cur;
                    cur = k;
                }
                None => break,
            }
        }
        if pts.len() > 3 {
            chains.push(pts);
        }
    }

    simplify_graph(&mut edges, &mut node_pos, cfg);
    let linked = link_at_nodes(&edges, &node_pos, cfg);
    chains.extend(linked);
    join_gaps(chains, cfg)
}

fn push_edge(
    edges: &mut Vec<Edge>,
    node_pos: &[Point],
    a: u32,
    b: u32,
    path: Vec<usize>,
    w: usize,
) {
    let mut pts: Vec<Point> = path.iter().map(|&p| centre(p, w)).collect();
    pts[0] = node_pos[a as usize];
    let last = pts.len() - 1;
    pts[last] = node_pos[b as usize];
    let len = super::geom::length(&pts);
    edges.push(Edge { a, b, pts, len, alive: true });
}

fn find(parent: &mut [u32], mut x: u32) -> u32 {
    while parent[x as usize] != x {
        parent[x as usize] = parent[parent[x as usize] as usize];
        x = parent[x as usize];
    }
    x
}

/// Removes spurs and merges junction pairs joined by a very short edge (thinning splits
/// an X crossing of thick lines into two Y junctions).
fn simplify_graph(edges: &mut [Edge], node_pos: &mut [Point], cfg: &GraphConfig) {
    let nn = node_pos.len();
    let mut degree = vec![0u32; nn];
    for e in edges.iter() {
        degree[e.a as usize] += 1;
        degree[e.b as usize] += 1;
    }
    let spur = cfg.min_spur_px.max(cfg.spur_widths * cfg.width);
    for _round in 0..3 {
        let mut changed = false;
        for e in edges.iter_mut().filter(|e| e.alive) {
            let (da, db) = (degree[e.a as usize], degree[e.b as usize]);
            let is_spur = if e.a == e.b {
                e.len < spur && da >= 4
            } else {
                (da == 1 && db >= 3) || (db == 1 && da >= 3)
            };
            if is_spur && e.len < spur {
                e.alive = false;
                degree[e.a as usize] -= 1;
                degree[e.b as usize] -= 1;
                changed = true;
            }
        }
        if !changed {
            break;
        }
    }
    // Contract short junction–junction edges.
    let mut parent: Vec<u32> = (0..nn as u32).collect();
    let mut weight = vec![1.0f64; nn];
    let contract = cfg.width.max(1.5) + 1.0;
    for e in edges.iter_mut().filter(|e| e.alive) {
        let (ra, rb) = (find(&mut parent, e.a), find(&mut parent, e.b));
        if ra == rb || e.len >= contract {
            continue;
        }
        if degree[e.a as usize] >= 3 && degree[e.b as usize] >= 3 {
            e.alive = false;
            let (wa, wb) = (weight[ra as usize], weight[rb as usize]);
            let (pa, pb) = (node_pos[ra as usize], node_pos[rb as usize]);
            node_pos[ra as usize] =
                [(pa[0] * wa + pb[0] * wb) / (wa + wb), (pa[1] * wa + pb[1] * wb) / (wa + wb)];
            weight[ra as usize] = wa + wb;
            parent[rb as usize] = ra;
        }
    }
    for e in edges.iter_mut().filter(|e| e.alive) {
        e.a = find(&mut parent, e.a);
        e.b = find(&mut parent, e.b);
        let last = e.pts.len() - 1;
        e.pts[0] = node_pos[e.a as usize];
        e.pts[last] = node_pos[e.b as usize];
    }
}

/// Unit direction pointing from an item's end into the item, `reach` along its arc.
fn inward_dir(pts: &[Point], from_start: bool, reach: f64) -> Point {
    let n = pts.len();
    let at = |k: usize| if from_start { pts[k] } else { pts[n - 1 - k] };
    let p0 = at(0);
    let mut acc = 0.0;
    let mut q = at(n - 1);
    for k in 1..n {
        acc += dist(at(k - 1), at(k));
        if acc >= reach {
            q = at(k);
            break;
        }
    }
    let (dx, dy) = (q[0] - p0[0], q[1] - p0[1]);
    let l = (dx * dx + dy * dy).sqrt();
    if l > 0.0 { [dx / l, dy / l] } else { [0.0, 0.0] }
}

type End = (u32, u8); // (item, 0 = start / 1 = end)

/// Walks items joined end to end by `partner` into chains; items never reached from a
/// free end form closed loops.
fn walk(items: &[&[Point]], partner: &[[Option<End>; 2]]) -> Vec<Chain> {
    let mut used = vec![false; items.len()];
    let mut out = Vec::new();
    let emit = |start: usize, side: u8, used: &mut Vec<bool>, closed: bool| {
        let mut pts: Chain = Vec::new();
        let (mut e, mut s) = (start, side);
        loop {
            used[e] = true;
            let seg = items[e];
            let iter: Box<dyn Iterator<Item = &Point>> =
                if s == 0 { Box::new(seg.iter()) } else { Box::new(seg.iter().rev()) };
            for &p in iter {
                if pts.last() != Some(&p) {
                    pts.push(p);
                }
            }
            match partner[e][(1 - s) as usize] {
                Some((e2, s2)) if !used[e2 as usize] => {
                    e = e2 as usize;
                    s = s2;
                }
                _ => break,
            }
        }
        if closed && pts.len() > 2 && pts[0] != pts[pts.len() - 1] {
            pts.push(pts[0]);
        }
        pts
    };
    for i in 0..items.len() {
        for side in 0..2u8 {
            if !used[i] && partner[i][side as usize].is_none() {
                let c = emit(i, side, &mut used, false);
                out.push(c);
            }
        }
    }
    for i in 0..items.len() {
        if !used[i] {
            let c = emit(i, 0, &mut used, true);
            out.push(c);
        }
    }
    out
}

/// Pairs the branches meeting at each node that continue each other and chains them.
fn link_at_nodes(edges: &[Edge], node_pos: &[Point], cfg: &GraphConfig) -> Vec<Chain> {
    let alive: Vec<&Edge> = edges.iter().filter(|e| e.alive).collect();
    let mut inc: Vec<Vec<End>> = vec![Vec::new(); node_pos.len()];
    for (k, e) in alive.iter().enumerate() {
        inc[e.a as usize].push((k as u32, 0));
        inc[e.b as usize].push((k as u32, 1));
    }
    let reach = (2.0 * cfg.width).max(4.0);
    let cos_max = (cfg.max_turn_deg.to_radians()).cos();
    let mut partner: Vec<[Option<End>; 2]> = vec![[None, None]; alive.len()];
    let mut cand: Vec<(f64, usize, usize)> = Vec::new();
    for ends in &inc {
        if ends.len() < 2 {
            continue;
        }
        if ends.len() == 2 {
            let (x, y) = (ends[0], ends[1]);
            partner[x.0 as usize][x.1 as usize] = Some(y);
            partner[y.0 as usize][y.1 as usize] = Some(x);
            continue;
        }
        let dirs: Vec<Point> =
            ends.iter().map(|&(k, s)| inward_dir(&alive[k as usize].pts, s == 0, reach)).collect();
        cand.clear();
        for i in 0..ends.len() {
            for j in i + 1..ends.len() {
                // Straight continuation: the two inward directions are opposite.
                let c = -(dirs[i][0] * dirs[j][0] + dirs[i][1] * dirs[j][1]);
                if c >= cos_max {
                    cand.push((c, i, j));
                }
            }
        }
        cand.sort_by(|a, b| b.0.total_cmp(&a.0).then((a.1, a.2).cmp(&(b.1, b.2))));
        let mut taken = vec![false; ends.len()];
        for &(_, i, j) in &cand {
            if taken[i] || taken[j] {
                continue;
            }
            taken[i] = true;
            taken[j] = true;
            let (x, y) = (ends[i], ends[j]);
            partner[x.0 as usize][x.1 as usize] = Some(y);
            partner[y.0 as usize][y.1 as usize] = Some(x);
        }
    }
    let items: Vec<&[Point]> = alive.iter().map(|e| e.pts.as_slice()).collect();
    walk(&items, &partner)
}

/// Bridges gaps up to `join_gap_px` between stroke ends that point at each other (a line
/// the sketcher drew with a break, or that anti-aliasing thresholded apart), and closes
/// nearly closed loops.
fn join_gaps(chains: Vec<Chain>, cfg: &GraphConfig) -> Vec<Chain> {
    let gap = cfg.join_gap_px;
    if gap <= 0.0 {
        return chains;
    }
    let reach = (2.0 * cfg.width).max(4.0);
    // Ends of open chains: (x, y, chain, side, outward dir).
    let mut ends: Vec<(Point, u32, u8, Point)> = Vec::new();
    for (k, c) in chains.iter().enumerate() {
        if c.len() < 2 || super::geom::is_closed(c) {
            continue;
        }
        for side in 0..2u8 {
            let d = inward_dir(c, side == 0, reach);
            let p = if side == 0 { c[0] } else { c[c.len() - 1] };
            ends.push((p, k as u32, side, [-d[0], -d[1]]));
        }
    }
    ends.sort_by(|a, b| a.0[0].total_cmp(&b.0[0]).then(a.0[1].total_cmp(&b.0[1])));
    let mut cand: Vec<(f64, usize, usize)> = Vec::new();
    for i in 0..ends.len() {
        for j in i + 1..ends.len() {
            if ends[j].0[0] - ends[i].0[0] > gap {
                break;
            }
            let d = dist(ends[i].0, ends[j].0);
            if d > gap || (ends[i].1 == ends[j].1 && ends[i].2 == ends[j].2) {
                continue;
            }
            // The gap must continue both strokes (within 60°) unless the ends touch.
            let ok = d <= 1.5 || {
                let g = [(ends[j].0[0] - ends[i].0[0]) / d, (ends[j].0[1] - ends[i].0[1]) / d];
                let ci = ends[i].3[0] * g[0] + ends[i].3[1] * g[1];
                let cj = -(ends[j].3[0] * g[0] + ends[j].3[1] * g[1]);
                ci > 0.5 && cj > 0.5
            };
            if ok {
                cand.push((d, i, j));
            }
        }
    }
    if cand.is_empty() {
        return chains;
    }
    cand.sort_by(|a, b| a.0.total_cmp(&b.0).then((a.1, a.2).cmp(&(b.1, b.2))));
    let mut partner: Vec<[Option<End>; 2]> = vec![[None, None]; chains.len()];
    for &(_, i, j) in &cand {
        let (x, y) = ((ends[i].1, ends[i].2), (ends[j].1, ends[j].2));
        if partner[x.0 as usize][x.1 as usize].is_some()
            || partner[y.0 as usize][y.1 as usize].is_some()
        {
            continue;
        }
        partner[x.0 as usize][x.1 as usize] = Some(y);
        partner[y.0 as usize][y.1 as usize] = Some(x);
    }
    let open_idx: Vec<usize> =
        (0..chains.len()).filter(|&k| !super::geom::is_closed(&chains[k])).collect();
    let mut remap = vec![u32::MAX; chains.len()];
    for (new, &old) in open_idx.iter().enumerate() {
        remap[old] = new as u32;
    }
    let open_items: Vec<&[Point]> = open_idx.iter().map(|&k| chains[k].as_slice()).collect();
    let m = |e: Option<End>| e.map(|(c, s)| (remap[c as usize], s));
    let open_partner: Vec<[Option<End>; 2]> =
        open_idx.iter().map(|&k| [m(partner[k][0]), m(partner[k][1])]).collect();
    let mut out = walk(&open_items, &open_partner);
    out.extend(chains.iter().filter(|c| super::geom::is_closed(c)).cloned());
    out
}
