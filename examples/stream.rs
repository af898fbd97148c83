//! Streams simulated sweeps through the odometry with the public API and prints each pose.
//! Run: `cargo run --release --example stream` (needs the default `sim` feature).

use houghlo::sim::{SimSpec, Simulator};
use houghlo::{Config, Odometry, Sweep};

fn main() -> Result<(), houghlo::Error> {
    let mut sim = Simulator::new(&SimSpec {
        frames: Some(20),
        ..SimSpec::default()
    })?;
    let mut odo = Odometry::new(&Config::default())?;
    // One buffer, sized once: the loop allocates nothing per sweep.
    let mut points = Vec::with_capacity(sim.max_points());
    let pool = odo.pool();
    let worst = pool.install(|| -> Result<f64, houghlo::Error> {
        let mut worst: f64 = 0.0;
        for i in 0..sim.len() {
            sim.sweep_into(i, &mut points);
            let sweep = Sweep::new(i as u64, sim.stamp_ns(i), &points);
            let est = odo.push(&sweep);
            let error = (est.pose.translation.vector - sim.pose_velo(i).translation.vector).norm();
            worst = worst.max(error);
            let t = est.pose.translation.vector;
            println!(
                "sweep {i:2} {:<9} x {:7.2} y {:7.2} z {:5.2} m  {:4.1} ms  error {:.3} m",
                est.status.as_str(),
                t.x,
                t.y,
                t.z,
                est.latency_ms,
                error
            );
        }
        Ok(worst)
    })?;
    println!(
        "largest position error over {} sweeps: {worst:.3} m",
        sim.len()
    );
    Ok(())
}
