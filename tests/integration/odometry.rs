//! Streaming odometry on simulated sequences (exact ground truth) and on the real
//! kitti-mini frames.
// Most of these run on simulated sequences.
#![cfg(feature = "sim")]

use crate::common;

use houghlo::odometry::{Odometry, PoseEstimate, Status, motion};
use houghlo::sim::{ScenePreset, SimSpec, Simulator};
use houghlo::source::{KittiSource, Window};
use houghlo::{Config, Sweep, kitti, pipeline};
use nalgebra::{Isometry3, Vector3};

/// Simulated sweeps (pre-rendered) with their ground-truth velodyne poses.
struct Seq {
    sweeps: Vec<Vec<[f32; 4]>>,
    stamps: Vec<u64>,
    gt: Vec<Isometry3<f64>>,
    tr: nalgebra::Matrix4<f64>,
}

fn simulate(preset: ScenePreset, frames: usize, step: usize, start: usize) -> Seq {
    simulate_spec(SimSpec::preset(preset), frames, step, start)
}

fn simulate_spec(mut spec: SimSpec, frames: usize, step: usize, start: usize) -> Seq {
    spec.frames = Some(frames);
    spec.step = step;
    spec.start = start;
    let mut sim = Simulator::new(&spec).expect("simulator");
    let mut seq = Seq {
        sweeps: Vec::new(),
        stamps: Vec::new(),
        gt: Vec::new(),
        tr: sim.tr(),
    };
    for i in 0..sim.len() {
        let mut buf = Vec::with_capacity(sim.max_points());
        sim.sweep_into(i, &mut buf);
        seq.sweeps.push(buf);
        seq.stamps.push(sim.stamp_ns(i));
        seq.gt.push(sim.pose_velo(i));
    }
    seq
}

fn run(cfg: &Config, seq: &Seq, replace: impl Fn(usize) -> bool) -> Vec<PoseEstimate> {
    let mut odo = Odometry::new(cfg).unwrap();
    let empty: [[f32; 4]; 0] = [];
    (0..seq.sweeps.len())
        .map(|i| {
            let points: &[[f32; 4]] = if replace(i) { &empty } else { &seq.sweeps[i] };
            odo.push(&Sweep::new(i as u64, seq.stamps[i], points))
        })
        .collect()
}

/// Path length of the ground truth (m).
pub(crate) fn path_length(gt: &[Isometry3<f64>]) -> f64 {
    gt.windows(2)
        .map(|w| (w[1].translation.vector - w[0].translation.vector).norm())
        .sum()
}

/// Runs `seq` with the default config and checks every estimate is finite: the path length
/// (m), the largest position error (m) and how many sweeps have a status in `lost`.
fn track_drift(seq: &Seq, lost: &[Status]) -> (f64, f64, usize) {
    let est = run(&Config::default(), seq, |_| false);
    assert_finite(&est);
    let n = est.iter().filter(|e| lost.contains(&e.status)).count();
    (path_length(&seq.gt), max_position_error(&est, &seq.gt), n)
}

/// [`track_drift`] of `frames` sweeps simulated along the real KITTI trajectory `seq`
/// (every `step`-th frame from `start`), counting `fallback` and `degenerate` sweeps as
/// lost. `None` when ../shared is absent (the test then skips).
fn kitti_track_drift(
    seq: &str,
    frames: usize,
    step: usize,
    start: usize,
) -> Option<(f64, f64, usize)> {
    let data = common::shared_data()?;
    let spec = SimSpec::kitti(
        data.join(format!("kitti-trajectories/poses/{seq}.txt")),
        None,
    );
    let seq = simulate_spec(spec, frames, step, start);
    Some(track_drift(&seq, &[Status::Fallback, Status::Degenerate]))
}

/// Largest position error over the sequence (m); poses share the origin (T_0 = I).
pub(crate) fn max_position_error(est: &[PoseEstimate], gt: &[Isometry3<f64>]) -> f64 {
    est.iter()
        .zip(gt)
        .map(|(e, g)| (e.pose.translation.vector - g.translation.vector).norm())
        .fold(0.0, f64::max)
}

