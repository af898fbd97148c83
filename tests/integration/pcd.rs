//! PCD sweeps: files of an independent writer (pypcd4), the three DATA kinds decoding to
//! the same points, hand-made edge cases and their errors, the PCD directory source, and
//! `replay --pcd` / `register` / `simulate --format pcd` on the command line.

#[cfg(feature = "cli")]
use crate::common::{self, houghlo, ok};

use std::path::{Path, PathBuf};

use houghlo::pcd::{self, Format};
use houghlo::source::{PcdOptions, PcdSource, SweepSource, Window};
use houghlo::{Error, RawPoint, kitti};
use nalgebra::Matrix4;

const FORMATS: [Format; 3] = [Format::Ascii, Format::Binary, Format::BinaryCompressed];

fn fixture(name: &str) -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
        .join("tests/data/pcd")
        .join(name)
}

/// The error of `r`, which must be a format error naming `path`; its text and line.
fn format_err<T: std::fmt::Debug>(r: houghlo::Result<T>, path: &Path) -> (String, Option<usize>) {
    match r {
        Err(e @ Error::Format { .. }) => {
            let text = e.to_string();
            let Error::Format { path: p, line, .. } = e else {
                unreachable!()
            };
            assert_eq!(p, path, "{text}");
            assert!(!text.contains('\n'), "one line: {text}");
            (text, line)
        }
        other => panic!("expected a format error, got {other:?}"),
    }
}

/// Points of every kind a sweep holds: ordinary, tiny, large, negative zero, a no-return
/// (NaN) point and one at infinity.
fn awkward_points() -> Vec<RawPoint> {
    let mut pts: Vec<RawPoint> = (0..2000)
        .map(|i| {
            let a = i as f32 * 0.01;
            [
                30.0 * a.cos(),
                30.0 * a.sin(),
                -1.73 + 1e-3 * a,
                (i % 97) as f32 / 97.0,
            ]
        })
        .collect();
    pts.push([1e-30, -3.4e38, -0.0, 1.0]);
    pts.push([f32::NAN, 1.0, 2.0, 0.5]);
    pts.push([0.1, f32::INFINITY, 2.0, 0.5]);
    pts.push([0.1 + f32::EPSILON, 1.0 / 3.0, 2.0 / 3.0, 0.0]);
    pts
}

#[test]
fn the_three_data_kinds_decode_to_the_same_points_exactly() {
    let dir = tempfile::tempdir().unwrap();
    let pts = awkward_points();
    let finite: Vec<RawPoint> = pts
        .iter()
        .copied()
        .filter(|p| p[..3].iter().all(|v| v.is_finite()))
        .collect();
    for f in FORMATS {
        let p = dir.path().join(format!("{}.pcd", f.as_str()));
        pcd::write_pcd(&p, &pts, f).unwrap();
        assert_eq!(pcd::pcd_len(&p).unwrap(), pts.len());
        let (read, stats) = pcd::read_pcd(&p).unwrap();
        assert_eq!(
            (stats.kept, stats.non_finite, stats.truncated),
            (finite.len(), 2, 0)
        );
        // Bit for bit (negative zero included), ascii too: its values are printed in the
        // shortest form that reads back to the same f32.
        let bits =
            |v: &[RawPoint]| -> Vec<[u32; 4]> { v.iter().map(|p| p.map(f32::to_bits)).collect() };
        assert_eq!(bits(&read), bits(&finite), "{f:?}");
    }
    // Into a smaller buffer: the first records are read, the rest counted as truncated.
    for f in FORMATS {
        let p = dir.path().join(format!("{}.pcd", f.as_str()));
        let mut buf = vec![[0.0f32; 4]; 100];
        let s = pcd::read_pcd_into(&p, &mut buf).unwrap();
        assert_eq!(
            (s.kept, s.non_finite, s.truncated),
            (100, 0, pts.len() - 100)
        );
        assert_eq!(&buf[..], &pts[..100]);
    }
}

/// Files written by pypcd4 (an independent implementation, tests/data/pcd/README.md):
/// fields in another order, `U 2` intensity, `rgb` and an `F 8` `normal_x` to skip, a NaN
/// point; the binary and compressed files decode exactly to the values it was given.
#[test]
fn files_of_an_independent_writer_decode_to_its_points() {
    let (expected, _) = kitti::read_bin(&fixture("pypcd4_expected.bin")).unwrap();
    assert_eq!(expected.len(), 299, "300 points, one NaN");
    for name in ["pypcd4_binary.pcd", "pypcd4_binary_compressed.pcd"] {
        let (pts, stats) = pcd::read_pcd(&fixture(name)).unwrap();
        assert_eq!((stats.kept, stats.non_finite), (299, 1), "{name}");
        assert_eq!(pts, expected, "{name}");
    }
    // pypcd4 prints ten decimals: within that of the f32 values.
    let (pts, stats) = pcd::read_pcd(&fixture("pypcd4_ascii.pcd")).unwrap();
    assert_eq!((stats.kept, stats.non_finite), (299, 1));
    for (a, b) in pts.iter().zip(&expected) {
        for k in 0..4 {
            assert!(
                (a[k] - b[k]).abs() <= 1e-6 * b[k].abs().max(1.0),
                "{a:?} {b:?}"
            );
        }
    }
}

