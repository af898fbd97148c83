//! Loop closure on simulated drives: a 136 m rounded rectangle driven once round and 40 m
//! on (the start revisited), and a 150 m S-curve that never comes back.
//!
//! The simulated odometry barely drifts along a loop (its error is mostly a tilt from the
//! first sweeps, which a closed loop does not observe), so the drift test bends the
//! odometry's poses by a known drift (3 deg / 100 m of yaw, 1 % of scale) before the back
//! end sees them: the sweeps, candidates and verifications are the real ones, and the
//! closure must take the drift out.
#![cfg(feature = "sim")]

use crate::common;

use houghlo::geometry::Pose;
use houghlo::odometry::Odometry;
use houghlo::sim::{SimSpec, TrajectorySource};
use houghlo::slam::LoopClosure;
use houghlo::source::SimSource;
use houghlo::{Config, kitti, pipeline};
use nalgebra::{Matrix4, Translation3, UnitQuaternion, Vector3};

fn yaw(rad: f64) -> UnitQuaternion<f64> {
    UnitQuaternion::from_axis_angle(&Vector3::z_axis(), rad)
}

/// Sensor poses 1 m apart along a counter-clockwise rectangle of `w` x `h` m with corners
/// of radius 8 m, once round and `extra` m on.
fn rounded_rectangle(w: f64, h: f64, extra: f64) -> Vec<Pose> {
    let r = 8.0;
    let arc = std::f64::consts::FRAC_PI_2 * r;
    let sides = [w - 2.0 * r, h - 2.0 * r, w - 2.0 * r, h - 2.0 * r];
    let perimeter: f64 = sides.iter().sum::<f64>() + 4.0 * arc;
    let at = |s: f64| -> Pose {
        let mut s = s % perimeter;
        let mut p = Pose::identity();
        for side in sides {
            for (len, turn) in [(side, 0.0), (arc, 1.0 / r)] {
                let d = s.min(len);
                // A straight piece, or an arc of curvature 1/r: the exp of a constant twist.
                p *= houghlo::geometry::se3_exp(&houghlo::geometry::Twist {
                    omega: Vector3::new(0.0, 0.0, turn * d),
                    v: Vector3::new(d, 0.0, 0.0),
                });
                s -= d;
                if s <= 0.0 {
                    return p;
                }
            }
        }
        p
    };
    (0..(perimeter + extra) as usize)
        .map(|i| at(i as f64))
        .collect()
}

/// 150 m of road bending left and right (a gentle S), 1 m a sweep: no place twice.
fn s_curve() -> Vec<Pose> {
    let mut p = Pose::identity();
    (0..150)
        .map(|i| {
            let out = p;
            let curvature = 0.02 * (i as f64 / 150.0 * std::f64::consts::TAU).sin();
            p *= Pose::from_parts(Translation3::new(1.0, 0.0, 0.0), yaw(curvature));
            out
        })
        .collect()
}

/// 70 m out along a road, a U-turn of radius 3 m into the other lane (6 m over), and 70
/// m back: the way back sees the way out turned round (KITTI 08's revisits).
fn out_and_back() -> Vec<Pose> {
    let mut p = Pose::identity();
    let mut out = Vec::new();
    let arc = std::f64::consts::PI * 3.0;
    for (len, curvature) in [(70.0, 0.0), (arc, 1.0 / 3.0), (70.0, 0.0)] {
        let steps = len.round() as usize;
        let d = len / steps as f64;
        for _ in 0..steps {
            out.push(p);
            p *= houghlo::geometry::se3_exp(&houghlo::geometry::Twist {
                omega: Vector3::new(0.0, 0.0, curvature * d),
                v: Vector3::new(d, 0.0, 0.0),
            });
        }
    }
    out
}

fn cam0(poses: &[Pose]) -> Vec<Matrix4<f64>> {
    let tr = kitti::default_tr();
    poses
        .iter()
        .map(|p| kitti::velo_to_cam(&p.to_homogeneous(), &tr))
        .collect()
}

fn source(poses: &[Pose]) -> SimSource {
    let spec = SimSpec {
        trajectory: TrajectorySource::Cam0 {
            poses: cam0(poses),
            tr: kitti::default_tr(),
        },
        ..SimSpec::default()
    };
    SimSource::from_spec(&spec).expect("simulator")
}

