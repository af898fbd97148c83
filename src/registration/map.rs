//! A bounded voxel hash map of points with normals (KISS-ICP's `VoxelHashMap`, with a fixed
//! capacity): the ICP target for pair polishing and the odometry's local map.
//!
//! - Space is cut into cubic voxels of edge `voxel_size`; each voxel keeps up to
//!   `points_per_voxel` points, a new point only when it is at least
//!   `voxel_size / sqrt(points_per_voxel)` from the voxel's points (KISS-ICP's rule: points
//!   spread over the voxel instead of piling up where the sensor sees densely).
//! - Capacity is `capacity` voxels, fixed at construction; all storage is allocated then.
//!   **Eviction policy**: (1) [`VoxelMap::remove_far`] drops voxels whose first point is
//!   farther than a radius from a centre (the odometry calls it with the current pose);
//!   (2) when an insert brings more points than there are free voxels, the *oldest* voxels
//!   (least recently updated, by insert count) are evicted first to make room; (3) if a
//!   single insert still does not fit, its remaining new voxels are not created and are
//!   counted in [`InsertStats::dropped`]. Nothing ever grows.
//! - Normals are supplied on insert (rotated into the map frame). The preprocessing computes
//!   PCA normals for every voxelised point anyway (FPFH needs them), so storing them costs
//!   24 bytes a point and no time, while computing a normal per ICP query from the voxel's
//!   points would cost a 3x3 eigen-decomposition per query per iteration. A zero normal means
//!   "unknown"; the ICP then uses a point-to-point residual for that match.
//! - [`VoxelMap::nearest`] is exact for `max_dist <= voxel_size` (27 neighbours at most).
//!   It visits the query's voxel first and then only the neighbours whose box is closer than
//!   the best match so far; with `max_dist <= voxel_size / 2` that is at most 8 voxels.

use nalgebra::Point3;

use crate::cloud::{Normal, Point};
use crate::geometry::Pose;
use crate::table::{FixedTable, VoxelKey};

/// What an insert did.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct InsertStats {
    /// Points stored.
    pub added: usize,
    /// Points not stored because their voxel was full or they were too close to a stored
    /// point (normal: the map is saturated there).
    pub skipped: usize,
    /// Points not stored because their voxel did not exist and could not be created (map
    /// full after evicting the oldest voxels), or outside the key range
    /// (+-[`VoxelKey::LIMIT`] voxels) or non-finite.
    pub dropped: usize,
    /// Voxels evicted (oldest first) to make room.
    pub evicted: usize,
}

/// A stored point and its normal, as returned by [`VoxelMap::nearest`].
#[derive(Clone, Copy, Debug)]
pub struct Neighbour {
    pub point: Point,
    pub normal: Normal,
    /// Squared distance to the query (m^2).
    pub dist2: f32,
}

/// See the module documentation.
pub struct VoxelMap {
    voxel: f32,
    inv: f32,
    per_voxel: usize,
    min_spacing2: f32,
    capacity: usize,
    /// Voxel key -> dense index. Never refuses a key: the map checks `len() < capacity`
    /// (evicting first, see the module documentation) before it creates a voxel.
    index: FixedTable,
    /// Dense voxel arrays (len = voxels in use).
    vox_key: Vec<u64>,
    vox_count: Vec<u16>,
    vox_stamp: Vec<u32>,
    /// Point storage: voxel i owns `[i * per_voxel, (i + 1) * per_voxel)`.
    points: Vec<Point>,
    normals: Vec<Normal>,
    n_points: usize,
    stamp: u32,
    /// Dense indices of the voxels the last insert added points to, each once, for
    /// [`VoxelMap::refresh_normals`]; capacity fixed by [`VoxelMap::track_touched`] (0: not
    /// kept).
    touched: Vec<u32>,
    /// Whether `touched` lists every voxel the last insert added to at its current index:
    /// not when the list is not kept or overflowed, or after a voxel was removed since (a
    /// removal moves the last voxel).
    touched_valid: bool,
}