#[test]
fn per_point_times_round_trip_and_follow_the_kept_points() {
    let dir = tempfile::tempdir().unwrap();
    let mut pts = awkward_points();
    pts.truncate(2002); // the NaN point is the last
    let times: Vec<f32> = (0..pts.len()).map(|i| -0.05 + i as f32 * 4e-5).collect();
    for f in FORMATS {
        let p = dir.path().join(format!("t_{}.pcd", f.as_str()));
        pcd::write_pcd_timed(&p, &pts, Some(&times), f).unwrap();
        let mut r = pcd::PcdReader::new();
        assert!(r.open(&p).unwrap().timed);
        let mut buf = vec![[0.0f32; 4]; pts.len()];
        let s = r.read_opened(&p, &mut buf, 0.0).unwrap();
        assert_eq!(s.kept, 2001);
        assert_eq!(r.times().unwrap(), &times[..2001], "{f:?}");
    }
    // Without a time field there are none.
    let p = dir.path().join("untimed.pcd");
    pcd::write_pcd(&p, &pts, Format::Binary).unwrap();
    let mut r = pcd::PcdReader::new();
    r.read_into(&p, &mut [[0.0; 4]; 10], 0.0).unwrap();
    assert!(r.times().is_none());
}

/// A hand-made header over little-endian bytes.
fn handmade(dir: &Path, name: &str, header: &str, body: &[u8]) -> PathBuf {
    let p = dir.join(name);
    let mut bytes = header.as_bytes().to_vec();
    bytes.extend_from_slice(body);
    std::fs::write(&p, bytes).unwrap();
    p
}

fn le(vals: &[(f64, &str)]) -> Vec<u8> {
    let mut b = Vec::new();
    for &(v, ty) in vals {
        match ty {
            "f4" => b.extend_from_slice(&(v as f32).to_le_bytes()),
            "f8" => b.extend_from_slice(&v.to_le_bytes()),
            "u1" => b.push(v as u8),
            "u2" => b.extend_from_slice(&(v as u16).to_le_bytes()),
            "i4" => b.extend_from_slice(&(v as i32).to_le_bytes()),
            _ => unreachable!(),
        }
    }
    b
}

#[test]
fn fields_in_any_order_f8_coordinates_count_above_one_and_no_intensity() {
    let dir = tempfile::tempdir().unwrap();
    // F 8 coordinates, a COUNT 3 field between them, a U 1 intensity first, an I 4 ring.
    let header = "# hand-made\nVERSION 0.7\nFIELDS intensity z hist x ring y\nSIZE 1 8 4 8 4 8\n\
                  TYPE U F F F I F\nCOUNT 1 1 3 1 1 1\nWIDTH 2\nHEIGHT 1\nVIEWPOINT 0 0 0 1 0 0 0\n\
                  POINTS 2\nDATA binary\n";
    let mut body = Vec::new();
    for (i, x, y, z) in [(7.0, 1.25, -2.5, 0.1), (200.0, 1000.25, 4.0, -1.7)] {
        body.extend(le(&[
            (i, "u1"),
            (z, "f8"),
            (9.0, "f4"),
            (9.0, "f4"),
            (9.0, "f4"),
            (x, "f8"),
            (-3.0, "i4"),
            (y, "f8"),
        ]));
    }
    let p = handmade(dir.path(), "order.pcd", header, &body);
    let (pts, _) = pcd::read_pcd(&p).unwrap();
    assert_eq!(
        pts,
        vec![
            [1.25, -2.5, 0.1f64 as f32, 7.0],
            [1000.25, 4.0, -1.7f64 as f32, 200.0]
        ]
    );
    // The same as ascii, with a NaN point PCL-style and a blank line.
    let text = "VERSION 0.7\nFIELDS intensity z hist x ring y\nSIZE 1 8 4 8 4 8\nTYPE U F F F I F\n\
                COUNT 1 1 3 1 1 1\nWIDTH 3\nHEIGHT 1\nPOINTS 3\nDATA ascii\n\
                7 0.1 9 9 9 1.25 -3 -2.5\n\n200 -1.7 9 9 9 1000.25 -3 4\n0 nan 0 0 0 nan 0 nan\n";
    let p = handmade(dir.path(), "order_ascii.pcd", text, &[]);
    let (apts, stats) = pcd::read_pcd(&p).unwrap();
    assert_eq!(apts, pts);
    assert_eq!(stats.non_finite, 1);
    // No intensity: 0; an organised cloud (WIDTH x HEIGHT) without POINTS.
    let header = "FIELDS x y z\nSIZE 4 4 4\nTYPE F F F\nWIDTH 1\nHEIGHT 2\nDATA binary\n";
    let body = le(&[
        (1.0, "f4"),
        (2.0, "f4"),
        (3.0, "f4"),
        (4.0, "f4"),
        (5.0, "f4"),
        (6.0, "f4"),
    ]);
    let p = handmade(dir.path(), "xyz.pcd", header, &body);
    assert_eq!(
        pcd::read_pcd(&p).unwrap().0,
        vec![[1.0, 2.0, 3.0, 0.0], [4.0, 5.0, 6.0, 0.0]]
    );
}

