//! One stamp rule for every source: sweep stamps strictly increase and two consecutive
//! ones are at most `input.max_gap` apart (K times it across a `--step K` window). A
//! recording that breaks it is refused before any work, naming the file and line (KITTI
//! `times.txt`, PCD `--times`) or the message (MCAP); the tracker's side is unit-tested
//! in `ipc::tracker`.
#![cfg(feature = "cli")]

use std::path::Path;

use houghlo::rosbag::{McapOptions, McapSource, SweepWriter};
use houghlo::source::{KittiSource, PcdOptions, PcdSource, SweepSource, Window, check_stamps};
use houghlo::{RawPoint, kitti, pcd};
use nalgebra::Isometry3;

use crate::common::{failed, houghlo, ok};

/// A few points, different per sweep, enough for a bag or a `.bin`.
fn points(k: usize) -> Vec<RawPoint> {
    (0..64)
        .map(|i| {
            [
                5.0 + i as f32 * 0.1 + k as f32 * 0.01,
                (i % 8) as f32,
                0.5,
                0.1,
            ]
        })
        .collect()
}

/// A bag of sweeps stamped (and logged) at `stamps` (s), in that order.
fn bag(path: &Path, stamps: &[f64]) {
    let mut w = SweepWriter::create(path, "lidar").unwrap();
    for (k, &s) in stamps.iter().enumerate() {
        let ns = (s * 1e9).round() as u64;
        w.push(ns, &points(k), None, &Isometry3::identity())
            .unwrap();
    }
    w.finish().unwrap();
}

/// A KITTI sequence 00 with `times` (s) as its times.txt.
fn kitti_seq(root: &Path, times: &[f64]) {
    let seq = root.join("sequences/00");
    std::fs::create_dir_all(seq.join("velodyne")).unwrap();
    for k in 0..times.len() {
        kitti::write_bin(&seq.join(format!("velodyne/{k:06}.bin")), &points(k)).unwrap();
    }
    kitti::write_calib(&seq.join("calib.txt"), &kitti::default_tr()).unwrap();
    kitti::write_times(&seq.join("times.txt"), times).unwrap();
}

fn mcap_check(path: &Path, max_gap: f64) -> houghlo::Result<()> {
    let src = McapSource::open(path, &McapOptions::default())?;
    check_stamps(&src, max_gap)
}

#[test]
fn mcap_stamps_that_go_back_repeat_or_jump_are_refused_naming_the_message() {
    let dir = tempfile::tempdir().unwrap();
    let good = dir.path().join("good.mcap");
    bag(&good, &[0.0, 0.1, 0.2, 0.3]);
    mcap_check(&good, 1.0).unwrap();
    for (name, stamps, msg, want) in [
        (
            "back",
            &[0.0, 0.1, 0.3, 0.2, 0.4][..],
            "message 3",
            "is before the previous message's",
        ),
        (
            "repeat",
            &[0.0, 0.1, 0.1, 0.2][..],
            "message 2",
            "not after",
        ),
        (
            "jump",
            &[0.0, 0.1, 5.1, 5.2][..],
            "message 2",
            "input.max_gap = 1 s",
        ),
    ] {
        let p = dir.path().join(format!("{name}.mcap"));
        bag(&p, stamps);
        let e = mcap_check(&p, 1.0).unwrap_err().to_string();
        assert!(
            e.contains(&p.display().to_string()) && e.contains(msg) && e.contains(want),
            "{name}: {e}"
        );
    }
    // The gap is the config's to allow.
    mcap_check(&dir.path().join("jump.mcap"), 10.0).unwrap();
}

#[test]
fn replay_refuses_a_bag_whose_stamps_jump_and_a_config_allows_it() {
    let dir = tempfile::tempdir().unwrap();
    let p = dir.path().join("jump.mcap");
    bag(&p, &[0.0, 0.1, 0.2, 12.5, 12.6, 12.7]);
    let out = dir.path().join("out");
    let e = failed(&houghlo(os!["replay", "--mcap", &p, "--out", &out]));
    assert!(
        e.contains("/points message 3") && e.contains("more than input.max_gap = 10 s"),
        "{e}"
    );
    assert!(!out.join("jump.txt").exists(), "refused before any output");
    let cfg = dir.path().join("gap.toml");
    std::fs::write(&cfg, "[input]\nmax_gap = 15.0\n").unwrap();
    ok(&houghlo(os![
        "replay", "--mcap", &p, "--out", &out, "--config", &cfg
    ]));
    assert_eq!(
        std::fs::read_to_string(out.join("jump.txt"))
            .unwrap()
            .lines()
            .count(),
        6
    );
}