impl VoxelMap {
    /// A map of at most `capacity` voxels of edge `voxel_size` (m), `points_per_voxel`
    /// points each. Allocates all storage now.
    pub fn new(capacity: usize, voxel_size: f64, points_per_voxel: usize) -> VoxelMap {
        let capacity = capacity.max(1);
        let per_voxel = points_per_voxel.clamp(1, u16::MAX as usize);
        let voxel = voxel_size as f32;
        VoxelMap {
            voxel,
            inv: 1.0 / voxel,
            per_voxel,
            min_spacing2: voxel * voxel / per_voxel as f32,
            capacity,
            index: FixedTable::for_cells(capacity),
            vox_key: Vec::with_capacity(capacity),
            vox_count: Vec::with_capacity(capacity),
            vox_stamp: Vec::with_capacity(capacity),
            points: vec![Point::origin(); capacity * per_voxel],
            normals: vec![Normal::zeros(); capacity * per_voxel],
            n_points: 0,
            stamp: 0,
            touched: Vec::new(),
            touched_valid: false,
        }
    }

    /// Keeps the list of the voxels each insert adds points to, for up to `max_voxels` a
    /// insert (allocated now), so that [`refresh_normals`](Self::refresh_normals) visits
    /// those instead of every voxel of the map. An insert that adds to more voxels than that
    /// leaves the refresh to visit every voxel.
    pub fn track_touched(&mut self, max_voxels: usize) {
        self.touched = Vec::with_capacity(max_voxels.min(self.capacity));
        self.touched_valid = false;
    }

    pub fn voxel_size(&self) -> f64 {
        self.voxel as f64
    }
    /// Voxels in use.
    pub fn len(&self) -> usize {
        self.vox_key.len()
    }
    pub fn is_empty(&self) -> bool {
        self.vox_key.is_empty()
    }
    /// Points stored.
    pub fn num_points(&self) -> usize {
        self.n_points
    }
    pub fn capacity(&self) -> usize {
        self.capacity
    }

    /// Removes everything (O(voxels in use)).
    pub fn clear(&mut self) {
        self.touched_valid = false;
        self.index.clear();
        self.vox_key.clear();
        self.vox_count.clear();
        self.vox_stamp.clear();
        self.n_points = 0;
    }

    #[inline]
    fn find(&self, key: u64) -> Option<usize> {
        self.index.get(key).map(|v| v as usize)
    }

    /// Removes dense voxel `v` (swap-remove: the last voxel moves into `v`).
    fn remove_voxel(&mut self, v: usize) {
        self.touched_valid = false;
        self.index.remove(self.vox_key[v]);
        self.n_points -= self.vox_count[v] as usize;
        let last = self.vox_key.len() - 1;
        if v != last {
            if let Some(i) = self.index.get_mut(self.vox_key[last]) {
                *i = v as u32;
            }
            let k = self.per_voxel;
            let n = self.vox_count[last] as usize;
            self.points.copy_within(last * k..last * k + n, v * k);
            self.normals.copy_within(last * k..last * k + n, v * k);
        }
        self.vox_key.swap_remove(v);
        self.vox_count.swap_remove(v);
        self.vox_stamp.swap_remove(v);
    }

    fn remove_where(&mut self, mut pred: impl FnMut(&VoxelMap, usize) -> bool) -> usize {
        let mut removed = 0;
        let mut v = 0;
        while v < self.vox_key.len() {
            if pred(self, v) {
                self.remove_voxel(v);
                removed += 1;
            } else {
                v += 1;
            }
        }
        removed
    }

    /// Drops voxels whose first point is farther than `radius` from `centre`.
    pub fn remove_far(&mut self, centre: &Point3<f64>, radius: f64) -> usize {
        let c = centre.cast::<f32>();
        let r2 = (radius * radius) as f32;
        let k = self.per_voxel;
        self.remove_where(|m, v| (m.points[v * k] - c).norm_squared() > r2)
    }