#[test]
fn bad_headers_name_the_file_and_the_line() {
    let dir = tempfile::tempdir().unwrap();
    let ok = |fields: &str, size: &str, ty: &str, count: &str| {
        format!(
            "VERSION 0.7\nFIELDS {fields}\nSIZE {size}\nTYPE {ty}\nCOUNT {count}\nWIDTH 1\nHEIGHT 1\n\
             POINTS 1\nDATA ascii\n1 2 3 4\n"
        )
    };
    let cases: Vec<(String, Option<usize>, &str)> = vec![
        (
            ok("x y z intensity", "4 4 4 4", "F F F F", "1 1 1 1")
                .replace("DATA ascii", "DATA binary_lz4"),
            Some(9),
            "unknown DATA kind `binary_lz4`",
        ),
        (
            ok("x y z intensity", "4 4 4", "F F F F", "1 1 1 1"),
            Some(3),
            "SIZE has 3 values for 4 fields",
        ),
        (
            ok("x y z intensity", "4 4 4 4", "F F X F", "1 1 1 1"),
            Some(4),
            "TYPE `X`",
        ),
        (
            ok("x y z intensity", "4 4 4 3", "F F F F", "1 1 1 1"),
            Some(4),
            "cannot have SIZE 3",
        ),
        (
            ok("x y z intensity", "4 4 4 4", "F F U F", "1 1 1 1"),
            Some(4),
            "field `z` is U 4",
        ),
        (
            ok("x y z intensity", "4 4 4 4", "F F F F", "2 1 1 1"),
            Some(5),
            "field `x` has COUNT 2",
        ),
        (
            ok("x y w intensity", "4 4 4 4", "F F F F", "1 1 1 1"),
            Some(2),
            "no `z` field",
        ),
        (
            ok("x y z x", "4 4 4 4", "F F F F", "1 1 1 1"),
            Some(2),
            "field `x` given twice",
        ),
        (
            ok("x y z intensity", "4 4 4 4", "F F F F", "1 1 1 1").replace("POINTS 1", "POINTS 2"),
            Some(8),
            "POINTS 2 is not WIDTH 1 x HEIGHT 1",
        ),
        ("not a point cloud\n".to_string(), None, "no DATA line"),
        (String::new(), None, "no DATA line"),
    ];
    for (k, (text, want_line, want)) in cases.iter().enumerate() {
        let p = handmade(dir.path(), &format!("bad{k}.pcd"), text, &[]);
        let (msg, line) = format_err(pcd::read_pcd(&p), &p);
        assert!(msg.contains(want), "`{msg}` should say `{want}`");
        assert_eq!(line, *want_line, "{msg}");
        if let Some(l) = want_line {
            assert!(msg.contains(&format!("bad{k}.pcd:{l}:")), "{msg}");
        }
    }
}