fn assert_finite(est: &[PoseEstimate]) {
    for e in est {
        assert!(motion::is_finite(&e.pose), "NaN pose at sweep {}", e.seq);
        assert!(motion::is_finite(&e.delta), "NaN delta at sweep {}", e.seq);
    }
}

#[test]
fn poses_chain_deltas_and_convert_to_cam0() {
    let seq = simulate(ScenePreset::Urban, 8, 1, 0);
    let est = run(&Config::default(), &seq, |_| false);
    assert_finite(&est);
    let mut chained = Isometry3::identity();
    for e in &est {
        chained = motion::chain(&chained, &e.delta);
        let d = chained.inverse() * e.pose;
        assert!(d.translation.vector.norm() < 1e-9 && d.rotation.angle() < 1e-9);
    }
    assert_eq!(est[0].pose, Isometry3::identity());
    // cam0 conversion of the estimate matches the ground truth's cam0 convention.
    let last = est.len() - 1;
    let est_cam = kitti::velo_to_cam(&est[last].pose.to_homogeneous(), &seq.tr);
    let gt_cam = kitti::velo_to_cam(&seq.gt[last].to_homogeneous(), &seq.tr);
    let back = kitti::cam_to_velo(&est_cam, &seq.tr);
    assert!((back - est[last].pose.to_homogeneous()).abs().max() < 1e-9);
    assert!((est_cam - gt_cam).fixed_view::<3, 1>(0, 3).norm() < 0.1);
}

#[test]
fn urban_sequence_has_small_drift() {
    let seq = simulate(ScenePreset::Urban, 60, 1, 0);
    let est = run(&Config::default(), &seq, |_| false);
    assert_finite(&est);
    let len = path_length(&seq.gt);
    let err = max_position_error(&est, &seq.gt);
    let ok = est.iter().filter(|e| e.status == Status::Ok).count();
    let weakest = est[1..]
        .iter()
        .map(|e| e.health.degeneracy)
        .fold(1.0, f32::min);
    eprintln!(
        "urban: {len:.1} m, max position error {err:.3} m, {ok}/60 ok, weakest degeneracy {weakest:.3}"
    );
    // ICP odometry reaches ~0.2 % on such scenes (DESIGN.md); 1 % of the path (+5 cm) is
    // a loose bound that a broken chain, frame convention or map update exceeds by far.
    assert!(
        err < 0.01 * len + 0.05,
        "max position error {err} m over {len} m"
    );
    assert!(ok >= 55, "only {ok} of 60 sweeps ok");
}

#[test]
fn dropped_frames_still_track() {
    let seq = simulate(ScenePreset::Urban, 20, 5, 0);
    let (len, err, fallbacks) = track_drift(&seq, &[Status::Fallback]);
    eprintln!("step 5: {len:.1} m, max position error {err:.3} m, {fallbacks} fallback");
    // About 4.7 m between sweeps: ICP from a constant-velocity guess loses track here
    // (before the global vote this run ended 84 m off over 94 m). Tracking means the error
    // stays a small fraction of the path; 3 % allows the one fallback sweep this short run
    // has at the entry of the first 90 deg turn (its last sweep).
    assert!(
        err < 0.03 * len + 0.1,
        "max position error {err} m over {len} m"
    );
    assert!(fallbacks <= 2, "{fallbacks} fallback sweeps");
}

#[test]
fn empty_sweep_is_flagged_and_the_next_recovers() {
    let seq = simulate(ScenePreset::Urban, 24, 1, 0);
    let gap = 12;
    let est = run(&Config::default(), &seq, |i| i == gap);
    assert_finite(&est);
    assert_eq!(est[gap].status, Status::Degenerate);
    assert_eq!(est[gap].health.points, 0);
    assert!(
        matches!(est[gap + 1].status, Status::Ok | Status::Recovered),
        "sweep after the gap: {:?}",
        est[gap + 1].status
    );
    let len = path_length(&seq.gt);
    let err = max_position_error(&est, &seq.gt);
    assert!(
        err < 0.01 * len + 0.05,
        "max position error {err} m over {len} m"
    );
}

