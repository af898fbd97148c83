//! `houghlo bench`: latency, memory and allocations of `Odometry::push` on real or
//! simulated sweeps, with a verified thread count. The measuring lives in
//! `houghlo::bench`; this only parses arguments and prints.

use std::path::PathBuf;

use houghlo::bench::{self, Options, Sweeps};
use houghlo::sim::ScenePreset;
use houghlo::source::{KittiSource, SimSource};

use super::args::{ConfigArg, DeskewArg, DistortionArg, JsonArg, WindowArgs, apply_threads};

/// Simulated sweeps when `--frames` is not given.
const DEFAULT_SIM_FRAMES: usize = 300;

#[derive(clap::Args)]
#[command(mut_arg("frames", |a| a.help(
    "Sweeps to load (all of the sequence / 300 simulated when omitted). All are held in \
     memory (~2 MB per 120k-point sweep) so reading is not timed"
)))]
pub struct Args {
    /// KITTI odometry root (holds `sequences/XX/`); needs `--seq`.
    #[arg(long, requires = "seq", conflicts_with = "sim")]
    pub kitti: Option<PathBuf>,
    /// KITTI sequence name, e.g. 00.
    #[arg(long)]
    pub seq: Option<String>,
    /// Simulated sweeps instead of KITTI (scene/trajectory options as in `houghlo demo`).
    #[arg(long, required_unless_present_any = ["kitti", "memory"])]
    pub sim: bool,
    /// Only measure the heap each `capacity.*` key of the config costs (no sweeps).
    #[arg(long, conflicts_with_all = ["kitti", "sim"])]
    pub memory: bool,
    /// With `--sim`: KITTI ground-truth poses file (cam0) to drive along instead of the
    /// built-in route.
    #[arg(long)]
    pub trajectory: Option<PathBuf>,
    /// With `--sim --trajectory`: `calib.txt` with its `Tr` (seq 00-02's when omitted).
    #[arg(long)]
    pub calib: Option<PathBuf>,
    /// With `--sim`: scene around the route.
    #[arg(long, visible_alias = "scene", value_enum, default_value_t = ScenePreset::Urban)]
    pub preset: ScenePreset,
    /// With `--sim`: simulator seed (scene and noise).
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    #[command(flatten)]
    pub window: WindowArgs,
    /// Sweeps pushed before latency and allocations are recorded.
    #[arg(long, default_value_t = 5)]
    pub warmup: usize,
    /// Threads of the odometry's rayon pool (verified). Overrides the config's `threads`
    /// when given; default: the config's (2).
    #[arg(long)]
    pub threads: Option<usize>,
    /// Sample RSS every this many sweeps.
    #[arg(long, default_value_t = 100)]
    pub rss_every: usize,
    #[command(flatten)]
    pub config: ConfigArg,
    #[command(flatten)]
    pub deskew: DeskewArg,
    /// With `--sim`: raw sweeps (see `houghlo demo --motion-distortion`).
    #[command(flatten)]
    pub distortion: DistortionArg,
    #[command(flatten)]
    pub json: JsonArg,
}

pub fn run(a: Args) -> anyhow::Result<()> {
    let mut cfg = a.deskew.apply(a.config.load()?, &a.config);
    apply_threads(&mut cfg, a.threads, &a.config);
    if a.memory {
        let m = bench::memory(&cfg)?;
        if a.json.json {
            println!("{}", m.json()?);
        } else {
            print!("{}", m.table());
        }
        return Ok(());
    }
    let max_points = cfg.capacity.max_points;
    let data = match (&a.kitti, &a.seq) {
        (Some(root), Some(seq)) => {
            let mut src = KittiSource::open(root, seq, a.window.window(None))?;
            Sweeps::load(&mut src, max_points)?
        }
        _ => {
            let spec = super::sim_spec(
                a.trajectory.as_deref(),
                a.calib.clone(),
                a.preset,
                a.seed,
                a.window.window(Some(DEFAULT_SIM_FRAMES)),
                a.distortion.motion_distortion,
            );
            Sweeps::load(&mut SimSource::from_spec(&spec)?, max_points)?
        }
    };
    if data.truncated > 0 {
        tracing::warn!(
            "{} sweeps had more than capacity.max_points = {max_points} points; cut",
            data.truncated
        );
    }
    let opts = Options {
        threads: cfg.threads,
        warmup: a.warmup,
        rss_every: a.rss_every,
    };
    let report = bench::run(&cfg, &data, &opts)?;
    if a.json.json {
        println!("{}", report.json()?);
    } else {
        print!("{}", report.table());
    }
    Ok(())
}
