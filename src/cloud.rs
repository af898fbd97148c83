//! Point clouds after preprocessing: range crop, voxel grid, normals, and the 3-D
//! neighbour grid they (and FPFH, and prior-gated matching) search with.
//!
//! Points are `nalgebra::Point3<f32>` (12 bytes, `repr(C)`, the same layout as `[f32; 3]`):
//! f32 halves memory traffic against f64 and is ample for metres at LiDAR range (1e-5 m at
//! 100 m); nalgebra gives the arithmetic (`p - q`, `dot`, `cross`) without hand-rolled
//! helpers. Geometry that accumulates (Procrustes, ICP normal equations) should widen to
//! f64 itself.
//!
//! Neighbour search: kiddo 6 only builds trees through `new_from_*` constructors that
//! allocate a fresh tree (no rebuild into existing storage) and its radius queries return a
//! `Vec`, so the per-sweep path cannot use it without allocating. [`NeighbourGrid`] is a
//! hashed uniform grid (as KISS-ICP's `VoxelHashMap`) rebuilt into preallocated storage by a
//! counting sort; with one point per voxel and radii of a few voxels it visits few points.

use nalgebra::{Matrix3, Point3, Vector3};
use rayon::prelude::*;

use crate::config::grid_parts;
use crate::table::{FixedTable, VoxelKey};
use crate::{Config, RawPoint};

/// A 3-D point (m).
pub type Point = Point3<f32>;
/// A unit normal.
pub type Normal = Vector3<f32>;

/// A voxelised cloud with one normal per point. Capacity is fixed at construction
/// ([`Preprocessor::new_cloud`]: `capacity.max_voxels`) and never grown.
#[derive(Clone, Debug)]
pub struct Cloud {
    pub points: Vec<Point>,
    /// Unit normals oriented towards the sensor (the origin of the sweep's frame); filled by
    /// [`Preprocessor::estimate_normals`], same length as `points`.
    pub normals: Vec<Normal>,
    /// Mean time (s from the stamp) of each voxel's raw points, when the sweep was
    /// voxelised with per-point times (a deskewed raw sweep); else empty.
    pub times: Vec<f32>,
}

impl Cloud {
    /// An empty cloud that can hold `capacity` points without allocating.
    pub fn with_capacity(capacity: usize) -> Cloud {
        Cloud {
            points: Vec::with_capacity(capacity),
            normals: Vec::with_capacity(capacity),
            times: Vec::with_capacity(capacity),
        }
    }
    pub fn len(&self) -> usize {
        self.points.len()
    }
    pub fn is_empty(&self) -> bool {
        self.points.is_empty()
    }
    pub fn capacity(&self) -> usize {
        self.points.capacity().min(self.normals.capacity())
    }
    pub fn clear(&mut self) {
        self.points.clear();
        self.normals.clear();
        self.times.clear();
    }
}

/// What preprocessing kept and dropped, per sweep.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, serde::Serialize)]
pub struct PreprocessStats {
    /// Raw points offered.
    pub input: usize,
    /// Raw points beyond `capacity.max_points` (the first `max_points` are used).
    pub truncated: usize,
    /// Points outside `[min_range, max_range]` or non-finite, or (never, for a valid
    /// config: `max_range / voxel_size <= 1e6` cells) beyond the voxel key range.
    pub cropped: usize,
    /// Points dropped because their voxel was new while the cloud was full
    /// (`capacity.max_voxels`): voxels are created in input order until the cloud is full,
    /// later new voxels are not created; points of existing voxels still count.
    pub voxel_overflow_points: usize,
    /// Voxelised points produced.
    pub voxels: usize,
    /// Points whose neighbourhood was too small or degenerate for a PCA normal; they get
    /// the unit vector towards the sensor instead. Of the normals computed when preparing:
    /// all of them, or for a lazy slot (the odometry's) the keypoints'.
    pub normal_fallbacks: usize,
}

/// Crop + voxel grid + normals, with every buffer sized once from the config.
///
/// Representative point of a voxel: the centroid of its points. It is one pass (no second
/// hash lookup per raw point, as "nearest to the centroid" needs), independent of the point
/// order, averages the range noise (~2 cm on an HDL-64E), which steadies normals and FPFH,
/// and it is what Open3D's `voxel_down_sample` (the FPFH + RANSAC baseline) does. Its cost:
/// on a crease the centroid lies up to v/2 off both surfaces, which ICP tolerates.
pub struct Preprocessor {
    min_r2: f32,
    max_r2: f32,
    inv_voxel: f32,
    max_points: usize,
    /// The voxel grid of each part of a sweep (one per pool thread, at most
    /// `config::MAX_GRID_PARTS`), merged into the first in point order.
    parts: Vec<VoxelSums>,
    normals: Normals,
}

