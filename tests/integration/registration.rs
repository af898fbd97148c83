//! Registration: Hough voting on synthetic correspondences, the full pipeline on synthetic
//! structured scenes, and the real kitti-mini frames against the ICP references.

use crate::common;

use houghlo::Config;
use houghlo::cloud::Point;
use houghlo::geometry::{Pose, pose_from, rre_deg, rte};
use houghlo::hough::{Hough, HoughParams};
use houghlo::registration::{Failure, Registration};
use nalgebra::Vector3;
use rand::{Rng, SeedableRng};
use rand_pcg::Pcg64Mcg;

fn uni(rng: &mut Pcg64Mcg) -> f64 {
    (rng.next_u64() >> 11) as f64 / (1u64 << 53) as f64
}

fn params(triplets: usize) -> HoughParams {
    HoughParams {
        rot_bin: 0.005,
        trans_bin: 0.1,
        tuple_tol: 0.9,
        min_edge: 0.45,
        triplets,
        sampler: houghlo::hough::Sampler::Uniform,
        seed: 11,
        refine: houghlo::hough::RefineMode::Gaussian,
        learned: houghlo::hough::LearnedScorer::raw_votes(),
        smooth_sigma: 1.0,
        smooth_candidates: 1024,
        inlier_radius: 2,
        second_peak_radius: 5,
    }
}

/// Source points in a 60 m box, target = truth * source + noise; `inlier_frac` of the
/// correspondences are right, the rest pair random points.
fn synthetic_correspondences(
    n: usize,
    inlier_frac: f64,
    truth: &Pose,
    noise: f64,
    seed: u64,
) -> (Vec<Point>, Vec<Point>, Vec<(u32, u32)>) {
    let mut rng = Pcg64Mcg::seed_from_u64(seed);
    let src: Vec<Point> = (0..n)
        .map(|_| {
            Point::new(
                (uni(&mut rng) * 60.0 - 30.0) as f32,
                (uni(&mut rng) * 60.0 - 30.0) as f32,
                (uni(&mut rng) * 6.0 - 2.0) as f32,
            )
        })
        .collect();
    let tgt: Vec<Point> = src
        .iter()
        .map(|p| {
            let q = truth * p.cast::<f64>();
            let e = Vector3::new(
                uni(&mut rng) - 0.5,
                uni(&mut rng) - 0.5,
                uni(&mut rng) - 0.5,
            ) * (2.0 * noise);
            (q + e).cast::<f32>()
        })
        .collect();
    let pairs = (0..n as u32)
        .map(|i| {
            if uni(&mut rng) < inlier_frac {
                (i, i)
            } else {
                (i, (rng.next_u64() % n as u64) as u32)
            }
        })
        .collect();
    (src, tgt, pairs)
}

#[test]
fn hough_peak_survives_95_percent_outliers() {
    let truth = pose_from(
        &Vector3::new(0.01, -0.02, 0.4),
        &Vector3::new(3.0, -1.5, 0.2),
    );
    let (src, tgt, pairs) = synthetic_correspondences(4000, 0.05, &truth, 0.01, 1);
    let mut h = Hough::new(2, 1 << 16, 600_000, 1024);
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(2)
        .build()
        .unwrap();
    let s = pool.install(|| h.vote(&src, &tgt, &pairs, None, &params(600_000)));
    let peak = s.peak.expect("a peak");
    // The bin centre is within a few bins of the truth (bins: 0.005 rad, 0.1 m).
    assert!(
        rre_deg(&peak, &truth) < 0.8,
        "rre {}",
        rre_deg(&peak, &truth)
    );
    assert!(rte(&peak, &truth) < 0.4, "rte {}", rte(&peak, &truth));
    assert!(s.peak_score > 1.5 * s.second_score, "{s:?}");
    assert_eq!(s.dropped, 0);
}

#[test]
fn full_table_drops_and_counts_votes_but_finds_the_peak() {
    let truth = pose_from(&Vector3::new(0.0, 0.0, -0.3), &Vector3::new(-2.0, 4.0, 0.0));
    let (src, tgt, pairs) = synthetic_correspondences(3000, 0.3, &truth, 0.01, 2);
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(2)
        .build()
        .unwrap();
    // Ample table: nothing dropped.
    let mut big = Hough::new(2, 1 << 16, 50_000, 1024);
    let sb = pool.install(|| big.vote(&src, &tgt, &pairs, None, &params(50_000)));
    assert_eq!(sb.dropped, 0);
    // Tight table (far fewer bins than outlier votes): drops votes, still the right peak,
    // and the voting is deterministic.
    let mut small = Hough::new(2, 48, 50_000, 48);
    let ss = pool.install(|| small.vote(&src, &tgt, &pairs, None, &params(50_000)));
    assert!(ss.dropped > 0, "{ss:?}");
    assert!(ss.bins <= 48);
    assert_eq!(ss.passed, sb.passed);
    let peak = ss.peak.unwrap();
    assert!(
        rre_deg(&peak, &truth) < 0.8 && rte(&peak, &truth) < 0.4,
        "{peak:?}"
    );
    let again = pool.install(|| small.vote(&src, &tgt, &pairs, None, &params(50_000)));
    assert_eq!(again.dropped, ss.dropped);
    assert_eq!(again.peak_votes, ss.peak_votes);
}

