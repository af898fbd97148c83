//! Raw sweeps: the simulator's motion distortion and the odometry's deskew, on simulated
//! drives at 10-30 m/s and through a 30 deg/s turn (exact ground truth), and on the real
//! KITTI raw sweeps of `../shared/data/kitti-raw-22`.
#![cfg(feature = "sim")]

use crate::common;

use houghlo::deskew::{DeskewMode, Deskewed};
use houghlo::geometry::{Twist, se3_exp};
use houghlo::odometry::{Odometry, PoseEstimate, Status};
use houghlo::sim::{SimSpec, Simulator, TrajectorySource};
use houghlo::source::{KittiSource, Window};
use houghlo::{Config, Sweep, kitti, pipeline};
use nalgebra::{Isometry3, Matrix4, Vector3};

/// Cam0 poses at 10 Hz of a sensor moving `frames` sweeps forward at `speed` m/s while
/// turning at `yaw_deg_s`, after `straight` sweeps without turning and a second's ramp of
/// the yaw rate (a car's steering), plus two poses of margin.
fn drive(speed: f64, yaw_deg_s: f64, straight: usize, frames: usize) -> Vec<Matrix4<f64>> {
    let tr = kitti::default_tr();
    let mut pose = Isometry3::identity();
    (0..frames + 2)
        .map(|k| {
            let m = kitti::velo_to_cam(&pose.to_homogeneous(), &tr);
            let ramp = ((k as f64 - straight as f64) / 10.0).clamp(0.0, 1.0);
            let yaw = yaw_deg_s * ramp;
            let step = Twist {
                omega: Vector3::new(0.0, 0.0, yaw.to_radians() * 0.1),
                v: Vector3::new(speed * 0.1, 0.0, 0.0),
            };
            pose *= se3_exp(&step);
            m
        })
        .collect()
}

/// A drive's sweeps (raw or motion-compensated), with their per-point times and ground truth.
struct Drive {
    sweeps: Vec<Vec<[f32; 4]>>,
    times: Vec<Vec<f32>>,
    stamps: Vec<u64>,
    gt: Vec<Isometry3<f64>>,
}

fn simulate(poses: &[Matrix4<f64>], frames: usize, raw: bool) -> Drive {
    let spec = SimSpec {
        trajectory: TrajectorySource::Cam0 {
            poses: poses.to_vec(),
            tr: kitti::default_tr(),
        },
        frames: Some(frames),
        ..SimSpec::default()
    };
    // Both variants drive the same (smoothed) route: only the distortion differs.
    let spec = SimSpec {
        motion_distortion: raw,
        smooth_trajectory: true,
        ..spec
    };
    let mut sim = Simulator::new(&spec).expect("simulator");
    let mut d = Drive {
        sweeps: Vec::new(),
        times: Vec::new(),
        stamps: Vec::new(),
        gt: Vec::new(),
    };
    for i in 0..sim.len() {
        let mut buf = Vec::with_capacity(sim.max_points());
        sim.sweep_into(i, &mut buf);
        assert_eq!(sim.times().len(), if raw { buf.len() } else { 0 });
        d.times.push(sim.times().to_vec());
        d.sweeps.push(buf);
        d.stamps.push(sim.stamp_ns(i));
        d.gt.push(sim.pose_velo(i));
    }
    d
}

fn run(d: &Drive, mode: DeskewMode) -> Vec<PoseEstimate> {
    let mut cfg = Config::default();
    cfg.deskew.mode = mode;
    let mut odo = Odometry::new(&cfg).unwrap();
    (0..d.sweeps.len())
        .map(|i| {
            let s = Sweep::new(i as u64, d.stamps[i], &d.sweeps[i]);
            odo.push(&s.with_times(&d.times[i]))
        })
        .collect()
}