/// Points below which a sweep is gridded in one part (the split costs more than it saves).
const MIN_POINTS_PER_PART: usize = 16_384;

/// The voxel grid of a run of points: voxel key -> index into the sums, in order of each
/// voxel's first point. Full: a new voxel is refused and its points counted in
/// `voxel_overflow_points` (the cloud has no room for it anyway).
struct VoxelSums {
    voxels: FixedTable,
    /// Each voxel's key, by index.
    keys: Vec<u64>,
    sums: Vec<[f64; 3]>,
    counts: Vec<u32>,
    /// Sum of the per-point times per voxel (when given).
    tsums: Vec<f64>,
    /// The last voxel looked up (key, index); `NO_KEY` after a reset.
    last: (u64, usize),
    stats: PreprocessStats,
}

impl Preprocessor {
    pub fn new(cfg: &Config) -> Preprocessor {
        Preprocessor::with_normals(cfg, cfg.capacity.max_voxels)
    }

    /// A preprocessor whose own normals ([`run`](Self::run),
    /// [`estimate_normals`](Self::estimate_normals)) have room for `normal_points` points:
    /// a caller that keeps each cloud's normals with the cloud ([`Normals`]) needs none.
    pub(crate) fn with_normals(cfg: &Config, normal_points: usize) -> Preprocessor {
        let p = &cfg.preprocess;
        let max_voxels = cfg.capacity.max_voxels;
        Preprocessor {
            min_r2: (p.min_range * p.min_range) as f32,
            max_r2: (p.max_range * p.max_range) as f32,
            inv_voxel: (1.0 / p.voxel_size) as f32,
            max_points: cfg.capacity.max_points,
            parts: (0..grid_parts(cfg.threads))
                .map(|_| VoxelSums::new(max_voxels))
                .collect(),
            normals: Normals::new(normal_points, normal_radius(cfg)),
        }
    }

    /// A cloud with capacity `capacity.max_voxels`.
    pub fn new_cloud(&self) -> Cloud {
        Cloud::with_capacity(self.parts[0].voxels.capacity())
    }

    /// Crop + voxel grid + normals: `raw` -> `out` (cleared first). Allocates nothing.
    pub fn run(&mut self, raw: &[RawPoint], out: &mut Cloud) -> PreprocessStats {
        self.run_timed(raw, None, out)
    }

    /// [`run`](Self::run), with the mean per-point time of each voxel in `out.times` when
    /// `times` (one per raw point) is given.
    pub fn run_timed(
        &mut self,
        raw: &[RawPoint],
        times: Option<&[f32]>,
        out: &mut Cloud,
    ) -> PreprocessStats {
        let mut stats = self.voxelize_timed(raw, times, out);
        stats.normal_fallbacks = self.estimate_normals(out);
        stats
    }

    /// Crop + voxel grid only (`out.normals` left empty). Voxels are emitted in the order
    /// of their first point in `raw`, so the output is deterministic.
    pub fn voxelize(&mut self, raw: &[RawPoint], out: &mut Cloud) -> PreprocessStats {
        self.voxelize_timed(raw, None, out)
    }

    /// [`voxelize`](Self::voxelize), with voxel times from `times` (see
    /// [`run_timed`](Self::run_timed)).
    pub fn voxelize_timed(
        &mut self,
        raw: &[RawPoint],
        times: Option<&[f32]>,
        out: &mut Cloud,
    ) -> PreprocessStats {
        out.clear();
        let input = raw.len();
        let take = input.min(self.max_points);
        let (raw, times) = (&raw[..take], times.filter(|t| t.len() >= take));
        // Never more voxels than the output cloud can hold (a caller-made cloud may be
        // smaller than `capacity.max_voxels`).
        let limit = self.parts[0].voxels.capacity().min(out.capacity());
        let n = self.parts.len().min(take / MIN_POINTS_PER_PART).max(1);
        let chunk = take.div_ceil(n).max(1);
        let crop = (self.min_r2, self.max_r2, self.inv_voxel);
        // Each part grids a contiguous run of the points; merged in order, the voxels keep
        // the order of their first point and the cap keeps the first `limit` of them, as
        // one pass over all the points would.
        self.parts[..n]
            .par_iter_mut()
            .enumerate()
            .for_each(|(k, part)| {
                let lo = (k * chunk).min(take);
                let hi = ((k + 1) * chunk).min(take);
                part.grid(&raw[lo..hi], times.map(|t| &t[lo..hi]), crop, limit);
            });
        let (first, rest) = self.parts.split_at_mut(1);
        let acc = &mut first[0];
        let rest = &rest[..n - 1];
        if rest.iter().any(|p| p.stats.voxel_overflow_points > 0) {
            // A later part filled its grid: some of the voxels it refused may be earlier
            // parts' (whose points count), which only one pass can tell. Rare: the sweep
            // has more voxels than the capacity.
            acc.grid(raw, times, crop, limit);
        } else {
            for part in rest {
                acc.merge(part, limit);
            }
        }
        let mut stats = PreprocessStats {
            input,
            truncated: input - take,
            ..acc.stats
        };
        if times.is_some() {
            let t = acc.tsums.iter().zip(&acc.counts);
            out.times.extend(t.map(|(s, &c)| (s / c as f64) as f32));
        }
        acc.emit_centroids(out);
        stats.voxels = out.len();
        stats
    }

