//! `Odometry::push` allocates nothing in steady state (a counting global allocator).
//!
//! Its own test binary: the global allocator counts every allocation of the process, so
//! nothing else may run while the window is measured (one test in this file).
// Simulated sweeps.
#![cfg(feature = "sim")]

use houghlo::config::VoteWhen;
use houghlo::odometry::Odometry;
use houghlo::sim::{ScenePreset, SimSpec, Simulator};
use houghlo::{Config, Sweep};

#[global_allocator]
static GLOBAL: houghlo::alloc::CountingAlloc = houghlo::alloc::CountingAlloc;

#[test]
fn steady_state_push_allocates_nothing() {
    // Compensated sweeps, and raw ones with per-point times (both deskew passes run); a vote
    // on every sweep, and votes only when in doubt (with a jolt in the window, so a tracked
    // sweep's target gets its descriptors late and the votes run).
    // The sensor's intrinsic correction (its own pass over the raw points) on the
    // on-doubt runs.
    for vote in [VoteWhen::Always, VoteWhen::OnDoubt] {
        for raw in [false, true] {
            let offset = if vote == VoteWhen::OnDoubt { 0.2 } else { 0.0 };
            let n = steady_state_allocations(raw, vote, offset);
            assert_eq!(
                n, 0,
                "{n} allocations in steady state (raw sweeps: {raw}, vote: {vote:?}, \
                 elevation offset {offset})"
            );
        }
    }
}

fn steady_state_allocations(raw: bool, vote: VoteWhen, offset: f64) -> u64 {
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
    let mut cfg = Config::default();
    cfg.odometry.vote = vote;
    cfg.intrinsics.elevation_offset = offset;
    let mut odo = Odometry::new(&cfg).unwrap();
    // The rayon pool starts its threads (and allocates) on first use: warm it up too.
    let warm = 6;
    // With `on_doubt`, sweep 20 is skipped and the later ones take the stamps one earlier:
    // the sensor moves two intervals in one (a jolt).
    let jolt = 20;
    let sweep_at = |i: usize| match vote {
        VoteWhen::OnDoubt if i >= jolt => i + 1,
        _ => i,
    };
    let push = |i: usize, odo: &mut Odometry| {
        let k = sweep_at(i);
        let s = Sweep::new(i as u64, stamps[i], &sweeps[k]);
        if raw {
            assert_eq!(times[k].len(), sweeps[k].len());
            odo.push(&s.with_times(&times[k]))
        } else {
            odo.push(&s)
        }
    };
    // 33 measured sweeps: more than the 63 / 3 cross-thread jobs after which rayon's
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
        let mut voted = 0;
        for i in warm..sweeps.len() - 1 {
            let e = push(i, odo);
            assert!(!raw || e.health.deskew != houghlo::deskew::Deskewed::No);
            voted += usize::from(e.health.voted);
        }
        odo.push(&Sweep::new(
            99,
            stamps[sweeps.len() - 1] + 100_000_000,
            &empty,
        ));
        let counted = houghlo::alloc::snapshot().since(&before);
        assert!(voted > 0, "no sweep of the window voted ({vote:?})");
        counted
    });
    counted.allocs
}
