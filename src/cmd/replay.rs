//! `houghlo replay`: streams a KITTI sequence through the odometry, writes the trajectory
//! (cam0, KITTI format) and per-sweep stats, and prints the metric when ground truth exists.

use std::path::PathBuf;

use anyhow::Context;
use houghlo::odometry::{Odometry, record};
use houghlo::{Config, Sweep, kitti};

#[derive(clap::Args)]
pub struct Args {
    /// KITTI odometry root (holds `sequences/XX/` and optionally `poses/XX.txt`).
    #[arg(long)]
    pub kitti: PathBuf,
    /// Sequence name, e.g. 00.
    #[arg(long)]
    pub seq: String,
    /// Use every K-th sweep (dropped frames); the ground truth is subsampled the same way.
    #[arg(long, default_value_t = 1, value_parser = clap::value_parser!(u64).range(1..))]
    pub step: u64,
    /// First frame.
    #[arg(long, default_value_t = 0)]
    pub start: usize,
    /// At most this many sweeps (after subsampling).
    #[arg(long)]
    pub frames: Option<usize>,
    /// Output directory for `XX.txt` (poses, cam0) and `XX_stats.csv`.
    #[arg(long)]
    pub out: PathBuf,
    /// Config file (defaults = configs/kitti.toml).
    #[arg(long)]
    pub config: Option<PathBuf>,
    /// Print one JSON object (metrics + latency + status counts) instead of tables.
    #[arg(long)]
    pub json: bool,
    /// Write a trajectory plot (PNG) here.
    #[arg(long)]
    pub plot: Option<PathBuf>,
}

pub fn run(a: Args) -> anyhow::Result<()> {
    let cfg = Config::load(a.config.as_deref())?;
    let ds = kitti::Dataset::open(&a.kitti, &a.seq)?;
    let frames = ds.frame_indices(a.start, a.frames, a.step as usize);
    anyhow::ensure!(
        !frames.is_empty(),
        "no frames selected: sequence {} has {} sweeps, --start {} is past its end",
        a.seq,
        ds.len(),
        a.start
    );
    let mut odo = Odometry::new(&cfg)?;
    // One reused buffer: reading is outside the timed `push`.
    let mut buf = vec![[0.0f32; 4]; cfg.capacity.max_points];
    let mut estimates = Vec::with_capacity(frames.len());
    let bar = progress(frames.len());
    let mut truncated = 0usize;
    for (k, &i) in frames.iter().enumerate() {
        let stats = kitti::read_bin_into(&ds.scans[i], &mut buf)?;
        truncated += usize::from(stats.truncated > 0);
        let sweep = Sweep {
            seq: k as u64,
            stamp_ns: ds.stamp_ns(i),
            points: &buf[..stats.kept],
        };
        estimates.push(odo.push(&sweep));
        bar.inc(1);
    }
    bar.finish_and_clear();
    if truncated > 0 {
        tracing::warn!(
            "{truncated} sweeps had more than capacity.max_points = {} points; the rest was ignored",
            cfg.capacity.max_points
        );
    }
    std::fs::create_dir_all(&a.out).with_context(|| format!("creating {}", a.out.display()))?;
    let est_cam: Vec<_> = estimates
        .iter()
        .map(|e| kitti::velo_to_cam(&e.pose.to_homogeneous(), &ds.tr))
        .collect();
    let poses_path = a.out.join(format!("{}.txt", a.seq));
    kitti::write_poses(&poses_path, &est_cam)?;
    let csv_path = a.out.join(format!("{}_stats.csv", a.seq));
    record::write_stats_csv(&csv_path, &frames, &estimates)?;
    let gt = ds.gt_for(&frames);
    let report = record::Report::new(gt.as_deref(), &est_cam, &estimates)?;
    if let Some(p) = &a.plot {
        plot(
            p,
            gt.as_deref(),
            &est_cam,
            &format!("houghlo replay {}", a.seq),
            &report,
        )?;
    }
    if a.json {
        println!("{}", report.json()?);
    } else {
        print!("{}", report.table());
        println!("wrote {} and {}", poses_path.display(), csv_path.display());
        if let Some(p) = &a.plot {
            println!("wrote {}", p.display());
        }
        if gt.is_none() {
            println!("(no ground truth poses/{}.txt: no metric)", a.seq);
        }
    }
    Ok(())
}

/// A progress bar with sweeps/s on stderr (hidden when stderr is not a terminal).
pub(crate) fn progress(n: usize) -> indicatif::ProgressBar {
    let bar = indicatif::ProgressBar::new(n as u64);
    let style = indicatif::ProgressStyle::with_template(
        "{bar:40} {pos}/{len} sweeps  {per_sec}  eta {eta}",
    )
    .expect("static template is valid");
    bar.set_style(style);
    bar
}

/// Trajectory plot (top view, cam0 x/z) of the estimate, with the ground truth when known;
/// the title carries the metric headline.
pub(crate) fn plot(
    path: &std::path::Path,
    gt: Option<&[nalgebra::Matrix4<f64>]>,
    est: &[nalgebra::Matrix4<f64>],
    title: &str,
    report: &record::Report,
) -> anyhow::Result<()> {
    let mut t = title.to_string();
    if let Some(m) = &report.metrics {
        t.push('\n');
        t.push_str(&m.headline());
    }
    houghlo::plot::trajectory_png(path, gt.unwrap_or(&[]), est, &t)?;
    Ok(())
}
