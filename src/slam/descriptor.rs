//! The place descriptor: Scan Context (Kim & Kim, IROS 2018).
//!
//! A sweep's points (sensor frame) binned in a polar grid of [`RINGS`] rings out to
//! [`MAX_RADIUS`] m and [`SECTORS`] sectors of azimuth; each cell holds the highest point
//! in it (heights above [`HEIGHT_OFFSET`] m below the sensor, so an occupied cell is
//! never 0). The ring key (each ring's occupied fraction) does not change with the
//! sensor's yaw and preselects candidates cheaply; the full distance searches the
//! column shift (a yaw of `shift * 6` deg) that best aligns two grids, so a place seen
//! again turned round (a reverse revisit: a shift of about 30 sectors) is found as one seen
//! in the same direction.
//!
//! Why Scan Context: it needs no training, no features beyond the points' heights, and
//! is rotation invariant by search; its known weakness (a lateral offset of several
//! metres changes the near rings) is what the position gate and the global vote's
//! verification cover.

use crate::cloud::Point;

/// Rings of the polar grid.
pub const RINGS: usize = 20;
/// Sectors of the polar grid (6 deg each).
pub const SECTORS: usize = 60;
/// Radius (m) the grid covers.
pub const MAX_RADIUS: f32 = 80.0;
/// Heights are measured from this far (m) below the sensor: a car-mounted sensor sits
/// about 1.7 m above the road, so ground returns and everything above are positive.
pub const HEIGHT_OFFSET: f32 = 2.0;
/// The least value of an occupied cell.
const OCCUPIED: f32 = 1e-3;

/// A sweep's Scan Context: the polar grid (ring-major) and its ring key.
#[derive(Clone, Debug, PartialEq)]
pub struct ScanContext {
    /// Polar grid: the highest point (z raised by a fixed offset) in each ring (range band)
    /// and sector; empty cells are 0.
    pub grid: [[f32; SECTORS]; RINGS],
    /// Fraction of each ring's sectors that are occupied: invariant to the sensor's yaw.
    pub ring_key: [f32; RINGS],
}

impl Default for ScanContext {
    fn default() -> Self {
        ScanContext {
            grid: [[0.0; SECTORS]; RINGS],
            ring_key: [0.0; RINGS],
        }
    }
}

impl ScanContext {
    /// Fills this descriptor from `points` (sensor frame). Allocates nothing.
    pub fn compute(&mut self, points: &[Point]) {
        for row in self.grid.iter_mut() {
            row.fill(0.0);
        }
        let ring_width = MAX_RADIUS / RINGS as f32;
        let sector_width = std::f32::consts::TAU / SECTORS as f32;
        for p in points {
            let r = (p.x * p.x + p.y * p.y).sqrt();
            if !r.is_finite() || r >= MAX_RADIUS || !p.z.is_finite() {
                continue;
            }
            let ring = ((r / ring_width) as usize).min(RINGS - 1);
            let az = p.y.atan2(p.x) + std::f32::consts::PI;
            let sector = ((az / sector_width) as usize).min(SECTORS - 1);
            let h = (p.z + HEIGHT_OFFSET).max(OCCUPIED);
            let cell = &mut self.grid[ring][sector];
            *cell = cell.max(h);
        }
        for (key, row) in self.ring_key.iter_mut().zip(&self.grid) {
            *key = row.iter().filter(|&&v| v > 0.0).count() as f32 / SECTORS as f32;
        }
    }

    /// Euclidean distance of the ring keys: the preselection.
    pub fn ring_key_distance(&self, other: &ScanContext) -> f32 {
        self.ring_key
            .iter()
            .zip(&other.ring_key)
            .map(|(a, b)| (a - b) * (a - b))
            .sum::<f32>()
            .sqrt()
    }

    /// The Scan Context distance to `other` and the column shift that gives it: the mean
    /// cosine distance (0 same, 1 unrelated) of the columns of `self` and of `other`
    /// turned by `shift` sectors, over the columns occupied in both, minimised over every
    /// shift. Column `j` of `self` meets column `j + shift` of `other`: a point of
    /// `self`'s frame lies in `other`'s turned by [`shift_yaw`]`(shift)` about z (the yaw
    /// of the self -> other transform). No common column gives 1.
    pub fn distance(&self, other: &ScanContext) -> (f32, usize) {
        let (na, nb) = (self.column_norms(), other.column_norms());
        let mut best = (1.0f32, 0usize);
        for shift in 0..SECTORS {
            let d = self.distance_at(other, shift, &na, &nb);
            if d < best.0 {
                best = (d, shift);
            }
        }
        best
    }

    /// The distance of [`distance`](Self::distance) at one column shift ([`yaw_shift`]
    /// gives the shift of a yaw).
    pub fn distance_at_shift(&self, other: &ScanContext, shift: usize) -> f32 {
        let (na, nb) = (self.column_norms(), other.column_norms());
        self.distance_at(other, shift % SECTORS, &na, &nb)
    }

    /// Each column's norm.
    fn column_norms(&self) -> [f32; SECTORS] {
        let mut n = [0.0f32; SECTORS];
        for row in &self.grid {
            for (n, v) in n.iter_mut().zip(row) {
                *n += v * v;
            }
        }
        n.map(f32::sqrt)
    }