/// Mean translation error (m) of the per-sweep motions against the ground truth.
fn motion_error(est: &[PoseEstimate], gt: &[Isometry3<f64>]) -> f64 {
    let errs: Vec<f64> = (1..est.len())
        .map(|i| {
            let g = gt[i - 1].inverse() * gt[i];
            (g.inverse() * est[i].delta).translation.vector.norm()
        })
        .collect();
    errs.iter().sum::<f64>() / errs.len() as f64
}

/// Motion error of the same drive: compensated sweeps, raw sweeps without deskew, raw
/// sweeps deskewed with their per-point times.
fn three_ways(poses: &[Matrix4<f64>], frames: usize) -> (f64, f64, f64, Vec<PoseEstimate>) {
    let still = simulate(poses, frames, false);
    let raw = simulate(poses, frames, true);
    let e_still = run(&still, DeskewMode::Auto);
    let e_off = run(&raw, DeskewMode::Off);
    let e_on = run(&raw, DeskewMode::Auto);
    for e in e_still.iter().chain(&e_off).chain(&e_on) {
        assert_eq!(e.status, Status::Ok, "sweep {}: {:?}", e.seq, e.status);
    }
    // Compensated sweeps have no per-point time: nothing to deskew.
    assert!(e_still.iter().all(|e| e.health.deskew == Deskewed::No));
    assert!(e_off.iter().all(|e| e.health.deskew == Deskewed::No));
    (
        motion_error(&e_still, &still.gt),
        motion_error(&e_off, &raw.gt),
        motion_error(&e_on, &raw.gt),
        e_on,
    )
}

/// Deskew brings raw sweeps back to the accuracy of compensated ones (within 1.5x of their
/// per-sweep motion error), and without it the error is at least 1.5x as large.
fn assert_deskew_restores(speed: f64, yaw_deg_s: f64, straight: usize, frames: usize) {
    let poses = drive(speed, yaw_deg_s, straight, frames);
    let (still, off, on, est) = three_ways(&poses, frames);
    eprintln!(
        "{speed} m/s, {yaw_deg_s} deg/s: motion error compensated {:.2} mm, raw {:.2} mm, deskewed {:.2} mm",
        still * 1e3,
        off * 1e3,
        on * 1e3
    );
    assert!(on <= 1.5 * still, "deskewed {on} vs compensated {still}");
    assert!(off >= 1.5 * on, "without deskew {off} vs deskewed {on}");
    // Every sweep after the first is deskewed (the first once its motion is measured).
    assert!(est[1..].iter().all(|e| e.health.deskew != Deskewed::No));
}

#[test]
fn deskew_restores_raw_sweeps_at_10_20_and_30_mps() {
    for speed in [10.0, 20.0, 30.0] {
        assert_deskew_restores(speed, 2.0, 0, 25);
    }
}

#[test]
fn deskew_restores_raw_sweeps_through_a_30_deg_per_s_turn() {
    // 0.3 s straight, the yaw rate ramped up over 1 s, then 30 deg/s at 10 m/s (a 19 m
    // radius) for 1.7 s.
    assert_deskew_restores(10.0, 30.0, 3, 30);
}

#[test]
fn standing_still_timed_sweeps_are_untouched() {
    // A sensor at rest: per-point times change nothing, pose for pose.
    let poses = drive(0.0, 0.0, 0, 8);
    let raw = simulate(&poses, 8, true);
    let timed = run(&raw, DeskewMode::Auto);
    let off = run(&raw, DeskewMode::Off);
    for (a, b) in timed.iter().zip(&off) {
        assert_eq!(a.pose, b.pose, "sweep {}", a.seq);
    }
}