#[test]
fn hough_with_prior_bins_relative_to_it() {
    let truth = pose_from(&Vector3::new(0.0, 0.01, 0.05), &Vector3::new(0.8, 0.0, 0.0));
    let (src, tgt, pairs) = synthetic_correspondences(2000, 0.3, &truth, 0.01, 3);
    // A prior 0.5 m / 1 deg off: the peak is still the truth.
    let prior = pose_from(
        &Vector3::new(0.0, 0.0, 0.05 + 0.017),
        &Vector3::new(1.3, 0.0, 0.0),
    );
    let mut h = Hough::new(1, 1 << 14, 30_000, 512);
    let s = h.vote(&src, &tgt, &pairs, Some(&prior), &params(30_000));
    let peak = s.peak.unwrap();
    assert!(
        rre_deg(&peak, &truth) < 0.8 && rte(&peak, &truth) < 0.4,
        "{peak:?}"
    );
}

/// A synthetic street scene (world = target frame): ground, building blocks, poles, slopes.
/// Independent random surface samples per sweep, like two scans of the same place.
fn scene_sample(seed: u64, n: usize) -> Vec<Point> {
    let mut layout = Pcg64Mcg::seed_from_u64(99);
    // Boxes: centre x, y, half sizes, height, yaw.
    let boxes: Vec<[f64; 6]> = (0..16)
        .map(|_| {
            [
                uni(&mut layout) * 50.0 - 25.0,
                uni(&mut layout) * 50.0 - 25.0,
                1.0 + uni(&mut layout) * 3.0,
                1.0 + uni(&mut layout) * 3.0,
                2.0 + uni(&mut layout) * 8.0,
                uni(&mut layout) * std::f64::consts::PI,
            ]
        })
        .collect();
    let poles: Vec<[f64; 3]> = (0..30)
        .map(|_| {
            [
                uni(&mut layout) * 80.0 - 40.0,
                uni(&mut layout) * 80.0 - 40.0,
                0.1 + uni(&mut layout) * 0.3,
            ]
        })
        .collect();
    let mut rng = Pcg64Mcg::seed_from_u64(seed);
    let mut out = Vec::with_capacity(n);
    while out.len() < n {
        let kind = uni(&mut rng);
        let p = if kind < 0.35 {
            // Ground with a gentle slope in one quadrant.
            let (x, y) = (uni(&mut rng) * 50.0 - 25.0, uni(&mut rng) * 50.0 - 25.0);
            let z = if x > 10.0 && y > 0.0 {
                -1.7 + 0.1 * (x - 10.0)
            } else {
                -1.7
            };
            Vector3::new(x, y, z)
        } else if kind < 0.85 {
            // A box face.
            let b = &boxes[(rng.next_u64() % boxes.len() as u64) as usize];
            let face = rng.next_u64() % 5;
            let (u, v, w) = (
                uni(&mut rng) * 2.0 - 1.0,
                uni(&mut rng) * 2.0 - 1.0,
                uni(&mut rng),
            );
            let local = match face {
                0 => Vector3::new(b[2], u * b[3], w * b[4]),
                1 => Vector3::new(-b[2], u * b[3], w * b[4]),
                2 => Vector3::new(u * b[2], b[3], w * b[4]),
                3 => Vector3::new(u * b[2], -b[3], w * b[4]),
                _ => Vector3::new(u * b[2], v * b[3], b[4]),
            };
            let (s, c) = b[5].sin_cos();
            Vector3::new(
                b[0] + c * local.x - s * local.y,
                b[1] + s * local.x + c * local.y,
                local.z - 1.7,
            )
        } else {
            let pl = &poles[(rng.next_u64() % poles.len() as u64) as usize];
            let a = uni(&mut rng) * std::f64::consts::TAU;
            Vector3::new(
                pl[0] + pl[2] * a.cos(),
                pl[1] + pl[2] * a.sin(),
                -1.7 + uni(&mut rng) * 6.0,
            )
        };
        out.push(Point::from(p.cast::<f32>()));
    }
    out
}