#[test]
fn tunnel_is_flagged_and_does_not_diverge() {
    let seq = simulate(ScenePreset::Tunnel, 40, 1, 0);
    let cfg = Config::default();
    let mut odo = Odometry::new(&cfg).unwrap();
    // A tunnel from the first sweep on gives no motion at all to start from: seed the
    // prior with the true first motion, as wheel odometry would.
    let d0 = seq.gt[0].inverse() * seq.gt[1];
    odo.seed_motion(&d0, seq.stamps[0].wrapping_sub(100_000_000));
    let est: Vec<PoseEstimate> = (0..seq.sweeps.len())
        .map(|i| odo.push(&Sweep::new(i as u64, seq.stamps[i], &seq.sweeps[i])))
        .collect();
    assert_finite(&est);
    let flagged = est
        .iter()
        .filter(|e| matches!(e.status, Status::Degenerate | Status::Fallback))
        .count();
    // The prior alone: dead reckoning with the seeded constant velocity.
    let mut dr = Isometry3::identity();
    let mut prior_err: f64 = 0.0;
    for g in &seq.gt {
        prior_err = prior_err.max((dr.translation.vector - g.translation.vector).norm());
        dr = motion::chain(&dr, &d0);
    }
    let err = max_position_error(&est, &seq.gt);
    eprintln!(
        "tunnel: {flagged}/40 flagged, max position error {err:.3} m, prior alone {prior_err:.3} m"
    );
    assert!(flagged >= 10, "only {flagged} of 40 tunnel sweeps flagged");
    // Along the tunnel the estimate coasts on the prior; across it the walls hold it. It
    // must never end up worse than the prior alone.
    assert!(
        err <= prior_err + 0.5,
        "max position error {err} m, prior alone {prior_err} m"
    );
}

#[test]
fn same_input_gives_bit_identical_poses() {
    let seq = simulate(ScenePreset::Urban, 10, 1, 0);
    let a = run(&Config::default(), &seq, |_| false);
    let b = run(&Config::default(), &seq, |_| false);
    for (x, y) in a.iter().zip(&b) {
        assert_eq!(x.pose.to_homogeneous(), y.pose.to_homogeneous());
        assert_eq!(x.status, y.status);
    }
}

/// Real HDL-64E frames 0-2 of KITTI 00 against the ICP references of DESIGN.md.
#[test]
fn kitti_mini_matches_icp_references() {
    let Some(data) = common::shared_data() else {
        return;
    };
    let mut src = KittiSource::open(&data.join("kitti-mini"), "00", Window::default()).unwrap();
    let cfg = Config::default();
    let mut odo = Odometry::new(&cfg).unwrap();
    let mut buf = vec![[0.0f32; 4]; cfg.capacity.max_points];
    let run = pipeline::run(&mut odo, &mut src, &mut buf, &mut |_, _, _| Ok(())).unwrap();
    let deltas: Vec<_> = run.estimates.iter().map(|e| e.delta).collect();
    let refs = [
        ([0.684, 0.002, 0.008], [0.156, -0.073, 0.179]),
        ([0.698, 0.010, -0.000], [-0.046, -0.057, 0.227]),
    ];
    for (k, (t, r)) in refs.iter().enumerate() {
        let want = Isometry3::new(Vector3::from(*t), Vector3::from(*r).map(f64::to_radians));
        let (dt, dr) = motion::difference(&want, &deltas[k + 1]);
        eprintln!(
            "{k}->{}: {:?}, err {:.1} cm {:.3} deg",
            k + 1,
            deltas[k + 1].translation.vector,
            dt * 100.0,
            dr.to_degrees()
        );
        assert!(dt < 0.03, "{k}->{}: {dt} m from the ICP reference", k + 1);
        assert!(
            dr.to_degrees() < 0.1,
            "{k}->{}: {} deg",
            k + 1,
            dr.to_degrees()
        );
    }
}

