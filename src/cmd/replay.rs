//! `houghlo replay`: streams a KITTI sequence or a PCD directory through the odometry,
//! writes the trajectory (cam0, KITTI format) and per-sweep stats, and prints the metric
//! when ground truth exists.

use std::path::{Path, PathBuf};

use houghlo::source::{KittiSource, PcdOptions, PcdSource, SweepSource, Window};

use super::args::{ConfigArg, DeskewArg, JsonArg, SeedArg, WindowArgs};
use super::offline::{self, Files};

/// Where the sweeps come from: exactly one of these.
#[derive(clap::Args)]
#[group(required = true, multiple = false)]
pub struct InputArgs {
    /// KITTI odometry root (holds `sequences/XX/` and optionally `poses/XX.txt`); with --seq.
    #[arg(long, requires = "seq")]
    pub kitti: Option<PathBuf>,
    /// Directory of `*.pcd` sweeps (PCL ascii, binary or binary_compressed), ordered by the
    /// number in their names; with --times, --gt, --calib.
    #[arg(long, value_name = "DIR")]
    pub pcd: Option<PathBuf>,
}

#[derive(clap::Args)]
pub struct Args {
    #[command(flatten)]
    pub input: InputArgs,
    /// Sequence name with --kitti, e.g. 00.
    // `requires` alone is not checked when the required argument conflicts with a present
    // one (--pcd): clap drops such requirements, so the conflict is stated too.
    #[arg(long, requires = "kitti", conflicts_with = "pcd")]
    pub seq: Option<String>,
    /// With --pcd: sweep stamps, one line (s) a sweep in the directory's order (KITTI
    /// `times.txt`); 10 Hz without it.
    #[arg(long, requires = "pcd", conflicts_with = "kitti", value_name = "FILE")]
    pub times: Option<PathBuf>,
    /// With --pcd: ground truth, a KITTI poses line a sweep (in the sensor frame, or the
    /// frame --calib's Tr maps to).
    #[arg(long, requires = "pcd", conflicts_with = "kitti", value_name = "POSES")]
    pub gt: Option<PathBuf>,
    /// With --pcd: a KITTI calib.txt whose Tr maps the sensor to the ground truth's frame
    /// (cam0); without it Tr is the identity (poses in the sensor frame).
    #[arg(long, requires = "pcd", conflicts_with = "kitti", value_name = "FILE")]
    pub calib: Option<PathBuf>,
    #[command(flatten)]
    pub window: WindowArgs,
    /// Output directory for `<stem>.txt` (poses, cam0) and `<stem>_stats.csv`; the stem is
    /// the sequence name (--kitti) or the directory's name (--pcd).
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

/// The input of a replay, chosen by [`InputArgs`].
enum Input<'a> {
    Kitti { root: &'a Path, seq: &'a str },
    Pcd { dir: &'a Path, opts: PcdOptions },
}

impl<'a> Input<'a> {
    fn of(a: &'a Args) -> anyhow::Result<Input<'a>> {
        match (&a.input.kitti, &a.input.pcd) {
            (Some(root), None) => Ok(Input::Kitti {
                root,
                seq: a
                    .seq
                    .as_deref()
                    .ok_or_else(|| anyhow::anyhow!("--kitti needs --seq"))?,
            }),
            (None, Some(dir)) => Ok(Input::Pcd {
                dir,
                opts: PcdOptions {
                    times: a.times.clone(),
                    gt: a.gt.clone(),
                    calib: a.calib.clone(),
                },
            }),
            _ => anyhow::bail!("give one of --kitti or --pcd"),
        }
    }

    fn open(&self, window: Window) -> anyhow::Result<Box<dyn SweepSource>> {
        Ok(match self {
            Input::Kitti { root, seq } => Box::new(KittiSource::open(root, seq, window)?),
            Input::Pcd { dir, opts } => Box::new(PcdSource::open(dir, opts, window)?),
        })
    }

    /// The output files' stem and the run's name.
    fn stem(&self) -> String {
        match self {
            Input::Kitti { seq, .. } => seq.to_string(),
            Input::Pcd { dir, .. } => dir
                .file_name()
                .map_or_else(|| "pcd".to_string(), |n| n.to_string_lossy().into_owned()),
        }
    }

    /// Why there is no metric.
    fn no_gt(&self) -> String {
        match self {
            Input::Kitti { seq, .. } => format!("no ground truth poses/{seq}.txt"),
            Input::Pcd { .. } => "no --gt".to_string(),
        }
    }
}

pub fn run(a: Args) -> anyhow::Result<()> {
    let cfg = a.deskew.apply(a.config.load()?);
    let input = Input::of(&a)?;
    let mut src = input.open(a.window.window(None))?;
    if let Some(p) = &a.plot {
        houghlo::plot::check_writable(p)?;
    }
    let stem = input.stem();
    let files = Files::new(&a.out, &stem, false);
    let run = offline::run(&cfg, src.as_mut(), a.seed_motion.seed_motion, &files)?;
    let written = offline::write(&run, &files)?;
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
        if let Some(p) = &a.plot {
            println!("wrote {}", p.display());
        }
        if run.gt_cam.is_none() {
            println!("({}: no metric)", input.no_gt());
        }
    }
    Ok(())
}
