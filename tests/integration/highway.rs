//! Open roads: the highway preset along the real KITTI 01 trajectory (26 m/s), started at
//! speed, and its `sparse` variant (guard rails and ground only). Need ../shared (skip
//! without it).
#![cfg(feature = "sim")]

use crate::common;
use crate::odometry::{max_position_error, path_length};

use houghlo::odometry::{Odometry, PoseEstimate, Status, WeakSource, motion};
use houghlo::sim::{ScenePreset, SimConfig, SimSpec, Simulator};
use houghlo::{Config, Sweep};
use nalgebra::Isometry3;

/// Simulated sweeps with their stamps and ground-truth velodyne poses (relative to the
/// first sweep).
struct Drive {
    sweeps: Vec<Vec<[f32; 4]>>,
    stamps: Vec<u64>,
    gt: Vec<Isometry3<f64>>,
}

/// Sweeps `start..start + frames` of KITTI 01 through `preset`.
fn drive(preset: ScenePreset, start: usize, frames: usize) -> Option<Drive> {
    let data = common::shared_data()?;
    let mut spec = SimSpec::kitti(data.join("kitti-trajectories/poses/01.txt"), None);
    spec.config = SimConfig::preset(preset);
    spec.start = start;
    spec.frames = Some(frames);
    let mut sim = Simulator::new(&spec).expect("simulator");
    let mut d = Drive {
        sweeps: Vec::new(),
        stamps: Vec::new(),
        gt: Vec::new(),
    };
    for i in 0..sim.len() {
        let mut buf = Vec::with_capacity(sim.max_points());
        sim.sweep_into(i, &mut buf);
        d.sweeps.push(buf);
        d.stamps.push(sim.stamp_ns(i));
        d.gt.push(sim.pose_velo(i));
    }
    Some(d)
}

/// The drive through a fresh odometry of `cfg`, seeded with the true first motion when
/// `seed`.
fn track(d: &Drive, cfg: &Config, seed: bool) -> Vec<PoseEstimate> {
    let mut odo = Odometry::new(cfg).unwrap();
    if seed {
        let d0 = d.gt[0].inverse() * d.gt[1];
        odo.seed_motion(&d0, d.stamps[0].wrapping_sub(100_000_000));
    }
    let est: Vec<PoseEstimate> = (0..d.sweeps.len())
        .map(|i| odo.push(&Sweep::new(i as u64, d.stamps[i], &d.sweeps[i])))
        .collect();
    for e in &est {
        assert!(motion::is_finite(&e.pose), "NaN pose at sweep {}", e.seq);
    }
    est
}

#[test]
fn highway_at_speed_is_tracked_from_the_first_sweep() {
    // KITTI 01 from frame 400: 2.65 m a sweep from the first one on. The first prediction
    // is "standing still" (no seed): the vote must measure the first motion, and sweeps
    // whose ICP is weak along the road must take it from the vote, not the prior. With the
    // default config a few sweeps are weak; with `degeneracy_ratio = 0.3` every one is,
    // and the along-road motion comes from the votes alone (before they were used there,
    // it stayed at the first prediction: standing still).
    let Some(d) = drive(ScenePreset::Highway, 400, 60) else {
        return;
    };
    let len = path_length(&d.gt);
    let first = (d.gt[0].inverse() * d.gt[1]).translation.vector;
    assert!(first.norm() > 2.5, "the stretch starts at speed");
    let mut all_weak = Config::default();
    all_weak.odometry.degeneracy_ratio = 0.3;
    for (name, cfg, bound, min_weak) in [
        ("default", Config::default(), 0.004, 0),
        ("degeneracy_ratio 0.3", all_weak, 0.01, 50),
    ] {
        let est = track(&d, &cfg, false);
        let err1 = (est[1].delta.translation.vector - first).norm();
        let err = max_position_error(&est, &d.gt);
        let degenerate: Vec<_> = est
            .iter()
            .filter(|e| e.status == Status::Degenerate)
            .collect();
        let from_vote = degenerate
            .iter()
            .filter(|e| e.health.weak_source == WeakSource::Vote)
            .count();
        eprintln!(
            "highway 01 from 400, {name}: {len:.1} m, first motion off by {err1:.3} m, max \
             position error {err:.3} m, {} degenerate ({from_vote} from the vote)",
            degenerate.len()
        );
        assert!(err1 < 0.1, "{name}: first motion off by {err1} m");
        assert!(
            err < bound * len,
            "{name}: max position error {err} m over {len} m"
        );
        assert!(from_vote >= min_weak, "{name}: {from_vote} from the vote");
        // The weak direction of a degenerate sweep is the road's axis (sensor x); with the
        // raised ratio two directions are weak and the weakest may be either.
        for e in degenerate.iter().filter(|_| min_weak == 0) {
            assert!(e.health.weak_axis[0] > 0.8, "{:?}", e.health.weak_axis);
        }
    }
}

