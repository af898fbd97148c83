//! KITTI I/O: .bin sweeps, poses, calib, times, the Dataset type and frame conversions.
//! Every bad input must give an error that names the file (and the line where there is one).

use crate::common;

use std::path::Path;

use houghlo::Error;
use houghlo::kitti::{self, Dataset};
use nalgebra::{Isometry3, Matrix4, Translation3, UnitQuaternion, Vector3};

fn iso(t: [f64; 3], rotvec: [f64; 3]) -> Matrix4<f64> {
    Isometry3::from_parts(
        Translation3::new(t[0], t[1], t[2]),
        UnitQuaternion::from_scaled_axis(Vector3::from(rotvec)),
    )
    .to_homogeneous()
}

fn format_err(r: houghlo::Result<impl std::fmt::Debug>) -> (String, Option<usize>, String) {
    match r {
        Err(e @ Error::Format { .. }) => {
            let text = e.to_string();
            let Error::Format { path, line, .. } = e else {
                unreachable!()
            };
            (path.display().to_string(), line, text)
        }
        other => panic!("expected a format error, got {other:?}"),
    }
}

#[test]
fn bin_size_not_a_multiple_of_16_is_an_error_naming_the_file() {
    let dir = tempfile::tempdir().unwrap();
    let p = dir.path().join("000000.bin");
    std::fs::write(&p, [0u8; 16 * 3 + 5]).unwrap();
    let (path, line, text) = format_err(kitti::read_bin(&p));
    assert_eq!(path, p.display().to_string());
    assert_eq!(line, None);
    assert!(text.contains("000000.bin") && text.contains("53"), "{text}");
    let mut buf = vec![[0.0f32; 4]; 8];
    format_err(kitti::read_bin_into(&p, &mut buf));
}

#[test]
fn missing_bin_is_an_io_error_naming_the_file() {
    let p = Path::new("/nonexistent/velodyne/000042.bin");
    match kitti::read_bin(p) {
        Err(e @ Error::Io { .. }) => assert!(e.to_string().contains("000042.bin"), "{e}"),
        other => panic!("expected an io error, got {other:?}"),
    }
}

#[test]
fn non_finite_points_are_dropped_and_counted() {
    let dir = tempfile::tempdir().unwrap();
    let p = dir.path().join("pts.bin");
    let pts = [
        [1.0, 2.0, 3.0, 0.5],
        [f32::NAN, 0.0, 0.0, 0.1],
        [4.0, 5.0, 6.0, 0.25],
        [0.0, f32::INFINITY, 0.0, 0.0],
        [0.0, 0.0, f32::NEG_INFINITY, 0.0],
        [7.0, 8.0, 9.0, 1.0],
    ];
    kitti::write_bin(&p, &pts).unwrap();
    assert_eq!(std::fs::metadata(&p).unwrap().len(), 6 * 16);
    let (read, stats) = kitti::read_bin(&p).unwrap();
    assert_eq!(stats.kept, 3);
    assert_eq!(stats.non_finite, 3);
    assert_eq!(stats.truncated, 0);
    assert_eq!(
        read,
        vec![pts[0], pts[2], pts[5]],
        "finite points kept in order"
    );

    // Into a smaller buffer: the tail is counted as truncated, not read.
    let mut buf = vec![[0.0f32; 4]; 4];
    let stats = kitti::read_bin_into(&p, &mut buf).unwrap();
    assert_eq!((stats.kept, stats.non_finite, stats.truncated), (2, 2, 2));
    assert_eq!(&buf[..2], &[pts[0], pts[2]]);
}

#[test]
fn bin_records_are_little_endian_f32() {
    let dir = tempfile::tempdir().unwrap();
    let p = dir.path().join("le.bin");
    let mut bytes = Vec::new();
    for v in [1.5f32, -2.25, 1e3, 0.75] {
        bytes.extend_from_slice(&v.to_le_bytes());
    }
    std::fs::write(&p, &bytes).unwrap();
    assert_eq!(kitti::bin_len(&p).unwrap(), 1);
    let (pts, _) = kitti::read_bin(&p).unwrap();
    assert_eq!(pts, vec![[1.5, -2.25, 1e3, 0.75]]);
}

fn poses_file(dir: &Path, text: &str) -> std::path::PathBuf {
    let p = dir.join("poses.txt");
    std::fs::write(&p, text).unwrap();
    p
}

