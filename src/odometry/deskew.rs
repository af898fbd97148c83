//! Deskew: every point of a raw sweep moved into the sensor frame at the sweep's stamp.
//!
//! A spinning LiDAR measures each point at its own time during its turn, so a sweep taken
//! while moving is smeared (1 m at 10 m/s over a 0.1 s turn) and twisted by the yaw rate.
//! Given the sensor's motion over the sweep as a constant velocity (a twist per second,
//! from the odometry's motion model), the point measured at offset `t` from the stamp lies
//! at `exp(t xi) p` in the stamp's frame: that is the deskew (KISS-ICP's, in SE(3)).
//!
//! Conventions (the KITTI raw ones):
//! - The stamp of a sweep is the moment the sensor faces forward (+x), mid-sweep; the pose
//!   of a sweep is the sensor pose at its stamp.
//! - Per-point time is an offset (s) from the stamp, negative for the first half of a turn.
//! - Without per-point time, the time is the azimuth's: an HDL-64E spins clockwise seen from
//!   above (azimuth decreasing), starting and ending facing backward (-x), so
//!   `t = -atan2(y, x) / (2 pi) * period`; a counter-clockwise sensor has the opposite sign.
//!
//! The transforms along the sweep come from a table of [`STEPS`] poses sampled over the
//! sweep's time span (built once per sweep), so a point costs one table look-up and one
//! affine product, not an exponential.

use rayon::prelude::*;
use serde::Serialize;

use nalgebra::Isometry3;

use crate::cloud::{Cloud, Normal, Point};
use crate::geometry::{Twist, se3_exp};
use crate::odometry::intrinsics::ElevationCorrection;
use crate::{RawPoint, Sweep};

pub use crate::config::{DeskewMode, Spin};

impl Spin {
    /// Time offset (s) from the stamp of a point at `(x, y)`, for a sensor turning once per
    /// `period` s and facing +x at the stamp: in `[-period/2, period/2]`.
    #[inline]
    pub fn time_of(self, x: f32, y: f32, period: f32) -> f32 {
        let turn = atan2(y, x) * (period / std::f32::consts::TAU);
        match self {
            Spin::Clockwise => -turn,
            Spin::Counterclockwise => turn,
        }
    }
}

/// `atan2(y, x)`, accurate far below the time resolution a deskew needs, and branch-free so
/// the per-point loop vectorises: `f32::atan2` dominated the azimuth deskew (error bound in
/// the test, cost in BENCHMARKS.md).
/// The polynomial is the minimax fit of `atan` on [0, 1] of Nvidia's Cg reference; (0, 0)
/// gives 0.
#[inline]
pub fn atan2(y: f32, x: f32) -> f32 {
    use std::f32::consts::{FRAC_PI_2, PI};
    let (ax, ay) = (x.abs(), y.abs());
    let a = ax.min(ay) / ax.max(ay).max(f32::MIN_POSITIVE);
    let s = a * a;
    let mut r = -0.013_480_47f32;
    r = r * s + 0.057_477_314;
    r = r * s - 0.121_239_07;
    r = r * s + 0.195_635_93;
    r = r * s - 0.332_994_6;
    r = r * s + 0.999_995_6;
    r *= a;
    let r = if ay > ax { FRAC_PI_2 - r } else { r };
    let r = if x < 0.0 { PI - r } else { r };
    if y < 0.0 { -r } else { r }
}

/// Each point's time from its azimuth, in a loop of its own: it vectorises.
fn azimuth_times(spin: Spin, period: f32, points: &[RawPoint], out: &mut [f32]) {
    for (o, p) in out.iter_mut().zip(points) {
        *o = spin.time_of(p[0], p[1], period);
    }
}

/// Which motion a sweep was deskewed with (the pose message and the stats CSV report it).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum Deskewed {
    /// Not deskewed: deskew off, no per-point time, or no motion known yet.
    #[default]
    No,
    /// With the motion model's prediction (constant velocity).
    Prior,
    /// Again with the motion measured on this sweep (the second pass).
    Measured,
}

impl Deskewed {
    /// The state as written in reports (`no`, `prior`, `measured`).
    pub fn as_str(self) -> &'static str {
        match self {
            Deskewed::No => "no",
            Deskewed::Prior => "prior",
            Deskewed::Measured => "measured",
        }
    }

    /// The code carried by the IPC pose message.
    pub fn code(self) -> u8 {
        self as u8
    }

    /// The state of an IPC code (an unknown code reads as not deskewed).
    pub fn from_code(c: u8) -> Deskewed {
        match c {
            1 => Deskewed::Prior,
            2 => Deskewed::Measured,
            _ => Deskewed::No,
        }
    }
}