/// Raw sweep of the scene seen from `sensor` (world -> sensor frame), points in range.
fn sweep(seed: u64, sensor: &Pose) -> Vec<[f32; 4]> {
    let inv = sensor.inverse();
    scene_sample(seed, 100_000)
        .iter()
        .map(|p| (inv * p.cast::<f64>()).cast::<f32>())
        .filter(|p| p.coords.norm() < 60.0)
        .map(|p| [p.x, p.y, p.z, 0.5])
        .collect()
}

fn registration(cfg: &Config) -> Registration {
    Registration::new(cfg).expect("workspace")
}

#[test]
fn random_transforms_up_to_30_deg_and_10_m() {
    let cfg = Config::default();
    let mut reg = registration(&cfg);
    let target = sweep(1, &Pose::identity());
    let mut rng = Pcg64Mcg::seed_from_u64(5);
    for k in 0..4 {
        let yaw = (uni(&mut rng) * 2.0 - 1.0) * 30f64.to_radians();
        let dir = uni(&mut rng) * std::f64::consts::TAU;
        let dist = 2.0 + uni(&mut rng) * 8.0;
        // Truth maps source points into the target frame = the source sensor's pose.
        let truth = pose_from(
            &Vector3::new(
                0.01 * (uni(&mut rng) - 0.5),
                0.01 * (uni(&mut rng) - 0.5),
                yaw,
            ),
            &Vector3::new(
                dist * dir.cos(),
                dist * dir.sin(),
                0.1 * (uni(&mut rng) - 0.5),
            ),
        );
        let source = sweep(100 + k, &truth);
        let r = reg.register_raw(&source, &target, None);
        let g = r.registered().unwrap_or_else(|| panic!("{r:?}"));
        let (e_r, e_t) = (rre_deg(&g.transform, &truth), rte(&g.transform, &truth));
        eprintln!(
            "pair {k}: yaw {:.1} deg, {:.1} m -> RRE {e_r:.3} deg RTE {:.3} m (votes {}, score {:.1}/{:.1}, corr {}, passed {}, inliers {}, icp {:.3})",
            yaw.to_degrees(),
            dist,
            e_t,
            r.vote.votes,
            r.vote.peak_score,
            r.vote.second_score,
            r.vote.correspondences,
            r.vote.triplets_passed,
            g.inliers,
            g.polish.map_or(f64::NAN, |p| p.residual)
        );
        assert!(
            e_r < 0.2 && e_t < 0.05,
            "pair {k}: RRE {e_r} deg, RTE {e_t} m: {r:?}"
        );
    }
}

#[test]
fn yaw_180_without_prior() {
    let cfg = Config::default();
    let mut reg = registration(&cfg);
    let target = sweep(1, &Pose::identity());
    let truth = pose_from(
        &Vector3::new(0.0, 0.0, std::f64::consts::PI),
        &Vector3::new(3.0, 1.0, 0.0),
    );
    let source = sweep(7, &truth);
    let r = reg.register_raw(&source, &target, None);
    let g = r.registered().unwrap_or_else(|| panic!("{r:?}"));
    let (e_r, e_t) = (rre_deg(&g.transform, &truth), rte(&g.transform, &truth));
    assert!(e_r < 0.2 && e_t < 0.05, "RRE {e_r} RTE {e_t}: {r:?}");
}

#[test]
fn empty_and_tiny_input_fail_cleanly() {
    let cfg = Config::default();
    let mut reg = registration(&cfg);
    let target = sweep(1, &Pose::identity());
    let r = reg.register_raw(&[], &target, None);
    assert_eq!(r.outcome.err(), Some(Failure::TooFewPoints), "{r:?}");
    let tiny = [[5.0f32, 0.0, 0.0, 0.0], [0.0, 5.0, 0.0, 0.0]];
    let prior = pose_from(&Vector3::zeros(), &Vector3::new(1.0, 0.0, 0.0));
    let r = reg.register_raw(&tiny, &tiny, Some(&prior));
    assert_eq!(r.outcome.err(), Some(Failure::TooFewPoints), "{r:?}");
    assert_eq!(r.transform_or(&prior), prior);
    assert_eq!(r.vote.triplets_tested, 0);
}

/// kitti-mini references (DESIGN.md): T maps points of frame k+1 into frame k.
fn reference(k: usize) -> Pose {
    let (t, r) = match k {
        0 => ([0.684, 0.002, 0.008], [0.156, -0.073, 0.179]),
        _ => ([0.698, 0.010, -0.000], [-0.046, -0.057, 0.227]),
    };
    pose_from(
        &Vector3::new(r[0], r[1], r[2]).map(f64::to_radians),
        &Vector3::new(t[0], t[1], t[2]),
    )
}