const GOOD: &str = "1 0 0 0 0 1 0 0 0 0 1 0";

#[test]
fn bad_pose_lines_name_file_and_line() {
    let dir = tempfile::tempdir().unwrap();
    let cases = [
        (
            format!("{GOOD}\n{GOOD}\n1 0 0 0 0 1 0 0 0 0 1\n"),
            3,
            "expected 12",
        ),
        (
            format!("{GOOD}\n1 0 0 0 0 1 0 0 0 0 1 0 7\n"),
            2,
            "found 13",
        ),
        (
            format!("{GOOD}\n1 0 0 x 0 1 0 0 0 0 1 0\n"),
            2,
            "`x` is not a number",
        ),
        (
            format!("1 0 0 nan 0 1 0 0 0 0 1 0\n{GOOD}\n"),
            1,
            "non-finite",
        ),
        (format!("{GOOD}\n\n{GOOD}\n"), 2, "empty line"),
    ];
    for (text, want_line, want_msg) in cases {
        let p = poses_file(dir.path(), &text);
        let (path, line, msg) = format_err(kitti::read_poses(&p));
        assert_eq!(path, p.display().to_string());
        assert_eq!(line, Some(want_line), "{msg}");
        assert!(msg.contains(&format!("poses.txt:{want_line}")), "{msg}");
        assert!(msg.contains(want_msg), "`{msg}` should say `{want_msg}`");
    }
    // Trailing blank lines are fine.
    let p = poses_file(dir.path(), &format!("{GOOD}\n{GOOD}\n\n\n"));
    assert_eq!(kitti::read_poses(&p).unwrap().len(), 2);
}

#[test]
fn poses_round_trip_exactly() {
    let dir = tempfile::tempdir().unwrap();
    let p = dir.path().join("rt.txt");
    let mut poses: Vec<Matrix4<f64>> = (0..50)
        .map(|i| {
            let k = i as f64;
            iso(
                [k * 1_234.567_891_234, -k / 3.0, 1e-300 * k],
                [0.1 * k.sin(), 0.7, -k.cos()],
            )
        })
        .collect();
    poses[0][(0, 3)] = -0.0;
    poses[4][(2, 3)] = f64::MIN_POSITIVE;
    poses[5][(1, 3)] = 9.876_543_210_123_457e6;
    kitti::write_poses(&p, &poses).unwrap();
    let back = kitti::read_poses(&p).unwrap();
    assert_eq!(back.len(), poses.len());
    for (a, b) in poses.iter().zip(&back) {
        for (x, y) in a.iter().zip(b.iter()) {
            assert_eq!(x.to_bits(), y.to_bits(), "{x} read back as {y}");
        }
    }
    // One line per pose, 12 numbers each.
    let text = std::fs::read_to_string(&p).unwrap();
    assert_eq!(text.lines().count(), 50);
    assert!(text.lines().all(|l| l.split_whitespace().count() == 12));
}

#[test]
fn calib_without_tr_is_an_error_naming_the_file() {
    let dir = tempfile::tempdir().unwrap();
    let p = dir.path().join("calib.txt");
    std::fs::write(
        &p,
        "P0: 1 0 0 0 0 1 0 0 0 0 1 0\nP1: 1 0 0 0 0 1 0 0 0 0 1 0\n",
    )
    .unwrap();
    let (path, _, msg) = format_err(kitti::read_calib_tr(&p));
    assert_eq!(path, p.display().to_string());
    assert!(msg.contains("Tr"), "{msg}");
    // A Tr line with the wrong count names the line.
    std::fs::write(&p, "P0: 1 0 0 0 0 1 0 0 0 0 1 0\nTr: 1 2 3\n").unwrap();
    let (_, line, _) = format_err(kitti::read_calib_tr(&p));
    assert_eq!(line, Some(2));
}

#[test]
fn calib_and_times_of_the_shared_data() {
    let Some(data) = common::shared_data() else {
        return;
    };
    let dir = data.join("kitti-trajectories");
    let tr = kitti::read_calib_tr(&dir.join("calib_00-02.txt")).unwrap();
    assert_eq!(
        tr,
        kitti::default_tr(),
        "default_tr is the 00-02 calibration"
    );
    let times = kitti::read_times(&dir.join("times_00.txt")).unwrap();
    assert_eq!(times.len(), 4541, "one stamp per pose of sequence 00");
    assert!(times.windows(2).all(|w| w[1] > w[0]));
    let rate = (times.len() - 1) as f64 / (times.last().unwrap() - times[0]);
    assert!((rate - 10.0).abs() < 0.5, "about 10 Hz: {rate}");
}