/// Where the points' times come from.
#[derive(Clone, Copy, Debug)]
pub enum PointTimes<'a> {
    /// Offsets from the stamp (s), one per point.
    Given(&'a [f32]),
    /// From the azimuth, with the sensor's spin and period.
    Azimuth {
        /// The sensor's spin direction.
        spin: Spin,
        /// The sensor's rotation period (s).
        period: f32,
    },
}

impl<'a> PointTimes<'a> {
    /// The times a sweep of `n` points is deskewed with under `mode`, given its per-point
    /// `times` (ignored unless there is one per point); `None`: not deskewed.
    pub fn choose(
        mode: DeskewMode,
        times: Option<&'a [f32]>,
        n: usize,
        spin: Spin,
        period: f32,
    ) -> Option<PointTimes<'a>> {
        let given = times.filter(|t| t.len() == n).map(PointTimes::Given);
        match mode {
            DeskewMode::Off => None,
            DeskewMode::Azimuth => Some(PointTimes::Azimuth { spin, period }),
            DeskewMode::Timestamps | DeskewMode::Auto => given,
        }
    }

    /// Time span `[lo, hi]` (s) the points cover. Given times are clamped to one second
    /// either side of the stamp: a sweep is a fraction of that, and a corrupt time must not
    /// stretch the table.
    fn span(&self) -> (f32, f32) {
        match *self {
            PointTimes::Azimuth { period, .. } => (-0.5 * period, 0.5 * period),
            PointTimes::Given(t) => {
                let (mut lo, mut hi) = (f32::INFINITY, f32::NEG_INFINITY);
                for &v in t {
                    if v.is_finite() {
                        lo = lo.min(v);
                        hi = hi.max(v);
                    }
                }
                if lo > hi {
                    (0.0, 0.0)
                } else {
                    (lo.max(-1.0), hi.min(1.0))
                }
            }
        }
    }
}

/// Poses sampled along a sweep; a point takes the nearest, so its time is off by at most
/// half a step (what that means at speed: BENCHMARKS.md).
pub const STEPS: usize = 1024;

/// Motion over a sweep (m) below which the deskew leaves the points as they are.
const NEGLIGIBLE: f64 = 1e-3;

/// Points processed per parallel task.
const CHUNK: usize = 8192;

/// A rigid transform as the rows of `[R | t]`, in f32 for the per-point product.
type Affine = [[f32; 4]; 3];

/// The deskew stage of the odometry: its config, its pose table (48 KB) and the buffer the
/// deskewed sweep is written to (`capacity.max_points` points), allocated once.
pub struct Deskewer {
    cfg: crate::config::Deskew,
    table: Box<[Affine; STEPS]>,
    t0: f32,
    inv_step: f32,
    out: Vec<RawPoint>,
    /// Each deskewed point's time (the given one, or its azimuth's).
    times: Vec<f32>,
    /// The sensor's intrinsic correction, applied to every point before its motion.
    intrinsics: Option<ElevationCorrection>,
}

/// A sweep after [`Deskewer::sweep`].
pub struct DeskewedSweep<'s> {
    /// Its points in the frame of its stamp (or as given, when not deskewed).
    pub points: &'s [RawPoint],
    /// The time of each point, when the sweep is timed (deskewed now, or to be deskewed
    /// once its motion is measured).
    pub times: Option<&'s [f32]>,
    /// Whether the sweep is deskewed, and with which motion.
    pub deskewed: Deskewed,
}

impl Deskewer {
    /// A deskewer for `cfg` whose buffers hold `max_points` points, allocated once.
    pub fn new(cfg: &crate::config::Deskew, max_points: usize) -> Deskewer {
        Deskewer {
            cfg: cfg.clone(),
            table: Box::new([[[0.0; 4]; 3]; STEPS]),
            t0: 0.0,
            inv_step: 0.0,
            out: vec![[0.0; 4]; max_points],
            times: vec![0.0; max_points],
            intrinsics: None,
        }
    }

    /// The same stage correcting every point with the sensor's intrinsics first (a sweep
    /// then always goes through the stage's buffer, deskewed or not).
    pub fn with_intrinsics(mut self, cfg: &crate::config::Intrinsics) -> Deskewer {
        self.intrinsics = ElevationCorrection::new(cfg.elevation_offset);
        self
    }