#[test]
fn kitti_mini_matches_icp_references() {
    let Some(data) = common::shared_data() else {
        return;
    };
    let dir = data.join("kitti-mini/sequences/00/velodyne");
    let load = |i: usize| {
        houghlo::kitti::read_bin(&dir.join(format!("{i:06}.bin")))
            .unwrap()
            .0
    };
    let scans = [load(0), load(1), load(2)];
    let cfg = Config::default();
    let mut reg = registration(&cfg);
    for (s, t, truth) in [
        (1, 0, reference(0)),
        (2, 1, reference(1)),
        (2, 0, reference(0) * reference(1)),
    ] {
        let r = reg.register_raw(&scans[s], &scans[t], None);
        let g = r.registered().unwrap_or_else(|| panic!("{r:?}"));
        let (e_r, e_t) = (rre_deg(&g.transform, &truth), rte(&g.transform, &truth));
        eprintln!(
            "{s}->{t}: RRE {e_r:.3} deg RTE {e_t:.3} m (bin centre {:.3} deg {:.3} m, refit {:.3} deg {:.3} m), votes {} inliers {} time {:.0} ms",
            rre_deg(&g.bin_centre, &truth),
            rte(&g.bin_centre, &truth),
            rre_deg(&g.refit, &truth),
            rte(&g.refit, &truth),
            r.vote.votes,
            g.inliers,
            r.time_ms.total
        );
        assert!(
            e_r < 0.1 && e_t < 0.03,
            "{s}->{t}: RRE {e_r} deg RTE {e_t} m: {r:?}"
        );
    }
}

/// The KITTI protocol on real sweeps: every pair of kitti-raw-22 at least 10 m apart (45
/// pairs, 10-17 m; raw, not motion-compensated, registered as recorded) registers with no
/// prior within the protocol's 0.6 m / 5 deg of the ICP reference, and the median pair
/// within 15 cm / 0.3 deg (the reference is chained ICP, not ground truth; BENCHMARKS.md
/// has all 231 pairs). Needs ../shared.
#[test]
fn real_raw_sweeps_10_to_17_m_apart_register_without_prior() {
    let Some(data) = common::shared_data() else {
        return;
    };
    let root = data.join("kitti-raw-22");
    let poses = houghlo::kitti::read_poses(&root.join("poses_icp_reference/00.txt")).unwrap();
    let pose = |k: usize| houghlo::geometry::pose_from_matrix(&poses[k]).unwrap();
    let load = |i: usize| {
        let path = root.join(format!("sequences/00/velodyne/{i:06}.bin"));
        houghlo::kitti::read_bin(&path).unwrap().0
    };
    let scans: Vec<_> = (0..poses.len()).map(load).collect();
    let mut reg = registration(&Config::default());
    let (mut e_t, mut e_r) = (Vec::new(), Vec::new());
    for t in 0..scans.len() {
        for s in t + 1..scans.len() {
            // Source s -> target t.
            let truth = pose(t).inverse() * pose(s);
            if truth.translation.vector.norm() < 10.0 {
                continue;
            }
            let r = reg.register_raw(&scans[s], &scans[t], None);
            let g = r.registered().unwrap_or_else(|| panic!("{s}->{t}: {r:?}"));
            let (er, et) = (rre_deg(&g.transform, &truth), rte(&g.transform, &truth));
            assert!(er < 5.0 && et < 0.6, "{s}->{t}: RRE {er} deg RTE {et} m");
            e_r.push(er);
            e_t.push(et);
        }
    }
    let median = |v: &[f64]| houghlo::odometry::record::Percentiles::of(v).p50;
    let (mt, mr) = (median(&e_t), median(&e_r));
    eprintln!(
        "kitti-raw-22, {} pairs >= 10 m: median RTE {mt:.3} m RRE {mr:.3} deg",
        e_t.len()
    );
    assert_eq!(e_t.len(), 45);
    assert!(mt < 0.15 && mr < 0.3, "median RTE {mt} m RRE {mr} deg");
}

