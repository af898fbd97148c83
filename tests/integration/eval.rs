//! The evaluation metric (KITTI devkit, short variant, ATE, RPE) and `houghlo eval`.

use crate::common;

use houghlo::Error;
use houghlo::eval::{self, Accumulator, KITTI_LENGTHS, SHORT_LENGTHS};
use nalgebra::{Isometry3, Matrix4, Translation3, UnitQuaternion, Vector3};

fn iso(t: [f64; 3], rotvec: [f64; 3]) -> Matrix4<f64> {
    Isometry3::from_parts(
        Translation3::new(t[0], t[1], t[2]),
        UnitQuaternion::from_scaled_axis(Vector3::from(rotvec)),
    )
    .to_homogeneous()
}

/// Straight drive along camera z at `step` m a frame, identity rotations.
fn line(n: usize, step: f64) -> Vec<Matrix4<f64>> {
    (0..n)
        .map(|i| iso([0.0, 0.0, step * i as f64], [0.0; 3]))
        .collect()
}

/// A drive with turns, slopes and roll: each frame moves ~1 m forward in its own frame.
fn winding(n: usize) -> Vec<Matrix4<f64>> {
    let mut p = Matrix4::identity();
    (0..n)
        .map(|i| {
            let k = i as f64;
            let step = iso(
                [0.02 * (k * 0.05).sin(), 0.01 * (k * 0.03).cos(), 1.0],
                [0.001 * (k * 0.02).cos(), 0.01 * (k * 0.011).sin(), 0.002],
            );
            let cur = p;
            p *= step;
            cur
        })
        .collect()
}

/// Deterministic pseudo-noise in [-1, 1] (no RNG dependency in the tests).
fn noise(i: usize, k: usize) -> f64 {
    ((i * 7919 + k * 104_729) as f64 * 0.618_033_988_75).fract() * 2.0 - 1.0
}

/// Ground truth with a small random error per step, chained (drifts like odometry).
fn drifting(gt: &[Matrix4<f64>]) -> Vec<Matrix4<f64>> {
    let mut est = vec![gt[0]];
    for i in 1..gt.len() {
        let d = gt[i - 1].try_inverse().unwrap() * gt[i];
        let e = iso(
            [0.01 * noise(i, 0), 0.01 * noise(i, 1), 0.01 * noise(i, 2)],
            [
                0.001 * noise(i, 3),
                0.001 * noise(i, 4),
                0.001 * noise(i, 5),
            ],
        );
        est.push(est[i - 1] * d * e);
    }
    est
}

fn a_rigid() -> Matrix4<f64> {
    iso([120.0, -35.0, 4000.0], [0.3, -1.2, 2.5])
}

#[test]
fn est_equal_to_gt_gives_zero() {
    let gt = winding(1500);
    let m = eval::evaluate(&gt, &gt).unwrap();
    assert_eq!(m.frames, 1500);
    assert!(m.kitti.segments > 0 && m.kitti_short.segments > 0);
    // Zero up to rounding (inv(X) * X is not bit-exact I; the devkit's acos of the trace
    // turns a 1e-16 rounding into ~1e-8 rad).
    assert!(m.kitti.t_err_pct.unwrap() < 1e-10, "{m:?}");
    assert!(m.kitti.r_err_deg_per_100m.unwrap() < 1e-4, "{m:?}");
    assert!(m.kitti_short.t_err_pct.unwrap() < 1e-10, "{m:?}");
    assert!(m.kitti_short.r_err_deg_per_100m.unwrap() < 1e-3, "{m:?}");
    assert!(m.ate_rmse_m < 1e-9, "{}", m.ate_rmse_m);
    assert!(
        m.rpe.t_m.unwrap() < 1e-12 && m.rpe.r_deg.unwrap() < 1e-10,
        "{m:?}"
    );
}

#[test]
fn rigidly_moved_gt_gives_zero() {
    let gt = winding(1500);
    let a = a_rigid();
    let est: Vec<_> = gt.iter().map(|p| a * p).collect();
    let m = eval::evaluate(&gt, &est).unwrap();
    // Zero up to rounding: positions are ~4 km from the origin after A. The rotation error
    // uses the devkit's acos of the trace, which turns a 1e-16 rounding into ~1e-8 rad.
    assert!(m.kitti.t_err_pct.unwrap() < 1e-9, "{m:?}");
    assert!(m.kitti.r_err_deg_per_100m.unwrap() < 1e-4, "{m:?}");
    assert!(m.kitti_short.t_err_pct.unwrap() < 1e-9, "{m:?}");
    assert!(m.kitti_short.r_err_deg_per_100m.unwrap() < 1e-3, "{m:?}");
    assert!(m.ate_rmse_m < 1e-8, "{m:?}");
    assert!(
        m.rpe.t_m.unwrap() < 1e-9 && m.rpe.r_deg.unwrap() < 1e-9,
        "{m:?}"
    );
}

