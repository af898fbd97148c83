//! Trajectories the simulator drives: a KITTI ground-truth file or the built-in route.
//!
//! Poses are handled as velodyne-frame isometries in a world frame (the velodyne frame of
//! the trajectory's first pose). KITTI files hold cam0 poses, converted with
//! `T_velo = Tr^-1 P Tr`; their slightly non-orthonormal rotations are re-orthonormalised,
//! so the poses written back are exactly the rigid poses that were ray-cast.

use std::path::{Path, PathBuf};

use nalgebra::{Isometry3, Matrix3, Matrix4, Rotation3, Translation3, UnitQuaternion, Vector3};

use crate::error::{Error, Result};
use crate::geometry::{Twist, se3_exp, se3_log};
use crate::io::kitti;

/// Where the sensor poses come from.
#[derive(Clone, Debug, PartialEq)]
pub enum TrajectorySource {
    /// A few hundred metres of streets with turns and slopes, no file needed.
    Builtin,
    /// A KITTI poses file (cam0 convention); `calib` is a `calib.txt` with the `Tr` to use
    /// (the seq 00-02 `Tr` when `None`).
    KittiFile {
        /// The poses file.
        path: PathBuf,
        /// The `calib.txt` whose `Tr` converts the poses, `None` for the seq 00-02 `Tr`.
        calib: Option<PathBuf>,
    },
    /// cam0 poses already in memory, with their `Tr`.
    Cam0 {
        /// The cam0 poses, in frame order.
        poses: Vec<Matrix4<f64>>,
        /// velodyne -> cam0.
        tr: Matrix4<f64>,
    },
}

/// The selected frames of a trajectory plus the path the scene is built along.
pub struct Route {
    /// World sensor poses of the emitted frames.
    pub poses: Vec<Isometry3<f64>>,
    /// Index of each emitted frame in the source trajectory (for timestamps).
    pub source_index: Vec<usize>,
    /// velodyne -> cam0 used for conversions and `calib.txt`.
    pub tr: Matrix4<f64>,
    /// Sensor positions (world), about 1 m apart, covering the emitted frames with
    /// `margin` metres of road before and after: the scene is generated along it.
    pub path: Vec<[f64; 3]>,
    /// The sensor's velocity (twist per second, sensor frame) at each emitted frame: the
    /// SE(3) central difference of the source poses around it,
    /// `log(P_{i-1}^-1 P_{i+1}) / 0.2 s` (at the ends of the trajectory the missing pose
    /// mirrors the motion on the other side).
    ///
    /// A raw sweep is cast with this constant velocity rather than by piecewise
    /// interpolation between the 10 Hz poses: that would put a velocity kink at every stamp,
    /// which no vehicle has and KITTI's ground truth is full of (its pose jitter, measured
    /// in BENCHMARKS.md).
    pub velocity: Vec<Twist>,
}

/// Seconds between two poses of a source trajectory (KITTI's 10 Hz).
pub const SOURCE_DT: f64 = 0.1;

/// The trajectory with the jitter of its per-frame motions removed: each motion
/// `P_k^-1 P_{k+1}`, as a twist, replaced by the binomial average [1 4 6 4 1] / 16 of it and
/// its neighbours, and the poses re-chained from the first. Ground-truth trajectories carry
/// the noise of their own measurement (KITTI's roll changes from frame to frame are
/// uncorrelated: BENCHMARKS.md); a raw sweep cast along them would move the sensor with
/// that noise, which no vehicle does. Turns and braking pass: the filter keeps motion that
/// lasts longer than a few frames.
pub fn smoothed(all: &[Isometry3<f64>]) -> Vec<Isometry3<f64>> {
    if all.len() < 3 {
        return all.to_vec();
    }
    let twists: Vec<Twist> = all
        .windows(2)
        .map(|w| se3_log(&(w[0].inverse() * w[1])))
        .collect();
    const W: [f64; 5] = [1.0, 4.0, 6.0, 4.0, 1.0];
    let mut out = Vec::with_capacity(all.len());
    out.push(all[0]);
    for k in 0..twists.len() {
        let (mut sum, mut wsum) = (Twist::default(), 0.0);
        for (j, w) in W.iter().enumerate() {
            let Some(t) = (k + j).checked_sub(2).and_then(|i| twists.get(i)) else {
                continue;
            };
            sum.omega += t.omega * *w;
            sum.v += t.v * *w;
            wsum += w;
        }
        let mut next = out[k] * se3_exp(&sum.scaled(1.0 / wsum));
        next.rotation.renormalize();
        out.push(next);
    }
    out
}

