//! The offline run of `replay` and `demo` with its outputs: a progress bar around
//! [`houghlo::pipeline::run`], then the estimate (KITTI cam0 poses), the ground truth, the
//! per-sweep stats CSV, the report and the trajectory plot. The file names are contracts:
//! `<stem>.txt`, `<stem>_gt.txt`, `<stem>_stats.csv`.

use std::path::{Path, PathBuf};

use anyhow::Context;
use houghlo::odometry::Odometry;
use houghlo::odometry::record::{self, Report};
use houghlo::pipeline::{self, Run};
use houghlo::source::SweepSource;
use houghlo::{Config, kitti};
use nalgebra::Matrix4;

/// Runs the odometry of `cfg` over every frame of `src` with a progress bar (sweeps/s on
/// stderr), reading into one buffer of `capacity.max_points`; with `seed`, the motion prior
/// starts from the ground truth's first motion (an error when there is none).
pub fn run(cfg: &Config, src: &mut dyn SweepSource, seed: bool) -> anyhow::Result<Run> {
    let mut odo = Odometry::new(cfg)?;
    if seed && !src.is_empty() {
        let (Some(g0), Some(g1)) = (src.gt_cam(0), src.gt_cam(1.min(src.len() - 1))) else {
            anyhow::bail!("--seed-motion: {} has no ground truth", src.describe());
        };
        let tr = src.tr();
        let tr_inv = tr.try_inverse().context("Tr is not invertible")?;
        let d = tr_inv * g0.try_inverse().context("first pose is singular")? * g1 * tr;
        let rot = nalgebra::Rotation3::from_matrix(&d.fixed_view::<3, 3>(0, 0).into_owned());
        let delta = nalgebra::Isometry3::from_parts(
            nalgebra::Translation3::new(d[(0, 3)], d[(1, 3)], d[(2, 3)]),
            nalgebra::UnitQuaternion::from_rotation_matrix(&rot),
        );
        let (s0, s1) = (src.stamp_ns(0), src.stamp_ns(1.min(src.len() - 1)));
        odo.seed_motion(&delta, s0.wrapping_sub(s1.saturating_sub(s0)));
    }
    let mut buf = vec![[0.0f32; 4]; cfg.capacity.max_points];
    let bar = progress(src.len());
    let run = pipeline::run(&mut odo, src, &mut buf, &mut |_, _| bar.inc(1))?;
    bar.finish_and_clear();
    if run.truncated > 0 {
        tracing::warn!(
            "{} sweeps had more than capacity.max_points = {} points; the rest was ignored",
            run.truncated,
            cfg.capacity.max_points
        );
    }
    Ok(run)
}

/// Where a run's files go: `dir/<stem>.txt` (estimate), `dir/<stem>_gt.txt` (ground
/// truth, when asked for) and `dir/<stem>_stats.csv`.
pub struct Files {
    pub dir: PathBuf,
    pub poses: PathBuf,
    pub gt: Option<PathBuf>,
    pub stats: PathBuf,
}

impl Files {
    pub fn new(dir: &Path, stem: &str, with_gt: bool) -> Files {
        Files {
            dir: dir.to_path_buf(),
            poses: dir.join(format!("{stem}.txt")),
            gt: with_gt.then(|| dir.join(format!("{stem}_gt.txt"))),
            stats: dir.join(format!("{stem}_stats.csv")),
        }
    }
}

/// A written run: the estimate in cam0 and its report.
pub struct Written {
    pub est_cam: Vec<Matrix4<f64>>,
    pub report: Report,
}

/// Writes the estimate, the ground truth (when `files.gt` is set and the run has it) and
/// the stats CSV, and scores the estimate.
pub fn write(run: &Run, files: &Files) -> anyhow::Result<Written> {
    std::fs::create_dir_all(&files.dir)
        .with_context(|| format!("creating {}", files.dir.display()))?;
    let est_cam = run.est_cam();
    kitti::write_poses(&files.poses, &est_cam)?;
    if let (Some(path), Some(gt)) = (&files.gt, &run.gt_cam) {
        kitti::write_poses(path, gt)?;
    }
    record::write_stats_csv(&files.stats, &run.frames, &run.estimates)?;
    let report = run.report(&est_cam)?;
    Ok(Written { est_cam, report })
}

/// Trajectory plot (top view, cam0 x/z) of the estimate, with the ground truth when known;
/// the title carries the metric headline.
pub fn plot(path: &Path, run: &Run, written: &Written, title: &str) -> anyhow::Result<()> {
    let mut t = title.to_string();
    if let Some(m) = &written.report.metrics {
        t.push('\n');
        t.push_str(&m.headline());
    }
    let gt = run.gt_cam.as_deref().unwrap_or(&[]);
    houghlo::plot::trajectory_png(path, gt, &written.est_cam, &t)?;
    Ok(())
}

/// A progress bar with sweeps/s on stderr (hidden when stderr is not a terminal).
pub fn progress(n: usize) -> indicatif::ProgressBar {
    let bar = indicatif::ProgressBar::new(n as u64);
    let style = indicatif::ProgressStyle::with_template(
        "{bar:40} {pos}/{len} sweeps  {per_sec}  eta {eta}",
    )
    .expect("static template is valid");
    bar.set_style(style);
    bar
}
