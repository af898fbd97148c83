//! Feature correspondences: top-1 nearest neighbour in FPFH space, both directions (the
//! paper's up to M + N unique pairs), optionally mutual only.
//!
//! Two modes:
//! - [`Matcher::global`]: exact search over all keypoints by a cache-blocked, SIMD brute
//!   force: a tile of 4 source rows x 8 packed targets accumulates `(a - b)^2` in dimension
//!   order, the very operations of [`dist2`], so the result is bit-identical to the naive
//!   search (ties to the lower index), and one pass gives both directions (row minima and
//!   column minima of the same tile).
//!
//!   Why not `|a|^2 - 2 a.b + |b|^2` (a matrix product, ~2x fewer operations)? It is not
//!   exact in f32, and FPFH of planar regions (most of a street) are near-identical, so
//!   near ties are common: certifying the winner by its margin over the second-best and
//!   re-checking the rest exactly re-checks so many of the queries on KITTI that it costs
//!   more than the expansion saves (figure in BENCHMARKS.md).
//! - [`Matcher::with_prior`]: given a predicted transform (source -> target), candidates are
//!   only the keypoints within `max(matching.prior_radius * v, matching.prior_radius_per_m *
//!   |prior translation|)` of the predicted position (a 3-D
//!   grid lookup), compared exactly: much faster and robust for odometry.
//!
//! Output indices are into the voxelised clouds (`FeatureSet::index`).

use nalgebra::{Isometry3, Matrix3, Vector3};
use rayon::prelude::*;

use crate::Config;
use crate::cloud::{NeighbourGrid, Point};
use crate::registration::features::{Descriptor, FPFH_BINS, FeatureSet};

/// A fixed-capacity correspondence list (`capacity.max_correspondences`).
///
/// Order and truncation rule: mutual pairs first, then source->target-only pairs, then
/// target->source-only pairs (each group in keypoint order); pairs beyond the capacity are
/// dropped and counted in `dropped`, so truncation sheds the least reliable pairs first.
#[derive(Clone, Debug)]
pub struct Correspondences {
    /// (source cloud index, target cloud index).
    pub pairs: Vec<(u32, u32)>,
    /// Of `pairs`, how many (the first ones) are mutual nearest neighbours.
    pub mutual: usize,
    /// Pairs dropped because the list was full.
    pub dropped: usize,
}

impl Correspondences {
    pub fn with_capacity(capacity: usize) -> Correspondences {
        Correspondences {
            pairs: Vec::with_capacity(capacity),
            mutual: 0,
            dropped: 0,
        }
    }
    pub fn len(&self) -> usize {
        self.pairs.len()
    }
    pub fn is_empty(&self) -> bool {
        self.pairs.is_empty()
    }
    pub fn clear(&mut self) {
        self.pairs.clear();
        self.mutual = 0;
        self.dropped = 0;
    }
    fn push(&mut self, p: (u32, u32)) {
        if self.pairs.len() < self.pairs.capacity() {
            self.pairs.push(p);
        } else {
            self.dropped += 1;
        }
    }
}

/// Squared Euclidean distance, summed in dimension order (the reference arithmetic).
#[inline]
pub fn dist2(a: &Descriptor, b: &Descriptor) -> f32 {
    let mut s = 0.0f32;
    for d in 0..FPFH_BINS {
        let x = a[d] - b[d];
        s += x * x;
    }
    s
}

/// Exact nearest neighbour of `q` in `set` by [`dist2`] (ties to the lower index): the
/// reference the fast search must equal. `None` for an empty set.
pub fn nearest_naive(q: &Descriptor, set: &[Descriptor]) -> Option<(u32, f32)> {
    let mut best: Option<(u32, f32)> = None;
    for (j, b) in set.iter().enumerate() {
        let d = dist2(q, b);
        if best.is_none_or(|(_, bd)| d < bd) {
            best = Some((j as u32, d));
        }
    }
    best
}

const NONE: u32 = u32::MAX;
/// Targets per SIMD panel (8 f32 lanes = one AVX register).
const LANES: usize = 8;
/// Source rows per register tile.
const ROWS: usize = 4;
/// Panels per cache block: 128 panels x 8 targets x 132 B = 135 KB of target descriptors,
/// which stays in L2 while all rows of a thread stream over it.
const PANEL_BLOCK: usize = 128;

/// Column minima of one panel of 8 targets, lane by lane (structure of arrays, so the
/// kernel updates them with vector compares and blends instead of 32 scalar branches).
#[derive(Clone, Copy, Debug)]
struct ColPanel {
    d: [f32; LANES],
    idx: [u32; LANES],
}

impl ColPanel {
    const EMPTY: ColPanel = ColPanel {
        d: [f32::INFINITY; LANES],
        idx: [NONE; LANES],
    };
}