    /// The sweep's points in the frame of its stamp, each first corrected by the sensor's
    /// intrinsics when it has any ([`with_intrinsics`](Self::with_intrinsics)): its first
    /// `max_points` points moved with `velocity` (twist per second) when `deskew.mode` and
    /// the sweep's times call for it; else the sweep's own points (untouched without
    /// intrinsics). Without a velocity (not measured
    /// yet) the points stay but their times are kept, so the sweep can be deskewed once its
    /// motion is measured ([`correct`](Self::correct)). Allocates nothing.
    pub fn sweep<'s>(
        &'s mut self,
        sweep: &Sweep<'s>,
        velocity: Option<&Twist>,
    ) -> DeskewedSweep<'s> {
        let n = sweep.points.len().min(self.out.len());
        // Times only count when there is one per point (then truncated with the points).
        let times = sweep
            .times
            .filter(|t| t.len() == sweep.points.len())
            .map(|t| &t[..n]);
        let c = &self.cfg;
        let chosen = PointTimes::choose(c.mode, times, n, c.spin, c.period as f32);
        // A velocity that moves no point by a millimetre (a sensor at rest, its measured
        // motion only noise) is not worth a pass over the sweep.
        let velocity = velocity.filter(|v| self.reach(v) > NEGLIGIBLE);
        if let (Some(times), Some(velocity)) = (chosen, velocity) {
            // One pass: each point corrected by the intrinsics, then moved.
            let (mut out, mut t) = (
                std::mem::take(&mut self.out),
                std::mem::take(&mut self.times),
            );
            self.apply_timed(
                velocity,
                times,
                &sweep.points[..n],
                &mut out[..n],
                &mut t[..n],
            );
            (self.out, self.times) = (out, t);
            return DeskewedSweep {
                points: &self.out[..n],
                times: Some(&self.times[..n]),
                deskewed: Deskewed::Prior,
            };
        }
        // Not moved now; a timed sweep keeps its times for the second pass.
        let times = chosen.map(|times| match times {
            PointTimes::Given(t) => t,
            PointTimes::Azimuth { spin, period } => {
                azimuth_times(spin, period, &sweep.points[..n], &mut self.times[..n]);
                &self.times[..n]
            }
        });
        let points = match self.intrinsics {
            Some(c) => {
                self.out[..n]
                    .par_chunks_mut(CHUNK)
                    .zip(sweep.points[..n].par_chunks(CHUNK))
                    .for_each(|(o, r)| c.apply_all(r, o));
                &self.out[..n]
            }
            // Untimed: the whole sweep as given (the caller counts what is beyond).
            None if times.is_none() => sweep.points,
            None => &sweep.points[..n],
        };
        DeskewedSweep {
            points,
            times,
            deskewed: Deskewed::No,
        }
    }

    /// Whether deskewing with `measured` instead of `prior` moves a point at
    /// `deskew.refine_range` m, measured half a turn from the stamp, by more than
    /// `deskew.refine_above` m (first order: the velocities' difference).
    pub fn worth_correcting(&self, prior: &Twist, measured: &Twist) -> bool {
        self.reach(&Twist {
            omega: measured.omega - prior.omega,
            v: measured.v - prior.v,
        }) > self.cfg.refine_above
    }

    /// How far (m, first order) `velocity` moves a point at `deskew.refine_range` m over
    /// half a turn.
    fn reach(&self, velocity: &Twist) -> f64 {
        let c = &self.cfg;
        (velocity.v.norm() + velocity.omega.norm() * c.refine_range) * 0.5 * c.period
    }

    /// Re-deskews a voxelised sweep that was deskewed with `prior` for the motion
    /// `measured` since: each point (with its voxel's mean time in `cloud.times`) moves by
    /// `exp(t measured) exp(-t prior)`, its normal turns with it. Allocates nothing.
    pub fn correct(&mut self, prior: &Twist, measured: &Twist, cloud: &mut Cloud) {
        let Cloud {
            points,
            normals,
            times,
        } = cloud;
        if times.len() != points.len() {
            return;
        }
        let (mut lo, mut hi) = (f32::INFINITY, f32::NEG_INFINITY);
        for &t in times.iter() {
            lo = lo.min(t);
            hi = hi.max(t);
        }
        if lo > hi {
            return;
        }
        self.sample_with(
            |t| se3_exp(&measured.scaled(t)) * se3_exp(&prior.scaled(-t)),
            (lo, hi),
        );
        for (k, p) in points.iter_mut().enumerate() {
            let a = self.at(times[k]);
            let f = |r: &[f32; 4]| r[0] * p.x + r[1] * p.y + r[2] * p.z + r[3];
            *p = Point::new(f(&a[0]), f(&a[1]), f(&a[2]));
            if let Some(n) = normals.get_mut(k) {
                let g = |r: &[f32; 4]| r[0] * n.x + r[1] * n.y + r[2] * n.z;
                *n = Normal::new(g(&a[0]), g(&a[1]), g(&a[2]));
            }
        }
    }

    /// Moves `raw` into `out` (same length): each point to the sensor frame at the stamp,
    /// for a sensor moving with `velocity` (twist per second; the pose at offset `t` from
    /// the stamp is `exp(t velocity)`). Runs on the current rayon pool; allocates nothing.
    pub fn apply(
        &mut self,
        velocity: &Twist,
        times: PointTimes,
        raw: &[RawPoint],
        out: &mut [RawPoint],
    ) {
        let mut t = std::mem::take(&mut self.times);
        if t.len() < raw.len() {
            t.resize(raw.len(), 0.0); // only for a caller's sweep above `max_points`
        }
        self.apply_timed(velocity, times, raw, out, &mut t[..raw.len()]);
        self.times = t;
    }

    /// [`apply`](Self::apply), writing each point's time to `tout`. Each point is corrected
    /// by the sensor's intrinsics (when it has any) before it is moved.
    fn apply_timed(
        &mut self,
        velocity: &Twist,
        times: PointTimes,
        raw: &[RawPoint],
        out: &mut [RawPoint],
        tout: &mut [f32],
    ) {
        assert_eq!(
            raw.len(),
            out.len(),
            "deskew needs an output point per input"
        );
        self.sample(velocity, times.span());
        let this = &*self;
        out.par_chunks_mut(CHUNK)
            .zip(tout.par_chunks_mut(CHUNK))
            .zip(raw.par_chunks(CHUNK))
            .enumerate()
            .for_each(|(c, ((o, to), r))| {
                match times {
                    PointTimes::Given(t) => to.copy_from_slice(&t[c * CHUNK..c * CHUNK + r.len()]),
                    // The correction keeps the azimuth: the raw point's time is the same.
                    PointTimes::Azimuth { spin, period } => azimuth_times(spin, period, r, to),
                }
                for ((o, p), &t) in o.iter_mut().zip(r).zip(to.iter()) {
                    let p = this.intrinsics.map_or(*p, |c| c.apply(p));
                    *o = this.moved(&p, t);
                }
            });
    }

    /// Fills the table with `exp(t velocity)` for `t` evenly over `[lo, hi]`.
    fn sample(&mut self, velocity: &Twist, span: (f32, f32)) {
        self.sample_with(|t| se3_exp(&velocity.scaled(t)), span);
    }

    /// Fills the table with `pose(t)` for `t` evenly over `[lo, hi]`.
    fn sample_with(&mut self, pose: impl Fn(f64) -> Isometry3<f64>, (lo, hi): (f32, f32)) {
        let step = (hi - lo) / (STEPS - 1) as f32;
        self.t0 = lo;
        self.inv_step = if step > 0.0 { 1.0 / step } else { 0.0 };
        for (k, a) in self.table.iter_mut().enumerate() {
            let t = lo as f64 + k as f64 * step as f64;
            let p = pose(t).to_homogeneous();
            for (i, row) in a.iter_mut().enumerate() {
                for (j, v) in row.iter_mut().enumerate() {
                    *v = p[(i, j)] as f32;
                }
            }
        }
    }

    /// Point `p` measured at offset `t` (s), in the stamp's frame. A non-finite time takes
    /// the first pose (the saturating cast maps NaN to 0).
    #[inline]
    fn moved(&self, p: &RawPoint, t: f32) -> RawPoint {
        let a = self.at(t);
        let f = |r: &[f32; 4]| r[0] * p[0] + r[1] * p[1] + r[2] * p[2] + r[3];
        [f(&a[0]), f(&a[1]), f(&a[2]), p[3]]
    }

    /// The table's transform nearest to time `t`.
    #[inline]
    fn at(&self, t: f32) -> &Affine {
        let k = (((t - self.t0) * self.inv_step + 0.5) as usize).min(STEPS - 1);
        &self.table[k]
    }
}

