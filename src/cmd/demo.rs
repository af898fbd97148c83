//! `houghlo demo`: simulates sweeps along a route in process, runs them through the
//! odometry and prints the KITTI metric. No download needed.

use std::path::PathBuf;

use anyhow::Context;
use houghlo::odometry::{Odometry, record};
use houghlo::sim::{ScenePreset, Simulator};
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
    /// Run the simulator and the odometry as two processes over iceoryx2 shared memory
    /// (`houghlo publish --sim` and `houghlo track`), built-in route only.
    #[arg(long, conflicts_with_all = ["trajectory", "calib", "json"])]
    pub ipc: bool,
}

pub fn run(a: Args) -> anyhow::Result<()> {
    if a.ipc {
        return run_ipc(&a);
    }
    let cfg = Config::load(a.config.as_deref())?;
    let spec = super::sim_spec(
        a.trajectory.as_deref(),
        a.calib.clone(),
        a.preset,
        a.seed,
        a.start,
        a.frames,
        a.step,
    );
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

/// `--ipc`: the same drive with the LiDAR process and the odometry service as separate
/// processes (this binary's `publish --sim` and `track`) on a private service prefix; the
/// trajectory `track` writes is scored against the simulator's ground truth.
fn run_ipc(a: &Args) -> anyhow::Result<()> {
    use clap::ValueEnum;
    use std::process::Command;

    anyhow::ensure!(
        a.step == 1,
        "--ipc streams every sweep of the route: drop --step"
    );
    let exe = std::env::current_exe().context("locating the houghlo binary")?;
    let prefix = format!("houghlo/demo-{}", std::process::id());
    let out = a.out.join("ipc");
    std::fs::create_dir_all(&out).with_context(|| format!("creating {}", out.display()))?;
    let scene = a
        .preset
        .to_possible_value()
        .map(|v| v.get_name().to_string())
        .unwrap_or_else(|| "urban".into());
    let spec = super::sim_spec(None, None, a.preset, a.seed, a.start, a.frames, 1);
    let sim = Simulator::new(&spec)?;
    let n = sim.len();

    let config_args: Vec<String> = match &a.config {
        Some(c) => vec!["--config".into(), c.display().to_string()],
        None => Vec::new(),
    };
    let mut track = Command::new(&exe)
        .args([
            "track",
            "--prefix",
            &prefix,
            "--count",
            &n.to_string(),
            "--out",
        ])
        .arg(&out)
        .args(&config_args)
        .spawn()
        .context("starting `houghlo track`")?;
    let publish = Command::new(&exe)
        .args([
            "publish", "--sim", "--scene", &scene, "--rate", "0", "--prefix", &prefix,
        ])
        .args([
            "--seed",
            &a.seed.to_string(),
            "--start",
            &a.start.to_string(),
        ])
        .args(["--frames", &n.to_string()])
        .args(&config_args)
        .status();
    let publish = match publish {
        Ok(s) => s,
        Err(e) => {
            let _ = track.kill();
            return Err(anyhow::Error::new(e).context("starting `houghlo publish`"));
        }
    };
    if !publish.success() {
        let _ = track.kill();
        anyhow::bail!("`houghlo publish` failed ({publish})");
    }
    let tracked = track.wait().context("waiting for `houghlo track`")?;
    anyhow::ensure!(tracked.success(), "`houghlo track` failed ({tracked})");

    let est_path = out.join("poses.txt");
    let est = kitti::read_poses(&est_path)?;
    let gt: Vec<_> = (0..n).map(|i| sim.pose_cam(i)).collect();
    let gt_path = out.join("demo_gt.txt");
    kitti::write_poses(&gt_path, &gt)?;
    let metrics = houghlo::eval::evaluate(&gt, &est)
        .with_context(|| format!("scoring {}", est_path.display()))?;
    println!(
        "simulated {n} sweeps in `houghlo publish`, tracked them in `houghlo track` over iceoryx2 ({prefix})"
    );
    print!("{}", metrics.table());
    println!("estimate (KITTI cam0 poses): {}", est_path.display());
    println!("ground truth:                {}", gt_path.display());
    println!(
        "tracker counts:              {}",
        out.join("track.json").display()
    );
    Ok(())
}