/// The odometry's error the drift test adds: a yaw (rad) before each measured motion, and
/// a scale of its translation.
struct Drift {
    yaw: f64,
    scale: f64,
}

const NO_DRIFT: Drift = Drift {
    yaw: 0.0,
    scale: 1.0,
};

/// A run of the odometry with the back end after each sweep, fed the odometry's poses
/// bent by `drift`. Returns the ground truth (sensor poses), the poses the back end saw
/// and the back end.
fn drive(poses: &[Pose], cfg: &Config, drift: &Drift) -> (Vec<Pose>, Vec<Pose>, LoopClosure) {
    let mut src = source(poses);
    let mut odo = Odometry::new(cfg).unwrap();
    let mut lc = LoopClosure::new(cfg).unwrap();
    let mut buf = vec![[0.0f32; 4]; cfg.capacity.max_points];
    let mut seen: Vec<Pose> = Vec::new();
    let run = pipeline::run_with(&mut odo, &mut src, &mut buf, &mut |i, e, _, odo| {
        let p = match seen.last() {
            None => e.pose,
            Some(last) => {
                let mut d = e.delta;
                d.translation.vector *= drift.scale;
                last * Pose::from_parts(Translation3::identity(), yaw(drift.yaw)) * d
            }
        };
        seen.push(p);
        lc.observe(i, &p, odo.last_cloud());
        Ok(())
    })
    .unwrap();
    let tr = run.tr;
    let gt = run
        .gt_cam
        .expect("simulated sweeps have ground truth")
        .iter()
        .map(|m| pose(&kitti::cam_to_velo(m, &tr)))
        .collect();
    (gt, seen, lc)
}

fn pose(m: &Matrix4<f64>) -> Pose {
    houghlo::geometry::pose_from_matrix(m).expect("rigid")
}

fn loop_config() -> Config {
    let mut cfg = Config::default();
    cfg.r#loop.enabled = true;
    cfg
}

/// Position error (m) of `est` against `gt`, at the end and RMS over the run.
fn errors(est: &[Pose], gt: &[Pose]) -> (f64, f64) {
    let e: Vec<f64> = est
        .iter()
        .zip(gt)
        .map(|(a, b)| (a.translation.vector - b.translation.vector).norm())
        .collect();
    let rms = (e.iter().map(|x| x * x).sum::<f64>() / e.len() as f64).sqrt();
    (*e.last().unwrap(), rms)
}

/// Every accepted closure against the ground truth: its transform within 0.3 m and
/// 0.5 deg of the true relative pose of its two sweeps.
fn check_closures(lc: &LoopClosure, gt: &[Pose]) {
    for c in lc.closures() {
        let truth = gt[c.to_sweep].inverse() * gt[c.from_sweep];
        let err = truth.inverse() * c.transform;
        let (t, r) = (
            err.translation.vector.norm(),
            err.rotation.angle().to_degrees(),
        );
        assert!(
            t < 0.3 && r < 0.5,
            "false closure {} -> {} (sweeps {} -> {}): {t:.3} m, {r:.3} deg off; {:?}",
            c.from,
            c.to,
            c.from_sweep,
            c.to_sweep,
            c.evidence
        );
    }
}