#[test]
fn bad_bodies_are_errors_naming_the_file_and_the_reason() {
    let dir = tempfile::tempdir().unwrap();
    let pts = awkward_points();
    // Truncated: each kind cut short.
    for f in FORMATS {
        let full = dir.path().join(format!("full_{}.pcd", f.as_str()));
        pcd::write_pcd(&full, &pts, f).unwrap();
        let bytes = std::fs::read(&full).unwrap();
        // Ascii: cut after a line (a line cut short is an error of its own, below).
        let end = match f {
            Format::Ascii => {
                bytes[..bytes.len() - 100]
                    .iter()
                    .rposition(|&c| c == b'\n')
                    .unwrap()
                    + 1
            }
            _ => bytes.len() - 100,
        };
        let p = dir.path().join(format!("cut_{}.pcd", f.as_str()));
        std::fs::write(&p, &bytes[..end]).unwrap();
        let (msg, _) = format_err(pcd::read_pcd(&p), &p);
        assert!(msg.contains("truncated"), "{f:?}: {msg}");
    }
    // An ascii line with a value missing or not a number: its line.
    let text = "FIELDS x y z\nSIZE 4 4 4\nTYPE F F F\nWIDTH 3\nHEIGHT 1\nDATA ascii\n1.5 2 3\n4 5\n7 8 9\n";
    let p = handmade(dir.path(), "short_line.pcd", text, &[]);
    let (msg, line) = format_err(pcd::read_pcd(&p), &p);
    assert_eq!(line, Some(8), "{msg}");
    assert!(msg.contains("expected 3 values, found 2"), "{msg}");
    let p = handmade(
        dir.path(),
        "word.pcd",
        &text.replace("4 5", "4 five 6"),
        &[],
    );
    let (msg, line) = format_err(pcd::read_pcd(&p), &p);
    assert_eq!(line, Some(8));
    assert!(msg.contains("`five` is not a F 4 value"), "{msg}");
    // More point lines than POINTS.
    let p = handmade(
        dir.path(),
        "long.pcd",
        &text.replace("4 5", "4 5 6\n1 1 1"),
        &[],
    );
    let (msg, line) = format_err(pcd::read_pcd(&p), &p);
    assert_eq!(line, Some(10));
    assert!(
        msg.contains("more point lines than the header's 3 points"),
        "{msg}"
    );
    // A corrupt LZF stream: a back-reference pointing before the start.
    let good = dir.path().join("full_binary_compressed.pcd");
    let mut bytes = std::fs::read(&good).unwrap();
    let body = bytes
        .windows(23)
        .position(|w| w == b"DATA binary_compressed\n")
        .unwrap()
        + 23;
    bytes[body + 8] = 0xff;
    bytes[body + 9] = 0xff;
    let p = dir.path().join("corrupt.pcd");
    std::fs::write(&p, &bytes).unwrap();
    let (msg, _) = format_err(pcd::read_pcd(&p), &p);
    assert!(
        msg.contains("binary_compressed data: LZF") && msg.contains("corrupt"),
        "{msg}"
    );
    // The uncompressed size disagreeing with the header.
    let mut bytes = std::fs::read(&good).unwrap();
    bytes[body + 4] ^= 1;
    std::fs::write(&p, &bytes).unwrap();
    let (msg, _) = format_err(pcd::read_pcd(&p), &p);
    assert!(msg.contains("bytes uncompressed"), "{msg}");
}

/// A header claiming 10^12 points over a few bytes is refused from the file's size, before
/// anything is allocated for them (`read_pcd` would size its vector by the count).
#[test]
fn a_header_claiming_a_trillion_points_is_refused_before_allocating() {
    let dir = tempfile::tempdir().unwrap();
    for kind in ["ascii", "binary", "binary_compressed"] {
        let header = format!(
            "FIELDS x y z intensity\nSIZE 4 4 4 4\nTYPE F F F F\nCOUNT 1 1 1 1\n\
             WIDTH 1000000000000\nHEIGHT 1\nPOINTS 1000000000000\nDATA {kind}\n"
        );
        let p = handmade(dir.path(), &format!("huge_{kind}.pcd"), &header, &[0u8; 64]);
        let (msg, _) = format_err(pcd::read_pcd(&p), &p);
        assert!(msg.contains("1000000000000 points"), "{msg}");
        // A WIDTH x HEIGHT that overflows.
        let p = handmade(
            dir.path(),
            &format!("overflow_{kind}.pcd"),
            &header
                .replace("HEIGHT 1", "HEIGHT 100000000000")
                .replace("POINTS 1000000000000\n", ""),
            &[0u8; 64],
        );
        let (msg, line) = format_err(pcd::read_pcd(&p), &p);
        assert!(msg.contains("overflows"), "{msg}");
        assert_eq!(line, Some(6));
    }
}

/// Writes `n` one-point sweeps named by `name(i)` (point x = i) into `dir`.
fn pcd_dir(dir: &Path, n: usize, name: impl Fn(usize) -> String) {
    std::fs::create_dir_all(dir).unwrap();
    for i in 0..n {
        pcd::write_pcd(
            &dir.join(name(i)),
            &[[i as f32, 0.0, 0.0, 0.0]],
            Format::Binary,
        )
        .unwrap();
    }
}

fn first_x(src: &mut PcdSource, i: usize) -> f32 {
    let mut buf = [[0.0f32; 4]; 4];
    let f = src.fill(i, &mut buf).unwrap();
    assert_eq!(f.kept, 1);
    buf[0][0]
}