/// `houghlo replay` on kitti-mini writes the cam0 trajectory, the stats CSV and one JSON
/// object with the eval metrics, latency and status counts.
#[cfg(feature = "cli")]
#[test]
fn replay_writes_poses_stats_and_json() {
    let Some(data) = common::shared_data() else {
        return;
    };
    let out = tempfile::tempdir().unwrap();
    let run = std::process::Command::new(common::houghlo_bin())
        .args(["replay", "--kitti"])
        .arg(data.join("kitti-mini"))
        .args(["--seq", "00", "--json", "--out"])
        .arg(out.path())
        .output()
        .unwrap();
    assert!(
        run.status.success(),
        "{}",
        String::from_utf8_lossy(&run.stderr)
    );
    let v: serde_json::Value = serde_json::from_slice(&run.stdout).expect("one JSON object");
    assert_eq!(v["frames"], 3);
    assert!(v["latency_ms"]["p99"].as_f64().unwrap() > 0.0);
    assert_eq!(
        v["status_counts"]["ok"].as_u64().unwrap()
            + v["status_counts"]["recovered"].as_u64().unwrap(),
        3
    );
    let poses = kitti::read_poses(&out.path().join("00.txt")).unwrap();
    assert_eq!(poses.len(), 3);
    // cam0 convention: the car drives along +z of the camera.
    assert!(poses[2][(2, 3)] > 1.0, "{}", poses[2]);
    let csv = std::fs::read_to_string(out.path().join("00_stats.csv")).unwrap();
    assert_eq!(csv.lines().count(), 4);
    assert!(csv.starts_with("frame,seq,stamp_ns,status"));
    // Every row has the header's columns; the weak direction's are the last four.
    let cols = csv.lines().next().unwrap().split(',').count();
    assert!(csv.lines().all(|l| l.split(',').count() == cols));
    assert!(
        csv.lines()
            .next()
            .unwrap()
            .ends_with(",weak_x,weak_y,weak_z,weak_source")
    );
    // A missing sequence is a clear error naming the path.
    let bad = std::process::Command::new(common::houghlo_bin())
        .args(["replay", "--kitti"])
        .arg(data.join("kitti-mini"))
        .args(["--seq", "42", "--out"])
        .arg(out.path())
        .output()
        .unwrap();
    assert!(!bad.status.success());
    assert!(String::from_utf8_lossy(&bad.stderr).contains("sequences/42"));
}

/// One unreadable sweep (a 3-byte `.bin`) in the middle of a sequence: `replay` logs it,
/// flags its row `rejected`, and writes every pose; an output directory that is a file is
/// refused before any sweep is read. Needs ../shared (skips without it).
#[cfg(feature = "cli")]
#[test]
fn replay_goes_on_past_a_corrupt_sweep_and_checks_its_outputs_first() {
    let Some(data) = common::shared_data() else {
        return;
    };
    let root = tempfile::tempdir().unwrap();
    // The dataset in a directory of its own: outputs never go inside an input directory.
    let kitti = root.path().join("kitti");
    let seq = kitti.join("sequences/00");
    std::fs::create_dir_all(seq.join("velodyne")).unwrap();
    let mini = data.join("kitti-mini/sequences/00");
    for f in ["calib.txt", "times.txt"] {
        std::fs::copy(mini.join(f), seq.join(f)).unwrap();
    }
    for k in 0..3 {
        let name = format!("velodyne/{k:06}.bin");
        std::fs::copy(mini.join(&name), seq.join(&name)).unwrap();
    }
    std::fs::write(seq.join("velodyne/000001.bin"), [1u8, 2, 3]).unwrap();
    let out = root.path().join("out");
    let run = |out: &std::path::Path| {
        std::process::Command::new(common::houghlo_bin())
            .arg("replay")
            .arg("--kitti")
            .arg(&kitti)
            .args(["--seq", "00", "--out"])
            .arg(out)
            .output()
            .unwrap()
    };
    let o = run(&out);
    let stderr = String::from_utf8_lossy(&o.stderr);
    assert!(o.status.success(), "{stderr}");
    assert!(
        stderr.contains("000001.bin") && stderr.contains("rejected"),
        "{stderr}"
    );
    assert_eq!(kitti::read_poses(&out.join("00.txt")).unwrap().len(), 3);
    let csv = std::fs::read_to_string(out.join("00_stats.csv")).unwrap();
    let status: Vec<&str> = csv
        .lines()
        .skip(1)
        .map(|l| l.split(',').nth(3).unwrap())
        .collect();
    assert_eq!(status[1], "rejected", "{csv}");
    assert_ne!(status[0], "rejected");
    assert_ne!(status[2], "rejected");
    // --out naming a file: refused at the start, naming it.
    let file = root.path().join("a-file");
    std::fs::write(&file, b"keep me").unwrap();
    let o = run(&file);
    let stderr = String::from_utf8_lossy(&o.stderr);
    assert!(!o.status.success());
    assert!(
        stderr.contains("a-file") && stderr.contains("is a file"),
        "{stderr}"
    );
    assert_eq!(std::fs::read(&file).unwrap(), b"keep me");
}