/// Number of devkit segments of length `len` on a straight line of `n` frames `step` apart
/// (end frame: the first with dist > dist[f] + len), and the frames a segment spans.
fn line_segments(n: usize, step: f64, len: f64) -> (usize, usize) {
    let span = (len / step).floor() as usize + 1; // l - f
    let starts = (0..n).step_by(10).filter(|f| f + span < n).count();
    (starts, span)
}

#[test]
fn constant_scale_error_gives_hand_computed_errors() {
    // GT: 1 m a frame along z. EST: (1 + s) m a frame. A segment f..l of GT length
    // l - f = L + 1 (the first frame *beyond* L) has an estimated length (1 + s)(L + 1):
    // |t(E)| = s (L + 1) and t_err = s (L + 1) / L; no rotation error.
    let (n, s) = (1001, 0.02);
    let gt = line(n, 1.0);
    let est = line(n, 1.0 + s);
    let m = eval::evaluate(&gt, &est).unwrap();

    let (mut count, mut t_sum) = (0, 0.0);
    for len in KITTI_LENGTHS {
        let (k, span) = line_segments(n, 1.0, len);
        assert_eq!(span as f64, len + 1.0);
        count += k;
        t_sum += k as f64 * s * (len + 1.0) / len;
    }
    assert_eq!(m.kitti.segments, count);
    assert!((m.kitti.t_err_pct.unwrap() - 100.0 * t_sum / count as f64).abs() < 1e-9);
    assert!(m.kitti.r_err_deg_per_100m.unwrap().abs() < 1e-9);

    let (mut count, mut t_sum) = (0, 0.0);
    for len in SHORT_LENGTHS {
        let (k, _) = line_segments(n, 1.0, len);
        count += k;
        t_sum += k as f64 * s * (len + 1.0) / len;
    }
    assert_eq!(m.kitti_short.segments, count);
    assert!((m.kitti_short.t_err_pct.unwrap() - 100.0 * t_sum / count as f64).abs() < 1e-9);

    // RPE: every frame pair is s metres too long.
    assert!((m.rpe.t_m.unwrap() - s).abs() < 1e-12);
    assert!(m.rpe.r_deg.unwrap().abs() < 1e-12);
    // ATE: the best rigid fit of z_i = (1+s) i onto z_i = i is a shift by the mean, leaving
    // residuals s (i - mean): RMSE = s * std(0..n) = s * sqrt((n^2 - 1) / 12).
    let nf = n as f64;
    let expect = s * ((nf * nf - 1.0) / 12.0).sqrt();
    assert!(
        (m.ate_rmse_m - expect).abs() < 1e-9,
        "{} vs {expect}",
        m.ate_rmse_m
    );
}

#[test]
fn accumulating_yaw_error_gives_hand_computed_rotation_error() {
    // Same positions as GT, but each estimated pose is turned by phi more than the previous
    // one (about camera y). The relative rotation error over a segment is (l - f) phi =
    // (L + 1) phi, so r_err = (L + 1) phi / L per segment.
    let (n, phi) = (1001, 1e-4);
    let gt = line(n, 1.0);
    let est: Vec<_> = (0..n)
        .map(|i| iso([0.0, 0.0, i as f64], [0.0, phi * i as f64, 0.0]))
        .collect();
    let m = eval::evaluate(&gt, &est).unwrap();
    let (mut count, mut r_sum) = (0, 0.0);
    for len in KITTI_LENGTHS {
        let (k, _) = line_segments(n, 1.0, len);
        count += k;
        r_sum += k as f64 * (len + 1.0) * phi / len;
    }
    assert_eq!(m.kitti.segments, count);
    let expect = (r_sum / count as f64).to_degrees() * 100.0;
    let got = m.kitti.r_err_deg_per_100m.unwrap();
    assert!((got - expect).abs() < 1e-6 * expect, "{got} vs {expect}");
    assert!((m.rpe.r_deg.unwrap() - phi.to_degrees()).abs() < 1e-10);
    // Positions are exact, so ATE is 0 whatever the orientations.
    assert!(m.ate_rmse_m < 1e-9);
}