    /// Evicts the oldest voxels until at least `need` voxels are free (or the map is empty).
    fn make_room(&mut self, need: usize) -> usize {
        let free = self.capacity - self.len();
        if need <= free || self.is_empty() {
            return 0;
        }
        let want = need - free;
        let mut hist = [0usize; 256];
        for &s in &self.vox_stamp {
            hist[(self.stamp.wrapping_sub(s)).min(255) as usize] += 1;
        }
        // Smallest age cutoff evicting at least `want` voxels, oldest first.
        let mut acc = 0;
        let mut cutoff = 0u32;
        for age in (0..256).rev() {
            acc += hist[age];
            if acc >= want {
                cutoff = age as u32;
                break;
            }
        }
        let stamp = self.stamp;
        self.remove_where(|m, v| stamp.wrapping_sub(m.vox_stamp[v]).min(255) >= cutoff)
    }

    /// Inserts `points` (with `normals`, same length, or empty for unknown) transformed by
    /// `pose` into the map frame. Allocates nothing.
    pub fn insert(&mut self, points: &[Point], normals: &[Normal], pose: &Pose) -> InsertStats {
        self.insert_recorded(points, normals, pose, |_, _| ())
    }

    /// [`insert`](Self::insert), calling `stored(slot, i)` for every point `points[i]` the
    /// map stores, in map slot `slot` (for [`set_normal`](Self::set_normal): a caller
    /// computes the normals of the stored points only).
    pub fn insert_recorded(
        &mut self,
        points: &[Point],
        normals: &[Normal],
        pose: &Pose,
        mut stored: impl FnMut(usize, usize),
    ) -> InsertStats {
        self.stamp = self.stamp.wrapping_add(1);
        let mut st = InsertStats {
            evicted: self.make_room(points.len().min(self.capacity)),
            ..Default::default()
        };
        self.touched.clear();
        self.touched_valid = self.touched.capacity() > 0;
        let rot = pose
            .rotation
            .to_rotation_matrix()
            .into_inner()
            .cast::<f32>();
        let tr = pose.translation.vector.cast::<f32>();
        let has_normals = normals.len() == points.len();
        for (i, p) in points.iter().enumerate() {
            let q = Point::from(rot * p.coords + tr);
            let n = if has_normals {
                rot * normals[i]
            } else {
                Normal::zeros()
            };
            if let Some(slot) = self.insert_point(q, n, &mut st) {
                stored(slot, i);
            }
        }
        st
    }

    /// Sets the normal (map frame) of the point in `slot`, a slot the last insert reported.
    pub fn set_normal(&mut self, slot: usize, normal: Normal) {
        self.normals[slot] = normal;
    }

    /// Re-estimates the normals of the voxels the last insert added points to from all the
    /// points each voxel holds (several sweeps'), for voxels of at least `min_points`
    /// points whose spread is a surface (middle / largest eigenvalue of the covariance at
    /// least `min_planarity`); every point of such a voxel gets the voxel's normal, turned
    /// to agree with the normal it had (or towards `viewpoint` when it had none). A sparse
    /// sensor's sweep samples a surface along one or two rings, and a normal from one ring
    /// is arbitrary about it; the map's accumulated rings span the surface. Returns the
    /// voxels re-estimated. Visits only those voxels when the map keeps their list
    /// ([`track_touched`](Self::track_touched)), else every voxel. Allocates nothing.
    pub fn refresh_normals(
        &mut self,
        min_points: usize,
        min_planarity: f64,
        viewpoint: &Point,
    ) -> usize {
        let mut done = 0;
        if self.touched_valid {
            // Taken out for the loop (`refresh_voxel` borrows the map) and put back: no
            // allocation.
            let touched = std::mem::take(&mut self.touched);
            for &v in &touched {
                done +=
                    self.refresh_voxel(v as usize, min_points, min_planarity, viewpoint) as usize;
            }
            self.touched = touched;
        } else {
            for v in 0..self.vox_key.len() {
                if self.vox_stamp[v] == self.stamp {
                    done += self.refresh_voxel(v, min_points, min_planarity, viewpoint) as usize;
                }
            }
        }
        done
    }