#[cfg(test)]
mod tests {
    use nalgebra::{Point3, Vector3};

    use super::*;

    #[test]
    fn fast_atan2_matches_the_library() {
        let mut worst = 0.0f64;
        for i in 0..100_000 {
            let a = i as f64 * 0.000_127 - 6.4;
            let r = 0.5 + (i % 13) as f64 * 7.0;
            let (y, x) = ((r * a.sin()) as f32, (r * a.cos()) as f32);
            let d = (atan2(y, x) as f64 - (y as f64).atan2(x as f64)).abs();
            // The branch cut: pi and -pi are the same direction.
            worst = worst.max(d.min((d - std::f64::consts::TAU).abs()));
        }
        assert!(worst < 5e-6, "worst error {worst} rad");
        assert_eq!(atan2(0.0, 0.0), 0.0);
        assert_eq!(atan2(0.0, 1.0), 0.0);
    }

    #[test]
    fn clockwise_time_runs_from_behind_through_forward() {
        let p = 0.1;
        let spin = Spin::Clockwise;
        assert!(spin.time_of(1.0, 0.0, p).abs() < 1e-9);
        // Left (+y, azimuth +90 deg) is passed a quarter turn before the stamp.
        assert!((spin.time_of(0.0, 1.0, p) + 0.025).abs() < 1e-7);
        assert!((spin.time_of(0.0, -1.0, p) - 0.025).abs() < 1e-7);
        // Behind: the start (just left of -x) and the end (just right of it).
        assert!((spin.time_of(-1.0, 1e-6, p) + 0.05).abs() < 1e-6);
        assert!((spin.time_of(-1.0, -1e-6, p) - 0.05).abs() < 1e-6);
        assert!((Spin::Counterclockwise.time_of(0.0, 1.0, p) - 0.025).abs() < 1e-7);
    }