/// The central-difference velocity at `all[i]` (see [`Route::velocity`]); a missing
/// neighbour mirrors the motion on the other side, a lone pose stands still.
fn central_velocity(all: &[Isometry3<f64>], i: usize) -> Twist {
    let p = all[i];
    let prev = i.checked_sub(1).map(|k| all[k]);
    let next = all.get(i + 1).copied();
    let (a, b) = match (prev, next) {
        (Some(a), Some(b)) => (a, b),
        (Some(a), None) => (a, p * (a.inverse() * p)),
        (None, Some(b)) => (p * (p.inverse() * b).inverse(), b),
        (None, None) => (p, p),
    };
    se3_log(&(a.inverse() * b)).scaled(0.5 / SOURCE_DT)
}

/// A KITTI 3x4 pose as a rigid transform (rotation re-orthonormalised).
pub fn rigid(m: &Matrix4<f64>) -> Isometry3<f64> {
    let r: Matrix3<f64> = m.fixed_view::<3, 3>(0, 0).into_owned();
    // `from_rotation_matrix` does not renormalise: KITTI rotations are off by ~1e-7, which
    // would leave a quaternion that is not unit (P_0 would not be exactly I).
    let q = UnitQuaternion::from_rotation_matrix(&Rotation3::from_matrix_unchecked(r));
    let q = UnitQuaternion::new_normalize(q.into_inner());
    Isometry3::from_parts(Translation3::new(m[(0, 3)], m[(1, 3)], m[(2, 3)]), q)
}

impl Route {
    /// Loads and selects: frames `start, start + step, ...`, at most `frames` of them.
    pub fn load(
        src: &TrajectorySource,
        start: usize,
        frames: Option<usize>,
        step: usize,
        margin: f64,
        smooth: bool,
    ) -> Result<Route> {
        let (mut all, tr) = match src {
            TrajectorySource::Builtin => (builtin_route(), kitti::default_tr()),
            TrajectorySource::KittiFile { path, calib } => {
                let tr = match calib {
                    Some(c) => kitti::read_calib_tr(c)?,
                    None => kitti::default_tr(),
                };
                let cam = kitti::read_poses(path)?;
                if cam.is_empty() {
                    return Err(Error::format(path, None, "no poses in the trajectory file"));
                }
                (cam_to_world(&cam, &tr, Some(path))?, tr)
            }
            TrajectorySource::Cam0 { poses, tr } => (cam_to_world(poses, tr, None)?, *tr),
        };
        if smooth {
            all = smoothed(&all);
        }
        let step = step.max(1);
        if start >= all.len() {
            return Err(Error::Input(format!(
                "--start {start} is beyond the trajectory ({} poses)",
                all.len()
            )));
        }
        let source_index: Vec<usize> = (start..all.len())
            .step_by(step)
            .take(frames.unwrap_or(usize::MAX))
            .collect();
        if source_index.is_empty() {
            return Err(Error::Input("no frames selected (--frames 0?)".into()));
        }
        let first = source_index[0];
        let last = *source_index.last().unwrap();
        let path = scene_path(&all, first, last, margin);
        // The built-in route's car sways on its suspension, as a real one does (a KITTI
        // trajectory has its own); the scene along it does not depend on that.
        if *src == TrajectorySource::Builtin {
            all = with_body_motion(&all);
        }
        let poses: Vec<Isometry3<f64>> = source_index.iter().map(|&i| all[i]).collect();
        let velocity = source_index
            .iter()
            .map(|&i| central_velocity(&all, i))
            .collect();
        Ok(Route {
            poses,
            source_index,
            tr,
            path,
            velocity,
        })
    }
}