#[test]
fn a_pcd_directory_is_ordered_by_the_number_in_the_names() {
    let dir = tempfile::tempdir().unwrap();
    // 1, 2, 10 (not 1, 10, 2); stamp-like names `<sec>.<nsec>`; a prefix with a digit.
    let d = dir.path().join("a");
    pcd_dir(&d, 3, |i| format!("lidar1_scan_{}.pcd", [1, 2, 10][i]));
    std::fs::write(d.join("times.txt"), "").unwrap(); // other files are not sweeps
    let mut src = PcdSource::open(&d, &PcdOptions::default(), Window::default()).unwrap();
    assert_eq!(
        (0..3).map(|i| first_x(&mut src, i)).collect::<Vec<_>>(),
        [0.0, 1.0, 2.0]
    );
    let d = dir.path().join("b");
    let names = ["1318.999999999", "1317.5", "1318.000000001", "1318.05"];
    pcd_dir(&d, 4, |i| format!("{}.pcd", names[i]));
    let mut src = PcdSource::open(&d, &PcdOptions::default(), Window::default()).unwrap();
    assert_eq!(
        (0..4).map(|i| first_x(&mut src, i)).collect::<Vec<_>>(),
        [1.0, 2.0, 3.0, 0.0]
    );
    // 10 Hz stamps without --times.
    assert_eq!(src.stamp_ns(3), 300_000_000);
    assert_eq!(src.tr(), Matrix4::identity());
    // No number, or the same number twice: errors naming the file.
    let d = dir.path().join("c");
    pcd_dir(&d, 2, |i| ["000001.pcd", "cloud.pcd"][i].to_string());
    let e = PcdSource::open(&d, &PcdOptions::default(), Window::default())
        .err()
        .unwrap();
    assert!(
        e.to_string()
            .contains("cloud.pcd: no number in the file name"),
        "{e}"
    );
    let d = dir.path().join("d");
    pcd_dir(&d, 2, |i| ["a_01.pcd", "b_1.pcd"][i].to_string());
    let e = PcdSource::open(&d, &PcdOptions::default(), Window::default())
        .err()
        .unwrap()
        .to_string();
    assert!(
        e.contains("a_01.pcd") && e.contains("b_1.pcd") && e.contains("same number"),
        "{e}"
    );
    let e = PcdSource::open(
        &dir.path().join("none"),
        &PcdOptions::default(),
        Window::default(),
    );
    assert!(e.err().unwrap().to_string().contains("none"));
}

#[test]
fn a_pcd_source_takes_stamps_ground_truth_and_calibration_and_selects_a_window() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path().join("seq");
    pcd_dir(&d, 6, |i| format!("{i:06}.pcd"));
    let times = dir.path().join("times.txt");
    kitti::write_times(&times, &[0.0, 0.11, 0.2, 0.31, 0.4, 0.5]).unwrap();
    let gt: Vec<Matrix4<f64>> = (0..6)
        .map(|i| {
            let mut p = Matrix4::identity();
            p[(0, 3)] = i as f64;
            p
        })
        .collect();
    let poses = dir.path().join("poses.txt");
    kitti::write_poses(&poses, &gt).unwrap();
    let calib = dir.path().join("calib.txt");
    kitti::write_calib(&calib, &kitti::default_tr()).unwrap();
    let opts = PcdOptions {
        times: Some(times.clone()),
        gt: Some(poses.clone()),
        calib: Some(calib),
    };
    let window = Window {
        start: 1,
        frames: Some(2),
        step: 2,
    };
    let mut src = PcdSource::open(&d, &opts, window).unwrap();
    assert_eq!(src.len(), 2);
    assert_eq!((src.frame_index(0), src.frame_index(1)), (1, 3));
    assert_eq!((first_x(&mut src, 0), first_x(&mut src, 1)), (1.0, 3.0));
    assert_eq!(src.stamp_ns(1), 310_000_000);
    assert_eq!(src.gt_cam(0), Some(Matrix4::identity()));
    assert_eq!(src.gt_cam(1).unwrap()[(0, 3)], 2.0);
    assert_eq!(src.tr(), kitti::default_tr());
    assert!(
        src.describe().ends_with("2 frames from 1 step 2"),
        "{}",
        src.describe()
    );
    assert_eq!(src.points_in(1).unwrap(), 1);
    // Another number of stamps or of poses than sweeps: errors naming the file.
    kitti::write_times(&times, &[0.0, 0.1]).unwrap();
    let e = PcdSource::open(&d, &opts, Window::default())
        .err()
        .unwrap()
        .to_string();
    assert!(e.contains("times.txt: 2 timestamps for 6 sweeps"), "{e}");
    kitti::write_times(&times, &[0.0, 0.1, 0.2, 0.3, 0.4, 0.5, 0.6]).unwrap();
    let e = PcdSource::open(&d, &opts, Window::default())
        .err()
        .unwrap()
        .to_string();
    assert!(e.contains("times.txt: 7 timestamps for 6 sweeps"), "{e}");
    kitti::write_poses(&poses, &gt[..5]).unwrap();
    let opts = PcdOptions {
        times: None,
        ..opts
    };
    let e = PcdSource::open(&d, &opts, Window::default())
        .err()
        .unwrap()
        .to_string();
    assert!(e.contains("poses.txt: 5 poses for 6 sweeps"), "{e}");
    let e = PcdSource::open(
        &d,
        &PcdOptions::default(),
        Window {
            start: 6,
            ..Window::default()
        },
    );
    assert!(e.err().unwrap().to_string().contains("no frames selected"));
}

