//! Motion model of the odometry: a constant-velocity prediction and pose chaining.
//!
//! Poses are chained as `Isometry3` (unit quaternion + translation) and the quaternion is
//! renormalised after every product, so thousands of sweeps cannot drift off SO(3).

use nalgebra::{Isometry3, Translation3, UnitQuaternion, Vector3};

use crate::geometry::{Twist, se3_log};

/// `delta` "to the power" `s`: the rotation angle and the translation scaled by `s`
/// (first order in the screw motion, exact for pure rotations or pure translations, and
/// within millimetres for a car's per-sweep motion).
pub fn scale(delta: &Isometry3<f64>, s: f64) -> Isometry3<f64> {
    let r = delta.rotation.scaled_axis() * s;
    Isometry3::from_parts(
        Translation3::from(delta.translation.vector * s),
        UnitQuaternion::from_scaled_axis(r),
    )
}

/// `a * b`, renormalised.
pub fn chain(a: &Isometry3<f64>, b: &Isometry3<f64>) -> Isometry3<f64> {
    let mut c = a * b;
    c.rotation.renormalize();
    c
}

/// Rotation angle (rad) of an isometry, exact near 0 and pi.
pub fn angle(t: &Isometry3<f64>) -> f64 {
    t.rotation.angle()
}

/// Distance between two motions as (translation m, rotation rad) of `a^-1 * b`.
pub fn difference(a: &Isometry3<f64>, b: &Isometry3<f64>) -> (f64, f64) {
    let d = a.inverse() * b;
    (d.translation.vector.norm(), d.rotation.angle())
}

/// True when every component is finite (a NaN must never leave the odometry).
pub fn is_finite(t: &Isometry3<f64>) -> bool {
    t.translation.vector.iter().all(|v| v.is_finite())
        && t.rotation.coords.iter().all(|v| v.is_finite())
}

/// Constant-velocity prediction of the next sweep's motion.
///
/// The last accepted per-sweep motion is the velocity. When sweeps carry timestamps, the
/// prediction is scaled by the ratio of the new gap to the last one, so a dropped sweep in
/// a 10 Hz stream predicts twice the motion (clamped: a stamp glitch must not fling the
/// prior kilometres away).
#[derive(Clone, Copy, Debug)]
pub struct ConstantVelocity {
    delta: Isometry3<f64>,
    /// Time between the two sweeps `delta` was measured on (ns), when known.
    delta_dt_ns: Option<u64>,
    last_stamp_ns: Option<u64>,
}

/// Largest factor a timestamp gap may scale the last motion by.
const MAX_GAP_RATIO: f64 = 5.0;

impl Default for ConstantVelocity {
    fn default() -> Self {
        ConstantVelocity {
            delta: Isometry3::identity(),
            delta_dt_ns: None,
            last_stamp_ns: None,
        }
    }
}

impl ConstantVelocity {
    /// Predicted motion from the last sweep to a sweep stamped `stamp_ns`.
    pub fn predict(&self, stamp_ns: u64) -> Isometry3<f64> {
        match (self.delta_dt_ns, self.last_stamp_ns) {
            (Some(dt), Some(last)) if dt > 0 && stamp_ns > last => {
                let ratio = ((stamp_ns - last) as f64 / dt as f64).min(MAX_GAP_RATIO);
                if (ratio - 1.0).abs() < 1e-3 {
                    self.delta
                } else {
                    scale(&self.delta, ratio)
                }
            }
            _ => self.delta,
        }
    }

    /// Records the motion accepted for the sweep stamped `stamp_ns`.
    pub fn update(&mut self, delta: &Isometry3<f64>, stamp_ns: u64) {
        self.delta_dt_ns = match self.last_stamp_ns {
            Some(last) if stamp_ns > last => Some(stamp_ns - last),
            _ => None,
        };
        self.delta = *delta;
        self.last_stamp_ns = Some(stamp_ns);
    }

    /// Marks a sweep as seen without a measured motion (its predicted motion was used):
    /// the velocity is kept, its time base moves on.
    pub fn coast(&mut self, predicted: &Isometry3<f64>, stamp_ns: u64) {
        self.update(predicted, stamp_ns);
    }

    /// The last accepted per-sweep motion (identity before any).
    pub fn velocity(&self) -> &Isometry3<f64> {
        &self.delta
    }

    /// Seconds from the last sweep to one stamped `stamp_ns`, when both are stamped.
    pub fn gap_s(&self, stamp_ns: u64) -> Option<f64> {
        let last = self.last_stamp_ns?;
        (stamp_ns > last).then(|| (stamp_ns - last) as f64 * 1e-9)
    }

    /// Seconds the last motion was measured over, when known.
    pub fn last_gap_s(&self) -> Option<f64> {
        self.delta_dt_ns
            .filter(|&dt| dt > 0)
            .map(|dt| dt as f64 * 1e-9)
    }

    /// The velocity as a twist per second, when the last motion's time base is known.
    pub fn twist_per_second(&self) -> Option<Twist> {
        let dt = self.delta_dt_ns.filter(|&dt| dt > 0)? as f64 * 1e-9;
        Some(se3_log(&self.delta).scaled(1.0 / dt))
    }

    /// Forgets the velocity and the stamps, as before the first sweep.
    pub fn reset(&mut self) {
        *self = ConstantVelocity::default();
    }
}

/// Translation of `t` as a vector (convenience for health checks).
pub fn translation(t: &Isometry3<f64>) -> Vector3<f64> {
    t.translation.vector
}

#[cfg(test)]
mod tests {
    use super::*;

    fn iso(t: [f64; 3], r: [f64; 3]) -> Isometry3<f64> {
        Isometry3::new(Vector3::from(t), Vector3::from(r))
    }

    #[test]
    fn scale_doubles_straight_motion() {
        let d = iso([1.0, 0.1, 0.0], [0.0, 0.0, 0.02]);
        let d2 = scale(&d, 2.0);
        assert!((d2.translation.vector - Vector3::new(2.0, 0.2, 0.0)).norm() < 1e-12);
        assert!((d2.rotation.angle() - 0.04).abs() < 1e-12);
    }

    #[test]
    fn prediction_follows_timestamp_gaps() {
        let mut cv = ConstantVelocity::default();
        let d = iso([1.0, 0.0, 0.0], [0.0, 0.0, 0.01]);
        cv.update(&Isometry3::identity(), 0);
        cv.update(&d, 100_000_000);
        // Same gap: the same motion.
        assert!(difference(&cv.predict(200_000_000), &d).0 < 1e-12);
        // One dropped sweep: twice the motion.
        let p = cv.predict(300_000_000);
        assert!((p.translation.vector.x - 2.0).abs() < 1e-9);
        // A wild stamp is clamped.
        let p = cv.predict(100_000_000_000);
        assert!(p.translation.vector.x <= MAX_GAP_RATIO + 1e-9);
    }

    #[test]
    fn chained_rotation_stays_unit() {
        let d = iso([0.7, 0.01, 0.0], [0.001, -0.002, 0.013]);
        let mut p = Isometry3::identity();
        for _ in 0..10_000 {
            p = chain(&p, &d);
        }
        assert!((p.rotation.coords.norm() - 1.0).abs() < 1e-12);
        assert!(is_finite(&p));
    }
}