#[test]
fn times_round_trip_and_bad_line() {
    let dir = tempfile::tempdir().unwrap();
    let p = dir.path().join("times.txt");
    let t: Vec<f64> = (0..20).map(|i| i as f64 * 0.103_735_9).collect();
    kitti::write_times(&p, &t).unwrap();
    let back = kitti::read_times(&p).unwrap();
    assert_eq!(back.len(), 20);
    // times.txt keeps microsecond-ish precision (7 significant digits as in KITTI).
    assert!(
        t.iter()
            .zip(&back)
            .all(|(a, b)| (a - b).abs() <= 1e-6 * a.abs().max(1.0))
    );
    std::fs::write(&p, "0.0\n0.1\nzero\n").unwrap();
    let (_, line, msg) = format_err(kitti::read_times(&p));
    assert_eq!(line, Some(3), "{msg}");
}

/// `ROOT/sequences/07/{velodyne/*.bin, calib.txt, times.txt}` + `ROOT/poses/07.txt`.
fn make_dataset(root: &Path, frames: usize, with_poses: bool) -> Vec<Matrix4<f64>> {
    let seq = root.join("sequences/07");
    std::fs::create_dir_all(seq.join("velodyne")).unwrap();
    for i in 0..frames {
        let pts = [[i as f32, 0.0, 0.0, 0.5]];
        kitti::write_bin(&seq.join(format!("velodyne/{i:06}.bin")), &pts).unwrap();
    }
    // A file that is not a sweep must be ignored.
    std::fs::write(seq.join("velodyne/README"), "not a sweep").unwrap();
    kitti::write_calib(&seq.join("calib.txt"), &kitti::default_tr()).unwrap();
    let times: Vec<f64> = (0..frames).map(|i| 0.5 + i as f64 * 0.1).collect();
    kitti::write_times(&seq.join("times.txt"), &times).unwrap();
    let poses: Vec<_> = (0..frames)
        .map(|i| iso([0.1 * i as f64, 0.0, i as f64], [0.0, 0.02 * i as f64, 0.0]))
        .collect();
    if with_poses {
        std::fs::create_dir_all(root.join("poses")).unwrap();
        kitti::write_poses(&root.join("poses/07.txt"), &poses).unwrap();
    }
    poses
}

#[test]
fn dataset_open_frames_and_ground_truth() {
    let dir = tempfile::tempdir().unwrap();
    let poses = make_dataset(dir.path(), 12, true);
    let ds = Dataset::open(dir.path(), "07").unwrap();
    assert_eq!(ds.len(), 12);
    assert!(!ds.is_empty());
    assert_eq!(ds.seq, "07");
    assert!(ds.scans.windows(2).all(|w| w[0] < w[1]), "frame order");
    assert!(ds.scans[3].ends_with("000003.bin"));
    let (pts, _) = kitti::read_bin(&ds.scans[5]).unwrap();
    assert_eq!(pts[0][0], 5.0, "scan i is frame i");
    assert_eq!(ds.tr, kitti::default_tr());
    assert_eq!(ds.poses.as_ref().unwrap(), &poses);

    assert_eq!(ds.frame_indices(0, None, 1), (0..12).collect::<Vec<_>>());
    assert_eq!(ds.frame_indices(1, None, 3), vec![1, 4, 7, 10]);
    assert_eq!(ds.frame_indices(2, Some(2), 5), vec![2, 7]);
    assert_eq!(ds.frame_indices(0, Some(100), 4), vec![0, 4, 8]);
    assert!(ds.frame_indices(12, None, 1).is_empty());
    assert_eq!(
        ds.frame_indices(0, Some(3), 0),
        vec![0, 1, 2],
        "step 0 acts as 1"
    );

    // Ground truth of a frame selection is re-based on its first frame.
    let idx = ds.frame_indices(2, None, 3);
    let gt = ds.gt_for(&idx).unwrap();
    assert_eq!(gt.len(), idx.len());
    assert!((gt[0] - Matrix4::identity()).abs().max() < 1e-12);
    let rel = poses[2].try_inverse().unwrap() * poses[5];
    assert!((gt[1] - rel).abs().max() < 1e-12);

    assert_eq!(ds.stamp_ns(0), 500_000_000);
    assert_eq!(ds.stamp_ns(3), 800_000_000);
}