/// KITTI-protocol pairs (>= 10 m apart, the benchmark of FCGF / DHVR) simulated along the
/// first 500 frames of the real KITTI 00 trajectory register with no prior: every pair
/// within the benchmark's 0.6 m / 5 deg, and after ICP within 5 cm / 0.2 deg. The full
/// benchmark over 00-07 is `houghlo recall` (BENCHMARKS.md). Needs ../shared.
#[cfg(feature = "sim")]
#[test]
fn kitti_protocol_pairs_register_without_prior() {
    let Some(data) = common::shared_data() else {
        return;
    };
    let dir = data.join("kitti-trajectories");
    let seqs = houghlo::recall::Sequence::from_dir(&dir, &["00".to_string()]).expect("seq 00");
    let opts = houghlo::recall::Options {
        frames: Some(500),
        pairs_per_seq: Some(8),
        ..Default::default()
    };
    let report =
        houghlo::recall::run(&Config::default(), &seqs, &opts, |_| {}).expect("recall run");
    eprint!("{}", report.table());
    assert_eq!(report.pairs, 8);
    assert!(
        report.sequences[0].protocol_pairs >= 8,
        "{:?}",
        report.sequences
    );
    for r in &report.records {
        assert!(r.distance_m >= 10.0, "{r:?}");
        assert!(r.final_.success, "{r:?}");
        assert!(r.final_.rte_m < 0.05 && r.final_.rre_deg < 0.2, "{r:?}");
    }
    assert_eq!(report.recall, 1.0);
    // The ablation rows come from the same pairs: ICP is the most precise.
    let [bin, refit, icp] = [0, 1, 2].map(|k| &report.ablation[k]);
    assert_eq!(
        (bin.stage, refit.stage, icp.stage),
        ("bin_centre", "refit", "icp")
    );
    assert!(icp.rte_mean_m < refit.rte_mean_m, "{:?}", report.ablation);
}

/// The global vote (no prior) must survive dropped frames: simulated urban sweeps ~4 m and
/// ~8 m apart on the built-in route register from the coarse global bins (re-fit within
/// 0.6 m / 5 deg) and ICP polishes to 5 cm / 0.2 deg. With the fine prior bins the raw peak
/// of such pairs held 1 vote (KITTI 00 step-10 odometry: 83 % drift; now 0.07 %).
#[cfg(feature = "sim")]
#[test]
fn global_vote_registers_sweeps_metres_apart() {
    let cfg = Config::default();
    let spec = houghlo::sim::SimSpec::preset(houghlo::sim::ScenePreset::Urban);
    let mut sim = houghlo::sim::Simulator::new(&spec).expect("simulator");
    let mut reg = registration(&cfg);
    let (mut a, mut b) = (Vec::new(), Vec::new());
    let (mut ps, mut pt) = (reg.new_prepared(), reg.new_prepared());
    for (i, want) in [(0usize, 4.0f64), (40, 8.0)] {
        // The first frame at least `want` metres on.
        let j = (i + 1..sim.len())
            .find(|&j| {
                (sim.pose_velo(j).translation.vector - sim.pose_velo(i).translation.vector).norm()
                    >= want
            })
            .expect("route long enough");
        let truth = sim.pose_velo(j).inverse() * sim.pose_velo(i);
        sim.sweep_into(i, &mut a);
        sim.sweep_into(j, &mut b);
        reg.prepare(&a, &mut ps);
        reg.prepare(&b, &mut pt);
        let r = reg.register(&ps, &pt, None);
        let g = r.registered().unwrap_or_else(|| panic!("{r:?}"));
        let (vr, vt) = (rre_deg(&g.refit, &truth), rte(&g.refit, &truth));
        let (fr, ft) = (rre_deg(&g.transform, &truth), rte(&g.transform, &truth));
        let v = &r.vote;
        eprintln!(
            "frames {i}->{j} ({:.1} m): vote+refit {vt:.3} m {vr:.2} deg, final {ft:.4} m {fr:.3} deg, votes {}, peak triplets {}, ratio {:.1}",
            truth.translation.vector.norm(),
            v.votes,
            v.peak_triplets,
            v.peak_ratio
        );
        assert!(vt < 0.6 && vr < 5.0, "vote {vt} m {vr} deg: {r:?}");
        assert!(ft < 0.05 && fr < 0.2, "final {ft} m {fr} deg: {r:?}");
        assert!(v.peak_triplets >= cfg.odometry.min_peak_votes, "{r:?}");
        // The vote itself is unambiguous: several triplets share the raw peak bin and it
        // stands well above the second peak (fine bins here: 1 vote, ratio 2-7).
        assert!(v.votes >= 2 && v.peak_ratio >= 5.0, "weak peak: {r:?}");
    }
}

