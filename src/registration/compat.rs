//! The compatibility graph of a vote's correspondences (as in SC2-PCR, MAC, TEASER): two
//! correspondences are neighbours when their edge passes the tuple test (the lengths agree
//! within the tolerance, neither shorter than the minimum edge). An all-inlier triplet is a
//! triangle of this graph, so `hough`'s graph sampler draws triangles instead of uniform
//! triples that the tuple test mostly rejects.
//!
//! Built in two steps: each pair `i < j` is tested once, into upper rows (`j > i`), then
//! the rows are made symmetric (row `i` lists every neighbour, ascending). Bounded by
//! construction: at most `max_nodes` correspondences (the first ones: the matcher lists the
//! mutual pairs first) and `max_edges` stored neighbours, in buffers allocated by
//! [`CompatGraph::new`]. The upper rows are built in [`BLOCKS`] fixed blocks of consecutive
//! rows holding equal numbers of pairs, each block owning an equal share of the upper
//! buffer (`max_edges / 2`); within a block a row may keep at most its share (by its
//! number of pairs) of what the block has left: its lowest-indexed higher neighbours. The
//! neighbours it cannot keep are counted (`dropped`). The blocks, the shares and so the
//! graph do not depend on the thread count.
use crate::cloud::Point;

/// Fixed blocks of rows, each with its own share of the neighbour buffer.
pub const BLOCKS: usize = 64;
/// Columns tested per pass of the inner loop (flags first, then the kept indices).
const LANES: usize = 64;

/// The coordinates of the correspondences, one array a coordinate (source x, y, z, target
/// x, y, z), so the row test runs over contiguous floats.
#[derive(Default)]
struct Coords {
    c: [Vec<f32>; 6],
}

/// The tuple test of one edge; the same arithmetic as `hough::edge_ok` (lengths as
/// `sqrt(dx^2 + dy^2 + dz^2)` in f32), so an edge of the graph passes that test.
#[inline(always)]
fn compatible(d: [f32; 6], min_edge: f32, tol: f32) -> bool {
    let dp = (d[0] * d[0] + d[1] * d[1] + d[2] * d[2]).sqrt();
    let dq = (d[3] * d[3] + d[4] * d[4] + d[5] * d[5]).sqrt();
    // Non-short-circuit `&`: branch-free, so the row loop vectorises.
    (dp >= min_edge) & (dq >= min_edge) & ((dp - dq).abs() < tol)
}

/// The graph: row `i` lists the neighbours of correspondence `i` in ascending order.
pub struct CompatGraph {
    coords: Coords,
    /// Upper rows: `up[up_start[i] .. up_start[i] + up_deg[i]]`, the neighbours `j > i`.
    up: Vec<u32>,
    up_start: Vec<u32>,
    up_deg: Vec<u32>,
    /// Symmetric rows: row `i` is `adj[start[i] .. start[i] + deg[i]]`.
    adj: Vec<u32>,
    start: Vec<u32>,
    deg: Vec<u32>,
    /// `cum[i]` = neighbours stored in rows `..i` (`cum[n]`: all), for drawing an edge
    /// uniformly; also the fill cursor while the rows are made symmetric.
    cum: Vec<u32>,
    n: usize,
    dropped: u64,
    max_nodes: usize,
}

/// What one block of upper rows writes: its rows' starts and degrees and its share of `up`.
struct BlockOut<'a> {
    rows: std::ops::Range<usize>,
    start: &'a mut [u32],
    deg: &'a mut [u32],
    up: &'a mut [u32],
    /// Index of `up[0]` in the whole buffer.
    offset: usize,
}

impl CompatGraph {
    /// A graph of at most `max_nodes` correspondences and `max_edges` stored neighbours
    /// (each undirected edge is stored in both its rows: `max_edges / 2` edges). All
    /// storage is allocated here.
    pub fn new(max_nodes: usize, max_edges: usize) -> CompatGraph {
        let max_edges = max_edges.min(u32::MAX as usize);
        CompatGraph {
            coords: Coords {
                c: std::array::from_fn(|_| Vec::with_capacity(max_nodes)),
            },
            up: vec![0; max_edges / 2],
            up_start: vec![0; max_nodes],
            up_deg: vec![0; max_nodes],
            adj: vec![0; max_edges],
            start: vec![0; max_nodes],
            deg: vec![0; max_nodes],
            cum: Vec::with_capacity(max_nodes + 1),
            n: 0,
            dropped: 0,
            max_nodes,
        }
    }