#[test]
fn a_pcd_source_feeds_per_point_times_and_reports_unreadable_sweeps() {
    let dir = tempfile::tempdir().unwrap();
    let pts = awkward_points();
    let times: Vec<f32> = (0..pts.len()).map(|i| i as f32 * 1e-5).collect();
    pcd::write_pcd_timed(
        &dir.path().join("0.pcd"),
        &pts,
        Some(&times),
        Format::BinaryCompressed,
    )
    .unwrap();
    std::fs::write(dir.path().join("1.pcd"), b"FIELDS x y z\nDATA binary\n").unwrap();
    let mut src = PcdSource::open(dir.path(), &PcdOptions::default(), Window::default()).unwrap();
    let mut buf = vec![[0.0f32; 4]; pts.len()];
    let mut tbuf = vec![0.0f32; pts.len()];
    let f = src.fill(0, &mut buf).unwrap();
    assert!(f.cleaned);
    let n = src.fill_times(0, &mut tbuf).unwrap().expect("a time field");
    assert_eq!(n, f.kept);
    // The NaN and infinite points (2001, 2002) and their times are dropped.
    let kept_times: Vec<f32> = times
        .iter()
        .enumerate()
        .filter(|(i, _)| *i != 2001 && *i != 2002)
        .map(|(_, t)| *t)
        .collect();
    assert_eq!(&tbuf[..n], &kept_times[..]);
    let p = dir.path().join("1.pcd");
    let (msg, _) = format_err(src.fill(1, &mut buf), &p);
    assert!(msg.contains("SIZE"), "{msg}");

    // An absolute `timestamp` (F 8 s, Hesai-style) is taken from the sweep's stamp, which
    // then has to be real: without --times it is an error.
    let d = dir.path().join("abs");
    std::fs::create_dir(&d).unwrap();
    let header = "FIELDS x y z timestamp\nSIZE 4 4 4 8\nTYPE F F F F\nWIDTH 2\nHEIGHT 1\n\
                  DATA ascii\n";
    let body = "1 2 3 1700000000.05\n4 5 6 1700000000.1375\n";
    let p = handmade(&d, "000000.pcd", &format!("{header}{body}"), &[]);
    let times = dir.path().join("times.txt");
    std::fs::write(&times, "1700000000.1\n").unwrap();
    let opts = PcdOptions {
        times: Some(times),
        ..PcdOptions::default()
    };
    let mut src = PcdSource::open(&d, &opts, Window::default()).unwrap();
    assert_eq!(src.fill(0, &mut buf).unwrap().kept, 2);
    assert_eq!(src.fill_times(0, &mut tbuf).unwrap(), Some(2));
    assert!(
        (tbuf[0] + 0.05).abs() < 1e-5 && (tbuf[1] - 0.0375).abs() < 1e-5,
        "{:?}",
        &tbuf[..2]
    );
    let mut src = PcdSource::open(&d, &PcdOptions::default(), Window::default()).unwrap();
    let (msg, _) = format_err(src.fill(0, &mut buf), &p);
    assert!(msg.contains("absolute") && msg.contains("--times"), "{msg}");
}