    /// The mean column cosine distance at `shift`, from the columns' norms.
    fn distance_at(
        &self,
        other: &ScanContext,
        shift: usize,
        norms_a: &[f32; SECTORS],
        norms_b: &[f32; SECTORS],
    ) -> f32 {
        let (mut sum, mut n) = (0.0f32, 0usize);
        for (j, &na) in norms_a.iter().enumerate() {
            let k = (j + shift) % SECTORS;
            let nb = norms_b[k];
            if na <= 0.0 || nb <= 0.0 {
                continue;
            }
            let dot: f32 = (0..RINGS).map(|r| self.grid[r][j] * other.grid[r][k]).sum();
            sum += 1.0 - dot / (na * nb);
            n += 1;
        }
        if n > 0 { sum / n as f32 } else { 1.0 }
    }
}

/// The column shift nearest to a yaw (rad) of the self -> other transform.
pub fn yaw_shift(yaw: f64) -> usize {
    let s = (yaw.to_degrees() * SECTORS as f64 / 360.0).round() as i64;
    s.rem_euclid(SECTORS as i64) as usize
}

/// The yaw (rad, in (-pi, pi]) of a column shift of [`ScanContext::distance`].
pub fn shift_yaw(shift: usize) -> f64 {
    let deg = (shift % SECTORS) as f64 * 360.0 / SECTORS as f64;
    let deg = if deg > 180.0 { deg - 360.0 } else { deg };
    deg.to_radians()
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::{Rotation3, Vector3};
    use rand::{Rng, SeedableRng};

    /// A street-like place: ground, walls of varying height, poles and boxes, seeded.
    fn place(seed: u64) -> Vec<Point> {
        let mut g = rand_pcg::Pcg64Mcg::seed_from_u64(seed);
        let mut rng = Uniform(&mut g);
        let mut pts = Vec::new();
        for _ in 0..4000 {
            let (r, a) = (
                rng.random_range(3.0..70.0f32),
                rng.random_range(0.0..std::f32::consts::TAU),
            );
            pts.push(Point::new(r * a.cos(), r * a.sin(), -1.7));
        }
        for _ in 0..40 {
            let (cx, cy) = (
                rng.random_range(-60.0..60.0f32),
                rng.random_range(-60.0..60.0f32),
            );
            let (w, h) = (
                rng.random_range(1.0..8.0f32),
                rng.random_range(0.5..12.0f32),
            );
            for _ in 0..150 {
                let (dx, dy) = (rng.random_range(-w..w), rng.random_range(-w..w));
                let z = rng.random_range(-1.7..h);
                pts.push(Point::new(cx + dx, cy + dy, z));
            }
        }
        pts
    }

    struct Uniform<'a>(&'a mut rand_pcg::Pcg64Mcg);
    impl Uniform<'_> {
        fn random_range(&mut self, r: std::ops::Range<f32>) -> f32 {
            let u = (self.0.next_u64() >> 40) as f32 / (1u64 << 24) as f32;
            r.start + (r.end - r.start) * u
        }
    }

    fn turned(pts: &[Point], yaw: f32) -> Vec<Point> {
        let r = Rotation3::from_axis_angle(&Vector3::z_axis(), yaw);
        pts.iter().map(|p| r * p).collect()
    }

    #[test]
    fn a_turned_copy_is_near_and_its_shift_is_the_yaw() {
        let a = place(1);
        let mut sa = ScanContext::default();
        sa.compute(&a);
        for yaw_deg in [0.0f32, 37.0, 93.0, 180.0, -121.0] {
            let b = turned(&a, yaw_deg.to_radians());
            let mut sb = ScanContext::default();
            sb.compute(&b);
            // b = Rz(yaw) a: the a -> b transform's yaw.
            let (d, shift) = sa.distance(&sb);
            let found = shift_yaw(shift).to_degrees() as f32;
            let err = ((found - yaw_deg).rem_euclid(360.0) + 180.0).rem_euclid(360.0) - 180.0;
            assert!(d < 0.12, "yaw {yaw_deg}: distance {d}");
            assert!(
                err.abs() <= 6.0,
                "yaw {yaw_deg}: shift {shift} = {found} deg"
            );
            assert!(sa.ring_key_distance(&sb) < 0.2, "yaw {yaw_deg}");
            let at = sa.distance_at_shift(&sb, yaw_shift((yaw_deg as f64).to_radians()));
            assert!(at < 0.12, "yaw {yaw_deg}: {at} at the yaw's own shift");
        }
    }

    #[test]
    fn different_places_are_far() {
        let mut s = [ScanContext::default(), ScanContext::default()];
        s[0].compute(&place(1));
        let mut same = ScanContext::default();
        same.compute(&turned(&place(1), 1.0));
        let near = s[0].distance(&same).0;
        for seed in 2..6 {
            s[1].compute(&place(seed));
            let (d, _) = s[0].distance(&s[1]);
            assert!(
                d > 0.3 && d > 3.0 * near,
                "seed {seed}: {d} (same place {near})"
            );
        }
    }

    #[test]
    fn empty_sweeps_have_no_common_column() {
        let (a, b) = (ScanContext::default(), ScanContext::default());
        assert_eq!(a.distance(&b).0, 1.0);
    }
}