    /// Correspondences in the graph (the first `nodes()` of the last build).
    pub fn nodes(&self) -> usize {
        self.n
    }

    /// Stored neighbours over all rows (twice the edges).
    pub fn edges(&self) -> usize {
        self.cum.last().map_or(0, |&c| c as usize)
    }

    /// Edges that passed the test but did not fit their block's share of the buffer.
    pub fn dropped(&self) -> u64 {
        self.dropped
    }

    /// The neighbours of correspondence `i` (ascending).
    #[inline]
    pub fn row(&self, i: usize) -> &[u32] {
        let s = self.start[i] as usize;
        &self.adj[s..s + self.deg[i] as usize]
    }

    /// The stored neighbour number `e` (`e < edges()`) as (row, neighbour): drawing `e`
    /// uniformly draws an edge uniformly, in either direction.
    #[inline]
    pub fn edge(&self, e: usize) -> (usize, u32) {
        let e = e as u32;
        // The last row starting at or before `e` (a row of degree 0 shares its start with
        // the next row, so this one is never empty).
        let a = self.cum[..self.n].partition_point(|&c| c <= e) - 1;
        let k = (e - self.cum[a]) as usize;
        (a, self.adj[self.start[a] as usize + k])
    }

    /// Builds the graph of `pairs` (indices into `src` / `tgt`) with the tuple tolerance
    /// `tol` and the minimum edge `min_edge` (m), on the current rayon pool. Allocates
    /// nothing.
    pub fn build(
        &mut self,
        src: &[Point],
        tgt: &[Point],
        pairs: &[(u32, u32)],
        tol: f32,
        min_edge: f32,
    ) {
        let n = pairs.len().min(self.max_nodes);
        self.n = n;
        for v in &mut self.coords.c {
            v.clear();
        }
        for &(s, t) in &pairs[..n] {
            let (p, q) = (src[s as usize], tgt[t as usize]);
            for (v, x) in self.coords.c.iter_mut().zip([p.x, p.y, p.z, q.x, q.y, q.z]) {
                v.push(x);
            }
        }
        let blocks = BLOCKS.min(n.max(1));
        let bounds = Bounds {
            n,
            total: self.up.len(),
            blocks,
        };
        let whole = BlockOut {
            rows: 0..n,
            start: &mut self.up_start[..n],
            deg: &mut self.up_deg[..n],
            up: &mut self.up[..],
            offset: 0,
        };
        self.dropped = build_blocks(whole, 0, blocks, &bounds, &self.coords, tol, min_edge);
        self.symmetrise();
    }

    /// Fills the symmetric rows from the upper ones: row `i` lists its lower neighbours
    /// (from the rows before it, ascending) then its upper row. At most twice the upper
    /// buffer, so it always fits `adj`.
    fn symmetrise(&mut self) {
        let n = self.n;
        let (deg, start) = (&mut self.deg[..n], &mut self.start[..n]);
        deg.copy_from_slice(&self.up_deg[..n]);
        for i in 0..n {
            let s = self.up_start[i] as usize;
            for &j in &self.up[s..s + self.up_deg[i] as usize] {
                deg[j as usize] += 1;
            }
        }
        self.cum.clear();
        let mut acc = 0u32;
        for (st, &d) in start.iter_mut().zip(deg.iter()) {
            *st = acc;
            self.cum.push(acc);
            acc += d;
        }
        self.cum.push(acc);
        // `cum[j]` is row j's fill cursor while the lower neighbours go in.
        for i in 0..n {
            let s = self.up_start[i] as usize;
            for &j in &self.up[s..s + self.up_deg[i] as usize] {
                let at = &mut self.cum[j as usize];
                self.adj[*at as usize] = i as u32;
                *at += 1;
            }
        }
        for i in 0..n {
            let (s, d) = (self.up_start[i] as usize, self.up_deg[i] as usize);
            let at = self.cum[i] as usize;
            self.adj[at..at + d].copy_from_slice(&self.up[s..s + d]);
        }
        for (c, &st) in self.cum.iter_mut().zip(start.iter()) {
            *c = st;
        }
    }
}