/// Best distance of one query and its index (`NONE`: no candidate yet).
#[derive(Clone, Copy, Debug)]
struct Best {
    d: f32,
    idx: u32,
}

impl Best {
    const EMPTY: Best = Best {
        d: f32::INFINITY,
        idx: NONE,
    };

    /// Keeps the smaller distance; ties go to the lower index.
    #[inline]
    fn merge(&mut self, d: f32, idx: u32) {
        if d < self.d || (d == self.d && idx < self.idx) {
            self.d = d;
            self.idx = idx;
        }
    }
}

/// Correspondence search with every buffer sized once from the config.
pub struct Matcher {
    mutual_only: bool,
    prior_radius: f32,
    prior_radius_per_m: f32,
    capacity: usize,
    max_keypoints: usize,
    /// Target descriptors packed as panels of 8: panel p, bin d at `p * 33 + d`.
    panels: Vec<[f32; LANES]>,
    rows: Vec<Best>,
    /// Per-worker column minima, one [`ColPanel`] per target panel (one slot per thread,
    /// `threads`).
    cols: Vec<Vec<ColPanel>>,
    row_nn: Vec<u32>,
    col_nn: Vec<u32>,
    grid_s: NeighbourGrid,
    grid_t: NeighbourGrid,
}

impl Matcher {
    pub fn new(cfg: &Config) -> Matcher {
        let k = cfg.capacity.max_voxels;
        let kp = k.div_ceil(LANES) * LANES;
        let threads = cfg.threads.max(1);
        Matcher {
            mutual_only: cfg.matching.mutual,
            prior_radius: (cfg.matching.prior_radius * cfg.preprocess.voxel_size) as f32,
            prior_radius_per_m: cfg.matching.prior_radius_per_m as f32,
            capacity: cfg.capacity.max_correspondences,
            max_keypoints: k,
            panels: Vec::with_capacity(kp / LANES * FPFH_BINS),
            rows: Vec::with_capacity(k),
            cols: (0..threads)
                .map(|_| Vec::with_capacity(kp / LANES))
                .collect(),
            row_nn: Vec::with_capacity(k),
            col_nn: Vec::with_capacity(k),
            grid_s: NeighbourGrid::new(k),
            grid_t: NeighbourGrid::new(k),
        }
    }

    /// A list with capacity `capacity.max_correspondences`.
    pub fn new_correspondences(&self) -> Correspondences {
        Correspondences::with_capacity(self.capacity)
    }

    /// Exact feature nearest neighbours both ways over all keypoints (no prior).
    /// Uses the current rayon pool (at most `threads` workers). Allocates nothing.
    /// Feature sets larger than `capacity.max_voxels` are cut to that many keypoints.
    pub fn global(&mut self, src: &FeatureSet, tgt: &FeatureSet, out: &mut Correspondences) {
        out.clear();
        let sd = &src.desc[..src.len().min(self.max_keypoints)];
        let td = &tgt.desc[..tgt.len().min(self.max_keypoints)];
        self.row_nn.clear();
        self.col_nn.clear();
        if sd.is_empty() || td.is_empty() {
            return;
        }
        self.search_blocked(sd, td);
        self.emit(src, tgt, out);
    }

    /// Prior-gated: `prior` maps source points into the target frame; each keypoint only
    /// considers keypoints of the other cloud within the gating radius of its predicted
    /// position: `matching.prior_radius` x v, or `prior_radius_per_m` x the prior's
    /// translation when larger (exact descriptor distance among those). Keypoints without a
    /// candidate produce no pair. Uses the current rayon pool; allocates nothing.
    pub fn with_prior(
        &mut self,
        src: &FeatureSet,
        tgt: &FeatureSet,
        prior: &Isometry3<f64>,
        out: &mut Correspondences,
    ) {
        out.clear();
        let ns = src.len().min(self.max_keypoints);
        let nt = tgt.len().min(self.max_keypoints);
        self.row_nn.clear();
        self.col_nn.clear();
        if ns == 0 || nt == 0 {
            return;
        }
        // The prediction's error grows with the motion it extrapolates (dropped frames).
        let r = self
            .prior_radius
            .max(self.prior_radius_per_m * prior.translation.vector.norm() as f32);
        let rot: Matrix3<f32> = prior.rotation.to_rotation_matrix().matrix().cast::<f32>();
        let t: Vector3<f32> = prior.translation.vector.cast::<f32>();
        let rot_inv = rot.transpose();
        let t_inv = -(rot_inv * t);
        self.grid_s.build(&src.points[..ns], r);
        self.grid_t.build(&tgt.points[..nt], r);
        let gated = |q: &Point, qd: &Descriptor, grid: &NeighbourGrid, desc: &[Descriptor]| {
            let mut best = Best::EMPTY;
            grid.for_each_within(q, r, |j, _| best.merge(dist2(qd, &desc[j as usize]), j));
            best.idx
        };
        self.row_nn.resize(ns, NONE);
        self.col_nn.resize(nt, NONE);
        let (grid_s, grid_t) = (&self.grid_s, &self.grid_t);
        self.row_nn
            .par_iter_mut()
            .enumerate()
            .with_min_len(256)
            .for_each(|(i, nn)| {
                let q = Point::from(rot * src.points[i].coords + t);
                *nn = gated(&q, &src.desc[i], grid_t, &tgt.desc[..nt]);
            });
        self.col_nn
            .par_iter_mut()
            .enumerate()
            .with_min_len(256)
            .for_each(|(j, nn)| {
                let q = Point::from(rot_inv * tgt.points[j].coords + t_inv);
                *nn = gated(&q, &tgt.desc[j], grid_s, &src.desc[..ns]);
            });
        self.emit(src, tgt, out);
    }