    /// [`refresh_normals`](Self::refresh_normals) of voxel `v`; whether it was re-estimated.
    fn refresh_voxel(
        &mut self,
        v: usize,
        min_points: usize,
        min_planarity: f64,
        viewpoint: &Point,
    ) -> bool {
        let n = self.vox_count[v] as usize;
        if n < min_points.max(3) {
            return false;
        }
        let base = v * self.per_voxel;
        let pts = &self.points[base..base + n];
        let o = pts[0];
        let mut s = nalgebra::Vector3::<f64>::zeros();
        let mut ss = nalgebra::Matrix3::<f64>::zeros();
        for p in pts {
            let d = (p - o).cast::<f64>();
            s += d;
            ss += d * d.transpose();
        }
        let k = 1.0 / n as f64;
        let m = s * k;
        let cov = ss * k - m * m.transpose();
        let e = cov.symmetric_eigenvalues();
        let (lo, hi) = (e.min(), e.max());
        let mid = e.sum() - lo - hi;
        if !(hi > 0.0 && mid >= min_planarity * hi) {
            return false;
        }
        let Some(nrm) = crate::cloud::smallest_eigenvector(&cov) else {
            return false;
        };
        let nrm = nrm.cast::<f32>();
        for j in base..base + n {
            let reference = if self.normals[j].norm_squared() > 0.25 {
                self.normals[j]
            } else {
                viewpoint - self.points[j]
            };
            self.normals[j] = if nrm.dot(&reference) < 0.0 { -nrm } else { nrm };
        }
        true
    }

    /// Stores one map-frame point in its voxel, unless the voxel cannot be created
    /// (`dropped`) or is full or already has a point within `min_spacing` (`skipped`).
    /// Returns the slot it went to.
    #[inline]
    fn insert_point(&mut self, q: Point, n: Normal, st: &mut InsertStats) -> Option<usize> {
        let Some(key) = VoxelKey::of(&q, self.inv) else {
            st.dropped += 1;
            return None;
        };
        let Some(v) = self.find_or_create(key.key()) else {
            st.dropped += 1;
            return None;
        };
        if !self.accepts(v, &q) {
            st.skipped += 1;
            return None;
        }
        // The voxel's first point of this insert: a voxel stamped before, or created now.
        if self.touched_valid && (self.vox_stamp[v] != self.stamp || self.vox_count[v] == 0) {
            if self.touched.len() < self.touched.capacity() {
                self.touched.push(v as u32);
            } else {
                self.touched_valid = false;
            }
        }
        let slot = v * self.per_voxel + self.vox_count[v] as usize;
        self.points[slot] = q;
        self.normals[slot] = n;
        self.vox_count[v] += 1;
        self.vox_stamp[v] = self.stamp;
        self.n_points += 1;
        st.added += 1;
        Some(slot)
    }

    /// The voxel of `key`, created (stamped now, empty) when new; `None` when the map is
    /// full.
    #[inline]
    fn find_or_create(&mut self, key: u64) -> Option<usize> {
        if let Some(v) = self.find(key) {
            return Some(v);
        }
        if self.len() >= self.capacity {
            return None;
        }
        let v = self.len();
        let inserted = self.index.insert(key, v as u32);
        debug_assert!(inserted.is_ok(), "len() < capacity");
        self.vox_key.push(key);
        self.vox_count.push(0);
        self.vox_stamp.push(self.stamp);
        Some(v)
    }

    /// Whether voxel `v` takes `q`: it has a free slot and no point within `min_spacing`.
    #[inline]
    fn accepts(&self, v: usize, q: &Point) -> bool {
        let cnt = self.vox_count[v] as usize;
        let base = v * self.per_voxel;
        cnt < self.per_voxel
            && !self.points[base..base + cnt]
                .iter()
                .any(|x| (x - q).norm_squared() < self.min_spacing2)
    }