#[test]
fn a_pcd_directory_is_ordered_by_every_number_in_the_names() {
    let dir = tempfile::tempdir().unwrap();
    // The run number first, then the scan: not by the last number alone.
    let names = ["run2_0001.pcd", "run1_0005.pcd", "run1_0010.pcd"];
    pcd_dir(dir.path(), 3, |i| names[i].to_string());
    let mut src = PcdSource::open(dir.path(), &PcdOptions::default(), Window::default()).unwrap();
    assert_eq!(
        (0..3).map(|i| first_x(&mut src, i)).collect::<Vec<_>>(),
        [1.0, 2.0, 0.0]
    );
    // Names that differ in their text: refused, naming both.
    let d = dir.path().join("mixed");
    pcd_dir(&d, 2, |i| ["front_1.pcd", "rear_2.pcd"][i].to_string());
    let e = PcdSource::open(&d, &PcdOptions::default(), Window::default())
        .err()
        .unwrap()
        .to_string();
    assert!(
        e.contains("front_1.pcd") && e.contains("rear_2.pcd") && e.contains("ambiguous"),
        "{e}"
    );
}

#[test]
fn name_numbers_compare_as_decimals() {
    use houghlo::source::name_number;
    assert_eq!(name_number("000123"), Some((123, String::new())));
    assert_eq!(name_number("lidar1_000123"), Some((123, String::new())));
    assert_eq!(name_number("1318.050"), Some((1318, "05".to_string())));
    assert!(name_number("1318.5") > name_number("1318.05"));
    assert!(name_number("9") < name_number("10"));
    assert_eq!(name_number("cloud"), None);
}

/// The same simulated drive (seed 3, 10 sweeps) written as KITTI `.bin` and as PCD in each
/// DATA kind: `replay --pcd` with the KITTI stamps, ground truth and calib gives a poses
/// file identical byte for byte to `replay --kitti`; with the PCD directory's own
/// sensor-frame ground truth and no calib, the sensor-frame poses of the same run.
#[cfg(feature = "cli")]
#[test]
fn replay_pcd_gives_the_poses_of_the_same_sweeps_as_bin() {
    let dir = tempfile::tempdir().unwrap();
    let t = dir.path();
    let sim = |extra: &[&str], out: &Path| {
        let mut a = vec!["simulate", "--seed", "3", "--frames", "10", "--out"];
        let out = out.to_str().unwrap();
        a.push(out);
        a.extend_from_slice(extra);
        ok(&houghlo(a));
    };
    let k = t.join("kitti");
    sim(&[], &k);
    let seq = k.join("sequences/00");
    ok(&houghlo(os![
        "replay",
        "--kitti",
        &k,
        "--seq",
        "00",
        "--out",
        &t.join("out_kitti"),
        "--json"
    ]));
    let want = std::fs::read(t.join("out_kitti/00.txt")).unwrap();
    let est_cam = kitti::read_poses(&t.join("out_kitti/00.txt")).unwrap();
    for f in FORMATS {
        let d = t.join(format!("drive_{}", f.as_str()));
        sim(&["--format", "pcd", "--pcd-data", f.as_str()], &d);
        // The sweeps are the .bin ones, point for point.
        for i in [0, 9] {
            let (a, _) = pcd::read_pcd(&d.join(format!("{i:06}.pcd"))).unwrap();
            let (b, _) = kitti::read_bin(&seq.join(format!("velodyne/{i:06}.bin"))).unwrap();
            assert_eq!(a, b, "{f:?} sweep {i}");
        }
        let out = t.join(format!("out_{}", f.as_str()));
        let json = ok(&houghlo(os![
            "replay",
            "--pcd",
            &d,
            "--times",
            &seq.join("times.txt"),
            "--gt",
            &k.join("poses/00.txt"),
            "--calib",
            &seq.join("calib.txt"),
            "--out",
            &out,
            "--json"
        ]));
        let v: serde_json::Value = serde_json::from_str(&json).unwrap();
        assert_eq!(v["frames"], 10);
        // The output stem is the directory's name.
        let got = std::fs::read(out.join(format!("drive_{}.txt", f.as_str()))).unwrap();
        assert!(got == want, "{f:?}: poses differ from the .bin replay");
    }
    // The directory's own files: stamps, and ground truth in the sensor frame (Tr = I).
    let d = t.join("drive_binary");
    let out = t.join("out_sensor");
    let json = ok(&houghlo(os![
        "replay",
        "--pcd",
        &d,
        "--times",
        &d.join("times.txt"),
        "--gt",
        &d.join("poses.txt"),
        "--out",
        &out,
        "--json"
    ]));
    // Scored against the sensor-frame ground truth: centimetres over the 10 sweeps.
    let v: serde_json::Value = serde_json::from_str(&json).unwrap();
    let ate = v["ate_rmse_m"].as_f64().expect("a metric with --gt");
    assert!(ate < 0.05, "ATE {ate} m");
    let est = kitti::read_poses(&out.join("drive_binary.txt")).unwrap();
    let tr = kitti::default_tr();
    for (e, c) in est.iter().zip(&est_cam) {
        let d = (e - kitti::cam_to_velo(c, &tr)).abs().max();
        assert!(d < 1e-6, "sensor-frame pose off by {d}");
    }
    let gt = kitti::read_poses(&d.join("poses.txt")).unwrap();
    let gt_cam = kitti::read_poses(&k.join("poses/00.txt")).unwrap();
    assert!((gt[9] - kitti::cam_to_velo(&gt_cam[9], &tr)).abs().max() < 1e-9);
}

