//! `houghlo eval --gt GT.txt --est EST.txt [--json] [--plot out.png]`: the KITTI devkit
//! metric, its non-standard short variant, ATE and RPE of an estimated trajectory.

use std::path::{Path, PathBuf};

use houghlo::{eval, plot};

use super::args::JsonArg;

#[derive(clap::Args)]
pub struct Args {
    /// Ground-truth poses, KITTI format (12 numbers a line, 3x4 row-major, camera frame).
    #[arg(long)]
    pub gt: PathBuf,
    /// Estimated poses, same format and exactly one per ground-truth frame.
    #[arg(long)]
    pub est: PathBuf,
    #[command(flatten)]
    pub json: JsonArg,
    /// Also draw a top-down (x-z) plot of both trajectories into this PNG (written whole
    /// when the metric is computed: a failed run leaves an existing PNG as it was).
    #[arg(long, value_name = "PNG")]
    pub plot: Option<PathBuf>,
}

pub fn run(args: Args) -> anyhow::Result<()> {
    if let Some(png) = &args.plot {
        super::paths::Paths::new()
            .input("--gt", Some(&args.gt))
            .input("--est", Some(&args.est))
            .file("--plot", png)?;
        plot::check_writable(png)?;
    }
    let (gt, est) = eval::read_pair(&args.gt, &args.est)?;
    let metrics = eval::evaluate(&gt, &est)?;
    if let Some(png) = &args.plot {
        let title = format!(
            "{} vs {}\n{}",
            short_name(&args.est),
            short_name(&args.gt),
            metrics.headline()
        );
        plot::trajectory_png(png, &gt, &est, &title)?;
        tracing::info!("plot written to {}", png.display());
    }
    if args.json.json {
        println!("{}", serde_json::to_string(&metrics)?);
    } else {
        print!("{}", metrics.table());
        if let Some(png) = &args.plot {
            println!("plot: {}", png.display());
        }
    }
    Ok(())
}

/// The last two path components (`poses/00.txt`): enough to tell files apart in a title.
fn short_name(p: &Path) -> String {
    let parts: Vec<_> = p.components().rev().take(2).collect();
    parts
        .iter()
        .rev()
        .map(|c| c.as_os_str().to_string_lossy())
        .collect::<Vec<_>>()
        .join("/")
}
