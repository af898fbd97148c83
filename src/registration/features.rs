//! FPFH descriptors (Rusu et al. 2009, 33 bins), computed as Open3D does
//! (`ComputeFPFHFeature`): pair features f1 (atan2 angle), f2, f3 in 11 bins each; the SPFH
//! of a point scaled to 100 per sub-histogram; the FPFH is the neighbours' SPFH weighted by
//! 1 / squared distance, re-normalised to 100 per sub-histogram, plus the point's own SPFH
//! (each sub-histogram then sums to 200). Differences: f32 arithmetic, and every neighbour
//! within the radius is used (Open3D's hybrid search also caps the count at `max_nn`).
//!
//! Keypoints (`features.keypoints`): `all` voxelised points; `random` (a seeded subset,
//! SPFH computed only on the points the subset needs); `grid` (the point nearest the
//! centroid of each coarser voxel of `keypoint_voxel * v`; FPFH is then computed on the
//! keypoint cloud itself, as if the sweep had been voxelised at that size).
//!
//! Default (`configs/kitti.toml`): `grid` with `keypoint_voxel = 3` and `fpfh_radius = 10`
//! (x v). `all` makes the matching quadratic in the whole cloud, and `random` still needs
//! SPFH on nearly every point; the grid with a large radius gives the accuracy of 5000
//! random keypoints for a fraction of the time (figures in BENCHMARKS.md).

use std::time::Instant;

use rayon::prelude::*;

use crate::Config;
use crate::cloud::{Cloud, NeighbourGrid, Normal, Point};
use crate::config::KeypointMode;

/// Bins of an FPFH descriptor (3 angle features x 11 bins).
pub const FPFH_BINS: usize = 33;
/// One FPFH descriptor.
pub type Descriptor = [f32; FPFH_BINS];

/// Wall time of [`FpfhExtractor::compute`]'s steps (ms).
#[derive(Clone, Copy, Debug, Default, PartialEq, serde::Serialize)]
pub struct FeatureTimes {
    /// Keypoint selection, the support cloud and its neighbour grid.
    pub keypoints_ms: f64,
    /// The SPFH of every support point a descriptor needs.
    pub spfh_ms: f64,
    /// The FPFH of every keypoint from its neighbours' SPFH.
    pub fpfh_ms: f64,
}

fn ms_between(a: Instant, b: Instant) -> f64 {
    (b - a).as_secs_f64() * 1e3
}

/// Keypoints of one cloud with their descriptors. Capacity fixed at construction
/// ([`FpfhExtractor::new_features`]).
#[derive(Clone, Debug)]
pub struct FeatureSet {
    /// Index of each keypoint in the voxelised [`Cloud`] it was computed on.
    pub index: Vec<u32>,
    /// Position of each keypoint (copied from the cloud, for prior-gated matching).
    pub points: Vec<Point>,
    /// FPFH descriptor of each keypoint.
    pub desc: Vec<Descriptor>,
}

impl FeatureSet {
    pub fn with_capacity(capacity: usize) -> FeatureSet {
        FeatureSet {
            index: Vec::with_capacity(capacity),
            points: Vec::with_capacity(capacity),
            desc: Vec::with_capacity(capacity),
        }
    }
    pub fn len(&self) -> usize {
        self.index.len()
    }
    pub fn is_empty(&self) -> bool {
        self.index.is_empty()
    }
    pub fn clear(&mut self) {
        self.index.clear();
        self.points.clear();
        self.desc.clear();
    }
}

/// Keypoint selection + FPFH, buffers sized once from the config.
pub struct FpfhExtractor {
    mode: KeypointMode,
    radius: f32,
    keypoint_voxel: f32,
    keypoint_count: usize,
    max_normal_z: f32,
    seed: u64,
    capacity: usize,
    grid: NeighbourGrid,
    /// Support cloud of `grid` mode (the keypoints' positions and normals).
    sup_pts: Vec<Point>,
    sup_nrm: Vec<Normal>,
    /// Support index of each keypoint.
    kp_sup: Vec<u32>,
    needed: Vec<bool>,
    perm: Vec<u32>,
    spfh: Vec<Descriptor>,
}

