//! Front-end benchmarks on the real KITTI frame 000000 (+ 000001 as the target), 2 rayon
//! threads: crop + voxel grid, normals, FPFH per keypoint mode, matching (blocked brute
//! force vs kiddo in 33-D, and prior-gated), and the 3x3 eigen-solve (closed form vs
//! nalgebra). `cargo bench --bench frontend`. Skips the KITTI groups when the shared data
//! is absent.

use std::hint::black_box;
use std::path::PathBuf;

use criterion::{Criterion, criterion_group, criterion_main};
use houghlo::cloud::{Cloud, Preprocessor, smallest_eigenvector};
use houghlo::config::KeypointMode;
use houghlo::features::{FeatureSet, FpfhExtractor};
use houghlo::matching::Matcher;
use houghlo::{Config, RawPoint};
use kiddo::{ImmutableKdTree, SquaredEuclidean};
use nalgebra::{Isometry3, Matrix3};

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

fn eigen(c: &mut Criterion) {
    let mats: Vec<Matrix3<f64>> = (0..1000)
        .map(|k| {
            let m = Matrix3::from_fn(|i, j| ((k * 7 + i * 3 + j) as f64 * 0.37).sin());
            m * m.transpose()
        })
        .collect();
    c.bench_function("eigen3/closed_form x1000", |b| {
        b.iter(|| {
            for m in &mats {
                black_box(smallest_eigenvector(black_box(m)));
            }
        })
    });
    c.bench_function("eigen3/nalgebra_symmetric_eigen x1000", |b| {
        b.iter(|| {
            for m in &mats {
                let e = black_box(m).symmetric_eigen();
                black_box(e.eigenvectors.column(e.eigenvalues.imin()).into_owned());
            }
        })
    });
}

fn prepare(cfg: &Config, raw: &[RawPoint]) -> (Cloud, FeatureSet) {
    let mut pre = Preprocessor::new(cfg);
    let mut cloud = pre.new_cloud();
    pre.run(raw, &mut cloud);
    let mut fx = FpfhExtractor::new(cfg);
    let mut fs = fx.new_features();
    fx.compute(&cloud, &mut fs);
    (cloud, fs)
}

fn kitti(c: &mut Criterion) {
    let (Some(src), Some(tgt)) = (frame(0), frame(1)) else {
        return;
    };
    // The global pool with 2 threads (criterion's state is not `Send`, so no `install`).
    // Ignore the error if another group already built it.
    let _ = rayon::ThreadPoolBuilder::new()
        .num_threads(2)
        .build_global();
    {
        let cfg = Config::default();
        let mut pre = Preprocessor::new(&cfg);
        let mut cloud = pre.new_cloud();
        c.bench_function("kitti/crop+voxel", |b| {
            b.iter(|| pre.voxelize(black_box(&src), &mut cloud))
        });
        c.bench_function("kitti/normals", |b| {
            b.iter(|| pre.estimate_normals(&mut cloud))
        });
        for (name, mode, kv) in [
            ("grid3v", KeypointMode::Grid, 3.0),
            ("grid2v", KeypointMode::Grid, 2.0),
            ("all", KeypointMode::All, 2.0),
        ] {
            let mut cfg = cfg.clone();
            cfg.features.keypoints = mode;
            cfg.features.keypoint_voxel = kv;
            let mut fx = FpfhExtractor::new(&cfg);
            let mut fs = fx.new_features();
            c.bench_function(&format!("kitti/fpfh_{name}"), |b| {
                b.iter(|| fx.compute(&cloud, &mut fs))
            });
        }
        let mut cfg = cfg.clone();
        cfg.features.keypoints = KeypointMode::Grid;
        cfg.features.keypoint_voxel = 3.0;
        let (_, fs) = prepare(&cfg, &src);
        let (_, ft) = prepare(&cfg, &tgt);
        let mut m = Matcher::new(&cfg);
        let mut out = m.new_correspondences();
        let mut g = c.benchmark_group("kitti/match_grid3v");
        g.sample_size(10);
        g.bench_function("blocked_brute_force", |b| {
            b.iter(|| m.global(&fs, &ft, &mut out))
        });
        g.bench_function("kiddo_33d_both_ways", |b| {
            b.iter(|| {
                let ts = ImmutableKdTree::<f32, 33>::new_from_slice(&ft.desc).unwrap();
                let tt = ImmutableKdTree::<f32, 33>::new_from_slice(&fs.desc).unwrap();
                let mut acc = 0u64;
                for q in &fs.desc {
                    acc += ts
                        .query(q)
                        .nearest_one::<SquaredEuclidean<f32>>()
                        .execute()
                        .item as u64;
                }
                for q in &ft.desc {
                    acc += tt
                        .query(q)
                        .nearest_one::<SquaredEuclidean<f32>>()
                        .execute()
                        .item as u64;
                }
                black_box(acc)
            })
        });
        g.bench_function("prior_gated", |b| {
            b.iter(|| m.with_prior(&fs, &ft, &Isometry3::identity(), &mut out))
        });
        g.finish();
    }
}

criterion_group!(benches, eigen, kitti);
criterion_main!(benches);
