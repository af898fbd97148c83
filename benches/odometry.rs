//! Whole `Odometry::push` (prepare, vote, ICP, map update) on 2 rayon threads
//! (`threads = 2`): on the real kitti-mini frames (frame 1 pushed after frame 0, and
//! frame 2 after frames 0-1) and streaming over simulated urban sweeps. Only `push` is
//! timed (`iter_custom`); loading, resets and the untimed history pushes are outside.
//! `cargo bench --bench odometry`. The KITTI part is skipped when the shared data is absent.

use std::path::PathBuf;
use std::time::{Duration, Instant};

use criterion::Criterion;
use houghlo::odometry::Odometry;
use houghlo::sim::{ScenePreset, SimSpec, Simulator};
use houghlo::{Config, RawPoint, Sweep};

fn config() -> Config {
    Config {
        threads: 2,
        ..Config::default()
    }
}

fn kitti_frames() -> Option<Vec<Vec<RawPoint>>> {
    let dir = std::env::var_os("HOUGHLO_SHARED_DATA")
        .map(PathBuf::from)
        .unwrap_or_else(|| PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../shared/data"));
    let mut frames = Vec::new();
    for i in 0..3 {
        let path = dir.join(format!("kitti-mini/sequences/00/velodyne/{i:06}.bin"));
        match houghlo::kitti::read_bin(&path) {
            Ok((pts, _)) => frames.push(pts),
            Err(e) => {
                eprintln!("SKIP odometry kitti benches: {e}");
                return None;
            }
        }
    }
    Some(frames)
}

fn sweep(points: &[RawPoint], i: usize) -> Sweep<'_> {
    Sweep::new(i as u64, i as u64 * 100_000_000, points)
}

fn bench_kitti(c: &mut Criterion) {
    let Some(frames) = kitti_frames() else {
        return;
    };
    let mut odo = Odometry::new(&config()).expect("odometry");
    for k in 1..3 {
        c.bench_function(&format!("odometry_push/kitti-mini frame {k}"), |b| {
            b.iter_custom(|iters| {
                let mut total = Duration::ZERO;
                for _ in 0..iters {
                    odo.reset();
                    for (i, f) in frames.iter().enumerate().take(k) {
                        odo.push(&sweep(f, i));
                    }
                    let t = Instant::now();
                    std::hint::black_box(odo.push(&sweep(&frames[k], k)));
                    total += t.elapsed();
                }
                total
            })
        });
    }
}

fn bench_sim(c: &mut Criterion) {
    let mut spec = SimSpec::preset(ScenePreset::Urban);
    spec.frames = Some(60);
    let mut sim = Simulator::new(&spec).expect("simulator");
    let sweeps: Vec<Vec<RawPoint>> = (0..sim.len())
        .map(|i| {
            let mut b = Vec::with_capacity(sim.max_points());
            sim.sweep_into(i, &mut b);
            b
        })
        .collect();
    let stamps: Vec<u64> = (0..sim.len()).map(|i| sim.stamp_ns(i)).collect();
    let mut odo = Odometry::new(&config()).expect("odometry");
    // Streams through the drive; at its end the odometry restarts, and the first sweeps
    // after a restart (no map yet) are pushed untimed.
    let warm = 3;
    let mut next = 0usize;
    c.bench_function("odometry_push/sim urban stream", |b| {
        b.iter_custom(|iters| {
            let mut total = Duration::ZERO;
            for _ in 0..iters {
                if next == 0 || next == sweeps.len() {
                    odo.reset();
                    for i in 0..warm {
                        odo.push(&Sweep {
                            stamp_ns: stamps[i],
                            ..sweep(&sweeps[i], i)
                        });
                    }
                    next = warm;
                }
                let s = Sweep {
                    stamp_ns: stamps[next],
                    ..sweep(&sweeps[next], next)
                };
                let t = Instant::now();
                std::hint::black_box(odo.push(&s));
                total += t.elapsed();
                next += 1;
            }
            total
        })
    });
}

fn main() {
    let mut c = Criterion::default()
        .sample_size(20)
        .warm_up_time(Duration::from_secs(2))
        .measurement_time(Duration::from_secs(8))
        .configure_from_args();
    bench_kitti(&mut c);
    bench_sim(&mut c);
    c.final_summary();
}