/// Every 10th sweep (~9 m apart on the built-in route): the constant-velocity guess is
/// useless at the start and after turns, so tracking rests on the global vote (coarse
/// bins, `hough.global_*`). With the fine bins there the global peak held 1-2 votes and
/// recoveries failed.
#[test]
fn ten_times_dropped_frames_still_track() {
    let seq = simulate(ScenePreset::Urban, 25, 10, 0);
    let (len, err, fallbacks) = track_drift(&seq, &[Status::Fallback]);
    eprintln!("step 10: {len:.1} m, max position error {err:.3} m, {fallbacks} fallback");
    // Measured: 2 cm over 208 m, no fallback; with the fine bins: 6.5 m, 3 fallbacks.
    assert!(
        err < 0.01 * len + 0.1,
        "max position error {err} m over {len} m"
    );
    assert!(fallbacks <= 1, "{fallbacks} fallback sweeps");
}

/// Dropped frames along a real trajectory: KITTI 06 from frame 600, every 5th frame
/// (60 sweeps, ~4 m apart, a long straight and a turn). With the old 1.5 m prior gate the
/// constant-velocity prediction left the gate and the track was lost (17 % devkit drift,
/// 8 degenerate sweeps, aligned ATE 14.6 m); the 3 m / 1 m-per-m gate keeps it (0.64 %
/// devkit, aligned ATE 0.7 m, largest unaligned position error 5.7 m over 349 m, mostly the
/// lever arm of a small heading error). Needs ../shared (the trajectory).
#[test]
fn step_five_along_kitti_06_keeps_track() {
    let Some((len, err, lost)) = kitti_track_drift("06", 60, 5, 600) else {
        return;
    };
    eprintln!("06 step 5: {len:.1} m, max position error {err:.3} m, {lost} fallback/degenerate");
    assert!(err < 0.03 * len, "max position error {err} m over {len} m");
    assert!(lost <= 2, "{lost} fallback/degenerate sweeps");
}

#[test]
fn step_ten_at_highway_speed_along_kitti_01_keeps_track() {
    // Needs ../shared (skips without it). KITTI 01 from frame 150 at every 10th frame: the
    // sweeps are 24-27 m apart. Without the coarse prior vote for long predicted motions
    // and the pairwise rescue of a failed scan-to-map ICP this stretch had a fallback
    // sweep and a 1.0 m error (0.27 %); with them, 0 and 0.08 m.
    let Some((len, err, lost)) = kitti_track_drift("01", 15, 10, 150) else {
        return;
    };
    eprintln!("01 step 10: {len:.1} m, max position error {err:.3} m, {lost} fallback/degenerate");
    assert!(len > 300.0, "the stretch is {len} m");
    assert!(err < 0.001 * len, "max position error {err} m over {len} m");
    assert_eq!(lost, 0, "fallback/degenerate sweeps");
}

/// The default config with `odometry.vote = "on_doubt"`.
fn on_doubt() -> Config {
    let mut cfg = Config::default();
    cfg.odometry.vote = houghlo::config::VoteWhen::OnDoubt;
    cfg
}