    /// The nearest stored point within `max_dist` of `q` (exact for
    /// `max_dist <= voxel_size`; larger radii are clamped to the voxel size).
    #[inline]
    pub fn nearest(&self, q: &Point, max_dist: f32) -> Option<Neighbour> {
        let r = max_dist.min(self.voxel);
        let centre = VoxelKey::of(q, self.inv)?;
        let (axes, counts) = self.crossed_faces(q, &centre, r);
        let mut best2 = r * r;
        let mut best: Option<usize> = None;
        for &(x, gx) in &axes[0][..counts[0]] {
            for &(y, gy) in &axes[1][..counts[1]] {
                for &(z, gz) in &axes[2][..counts[2]] {
                    // A voxel whose box is farther than the best match so far cannot hold
                    // a nearer point.
                    if gx + gy + gz >= best2 {
                        continue;
                    }
                    if let Some(v) = self.find(centre.neighbour([x, y, z])) {
                        self.nearest_in_voxel(v, q, &mut best2, &mut best);
                    }
                }
            }
        }
        best.map(|i| Neighbour {
            point: self.points[i],
            normal: self.normals[i],
            dist2: best2,
        })
    }

    /// Per axis: the own voxel first, then the neighbours whose face the ball of radius `r`
    /// around `q` crosses (one when r <= voxel / 2, else possibly both), with the offset to
    /// that voxel and the squared gap to that face; and the number of entries per axis.
    #[inline]
    fn crossed_faces(
        &self,
        q: &Point,
        centre: &VoxelKey,
        r: f32,
    ) -> ([[(i32, f32); 3]; 3], [usize; 3]) {
        let c = centre.cell();
        let mut axes = [[(0i32, 0.0f32); 3]; 3];
        let mut counts = [1usize; 3];
        for d in 0..3 {
            let x = q[d] * self.inv - c[d] as f32;
            let lo = x * self.voxel;
            let hi = (1.0 - x) * self.voxel;
            if lo < r {
                axes[d][counts[d]] = (-1, lo * lo);
                counts[d] += 1;
            }
            if hi < r {
                axes[d][counts[d]] = (1, hi * hi);
                counts[d] += 1;
            }
        }
        (axes, counts)
    }

    /// Updates `best` / `best2` (slot and squared distance) with the points of voxel `v`.
    #[inline]
    fn nearest_in_voxel(&self, v: usize, q: &Point, best2: &mut f32, best: &mut Option<usize>) {
        let base = v * self.per_voxel;
        let n = self.vox_count[v] as usize;
        for (j, p) in self.points[base..base + n].iter().enumerate() {
            let d2 = (p - q).norm_squared();
            if d2 < *best2 {
                *best2 = d2;
                *best = Some(base + j);
            }
        }
    }