/// Longest step (m) between consecutive poses of a trajectory: a car at highway speed
/// sampled at the slowest rate a LiDAR spins covers less. The scene is generated along
/// the path, about one position per metre, so a longer step is a broken file, not a drive.
pub const MAX_STEP_M: f64 = 100.0;

/// Longest path (m) a trajectory may cover: far beyond any recorded sequence, and the
/// bound on the memory of the scene generated along it.
pub const MAX_PATH_M: f64 = 100_000.0;

/// An error at pose `i` (0-based) of the trajectory: its file and line when it comes from a
/// file (the poses file has one pose a line), else its index.
fn pose_error(path: Option<&Path>, i: usize, msg: String) -> Error {
    match path {
        Some(p) => Error::format(p, Some(i + 1), msg),
        None => Error::Input(format!("trajectory pose {i}: {msg}")),
    }
}

fn cam_to_world(
    cam: &[Matrix4<f64>],
    tr: &Matrix4<f64>,
    path: Option<&Path>,
) -> Result<Vec<Isometry3<f64>>> {
    let where_ = || {
        path.map(|p| format!("{}: ", p.display()))
            .unwrap_or_default()
    };
    if let Some(why) = kitti::pose_problem(tr) {
        return Err(Error::Input(format!(
            "{}Tr (velodyne -> cam0) is not a rigid transform: {why}",
            where_()
        )));
    }
    let tr_inv = tr.try_inverse().ok_or_else(|| {
        Error::Input(format!(
            "{}Tr (velodyne -> cam0) is not invertible",
            where_()
        ))
    })?;
    // In-memory poses have not been through `kitti::read_poses`: `rigid` would turn a
    // degenerate rotation into an arbitrary one, written back as ground truth.
    if let Some((i, why)) = cam
        .iter()
        .enumerate()
        .find_map(|(i, p)| kitti::pose_problem(p).map(|w| (i, w)))
    {
        return Err(pose_error(path, i, why));
    }
    let world: Vec<Isometry3<f64>> = cam.iter().map(|p| rigid(&(tr_inv * p * tr))).collect();
    check_path_length(&world, path)?;
    Ok(world)
}

/// Refuses a trajectory with a step longer than [`MAX_STEP_M`] or a path longer than
/// [`MAX_PATH_M`], naming the pose where it happens.
fn check_path_length(all: &[Isometry3<f64>], path: Option<&Path>) -> Result<()> {
    let mut total = 0.0;
    for (i, w) in all.windows(2).enumerate() {
        let step = (w[1].translation.vector - w[0].translation.vector).norm();
        if step > MAX_STEP_M {
            return Err(pose_error(
                path,
                i + 1,
                format!(
                    "jump of {step:.3e} m from the previous pose (at most {MAX_STEP_M} m \
                     between consecutive poses)"
                ),
            ));
        }
        total += step;
        if total > MAX_PATH_M {
            return Err(pose_error(
                path,
                i + 1,
                format!("the trajectory's path exceeds {MAX_PATH_M} m here"),
            ));
        }
    }
    Ok(())
}

