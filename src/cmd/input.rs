//! Which recording `replay` and `publish` read: the one place that turns the input flags
//! into a [`SweepSource`].

use std::path::{Path, PathBuf};

use anyhow::Context;
use houghlo::SweepSource;
use houghlo::rosbag::{GroundTruth, McapOptions, McapSource};
use houghlo::source::{KittiSource, Window};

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

/// Ground truth of `--mcap`: `--gt-topic T` or `--gt POSES`.
#[derive(clap::Args)]
pub struct McapGtArgs {
    /// Ground truth of --mcap: a geometry_msgs/msg/PoseStamped or nav_msgs/msg/Odometry topic
    /// of sensor poses, matched to the sweeps by stamp.
    #[arg(long, requires = "mcap", value_name = "TOPIC", conflicts_with = "gt")]
    pub gt_topic: Option<String>,
    /// Ground truth of --mcap: a KITTI poses file of sensor poses, one per message of the
    /// topic.
    #[arg(long, requires = "mcap", value_name = "POSES")]
    pub gt: Option<PathBuf>,
}

/// A recording to read.
pub enum Input {
    Kitti { root: PathBuf, seq: String },
    Mcap { file: PathBuf, opts: McapOptions },
}

impl Input {
    /// The input of `--kitti/--seq` or `--mcap` (with its ground truth, when given); `None`
    /// when neither is given.
    pub fn from_args(
        kitti: Option<&Path>,
        seq: Option<&str>,
        mcap: &McapArgs,
        gt: Option<&McapGtArgs>,
    ) -> anyhow::Result<Option<Input>> {
        if let Some(root) = kitti {
            let seq = seq.context("--kitti needs --seq XX")?;
            return Ok(Some(Input::Kitti {
                root: root.to_path_buf(),
                seq: seq.to_string(),
            }));
        }
        let Some(file) = &mcap.mcap else {
            return Ok(None);
        };
        let gt = match gt.map(|g| (&g.gt_topic, &g.gt)) {
            Some((Some(t), None)) => GroundTruth::Topic(t.clone()),
            Some((None, Some(p))) => GroundTruth::Poses(p.clone()),
            Some((Some(_), Some(_))) => anyhow::bail!("--gt-topic and --gt: give one"),
            _ => GroundTruth::None,
        };
        let opts = McapOptions {
            topic: mcap.topic.clone(),
            gt,
            window: Window::default(),
        };
        Ok(Some(Input::Mcap {
            file: file.clone(),
            opts,
        }))
    }

    /// The source over `window`.
    pub fn open(&self, window: Window) -> anyhow::Result<Box<dyn SweepSource>> {
        Ok(match self {
            Input::Kitti { root, seq } => Box::new(KittiSource::open(root, seq, window)?),
            Input::Mcap { file, opts } => Box::new(self.open_mcap(file, opts, window)?),
        })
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

    /// The stem of the output files: the sequence, or the bag's file name.
    pub fn stem(&self) -> String {
        match self {
            Input::Kitti { seq, .. } => seq.clone(),
            Input::Mcap { file, .. } => file
                .file_stem()
                .map_or("mcap".into(), |s| s.to_string_lossy().into_owned()),
        }
    }

    /// Where ground truth would have come from, for the "no metric" note.
    pub fn gt_hint(&self) -> String {
        match self {
            Input::Kitti { seq, .. } => format!("no ground truth poses/{seq}.txt"),
            Input::Mcap { .. } => "no --gt-topic or --gt".into(),
        }
    }
}