/// Real KITTI raw sweeps (`../shared/data/kitti-raw-22`, ~8 m/s, not motion-compensated):
/// deskew by azimuth lowers the scan-to-map ICP residual, and the trajectory stays within 1 %
/// of the path length of the ICP reference (not ground truth: computed without deskew).
#[test]
fn azimuth_deskew_of_real_kitti_raw_sweeps() {
    let Some(shared) = common::shared_data() else {
        return;
    };
    let root = shared.join("kitti-raw-22");
    let reference = kitti::read_poses(&root.join("poses_icp_reference/00.txt")).unwrap();
    let replay = |mode| {
        let mut cfg = Config::default();
        cfg.deskew.mode = mode;
        let mut odo = Odometry::new(&cfg).unwrap();
        let mut src = KittiSource::open(&root, "00", Window::default()).unwrap();
        let mut buf = vec![[0.0f32; 4]; cfg.capacity.max_points];
        pipeline::run(&mut odo, &mut src, &mut buf, &mut |_, _, _| Ok(())).unwrap()
    };
    let residual = |r: &pipeline::Run| {
        let e = &r.estimates[1..];
        e.iter().map(|e| e.health.icp_residual as f64).sum::<f64>() / e.len() as f64
    };
    let (off, on) = (replay(DeskewMode::Off), replay(DeskewMode::Azimuth));
    let (r_off, r_on) = (residual(&off), residual(&on));
    eprintln!("kitti-raw-22 ICP residual: off {r_off:.4} m, azimuth {r_on:.4} m");
    assert!(r_on < r_off, "azimuth {r_on} vs off {r_off}");
    assert!(
        on.estimates[1..]
            .iter()
            .all(|e| e.health.deskew != Deskewed::No)
    );
    let pos = |m: &Matrix4<f64>| Vector3::new(m[(0, 3)], m[(1, 3)], m[(2, 3)]);
    let length: f64 = reference
        .windows(2)
        .map(|w| (pos(&w[1]) - pos(&w[0])).norm())
        .sum();
    let worst = on
        .est_cam()
        .iter()
        .zip(&reference)
        .map(|(e, g)| (pos(e) - pos(g)).norm())
        .fold(0.0, f64::max);
    eprintln!(
        "kitti-raw-22 azimuth deskew: {worst:.3} m from the ICP reference over {length:.1} m"
    );
    assert!(worst < 0.01 * length, "{worst} m over {length} m");
}

/// Raw sweeps stored as KITTI `.bin` (no per-point time; `simulate --motion-distortion`
/// writes them): `--deskew azimuth` recovers the accuracy that `auto` (= off for untimed
/// sweeps) loses.
#[test]
fn raw_bin_sweeps_replay_with_azimuth_deskew() {
    let poses = drive(15.0, 10.0, 0, 30);
    let spec = SimSpec {
        trajectory: TrajectorySource::Cam0 {
            poses,
            tr: kitti::default_tr(),
        },
        frames: Some(30),
        ..SimSpec::default()
    }
    .raw(true);
    let dir = tempfile::tempdir().unwrap();
    let mut sim = Simulator::new(&spec).unwrap();
    houghlo::sim::write_sequence(&mut sim, dir.path(), "00", |_, _| {}).unwrap();
    let replay = |mode| {
        let mut cfg = Config::default();
        cfg.deskew.mode = mode;
        let mut odo = Odometry::new(&cfg).unwrap();
        let mut src = KittiSource::open(dir.path(), "00", Window::default()).unwrap();
        let mut buf = vec![[0.0f32; 4]; cfg.capacity.max_points];
        let run = pipeline::run(&mut odo, &mut src, &mut buf, &mut |_, _, _| Ok(())).unwrap();
        let gt: Vec<Isometry3<f64>> = (0..sim.len()).map(|i| sim.pose_velo(i)).collect();
        (motion_error(&run.estimates, &gt), run.estimates)
    };
    let (auto, e_auto) = replay(DeskewMode::Auto);
    let (azimuth, e_az) = replay(DeskewMode::Azimuth);
    eprintln!(
        "raw .bin at 15 m/s: motion error auto {:.2} mm, azimuth {:.2} mm",
        auto * 1e3,
        azimuth * 1e3
    );
    assert!(e_auto.iter().all(|e| e.health.deskew == Deskewed::No));
    assert!(e_az[1..].iter().all(|e| e.health.deskew != Deskewed::No));
    assert!(azimuth * 1.5 <= auto, "azimuth {azimuth} vs auto {auto}");
}