    /// PCA normals for `cloud.points` into `cloud.normals` (all neighbours within
    /// `features.normal_radius * v`, the point itself included, as Open3D), oriented towards
    /// the sensor at the origin. Returns the number of fallback normals. Uses the current
    /// rayon pool; allocates nothing.
    pub fn estimate_normals(&mut self, cloud: &mut Cloud) -> usize {
        self.normals.index(cloud);
        self.normals.all(cloud)
    }
}

impl VoxelSums {
    fn new(max_voxels: usize) -> VoxelSums {
        VoxelSums {
            voxels: FixedTable::for_cells(max_voxels),
            keys: Vec::with_capacity(max_voxels),
            sums: Vec::with_capacity(max_voxels),
            counts: Vec::with_capacity(max_voxels),
            tsums: Vec::with_capacity(max_voxels),
            last: (NO_KEY, 0),
            stats: PreprocessStats::default(),
        }
    }

    /// Grids `raw` (with its `times`) from empty: crop `(min_r2, max_r2, inv_voxel)`, at
    /// most `limit` voxels.
    fn grid(
        &mut self,
        raw: &[RawPoint],
        times: Option<&[f32]>,
        (min_r2, max_r2, inv_voxel): (f32, f32, f32),
        limit: usize,
    ) {
        self.voxels.clear();
        self.keys.clear();
        self.sums.clear();
        self.counts.clear();
        self.tsums.clear();
        self.last = (NO_KEY, 0);
        self.stats = PreprocessStats::default();
        for (i, p) in raw.iter().enumerate() {
            let (x, y, z) = (p[0], p[1], p[2]);
            let r2 = x * x + y * y + z * z;
            // Written so that NaN fails the test and is cropped.
            if !(r2 >= min_r2 && r2 <= max_r2) {
                self.stats.cropped += 1;
                continue;
            }
            // Beyond the key range: far outside any valid `max_range`, cropped as well.
            let Some(key) = VoxelKey::of(&Point::new(x, y, z), inv_voxel) else {
                self.stats.cropped += 1;
                continue;
            };
            let Some(id) = self.voxel_id(key.key(), limit) else {
                self.stats.voxel_overflow_points += 1;
                continue;
            };
            let s = &mut self.sums[id];
            s[0] += x as f64;
            s[1] += y as f64;
            s[2] += z as f64;
            self.counts[id] += 1;
            if let Some(t) = times {
                self.tsums[id] += t[i] as f64;
            }
        }
    }

    /// Index of the voxel `key` into the sums, created when new and fewer than `limit`
    /// voxels exist; `None` when it is new and the grid is full.
    #[inline]
    fn voxel_id(&mut self, key: u64, limit: usize) -> Option<usize> {
        // Consecutive points of a scan line often share a voxel: no table probe then.
        if key == self.last.0 {
            return Some(self.last.1);
        }
        if let Some(id) = self.voxels.get(key) {
            self.last = (key, id as usize);
            return Some(id as usize);
        }
        let next = self.sums.len();
        if next >= limit {
            return None;
        }
        let inserted = self.voxels.insert(key, next as u32);
        debug_assert!(inserted.is_ok(), "limit <= capacity");
        self.last = (key, next);
        self.keys.push(key);
        self.sums.push([0.0; 3]);
        self.counts.push(0);
        self.tsums.push(0.0);
        Some(next)
    }

    /// Adds `later`, the grid of the points after this grid's, voxel by voxel in its
    /// order: a voxel both hold sums up, a new one is appended while fewer than `limit`
    /// exist, else its points are dropped as overflow.
    fn merge(&mut self, later: &VoxelSums, limit: usize) {
        self.stats.cropped += later.stats.cropped;
        self.stats.voxel_overflow_points += later.stats.voxel_overflow_points;
        for (j, &key) in later.keys.iter().enumerate() {
            let Some(id) = self.voxel_id(key, limit) else {
                self.stats.voxel_overflow_points += later.counts[j] as usize;
                continue;
            };
            let (s, t) = (&mut self.sums[id], &later.sums[j]);
            s[0] += t[0];
            s[1] += t[1];
            s[2] += t[2];
            self.counts[id] += later.counts[j];
            self.tsums[id] += later.tsums[j];
        }
    }

