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
    // Compensated sweeps, and raw ones with per-point times (both deskew passes run).
    for raw in [false, true] {
        let n = steady_state_allocations(raw);
        assert_eq!(n, 0, "{n} allocations in steady state (raw sweeps: {raw})");
    }
}

fn steady_state_allocations(raw: bool) -> u64 {
    let spec = SimSpec {
        frames: Some(40),
        ..SimSpec::preset(ScenePreset::Urban)
    }
    .raw(raw);
    let mut sim = Simulator::new(&spec).unwrap();
    let (sweeps, times): (Vec<Vec<[f32; 4]>>, Vec<Vec<f32>>) = (0..sim.len())
        .map(|i| {
            let mut b = Vec::with_capacity(sim.max_points());
            sim.sweep_into(i, &mut b);
            (b, sim.times().to_vec())
        })
        .unzip();
    let stamps: Vec<u64> = (0..sim.len()).map(|i| sim.stamp_ns(i)).collect();
    let mut odo = Odometry::new(&Config::default()).unwrap();
    // The rayon pool starts its threads (and allocates) on first use: warm it up too.
    let warm = 6;
    let push = |i: usize, odo: &mut Odometry| {
        let s = Sweep::new(i as u64, stamps[i], &sweeps[i]);
        if raw {
            assert_eq!(times[i].len(), sweeps[i].len());
            odo.push(&s.with_times(&times[i]))
        } else {
            odo.push(&s)
        }
    };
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
            let e = push(i, odo);
            assert!(!raw || e.health.deskew != houghlo::deskew::Deskewed::No);
        }
        odo.push(&Sweep::new(
            99,
            stamps[sweeps.len() - 1] + 100_000_000,
            &empty,
        ));
        houghlo::alloc::snapshot().since(&before)
    });
    counted.allocs
}