/// The back end on its own thread (`Background`, waited for when behind, as `replay
/// --loop-closure` runs it) gives what it gives on the odometry's thread: the same
/// closures, transforms and corrected poses, bit for bit, on the drifting loop; the
/// odometry thread only handed keyframes over.
#[test]
fn the_back_end_on_its_own_thread_gives_the_same_closures_and_poses() {
    use houghlo::slam::{Background, Backpressure};
    let poses = rounded_rectangle(50.0, 25.0, 40.0);
    let cfg = loop_config();
    let mut src = source(&poses);
    let mut odo = Odometry::new(&cfg).unwrap();
    let mut here = LoopClosure::new(&cfg).unwrap();
    let mut there = Background::spawn(&cfg, Backpressure::Wait).unwrap();
    let mut buf = vec![[0.0f32; 4]; cfg.capacity.max_points];
    let mut seen: Vec<Pose> = Vec::new();
    let bend = Pose::from_parts(Translation3::identity(), yaw(0.04f64.to_radians()));
    pipeline::run_with(&mut odo, &mut src, &mut buf, &mut |i, e, _, odo| {
        let p = seen.last().map_or(e.pose, |last| last * bend * e.delta);
        seen.push(p);
        here.observe(i, &p, odo.last_cloud());
        there.observe(i, &p, odo.last_cloud());
        Ok(())
    })
    .unwrap();
    let (there, handover) = there.finish().unwrap();
    assert!(!here.closures().is_empty(), "{:?}", here.report());
    let key = |lc: &LoopClosure| {
        lc.closures()
            .iter()
            .map(|c| (c.from, c.to, c.transform.to_homogeneous()))
            .collect::<Vec<_>>()
    };
    assert_eq!(key(&here), key(&there));
    assert_eq!(here.correct_all(&seen), there.correct_all(&seen));
    let (h, t) = (here.report(), there.report());
    assert_eq!(
        (h.keyframes_made, h.candidates, h.accepted),
        (t.keyframes_made, t.candidates, t.accepted)
    );
    assert_eq!(handover.keyframes_sent, t.keyframes_made);
    assert_eq!(
        (handover.keyframes_dropped, handover.sweeps),
        (0, seen.len() as u64)
    );
    assert!(t.handover.is_some() && h.handover.is_none());
}

#[test]
fn a_drifting_loop_is_closed_and_its_drift_removed() {
    let poses = rounded_rectangle(50.0, 25.0, 40.0);
    let drift = Drift {
        yaw: 0.04f64.to_radians(),
        scale: 1.0,
    };
    let (gt, odom, lc) = drive(&poses, &loop_config(), &drift);
    let corrected = lc.correct_all(&odom);
    let report = lc.report();
    eprintln!("{}", serde_json::to_string(&report).unwrap());
    assert!(!lc.closures().is_empty(), "no closure: {report:?}");
    check_closures(&lc, &gt);
    // Each closure is a revisit: the older sweep is from the first lap's start.
    for c in lc.closures() {
        assert!(c.from_sweep >= 120 && c.to_sweep <= 45, "{c:?}");
    }
    for c in lc.closures() {
        let err = (gt[c.to_sweep].inverse() * gt[c.from_sweep]).inverse() * c.transform;
        eprintln!(
            "closure {} -> {}: {:.3} m {:.3} deg off, weight {:.3}",
            c.from_sweep,
            c.to_sweep,
            err.translation.vector.norm(),
            err.rotation.angle().to_degrees(),
            c.weight
        );
    }
    for i in (0..gt.len()).step_by(15) {
        let e = |p: &Pose| (p.translation.vector - gt[i].translation.vector).norm();
        eprintln!(
            "sweep {i}: odometry {:.3} m, corrected {:.3} m",
            e(&odom[i]),
            e(&corrected[i])
        );
    }
    let (end_odom, rms_odom) = errors(&odom, &gt);
    let (end_lc, rms_lc) = errors(&corrected, &gt);
    eprintln!(
        "end error {end_odom:.3} -> {end_lc:.3} m, RMS {rms_odom:.3} -> {rms_lc:.3} m, \
         optimisation {:.1} ms in all",
        report.optimisation_ms
    );
    assert!(end_odom > 2.0, "the drift is measurable: {end_odom}");
    assert!(end_lc * 5.0 < end_odom, "end error {end_odom} -> {end_lc}");
    assert!(rms_lc * 4.0 < rms_odom, "RMS error {rms_odom} -> {rms_lc}");
}

#[test]
fn a_revisit_in_the_opposite_direction_is_closed() {
    let poses = out_and_back();
    let (gt, _, lc) = drive(&poses, &loop_config(), &NO_DRIFT);
    let report = lc.report();
    eprintln!("{report:?}");
    assert!(!lc.closures().is_empty(), "{report:?}");
    check_closures(&lc, &gt);
    for c in lc.closures() {
        let turned = c.transform.rotation.angle().to_degrees();
        assert!(turned > 150.0, "not a reverse revisit: {turned} deg, {c:?}");
    }
}