impl FpfhExtractor {
    pub fn new(cfg: &Config) -> FpfhExtractor {
        let f = &cfg.features;
        let v = cfg.preprocess.voxel_size;
        let cap = cfg.capacity.max_voxels;
        FpfhExtractor {
            mode: f.keypoints,
            radius: (f.fpfh_radius * v) as f32,
            keypoint_voxel: (f.keypoint_voxel * v) as f32,
            keypoint_count: f.keypoint_count,
            max_normal_z: f.max_keypoint_normal_z as f32,
            seed: f.seed,
            capacity: cap,
            grid: NeighbourGrid::new(cap),
            sup_pts: Vec::with_capacity(cap),
            sup_nrm: Vec::with_capacity(cap),
            kp_sup: Vec::with_capacity(cap),
            needed: Vec::with_capacity(cap),
            perm: Vec::with_capacity(cap),
            spfh: Vec::with_capacity(cap),
        }
    }

    /// A feature set large enough for any cloud of `capacity.max_voxels` points.
    pub fn new_features(&self) -> FeatureSet {
        FeatureSet::with_capacity(self.capacity)
    }

    /// Selects keypoints of `cloud` (which must have normals, see
    /// [`crate::cloud::Preprocessor::estimate_normals`]) and computes their FPFH into `out`
    /// (cleared first). Uses the current rayon pool. Allocates nothing. A cloud larger than
    /// `capacity.max_voxels` is cut to its first `max_voxels` points.
    pub fn compute(&mut self, cloud: &Cloud, out: &mut FeatureSet) -> FeatureTimes {
        let t0 = Instant::now();
        let n = cloud.len().min(cloud.normals.len());
        self.select(&cloud.points[..n], out);
        self.describe(cloud, out, t0)
    }

    /// The first step of [`compute`](Self::compute): the keypoints of `points` by position
    /// alone into `out` (cleared first), so that only the normals
    /// [`describe`](Self::describe) reads need computing: the keypoints' in `grid` mode,
    /// every point's otherwise ([`needs_all_normals`](Self::needs_all_normals)).
    pub fn select(&mut self, points: &[Point], out: &mut FeatureSet) {
        out.clear();
        let n = points.len().min(self.capacity);
        self.select_keypoints(&points[..n], out);
    }

    /// Whether [`describe`](Self::describe) reads the normal of every point (`all` and
    /// `random` keypoints: the SPFH support is the whole cloud), not only the keypoints'.
    pub fn needs_all_normals(&self) -> bool {
        self.mode != KeypointMode::Grid
    }

    /// The second step of [`compute`](Self::compute): the FPFH of the keypoints
    /// [`select`](Self::select) put into `out`, from `cloud`'s normals; the times count
    /// from `t0`, the start of the selection.
    pub fn describe(&mut self, cloud: &Cloud, out: &mut FeatureSet, t0: Instant) -> FeatureTimes {
        let n = cloud.len().min(cloud.normals.len()).min(self.capacity);
        let (pts, nrm) = (&cloud.points[..n], &cloud.normals[..n]);
        self.sup_nrm.clear();
        if self.mode == KeypointMode::Grid {
            self.sup_nrm
                .extend(out.index.iter().map(|&i| nrm[i as usize]));
        }
        let grid_mode = self.mode == KeypointMode::Grid;
        let (sp, sn): (&[Point], &[Normal]) = if grid_mode {
            (&self.sup_pts, &self.sup_nrm)
        } else {
            (pts, nrm)
        };
        self.grid.build(sp, self.radius);
        let sup = Support {
            grid: &self.grid,
            pts: sp,
            nrm: sn,
            r: self.radius,
        };
        self.kp_sup.clear();
        if grid_mode {
            self.kp_sup.extend(0..out.len() as u32);
        } else {
            self.kp_sup.extend_from_slice(&out.index);
        }
        if self.max_normal_z < 1.0 {
            drop_horizontal(out, &mut self.kp_sup, sn, self.max_normal_z);
        }
        let t1 = Instant::now();
        let random = self.mode == KeypointMode::Random;
        mark_needed(&mut self.needed, &sup, &self.kp_sup, random);
        compute_spfh(&mut self.spfh, &self.needed, &sup);
        let t2 = Instant::now();
        compute_fpfh(out, &self.spfh, &self.kp_sup, &sup);
        FeatureTimes {
            keypoints_ms: ms_between(t0, t1),
            spfh_ms: ms_between(t1, t2),
            fpfh_ms: ms_between(t2, Instant::now()),
        }
    }

