//! `houghlo replay`: streams a KITTI sequence through the odometry, writes the trajectory
//! (cam0, KITTI format) and per-sweep stats, and prints the metric when ground truth exists.

use std::path::PathBuf;

use houghlo::source::KittiSource;

use super::args::{ConfigArg, DeskewArg, JsonArg, SeedArg, WindowArgs};
use super::offline::{self, Files};

#[derive(clap::Args)]
pub struct Args {
    /// KITTI odometry root (holds `sequences/XX/` and optionally `poses/XX.txt`).
    #[arg(long)]
    pub kitti: PathBuf,
    /// Sequence name, e.g. 00.
    #[arg(long)]
    pub seq: String,
    #[command(flatten)]
    pub window: WindowArgs,
    /// Output directory for `XX.txt` (poses, cam0) and `XX_stats.csv`.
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
    let mut src = KittiSource::open(&a.kitti, &a.seq, a.window.window(None))?;
    if let Some(p) = &a.plot {
        houghlo::plot::check_writable(p)?;
    }
    let files = Files::new(&a.out, &a.seq, false);
    let run = offline::run(&cfg, &mut src, a.seed_motion.seed_motion, &files)?;
    let written = offline::write(&run, &files)?;
    if let Some(p) = &a.plot {
        offline::plot(p, &run, &written, &format!("houghlo replay {}", a.seq))?;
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
        if let Some(p) = &a.plot {
            println!("wrote {}", p.display());
        }
        if run.gt_cam.is_none() {
            println!("(no ground truth poses/{}.txt: no metric)", a.seq);
        }
    }
    Ok(())
}