    /// One point per voxel, the centroid of its points, in voxel creation order.
    fn emit_centroids(&self, out: &mut Cloud) {
        for (s, &c) in self.sums.iter().zip(&self.counts) {
            let inv = 1.0 / c as f64;
            out.points.push(Point::new(
                (s[0] * inv) as f32,
                (s[1] * inv) as f32,
                (s[2] * inv) as f32,
            ));
        }
    }
}

/// The PCA normal radius of `cfg` (m).
pub fn normal_radius(cfg: &Config) -> f32 {
    (cfg.features.normal_radius * cfg.preprocess.voxel_size) as f32
}

/// The normals of one cloud, computed on demand from the cloud as it was indexed: its
/// neighbour grid (which copies the points, so a later correction of the cloud's points, a
/// second deskew, does not change them) and which normals exist. The odometry computes
/// only the normals something reads: the keypoints' and those of the points the map
/// stores, a fraction of the sweep once the map around the path is full.
pub struct Normals {
    grid: NeighbourGrid,
    radius: f32,
    done: Vec<bool>,
    /// Points whose normal is computed next, and their normals.
    todo: Vec<u32>,
    scratch: Vec<Normal>,
}

impl Normals {
    /// Room for clouds of up to `max_points` points; PCA radius `radius` (m).
    pub fn new(max_points: usize, radius: f32) -> Normals {
        Normals {
            grid: NeighbourGrid::new(max_points),
            radius,
            done: Vec::with_capacity(max_points),
            todo: Vec::with_capacity(max_points),
            scratch: Vec::with_capacity(max_points),
        }
    }

    /// Indexes `cloud.points`; afterwards `cloud.normals` has one zero (missing) normal per
    /// point. Allocates nothing.
    pub fn index(&mut self, cloud: &mut Cloud) {
        let n = cloud.points.len();
        self.grid.build(&cloud.points, self.radius);
        cloud.normals.clear();
        cloud.normals.resize(n, Normal::zeros());
        self.done.clear();
        self.done.resize(n, false);
    }

    /// Whether the normal of point `i` was computed since the last [`index`](Self::index).
    pub fn has(&self, i: usize) -> bool {
        self.done.get(i).copied().unwrap_or(false)
    }

    /// Computes every missing normal of the indexed cloud (`cloud` as given to
    /// [`index`](Self::index), its points possibly corrected since); returns how many of
    /// the normals computed fell back to the direction of the sensor. Uses the current
    /// rayon pool.
    pub fn all(&mut self, cloud: &mut Cloud) -> usize {
        let n = self.done.len().min(cloud.normals.len());
        if self.done[..n].iter().all(|&d| d) {
            self.todo.clear();
            return 0;
        }
        self.every_normal(cloud)
    }

    /// Computes the missing normals of the points `which` (indices into the cloud);
    /// returns how many of the normals computed fell back to the direction of the sensor.
    /// Uses the current rayon pool; allocates nothing.
    pub fn at(&mut self, cloud: &mut Cloud, which: impl Iterator<Item = usize>) -> usize {
        let n = self.done.len().min(cloud.normals.len());
        self.todo.clear();
        for i in which {
            if i < n && !self.done[i] {
                self.done[i] = true;
                self.todo.push(i as u32);
            }
        }
        // A point alone costs its own 27 cell lookups; the whole cloud, cell by cell, one
        // lookup set per cell: beyond a third of the cloud, all of it is cheaper.
        if 3 * self.todo.len() > n {
            return self.every_normal(cloud);
        }
        self.compute_todo(cloud)
    }

    /// Every normal of the indexed cloud, cell by cell (one neighbourhood lookup per cell)
    /// in the grid's order, then back to the cloud's order.
    fn every_normal(&mut self, cloud: &mut Cloud) -> usize {
        let n = self.done.len().min(cloud.normals.len());
        let (grid, r) = (&self.grid, self.radius);
        self.scratch.clear();
        self.scratch.resize(grid.len(), Normal::zeros());
        let mut fallbacks = grid.par_each_point(&mut self.scratch, &|around, k, out| {
            point_normal(Some(around), grid.sorted_point(k).0, r, out)
        });
        for (k, nrm) in self.scratch.iter().enumerate() {
            cloud.normals[grid.sorted_point(k).1 as usize] = *nrm;
        }
        for i in 0..n {
            if !grid.is_indexed(i) {
                fallbacks += self.unindexed_normal(cloud, i);
            }
        }
        self.done[..n].fill(true);
        self.todo.clear();
        self.todo.extend(0..n as u32);
        fallbacks
    }