    #[test]
    fn zero_motion_is_the_identity() {
        let raw: Vec<RawPoint> = (0..20_000)
            .map(|i| {
                let a = i as f32 * 0.01;
                [10.0 * a.cos(), 10.0 * a.sin(), 0.1 * (i % 7) as f32, 0.5]
            })
            .collect();
        let mut out = vec![[0.0; 4]; raw.len()];
        let mut d = Deskewer::new(&Default::default(), 0);
        let az = PointTimes::Azimuth {
            spin: Spin::Clockwise,
            period: 0.1,
        };
        d.apply(&Twist::default(), az, &raw, &mut out);
        assert_eq!(raw, out);
    }

    #[test]
    fn a_point_moves_by_the_motion_until_the_stamp() {
        // 10 m/s forward, 0.5 rad/s yaw; a point measured 0.025 s before the stamp.
        let vel = Twist {
            omega: Vector3::new(0.0, 0.0, 0.5),
            v: Vector3::new(10.0, 0.0, 0.0),
        };
        let raw = [[0.0, 20.0, 1.0, 0.3], [20.0, 0.0, 1.0, 0.3]];
        let times = [-0.025f32, 0.0];
        let mut out = [[0.0; 4]; 2];
        Deskewer::new(&Default::default(), 2).apply(
            &vel,
            PointTimes::Given(&times),
            &raw,
            &mut out,
        );
        let want = se3_exp(&vel.scaled(-0.025)) * Point3::new(0.0, 20.0, 1.0);
        let got = Point3::new(out[0][0], out[0][1], out[0][2]).cast::<f64>();
        // Half a table step of motion at most: 0.025 s / 1023 * 10 m/s.
        assert!((want - got).norm() < 3e-4, "{want} vs {got}");
        // At the stamp nothing moves (it is a table sample), and the reflectance is kept.
        assert!((out[1][0] - 20.0).abs() < 1e-5 && out[1][3] == 0.3);
    }

    #[test]
    fn per_point_times_must_match_the_points() {
        let t = [0.0f32; 3];
        let choose = |m, times| PointTimes::choose(m, times, 3, Spin::Clockwise, 0.1);
        assert!(choose(DeskewMode::Auto, Some(&t[..2])).is_none());
        assert!(matches!(
            choose(DeskewMode::Auto, Some(&t)),
            Some(PointTimes::Given(_))
        ));
        assert!(choose(DeskewMode::Off, Some(&t)).is_none());
        assert!(choose(DeskewMode::Timestamps, None).is_none());
        assert!(matches!(
            choose(DeskewMode::Azimuth, None),
            Some(PointTimes::Azimuth { .. })
        ));
    }
}
