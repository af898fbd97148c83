//! `houghlo demo`: simulates sweeps along a route in process, runs them through the
//! odometry and prints the KITTI metric. No download needed.

use std::path::PathBuf;

use anyhow::Context;
use houghlo::kitti;
use houghlo::sim::{ScenePreset, Simulator};
use houghlo::source::SimSource;

use super::args::{ConfigArg, DeskewArg, DistortionArg, JsonArg, SeedArg, WindowArgs};
use super::offline::{self, Files};
use super::paths::Paths;

// `--frames` has a default here (the shared group's is "all"): a demo needs no options.
#[derive(clap::Args)]
#[command(mut_arg("frames", |a| a
    .help("Sweeps to simulate (at most the route's length)")
    .default_value("300")))]
pub struct Args {
    #[command(flatten)]
    pub window: WindowArgs,
    /// KITTI ground-truth poses file (cam0) to drive along instead of the built-in route.
    #[arg(long)]
    pub trajectory: Option<PathBuf>,
    /// `calib.txt` with the `Tr` of `--trajectory` (seq 00-02's when omitted).
    #[arg(long)]
    pub calib: Option<PathBuf>,
    /// Scene around the route.
    #[arg(long, visible_alias = "scene", value_enum, default_value_t = ScenePreset::Urban)]
    pub preset: ScenePreset,
    /// Simulator seed (scene and noise).
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// Output directory: demo.txt (estimate, cam0), demo_gt.txt, demo_stats.csv, demo.png.
    #[arg(long, default_value = "houghlo-demo")]
    pub out: PathBuf,
    #[command(flatten)]
    pub config: ConfigArg,
    #[command(flatten)]
    pub deskew: DeskewArg,
    #[command(flatten)]
    pub distortion: DistortionArg,
    #[command(flatten)]
    pub seed_motion: SeedArg,
    #[command(flatten)]
    pub json: JsonArg,
    /// Run the simulator and the odometry as two processes over iceoryx2 shared memory
    /// (`houghlo publish --sim` and `houghlo track`), built-in route only.
    #[arg(long, conflicts_with_all = ["trajectory", "calib", "json"])]
    pub ipc: bool,
}

pub fn run(a: Args) -> anyhow::Result<()> {
    let mut paths = Paths::new();
    paths
        .input("--trajectory", a.trajectory.as_deref())
        .input("--calib", a.calib.as_deref())
        .input("--config", a.config.config.as_deref());
    if a.ipc {
        paths.dir(
            "--out",
            &a.out.join("ipc"),
            &["poses.txt", "track.json", "demo_gt.txt"],
        )?;
        return run_ipc(&a);
    }
    let files = Files::new(&a.out, "demo", true);
    files.check(&mut paths)?;
    paths.file("--out", &a.out.join("demo.png"))?;
    let cfg = a.deskew.apply(a.config.load()?, &a.config);
    let window = a.window.window(None);
    let spec = super::sim_spec(
        a.trajectory.as_deref(),
        a.calib.clone(),
        a.preset,
        a.seed,
        window,
        a.distortion.motion_distortion,
    );
    let mut src = SimSource::from_spec(&spec)?;
    let run = offline::run(&cfg, &mut src, a.seed_motion.seed_motion, &files)?;
    let written = offline::write(&run, &files)?;
    let png_path = a.out.join("demo.png");
    let plotted = offline::plot(&png_path, &run, &written, "houghlo demo");
    if let Err(e) = &plotted {
        tracing::warn!("no plot: {e:#}");
    }
    if a.json.json {
        println!("{}", written.report.json()?);
        return Ok(());
    }
    let gt_path = files.gt.as_ref().expect("demo writes its ground truth");
    println!(
        "simulated {} sweeps ({:?} scene, step {}) and ran them through the odometry",
        run.estimates.len(),
        a.preset,
        a.window.step
    );
    print!("{}", written.report.table());
    println!("estimate (KITTI cam0 poses): {}", files.poses.display());
    println!("ground truth:                {}", gt_path.display());
    println!("per-sweep stats:             {}", files.stats.display());
    if plotted.is_ok() {
        println!("trajectory plot:             {}", png_path.display());
    }
    // The binary as it was started (`cargo run` puts none on PATH), so the line runs as
    // printed.
    let me = std::env::current_exe()
        .map(|p| p.display().to_string())
        .unwrap_or_else(|_| "houghlo".into());
    println!(
        "re-evaluate with: {me} eval --gt {} --est {}",
        gt_path.display(),
        files.poses.display()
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
        a.window.step == 1,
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
    let window = houghlo::source::Window {
        step: 1,
        ..a.window.window(None)
    };
    let distorted = a.distortion.motion_distortion;
    let spec = super::sim_spec(None, None, a.preset, a.seed, window, distorted);
    let sim = Simulator::new(&spec)?;
    let n = sim.len();

    let config_args: Vec<String> = match &a.config.config {
        Some(c) => vec!["--config".into(), c.display().to_string()],
        None => Vec::new(),
    };
    // Raw sweeps travel with their per-point times; the tracker deskews them (as `demo`
    // without --ipc does in process).
    let publish_raw: &[&str] = if distorted {
        &["--motion-distortion"]
    } else {
        &[]
    };
    let deskew_args: Vec<&str> = match a.deskew.deskew {
        Some(m) => vec!["--deskew", m.as_str()],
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
        .args(&deskew_args)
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
            &window.start.to_string(),
        ])
        .args(["--frames", &n.to_string()])
        .args(publish_raw)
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