/// Where block `b` starts: its first row and its first slot of the upper buffer. Blocks
/// hold equal numbers of pairs (row `i` tests `n - 1 - i`), so equal work and equal shares.
struct Bounds {
    n: usize,
    total: usize,
    blocks: usize,
}

impl Bounds {
    /// The first row `r` with at least `b / blocks` of the pairs in the rows before it.
    fn row(&self, b: usize) -> usize {
        if b >= self.blocks {
            return self.n;
        }
        let n = self.n as u128;
        let all = n * n.saturating_sub(1) / 2;
        let goal = all * b as u128 / self.blocks as u128;
        // Pairs in rows `..r`: r (2n - r - 1) / 2, increasing in r; binary search.
        let before = |r: u128| r * (2 * n - r - 1) / 2;
        let (mut lo, mut hi) = (0u128, n);
        while lo < hi {
            let m = (lo + hi) / 2;
            if before(m) < goal {
                lo = m + 1;
            } else {
                hi = m;
            }
        }
        lo as usize
    }

    fn slot(&self, b: usize) -> usize {
        (b as u128 * self.total as u128 / self.blocks as u128) as usize
    }
}

/// Builds blocks `b0 .. b1` into `out` (their rows and their share of the buffer), halving
/// with `rayon::join` (no heap allocation); returns the neighbours dropped.
fn build_blocks(
    out: BlockOut,
    b0: usize,
    b1: usize,
    bounds: &Bounds,
    coords: &Coords,
    tol: f32,
    min_edge: f32,
) -> u64 {
    if b1 - b0 == 1 {
        return build_block(out, coords, tol, min_edge);
    }
    let mid = (b0 + b1) / 2;
    let (r_mid, s_mid) = (bounds.row(mid), bounds.slot(mid));
    let (rows_a, slot_a) = (r_mid - out.rows.start, s_mid - out.offset);
    let (sa, sb) = out.start.split_at_mut(rows_a);
    let (da, db) = out.deg.split_at_mut(rows_a);
    let (ua, ub) = out.up.split_at_mut(slot_a);
    let left = BlockOut {
        rows: out.rows.start..r_mid,
        start: sa,
        deg: da,
        up: ua,
        offset: out.offset,
    };
    let right = BlockOut {
        rows: r_mid..out.rows.end,
        start: sb,
        deg: db,
        up: ub,
        offset: s_mid,
    };
    let (x, y) = rayon::join(
        || build_blocks(left, b0, mid, bounds, coords, tol, min_edge),
        || build_blocks(right, mid, b1, bounds, coords, tol, min_edge),
    );
    x + y
}

/// The upper rows of one block: each row's correspondence tested against every later one.
fn build_block(out: BlockOut, coords: &Coords, tol: f32, min_edge: f32) -> u64 {
    let c = &coords.c;
    let n = c[0].len();
    let cap = out.up.len() as u64;
    let (mut pos, mut dropped) = (0usize, 0u64);
    // Pairs the block's rows have left to test.
    let mut pairs_left: u64 = out.rows.clone().map(|i| (n - 1 - i) as u64).sum();
    let mut flags = [0u8; LANES];
    for (r, i) in out.rows.clone().enumerate() {
        let own = (n - 1 - i) as u64;
        // The row's share (by its pairs) of what the block has left.
        let quota = match pairs_left {
            0 => 0,
            p => ((cap - pos as u64) as u128 * own as u128 / p as u128) as usize,
        };
        pairs_left -= own;
        let (row_start, mut kept) = (pos, 0usize);
        let me: [f32; 6] = std::array::from_fn(|k| c[k][i]);
        let mut j0 = i + 1;
        while j0 < n {
            let len = LANES.min(n - j0);
            if len == LANES {
                // Fixed-size slices: no bounds checks, so the loop vectorises.
                let x: [&[f32; LANES]; 6] =
                    std::array::from_fn(|k| c[k][j0..j0 + LANES].try_into().unwrap());
                for (l, f) in flags.iter_mut().enumerate() {
                    let d = std::array::from_fn(|k| me[k] - x[k][l]);
                    *f = compatible(d, min_edge, tol) as u8;
                }
            } else {
                flags.fill(0);
                for (l, f) in flags[..len].iter_mut().enumerate() {
                    let d = std::array::from_fn(|k| me[k] - c[k][j0 + l]);
                    *f = compatible(d, min_edge, tol) as u8;
                }
            }
            // Few edges pass: skip the 8-lane groups without one, read as one word.
            for (w, group) in flags.chunks_exact(8).enumerate() {
                if u64::from_ne_bytes(group.try_into().unwrap()) == 0 {
                    continue;
                }
                for (l, &f) in group.iter().enumerate() {
                    if f == 0 {
                        continue;
                    }
                    if kept < quota {
                        out.up[pos] = (j0 + 8 * w + l) as u32;
                        pos += 1;
                        kept += 1;
                    } else {
                        dropped += 1;
                    }
                }
            }
            j0 += len;
        }
        out.start[r] = (out.offset + row_start) as u32;
        out.deg[r] = kept as u32;
    }
    dropped
}