/// Positions about 1 m apart from `margin` metres of arc before frame `first` to `margin`
/// after frame `last`, extended straight where the trajectory itself ends, so the first
/// and last sweeps see a street behind and ahead of them.
fn scene_path(all: &[Isometry3<f64>], first: usize, last: usize, margin: f64) -> Vec<[f64; 3]> {
    let pos = |i: usize| all[i].translation.vector;
    let mut a = first;
    let mut arc = 0.0;
    while a > 0 && arc < margin {
        arc += (pos(a) - pos(a - 1)).norm();
        a -= 1;
    }
    let before = (margin - arc).max(0.0);
    let mut b = last;
    arc = 0.0;
    while b + 1 < all.len() && arc < margin {
        arc += (pos(b + 1) - pos(b)).norm();
        b += 1;
    }
    let after = (margin - arc).max(0.0);

    let mut pts: Vec<Vector3<f64>> = Vec::new();
    let heading = |i: usize| -> Vector3<f64> {
        // Direction of travel from the pose's own x axis (robust when standing still).
        let x = all[i].rotation * Vector3::x();
        let h = Vector3::new(x.x, x.y, 0.0);
        if h.norm() > 1e-9 {
            h.normalize()
        } else {
            Vector3::x()
        }
    };
    let ext = |p0: Vector3<f64>, dir: Vector3<f64>, len: f64, out: &mut Vec<Vector3<f64>>| {
        let n = len.ceil() as usize;
        for k in (1..=n).rev() {
            out.push(p0 + dir * (k as f64 * len / n as f64));
        }
    };
    ext(pos(a), -heading(a), before, &mut pts);
    for i in a..=b {
        let p = pos(i);
        if pts.last().is_none_or(|q| (p - q).norm() >= 0.5) || i == b {
            pts.push(p);
        }
    }
    let mut tail = Vec::new();
    ext(pos(b), heading(b), after, &mut tail);
    tail.reverse();
    pts.extend(tail);
    pts.iter().map(|v| [v.x, v.y, v.z]).collect()
}

/// Height (m) of the sensor above the centre the body sways about.
const SWAY_LEVER_M: f64 = 1.5;

/// The car body's sway on its suspension at time `t` (s): roll, pitch and a little yaw of
/// a few milliradians at 1-3 Hz, and a centimetre of heave. A constant-velocity prediction
/// misses such motion by milliradians a sweep, as it misses a real car's; without it the
/// route flattered ICP, which converged in fewer iterations than on real raw sweeps
/// (BENCHMARKS.md, "Simulated against real sweeps").
///
/// The body turns about a centre [`SWAY_LEVER_M`] below the roof-mounted sensor, which so
/// moves too. The route's scene is built along the poses without it (see
/// [`Route::load`]).
fn body_motion(t: f64) -> Isometry3<f64> {
    let wave = |amp: f64, hz: f64, phase: f64| amp * (std::f64::consts::TAU * hz * t + phase).sin();
    let roll = wave(0.003, 1.3, 0.0) + wave(0.0015, 2.3, 1.0);
    let pitch = wave(0.003, 1.7, 0.5) + wave(0.0015, 2.9, 2.0);
    let yaw = wave(0.0015, 1.1, 1.5);
    let heave = wave(0.01, 1.5, 0.3);
    let body = UnitQuaternion::from_euler_angles(roll, pitch, yaw);
    let lever = Vector3::new(0.0, 0.0, SWAY_LEVER_M);
    let shift = body * lever - lever + Vector3::new(0.0, 0.0, heave);
    Isometry3::from_parts(Translation3::from(shift), body)
}

/// `poses` (10 Hz) with the body's sway of [`body_motion`] added to each.
fn with_body_motion(poses: &[Isometry3<f64>]) -> Vec<Isometry3<f64>> {
    let first = body_motion(0.0).inverse();
    (poses.iter().enumerate())
        .map(|(i, p)| p * first * body_motion(i as f64 * SOURCE_DT))
        .collect()
}

