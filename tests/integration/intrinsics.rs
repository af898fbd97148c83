//! The sensor's intrinsic correction (`[intrinsics] elevation_offset`) and `calibrate`: a
//! beam elevation error pitches the odometry, the offset removes it, and the offset is
//! found from the drive. Simulated (a sensor with a known error), and on the real KITTI
//! drive of `../shared/data/kitti00-real` when it has been extracted (ignored by default).

use houghlo::calibrate::{self, Criterion, Options};
use houghlo::source::{KittiSource, SweepSource, Window};
use houghlo::{Config, eval, pipeline};

/// The odometry's devkit metrics of `src` with `cfg`.
fn metrics(cfg: &Config, src: &mut dyn SweepSource) -> eval::Metrics {
    let mut odo = houghlo::Odometry::new(cfg).unwrap();
    let mut buf = vec![[0.0f32; 4]; cfg.capacity.max_points];
    let run = pipeline::run(&mut odo, src, &mut buf, &mut |_, _, _| Ok(())).unwrap();
    eval::evaluate(run.gt_cam.as_ref().unwrap(), &run.est_cam()).unwrap()
}

fn pitch(m: &eval::Metrics) -> f64 {
    m.drift.pitch_deg_per_100m.unwrap()
}

/// A simulated HDL-64E whose beams read 0.2 deg low (as the real KITTI unit's do): the
/// odometry pitches down as it does on real KITTI sweeps, the matching offset removes the
/// drift, and both criteria of `calibrate` find the offset from the drive.
#[cfg(feature = "sim")]
#[test]
fn a_beam_elevation_error_pitches_the_odometry_and_calibrate_finds_it() {
    use houghlo::sim::{SimSource, SimSpec};
    let mut spec = SimSpec {
        frames: Some(120),
        step: 2,
        ..SimSpec::default()
    };
    spec.config.sensor.elevation_error_deg = 0.2;
    let mut src = SimSource::from_spec(&spec).unwrap();
    let opts = Options {
        criterion: Criterion::Pitch,
        candidates: vec![0.0, 0.1, 0.2, 0.3],
        every: 3,
        ..Options::default()
    };
    // One odometry run per candidate: 0 is the uncorrected sensor, 0.2 the exact offset.
    let c = calibrate::calibrate(&Config::default(), &mut src, &opts).unwrap();
    let (raw, fixed) = (&c.candidates[0], &c.candidates[2]);
    eprintln!("{c:?}");
    let pitch = |k: &calibrate::Candidate| k.pitch_deg_per_100m.unwrap();
    let t_err = |k: &calibrate::Candidate| k.t_err_pct.unwrap();
    assert!(
        pitch(raw) < -0.3,
        "the error should pitch the odometry down"
    );
    assert!(
        pitch(fixed).abs() < 0.05,
        "the offset should remove the drift"
    );
    assert!(t_err(fixed) < 0.3 * t_err(raw));
    assert!(
        (c.pitch_offset_deg.unwrap() - 0.2).abs() < 0.02,
        "pitch criterion: {:?}",
        c.pitch_offset_deg
    );
    assert!(
        (c.ground_offset_deg - 0.2).abs() < 0.04,
        "ground criterion: {}",
        c.ground_offset_deg
    );
    assert_eq!(c.elevation_offset_deg, c.pitch_offset_deg.unwrap());
}

/// An ideal simulated sensor needs no correction: calibrate's estimate is near 0.
#[cfg(feature = "sim")]
#[test]
fn an_ideal_sensor_calibrates_to_no_offset() {
    use houghlo::sim::{SimSource, SimSpec};
    let spec = SimSpec {
        frames: Some(80),
        step: 2,
        ..SimSpec::default()
    };
    let mut src = SimSource::from_spec(&spec).unwrap();
    let opts = Options {
        criterion: Criterion::Ground,
        candidates: vec![-0.1, 0.0, 0.1],
        every: 3,
        ..Options::default()
    };
    let c = calibrate::calibrate(&Config::default(), &mut src, &opts).unwrap();
    assert!(
        c.elevation_offset_deg.abs() < 0.03,
        "{} deg for an ideal sensor",
        c.elevation_offset_deg
    );
}

