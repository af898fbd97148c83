//! Registration benchmarks, 2 rayon threads (`threads`): closed-form triplet
//! transform vs SVD Kabsch, and on the real kitti-mini frames a per-stage table (median of
//! repeated runs) for the global pair and the odometry step (prior, target prepared by the
//! previous step), the global vote's time per refinement mode (the scoring of its
//! candidates), plus the ablation rows (bin centre / + re-fit / + ICP) against the ICP
//! references of DESIGN.md. `cargo bench --bench registration`. The KITTI part is skipped
//! when the shared data is absent.

use std::hint::black_box;
use std::path::PathBuf;

use criterion::Criterion;
use houghlo::geometry::{Pose, kabsch_svd, pose_from, rre_deg, rte, triplet_transform};
use houghlo::hough::RefineMode;
use houghlo::registration::{Registered, Registration, RegistrationReport};
use houghlo::{Config, RawPoint};
use nalgebra::{Matrix3, Point3, Vector3};

fn frame(i: usize) -> Option<Vec<RawPoint>> {
    let dir = std::env::var_os("HOUGHLO_SHARED_DATA")
        .map(PathBuf::from)
        .unwrap_or_else(|| PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../shared/data"));
    let path = dir.join(format!("kitti-mini/sequences/00/velodyne/{i:06}.bin"));
    match houghlo::kitti::read_bin(&path) {
        Ok((pts, _)) => Some(pts),
        Err(e) => {
            eprintln!("SKIP kitti benches: {e}");
            None
        }
    }
}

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

fn median(v: &mut [f64]) -> f64 {
    v.sort_by(f64::total_cmp);
    v[v.len() / 2]
}

fn stage_table(name: &str, runs: &[RegistrationReport], prepare: &[f64]) {
    let col = |f: &dyn Fn(&RegistrationReport) -> f64| {
        let mut v: Vec<f64> = runs.iter().map(f).collect();
        median(&mut v)
    };
    let mut p = prepare.to_vec();
    println!(
        "{name}: median of {} runs (ms): prepare {:.1} | matching {:.1} | voting {:.1} | refit {:.1} | icp {:.1} | register total {:.1}",
        runs.len(),
        median(&mut p),
        col(&|r| r.time_ms.matching),
        col(&|r| r.time_ms.voting),
        col(&|r| r.time_ms.refit),
        col(&|r| r.time_ms.icp),
        col(&|r| r.time_ms.total),
    );
}

fn kitti_report() {
    let (Some(f0), Some(f1), Some(f2)) = (frame(0), frame(1), frame(2)) else {
        return;
    };
    let frames = [f0, f1, f2];
    let cfg = Config::default();
    let mut reg = Registration::new(&cfg).unwrap();
    let mut src = reg.new_prepared();
    let mut tgt = reg.new_prepared();
    // Global pair 1 -> 0.
    let mut runs = Vec::new();
    let mut prep = Vec::new();
    reg.prepare(&frames[0], &mut tgt);
    for _ in 0..7 {
        reg.prepare(&frames[1], &mut src);
        prep.push(src.prepare_ms);
        runs.push(reg.register(&src, &tgt, None));
    }
    stage_table("global 1->0", &runs, &prep);
    refine_report(&frames);
    let mut total: Vec<f64> = runs
        .iter()
        .zip(&prep)
        .map(|(r, p)| r.time_ms.total + 2.0 * p)
        .collect();
    println!(
        "global pair incl. preparing both sweeps: median {:.1} ms",
        median(&mut total)
    );
    // Odometry step: prepare the new sweep, register with the constant-velocity prior
    // (here the reference of the previous step) against the already-prepared previous sweep.
    let mut runs = Vec::new();
    let mut prep = Vec::new();
    reg.prepare(&frames[1], &mut tgt);
    for _ in 0..7 {
        reg.prepare(&frames[2], &mut src);
        prep.push(src.prepare_ms);
        runs.push(reg.register(&src, &tgt, Some(&reference(0))));
    }
    stage_table("odometry step 2->1 (prior)", &runs, &prep);
    let mut step: Vec<f64> = runs
        .iter()
        .zip(&prep)
        .map(|(r, p)| r.time_ms.total + p)
        .collect();
    println!(
        "odometry step incl. preparing the new sweep: median {:.1} ms",
        median(&mut step)
    );
    let t = runs.last().unwrap().transform_or(&Pose::identity());
    println!(
        "  odometry step error vs reference: RRE {:.3} deg RTE {:.3} m",
        rre_deg(&t, &reference(1)),
        rte(&t, &reference(1))
    );
    // Ablation: the three stages, errors against the references (no prior).
    println!("ablation (no prior), error vs ICP reference: RRE deg / RTE m");
    let pairs = [
        (1, 0, reference(0)),
        (2, 1, reference(1)),
        (2, 0, reference(0) * reference(1)),
    ];
    let mut results = Vec::new();
    for &(s, t, truth) in &pairs {
        let r = reg.register_raw(&frames[s], &frames[t], None);
        let g = *r.registered().expect("kitti-mini pairs register");
        results.push((s, t, truth, g));
    }
    for (label, get) in [
        (
            "bin centre",
            (|r: &Registered| r.bin_centre) as fn(&Registered) -> Pose,
        ),
        ("+ re-fit", |r| r.refit),
        ("+ ICP", |r| r.transform),
    ] {
        let row: Vec<String> = results
            .iter()
            .map(|(s, t, truth, r)| {
                format!(
                    "{s}->{t} {:.3} / {:.3}",
                    rre_deg(&get(r), truth),
                    rte(&get(r), truth)
                )
            })
            .collect();
        println!("  {label:<10} | {}", row.join(" | "));
    }
}

/// Time of the global vote 1 -> 0 per refinement mode, the modes interleaved (21 rounds):
/// the vote's draws are the same in every mode, so the difference from `none` is the
/// scoring of the candidates.
fn refine_report(frames: &[Vec<RawPoint>]) {
    const MODES: [RefineMode; 3] = [RefineMode::None, RefineMode::Gaussian, RefineMode::Learned];
    let mut regs: Vec<Registration> = MODES
        .iter()
        .map(|&mode| {
            let mut cfg = Config::default();
            cfg.hough.set_refine(mode);
            Registration::new(&cfg).unwrap()
        })
        .collect();
    let (mut src, mut tgt) = (regs[0].new_prepared(), regs[0].new_prepared());
    regs[0].prepare(&frames[1], &mut src);
    regs[0].prepare(&frames[0], &mut tgt);
    let mut voting = vec![Vec::new(); MODES.len()];
    for _ in 0..21 {
        for (reg, v) in regs.iter_mut().zip(&mut voting) {
            v.push(reg.register(&src, &tgt, None).time_ms.voting);
        }
    }
    let none = median(&mut voting[0]);
    println!("global vote 1->0 per refinement, median of 21 interleaved runs (ms):");
    for (mode, v) in MODES.iter().zip(&mut voting) {
        let m = median(v);
        println!(
            "  {mode:<8?} | voting {m:.2} | scoring (voting - none) {:.2}",
            m - none
        );
    }
}

fn micro(c: &mut Criterion) {
    let truth = pose_from(&Vector3::new(0.1, -0.2, 0.7), &Vector3::new(3.0, 1.0, -0.5));
    let p = [
        Point3::new(1.0f32, 2.0, 0.5),
        Point3::new(-7.0, 3.0, 1.0),
        Point3::new(4.0, -9.0, 2.0),
    ];
    let q = p.map(|x| (truth * x.cast::<f64>()).cast::<f32>());
    c.bench_function("triplet_transform (closed-form Horn)", |b| {
        b.iter(|| triplet_transform(black_box(&p), black_box(&q)))
    });
    let s: Matrix3<f64> = Matrix3::new(1.0, 0.2, 0.3, -0.1, 0.9, 0.4, 0.2, -0.3, 1.1);
    c.bench_function("kabsch_svd (nalgebra SVD)", |b| {
        b.iter(|| kabsch_svd(black_box(&s)))
    });
}

fn main() {
    kitti_report();
    let mut c = Criterion::default().configure_from_args();
    micro(&mut c);
    c.final_summary();
}
