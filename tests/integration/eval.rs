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
    for k in [
        "pitch_deg_per_100m",
        "yaw_deg_per_100m",
        "roll_deg_per_100m",
        "scale_pct",
        "vertical_m_per_100m",
    ] {
        assert!(v["drift"][k].as_f64().unwrap().is_finite(), "{k}");
    }
    let mut keys: Vec<_> = v.as_object().unwrap().keys().cloned().collect();
    keys.sort();
    assert_eq!(
        keys,
        [
            "ate_rmse_m",
            "drift",
            "frames",
            "kitti",
            "kitti_short",
            "rpe"
        ],
        "the old keys stay, drift is added"
    );
    // JSON written before `drift` existed still parses (drift all null).
    let mut old = v.clone();
    old.as_object_mut().unwrap().remove("drift");
    let parsed: eval::Metrics = serde_json::from_value(old).unwrap();
    assert_eq!(parsed.drift, eval::Drift::default());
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

/// The estimate of `gt` whose every step carries the same error `err` in its own frame:
/// `EST_k+1 = EST_k dG_k err`, so `E = inv(dG) dE = err` exactly for every frame pair.
fn with_step_error(gt: &[Matrix4<f64>], err: Matrix4<f64>) -> Vec<Matrix4<f64>> {
    let mut est = vec![gt[0]];
    for k in 1..gt.len() {
        let d = gt[k - 1].try_inverse().unwrap() * gt[k];
        est.push(est[k - 1] * d * err);
    }
    est
}

fn assert_rel(got: Option<f64>, expect: f64, what: &str) {
    let got = got.unwrap_or_else(|| panic!("{what}: null"));
    assert!(
        (got - expect).abs() <= 1e-6 * expect.abs(),
        "{what}: {got} vs {expect}"
    );
}

fn assert_zero(got: Option<f64>, what: &str) {
    let got = got.unwrap_or_else(|| panic!("{what}: null"));
    assert!(got.abs() < 1e-9, "{what}: {got} should be 0");
}

/// 0.01 deg of error rotation about one camera axis a 1 m step: 1 deg/100 m on that axis,
/// 0 on the others.
const STEP_DEG: f64 = 0.01;

fn rotated_step(axis: usize, sign: f64) -> Matrix4<f64> {
    let mut v = [0.0; 3];
    v[axis] = sign * STEP_DEG.to_radians();
    iso([0.0; 3], v)
}

#[test]
fn drift_pitch_up_is_positive_and_climbs() {
    let gt = line(501, 1.0);
    for sign in [1.0, -1.0] {
        let est = with_step_error(&gt, rotated_step(0, sign));
        let d = eval::evaluate(&gt, &est).unwrap().drift;
        assert_rel(d.pitch_deg_per_100m, sign * STEP_DEG * 100.0, "pitch");
        assert_zero(d.yaw_deg_per_100m, "yaw");
        assert_zero(d.roll_deg_per_100m, "roll");
        // The words describe the geometry: turned about camera x by a positive angle, the
        // nose (z) tilts towards -y, which is up; the estimate then climbs above the truth.
        let height = -est.last().unwrap()[(1, 3)];
        let nose_y = est.last().unwrap()[(1, 2)];
        if sign > 0.0 {
            assert!(height > 1.0 && nose_y < 0.0, "{height} {nose_y}");
            assert_eq!(d.direction("pitch_deg_per_100m"), Some("nose up"));
            assert!(d.vertical_m_per_100m.unwrap() > 0.0);
            assert_eq!(d.direction("vertical_m_per_100m"), Some("estimate climbs"));
            let table = d.table();
            assert!(
                table.contains("  pitch      +1.000 deg/100m  (nose up)\n"),
                "{table}"
            );
        } else {
            assert!(height < -1.0 && nose_y > 0.0, "{height} {nose_y}");
            assert_eq!(d.direction("pitch_deg_per_100m"), Some("nose down"));
            assert_eq!(d.direction("vertical_m_per_100m"), Some("estimate sinks"));
        }
    }
}

#[test]
fn drift_yaw_positive_turns_right() {
    let gt = line(501, 1.0);
    for sign in [1.0, -1.0] {
        let est = with_step_error(&gt, rotated_step(1, sign));
        let d = eval::evaluate(&gt, &est).unwrap().drift;
        assert_rel(d.yaw_deg_per_100m, sign * STEP_DEG * 100.0, "yaw");
        assert_zero(d.pitch_deg_per_100m, "pitch");
        assert_zero(d.roll_deg_per_100m, "roll");
        assert_zero(d.vertical_m_per_100m, "vertical");
        // Camera x points right: a positive yaw bends the estimate to +x, to the right.
        let x = est.last().unwrap()[(0, 3)];
        if sign > 0.0 {
            assert!(x > 1.0, "{x}");
            assert_eq!(d.direction("yaw_deg_per_100m"), Some("turns right"));
            assert!(d.table().contains("(turns right)"), "{}", d.table());
        } else {
            assert!(x < -1.0, "{x}");
            assert_eq!(d.direction("yaw_deg_per_100m"), Some("turns left"));
        }
    }
}

#[test]
fn drift_roll_positive_is_right_side_down() {
    let gt = line(501, 1.0);
    for sign in [1.0, -1.0] {
        let est = with_step_error(&gt, rotated_step(2, sign));
        let d = eval::evaluate(&gt, &est).unwrap().drift;
        assert_rel(d.roll_deg_per_100m, sign * STEP_DEG * 100.0, "roll");
        assert_zero(d.pitch_deg_per_100m, "pitch");
        assert_zero(d.yaw_deg_per_100m, "yaw");
        // The estimate's right axis (x, column 0) gains a y component: down when > 0.
        let right_y = est.last().unwrap()[(1, 0)];
        if sign > 0.0 {
            assert!(right_y > 0.01, "{right_y}");
            assert_eq!(d.direction("roll_deg_per_100m"), Some("right side down"));
        } else {
            assert!(right_y < -0.01, "{right_y}");
            assert_eq!(d.direction("roll_deg_per_100m"), Some("left side down"));
        }
    }
}