#[cfg(test)]
mod tests {
    use super::*;

    fn cloud(n: usize, seed: u64) -> Vec<Point> {
        let mut s = seed | 1;
        let mut uni = move || {
            s ^= s << 13;
            s ^= s >> 7;
            s ^= s << 17;
            (s >> 40) as f32 / (1u64 << 24) as f32
        };
        (0..n)
            .map(|_| Point::new(uni() * 40.0, uni() * 40.0, uni() * 4.0))
            .collect()
    }

    fn brute(
        src: &[Point],
        tgt: &[Point],
        pairs: &[(u32, u32)],
        i: usize,
        tol: f32,
        me: f32,
    ) -> Vec<u32> {
        (0..pairs.len())
            .filter(|&j| {
                let (a, b) = (pairs[i], pairs[j]);
                let dp = (src[a.0 as usize] - src[b.0 as usize]).norm();
                let dq = (tgt[a.1 as usize] - tgt[b.1 as usize]).norm();
                j != i && dp >= me && dq >= me && (dp - dq).abs() < tol
            })
            .map(|j| j as u32)
            .collect()
    }

    #[test]
    fn rows_are_the_edges_that_pass_and_the_graph_ignores_the_thread_count() {
        let (src, tgt) = (cloud(300, 1), cloud(300, 2));
        let pairs: Vec<(u32, u32)> = (0..300u32).map(|i| (i, (i * 7) % 300)).collect();
        let (tol, me) = (0.9, 0.45);
        let mut g = CompatGraph::new(300, 1 << 20);
        g.build(&src, &tgt, &pairs, tol, me);
        assert_eq!(g.dropped(), 0);
        for i in 0..300 {
            assert_eq!(
                g.row(i),
                &brute(&src, &tgt, &pairs, i, tol, me)[..],
                "row {i}"
            );
        }
        // Drawing every stored neighbour index visits every row's neighbours once.
        let mut seen = 0;
        for e in 0..g.edges() {
            let (a, b) = g.edge(e);
            assert!(g.row(a).contains(&b));
            seen += 1;
        }
        assert_eq!(seen, (0..300).map(|i| g.row(i).len()).sum::<usize>());
        // A small buffer: rows are cut (counted), the same at any thread count.
        let build = |threads: usize| {
            let pool = rayon::ThreadPoolBuilder::new()
                .num_threads(threads)
                .build()
                .unwrap();
            let mut g = CompatGraph::new(300, 2000);
            pool.install(|| g.build(&src, &tgt, &pairs, tol, me));
            let rows: Vec<Vec<u32>> = (0..300).map(|i| g.row(i).to_vec()).collect();
            (rows, g.dropped(), g.edges())
        };
        let one = build(1);
        assert!(
            one.1 > 0 && one.2 <= 2000,
            "dropped {} stored {}",
            one.1,
            one.2
        );
        assert_eq!(one, build(3));
        for (i, row) in one.0.iter().enumerate() {
            // Symmetric, and the higher neighbours kept are the lowest of the row's.
            for &j in row {
                assert!(one.0[j as usize].contains(&(i as u32)), "{i} - {j}");
            }
            let all: Vec<u32> = brute(&src, &tgt, &pairs, i, tol, me)
                .into_iter()
                .filter(|&j| j as usize > i)
                .collect();
            let kept: Vec<u32> = row.iter().copied().filter(|&j| j as usize > i).collect();
            assert_eq!(&all[..kept.len()], &kept[..], "row {i}");
        }
    }
}