#[test]
fn dataset_without_poses_and_with_bad_parts() {
    let dir = tempfile::tempdir().unwrap();
    make_dataset(dir.path(), 4, false);
    let ds = Dataset::open(dir.path(), "07").unwrap();
    assert!(ds.poses.is_none());
    assert!(ds.gt_for(&[0, 1]).is_none());

    // A poses file with a different count is a mismatch naming it.
    std::fs::create_dir_all(dir.path().join("poses")).unwrap();
    let pose_path = dir.path().join("poses/07.txt");
    kitti::write_poses(&pose_path, &[Matrix4::identity(); 3]).unwrap();
    match Dataset::open(dir.path(), "07") {
        Err(Error::Mismatch(msg)) => {
            assert!(
                msg.contains("07.txt") && msg.contains('3') && msg.contains('4'),
                "{msg}"
            )
        }
        other => panic!("expected a mismatch, got {other:?}"),
    }
    std::fs::remove_file(&pose_path).unwrap();

    // No calib: an io error naming calib.txt.
    let calib = dir.path().join("sequences/07/calib.txt");
    std::fs::remove_file(&calib).unwrap();
    let e = Dataset::open(dir.path(), "07").unwrap_err();
    assert!(e.to_string().contains("calib.txt"), "{e}");

    // A sequence that does not exist names its velodyne directory.
    let e = Dataset::open(dir.path(), "99").unwrap_err();
    assert!(e.to_string().contains("99"), "{e}");
}

#[test]
fn cam_velo_conversions() {
    let tr = kitti::default_tr();
    let tr_inv = tr.try_inverse().unwrap();
    // Driving 1 m forward (camera z) and turning left (camera: about -y, y points down).
    let p = iso([0.0, 0.0, 1.0], [0.0, -0.1, 0.0]);
    let t = kitti::cam_to_velo(&p, &tr);
    assert!(
        (t - tr_inv * p * tr).abs().max() < 1e-15,
        "T_velo = Tr^-1 P Tr"
    );
    assert!((kitti::velo_to_cam(&t, &tr) - p).abs().max() < 1e-12);
    // In the Velodyne frame (x forward, y left, z up) that is ~1 m along x and a
    // positive yaw about z; the Tr lever arm (0.27 m) adds a small lateral offset.
    assert!((t[(0, 3)] - 1.0).abs() < 0.02, "{t}");
    assert!(t[(1, 3)].abs() < 0.05 && t[(2, 3)].abs() < 0.02, "{t}");
    let yaw = t[(1, 0)].atan2(t[(0, 0)]);
    assert!((yaw - 0.1).abs() < 2e-3, "yaw {yaw}");
    // Points: a point seen by the Velodyne maps to where the camera pose says it is.
    let x_velo = nalgebra::Vector4::new(5.0, 1.0, -0.5, 1.0);
    let lhs = tr * (t * x_velo);
    let rhs = p * (tr * x_velo);
    assert!((lhs - rhs).norm() < 1e-12);
}

/// A `Tr` that is not rigid (singular, or scaled) is refused when `calib.txt` is read, with
/// the file and line, before any sweep is processed: every pose conversion inverts it.
#[test]
fn non_rigid_calib_tr_is_an_error_naming_file_and_line() {
    let dir = tempfile::tempdir().unwrap();
    let mut scaled = kitti::default_tr();
    for r in 0..3 {
        for c in 0..3 {
            scaled[(r, c)] *= 2.0;
        }
    }
    for (name, tr) in [("singular", Matrix4::zeros()), ("scaled", scaled)] {
        let path = dir.path().join(format!("{name}.txt"));
        kitti::write_calib(&path, &tr).unwrap();
        let (p, line, msg) = format_err(kitti::read_calib_tr(&path));
        assert!(p.ends_with(&format!("{name}.txt")), "{p}");
        assert_eq!(line, Some(2), "{name}");
        assert!(msg.contains("not a rigid transform"), "{msg}");
    }
    let ok = dir.path().join("ok.txt");
    kitti::write_calib(&ok, &kitti::default_tr()).unwrap();
    assert_eq!(kitti::read_calib_tr(&ok).unwrap(), kitti::default_tr());
}