    /// Fills `out.index` and `out.points` (and the support cloud's points in grid mode).
    fn select_keypoints(&mut self, pts: &[Point], out: &mut FeatureSet) {
        self.sup_pts.clear();
        match self.mode {
            KeypointMode::All => out.index.extend(0..pts.len() as u32),
            KeypointMode::Random => {
                let k = self.keypoint_count.min(pts.len());
                self.perm.clear();
                self.perm.extend(0..pts.len() as u32);
                // Partial Fisher-Yates with a seeded SplitMix64: the same cloud gives the
                // same keypoints.
                let mut state = self.seed;
                for i in 0..k {
                    let j = i + (splitmix64(&mut state) % (pts.len() - i) as u64) as usize;
                    self.perm.swap(i, j);
                }
                self.perm[..k].sort_unstable();
                out.index.extend_from_slice(&self.perm[..k]);
            }
            KeypointMode::Grid => {
                self.grid.build(pts, self.keypoint_voxel);
                for c in 0..self.grid.cell_count() {
                    let (cp, ci) = self.grid.cell(c);
                    let inv = 1.0 / cp.len() as f32;
                    let centroid = cp
                        .iter()
                        .fold(Normal::zeros(), |acc, p| acc + p.coords * inv);
                    let mut best = (f32::INFINITY, 0u32);
                    for (p, &i) in cp.iter().zip(ci) {
                        let d2 = (p.coords - centroid).norm_squared();
                        if d2 < best.0 {
                            best = (d2, i);
                        }
                    }
                    out.index.push(best.1);
                }
                // Cloud order keeps neighbouring keypoints close in memory.
                out.index.sort_unstable();
                for &i in &out.index {
                    self.sup_pts.push(pts[i as usize]);
                }
            }
        }
        out.points
            .extend(out.index.iter().map(|&i| pts[i as usize]));
    }
}

/// The cloud the descriptors are computed on, its neighbour grid and the FPFH radius.
struct Support<'a> {
    grid: &'a NeighbourGrid,
    pts: &'a [Point],
    nrm: &'a [Normal],
    r: f32,
}

/// Drops the keypoints whose normal is too close to vertical (horizontal surfaces, see
/// `features.max_keypoint_normal_z`), in place and in order.
fn drop_horizontal(out: &mut FeatureSet, kp_sup: &mut Vec<u32>, sn: &[Normal], max_z: f32) {
    let mut w = 0;
    for k in 0..out.index.len() {
        let s = kp_sup[k];
        if sn[s as usize].z.abs() <= max_z {
            out.index[w] = out.index[k];
            out.points[w] = out.points[k];
            kp_sup[w] = s;
            w += 1;
        }
    }
    out.index.truncate(w);
    out.points.truncate(w);
    kp_sup.truncate(w);
}

/// Marks the support points whose SPFH an FPFH needs: with random keypoints only the
/// keypoints and their neighbours (the rest of the cloud would be wasted work), otherwise
/// every point (the keypoints cover the cloud).
fn mark_needed(needed: &mut Vec<bool>, sup: &Support, kp_sup: &[u32], random: bool) {
    needed.clear();
    if !random {
        needed.resize(sup.pts.len(), true);
        return;
    }
    needed.resize(sup.pts.len(), false);
    for &s in kp_sup {
        needed[s as usize] = true;
        sup.grid
            .for_each_within(&sup.pts[s as usize], sup.r, |j, _| {
                needed[j as usize] = true
            });
    }
}

/// The SPFH of every needed support point (zero elsewhere), over the rayon pool.
fn compute_spfh(spfh_all: &mut Vec<Descriptor>, needed: &[bool], sup: &Support) {
    spfh_all.clear();
    spfh_all.resize(sup.pts.len(), [0.0; FPFH_BINS]);
    spfh_all
        .par_iter_mut()
        .enumerate()
        .with_min_len(128)
        .for_each(|(i, h)| {
            if needed[i] {
                *h = spfh(sup.grid, sup.pts, sup.nrm, i, sup.r);
            }
        });
}