#[cfg(feature = "cli")]
#[test]
fn replay_takes_exactly_one_input_and_its_own_options() {
    for (args, want) in [
        (os!["replay", "--out", "o"], "--kitti"),
        (
            os!["replay", "--kitti", "k", "--pcd", "d", "--out", "o"],
            "cannot be used with",
        ),
        (
            os!["replay", "--pcd", "d", "--seq", "00", "--out", "o"],
            "cannot be used with '--seq",
        ),
        (
            os![
                "replay", "--kitti", "k", "--seq", "00", "--times", "t", "--out", "o"
            ],
            "cannot be used with '--times",
        ),
        (os!["replay", "--kitti", "k", "--out", "o"], "--seq"),
    ] {
        let err = common::failed(&houghlo(args));
        assert!(err.contains(want), "{args:?}: {err}");
    }
    // A directory that does not exist: named.
    let dir = tempfile::tempdir().unwrap();
    let err = common::failed(&houghlo(os!["replay", "--pcd", "d", "--out", dir.path()]));
    assert!(err.contains("error: d:"), "{err}");
    let o = houghlo(os!["simulate", "--out", dir.path(), "--pcd-data", "ascii"]);
    assert!(String::from_utf8_lossy(&o.stderr).contains("add --format pcd"));
}

/// Real sweeps: kitti-mini's frames 0 and 1 as binary_compressed PCD register exactly as
/// the `.bin` files do. Needs ../shared (skips without it).
#[cfg(feature = "cli")]
#[test]
fn register_reads_pcd_sweeps_of_real_data() {
    let Some(data) = common::shared_data() else {
        return;
    };
    let velo = data.join("kitti-mini/sequences/00/velodyne");
    let dir = tempfile::tempdir().unwrap();
    let mut pcds = Vec::new();
    for i in 0..2 {
        let bin = velo.join(format!("{i:06}.bin"));
        let (pts, _) = kitti::read_bin(&bin).unwrap();
        let p = dir.path().join(format!("{i:06}.pcd"));
        pcd::write_pcd(&p, &pts, Format::BinaryCompressed).unwrap();
        assert_eq!(pcd::read_pcd(&p).unwrap().0, pts);
        pcds.push(p);
    }
    let json = |a: &Path, b: &Path| -> serde_json::Value {
        let out = ok(&houghlo(os!["register", a, b, "--json"]));
        serde_json::from_str(&out).unwrap()
    };
    let from_pcd = json(&pcds[1], &pcds[0]);
    let from_bin = json(&velo.join("000001.bin"), &velo.join("000000.bin"));
    assert_eq!(from_pcd["success"], true, "{from_pcd}");
    assert_eq!(from_pcd["transform"], from_bin["transform"]);
    // KITTI frames 0 -> 1 move ~0.7 m forward (+x of the velodyne).
    let tx = from_pcd["transform"][3].as_f64().unwrap();
    assert!(tx > 0.5 && tx < 1.0, "{tx}");
}

/// `simulate --format pcd --motion-distortion`: each raw sweep carries its per-point times
/// (a turn's spread around the stamp), which the PCD source hands to the deskew.
#[cfg(feature = "cli")]
#[test]
fn simulated_raw_pcd_sweeps_carry_per_point_times() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path().join("raw");
    ok(&houghlo(os![
        "simulate",
        "--format",
        "pcd",
        "--pcd-data",
        "binary_compressed",
        "--motion-distortion",
        "--frames",
        "2",
        "--seed",
        "1",
        "--out",
        &d
    ]));
    let mut src = PcdSource::open(&d, &PcdOptions::default(), Window::default()).unwrap();
    assert_eq!(src.len(), 2);
    let mut buf = vec![[0.0f32; 4]; 200_000];
    let mut times = vec![0.0f32; 200_000];
    let f = src.fill(1, &mut buf).unwrap();
    let n = src
        .fill_times(1, &mut times)
        .unwrap()
        .expect("a time field");
    assert_eq!(n, f.kept);
    let (lo, hi) = times[..n]
        .iter()
        .fold((f32::MAX, f32::MIN), |(a, b), &t| (a.min(t), b.max(t)));
    assert!(
        lo < -0.04 && hi > 0.04 && lo > -0.06 && hi < 0.06,
        "{lo} {hi}"
    );
}
