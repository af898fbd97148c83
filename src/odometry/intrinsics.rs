//! The sensor's intrinsic correction: every return's elevation angle raised by a calibrated
//! offset (`intrinsics.elevation_offset`, degrees) before anything else sees the sweep.
//!
//! A spinning LiDAR's beams are calibrated at the factory; a residual error in their
//! elevation angles bends flat ground into a shallow cone around the sensor, and scan-to-map
//! registration, which meets each surface again from another range, turns that cone into a
//! steady pitch drift. Real KITTI's HDL-64E has such an error (its beams read about 0.2 deg
//! low); a simulated sensor has none, so the offset is 0 by default and a real unit's value
//! comes from `houghlo calibrate`, which estimates it from a drive.
//!
//! The correction turns each point about the horizontal axis perpendicular to it (the axis
//! `p x z`), as KISS-ICP's KITTI loader does: range and azimuth are kept, only the elevation
//! changes, so the azimuth deskew that follows reads the same times.

use crate::sweep::RawPoint;

/// A fixed elevation offset, applied point by point (no allocation, no state).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ElevationCorrection {
    sin: f32,
    cos: f32,
}

impl ElevationCorrection {
    /// The correction for `offset_deg` degrees (positive raises every beam); `None` when
    /// the offset is 0, so an uncorrected sensor skips the pass entirely.
    pub fn new(offset_deg: f64) -> Option<ElevationCorrection> {
        (offset_deg != 0.0).then(|| {
            let (s, c) = offset_deg.to_radians().sin_cos();
            ElevationCorrection {
                sin: s as f32,
                cos: c as f32,
            }
        })
    }

    /// The point with its elevation raised by the offset (reflectance kept). A point on the
    /// sensor's vertical axis has no horizontal direction to turn towards and is kept.
    #[inline]
    pub fn apply(&self, p: &RawPoint) -> RawPoint {
        let r = (p[0] * p[0] + p[1] * p[1]).sqrt();
        if r <= f32::MIN_POSITIVE {
            return *p;
        }
        let z = p[2] * self.cos + r * self.sin;
        let scale = (r * self.cos - p[2] * self.sin) / r;
        [p[0] * scale, p[1] * scale, z, p[3]]
    }

    /// Writes the corrected `raw` into `out` (same length).
    pub fn apply_all(&self, raw: &[RawPoint], out: &mut [RawPoint]) {
        for (o, p) in out.iter_mut().zip(raw) {
            *o = self.apply(p);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn elevation(p: &RawPoint) -> f64 {
        (p[2] as f64).atan2((p[0] as f64).hypot(p[1] as f64))
    }

    #[test]
    fn zero_offset_is_no_pass() {
        assert!(ElevationCorrection::new(0.0).is_none());
    }

    #[test]
    fn elevation_rises_by_the_offset_range_and_azimuth_kept() {
        let c = ElevationCorrection::new(0.205).unwrap();
        for p in [
            [20.0f32, 0.0, -1.7, 0.3],
            [-5.0, 7.0, -1.73, 0.0],
            [3.0, -40.0, 2.0, 1.0],
            [0.0, 12.0, 0.0, 0.5],
        ] {
            let q = c.apply(&p);
            let d = (elevation(&q) - elevation(&p)).to_degrees();
            assert!((d - 0.205).abs() < 1e-4, "{p:?}: elevation moved {d} deg");
            let range = |v: &RawPoint| (v[0] * v[0] + v[1] * v[1] + v[2] * v[2]).sqrt();
            assert!((range(&q) - range(&p)).abs() < 1e-4 * range(&p));
            let az = |v: &RawPoint| (v[1] as f64).atan2(v[0] as f64);
            assert!((az(&q) - az(&p)).abs() < 1e-6);
            assert_eq!(q[3], p[3]);
        }
    }

    #[test]
    fn a_negative_offset_undoes_a_positive_one() {
        let (up, down) = (
            ElevationCorrection::new(0.3).unwrap(),
            ElevationCorrection::new(-0.3).unwrap(),
        );
        let p = [12.0f32, -9.0, -1.5, 0.2];
        let q = down.apply(&up.apply(&p));
        for k in 0..3 {
            assert!((q[k] - p[k]).abs() < 1e-5, "{q:?} != {p:?}");
        }
    }

    #[test]
    fn a_point_on_the_axis_is_kept() {
        let c = ElevationCorrection::new(0.5).unwrap();
        assert_eq!(c.apply(&[0.0, 0.0, 3.0, 1.0]), [0.0, 0.0, 3.0, 1.0]);
    }
}