#[test]
fn drift_scale_of_a_longer_estimate_is_positive() {
    let gt = line(501, 1.0);
    for (step, expect, word) in [
        (1.01, 1.0, "estimate longer"),
        (0.98, -2.0, "estimate shorter"),
    ] {
        let d = eval::evaluate(&gt, &line(501, step)).unwrap().drift;
        assert_rel(d.scale_pct, expect, "scale");
        assert_eq!(d.direction("scale_pct"), Some(word));
        for v in [
            d.pitch_deg_per_100m,
            d.yaw_deg_per_100m,
            d.roll_deg_per_100m,
            d.vertical_m_per_100m,
        ] {
            assert_zero(v, "rotation / vertical");
        }
    }
}

#[test]
fn drift_vertical_is_the_slope_of_the_height_error() {
    // Same orientations, the estimate rises a m per m of the truth's path (height is -y).
    let (n, a) = (301, 0.02);
    let gt = line(n, 1.0);
    let climbing: Vec<_> = (0..n)
        .map(|i| iso([0.0, -a * i as f64, i as f64], [0.0; 3]))
        .collect();
    let d = eval::evaluate(&gt, &climbing).unwrap().drift;
    assert_rel(d.vertical_m_per_100m, a * 100.0, "vertical");
    assert_eq!(d.direction("vertical_m_per_100m"), Some("estimate climbs"));
    assert_rel(d.scale_pct, ((1.0 + a * a).sqrt() - 1.0) * 100.0, "scale");
    assert_zero(d.pitch_deg_per_100m, "pitch");
    let table = d.table();
    assert!(
        table.contains("  vertical   +2.000 m/100m    (estimate climbs)\n"),
        "{table}"
    );
    // An estimate that starts elsewhere (rigidly moved) has the same drift: heights are
    // taken in each trajectory's own first frame.
    let a_rigid = a_rigid();
    let moved: Vec<_> = climbing.iter().map(|p| a_rigid * p).collect();
    let m = eval::evaluate(&gt, &moved).unwrap().drift;
    assert_rel(m.vertical_m_per_100m, a * 100.0, "vertical, moved");
}

#[test]
fn drift_of_a_rigidly_moved_estimate_is_zero() {
    let gt = winding(1500);
    let a = a_rigid();
    let est: Vec<_> = gt.iter().map(|p| a * p).collect();
    let d = eval::evaluate(&gt, &est).unwrap().drift;
    for (v, what) in [
        (d.pitch_deg_per_100m, "pitch"),
        (d.yaw_deg_per_100m, "yaw"),
        (d.roll_deg_per_100m, "roll"),
        (d.scale_pct, "scale"),
        (d.vertical_m_per_100m, "vertical"),
    ] {
        let v = v.unwrap();
        assert!(v.abs() < 1e-6, "{what}: {v}");
    }
}

#[test]
fn drift_without_motion_is_null() {
    let d = eval::evaluate(&line(1, 1.0), &line(1, 1.0)).unwrap().drift;
    assert_eq!(d, eval::Drift::default());
    // Two frames that do not move: no path length, null rather than NaN.
    let still = line(5, 0.0);
    let m = eval::evaluate(&still, &line(5, 0.5)).unwrap();
    assert_eq!(m.drift, eval::Drift::default());
    let v = serde_json::to_value(&m).unwrap();
    for k in [
        "pitch_deg_per_100m",
        "yaw_deg_per_100m",
        "roll_deg_per_100m",
        "scale_pct",
        "vertical_m_per_100m",
    ] {
        assert!(v["drift"][k].is_null(), "{k}: {v}");
    }
    let table = m.table();
    assert!(
        table.contains("drift per axis") && table.contains("  pitch         n/a deg/100m\n"),
        "{table}"
    );
}

#[test]
fn drift_pools_sums_over_sequences() {
    // Pitch error on 300 m, none on 2 x 200 m: the pooled pitch is the sum over the path.
    let (g1, g2) = (line(301, 1.0), line(201, 2.0));
    let e1 = with_step_error(&g1, rotated_step(0, 1.0));
    let climbing: Vec<_> = (0..201)
        .map(|i| iso([0.0, -0.04 * i as f64, 2.0 * i as f64], [0.0; 3]))
        .collect();
    let mut acc = Accumulator::new();
    acc.add(&g1, &e1).unwrap();
    acc.add(&g2, &climbing).unwrap();
    let d = acc.metrics().drift;
    assert_rel(
        d.pitch_deg_per_100m,
        300.0 * STEP_DEG / 700.0 * 100.0,
        "pitch",
    );
    // Vertical: sum(h d) / sum(d d) over all frames of both sequences.
    let (mut hd, mut dd) = (0.0, 0.0);
    let e1_h: Vec<f64> = e1.iter().map(|p| -p[(1, 3)]).collect();
    for (k, h) in e1_h.iter().enumerate() {
        hd += h * k as f64;
        dd += (k * k) as f64;
    }
    for k in 0..201 {
        let dk = 2.0 * k as f64;
        hd += 0.04 * k as f64 * dk;
        dd += dk * dk;
    }
    assert_rel(d.vertical_m_per_100m, hd / dd * 100.0, "vertical");
}
