//! Registering a pair allocates nothing once the workspace is warm (counting allocator).
//! One test in this binary, so no other test thread allocates while it counts.

use houghlo::Config;
use houghlo::geometry::{Pose, pose_from};
use houghlo::registration::Registration;
use nalgebra::Vector3;

#[global_allocator]
static GLOBAL: houghlo::alloc::CountingAlloc = houghlo::alloc::CountingAlloc;

/// A deterministic structured scene (ground, walls, poles) seen from `sensor`.
fn sweep(seed: u64, sensor: &Pose) -> Vec<[f32; 4]> {
    let mut s = seed.wrapping_mul(0x9E37_79B9_7F4A_7C15) | 1;
    let mut uni = move || {
        s ^= s << 13;
        s ^= s >> 7;
        s ^= s << 17;
        (s >> 11) as f64 / (1u64 << 53) as f64
    };
    let inv = sensor.inverse();
    let mut out = Vec::new();
    for i in 0..40_000 {
        let p = match i % 4 {
            0 => Vector3::new(uni() * 50.0 - 25.0, uni() * 50.0 - 25.0, -1.7),
            1 => {
                let k = (i / 4) % 6;
                let x = -20.0 + 8.0 * k as f64;
                Vector3::new(
                    x + uni() * 0.2,
                    uni() * 8.0 + 4.0 + k as f64,
                    -1.7 + uni() * (3.0 + k as f64),
                )
            }
            2 => {
                let k = (i / 4) % 5;
                let y = -18.0 + 7.0 * k as f64;
                Vector3::new(
                    uni() * 6.0 - 12.0 - k as f64,
                    y,
                    -1.7 + uni() * (2.0 + k as f64),
                )
            }
            _ => {
                let k = (i / 4) % 9;
                let a = uni() * std::f64::consts::TAU;
                let (cx, cy) = (-16.0 + 4.0 * k as f64, 10.0 - 3.0 * k as f64);
                Vector3::new(cx + 0.2 * a.cos(), cy + 0.2 * a.sin(), -1.7 + uni() * 5.0)
            }
        };
        let q = inv * nalgebra::Point3::from(p);
        out.push([q.x as f32, q.y as f32, q.z as f32, 0.5]);
    }
    out
}

#[test]
fn registering_a_pair_allocates_nothing_after_warm_up() {
    // The default (Gaussian, graph sampler), the learned refinement, and the uniform
    // sampler of the global vote.
    let mut learned = Config::default();
    learned
        .hough
        .set_refine(houghlo::hough::RefineMode::Learned);
    let mut uniform = Config::default();
    uniform.hough.global.sampler = houghlo::hough::Sampler::Uniform;
    assert_eq!(
        Config::default().hough.global.sampler,
        houghlo::hough::Sampler::Graph
    );
    for cfg in [Config::default(), learned, uniform] {
        registering_allocates_nothing(&cfg);
    }
}

fn registering_allocates_nothing(cfg: &Config) {
    let mut reg = Registration::new(cfg).unwrap();
    let mut a = reg.new_prepared();
    let mut b = reg.new_prepared();
    let truth = pose_from(&Vector3::new(0.0, 0.0, 0.1), &Vector3::new(1.0, 0.3, 0.0));
    let sweeps = [
        sweep(1, &Pose::identity()),
        sweep(2, &truth),
        sweep(3, &(truth * truth)),
    ];
    // Warm-up: both modes, every slot, the raw entry point.
    for k in 0..2 {
        reg.prepare(&sweeps[k], &mut a);
        reg.prepare(&sweeps[k + 1], &mut b);
        let r = reg.register(&b, &a, None);
        assert!(r.registered().is_some(), "{r:?}");
        // The global vote verifies other distinct peaks too (`refine.hypotheses`).
        assert!(r.vote.hypotheses >= 2, "{:?}", r.vote);
        reg.register(&b, &a, Some(&truth));
        reg.register_raw(&sweeps[k + 1], &sweeps[k], None);
    }
    // Counted: pairs in odometry order (swap slots, reuse the previous sweep) and global
    // mode, on all threads of the workspace's pool. The loop runs inside the pool, as a
    // streaming caller should: a call from outside hands one job to rayon's global queue,
    // which allocates a block every 63 jobs (see `Registration::pool`).
    let before = houghlo::alloc::snapshot();
    let pool = reg.pool();
    pool.install(|| {
        for k in 0..6 {
            let (prev, next) = if k % 2 == 0 {
                (&mut a, &mut b)
            } else {
                (&mut b, &mut a)
            };
            reg.prepare(&sweeps[k % 3], next);
            let _ = reg.register(next, prev, Some(&truth));
            let _ = reg.register(next, prev, None);
        }
        let _ = reg.register_raw(&sweeps[1], &sweeps[0], None);
    });
    let counted = houghlo::alloc::snapshot().since(&before);
    let n = counted.allocs;
    assert_eq!(
        n,
        0,
        "{n} allocations during 13 registrations after warm-up ({:?}, {:?})",
        cfg.hough.refine_mode(),
        cfg.hough.global.sampler
    );
}