/// `houghlo register` reports success only with the odometry's evidence (peak triplets,
/// ICP residual and inlier ratio, in `--json` as `evidence`), says in its text when a sweep
/// was cut to `capacity.max_points`, and exits non-zero without a registration. Needs
/// ../shared (skips without it).
#[cfg(feature = "cli")]
#[test]
fn register_success_needs_evidence_and_truncation_is_reported() {
    let Some(data) = crate::common::shared_data() else {
        return;
    };
    let vel = data.join("kitti-mini/sequences/00/velodyne");
    let run = |args: &[&std::ffi::OsStr]| {
        std::process::Command::new(crate::common::houghlo_bin())
            .arg("register")
            .args(args)
            .output()
            .unwrap()
    };
    let (a, b) = (vel.join("000001.bin"), vel.join("000000.bin"));
    let o = run(&[a.as_os_str(), b.as_os_str(), "--json".as_ref()]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let j: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
    assert_eq!(j["success"], true);
    let e = &j["evidence"];
    assert!(e["peak_triplets"].as_u64().unwrap() >= e["min_peak_votes"].as_u64().unwrap());
    assert!(e["icp_inlier_ratio"].as_f64().unwrap() >= 0.5, "{e}");
    assert!(e["icp_observability"].as_f64().unwrap() >= 0.2, "{e}");
    // A prior 5 m off: the prior vote finds nothing near it, or ICP takes it to the true
    // transform; it never "registers" to where the prior points.
    let t = &j["transform"];
    let mut prior: Vec<String> = (0..16).map(|k| t[k].to_string()).collect();
    prior[3] = (t[3].as_f64().unwrap() + 5.0).to_string();
    let mut args: Vec<&std::ffi::OsStr> = vec![a.as_os_str(), b.as_os_str(), "--json".as_ref()];
    args.push("--prior".as_ref());
    args.extend(prior.iter().map(|v| std::ffi::OsStr::new(v.as_str())));
    let o = run(&args);
    let jp: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
    if jp["success"] == true {
        let dx = jp["transform"][3].as_f64().unwrap() - t[3].as_f64().unwrap();
        assert!(dx.abs() < 0.2, "a wrong prior registered {dx} m off: {jp}");
    } else {
        assert!(!o.status.success());
    }
    // The transform as a prior, every entry in exponent form (as `--json` prints values
    // below 1e-5, `-3e-6`): read as numbers, not flags, it registers to the same transform.
    let exp: Vec<String> = (0..16)
        .map(|k| format!("{:e}", t[k].as_f64().unwrap()))
        .collect();
    assert!(
        exp.iter().any(|v| v.starts_with('-') && v.contains("e-")),
        "{exp:?}"
    );
    let mut args: Vec<&std::ffi::OsStr> = vec![a.as_os_str(), b.as_os_str(), "--json".as_ref()];
    args.push("--prior".as_ref());
    args.extend(exp.iter().map(|v| std::ffi::OsStr::new(v.as_str())));
    let o = run(&args);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let je: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
    let dx = je["transform"][3].as_f64().unwrap() - t[3].as_f64().unwrap();
    assert!(je["success"] == true && dx.abs() < 0.05, "{je}");
    // Random bytes: no registration, a non-zero exit naming why.
    let dir = tempfile::tempdir().unwrap();
    let junk = dir.path().join("junk.bin");
    let mut x: u32 = 12345;
    let bytes: Vec<u8> = (0..16_000)
        .map(|_| {
            x = x.wrapping_mul(1_664_525).wrapping_add(1_013_904_223);
            (x >> 24) as u8
        })
        .collect();
    std::fs::write(&junk, bytes).unwrap();
    let o = run(&[junk.as_os_str(), b.as_os_str()]);
    assert!(!o.status.success());
    assert!(String::from_utf8_lossy(&o.stderr).contains("registration failed"));
    // A capacity below the sweep's size: the text says how much was used.
    let cfg = dir.path().join("small.toml");
    std::fs::write(&cfg, "[capacity]\nmax_points = 60000\n").unwrap();
    let o = run(&[
        a.as_os_str(),
        b.as_os_str(),
        "--config".as_ref(),
        cfg.as_os_str(),
    ]);
    let out = String::from_utf8_lossy(&o.stdout);
    assert!(
        out.contains("source: only the first 60000 of") && out.contains("capacity.max_points"),
        "{out}"
    );
}

/// Ground and one smooth wall leave the translation along the wall free: the vote has a
/// peak (the same cloud) and ICP fits it perfectly, yet the motion along the wall is
/// arbitrary, so `register` must not call it a registration.
#[cfg(feature = "cli")]
#[test]
fn register_refuses_a_pair_whose_geometry_leaves_a_translation_free() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("wall.bin");
    let mut x: u64 = 7;
    let mut uni = |lo: f32, hi: f32| {
        x = x
            .wrapping_mul(6364136223846793005)
            .wrapping_add(1442695040888963407);
        lo + (hi - lo) * ((x >> 40) as f32 / (1u64 << 24) as f32)
    };
    let mut points = Vec::new();
    for _ in 0..50_000 {
        points.push([
            uni(-40.0, 40.0),
            uni(-8.0, 5.0),
            -1.7 + uni(-0.01, 0.01),
            0.5,
        ]);
    }
    // The ground alone has no descriptor at all (horizontal keypoints get none).
    let plane = dir.path().join("plane.bin");
    houghlo::kitti::write_bin(&plane, &points).unwrap();
    let o = std::process::Command::new(crate::common::houghlo_bin())
        .arg("register")
        .args([&plane, &plane])
        .output()
        .unwrap();
    assert!(!o.status.success());
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(
        err.contains("registration failed: fewer than 3 correspondences"),
        "{err}"
    );
    for _ in 0..30_000 {
        points.push([
            uni(-40.0, 40.0),
            5.0 + uni(-0.01, 0.01),
            uni(-1.7, 3.0),
            0.5,
        ]);
    }
    houghlo::kitti::write_bin(&path, &points).unwrap();
    let o = std::process::Command::new(crate::common::houghlo_bin())
        .args(["register", "--json"])
        .args([&path, &path])
        .output()
        .unwrap();
    assert!(!o.status.success());
    let j: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
    let e = &j["evidence"];
    assert_eq!(j["success"], false, "{j}");
    // Everything else backs it: the peak, the residual, the matched fraction.
    assert!(
        e["peak_triplets"].as_u64() >= e["min_peak_votes"].as_u64(),
        "{e}"
    );
    assert!(e["icp_residual"].as_f64().unwrap() < 0.05, "{e}");
    assert!(e["icp_inlier_ratio"].as_f64().unwrap() >= 0.5, "{e}");
    assert!(e["icp_observability"].as_f64().unwrap() < 0.01, "{e}");
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(
        err.contains("translation observability 0.000 (at least 0.05)"),
        "{err}"
    );
}