/// The FPFH of every keypoint into `out.desc`, over the rayon pool.
fn compute_fpfh(out: &mut FeatureSet, spfh_all: &[Descriptor], kp_sup: &[u32], sup: &Support) {
    out.desc.resize(out.index.len(), [0.0; FPFH_BINS]);
    out.desc
        .par_iter_mut()
        .enumerate()
        .with_min_len(128)
        .for_each(|(k, d)| {
            *d = fpfh(sup.grid, sup.pts, spfh_all, kp_sup[k] as usize, sup.r);
        });
}

fn splitmix64(state: &mut u64) -> u64 {
    *state = state.wrapping_add(0x9E37_79B9_7F4A_7C15);
    let mut z = *state;
    z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    z ^ (z >> 31)
}

/// Bins (0..11, 11..22, 22..33) of the pair feature of (p1, n1) -> (p2, n2), as Open3D's
/// `ComputePairFeatures` + `ComputeSPFHFeature`: the Darboux frame is set on the point
/// whose normal makes the smaller angle with the connecting line.
#[inline]
pub fn pair_bins(p1: &Point, n1: &Normal, p2: &Point, n2: &Normal) -> [usize; 3] {
    // Open3D returns an all-zero feature for coincident points or a degenerate frame; its
    // bins are these.
    const ZERO: [usize; 3] = [5, 16, 27];
    let mut dp = p2 - p1;
    let f4 = dp.norm();
    if f4 == 0.0 {
        return ZERO;
    }
    let angle1 = n1.dot(&dp) / f4;
    let angle2 = n2.dot(&dp) / f4;
    let (a, b, f3) = if angle1.abs() < angle2.abs() {
        dp = -dp;
        (n2, n1, -angle2)
    } else {
        (n1, n2, angle1)
    };
    let v = dp.cross(a);
    let vn = v.norm();
    if vn == 0.0 {
        return ZERO;
    }
    let v = v / vn;
    let w = a.cross(&v);
    let f2 = v.dot(b);
    let f1 = w.dot(b).atan2(a.dot(b));
    let bin = |x: f32| ((11.0 * x).floor() as i32).clamp(0, 10) as usize;
    [
        bin((f1 + std::f32::consts::PI) / (2.0 * std::f32::consts::PI)),
        11 + bin((f2 + 1.0) * 0.5),
        22 + bin((f3 + 1.0) * 0.5),
    ]
}

/// SPFH of support point `i`: histogram of pair features with every other support point
/// within `r`, each sub-histogram scaled to sum 100 (all zero without neighbours).
fn spfh(grid: &NeighbourGrid, sp: &[Point], sn: &[Normal], i: usize, r: f32) -> Descriptor {
    let mut h = [0.0f32; FPFH_BINS];
    let mut m = 0u32;
    let (p, n) = (&sp[i], &sn[i]);
    grid.for_each_within(p, r, |j, _| {
        let j = j as usize;
        if j != i {
            for b in pair_bins(p, n, &sp[j], &sn[j]) {
                h[b] += 1.0;
            }
            m += 1;
        }
    });
    if m > 0 {
        let inc = 100.0 / m as f32;
        for x in &mut h {
            *x *= inc;
        }
    }
    h
}

/// FPFH of support point `i` from the SPFH of its neighbours within `r`.
fn fpfh(grid: &NeighbourGrid, sp: &[Point], spfh: &[Descriptor], i: usize, r: f32) -> Descriptor {
    let mut acc = [0.0f32; FPFH_BINS];
    let mut any = false;
    grid.for_each_within(&sp[i], r, |j, d2| {
        if j as usize != i && d2 > 0.0 {
            any = true;
            let w = 1.0 / d2;
            for (a, s) in acc.iter_mut().zip(&spfh[j as usize]) {
                *a += s * w;
            }
        }
    });
    if !any {
        return acc;
    }
    for sub in 0..3 {
        let part = &mut acc[11 * sub..11 * sub + 11];
        let sum: f32 = part.iter().sum();
        let k = if sum != 0.0 { 100.0 / sum } else { 0.0 };
        for x in part.iter_mut() {
            *x *= k;
        }
    }
    for (a, s) in acc.iter_mut().zip(&spfh[i]) {
        *a += s;
    }
    acc
}
