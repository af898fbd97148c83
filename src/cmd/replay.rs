//! `houghlo replay`: streams a KITTI sequence or a ROS 2 bag through the odometry, writes the
//! trajectory (KITTI format) and per-sweep stats, and prints the metric when ground truth
//! exists.

use std::path::PathBuf;

use anyhow::Context;

use super::args::{ConfigArg, DeskewArg, JsonArg, SeedArg, WindowArgs};
use super::input::{Input, McapArgs, McapGtArgs};
use super::offline::{self, Files};

#[derive(clap::Args)]
#[command(group(clap::ArgGroup::new("input").required(true).args(["kitti", "mcap"])))]
pub struct Args {
    /// KITTI odometry root (holds `sequences/XX/` and optionally `poses/XX.txt`).
    #[arg(long, requires = "seq")]
    pub kitti: Option<PathBuf>,
    /// Sequence name, e.g. 00.
    #[arg(long, requires = "kitti")]
    pub seq: Option<String>,
    #[command(flatten)]
    pub mcap: McapArgs,
    #[command(flatten)]
    pub gt: McapGtArgs,
    /// Also write the estimate as a ROS 2 bag: nav_msgs/msg/Odometry on /houghlo/odometry
    /// and tf2_msgs/msg/TFMessage on /tf (odom -> the sensor frame).
    #[arg(long, value_name = "FILE")]
    pub mcap_out: Option<PathBuf>,
    #[command(flatten)]
    pub window: WindowArgs,
    /// Output directory for `<stem>.txt` (poses) and `<stem>_stats.csv` (stem: the sequence,
    /// or the bag's file name).
    #[arg(long)]
    pub out: PathBuf,
    #[command(flatten)]
    pub config: ConfigArg,
    #[command(flatten)]
    pub deskew: DeskewArg,
    #[command(flatten)]
    pub seed_motion: SeedArg,
    #[command(flatten)]
    pub json: JsonArg,
    /// Write a trajectory plot (PNG) here.
    #[arg(long)]
    pub plot: Option<PathBuf>,
}

pub fn run(a: Args) -> anyhow::Result<()> {
    let cfg = a.deskew.apply(a.config.load()?);
    let input = Input::from_args(a.kitti.as_deref(), a.seq.as_deref(), &a.mcap, Some(&a.gt))?
        .context("give --kitti DIR --seq XX or --mcap FILE")?;
    let mut src = input.open(a.window.window(None))?;
    let stem = input.stem();
    let files = Files::new(&a.out, &stem, false);
    let run = offline::run(&cfg, src.as_mut(), a.seed_motion.seed_motion, &files)?;
    let written = offline::write(&run, &files)?;
    if let Some(p) = &a.mcap_out {
        offline::write_mcap(p, &run, src.frame_id().unwrap_or("velodyne"))?;
    }
    if let Some(p) = &a.plot {
        offline::plot(p, &run, &written, &format!("houghlo replay {stem}"))?;
    }
    if a.json.json {
        println!("{}", written.report.json()?);
    } else {
        print!("{}", written.report.table());
        println!(
            "wrote {} and {}",
            files.poses.display(),
            files.stats.display()
        );
        for p in [&a.plot, &a.mcap_out].into_iter().flatten() {
            println!("wrote {}", p.display());
        }
        if run.gt_cam.is_none() {
            println!("({}: no metric)", input.gt_hint());
        }
    }
    Ok(())
}
