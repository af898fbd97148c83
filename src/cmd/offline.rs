//! The offline run of `replay` and `demo` with its outputs: a progress bar around
//! [`houghlo::pipeline::run`], then the estimate (KITTI cam0 poses), the ground truth, the
//! per-sweep stats CSV, the report and the trajectory plot. The file names are contracts:
//! `<stem>.txt`, `<stem>_gt.txt`, `<stem>_stats.csv`.

use std::path::{Path, PathBuf};

use anyhow::Context;
use houghlo::lines::LineFile;
use houghlo::odometry::Odometry;
use houghlo::odometry::record::{self, Report};
use houghlo::pipeline::{self, Run};
use houghlo::slam::{Background, Backpressure, LoopClosure};
use houghlo::source::SweepSource;
use houghlo::{Config, kitti};
use nalgebra::Matrix4;

/// Runs the odometry of `cfg` over every frame of `src` with a progress bar (sweeps/s on
/// stderr), reading into one buffer of `capacity.max_points`; with `seed`, the motion prior
/// starts from the ground truth's first motion (an error when there is none). The outputs
/// of `files` are created before the first sweep and get each pose and stats row as it is
/// computed (flushed), so a later error or a kill leaves every computed pose on disk; so
/// does the ROS 2 bag of `files.mcap`, whose sensor frame is the source's `frame_id`.
pub fn run(
    cfg: &Config,
    src: &mut dyn SweepSource,
    seed: bool,
    files: &Files,
) -> anyhow::Result<Run> {
    Ok(run_with_loop(cfg, src, seed, files)?.0)
}

/// [`run`], with the loop-closure back end of `cfg` (`[loop]`) when `loop.enabled`: each
/// sweep's odometry pose and voxelised sweep go to it after its `push`; it runs on its own
/// thread ([`houghlo::slam::Background`]).
pub fn run_with_loop(
    cfg: &Config,
    src: &mut dyn SweepSource,
    seed: bool,
    files: &Files,
) -> anyhow::Result<(Run, Option<LoopClosure>)> {
    let mut out = Outputs::create(files, src.frame_id().unwrap_or("velodyne"))?;
    let tr = src.tr();
    let mut odo = Odometry::new(cfg)?;
    if seed && !src.is_empty() {
        let (Some(g0), Some(g1)) = (src.gt_cam(0), src.gt_cam(1.min(src.len() - 1))) else {
            anyhow::bail!("--seed-motion: {} has no ground truth", src.describe());
        };
        let tr_inv = tr.try_inverse().context("Tr is not invertible")?;
        let d = tr_inv * g0.try_inverse().context("first pose is singular")? * g1 * tr;
        let delta = houghlo::geometry::pose_from_matrix(&d)
            .context("--seed-motion: the first motion is not rigid")?;
        let (s0, s1) = (src.stamp_ns(0), src.stamp_ns(1.min(src.len() - 1)));
        odo.seed_motion(&delta, s0.wrapping_sub(s1.saturating_sub(s0)));
    }
    let mut buf = vec![[0.0f32; 4]; cfg.capacity.max_points];
    let bar = progress(src.len());
    let frames: Vec<usize> = (0..src.len()).map(|i| src.frame_index(i)).collect();
    // The back end on its own thread, waited for when it is behind: every keyframe is
    // processed in order, as on this thread, while the odometry runs on.
    let mut lc = match cfg.r#loop.enabled {
        true => Some(Background::spawn(cfg, Backpressure::Wait)?),
        false => None,
    };
    let run = pipeline::run_with(&mut odo, src, &mut buf, &mut |i, e, rejected, odo| {
        bar.inc(1);
        if let Some(lc) = &mut lc {
            lc.observe(i, &e.pose, odo.last_cloud());
        }
        out.push(frames[i], e, rejected, &tr)
    })?;
    let lc = lc.map(|b| b.finish().map(|(lc, _)| lc)).transpose()?;
    bar.finish_and_clear();
    out.finish()?;
    let rejected = run.rejected.iter().filter(|&&r| r).count();
    if rejected > 0 {
        tracing::warn!(
            "{rejected} sweeps could not be read (logged above): their poses are predictions,              `rejected` in {}",
            files.stats.display()
        );
    }
    if run.truncated > 0 {
        tracing::warn!(
            "{} sweeps had more than capacity.max_points = {} points; the rest was ignored",
            run.truncated,
            cfg.capacity.max_points
        );
    }
    Ok((run, lc))
}