    /// The points whose normals the last [`at`](Self::at) (or a partial
    /// [`all`](Self::all)) computed.
    pub fn last_computed(&self) -> &[u32] {
        &self.todo
    }

    /// The normals of `todo`, in parallel, then into the cloud.
    fn compute_todo(&mut self, cloud: &mut Cloud) -> usize {
        let (grid, r) = (&self.grid, self.radius);
        self.scratch.clear();
        self.scratch.resize(self.todo.len(), Normal::zeros());
        let mut fallbacks = self
            .scratch
            .par_iter_mut()
            .zip(self.todo.par_iter())
            .with_min_len(64)
            .map(|(out, &i)| match grid.around_of(i as usize) {
                Some((p, around)) => point_normal(Some(&around), p, r, out),
                None => 0,
            })
            .sum();
        for (&i, nrm) in self.todo.iter().zip(&self.scratch) {
            if grid.is_indexed(i as usize) {
                cloud.normals[i as usize] = *nrm;
            }
        }
        for k in 0..self.todo.len() {
            let i = self.todo[k] as usize;
            if !grid.is_indexed(i) {
                fallbacks += self.unindexed_normal(cloud, i);
            }
        }
        fallbacks
    }

    /// Whether the neighbourhood of point `i` (the normal's PCA support) spreads over a
    /// surface: the middle eigenvalue of its covariance is at least `min_planarity` times
    /// the largest. A neighbourhood holding one scan ring of a sparse sensor is a line
    /// (middle eigenvalue ~ 0): its smallest eigenvector is arbitrary in the plane
    /// perpendicular to the line, so the normal says nothing about the surface. False for
    /// a point with fewer than 3 neighbours or not indexed.
    pub fn is_planar(&self, i: usize, min_planarity: f64) -> bool {
        let Some((p, around)) = self.grid.around_of(i) else {
            return false;
        };
        let (cnt, s, ss) = moments(Some(&around), p, self.radius);
        if cnt < 3 {
            return false;
        }
        let e = covariance(cnt, &s, &ss).symmetric_eigenvalues();
        let (lo, hi) = (e.min(), e.max());
        let mid = e.sum() - lo - hi;
        hi > 0.0 && mid >= min_planarity * hi
    }

    /// The normal of a point the grid did not index (beyond its capacity, or without a
    /// cell): from the indexed points around it, if any.
    fn unindexed_normal(&self, cloud: &mut Cloud, i: usize) -> usize {
        let p = cloud.points[i];
        let around = self.grid.around_point(&p);
        point_normal(around.as_ref(), p, self.radius, &mut cloud.normals[i])
    }
}

/// Offset moments of the neighbourhood of `p`: count, sum and the six distinct second
/// moments (xx, xy, xz, yy, yz, zz). Offsets from `p`, not absolute coordinates, so there
/// is no cancellation at 100 m.
#[inline]
fn moments(around: Option<&Around>, p: Point, r: f32) -> (u32, Vector3<f64>, [f64; 6]) {
    let mut cnt = 0u32;
    let mut s = Vector3::<f64>::zeros();
    let mut ss = [0.0f64; 6];
    let Some(around) = around else {
        return (cnt, s, ss);
    };
    around.for_each_point_within(&p, r, |q| {
        let d = (q - p).cast::<f64>();
        cnt += 1;
        s += d;
        ss[0] += d.x * d.x;
        ss[1] += d.x * d.y;
        ss[2] += d.x * d.z;
        ss[3] += d.y * d.y;
        ss[4] += d.y * d.z;
        ss[5] += d.z * d.z;
    });
    (cnt, s, ss)
}

/// The covariance of `cnt` offsets from their sum `s` and second moments `ss`.
#[inline]
fn covariance(cnt: u32, s: &Vector3<f64>, ss: &[f64; 6]) -> Matrix3<f64> {
    let k = 1.0 / cnt as f64;
    let m = s * k;
    Matrix3::new(
        ss[0] * k - m.x * m.x,
        ss[1] * k - m.x * m.y,
        ss[2] * k - m.x * m.z,
        ss[1] * k - m.x * m.y,
        ss[3] * k - m.y * m.y,
        ss[4] * k - m.y * m.z,
        ss[2] * k - m.x * m.z,
        ss[4] * k - m.y * m.z,
        ss[5] * k - m.z * m.z,
    )
}

/// The PCA normal of `p` into `out`, oriented towards the sensor; returns 1 when it falls
/// back to the direction of the sensor (too few neighbours or a degenerate spread).
#[inline]
fn point_normal(around: Option<&Around>, p: Point, r: f32, out: &mut Normal) -> usize {
    let (cnt, s, ss) = moments(around, p, r);
    let normal = if cnt >= 3 {
        smallest_eigenvector(&covariance(cnt, &s, &ss))
    } else {
        None
    };
    let towards_sensor = -p.coords;
    match normal {
        Some(nrm) => {
            let nrm = nrm.cast::<f32>();
            *out = if nrm.dot(&towards_sensor) < 0.0 {
                -nrm
            } else {
                nrm
            };
            0
        }
        None => {
            *out = towards_sensor
                .try_normalize(1e-12)
                .unwrap_or_else(Normal::z);
            1
        }
    }
}