/// A pose whose rotation is not orthonormal (scaled, zero, singular, a reflection), or
/// whose translation is beyond any real trajectory, is refused when the poses file is
/// read, with the file and line: every consumer inverts or chains these poses.
#[test]
fn non_rigid_or_far_poses_name_file_and_line() {
    let dir = tempfile::tempdir().unwrap();
    let cases = [
        ("2 0 0 0 0 2 0 0 0 0 2 0", "not orthonormal"),
        ("0 0 0 0 0 0 0 0 0 0 0 0", "not orthonormal"),
        ("1 0 0 0 0 1 0 0 0 0 0 0", "not orthonormal"),
        ("1 0 0 0 0 1 0 0 0 0 -1 0", "not orthonormal"),
        ("1 0 0 1e300 0 1 0 0 0 0 1 0", "translation"),
        ("1 0 0 0 0 1 0 -2e7 0 0 1 0", "translation"),
    ];
    for (bad, want) in cases {
        let p = poses_file(dir.path(), &format!("{GOOD}\n{GOOD}\n{bad}\n{GOOD}\n"));
        let (path, line, msg) = format_err(kitti::read_poses(&p));
        assert_eq!(path, p.display().to_string());
        assert_eq!(line, Some(3), "{bad}: {msg}");
        assert!(msg.contains("poses.txt:3"), "{msg}");
        assert!(msg.contains(want), "`{msg}` should say `{want}`");
    }
    // KITTI's own rotations are orthonormal only to the rounding of their digits: accepted.
    let p = poses_file(dir.path(), "1.0000001 0 0 5e6 0 0.9999999 0 0 0 0 1 -3\n");
    assert_eq!(kitti::read_poses(&p).unwrap().len(), 1);
}

/// A singular first ground-truth pose used to make `replay` report "no ground truth" (its
/// inverse re-bases the window): it is an error naming the poses file when the dataset is
/// opened.
#[test]
fn singular_first_ground_truth_pose_is_an_error_when_the_dataset_opens() {
    let dir = tempfile::tempdir().unwrap();
    make_dataset(dir.path(), 4, true);
    let pose_path = dir.path().join("poses/07.txt");
    let text = std::fs::read_to_string(&pose_path).unwrap();
    let rest: Vec<&str> = text.lines().skip(1).collect();
    std::fs::write(
        &pose_path,
        format!("0 0 0 0 0 0 0 0 0 0 0 0\n{}\n", rest.join("\n")),
    )
    .unwrap();
    let (path, line, msg) = format_err(Dataset::open(dir.path(), "07"));
    assert!(path.ends_with("07.txt"), "{path}");
    assert_eq!(line, Some(1), "{msg}");
}

/// `times.txt`: negative, non-finite, not strictly increasing (after conversion to ns) or
/// beyond what a u64 of nanoseconds holds are errors naming the file and line.
#[test]
fn bad_times_name_file_and_line() {
    let dir = tempfile::tempdir().unwrap();
    let p = dir.path().join("times.txt");
    let cases = [
        ("0.0\n0.1\n-0.2\n", 3, "negative"),
        ("-1.0\n0.1\n", 1, "negative"),
        ("0.0\n0.1\ninf\n", 3, "non-finite"),
        ("0.0\nNaN\n", 2, "non-finite"),
        ("0.0\n0.2\n0.1\n", 3, "not after"),
        ("0.0\n0.1\n0.1\n", 3, "not after"),
        ("0.0\n0.1\n0.1000000000001\n", 3, "not after"),
        ("0.0\n1e11\n", 2, "too large"),
        ("0.0\n1.8446744073709552e10\n", 2, "too large"),
    ];
    for (text, want_line, want) in cases {
        std::fs::write(&p, text).unwrap();
        let (path, line, msg) = format_err(kitti::read_times(&p));
        assert_eq!(path, p.display().to_string());
        assert_eq!(line, Some(want_line), "{text:?}: {msg}");
        assert!(msg.contains(&format!("times.txt:{want_line}")), "{msg}");
        assert!(msg.contains(want), "`{msg}` should say `{want}`");
    }
    // Centuries of nanoseconds still fit.
    std::fs::write(&p, "0\n1e10\n").unwrap();
    assert_eq!(kitti::read_times(&p).unwrap(), vec![0.0, 1e10]);
}