#[test]
fn segment_counts_match_metric_md() {
    let Some(data) = common::shared_data() else {
        return;
    };
    // METRIC.md: frames / path length / segments / longest L with a segment.
    let expected = [
        ("00", 4541, 3724.2, 3283, 800.0),
        ("01", 1101, 2453.2, 676, 800.0),
        ("02", 4661, 5067.2, 3453, 800.0),
        ("03", 801, 560.9, 184, 500.0),
        ("04", 271, 393.6, 43, 300.0),
        ("05", 2761, 2205.6, 1806, 800.0),
        ("06", 1101, 1232.9, 570, 800.0),
        ("07", 1101, 694.7, 317, 600.0),
    ];
    let mut pooled = eval::SegmentErrors::default();
    for (seq, frames, length, segments, max_len) in expected {
        let path = data.join(format!("kitti-trajectories/poses/{seq}.txt"));
        let gt = houghlo::kitti::read_poses(&path).unwrap();
        assert_eq!(gt.len(), frames, "{seq}");
        let dist = eval::trajectory_distances(&gt);
        assert!(
            (dist.last().unwrap() - length).abs() < 0.05,
            "{seq}: {dist:?}"
        );
        let errs = eval::segment_errors(&gt, &gt, &KITTI_LENGTHS).unwrap();
        assert_eq!(errs.segments, segments, "sequence {seq}");
        assert!(eval::segment_errors(&gt, &gt, &[max_len]).unwrap().segments > 0);
        if max_len < 800.0 {
            let longer = eval::segment_errors(&gt, &gt, &[max_len + 100.0]).unwrap();
            assert_eq!(longer.segments, 0, "sequence {seq}");
        }
        pooled += errs;
    }
    assert_eq!(
        pooled.segments,
        3283 + 676 + 3453 + 184 + 43 + 1806 + 570 + 317
    );
}

#[test]
fn ate_is_invariant_to_a_global_transform() {
    let gt = winding(800);
    let est = drifting(&gt);
    let a = a_rigid();
    let moved: Vec<_> = est.iter().map(|p| a * p).collect();
    let m1 = eval::evaluate(&gt, &est).unwrap();
    let m2 = eval::evaluate(&gt, &moved).unwrap();
    assert!(
        m1.ate_rmse_m > 0.01,
        "the drift must be visible: {}",
        m1.ate_rmse_m
    );
    assert!((m1.ate_rmse_m - m2.ate_rmse_m).abs() < 1e-8 * m1.ate_rmse_m.max(1.0));
    // The devkit metric only uses relative poses: invariant too.
    let (k1, k2) = (m1.kitti_short, m2.kitti_short);
    assert_eq!(k1.segments, k2.segments);
    assert!((k1.t_err_pct.unwrap() - k2.t_err_pct.unwrap()).abs() < 1e-8);
    // The alignment must beat the unaligned error of the moved estimate by far.
    let unaligned = (gt.iter().zip(&moved))
        .map(|(g, e)| (g.fixed_view::<3, 1>(0, 3) - e.fixed_view::<3, 1>(0, 3)).norm_squared())
        .sum::<f64>();
    assert!((unaligned / gt.len() as f64).sqrt() > 100.0 * m2.ate_rmse_m);
}

#[test]
fn align_rigid_recovers_a_known_transform() {
    let src: Vec<Vector3<f64>> = (0..50)
        .map(|i| Vector3::new(noise(i, 0), noise(i, 1), noise(i, 2)) * 10.0)
        .collect();
    let r = UnitQuaternion::from_scaled_axis(Vector3::new(0.4, -2.0, 1.0));
    let t = Vector3::new(3.0, -4.0, 5.0);
    let dst: Vec<_> = src.iter().map(|p| r * p + t).collect();
    let (r_est, t_est) = eval::align_rigid(&src, &dst);
    assert!((r_est - r.to_rotation_matrix().matrix()).abs().max() < 1e-12);
    assert!((t_est - t).norm() < 1e-12);
    assert!(
        (r_est.determinant() - 1.0).abs() < 1e-12,
        "a rotation, not a reflection"
    );
}

#[test]
fn mismatched_counts_are_an_error() {
    let gt = line(100, 1.0);
    let est = line(99, 1.0);
    match eval::evaluate(&gt, &est) {
        Err(Error::Mismatch(msg)) => assert!(msg.contains("100") && msg.contains("99"), "{msg}"),
        other => panic!("expected a mismatch error, got {other:?}"),
    }
    let dir = tempfile::tempdir().unwrap();
    let (g, e) = (dir.path().join("gt.txt"), dir.path().join("est.txt"));
    houghlo::kitti::write_poses(&g, &gt).unwrap();
    houghlo::kitti::write_poses(&e, &est).unwrap();
    let msg = eval::evaluate_files(&g, &e).unwrap_err().to_string();
    for part in [
        g.display().to_string(),
        e.display().to_string(),
        "100".into(),
        "99".into(),
    ] {
        assert!(msg.contains(&part), "`{msg}` should name {part}");
    }
}