/// Where a run's files go: `dir/<stem>.txt` (estimate), `dir/<stem>_gt.txt` (ground
/// truth, when asked for), `dir/<stem>_stats.csv` and the estimate as a ROS 2 bag (when
/// asked for: `mcap`).
pub struct Files {
    pub dir: PathBuf,
    pub poses: PathBuf,
    pub gt: Option<PathBuf>,
    pub stats: PathBuf,
    pub mcap: Option<PathBuf>,
    /// With loop closure: the corrected trajectory (`<stem>.txt`; the odometry's, streamed
    /// as it comes, is then `poses` = `<stem>_odom.txt`) and the closures
    /// (`<stem>_closures.json`).
    pub corrected: Option<PathBuf>,
    pub closures: Option<PathBuf>,
}

impl Files {
    pub fn new(dir: &Path, stem: &str, with_gt: bool) -> Files {
        Files {
            dir: dir.to_path_buf(),
            poses: dir.join(format!("{stem}.txt")),
            gt: with_gt.then(|| dir.join(format!("{stem}_gt.txt"))),
            stats: dir.join(format!("{stem}_stats.csv")),
            mcap: None,
            corrected: None,
            closures: None,
        }
    }

    /// The files of a run with loop closure (see [`Files::corrected`]).
    pub fn with_loop_closure(mut self, stem: &str) -> Files {
        self.corrected = Some(std::mem::replace(
            &mut self.poses,
            self.dir.join(format!("{stem}_odom.txt")),
        ));
        self.closures = Some(self.dir.join(format!("{stem}_closures.json")));
        self
    }
}

impl Files {
    /// Records the outputs with `paths` (`--out` and the files in it, `--mcap-out`): an
    /// output that is an input, or lies in an input directory, is refused.
    pub fn check(&self, paths: &mut super::paths::Paths) -> anyhow::Result<()> {
        let mut names = vec![&self.poses, &self.stats];
        names.extend(&self.gt);
        names.extend(&self.corrected);
        names.extend(&self.closures);
        let names: Vec<&Path> = names
            .into_iter()
            .filter_map(|p| p.file_name().map(Path::new))
            .collect();
        paths.dir("--out", &self.dir, &names)?;
        if let Some(p) = &self.mcap {
            paths.file("--mcap-out", p)?;
        }
        Ok(())
    }
}

/// Creates an output directory (and its parents); an existing file at `dir` is refused
/// with a message that says so, rather than the OS's "File exists".
pub fn create_dir(dir: &Path) -> anyhow::Result<()> {
    anyhow::ensure!(
        !dir.exists() || dir.is_dir(),
        "output directory {} is a file",
        dir.display()
    );
    std::fs::create_dir_all(dir).with_context(|| format!("creating {}", dir.display()))
}

/// The estimate and stats files of a run (and its bag), open from its start.
struct Outputs {
    poses: LineFile,
    stats: LineFile,
    /// One stats row, reused from sweep to sweep.
    row: Vec<u8>,
    mcap: Option<OdometryBag>,
}

impl Outputs {
    /// Creates the directory and the files (the stats with its header; the bag of
    /// `files.mcap` with `sensor_frame` as the child frame): a path that cannot be written
    /// fails here, before any work.
    fn create(files: &Files, sensor_frame: &str) -> anyhow::Result<Outputs> {
        create_dir(&files.dir)?;
        let mut out = Outputs {
            poses: LineFile::create(&files.poses)?,
            stats: LineFile::create(&files.stats)?,
            row: Vec::with_capacity(400),
            mcap: None,
        };
        if let Some(p) = &files.mcap {
            out.mcap = Some(OdometryBag::create(p, sensor_frame)?);
        }
        out.stats
            .append(format!("{}\n", record::CSV_HEADER).as_bytes())?;
        Ok(out)
    }

    /// Appends one sweep's pose (cam0), stats row and bag messages. Each line is formatted
    /// first and written with one unbuffered write; one that fails part-way (a full disk)
    /// is cut back ([`LineFile`]), so the files end on whole lines after any failure, and
    /// the error names the file that failed first.
    fn push(
        &mut self,
        frame: usize,
        e: &houghlo::PoseEstimate,
        rejected: bool,
        tr: &Matrix4<f64>,
    ) -> houghlo::Result<()> {
        self.poses
            .append_pose(&kitti::velo_to_cam(&e.pose.to_homogeneous(), tr))?;
        self.row.clear();
        record::write_stats_row(&mut self.row, frame, e, rejected.then_some("rejected"))
            .map_err(|err| houghlo::Error::io(self.stats.path(), err))?;
        self.stats.append(&self.row)?;
        match &mut self.mcap {
            Some(bag) => bag.push(e),
            None => Ok(()),
        }
    }

