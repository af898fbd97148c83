//! `houghlo demo`: simulates sweeps along a route in process, runs them through the
//! odometry and prints the KITTI metric. No download needed.

use std::path::PathBuf;

use anyhow::Context;
use houghlo::odometry::{Odometry, record};
use houghlo::sim::{ScenePreset, SimSpec, Simulator};
use houghlo::{Config, Sweep, kitti};

use super::replay::{plot, progress};

#[derive(clap::Args)]
pub struct Args {
    /// Sweeps to simulate (at most the route's length).
    #[arg(long, default_value_t = 300)]
    pub frames: usize,
    /// KITTI ground-truth poses file (cam0) to drive along instead of the built-in route.
    #[arg(long)]
    pub trajectory: Option<PathBuf>,
    /// `calib.txt` with the `Tr` of `--trajectory` (seq 00-02's when omitted).
    #[arg(long)]
    pub calib: Option<PathBuf>,
    /// Scene around the route.
    #[arg(long, value_enum, default_value_t = ScenePreset::Urban)]
    pub preset: ScenePreset,
    /// Use every K-th pose (dropped frames: K x 0.1 s between sweeps).
    #[arg(long, default_value_t = 1, value_parser = clap::value_parser!(u64).range(1..))]
    pub step: u64,
    /// First pose of the trajectory.
    #[arg(long, default_value_t = 0)]
    pub start: usize,
    /// Simulator seed (scene and noise).
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// Output directory: demo.txt (estimate, cam0), demo_gt.txt, demo_stats.csv, demo.png.
    #[arg(long, default_value = "houghlo-demo")]
    pub out: PathBuf,
    /// Odometry config (defaults = configs/kitti.toml).
    #[arg(long)]
    pub config: Option<PathBuf>,
    /// Print one JSON object (metrics + latency + status counts) instead of tables.
    #[arg(long)]
    pub json: bool,
}

pub fn run(a: Args) -> anyhow::Result<()> {
    let cfg = Config::load(a.config.as_deref())?;
    let mut spec = match &a.trajectory {
        Some(t) => SimSpec::kitti(t, a.calib.clone()),
        None => SimSpec::default(),
    };
    spec.config = houghlo::sim::SimConfig::preset(a.preset);
    spec.seed = a.seed;
    spec.start = a.start;
    spec.frames = Some(a.frames);
    spec.step = a.step as usize;
    let mut sim = Simulator::new(&spec)?;
    let mut odo = Odometry::new(&cfg)?;
    let mut buf = Vec::with_capacity(sim.max_points());
    let mut estimates = Vec::with_capacity(sim.len());
    let mut gt = Vec::with_capacity(sim.len());
    let bar = progress(sim.len());
    for i in 0..sim.len() {
        sim.sweep_into(i, &mut buf);
        let n = buf.len().min(cfg.capacity.max_points);
        let sweep = Sweep {
            seq: i as u64,
            stamp_ns: sim.stamp_ns(i),
            points: &buf[..n],
        };
        estimates.push(odo.push(&sweep));
        gt.push(sim.pose_cam(i));
        bar.inc(1);
    }
    bar.finish_and_clear();

    let tr = sim.tr();
    std::fs::create_dir_all(&a.out).with_context(|| format!("creating {}", a.out.display()))?;
    let est_cam: Vec<_> = estimates
        .iter()
        .map(|e| kitti::velo_to_cam(&e.pose.to_homogeneous(), &tr))
        .collect();
    let poses_path = a.out.join("demo.txt");
    let gt_path = a.out.join("demo_gt.txt");
    let csv_path = a.out.join("demo_stats.csv");
    let png_path = a.out.join("demo.png");
    kitti::write_poses(&poses_path, &est_cam)?;
    kitti::write_poses(&gt_path, &gt)?;
    let frames: Vec<usize> = (0..sim.len()).map(|i| sim.source_index(i)).collect();
    record::write_stats_csv(&csv_path, &frames, &estimates)?;
    let report = record::Report::new(Some(&gt), &est_cam, &estimates)?;
    let plotted = plot(&png_path, Some(&gt), &est_cam, "houghlo demo", &report);
    if let Err(e) = &plotted {
        tracing::warn!("no plot: {e:#}");
    }
    if a.json {
        println!("{}", report.json()?);
        return Ok(());
    }
    println!(
        "simulated {} sweeps ({:?} scene, step {}) and ran them through the odometry",
        sim.len(),
        a.preset,
        a.step
    );
    print!("{}", report.table());
    println!("estimate (KITTI cam0 poses): {}", poses_path.display());
    println!("ground truth:                {}", gt_path.display());
    println!("per-sweep stats:             {}", csv_path.display());
    if plotted.is_ok() {
        println!("trajectory plot:             {}", png_path.display());
    }
    println!(
        "re-evaluate with: houghlo eval --gt {} --est {}",
        gt_path.display(),
        poses_path.display()
    );
    Ok(())
}