#[test]
fn empty_and_singular_inputs_are_errors() {
    assert!(matches!(eval::evaluate(&[], &[]), Err(Error::Input(_))));
    let gt = line(20, 1.0);
    let mut est = gt.clone();
    est[7] = Matrix4::zeros();
    est[7][(3, 3)] = 1.0;
    assert!(matches!(eval::evaluate(&gt, &est), Err(Error::Input(_))));
}

#[test]
fn short_path_gives_null_devkit_metric_and_labelled_short_variant() {
    let gt = line(60, 1.0); // 59 m: no 100 m segment
    let est = line(60, 1.01);
    let m = eval::evaluate(&gt, &est).unwrap();
    assert_eq!(m.kitti.segments, 0);
    assert_eq!(m.kitti.t_err_pct, None);
    assert!(m.kitti_short.segments > 0);
    let v: serde_json::Value = serde_json::to_value(&m).unwrap();
    assert!(v["kitti"]["t_err_pct"].is_null());
    assert!(v["kitti"]["r_err_deg_per_100m"].is_null());
    assert!(
        v["kitti"].get("note").is_none(),
        "the devkit metric is standard"
    );
    assert!(v["kitti_short"]["t_err_pct"].as_f64().unwrap() > 0.9);
    assert!(
        v["kitti_short"]["note"]
            .as_str()
            .unwrap()
            .contains("non-standard")
    );
    let table = m.table();
    assert!(
        table.contains("NON-STANDARD") && table.contains("n/a"),
        "{table}"
    );
    assert!(m.headline().contains("non-standard"), "{}", m.headline());
}

#[test]
fn json_has_the_contract_fields() {
    let gt = winding(1200);
    let m = eval::evaluate(&gt, &drifting(&gt)).unwrap();
    let v: serde_json::Value = serde_json::to_value(&m).unwrap();
    assert_eq!(v["frames"].as_u64(), Some(1200));
    for k in ["kitti", "kitti_short"] {
        assert!(v[k]["t_err_pct"].as_f64().unwrap() > 0.0, "{k}");
        assert!(v[k]["r_err_deg_per_100m"].as_f64().unwrap() > 0.0, "{k}");
        assert!(v[k]["segments"].as_u64().unwrap() > 0, "{k}");
    }
    assert!(v["ate_rmse_m"].as_f64().unwrap() > 0.0);
    assert!(v["rpe"]["t_m"].as_f64().unwrap() > 0.0);
    assert!(v["rpe"]["r_deg"].as_f64().unwrap() > 0.0);
    let back: eval::Metrics = serde_json::from_value(v).unwrap();
    assert_eq!(back, m);
}

#[test]
fn accumulator_pools_segments_not_sequence_means() {
    let (g1, g2) = (winding(1300), line(400, 1.0));
    let (e1, e2) = (drifting(&g1), line(400, 1.03));
    let s1 = eval::segment_errors(&g1, &e1, &KITTI_LENGTHS).unwrap();
    let s2 = eval::segment_errors(&g2, &e2, &KITTI_LENGTHS).unwrap();
    let mut acc = Accumulator::new();
    acc.add(&g1, &e1).unwrap();
    acc.add(&g2, &e2).unwrap();
    let m = acc.metrics();
    assert_eq!(m.frames, 1700);
    assert_eq!(m.kitti.segments, s1.segments + s2.segments);
    let pooled = (s1.t_sum + s2.t_sum) / (s1.segments + s2.segments) as f64 * 100.0;
    assert!((m.kitti.t_err_pct.unwrap() - pooled).abs() < 1e-12);
    let mean_of_means = 0.5 * (s1.t_err_pct().unwrap() + s2.t_err_pct().unwrap());
    assert!(
        (pooled - mean_of_means).abs() > 1e-3,
        "the test must tell the two apart"
    );
    // Pooled ATE is the RMSE over all frames of the per-sequence aligned residuals.
    let a1 = eval::ate_rmse(&g1, &e1).unwrap();
    let a2 = eval::ate_rmse(&g2, &e2).unwrap();
    let rms = ((a1 * a1 * 1300.0 + a2 * a2 * 400.0) / 1700.0).sqrt();
    assert!((m.ate_rmse_m - rms).abs() < 1e-9);
    // A failed add leaves the accumulator unchanged.
    assert!(acc.add(&g1, &e2).is_err());
    assert_eq!(acc.metrics(), m);
}