/// `seq` without sweep `k`: with `shift_stamps` the later sweeps take the stamps one
/// earlier, so the clock says one interval passed where the sensor moved two (a jolt: the
/// velocity doubles for a sweep, then halves); without, the stamps keep a gap (a sweep
/// dropped on the way).
fn without_sweep(mut seq: Seq, k: usize, shift_stamps: bool) -> Seq {
    seq.sweeps.remove(k);
    seq.gt.remove(k);
    if shift_stamps {
        seq.stamps.pop();
    } else {
        seq.stamps.remove(k);
    }
    seq
}

#[test]
fn on_doubt_tracks_a_steady_drive_with_few_votes() {
    let seq = simulate(ScenePreset::Urban, 60, 1, 0);
    let est = run(&on_doubt(), &seq, |_| false);
    assert_finite(&est);
    let len = path_length(&seq.gt);
    let err = max_position_error(&est, &seq.gt);
    let voted: Vec<usize> = (0..est.len()).filter(|&i| est[i].health.voted).collect();
    let ok = est.iter().filter(|e| e.status == Status::Ok).count();
    eprintln!(
        "on_doubt urban: {len:.1} m, max position error {err:.3} m, {ok}/60 ok, voted {voted:?}"
    );
    // The first motion is measured by the vote (nothing is trusted yet).
    assert!(est[1].health.voted, "sweep 1 was not voted");
    assert!(
        voted.len() <= 12,
        "{} of 60 sweeps voted on a steady drive",
        voted.len()
    );
    // The same bound as the vote on every sweep (`urban_sequence_has_small_drift`).
    assert!(
        err < 0.01 * len + 0.05,
        "max position error {err} m over {len} m"
    );
    assert!(ok >= 55, "only {ok} of 60 sweeps ok");
}

#[test]
fn on_doubt_votes_after_a_jolt_and_keeps_track() {
    let k = 30;
    let seq = without_sweep(simulate(ScenePreset::Urban, 60, 1, 0), k, true);
    for cfg in [Config::default(), on_doubt()] {
        let est = run(&cfg, &seq, |_| false);
        assert_finite(&est);
        let len = path_length(&seq.gt);
        let err = max_position_error(&est, &seq.gt);
        let jolt = (est[k].pose.translation.vector - seq.gt[k].translation.vector).norm();
        eprintln!(
            "jolt ({:?}): {len:.1} m, max position error {err:.3} m, at the jolt {jolt:.3} m, voted there {}",
            cfg.odometry.vote, est[k].health.voted
        );
        assert!(est[k].health.voted, "the jolted sweep was not voted");
        assert!(
            est.iter().all(|e| e.status != Status::Fallback),
            "a fallback sweep"
        );
        assert!(
            err < 0.01 * len + 0.05,
            "max position error {err} m over {len} m"
        );
    }
}

#[test]
fn on_doubt_votes_after_a_dropped_sweep() {
    let k = 30;
    let seq = without_sweep(simulate(ScenePreset::Urban, 60, 1, 0), k, false);
    let est = run(&on_doubt(), &seq, |_| false);
    assert_finite(&est);
    assert!(est[k].health.voted, "the sweep after the gap was not voted");
    let len = path_length(&seq.gt);
    let err = max_position_error(&est, &seq.gt);
    assert!(
        err < 0.01 * len + 0.05,
        "max position error {err} m over {len} m"
    );
    // Every 5th frame, 0.5 s apart: the constant-velocity guess is metres off in the
    // turns, and the vote is asked there (`dropped_frames_still_track`'s bound).
    let seq = simulate(ScenePreset::Urban, 20, 5, 0);
    let est = run(&on_doubt(), &seq, |_| false);
    assert_finite(&est);
    let (len, err) = (path_length(&seq.gt), max_position_error(&est, &seq.gt));
    let fallbacks = est.iter().filter(|e| e.status == Status::Fallback).count();
    eprintln!("on_doubt step 5: {len:.1} m, max position error {err:.3} m, {fallbacks} fallback");
    assert!(
        err < 0.03 * len + 0.1,
        "max position error {err} m over {len} m"
    );
    assert!(fallbacks <= 2, "{fallbacks} fallback sweeps");
}