/// `recall --refine none --diagnose`: the mode is accepted, the diagnostics measure the
/// truth (inliers, the truth's bin at the peak on easy pairs), and without `--diagnose` the JSON has no `diagnostics` field (the
/// existing records are a contract). An unknown mode is refused by name. Needs ../shared.
#[cfg(feature = "cli")]
#[test]
fn recall_refine_flag_and_diagnostics() {
    let Some(data) = common::shared_data() else {
        return;
    };
    let dir = data.join("kitti-trajectories");
    let run = |extra: &[&str]| {
        let o = std::process::Command::new(common::houghlo_bin())
            .args(["recall", "--trajectories", dir.to_str().unwrap()])
            .args([
                "--seqs",
                "00",
                "--frames",
                "120",
                "--pairs-per-seq",
                "2",
                "--json",
            ])
            .args(extra)
            .output()
            .unwrap();
        let err = String::from_utf8_lossy(&o.stderr).to_string();
        (
            o.status.success(),
            String::from_utf8_lossy(&o.stdout).to_string(),
            err,
        )
    };
    let (ok, out, err) = run(&["--refine", "none", "--diagnose"]);
    assert!(ok, "{err}");
    let v: serde_json::Value = serde_json::from_str(&out).unwrap();
    let recs = v["records"].as_array().unwrap();
    assert_eq!(recs.len(), 2);
    for r in recs {
        let d = &r["diagnostics"];
        assert!(d["true_inliers"].as_u64().unwrap() > 20, "{d}");
        assert!(d["inlier_ratio"].as_f64().unwrap() > 0.005, "{d}");
        assert!(d["truth"]["peak_distance"].as_u64().unwrap() <= 1, "{d}");
        assert!(d["truth"]["near_votes"].as_u64().unwrap() >= 10, "{d}");
    }
    let (ok, out, err) = run(&[]);
    assert!(ok, "{err}");
    let v: serde_json::Value = serde_json::from_str(&out).unwrap();
    assert!(v["records"][0].get("diagnostics").is_none(), "{out}");
    let (ok, _, err) = run(&["--refine", "blur"]);
    assert!(!ok && err.contains("--refine"), "{err}");
}