/// The built-in route at 10 Hz: about 600 m of streets with left and right turns of
/// different radii, an S-bend, speed changes and a hill (about +-4 m), in the velodyne
/// convention (x forward, y left, z up), starting at the origin.
pub fn builtin_route() -> Vec<Isometry3<f64>> {
    // (length m, curvature 1/m) pieces.
    let pieces: [(f64, f64); 9] = [
        (90.0, 0.0),
        (31.4, 1.0 / 20.0), // 90 deg left, r = 20 m
        (70.0, 0.0),
        (47.1, -1.0 / 30.0), // 90 deg right, r = 30 m
        (60.0, 0.0),
        (40.0, 1.0 / 45.0), // S-bend
        (40.0, -1.0 / 45.0),
        (80.0, 0.0),
        (39.3, -1.0 / 25.0), // 90 deg right, r = 25 m
    ];
    let total: f64 = pieces.iter().map(|p| p.0).sum::<f64>() + 60.0;
    let curvature = |s: f64| {
        let mut acc = 0.0;
        for &(len, k) in &pieces {
            if s < acc + len {
                return k;
            }
            acc += len;
        }
        0.0
    };
    let height = |s: f64| 4.0 * (std::f64::consts::TAU * s / 380.0).sin() - 2.0 * (s / total);
    let mut poses = Vec::new();
    let (mut x, mut y, mut yaw, mut s) = (0.0f64, 0.0f64, 0.0f64, 0.0f64);
    let ds = 0.01;
    let mut next_frame = 0.0;
    let mut t = 0.0f64;
    while s < total {
        let k = curvature(s);
        // Slower in curves, speed varying 6-11 m/s on straights.
        let speed = if k.abs() > 0.0 {
            6.5
        } else {
            8.5 + 2.5 * (s / 55.0).sin()
        };
        if t >= next_frame {
            let slope = (height(s + 0.5) - height(s - 0.5)) / 1.0;
            let fwd = Vector3::new(yaw.cos(), yaw.sin(), slope).normalize();
            let left = Vector3::new(-yaw.sin(), yaw.cos(), 0.0);
            // Small roll from the road's camber in curves.
            let roll = -0.01 * k * 20.0;
            let up = fwd.cross(&left).normalize();
            let left = up.cross(&fwd);
            let r = Matrix3::from_columns(&[fwd, left, up]);
            let rot = UnitQuaternion::from_rotation_matrix(&Rotation3::from_matrix_unchecked(r))
                * UnitQuaternion::from_axis_angle(&Vector3::x_axis(), roll);
            poses.push(Isometry3::from_parts(
                Translation3::new(x, y, height(s) - height(0.0)),
                rot,
            ));
            next_frame += 0.1;
        }
        x += yaw.cos() * ds;
        y += yaw.sin() * ds;
        yaw += k * ds;
        s += ds;
        t += ds / speed;
    }
    let first_inv = poses[0].inverse();
    poses.iter().map(|p| first_inv * p).collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The built-in route's sway makes a constant-velocity prediction miss each sweep's
    /// rotation by milliradians, as on real raw sweeps (2-6 mrad on kitti-raw-22); the path
    /// the scene is built along is the one without it.
    #[test]
    fn the_builtin_car_sways_and_its_scene_path_does_not() {
        let route = Route::load(&TrajectorySource::Builtin, 0, Some(200), 1, 30.0, false).unwrap();
        let p = &route.poses;
        let misses: Vec<f64> = (2..p.len())
            .map(|k| {
                let predicted = p[k - 1] * (p[k - 2].inverse() * p[k - 1]);
                predicted.rotation.angle_to(&p[k].rotation)
            })
            .collect();
        let mean = misses.iter().sum::<f64>() / misses.len() as f64;
        assert!(
            (1e-3..1e-2).contains(&mean),
            "mean rotation miss {mean} rad"
        );
        let plain = builtin_route();
        let last = route.source_index[route.source_index.len() - 1];
        assert_eq!(route.path, scene_path(&plain, 0, last, 30.0));
        // The first pose stays the origin: the world frame is the first sensor frame.
        assert!(p[0].translation.vector.norm() < 1e-12 && p[0].rotation.angle() < 1e-12);
    }
}