    /// Nearest neighbour of every source keypoint in the target (and back) of the last
    /// search, as keypoint indices (`u32::MAX`: none). For tests and diagnostics.
    pub fn nearest(&self) -> (&[u32], &[u32]) {
        (&self.row_nn, &self.col_nn)
    }

    /// Mutual pairs, then source->target-only, then target->source-only.
    fn emit(&self, src: &FeatureSet, tgt: &FeatureSet, out: &mut Correspondences) {
        let (row, col) = (&self.row_nn, &self.col_nn);
        for (i, &j) in row.iter().enumerate() {
            if j != NONE && col[j as usize] == i as u32 {
                out.push((src.index[i], tgt.index[j as usize]));
            }
        }
        out.mutual = out.len();
        if self.mutual_only {
            return;
        }
        for (i, &j) in row.iter().enumerate() {
            if j != NONE && col[j as usize] != i as u32 {
                out.push((src.index[i], tgt.index[j as usize]));
            }
        }
        for (j, &i) in col.iter().enumerate() {
            if i != NONE && row[i as usize] != j as u32 {
                out.push((src.index[i as usize], tgt.index[j]));
            }
        }
    }

    /// Fills `row_nn` / `col_nn` with the exact nearest neighbours of `sd` in `td` and back.
    fn search_blocked(&mut self, sd: &[Descriptor], td: &[Descriptor]) {
        let (ns, nt) = (sd.len(), td.len());
        let npanels = nt.div_ceil(LANES);
        // Pack the targets (padding lanes are +inf: never a row minimum; columns beyond
        // nt are not read).
        self.panels.clear();
        self.panels
            .resize(npanels * FPFH_BINS, [f32::INFINITY; LANES]);
        for (j, b) in td.iter().enumerate() {
            let (p, l) = (j / LANES, j % LANES);
            for (slot, &x) in self.panels[p * FPFH_BINS..(p + 1) * FPFH_BINS]
                .iter_mut()
                .zip(b)
            {
                slot[l] = x;
            }
        }
        self.rows.clear();
        self.rows.resize(ns, Best::EMPTY);
        let workers = rayon::current_num_threads().clamp(1, self.cols.len());
        let chunk = ns.div_ceil(workers).div_ceil(ROWS) * ROWS;
        for c in &mut self.cols[..workers] {
            c.clear();
            c.resize(npanels, ColPanel::EMPTY);
        }
        let panels = &self.panels;
        self.rows
            .par_chunks_mut(chunk)
            .zip(self.cols[..workers].par_iter_mut())
            .enumerate()
            .for_each(|(w, (rows, cols))| {
                let r0 = w * chunk;
                tile_dispatch(&sd[r0..r0 + rows.len()], r0, panels, rows, cols);
            });
        // Merge the workers' column minima (ties to the lower source index).
        let (first, rest) = self.cols.split_at_mut(1);
        for other in &rest[..workers - 1] {
            for (a, b) in first[0].iter_mut().zip(other.iter()) {
                for l in 0..LANES {
                    let mut best = Best {
                        d: a.d[l],
                        idx: a.idx[l],
                    };
                    best.merge(b.d[l], b.idx[l]);
                    (a.d[l], a.idx[l]) = (best.d, best.idx);
                }
            }
        }
        self.row_nn.extend(self.rows.iter().map(|b| b.idx));
        self.col_nn
            .extend((0..nt).map(|j| self.cols[0][j / LANES].idx[j % LANES]));
    }
}