/// The shipped learned weights load, are trained (not the raw-vote start), and on hard
/// pairs they were not trained on (simulated urban sweeps along KITTI 06 and 07, 20
/// protocol pairs >= 30 m apart spread over each, seed 0, the default graph-sampled
/// global vote, the top peak alone: no verification of other peaks) they rank a bin at
/// the truth first in clearly more of the pairs whose candidates hold it than raw votes
/// do, and their peak's bin centre (the refiner's own output, before re-fit and ICP)
/// registers clearly more pairs. Needs ../shared.
#[cfg(feature = "sim")]
#[test]
fn learned_refinement_beats_raw_votes_on_hard_pairs() {
    use houghlo::hough::{LearnedScorer, RefineMode};
    use houghlo::learned::{TrainOptions, collect, top1};
    let shipped = houghlo::learned::load(None).expect("shipped weights");
    assert_ne!(shipped, LearnedScorer::raw_votes());
    let Some(data) = common::shared_data() else {
        return;
    };
    let dir = data.join("kitti-trajectories");
    let names = ["06".to_string(), "07".to_string()];
    let seqs = houghlo::recall::Sequence::from_dir(&dir, &names).expect("seqs 06, 07");
    let mut cfg = Config::default();
    cfg.refine.hypotheses = 1;
    let opts = TrainOptions {
        seqs: seqs.clone(),
        min_dists: vec![30.0],
        pairs_per_seq: 20,
        presets: vec![houghlo::sim::ScenePreset::Urban],
        dynamic: 0,
        sim_seed: 0,
    };
    let pairs = collect(&cfg, &opts, |_| {}).expect("votes");
    let raw = LearnedScorer::raw_votes();
    let (t_raw, t_learned) = (
        top1(&pairs, |x| raw.logit(x)),
        top1(&pairs, |x| shipped.logit(x)),
    );
    eprintln!("top-1 at the truth: raw votes {t_raw:.3}, learned {t_learned:.3}");
    let recall = houghlo::recall::Options {
        pairs_per_seq: Some(20),
        min_dist: 30.0,
        ..Default::default()
    };
    let peaks_at_truth = |mode: RefineMode| {
        let mut cfg = cfg.clone();
        cfg.hough.set_refine(mode);
        let r = houghlo::recall::run(&cfg, &seqs, &recall, |_| {}).expect("recall run");
        let ok = r.records.iter().filter(|p| p.bin_centre.success).count();
        let fin = r.records.iter().filter(|p| p.final_.success).count();
        eprintln!("{mode:?}: bin centre {ok}, final {fin} of {}", r.pairs);
        ok
    };
    let (none, learned) = (
        peaks_at_truth(RefineMode::None),
        peaks_at_truth(RefineMode::Learned),
    );
    assert!(
        t_learned >= t_raw + 0.1,
        "top-1: learned {t_learned}, raw votes {t_raw}"
    );
    assert!(
        learned >= none + 3,
        "bin centre: learned {learned}, raw votes {none}"
    );
}

/// Pairs ~30 m apart along streets of like facades (simulated urban sweeps along KITTI
/// 06, seed 0, no prior) whose top Hough peak lies at the wrong place along the street
/// (the bin centre ~30 m from the truth, the rotation right): verifying the best 4
/// distinct peaks (`refine.hypotheses`, the default) registers at least 3 of the 4, the
/// top peak alone at most 1. Needs ../shared.
#[cfg(feature = "sim")]
#[test]
fn verifying_distinct_peaks_rescues_pairs_the_top_peak_puts_along_the_street() {
    use houghlo::sim::{SimSpec, Simulator};
    let Some(data) = common::shared_data() else {
        return;
    };
    let dir = data.join("kitti-trajectories");
    let seqs = houghlo::recall::Sequence::from_dir(&dir, &["06".to_string()]).expect("seq 06");
    let mut spec = SimSpec::kitti(&seqs[0].poses, seqs[0].calib.clone());
    spec.config = houghlo::sim::SimConfig::preset(houghlo::sim::ScenePreset::Urban);
    let mut sim = Simulator::new(&spec).expect("simulator");
    let pairs = [(27, 52), (263, 353), (492, 514), (583, 605)];
    let successes = |hypotheses: usize, sim: &mut Simulator| {
        let mut cfg = Config::default();
        cfg.refine.hypotheses = hypotheses;
        let mut reg = Registration::new(&cfg).unwrap();
        let (mut ps, mut pt) = (reg.new_prepared(), reg.new_prepared());
        let (mut a, mut b) = (Vec::new(), Vec::new());
        let mut ok = 0;
        for &(i, j) in &pairs {
            sim.sweep_into(i, &mut a);
            sim.sweep_into(j, &mut b);
            let truth = sim.pose_velo(j).inverse() * sim.pose_velo(i);
            assert!(truth.translation.vector.norm() > 29.0, "{i}-{j}");
            let r = reg.pool().install(|| {
                reg.prepare(&a, &mut ps);
                reg.prepare(&b, &mut pt);
                reg.register(&ps, &pt, None)
            });
            let got = r.registered().expect("a transform").transform;
            let (e_t, e_r) = (rte(&got, &truth), rre_deg(&got, &truth));
            eprintln!(
                "hypotheses {hypotheses}: {i}-{j} rte {e_t:.2} m rre {e_r:.2} deg, won {}",
                r.vote.hypothesis
            );
            assert!(r.vote.hypotheses as usize <= hypotheses, "{:?}", r.vote);
            ok += (e_t < 0.6 && e_r < 5.0) as usize;
        }
        ok
    };
    let top_only = successes(1, &mut sim);
    let verified = successes(4, &mut sim);
    assert!(top_only <= 1, "top peak alone: {top_only} of 4");
    assert!(verified >= 3, "4 distinct peaks verified: {verified} of 4");
}