    /// All stored points with their normals (map frame), voxel by voxel.
    pub fn iter(&self) -> impl Iterator<Item = (&Point, &Normal)> + '_ {
        let k = self.per_voxel;
        self.vox_count.iter().enumerate().flat_map(move |(v, &n)| {
            let b = v * k;
            self.points[b..b + n as usize]
                .iter()
                .zip(&self.normals[b..b + n as usize])
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn grid(n: i32, step: f32, off: f32) -> Vec<Point> {
        let mut v = Vec::new();
        for i in 0..n {
            for j in 0..n {
                v.push(Point::new(
                    i as f32 * step + off,
                    j as f32 * step - off,
                    0.3 * (i % 3) as f32,
                ));
            }
        }
        v
    }

    #[test]
    fn nearest_matches_brute_force() {
        let pts = grid(40, 0.37, 0.05);
        let mut m = VoxelMap::new(10_000, 1.0, 20);
        let st = m.insert(&pts, &[], &Pose::identity());
        assert_eq!(st.added, pts.len());
        let mut s = 7u32;
        for _ in 0..500 {
            s = s.wrapping_mul(1664525).wrapping_add(1013904223);
            let a = (s >> 8) as f32 / (1 << 24) as f32 * 15.0;
            s = s.wrapping_mul(1664525).wrapping_add(1013904223);
            let b = (s >> 8) as f32 / (1 << 24) as f32 * 15.0 - 0.05;
            let q = Point::new(a, b, 0.2);
            let brute = pts
                .iter()
                .map(|p| (p - q).norm_squared())
                .fold(f32::MAX, f32::min);
            match m.nearest(&q, 0.9) {
                Some(n) => assert!((n.dist2 - brute).abs() < 1e-6, "{} vs {brute}", n.dist2),
                None => assert!(brute > 0.81 - 1e-6, "missed {brute}"),
            }
        }
    }

    #[test]
    fn capacity_eviction_and_removal() {
        let mut m = VoxelMap::new(50, 1.0, 4);
        let a = grid(5, 1.0, 0.5); // 25 voxels
        m.insert(&a, &[], &Pose::identity());
        assert_eq!(m.len(), 25);
        let b: Vec<Point> = a
            .iter()
            .map(|p| p + nalgebra::Vector3::new(100.0, 0.0, 0.0))
            .collect();
        m.insert(&b, &[], &Pose::identity());
        assert_eq!(m.len(), 50);
        // A third batch evicts the oldest (first) batch.
        let c: Vec<Point> = a
            .iter()
            .map(|p| p + nalgebra::Vector3::new(0.0, 100.0, 0.0))
            .collect();
        let st = m.insert(&c, &[], &Pose::identity());
        assert_eq!(st.evicted, 25);
        assert_eq!(m.len(), 50);
        assert!(m.nearest(&a[0], 0.5).is_none());
        assert!(m.nearest(&b[0], 0.5).is_some());
        assert!(m.nearest(&c[0], 0.5).is_some());
        // Far removal.
        let removed = m.remove_far(&Point3::new(100.0, 0.0, 0.0), 20.0);
        assert_eq!(removed, 25);
        assert!(m.nearest(&c[3], 0.5).is_none());
        assert_eq!(m.num_points(), 25);
        // Every remaining point is still findable after the swaps.
        for p in &b {
            assert!(m.nearest(p, 0.01).is_some());
        }
        m.clear();
        assert!(m.is_empty() && m.nearest(&b[0], 1.0).is_none());
        // Reuse after clear (small and large fill levels take different clear paths).
        for batch in [&a[..3], &a[..], &b[..]] {
            m.insert(batch, &[], &Pose::identity());
            assert_eq!(m.len(), batch.len());
            m.clear();
            assert!(m.nearest(&batch[0], 0.5).is_none());
        }
    }

    #[test]
    fn spacing_and_per_voxel_limit() {
        let mut m = VoxelMap::new(10, 1.0, 4);
        let pts: Vec<Point> = (0..10)
            .map(|i| Point::new(0.1 + 0.08 * i as f32, 0.5, 0.5))
            .collect();
        let st = m.insert(&pts, &[], &Pose::identity());
        // Spacing 0.5 m: 0.1, 0.66 (and nothing else fits the 0.5 rule within the voxel).
        assert_eq!(st.added, 2);
        assert_eq!(st.skipped, 8);
    }

    /// Two rings of a sparse sensor crossing a wall x = 5.5 at two heights: each ring is a
    /// line, so its sweep normal is arbitrary about it (here along z, wrong); the voxel's
    /// points of both rings span the wall and give its normal.
    #[test]
    fn voxel_normals_come_from_the_accumulated_points() {
        let mut map = VoxelMap::new(16, 1.0, 20);
        let wrong = Normal::z();
        let ring = |z: f32| -> Vec<Point> {
            (0..4)
                .map(|k| Point::new(5.5, 0.1 + 0.25 * k as f32, z))
                .collect()
        };
        let first = ring(0.2);
        map.insert(&first, &vec![wrong; first.len()], &Pose::identity());
        assert_eq!(map.iter().count(), 4);
        // One ring alone is a line: not re-estimated, the sweep normal stays.
        assert_eq!(map.refresh_normals(4, 0.1, &Point::origin()), 0);
        assert!(map.iter().all(|(_, n)| *n == wrong));
        let second = ring(0.8);
        map.insert(&second, &vec![wrong; second.len()], &Pose::identity());
        assert_eq!(map.refresh_normals(4, 0.1, &Point::origin()), 1);
        assert_eq!(map.iter().count(), 8);
        for (_, n) in map.iter() {
            assert!((n.x.abs() - 1.0).abs() < 1e-4, "{n}");
        }
        // Points stored without normals get the wall's normal towards the viewpoint.
        let mut bare = VoxelMap::new(16, 1.0, 20);
        bare.insert(&first, &[], &Pose::identity());
        bare.insert(&second, &[], &Pose::identity());
        assert_eq!(bare.refresh_normals(4, 0.1, &Point::origin()), 1);
        for (_, n) in bare.iter() {
            assert!((n - Normal::new(-1.0, 0.0, 0.0)).norm() < 1e-4, "{n}");
        }
        // Too few points for the voxel: nothing re-estimated.
        let mut sparse = VoxelMap::new(16, 1.0, 20);
        sparse.insert(&first[..3], &[wrong; 3], &Pose::identity());
        assert_eq!(sparse.refresh_normals(4, 0.1, &Point::origin()), 0);
    }

    /// The touched list gives the refresh of every stamped voxel: the same normals bit for
    /// bit and the same counts, through evictions, `remove_far` between an insert and its
    /// refresh, and inserts that overflow the list.
    #[test]
    fn touched_list_refreshes_what_the_full_scan_does() {
        let mut seed = 12345u64;
        let mut rnd = move || {
            seed = seed
                .wrapping_mul(6364136223846793005)
                .wrapping_add(1442695040888963407);
            (seed >> 40) as f32 / (1u64 << 24) as f32
        };
        let mut full = VoxelMap::new(300, 1.0, 6);
        let mut listed = VoxelMap::new(300, 1.0, 6);
        listed.track_touched(1000);
        let mut small = VoxelMap::new(300, 1.0, 6);
        small.track_touched(150);
        let (mut listed_used, mut overflowed, mut refreshed) = (0, 0, 0);
        for sweep in 0..30 {
            // Two walls and the ground around a sensor moving along x, with noise; every
            // other sweep adds to more voxels than `small` lists.
            let x0 = sweep as f32 * 0.7;
            let pts: Vec<Point> = (0..[400, 150][sweep % 2])
                .map(|k| {
                    let (u, v, w) = (rnd() * 16.0 - 8.0, rnd() * 3.0, rnd() * 0.02);
                    match k % 3 {
                        0 => Point::new(x0 + u, 6.0 + w, v),
                        1 => Point::new(x0 + u, -5.0 + w, v),
                        _ => Point::new(x0 + u, rnd() * 10.0 - 5.0, -1.7 + w),
                    }
                })
                .collect();
            let nrm: Vec<Normal> = (0..pts.len())
                .map(|_| Normal::new(rnd() - 0.5, rnd() - 0.5, 1.0).normalize())
                .collect();
            let pose = Pose::translation(0.0, 0.01 * sweep as f64, 0.0);
            let view = Point::new(x0, 0.0, 0.0);
            for m in [&mut full, &mut listed, &mut small] {
                m.insert(&pts, &nrm, &pose);
                if sweep % 7 == 3 {
                    m.remove_far(&Point3::new(x0 as f64, 0.0, 0.0), 9.0);
                }
            }
            listed_used += listed.touched_valid as usize;
            overflowed += !small.touched_valid as usize;
            let n = full.refresh_normals(4, 0.1, &view);
            refreshed += n;
            assert_eq!(listed.refresh_normals(4, 0.1, &view), n);
            assert_eq!(small.refresh_normals(4, 0.1, &view), n);
            for m in [&listed, &small] {
                assert_eq!(m.len(), full.len());
                assert!(full.iter().eq(m.iter()), "sweep {sweep}");
            }
        }
        assert!(refreshed > 20, "{refreshed}");
        assert!(listed_used >= 25, "{listed_used}");
        assert!(overflowed > 0 && overflowed < 30, "{overflowed}");
    }
}