#[test]
fn sparse_road_is_flagged_and_coasts_on_the_prior() {
    // Rails and ground only: nothing fixes the along-road translation, so the sweeps are
    // `degenerate` with the motion from the prior (seeded, as wheel odometry would), and
    // the estimate is never worse than the prior alone (dead reckoning).
    let Some(d) = drive(ScenePreset::Sparse, 400, 40) else {
        return;
    };
    let (est, gt) = (track(&d, &Config::default(), true), &d.gt);
    let flagged: Vec<_> = est
        .iter()
        .skip(1)
        .filter(|e| e.status == Status::Degenerate)
        .collect();
    let from_prior = flagged
        .iter()
        .filter(|e| e.health.weak_source == WeakSource::Prior)
        .count();
    let d0 = gt[0].inverse() * gt[1];
    let mut dr = Isometry3::identity();
    let mut prior_err: f64 = 0.0;
    for g in gt {
        prior_err = prior_err.max((dr.translation.vector - g.translation.vector).norm());
        dr = motion::chain(&dr, &d0);
    }
    let err = max_position_error(&est, gt);
    eprintln!(
        "sparse 01 from 400: {}/39 degenerate ({from_prior} from the prior), max position \
         error {err:.3} m, prior alone {prior_err:.3} m over {:.1} m",
        flagged.len(),
        path_length(gt)
    );
    assert!(flagged.len() >= 35, "only {} of 39 flagged", flagged.len());
    assert!(
        from_prior * 10 >= flagged.len() * 8,
        "{from_prior} from the prior"
    );
    // The weak direction is horizontal, and on most sweeps the road's axis (sensor x)
    // within 37 deg: with rails and ground only, the along-road and lateral information
    // are both small and their weakest mix turns with what the rails show.
    let along = flagged
        .iter()
        .filter(|e| e.health.weak_axis[0] > 0.8)
        .count();
    assert!(along * 3 >= flagged.len() * 2, "{along} along the road");
    for e in &flagged {
        assert!(
            e.health.weak_axis[2].abs() < 0.3,
            "{:?}",
            e.health.weak_axis
        );
    }
    assert!(
        err <= prior_err + 0.5,
        "max position error {err} m, prior alone {prior_err} m"
    );
}

#[test]
fn tunnel_at_speed_does_not_slide() {
    // KITTI 01 from frame 100 through the tunnel preset: 2.1-2.7 m a sweep between smooth
    // walls, the axis fixed only by the tunnel's curve, lamps every 20-30 m and rare
    // niches. ICP used to stop short along the axis a little every sweep (small steps on
    // reused correspondences looked converged) and the shortfall went into the velocity:
    // the estimate slid towards standing still (70 % over 300 sweeps), and a global vote
    // one lamp spacing off then won a tie of inlier fractions.
    let Some(d) = drive(ScenePreset::Tunnel, 100, 120) else {
        return;
    };
    let est = track(&d, &Config::default(), true);
    let len = path_length(&d.gt);
    let err = max_position_error(&est, &d.gt);
    eprintln!("tunnel 01 from 100: max position error {err:.3} m over {len:.1} m");
    assert!(len > 280.0, "the stretch is at speed: {len} m");
    // Without the check on fresh correspondences: 2.2 % (BENCHMARKS.md).
    assert!(err < 0.015 * len, "max position error {err} m over {len} m");
}