/// Runs the tile kernel with AVX2 when the CPU has it, else the portable build of the same
/// code (same operations in the same order: identical results).
fn tile_dispatch(
    sd: &[Descriptor],
    r0: usize,
    panels: &[[f32; LANES]],
    rows: &mut [Best],
    cols: &mut [ColPanel],
) {
    #[cfg(target_arch = "x86_64")]
    {
        if std::arch::is_x86_feature_detected!("avx2") {
            // SAFETY: `tile_avx2` only requires the avx2 target feature, which was just
            // detected on this CPU; it has no other preconditions.
            unsafe { tile_avx2(sd, r0, panels, rows, cols) };
            return;
        }
    }
    tile(sd, r0, panels, rows, cols);
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
fn tile_avx2(
    sd: &[Descriptor],
    r0: usize,
    panels: &[[f32; LANES]],
    rows: &mut [Best],
    cols: &mut [ColPanel],
) {
    tile(sd, r0, panels, rows, cols);
}

/// Distances of rows `sd` (global indices from `r0`) to all packed targets, cache-blocked
/// over target panels, updating the rows' minima (over targets) and this worker's column
/// minima (over its rows). No fused multiply-add: bit-identical to [`dist2`]. The helpers
/// are `inline(always)` so they compile inside `tile_avx2`'s target feature.
#[inline(always)]
fn tile(
    sd: &[Descriptor],
    r0: usize,
    panels: &[[f32; LANES]],
    rows: &mut [Best],
    cols: &mut [ColPanel],
) {
    let npanels = panels.len() / FPFH_BINS;
    for pb in (0..npanels).step_by(PANEL_BLOCK) {
        let pe = (pb + PANEL_BLOCK).min(npanels);
        for rb in (0..sd.len()).step_by(ROWS) {
            let nr = (sd.len() - rb).min(ROWS);
            let mut a = [[0.0f32; FPFH_BINS]; ROWS];
            a[..nr].copy_from_slice(&sd[rb..rb + nr]);
            let mut lb = [[f32::INFINITY; LANES]; ROWS];
            let mut li = [[NONE; LANES]; ROWS];
            let row0 = (r0 + rb) as u32;
            for p in pb..pe {
                let acc = panel_dist2(&a, &panels[p * FPFH_BINS..(p + 1) * FPFH_BINS]);
                lane_row_minima(&acc, p, &mut lb, &mut li);
                col_minima(&acc, nr, row0, &mut cols[p]);
            }
            for r in 0..nr {
                let st = &mut rows[rb + r];
                for l in 0..LANES {
                    st.merge(lb[r][l], li[r][l]);
                }
            }
        }
    }
}

/// Squared distances of the `ROWS` rows `a` to the `LANES` targets of one panel.
#[inline(always)]
fn panel_dist2(a: &[Descriptor; ROWS], panel: &[[f32; LANES]]) -> [[f32; LANES]; ROWS] {
    let mut acc = [[0.0f32; LANES]; ROWS];
    for d in 0..FPFH_BINS {
        let b = &panel[d];
        for r in 0..ROWS {
            let ar = a[r][d];
            for l in 0..LANES {
                let x = ar - b[l];
                acc[r][l] += x * x;
            }
        }
    }
    acc
}

/// Each row's lane-wise minimum over panel `p` into `lb` / `li`. Lanes see increasing
/// target indices: strict < keeps the lowest on ties.
#[inline(always)]
fn lane_row_minima(
    acc: &[[f32; LANES]; ROWS],
    p: usize,
    lb: &mut [[f32; LANES]; ROWS],
    li: &mut [[u32; LANES]; ROWS],
) {
    for r in 0..ROWS {
        for l in 0..LANES {
            let lt = acc[r][l] < lb[r][l];
            lb[r][l] = if lt { acc[r][l] } else { lb[r][l] };
            li[r][l] = if lt { (p * LANES + l) as u32 } else { li[r][l] };
        }
    }
}

/// Column minima over this tile's `nr` real rows, lane-wise (rows in increasing order and
/// strict <: the lowest row wins ties), then into the panel's running minima `c` (earlier
/// tiles hold lower rows: strict < again). Padding lanes (targets beyond nt) are never read.
#[inline(always)]
fn col_minima(acc: &[[f32; LANES]; ROWS], nr: usize, row0: u32, c: &mut ColPanel) {
    let mut cm = acc[0];
    let mut ci = [row0; LANES];
    for (r, acc_r) in acc.iter().enumerate().take(nr).skip(1) {
        for l in 0..LANES {
            let lt = acc_r[l] < cm[l];
            cm[l] = if lt { acc_r[l] } else { cm[l] };
            ci[l] = if lt { row0 + r as u32 } else { ci[l] };
        }
    }
    for l in 0..LANES {
        let lt = cm[l] < c.d[l];
        c.d[l] = if lt { cm[l] } else { c.d[l] };
        c.idx[l] = if lt { ci[l] } else { c.idx[l] };
    }
}