#[test]
fn kitti_times_with_a_gap_are_refused_naming_the_line_and_a_step_scales_the_bound() {
    let tmp = tempfile::tempdir().unwrap();
    let root = tmp.path().join("kitti");
    kitti_seq(&root, &[0.0, 0.1, 0.2, 11.7, 11.8]);
    let src = KittiSource::open(&root, "00", Window::default()).unwrap();
    let e = check_stamps(&src, 10.0).unwrap_err().to_string();
    let times = root.join("sequences/00/times.txt");
    assert!(
        e.starts_with(&format!("{}:4: stamp", times.display())) && e.contains("11.500 s after"),
        "{e}"
    );
    // Frames 0, 2, 4 of a --step 2 window: 0.2 s, then 11.6 s over two recorded gaps
    // (bound 20 s), accepted; the recording's own gap is not in the window's way.
    let w = Window {
        step: 2,
        ..Window::default()
    };
    let src = KittiSource::open(&root, "00", w).unwrap();
    check_stamps(&src, 10.0).unwrap();
    // And through the command line, with the default bound.
    let out = tmp.path().join("out");
    let e = failed(&houghlo(os![
        "replay", "--kitti", &root, "--seq", "00", "--out", &out
    ]));
    assert!(e.contains("times.txt:4"), "{e}");
}

/// Dropped frames are not a fault: a recording that keeps every few frames, with gaps of
/// seconds (the real KITTI 00 extract has 1.5 and 2.6 s), replays with the defaults.
#[test]
fn a_recording_with_dropped_frames_replays_with_the_default_bound() {
    let tmp = tempfile::tempdir().unwrap();
    let root = tmp.path().join("kitti");
    kitti_seq(&root, &[0.0, 0.2, 1.7, 4.3, 4.6]);
    let out = tmp.path().join("out");
    ok(&houghlo(os![
        "replay", "--kitti", &root, "--seq", "00", "--out", &out
    ]));
    let poses = std::fs::read_to_string(out.join("00.txt")).unwrap();
    assert_eq!(poses.lines().count(), 5);
}

#[test]
fn pcd_times_with_a_gap_are_refused_naming_the_line() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path().join("pcd");
    std::fs::create_dir_all(&d).unwrap();
    for k in 0..4 {
        pcd::write_pcd(&d.join(format!("{k}.pcd")), &points(k), pcd::Format::Binary).unwrap();
    }
    let t = dir.path().join("times.txt");
    kitti::write_times(&t, &[0.0, 0.1, 3.0, 3.1]).unwrap();
    let opts = PcdOptions {
        times: Some(t.clone()),
        ..PcdOptions::default()
    };
    let src = PcdSource::open(&d, &opts, Window::default()).unwrap();
    assert_eq!(src.len(), 4);
    let e = check_stamps(&src, 1.0).unwrap_err().to_string();
    assert!(e.starts_with(&format!("{}:3: stamp", t.display())), "{e}");
}

/// Per-point times farther from the stamp than `input.max_gap` (here nanoseconds written
/// into a seconds field): that sweep is rejected, named, and the run goes on.
#[test]
fn a_sweep_with_per_point_times_in_other_units_is_rejected_and_the_run_goes_on() {
    let dir = tempfile::tempdir().unwrap();
    let p = dir.path().join("units.mcap");
    let mut w = SweepWriter::create(&p, "lidar").unwrap();
    for k in 0..4usize {
        let pts = points(k);
        let times: Vec<f32> = (0..pts.len())
            .map(|i| {
                let s = -0.05 + 0.1 * i as f32 / pts.len() as f32;
                if k == 2 { s * 1e9 } else { s }
            })
            .collect();
        let ns = k as u64 * 100_000_000;
        w.push(ns, &pts, Some(&times), &Isometry3::identity())
            .unwrap();
    }
    w.finish().unwrap();
    let mut src = McapSource::open(&p, &McapOptions::default()).unwrap();
    let cfg = houghlo::Config::default();
    let mut odo = houghlo::Odometry::new(&cfg).unwrap();
    let mut buf = vec![[0.0f32; 4]; cfg.capacity.max_points];
    let mut errors = Vec::new();
    let run = houghlo::pipeline::run(&mut odo, &mut src, &mut buf, &mut |i, _, bad| {
        if bad {
            errors.push(i);
        }
        Ok(())
    })
    .unwrap();
    assert_eq!(run.rejected, [false, false, true, false]);
    assert_eq!(errors, [2]);
    assert_eq!(
        odo.point_time_fault(&[0.0, -0.05, 0.049]),
        None,
        "a sweep's own span is within the bound"
    );
    assert_eq!(odo.point_time_fault(&[0.0, 2.5]), Some(2.5));
}
