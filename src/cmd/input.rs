//! Which recording `replay` and `publish` read (a KITTI sequence, a PCD directory, a ROS 2
//! bag): the one place that turns the input flags into a [`SweepSource`].

use std::path::{Path, PathBuf};

use anyhow::Context;
use houghlo::SweepSource;
use houghlo::rosbag::{GroundTruth, McapOptions, McapSource};
use houghlo::source::{KittiSource, PcdOptions, PcdSource, Window};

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
    /// The input of `--kitti/--seq`, `--pcd` (with what the directory lacks) or `--mcap`
    /// (with its ground truth); `None` when none is given.
    pub fn from_args(
        kitti: Option<&Path>,
        seq: Option<&str>,
        pcd: Option<(&Path, PcdOptions)>,
        mcap: &McapArgs,
        mcap_gt: GroundTruth,
    ) -> anyhow::Result<Option<Input>> {
        if let Some(root) = kitti {
            let seq = seq.context("--kitti needs --seq XX")?;
            return Ok(Some(Input::Kitti {
                root: root.to_path_buf(),
                seq: seq.to_string(),
            }));
        }
        if let Some((dir, opts)) = pcd {
            return Ok(Some(Input::Pcd {
                dir: dir.to_path_buf(),
                opts,
            }));
        }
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

    /// The source over `window`.
    pub fn open(&self, window: Window) -> anyhow::Result<Box<dyn SweepSource>> {
        Ok(match self {
            Input::Kitti { root, seq } => Box::new(KittiSource::open(root, seq, window)?),
            Input::Pcd { dir, opts } => Box::new(PcdSource::open(dir, opts, window)?),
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