#[test]
fn a_drive_without_revisits_closes_nothing() {
    let poses = s_curve();
    let (gt, odom, lc) = drive(&poses, &loop_config(), &NO_DRIFT);
    let report = lc.report();
    assert!(lc.closures().is_empty(), "{:?}", lc.closures());
    // The trajectory is the odometry's.
    for (c, o) in lc.correct_all(&odom).iter().zip(&odom) {
        assert!((c.inverse() * o).translation.vector.norm() < 1e-9);
    }
    assert!(report.keyframes >= 50, "{report:?}");
    // A gate as wide as the drive: every older keyframe with a like descriptor is
    // verified, a street of like facades among them; none may be accepted as a closure
    // unless it is the true relative pose.
    let mut wide = loop_config();
    wide.r#loop.gate_base = 1000.0;
    wide.r#loop.max_descriptor_distance = 0.5;
    wide.r#loop.candidates = 1;
    let (_, _, lc) = drive(&poses, &wide, &NO_DRIFT);
    let report = lc.report();
    eprintln!(
        "{report:?} {:?}",
        lc.refused().iter().map(|r| r.reason).collect::<Vec<_>>()
    );
    assert!(report.candidates > 0, "{report:?}");
    check_closures(&lc, &gt);
}

/// `replay --loop-closure`: the files and their contract. The odometry's trajectory
/// (`_odom.txt`) is the one a replay without the flag writes, the closures are revisits,
/// and `--json` reports them.
#[test]
fn replay_loop_closure_writes_the_map_trajectory_the_odometry_and_the_closures() {
    let dir = tempfile::tempdir().unwrap();
    let poses = rounded_rectangle(50.0, 25.0, 40.0);
    let traj = dir.path().join("loop.txt");
    kitti::write_poses(&traj, &cam0(&poses)).unwrap();
    let root = dir.path().join("data");
    common::ok(&common::houghlo(os![
        "simulate",
        "--out",
        root.to_str().unwrap(),
        "--trajectory",
        traj.to_str().unwrap()
    ]));
    let (plain, closed) = (dir.path().join("plain"), dir.path().join("closed"));
    let replay = |out: &std::path::Path, extra: &[&str]| {
        let mut args = vec!["replay", "--kitti", root.to_str().unwrap(), "--seq", "00"];
        args.extend(["--out", out.to_str().unwrap(), "--json"]);
        args.extend(extra);
        let v: serde_json::Value =
            serde_json::from_str(common::ok(&common::houghlo(&args)).trim()).unwrap();
        v
    };
    let v0 = replay(&plain, &[]);
    let v1 = replay(&closed, &["--loop-closure"]);
    assert!(v0.get("loop").is_none() && !plain.join("00_closures.json").exists());
    assert_eq!(
        std::fs::read_to_string(plain.join("00.txt")).unwrap(),
        std::fs::read_to_string(closed.join("00_odom.txt")).unwrap(),
        "the back end does not change the odometry"
    );
    let corrected = kitti::read_poses(&closed.join("00.txt")).unwrap();
    assert_eq!(corrected.len(), poses.len());
    let doc: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(closed.join("00_closures.json")).unwrap())
            .unwrap();
    let closures = doc["closures"].as_array().unwrap();
    assert!(!closures.is_empty(), "{doc}");
    assert_eq!(v1["loop"]["accepted"].as_u64(), Some(closures.len() as u64));
    for c in closures {
        let (a, b) = (
            c["from_sweep"].as_u64().unwrap() as usize,
            c["to_sweep"].as_u64().unwrap() as usize,
        );
        let apart = (poses[a].translation.vector - poses[b].translation.vector).norm();
        assert!(a > b + 80 && apart < 10.0, "not a revisit: {c}");
        assert!(c["evidence"]["icp_inlier_ratio"].as_f64().unwrap() >= 0.6);
        assert_eq!(c["transform"].as_array().unwrap().len(), 16);
    }
    // Little drift to remove here: the corrected trajectory stays as good.
    let (ate0, ate1) = (
        v0["ate_rmse_m"].as_f64().unwrap(),
        v1["ate_rmse_m"].as_f64().unwrap(),
    );
    assert!(ate1 < ate0 + 0.02, "ATE {ate0} -> {ate1}");
    assert_eq!(v1["loop"]["odometry_ate_rmse_m"].as_f64(), Some(ate0));
}