/// Unit eigenvector of the smallest eigenvalue of a symmetric 3x3 matrix, in closed form:
/// eigenvalues by the trigonometric method (Smith 1961), the eigenvector as the largest
/// cross product of two rows of `A - lambda I`. About three times faster than nalgebra's
/// iterative `SymmetricEigen` (figures in BENCHMARKS.md) and agrees with it to 1e-6 in
/// direction whenever the smallest eigenvalue is separated (test). `None` when the
/// matrix is zero, non-finite, or the smallest eigenvalue is (near) repeated, so the
/// direction is undefined (a line or a single point).
pub fn smallest_eigenvector(a: &Matrix3<f64>) -> Option<Vector3<f64>> {
    let scale = a.abs().max();
    // (NaN fails `is_finite`.)
    if !scale.is_finite() || scale <= 0.0 {
        return None;
    }
    let a = a / scale;
    let p1 = a[(0, 1)].powi(2) + a[(0, 2)].powi(2) + a[(1, 2)].powi(2);
    let lambda = if p1 == 0.0 {
        a[(0, 0)].min(a[(1, 1)]).min(a[(2, 2)])
    } else {
        let q = a.trace() / 3.0;
        let p2 =
            (a[(0, 0)] - q).powi(2) + (a[(1, 1)] - q).powi(2) + (a[(2, 2)] - q).powi(2) + 2.0 * p1;
        let p = (p2 / 6.0).sqrt();
        let b = (a - Matrix3::identity() * q) / p;
        let r = (b.determinant() / 2.0).clamp(-1.0, 1.0);
        let phi = r.acos() / 3.0;
        q + 2.0 * p * (phi + 2.0 * std::f64::consts::FRAC_PI_3).cos()
    };
    let m = a - Matrix3::identity() * lambda;
    let (r0, r1, r2) = (
        m.row(0).transpose(),
        m.row(1).transpose(),
        m.row(2).transpose(),
    );
    let c = [r0.cross(&r1), r0.cross(&r2), r1.cross(&r2)];
    let best = c
        .iter()
        .max_by(|x, y| x.norm_squared().total_cmp(&y.norm_squared()))?;
    // The rows of a unit-scale matrix: a cross product this small means rank <= 1 of
    // A - lambda I, i.e. a repeated smallest eigenvalue.
    if best.norm_squared() < 1e-18 {
        return None;
    }
    Some(best.normalize())
}

/// Fixed-capacity 3-D neighbour grid (a hashed uniform grid, cell = search radius, points
/// sorted by cell). Rebuilt per cloud into the same storage; queries visit the 27 cells
/// around the query point.
///
/// Points beyond the voxel key range (+-[`VoxelKey::LIMIT`] cells) or non-finite are not
/// indexed, and a query there finds nothing; cells are at least half a voxel and the config
/// keeps `max_range` within 1e6 such cells, so a cropped cloud never has such points.
pub struct NeighbourGrid {
    /// Cell key -> cell index (order of each cell's first point). Never full: it holds
    /// `max_points` cells and a build indexes at most `max_points` points.
    cells: FixedTable,
    /// Cell of each input point (`NO_CELL`: not indexed).
    cell_of: Vec<u32>,
    start: Vec<u32>,
    fill: Vec<u32>,
    sorted: Vec<Point>,
    sorted_idx: Vec<u32>,
    /// Position of each input point in the sorted order (`NO_CELL`: not indexed).
    slot_of: Vec<u32>,
    inv_cell: f32,
    max_points: usize,
}

/// The indexed points of the (up to) 27 cells around one cell: what a radius query from
/// anywhere in that cell visits, looked up once for all the cell's points.
pub struct Around<'a> {
    grid: &'a NeighbourGrid,
    /// Ranges of the grid's sorted order, in the order a query visits the cells.
    ranges: heapless::Vec<(u32, u32), 27>,
}

