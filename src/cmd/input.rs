//! Which recording `replay` and `publish` read (a KITTI sequence, a PCD directory, a ROS 2
//! bag): the one place that turns the input flags into a [`SweepSource`].

use std::path::{Path, PathBuf};

use anyhow::Context;
use houghlo::SweepSource;
use houghlo::rosbag::{GroundTruth, McapOptions, McapSource};
use houghlo::source::{KittiSource, PcdOptions, PcdSource, Window};

/// The recording flags `replay` and `publish` share: `--kitti DIR --seq XX`, `--pcd DIR
/// [--times FILE]` or `--mcap FILE [--topic T]`.
#[derive(clap::Args)]
pub struct RecordingArgs {
    /// KITTI odometry root (holds `sequences/XX/`, and `poses/XX.txt` for replay's ground
    /// truth); with --seq.
    #[arg(long)]
    pub kitti: Option<PathBuf>,
    /// Sequence name with --kitti, e.g. 00.
    // `requires` alone is not checked when the required argument conflicts with a present
    // one: clap drops such requirements, so the conflicts are stated too.
    #[arg(long, requires = "kitti", conflicts_with_all = ["pcd", "mcap"])]
    pub seq: Option<String>,
    /// Directory of `*.pcd` sweeps (PCL ascii, binary or binary_compressed), ordered by the
    /// number in their names; a `time` field gives the per-point times.
    #[arg(long, value_name = "DIR")]
    pub pcd: Option<PathBuf>,
    /// With --pcd: sweep stamps, one line (s) a sweep in the directory's order (KITTI
    /// `times.txt`); 10 Hz without it.
    #[arg(long, requires = "pcd", conflicts_with_all = ["kitti", "mcap"], value_name = "FILE")]
    pub times: Option<PathBuf>,
    #[command(flatten)]
    pub mcap: McapArgs,
}

impl RecordingArgs {
    /// Records the recording's files and directories as inputs (no output goes there).
    pub fn inputs(&self, paths: &mut super::paths::Paths) {
        paths
            .input("--kitti", self.kitti.as_deref())
            .input("--pcd", self.pcd.as_deref())
            .input("--times", self.times.as_deref())
            .input("--mcap", self.mcap.mcap.as_deref());
    }
}

/// `--mcap FILE [--topic T]`: a ROS 2 bag.
#[derive(clap::Args)]
pub struct McapArgs {
    /// ROS 2 bag (MCAP) with sensor_msgs/msg/PointCloud2 sweeps (zstd, lz4 or plain chunks).
    #[arg(long, value_name = "FILE")]
    pub mcap: Option<PathBuf>,
    /// PointCloud2 topic of --mcap (default /points, else the file's only PointCloud2 topic).
    #[arg(long, requires = "mcap")]
    pub topic: Option<String>,
}

/// A recording to read.
pub enum Input {
    Kitti { root: PathBuf, seq: String },
    Pcd { dir: PathBuf, opts: PcdOptions },
    Mcap { file: PathBuf, opts: McapOptions },
}

impl Input {
    /// The input of `--kitti/--seq`, `--pcd` (with `pcd`'s ground truth and calibration;
    /// its times come from `--times`) or `--mcap` (with its ground truth); `None` when none
    /// is given.
    pub fn from_args(
        rec: &RecordingArgs,
        pcd: PcdOptions,
        mcap_gt: GroundTruth,
    ) -> anyhow::Result<Option<Input>> {
        if let Some(root) = &rec.kitti {
            let seq = rec.seq.as_deref().context("--kitti needs --seq XX")?;
            return Ok(Some(Input::Kitti {
                root: root.clone(),
                seq: seq.to_string(),
            }));
        }
        if let Some(dir) = &rec.pcd {
            let opts = PcdOptions {
                times: rec.times.clone(),
                ..pcd
            };
            return Ok(Some(Input::Pcd {
                dir: dir.clone(),
                opts,
            }));
        }
        let mcap = &rec.mcap;
        let Some(file) = &mcap.mcap else {
            return Ok(None);
        };
        let opts = McapOptions {
            topic: mcap.topic.clone(),
            gt: mcap_gt,
            window: Window::default(),
        };
        Ok(Some(Input::Mcap {
            file: file.clone(),
            opts,
        }))
    }

    /// The source over `window`, its stamps checked against `input.max_gap`
    /// ([`houghlo::source::check_stamps`]: a recording whose stamps go backwards, repeat or
    /// jump is refused before any work).
    pub fn open(&self, window: Window, max_gap: f64) -> anyhow::Result<Box<dyn SweepSource>> {
        let src: Box<dyn SweepSource> = match self {
            Input::Kitti { root, seq } => Box::new(KittiSource::open(root, seq, window)?),
            Input::Pcd { dir, opts } => Box::new(PcdSource::open(dir, opts, window)?),
            Input::Mcap { file, opts } => Box::new(self.open_mcap(file, opts, window)?),
        };
        houghlo::source::check_stamps(src.as_ref(), max_gap)?;
        Ok(src)
    }

    fn open_mcap(
        &self,
        file: &Path,
        opts: &McapOptions,
        window: Window,
    ) -> anyhow::Result<McapSource> {
        let opts = McapOptions {
            window,
            ..opts.clone()
        };
        Ok(McapSource::open(file, &opts)?)
    }

    /// The stem of the output files: the sequence, the directory's name or the bag's file
    /// name.
    pub fn stem(&self) -> String {
        match self {
            Input::Kitti { seq, .. } => seq.clone(),
            Input::Pcd { dir, .. } => dir
                .file_name()
                .map_or_else(|| "pcd".to_string(), |n| n.to_string_lossy().into_owned()),
            Input::Mcap { file, .. } => file
                .file_stem()
                .map_or("mcap".into(), |s| s.to_string_lossy().into_owned()),
        }
    }

    /// Where ground truth would have come from, for the "no metric" note.
    pub fn gt_hint(&self) -> String {
        match self {
            Input::Kitti { seq, .. } => format!("no ground truth poses/{seq}.txt"),
            Input::Pcd { .. } => "no --gt".into(),
            Input::Mcap { .. } => "no --gt-topic or --gt".into(),
        }
    }
}
