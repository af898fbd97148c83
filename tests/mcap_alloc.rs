//! `McapSource` reads a bag in order without allocating once its buffers have grown to the
//! largest chunk and message (a counting global allocator).
//!
//! Its own test binary: the global allocator counts every allocation of the process, so
//! nothing else may run while the window is measured (one test in this file).
#![cfg(feature = "mcap")]

use houghlo::RawPoint;
use houghlo::rosbag::{McapOptions, McapSource, SweepWriter};
use houghlo::source::SweepSource;
use nalgebra::Isometry3;

#[global_allocator]
static GLOBAL: houghlo::alloc::CountingAlloc = houghlo::alloc::CountingAlloc;

#[test]
fn reading_a_bag_in_order_allocates_nothing_in_steady_state() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("sweeps.mcap");
    // 60k points of 20 bytes: each sweep is more than the writer's 1 MB chunk, so every
    // sweep read decompresses a chunk.
    let n = 60_000;
    let mut w = SweepWriter::create(&path, "lidar").unwrap();
    for k in 0..16u64 {
        let pts: Vec<RawPoint> = (0..n)
            .map(|i| {
                let a = i as f32 * 0.001 + k as f32;
                [10.0 * a.cos(), 10.0 * a.sin(), (i % 64) as f32 * 0.1, 0.5]
            })
            .collect();
        let times: Vec<f32> = (0..n).map(|i| i as f32 / n as f32 * 0.1 - 0.05).collect();
        w.push(k * 100_000_000, &pts, Some(&times), &Isometry3::identity())
            .unwrap();
    }
    w.finish().unwrap();
    let mut src = McapSource::open(&path, &McapOptions::default()).unwrap();
    assert_eq!(src.len(), 16);
    let mut buf = vec![[0.0f32; 4]; n];
    let mut times = vec![0.0f32; n];
    let mut read = |src: &mut McapSource, i: usize| {
        assert_eq!(src.points_in(i).unwrap(), n);
        assert_eq!(src.fill(i, &mut buf).unwrap().kept, n);
        assert_eq!(src.fill_times(i, &mut times).unwrap(), Some(n));
    };
    let bytes = std::fs::read(&path).unwrap();
    let summary = ::mcap::Summary::read(&bytes).unwrap().unwrap();
    assert!(
        summary.chunk_indexes.len() >= 16,
        "{} chunks",
        summary.chunk_indexes.len()
    );
    for i in 0..4 {
        read(&mut src, i);
    }
    let before = houghlo::alloc::snapshot();
    for i in 4..16 {
        read(&mut src, i);
    }
    let d = houghlo::alloc::snapshot().since(&before);
    assert!(houghlo::alloc::is_installed());
    assert_eq!(d.allocs, 0, "{d:?}");
    // A jump back starts a new indexed reader, which allocates: the counter counts.
    let before = houghlo::alloc::snapshot();
    read(&mut src, 1);
    assert!(houghlo::alloc::snapshot().since(&before).allocs > 0);
}