/// A `times.txt` must have one stamp per sweep of the sequence: fewer would leave the last
/// sweeps on a made-up fallback clock, more means the stamps belong to other sweeps (a
/// different sequence, or sweeps missing from `velodyne/`). Either is an error naming the file
/// and both counts, checked on the whole sequence whatever window is selected.
#[test]
fn times_with_another_count_than_the_sweeps_is_an_error_naming_both_counts() {
    let dir = tempfile::tempdir().unwrap();
    make_dataset(dir.path(), 5, false);
    let times = dir.path().join("sequences/07/times.txt");
    for stamps in [3, 6] {
        let t: Vec<f64> = (0..stamps).map(|i| i as f64 * 0.1).collect();
        kitti::write_times(&times, &t).unwrap();
        let msg = match Dataset::open(dir.path(), "07") {
            Err(e @ Error::Mismatch(_)) => e.to_string(),
            other => panic!("{stamps} stamps: expected a mismatch, got {other:?}"),
        };
        assert!(
            msg.contains(&times.display().to_string())
                && msg.contains(&format!("{stamps} timestamps for 5 sweeps")),
            "{msg}"
        );
        let window = houghlo::source::Window {
            start: 0,
            frames: Some(2),
            step: 1,
        };
        let e = houghlo::source::KittiSource::open(dir.path(), "07", window)
            .err()
            .unwrap();
        assert_eq!(e.to_string(), msg, "a window does not hide it");
    }
    kitti::write_times(&times, &[0.0, 0.1, 0.2, 0.3, 0.4]).unwrap();
    let ds = Dataset::open(dir.path(), "07").unwrap();
    assert_eq!(ds.stamp_ns(4), 400_000_000);
}

/// A calib.txt with two `Tr:` lines is ambiguous (which one calibrates the sensor?): an
/// error naming the file and both lines, not the first taken silently.
#[test]
fn a_second_tr_line_is_an_error_naming_both_lines() {
    let dir = tempfile::tempdir().unwrap();
    let p = dir.path().join("calib.txt");
    std::fs::write(
        &p,
        format!("P0: {GOOD}\nTr: {GOOD}\nP1: {GOOD}\nTr: {GOOD}\n"),
    )
    .unwrap();
    let (path, line, msg) = format_err(kitti::read_calib_tr(&p));
    assert_eq!(path, p.display().to_string());
    assert_eq!(line, Some(4), "{msg}");
    assert!(
        msg.contains("calib.txt:4") && msg.contains("line 2"),
        "{msg}"
    );
}

/// An io error states its reason once (it used to be repeated by the error chain).
#[test]
fn io_error_reason_is_not_repeated() {
    let dir = tempfile::tempdir().unwrap();
    let e = kitti::read_poses(&dir.path().join("missing.txt")).unwrap_err();
    // As anyhow's `{:#}` prints it: the message, then each source.
    let mut chain = e.to_string();
    let mut source = std::error::Error::source(&e);
    while let Some(s) = source {
        chain.push_str(&format!(": {s}"));
        source = s.source();
    }
    assert!(chain.contains(&dir.path().display().to_string()), "{chain}");
    assert_eq!(chain.matches("os error").count(), 1, "{chain}");
}

/// Window and threshold flags that would select nothing or compare false with everything
/// are refused by the parser, naming the flag and the reason.
#[cfg(feature = "cli")]
#[test]
fn zero_frames_and_non_finite_distances_are_refused_by_name() {
    for (args, flag, why) in [
        (
            &["demo", "--frames", "0"][..],
            "--frames",
            "must be at least 1",
        ),
        (
            &[
                "replay", "--kitti", "k", "--seq", "00", "--out", "o", "--frames", "0",
            ][..],
            "--frames",
            "must be at least 1",
        ),
        (
            &["simulate", "--out", "o", "--step", "0"][..],
            "--step",
            "0 is not in 1..",
        ),
        (
            &["recall", "--trajectories", "t", "--min-dist", "nan"][..],
            "--min-dist",
            "must be a finite number",
        ),
        (
            &["recall", "--trajectories", "t", "--min-dist", "inf"][..],
            "--min-dist",
            "must be a finite number",
        ),
    ] {
        let err = crate::common::failed(&crate::common::houghlo(args));
        assert!(err.contains(flag) && err.contains(why), "{args:?}: {err}");
    }
}