impl Around<'_> {
    /// Calls `f(point)` for every point of these cells within `radius` of `q`, in the order
    /// of [`for_each_within`](Self::for_each_within); the points as indexed.
    #[inline]
    pub fn for_each_point_within(&self, q: &Point, radius: f32, mut f: impl FnMut(&Point)) {
        self.each_slot_within(q, radius, |k, _| f(&self.grid.sorted[k]));
    }

    /// Calls `f(index, squared_distance)` for every point of these cells within `radius`
    /// of `q` (`q` in the centre cell, `radius <= cell`), in the order of
    /// [`NeighbourGrid::for_each_within`].
    #[inline]
    pub fn for_each_within(&self, q: &Point, radius: f32, mut f: impl FnMut(u32, f32)) {
        self.each_slot_within(q, radius, |k, d2| f(self.grid.sorted_idx[k], d2));
    }

    /// `f(sorted position, squared distance)` for every point within `radius` of `q`.
    #[inline]
    fn each_slot_within(&self, q: &Point, radius: f32, mut f: impl FnMut(usize, f32)) {
        let g = self.grid;
        let r2 = radius * radius;
        for &(a, b) in &self.ranges {
            for k in a as usize..b as usize {
                let d2 = (g.sorted[k] - q).norm_squared();
                if d2 <= r2 {
                    f(k, d2);
                }
            }
        }
    }
}

const NO_CELL: u32 = u32::MAX;
/// No voxel key has bit 63 set (see [`VoxelKey`]).
const NO_KEY: u64 = u64::MAX;

impl NeighbourGrid {
    /// Storage for up to `max_points` points.
    pub fn new(max_points: usize) -> NeighbourGrid {
        NeighbourGrid {
            cells: FixedTable::for_cells(max_points),
            cell_of: Vec::with_capacity(max_points),
            start: Vec::with_capacity(max_points + 1),
            fill: Vec::with_capacity(max_points + 1),
            sorted: Vec::with_capacity(max_points),
            sorted_idx: Vec::with_capacity(max_points),
            slot_of: Vec::with_capacity(max_points),
            inv_cell: 1.0,
            max_points,
        }
    }

    /// Points indexed by the last [`build`](Self::build).
    pub fn len(&self) -> usize {
        self.sorted.len()
    }

    pub fn is_empty(&self) -> bool {
        self.sorted.is_empty()
    }

    /// Indexes `points` (at most `max_points`; extra points are ignored) with cell edge
    /// `cell` (m); radius queries are exact for radii <= `cell`. Allocates nothing.
    pub fn build(&mut self, points: &[Point], cell: f32) {
        let n = points.len().min(self.max_points);
        self.inv_cell = 1.0 / cell;
        self.cells.clear();
        self.cell_of.clear();
        self.start.clear();
        let mut last = (NO_KEY, NO_CELL);
        for p in &points[..n] {
            let Some(key) = VoxelKey::of(p, self.inv_cell) else {
                self.cell_of.push(NO_CELL);
                continue;
            };
            // Neighbouring points of the input often share a cell: no table probe then.
            let found = if key.key() == last.0 {
                Some(last.1)
            } else {
                self.cells.get(key.key())
            };
            let c = match found {
                Some(c) => c,
                None => {
                    let c = self.start.len() as u32;
                    let inserted = self.cells.insert(key.key(), c);
                    debug_assert!(inserted.is_ok(), "at most max_points cells");
                    self.start.push(0);
                    c
                }
            };
            last = (key.key(), c);
            self.cell_of.push(c);
            self.start[c as usize] += 1;
        }
        // Exclusive prefix sum: start[c] = first slot of cell c, start[ncells] = indexed
        // points.
        let mut acc = 0u32;
        for s in self.start.iter_mut() {
            let c = *s;
            *s = acc;
            acc += c;
        }
        self.start.push(acc);
        self.fill.clear();
        self.fill.extend_from_slice(&self.start);
        self.sorted.clear();
        self.sorted.resize(acc as usize, Point::origin());
        self.sorted_idx.clear();
        self.sorted_idx.resize(acc as usize, 0);
        self.slot_of.clear();
        self.slot_of.resize(n, NO_CELL);
        for (i, p) in points[..n].iter().enumerate() {
            let c = self.cell_of[i];
            if c == NO_CELL {
                continue;
            }
            let slot = self.fill[c as usize] as usize;
            self.slot_of[i] = slot as u32;
            self.fill[c as usize] += 1;
            self.sorted[slot] = *p;
            self.sorted_idx[slot] = i as u32;
        }
    }

    /// Calls `f(index, squared_distance)` for every indexed point within `radius` of `q`
    /// (`radius <= cell`), in no particular order.
    #[inline]
    pub fn for_each_within(&self, q: &Point, radius: f32, f: impl FnMut(u32, f32)) {
        if let Some(around) = self.around_point(q) {
            around.for_each_within(q, radius, f);
        }
    }

