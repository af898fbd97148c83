//! The loop-closure back end allocates nothing per sweep in steady state: keyframe
//! selection, the copy into the store, the Scan Context, the candidate search and the
//! verifying global vote (a counting global allocator). Only an accepted closure's pose
//! graph allocates; the candidates here are all refused (an evidence threshold no pair
//! meets), so the graph never runs.
//!
//! On the odometry's thread and on its own ([`Background`]). Its own test binary: the
//! global allocator counts every allocation of the process (one test in this file).
#![cfg(feature = "sim")]

use houghlo::odometry::Odometry;
use houghlo::sim::{ScenePreset, SimSpec, Simulator};
use houghlo::slam::{Background, Backpressure, LoopClosure};
use houghlo::{Config, Sweep};

#[global_allocator]
static GLOBAL: houghlo::alloc::CountingAlloc = houghlo::alloc::CountingAlloc;

#[test]
fn steady_state_keyframes_candidates_and_verification_allocate_nothing() {
    let spec = SimSpec {
        frames: Some(40),
        ..SimSpec::preset(ScenePreset::Urban)
    };
    let mut sim = Simulator::new(&spec).unwrap();
    let sweeps: Vec<Vec<[f32; 4]>> = (0..sim.len())
        .map(|i| {
            let mut b = Vec::with_capacity(sim.max_points());
            sim.sweep_into(i, &mut b);
            b
        })
        .collect();
    let stamps: Vec<u64> = (0..sim.len()).map(|i| sim.stamp_ns(i)).collect();
    let mut cfg = Config::default();
    let l = &mut cfg.r#loop;
    l.enabled = true;
    // Every older keyframe a candidate, verified, and refused.
    l.skip_recent = 1;
    l.gate_base = 1000.0;
    l.max_descriptor_distance = 1.0;
    l.min_peak_votes = 1_000_000_000;
    l.keyframe_distance = 1.0;
    let mut odo = Odometry::new(&cfg).unwrap();
    let mut lc = LoopClosure::with_pool(&cfg, odo.pool()).unwrap();
    let warm = 6;
    let pool = odo.pool();
    let (counted, report) = pool.install(|| {
        let counted = allocations(warm, sweeps.len(), |i| {
            let e = odo.push(&Sweep::new(i as u64, stamps[i], &sweeps[i]));
            lc.observe(i, &e.pose, odo.last_cloud());
        });
        (counted, lc.report())
    });
    assert!(
        report.keyframes > 10 && report.candidates > 10 && report.accepted == 0,
        "{report:?}"
    );
    assert_eq!(counted.allocs, 0, "{counted:?} allocations; {report:?}");

    // The same on its own thread (`Background`, waited for as `replay` runs it): the
    // hand-over on the odometry thread and the back end's work on its pool allocate
    // nothing either, up to the back end's last keyframe.
    let mut odo = Odometry::new(&cfg).unwrap();
    let mut bg = Background::spawn(&cfg, Backpressure::Wait).unwrap();
    let pool = odo.pool();
    // A longer warm-up: each thread's first wait on a channel makes its waiting context.
    let counted = pool.install(|| {
        allocations(2 * warm, sweeps.len(), |i| {
            let e = odo.push(&Sweep::new(i as u64, stamps[i], &sweeps[i]));
            bg.observe(i, &e.pose, odo.last_cloud());
        })
    });
    let (lc, handover) = bg.finish().unwrap();
    let report = lc.report();
    assert!(
        report.keyframes > 10 && report.candidates > 10 && handover.keyframes_dropped == 0,
        "{report:?}"
    );
    assert_eq!(counted.allocs, 0, "{counted:?} allocations; {report:?}");
}

/// Runs `step` on sweeps `0..n` and counts the process's allocations from sweep `warm` on.
fn allocations(warm: usize, n: usize, mut step: impl FnMut(usize)) -> houghlo::alloc::Counts {
    for i in 0..warm {
        step(i);
    }
    let before = houghlo::alloc::snapshot();
    for i in warm..n {
        step(i);
    }
    houghlo::alloc::snapshot().since(&before)
}