#[cfg(feature = "cli")]
#[test]
fn sequence_names_cannot_leave_their_directories() {
    let tmp = tempfile::tempdir().unwrap();
    let out = tmp.path().join("out");
    let out_s = out.to_str().unwrap();
    let root = tmp.path().join("k");
    let root_s = root.to_str().unwrap();
    for args in [
        &[
            "replay", "--kitti", root_s, "--seq", "../../x", "--out", out_s,
        ][..],
        &[
            "simulate", "--out", root_s, "--seq", "../x", "--frames", "2",
        ][..],
    ] {
        let err = crate::common::failed(&crate::common::houghlo(args));
        assert!(err.contains("sequence `../"), "{args:?}: {err}");
        assert!(err.contains("is not a plain name"), "{args:?}: {err}");
    }
    // Nothing was written anywhere.
    assert_eq!(std::fs::read_dir(tmp.path()).unwrap().count(), 0);
}

/// A text file saved by an editor that writes a UTF-8 byte order mark (U+FEFF) first reads
/// as if it had none: times, calib, poses and the config (the mark is invisible, so an
/// error quoting it would show a line that looks right).
#[test]
fn a_leading_byte_order_mark_is_ignored_by_every_text_reader() {
    let dir = tempfile::tempdir().unwrap();
    let bom = "\u{feff}";
    let times = dir.path().join("times.txt");
    std::fs::write(&times, format!("{bom}0.0\n0.1\n")).unwrap();
    assert_eq!(kitti::read_times(&times).unwrap(), vec![0.0, 0.1]);
    let calib = dir.path().join("calib.txt");
    std::fs::write(&calib, format!("{bom}Tr: {GOOD}\n")).unwrap();
    assert_eq!(kitti::read_calib_tr(&calib).unwrap(), Matrix4::identity());
    let poses = poses_file(dir.path(), &format!("{bom}{GOOD}\n{GOOD}\n"));
    assert_eq!(kitti::read_poses(&poses).unwrap().len(), 2);
    let cfg = dir.path().join("c.toml");
    std::fs::write(&cfg, format!("{bom}threads = 1\n")).unwrap();
    assert_eq!(houghlo::Config::from_file(&cfg).unwrap().threads, 1);
    // Only a leading mark: one inside the file is still an error naming its line.
    std::fs::write(&times, format!("0.0\n{bom}0.1\n")).unwrap();
    let (_, line, _) = format_err(kitti::read_times(&times));
    assert_eq!(line, Some(2));
}

/// A sequence whose velodyne files are named `names` (one point each), with calib.
fn velodyne_named(root: &Path, names: &[&str]) {
    let seq = root.join("sequences/00");
    std::fs::create_dir_all(seq.join("velodyne")).unwrap();
    for (i, n) in names.iter().enumerate() {
        kitti::write_bin(&seq.join("velodyne").join(n), &[[i as f32, 0.0, 0.0, 0.0]]).unwrap();
    }
    kitti::write_calib(&seq.join("calib.txt"), &kitti::default_tr()).unwrap();
}

#[test]
fn velodyne_files_are_ordered_by_their_numbers_not_their_text() {
    let dir = tempfile::tempdir().unwrap();
    velodyne_named(dir.path(), &["10.bin", "9.bin", "100.bin"]);
    let ds = Dataset::open(dir.path(), "00").unwrap();
    let names: Vec<String> = ds
        .scans
        .iter()
        .map(|p| p.file_name().unwrap().to_string_lossy().into_owned())
        .collect();
    assert_eq!(names, ["9.bin", "10.bin", "100.bin"]);
}

#[test]
fn velodyne_names_of_ambiguous_order_are_refused_naming_both() {
    for (case, names, want) in [
        ("a", &["1.bin", "01.bin"][..], "same number in its name as"),
        (
            "b",
            &["x_1.bin", "y_2.bin"][..],
            "in more than the numbers of its name",
        ),
        (
            "c",
            &["000000.bin", "scan.bin"][..],
            "no number in the file name",
        ),
    ] {
        let dir = tempfile::tempdir().unwrap();
        velodyne_named(dir.path(), names);
        let e = Dataset::open(dir.path(), "00").unwrap_err().to_string();
        assert!(e.contains(want), "{case}: {e}");
        // Both files named where two clash; the one without a number where it lacks one.
        let named = names.iter().filter(|n| e.contains(*n)).count();
        let want_named = if case == "c" { 1 } else { 2 };
        assert!(named >= want_named, "{case}: {e}");
    }
}
