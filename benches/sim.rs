//! Simulator throughput: urban sweeps on one thread (target >= 20 sweeps/s), early and late
//! on the route (the cost must not grow with the distance driven).

use criterion::{Criterion, criterion_group, criterion_main};
use houghlo::sim::{ScenePreset, SimSpec, Simulator};

fn sweeps(c: &mut Criterion) {
    let mut g = c.benchmark_group("sim");
    g.sample_size(20);
    for preset in [ScenePreset::Urban, ScenePreset::Highway] {
        let mut sim = Simulator::new(&SimSpec::preset(preset)).expect("simulator");
        let mut buf = Vec::with_capacity(sim.max_points());
        let n = sim.len();
        for (label, lo) in [("start", 0), ("end", n - 40)] {
            let mut i = lo;
            g.bench_function(format!("{preset:?}/{label}").to_lowercase(), |b| {
                b.iter(|| {
                    sim.sweep_into(i, &mut buf);
                    i = if i + 1 >= lo + 40 { lo } else { i + 1 };
                    buf.len()
                })
            });
        }
    }
    g.finish();
}

criterion_group!(benches, sweeps);
criterion_main!(benches);