    /// The cells around the cell of `q` (`None` when `q` has no cell or nothing is
    /// indexed).
    #[inline]
    pub fn around_point(&self, q: &Point) -> Option<Around<'_>> {
        if self.sorted.is_empty() {
            return None;
        }
        VoxelKey::of(q, self.inv_cell).map(|centre| self.around(&centre))
    }

    /// The cells around the cell of sorted point `k`.
    #[inline]
    fn around_sorted(&self, k: usize) -> Around<'_> {
        match VoxelKey::of(&self.sorted[k], self.inv_cell) {
            Some(centre) => self.around(&centre),
            // Not reached: an indexed point has a cell.
            None => Around {
                grid: self,
                ranges: heapless::Vec::new(),
            },
        }
    }

    #[inline]
    fn around(&self, centre: &VoxelKey) -> Around<'_> {
        let mut ranges = heapless::Vec::new();
        for dx in -1..=1 {
            for dy in -1..=1 {
                for dz in -1..=1 {
                    if let Some(c) = self.cells.get(centre.neighbour([dx, dy, dz])) {
                        let c = c as usize;
                        // At most 27 pushes into room for 27.
                        let _ = ranges.push((self.start[c], self.start[c + 1]));
                    }
                }
            }
        }
        Around { grid: self, ranges }
    }

    /// Input point `i` as indexed and the cells around it (`None`: not indexed).
    #[inline]
    pub fn around_of(&self, i: usize) -> Option<(Point, Around<'_>)> {
        let c = *self.cell_of.get(i)?;
        if c == NO_CELL {
            return None;
        }
        let k = self.slot_of[i] as usize;
        Some((self.sorted[k], self.around_sorted(k)))
    }

    /// Whether input point `i` of the last build is indexed.
    pub fn is_indexed(&self, i: usize) -> bool {
        self.cell_of.get(i).is_some_and(|&c| c != NO_CELL)
    }

    /// Indexed point `k` in the grid's sorted order (cell by cell): position and input
    /// index.
    #[inline]
    pub fn sorted_point(&self, k: usize) -> (Point, u32) {
        (self.sorted[k], self.sorted_idx[k])
    }

    /// Calls `f(around, k, &mut out[k])` for every indexed point `k` in sorted order
    /// (`out.len() == self.len()`), with the cells around `k`'s cell looked up once per
    /// cell, in parallel over the cells on the current rayon pool; returns the sum of what
    /// `f` returns. Allocates nothing.
    pub fn par_each_point<T: Send>(
        &self,
        out: &mut [T],
        f: &(impl Fn(&Around, usize, &mut T) -> usize + Sync),
    ) -> usize {
        assert_eq!(out.len(), self.len(), "one output per indexed point");
        self.par_cells(0..self.cell_count(), out, f)
    }

    fn par_cells<T: Send>(
        &self,
        cells: std::ops::Range<usize>,
        out: &mut [T],
        f: &(impl Fn(&Around, usize, &mut T) -> usize + Sync),
    ) -> usize {
        let (a, b) = (self.start[cells.start], self.start[cells.end]);
        if cells.len() <= 1 || b - a <= 256 {
            let mut sum = 0;
            for c in cells {
                let around = self.around_sorted(self.start[c] as usize);
                for k in self.start[c] as usize..self.start[c + 1] as usize {
                    sum += f(&around, k, &mut out[k - a as usize]);
                }
            }
            return sum;
        }
        // Split at the cell boundary nearest half of the points.
        let half = a + (b - a) / 2;
        let mid = (cells.start + self.start[cells.clone()].partition_point(|&s| s < half))
            .clamp(cells.start + 1, cells.end - 1);
        let (lo, hi) = out.split_at_mut((self.start[mid] - a) as usize);
        let (x, y) = rayon::join(
            || self.par_cells(cells.start..mid, lo, f),
            || self.par_cells(mid..cells.end, hi, f),
        );
        x + y
    }

    /// Number of non-empty cells of the last build.
    pub fn cell_count(&self) -> usize {
        self.start.len().saturating_sub(1)
    }

    /// The points of cell `c` (`c < cell_count()`, in order of each cell's first point in
    /// the input) and their input indices (in input order): a grid built with cell edge `e`
    /// is also a voxel grid of edge `e` over the input.
    pub fn cell(&self, c: usize) -> (&[Point], &[u32]) {
        let (a, b) = (self.start[c] as usize, self.start[c + 1] as usize);
        (&self.sorted[a..b], &self.sorted_idx[a..b])
    }

    /// The nearest indexed point within `radius` (<= cell) of `q`: (index, squared
    /// distance); ties go to the lower index.
    pub fn nearest(&self, q: &Point, radius: f32) -> Option<(u32, f32)> {
        let mut best: Option<(u32, f32)> = None;
        self.for_each_within(q, radius, |i, d2| {
            if best.is_none_or(|(bi, bd)| d2 < bd || (d2 == bd && i < bi)) {
                best = Some((i, d2));
            }
        });
        best
    }
}