/// The real KITTI 00 drive (228 sweeps, 398 m, official ground truth; extracted by
/// `../shared/data/kitti00-real/get.sh` to `target/data/kitti00-real` or
/// `$HOUGHLO_KITTI00_REAL`). `configs/kitti-real.toml` removes the pitch drift of the
/// default config and lowers both devkit errors; the ground-truth-free calibration lands
/// where the devkit error is lowest (0.1-0.2 deg). Ignored by default: the data needs
/// `fetch`, which CI does not have; run with `cargo test --release -- --ignored kitti00`.
#[test]
#[ignore = "needs the extracted real sweeps of ../shared/data/kitti00-real (target/data/kitti00-real)"]
fn kitti00_real_config_removes_the_pitch_drift() {
    let root = std::env::var_os("HOUGHLO_KITTI00_REAL")
        .map(std::path::PathBuf::from)
        .unwrap_or_else(|| {
            std::path::PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("target/data/kitti00-real")
        });
    assert!(
        root.join("sequences/00/velodyne").is_dir(),
        "{} has no extracted sweeps: run ../shared/data/kitti00-real/get.sh",
        root.display()
    );
    let mut src = KittiSource::open(&root, "00", Window::default()).unwrap();
    let real = Config::load(Some(
        &std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("configs/kitti-real.toml"),
    ))
    .unwrap();
    let default = metrics(&Config::default(), &mut src);
    let tuned = metrics(&real, &mut src);
    let t = |m: &eval::Metrics| m.kitti.t_err_pct.unwrap();
    let r = |m: &eval::Metrics| m.kitti.r_err_deg_per_100m.unwrap();
    eprintln!(
        "kitti00-real: default t_err {:.3} % r_err {:.3} pitch {:.3}; kitti-real t_err {:.3} % \
         r_err {:.3} pitch {:.3}",
        t(&default),
        r(&default),
        pitch(&default),
        t(&tuned),
        r(&tuned),
        pitch(&tuned)
    );
    assert!(pitch(&default) < -0.4);
    assert!(pitch(&tuned).abs() < 0.1);
    assert!(t(&tuned) < 0.9 && t(&tuned) < 0.8 * t(&default));
    assert!(r(&tuned) < 0.8 * r(&default));
    // Without ground truth, with the config's deskew: 0.127 deg measured.
    let opts = Options {
        criterion: Criterion::Ground,
        candidates: vec![0.0, 0.1, 0.2, 0.3],
        ..Options::default()
    };
    let c = calibrate::calibrate(&real, &mut src, &opts).unwrap();
    eprintln!(
        "kitti00-real ground calibration: {:.3} deg",
        c.elevation_offset_deg
    );
    assert!((0.08..0.25).contains(&c.elevation_offset_deg));
}

/// `houghlo calibrate --json` on a short simulated drive with a 0.2 deg beam error: one
/// object with both criteria's estimates and a row per candidate; on a drive too short to
/// see any ground twice (the three kitti-mini sweeps) it fails naming the source.
#[cfg(feature = "cli")]
#[test]
fn calibrate_cli_prints_both_estimates_and_refuses_a_drive_too_short() {
    use crate::common::{self, failed, houghlo, ok};
    let dir = tempfile::tempdir().unwrap();
    let sim_cfg = dir.path().join("err.toml");
    std::fs::write(&sim_cfg, "[sensor]\nelevation_error_deg = 0.2\n").unwrap();
    let root = dir.path().join("sim");
    ok(&houghlo(os![
        "simulate", "--out", &root, "--seq", "00", "--config", &sim_cfg, "--frames", "60",
        "--step", "2"
    ]));
    let out = ok(&houghlo(os![
        "calibrate",
        "--kitti",
        &root,
        "--seq",
        "00",
        "--from",
        "0.1",
        "--to",
        "0.3",
        "--by",
        "0.1",
        "--every",
        "3",
        "--json"
    ]));
    let v: serde_json::Value = serde_json::from_str(&out).unwrap();
    assert_eq!(v["criterion"], "pitch", "ground truth present: {v}");
    assert_eq!(v["candidates"].as_array().unwrap().len(), 3);
    let pitch = v["pitch_offset_deg"].as_f64().unwrap();
    let ground = v["ground_offset_deg"].as_f64().unwrap();
    assert!((pitch - 0.2).abs() < 0.03, "{v}");
    assert!((ground - 0.2).abs() < 0.06, "{v}");
    assert_eq!(v["elevation_offset_deg"].as_f64().unwrap(), pitch);

    let Some(data) = common::shared_data() else {
        return;
    };
    let err = failed(&houghlo(os![
        "calibrate",
        "--kitti",
        &data.join("kitti-mini"),
        "--seq",
        "00",
        "--criterion",
        "ground"
    ]));
    assert!(
        err.contains("no ground column was seen by 4 sweeps"),
        "{err}"
    );
    assert!(err.contains("kitti-mini"), "{err}");
}
