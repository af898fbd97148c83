//! `houghlo simulate`: synthetic sweeps along a trajectory, written in KITTI layout.

use std::path::PathBuf;

use anyhow::Context;
use houghlo::sim::{ScenePreset, SimConfig, SimSpec, Simulator, TrajectorySource};

use super::args::{DistortionArg, WindowArgs};

#[derive(clap::Args)]
pub struct Args {
    /// Dataset root: writes ROOT/sequences/SEQ/... and ROOT/poses/SEQ.txt.
    #[arg(long, required_unless_present = "bench")]
    out: Option<PathBuf>,
    /// Sequence name (two digits by KITTI convention).
    #[arg(long, default_value = "00")]
    seq: String,
    /// Scene preset.
    #[arg(long, value_enum)]
    scene: Option<ScenePreset>,
    /// Simulator config TOML ([sensor], [scene] overrides), e.g. configs/sensors/hdl32e.toml.
    #[arg(long)]
    config: Option<PathBuf>,
    /// Seed of the scene and the sweep noise.
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// KITTI ground-truth poses file (cam0) to drive; the built-in route when absent.
    #[arg(long)]
    trajectory: Option<PathBuf>,
    /// calib.txt whose Tr converts the trajectory (default: the KITTI seq 00-02 Tr).
    #[arg(long, requires = "trajectory")]
    calib: Option<PathBuf>,
    #[command(flatten)]
    window: WindowArgs,
    /// Moving cars in the traffic lane (outliers).
    #[arg(long, default_value_t = 0)]
    dynamic: usize,
    /// Raw sweeps (written as .bin without per-point time: replay them with
    /// `--deskew azimuth`).
    #[command(flatten)]
    distortion: DistortionArg,
    /// Measure sweeps per second on one thread instead of writing (no files).
    #[arg(long)]
    bench: bool,
}

pub fn run(a: Args) -> anyhow::Result<()> {
    let config = match &a.config {
        Some(p) => SimConfig::from_file(p, a.scene)?,
        None => SimConfig::preset(a.scene.unwrap_or(ScenePreset::Urban)),
    };
    let trajectory = match &a.trajectory {
        Some(path) => TrajectorySource::KittiFile {
            path: path.clone(),
            calib: a.calib.clone(),
        },
        None => TrajectorySource::Builtin,
    };
    let mut spec = SimSpec {
        config,
        trajectory,
        seed: a.seed,
        dynamic: a.dynamic,
        ..SimSpec::default()
    }
    .raw(a.distortion.motion_distortion);
    a.window.window(None).apply(&mut spec);
    let t_setup = std::time::Instant::now();
    let mut sim = Simulator::new(&spec)?;
    let setup_s = t_setup.elapsed().as_secs_f64();
    let bar = super::offline::progress(sim.len());
    if a.bench {
        let mut buf = Vec::with_capacity(sim.max_points());
        let t0 = std::time::Instant::now();
        let mut points = 0usize;
        for i in 0..sim.len() {
            sim.sweep_into(i, &mut buf);
            points += buf.len();
            bar.inc(1);
        }
        bar.finish_and_clear();
        let s = t0.elapsed().as_secs_f64();
        println!(
            "scene {:?}: {} sweeps in {:.2} s = {:.1} sweeps/s (1 thread), {:.0} points/sweep, setup {:.2} s, {} primitives",
            spec.config.scene.preset,
            sim.len(),
            s,
            sim.len() as f64 / s,
            points as f64 / sim.len() as f64,
            setup_s,
            sim.scene().prims.len()
        );
        return Ok(());
    }
    let out = a.out.as_ref().context("--out is required")?;
    let stats = houghlo::sim::write_sequence(&mut sim, out, &a.seq, |_, _| bar.inc(1))?;
    bar.finish_and_clear();
    println!(
        "wrote {} sweeps ({:.0} points/sweep) to {} in {:.1} s ({:.1} sweeps/s)",
        stats.frames,
        stats.points as f64 / stats.frames.max(1) as f64,
        out.join("sequences").join(&a.seq).display(),
        stats.seconds,
        stats.frames as f64 / stats.seconds.max(1e-9)
    );
    Ok(())
}
