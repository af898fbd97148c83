//! The front end (crop + voxel grid + normals + FPFH + both matching modes) allocates
//! nothing once warmed up: a counting global allocator around `System` sees zero
//! allocations in the third sweep. One test only in this binary, so no other test thread
//! allocates while it counts.

mod common;

use houghlo::cloud::Preprocessor;
use houghlo::features::FpfhExtractor;
use houghlo::matching::Matcher;
use houghlo::{Config, RawPoint};
use nalgebra::Isometry3;

#[global_allocator]
static GLOBAL: houghlo::alloc::CountingAlloc = houghlo::alloc::CountingAlloc;

/// Sweeps to replay: the KITTI frames when present, else a synthetic street (so the test
/// always runs).
fn sweeps() -> Vec<Vec<RawPoint>> {
    if let Some(data) = common::shared_data() {
        let dir = data.join("kitti-mini/sequences/00/velodyne");
        let frames: Vec<_> = (0..3)
            .map(|i| houghlo::kitti::read_bin(&dir.join(format!("{i:06}.bin"))))
            .collect();
        if frames.iter().all(|f| f.is_ok()) {
            return frames.into_iter().map(|f| f.unwrap().0).collect();
        }
    }
    (0..3)
        .map(|k| {
            let mut pts = Vec::new();
            for i in 0..300 {
                for j in 0..100 {
                    let x = -30.0 + 0.2 * i as f32 - 0.7 * k as f32;
                    let y = -10.0 + 0.2 * j as f32;
                    pts.push([x, y, -1.7 + 0.05 * (x * 0.3).sin(), 0.0]);
                    if j % 10 == 0 {
                        pts.push([x, 8.0 + 0.3 * (x * 0.2).cos(), -1.7 + 0.02 * j as f32, 0.0]);
                    }
                }
            }
            pts
        })
        .collect()
}

#[test]
fn front_end_allocates_nothing_after_warm_up() {
    let sweeps = sweeps();
    let cfg = Config::default();
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(2)
        .build()
        .unwrap();
    let mut pre = Preprocessor::new(&cfg);
    let mut fx = FpfhExtractor::new(&cfg);
    let mut matcher = Matcher::new(&cfg);
    let (mut cloud, mut prev_cloud) = (pre.new_cloud(), pre.new_cloud());
    let (mut feats, mut prev_feats) = (fx.new_features(), fx.new_features());
    let mut corr = matcher.new_correspondences();
    let prior = Isometry3::translation(0.7, 0.0, 0.0);
    let mut counts = Vec::new();
    for round in 0..2 {
        for sweep in &sweeps {
            let before = houghlo::alloc::snapshot();
            pool.install(|| {
                pre.run(sweep, &mut cloud);
                fx.compute(&cloud, &mut feats);
                if !prev_feats.is_empty() {
                    matcher.global(&feats, &prev_feats, &mut corr);
                    matcher.with_prior(&feats, &prev_feats, &prior, &mut corr);
                }
            });
            counts.push(houghlo::alloc::snapshot().since(&before).allocs);
            std::mem::swap(&mut cloud, &mut prev_cloud);
            std::mem::swap(&mut feats, &mut prev_feats);
            assert!(!corr.is_empty() || round == 0);
        }
    }
    // Warm-up: the first two sweeps (rayon's worker deques, the first matching). After
    // that every sweep must allocate nothing.
    eprintln!("allocations per sweep: {counts:?}");
    assert!(
        counts[2..].iter().all(|&c| c == 0),
        "allocations per sweep: {counts:?}"
    );
}
