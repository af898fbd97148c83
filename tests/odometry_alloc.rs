//! `Odometry::push` allocates nothing in steady state (a counting global allocator).
//!
//! Its own test binary: the global allocator counts every allocation of the process, so
//! nothing else may run while the window is measured (one test in this file).
// Simulated sweeps.
#![cfg(feature = "sim")]

use houghlo::odometry::Odometry;
use houghlo::sim::{ScenePreset, SimSpec, Simulator};
use houghlo::{Config, Sweep};

#[global_allocator]
static GLOBAL: houghlo::alloc::CountingAlloc = houghlo::alloc::CountingAlloc;

#[test]
fn steady_state_push_allocates_nothing() {
    let mut spec = SimSpec::preset(ScenePreset::Urban);
    spec.frames = Some(40);
    let mut sim = Simulator::new(&spec).unwrap();
    let sweeps: Vec<Vec<[f32; 4]>> = (0..sim.len())
        .map(|i| {
            let mut b = Vec::with_capacity(sim.max_points());
            sim.sweep_into(i, &mut b);
            b
        })
        .collect();
    let stamps: Vec<u64> = (0..sim.len()).map(|i| sim.stamp_ns(i)).collect();
    let mut odo = Odometry::new(&Config::default()).unwrap();
    // The rayon pool starts its threads (and allocates) on first use: warm it up too.
    let warm = 6;
    let push =
        |i: usize, odo: &mut Odometry| odo.push(&Sweep::new(i as u64, stamps[i], &sweeps[i]));
    // 34 measured sweeps: more than the 63 / 3 cross-thread jobs after which rayon's
    // injector queue would allocate if a stage handed work across threads.
    let pool = odo.pool();
    let counted = pool.install(|| {
        let odo = &mut odo;
        for i in 0..warm {
            push(i, odo);
        }
        // An empty sweep takes the degenerate path: it must not allocate either.
        let empty: [[f32; 4]; 0] = [];
        let before = houghlo::alloc::snapshot();
        for i in warm..sweeps.len() {
            push(i, odo);
        }
        odo.push(&Sweep::new(
            99,
            stamps[sweeps.len() - 1] + 100_000_000,
            &empty,
        ));
        houghlo::alloc::snapshot().since(&before)
    });
    let n = counted.allocs;
    assert_eq!(
        n,
        0,
        "{n} allocations in {} steady-state sweeps",
        sweeps.len() - warm + 1
    );
}