#[cfg(feature = "cli")]
#[test]
fn cli_eval_json_and_plot() {
    let dir = tempfile::tempdir().unwrap();
    let (g, e, png) = (
        dir.path().join("gt.txt"),
        dir.path().join("est.txt"),
        dir.path().join("traj.png"),
    );
    let gt = winding(1200);
    houghlo::kitti::write_poses(&g, &gt).unwrap();
    houghlo::kitti::write_poses(&e, &drifting(&gt)).unwrap();
    let out = std::process::Command::new(common::houghlo_bin())
        .args(["eval", "--json", "--gt"])
        .arg(&g)
        .arg("--est")
        .arg(&e)
        .arg("--plot")
        .arg(&png)
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let stdout = String::from_utf8(out.stdout).unwrap();
    // Exactly one JSON object on stdout.
    let mut stream = serde_json::Deserializer::from_str(&stdout).into_iter::<serde_json::Value>();
    let v = stream.next().unwrap().unwrap();
    assert!(
        stream.next().is_none(),
        "more than one value on stdout: {stdout}"
    );
    assert!(v.is_object());
    // Same numbers as the library (JSON float parsing may differ in the last bit).
    let lib = serde_json::to_value(eval::evaluate_files(&g, &e).unwrap()).unwrap();
    assert_json_close(&v, &lib);
    let bytes = std::fs::read(&png).unwrap();
    assert!(bytes.starts_with(b"\x89PNG\r\n\x1a\n") && bytes.len() > 10_000);

    // Mismatched counts: non-zero exit, message names both files, nothing on stdout.
    houghlo::kitti::write_poses(&e, &gt[..1100]).unwrap();
    let out = std::process::Command::new(common::houghlo_bin())
        .args(["eval", "--json", "--gt"])
        .arg(&g)
        .arg("--est")
        .arg(&e)
        .output()
        .unwrap();
    assert!(!out.status.success());
    assert!(out.stdout.is_empty());
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(
        err.contains("gt.txt") && err.contains("est.txt") && err.contains("1100"),
        "{err}"
    );
}

#[cfg(feature = "cli")]
fn assert_json_close(a: &serde_json::Value, b: &serde_json::Value) {
    use serde_json::Value;
    match (a, b) {
        (Value::Object(x), Value::Object(y)) => {
            assert_eq!(x.len(), y.len(), "{a} vs {b}");
            for (k, va) in x {
                assert_json_close(va, &y[k]);
            }
        }
        (Value::Number(x), Value::Number(y)) if x.is_f64() || y.is_f64() => {
            let (x, y) = (x.as_f64().unwrap(), y.as_f64().unwrap());
            assert!((x - y).abs() <= 1e-12 * x.abs().max(y.abs()), "{x} vs {y}");
        }
        _ => assert_eq!(a, b),
    }
}

/// Poses far enough out overflow the metrics: a file holding them is refused at its line,
/// and in-memory poses give an error naming what overflowed, never an `inf` or `NaN`.
#[test]
fn huge_translations_never_give_non_finite_metrics() {
    let gt = line(30, 1.0);
    let mut far = gt.clone();
    for (i, p) in far.iter_mut().enumerate() {
        p[(0, 3)] = 1e300 * (i as f64 + 1.0);
    }
    let dir = tempfile::tempdir().unwrap();
    let (g, e) = (dir.path().join("gt.txt"), dir.path().join("est.txt"));
    houghlo::kitti::write_poses(&g, &gt).unwrap();
    houghlo::kitti::write_poses(&e, &far).unwrap();
    match eval::evaluate_files(&g, &e) {
        Err(err @ Error::Format { .. }) => {
            let msg = err.to_string();
            assert!(
                msg.contains("est.txt:1") && msg.contains("translation"),
                "{msg}"
            );
        }
        other => panic!("expected a format error, got {other:?}"),
    }
    match eval::evaluate(&gt, &far) {
        Err(err @ Error::Input(_)) => {
            let msg = err.to_string();
            assert!(msg.contains("overflowed"), "{msg}");
        }
        other => panic!("expected an input error, got {other:?}"),
    }
    // Nothing was added to an accumulator that refused a sequence.
    let mut acc = Accumulator::new();
    acc.add(&gt, &gt).unwrap();
    assert!(acc.add(&gt, &far).is_err());
    assert_eq!(acc.frames, gt.len());
    assert_eq!(acc.metrics(), eval::evaluate(&gt, &gt).unwrap());
}