    /// Completes the bag (its summary); the text files are complete already.
    fn finish(self) -> houghlo::Result<()> {
        self.mcap.map_or(Ok(()), OdometryBag::finish)
    }
}

/// The estimate as a ROS 2 bag ([`houghlo::rosbag::OdometryWriter`]), written as the run
/// goes: each sweep's pose (sensor frame of the first sweep) at its stamp, with the
/// velocity of its last motion, in a chunk of its own. It is written at its partial path
/// (`<stem>.partial.mcap`) and renamed onto its path at the end of the run, so a failed or
/// killed run leaves no half bag there; the partial file of a killed run streams up to its
/// last pose (an error completes it).
struct OdometryBag {
    w: houghlo::rosbag::OdometryWriter,
    prev: Option<u64>,
}

impl OdometryBag {
    fn create(path: &Path, sensor_frame: &str) -> houghlo::Result<OdometryBag> {
        let w = houghlo::rosbag::OdometryWriter::create(path, sensor_frame)?;
        Ok(OdometryBag { w, prev: None })
    }

    fn push(&mut self, e: &houghlo::PoseEstimate) -> houghlo::Result<()> {
        let dt = self
            .prev
            .map_or(0.0, |p| e.stamp_ns.saturating_sub(p) as f64 * 1e-9);
        self.prev = Some(e.stamp_ns);
        let (lin, ang) = if dt > 0.0 {
            let t = e.delta.translation.vector / dt;
            let r = houghlo::geometry::rotvec(&e.delta.rotation) / dt;
            ([t.x, t.y, t.z], [r.x, r.y, r.z])
        } else {
            ([0.0; 3], [0.0; 3])
        };
        self.w.push(e.stamp_ns, &e.pose, lin, ang)?;
        self.w.flush()
    }

    fn finish(self) -> houghlo::Result<()> {
        self.w.finish()
    }
}

/// A written run: the estimate in cam0 and its report.
pub struct Written {
    pub est_cam: Vec<Matrix4<f64>>,
    pub report: Report,
}

/// Writes the ground truth (when `files.gt` is set and the run has it; the estimate and
/// the stats were written by [`run`] as they came) and scores the estimate.
pub fn write(run: &Run, files: &Files) -> anyhow::Result<Written> {
    let est_cam = run.est_cam();
    if let (Some(path), Some(gt)) = (&files.gt, &run.gt_cam) {
        kitti::write_poses(path, gt)?;
    }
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

/// The loop-corrected run: `run` with each pose moved into the map frame by `lc`; writes
/// its trajectory (`files.corrected`, cam0) and the closures (`files.closures`: the
/// accepted closures with their transform and evidence, the refused candidates and the
/// counts). Returns the corrected run and the `loop` object of `--json` (with the
/// odometry's own ATE when there is ground truth).
pub fn write_loop(
    run: &Run,
    lc: &LoopClosure,
    files: &Files,
) -> anyhow::Result<(Run, serde_json::Value)> {
    let odom: Vec<_> = run.estimates.iter().map(|e| e.pose).collect();
    let mut corrected = run.clone();
    for (e, p) in corrected.estimates.iter_mut().zip(lc.correct_all(&odom)) {
        e.pose = p;
    }
    if let Some(path) = &files.corrected {
        kitti::write_poses(path, &corrected.est_cam())?;
    }
    let odometry = run.report(&run.est_cam())?;
    let mut v = serde_json::to_value(lc.report())?;
    let o = v.as_object_mut().expect("a struct serialises to an object");
    o.insert(
        "odometry_ate_rmse_m".into(),
        serde_json::to_value(odometry.metrics.map(|m| m.ate_rmse_m))?,
    );
    if let Some(path) = &files.closures {
        let doc = serde_json::json!({
            "closures": lc.closures(),
            "refused": lc.refused(),
            "loop": &v,
        });
        std::fs::write(path, serde_json::to_string_pretty(&doc)?)
            .with_context(|| format!("writing {}", path.display()))?;
    }
    Ok((corrected, v))
}
