//! Argument groups shared by several subcommands (`#[command(flatten)]`), so a flag has one
//! name, default and meaning everywhere. A command that needs a more specific help line
//! overrides it with `#[command(mut_arg(...))]`.

use std::fmt::Display;
use std::path::{Path, PathBuf};

use houghlo::Config;
use houghlo::deskew::DeskewMode;
use houghlo::hough::RefineMode;
use houghlo::source::Window;

/// `--config`: the odometry config.
#[derive(clap::Args)]
pub struct ConfigArg {
    /// Config file (defaults = configs/kitti.toml; a file only needs the keys it changes).
    #[arg(long)]
    pub config: Option<PathBuf>,
}

impl ConfigArg {
    /// The file given with `--config`, or the built-in default.
    pub fn load(&self) -> anyhow::Result<Config> {
        Ok(Config::load(self.config.as_deref())?)
    }

    /// See [`note_override`].
    pub fn note_override(&self, flag: &str, value: impl Display, key: &str, was: impl Display) {
        note_override(self.config.as_deref(), flag, value, key, was);
    }
}

/// A flag overrides its config key only when it is given (a flag that is not given leaves
/// the file's value, or the built-in default). When the config file sets the key too, this
/// says on stderr which won: `--threads 2 overrides `threads = 1` of FILE`.
pub fn note_override(
    config: Option<&Path>,
    flag: &str,
    value: impl Display,
    key: &str,
    was: impl Display,
) {
    if let Some(p) = config
        && Config::file_sets(p, key)
    {
        eprintln!(
            "{flag} {value} overrides `{key} = {was}` of {}",
            p.display()
        );
    }
}

/// `cfg` with `--threads` applied when it was given.
pub fn apply_threads(cfg: &mut Config, threads: Option<usize>, config: &ConfigArg) {
    if let Some(t) = threads {
        config.note_override("--threads", t, "threads", cfg.threads);
        cfg.threads = t;
    }
}

/// `cfg` with `--refine` applied when it was given (it replaces `hough.refine` and its
/// older name `hough.smooth`).
pub fn apply_refine(cfg: &mut Config, refine: Option<RefineMode>, config: &ConfigArg) {
    if let Some(m) = refine {
        let name = |m: RefineMode| format!("{m:?}").to_lowercase();
        for key in ["hough.refine", "hough.smooth"] {
            let was = match key {
                "hough.refine" => format!("{:?}", name(cfg.hough.refine_mode())),
                _ => format!("{}", cfg.hough.smooth.unwrap_or(true)),
            };
            config.note_override("--refine", name(m), key, was);
        }
        cfg.hough.set_refine(m);
    }
}

/// `--start`, `--frames`, `--step`: which frames of a sequence or trajectory.
#[derive(clap::Args)]
pub struct WindowArgs {
    /// First frame of the sequence (or pose of the trajectory).
    #[arg(long, default_value_t = 0)]
    pub start: usize,
    /// At most this many sweeps (after --step), at least 1.
    #[arg(long, value_parser = positive_usize)]
    pub frames: Option<usize>,
    /// Use every K-th frame / pose (dropped frames); the ground truth is subsampled the
    /// same way.
    #[arg(long, default_value_t = 1, value_parser = clap::value_parser!(u64).range(1..))]
    pub step: u64,
}

/// A count of at least 1 (`--frames 0` would select nothing).
fn positive_usize(v: &str) -> Result<usize, String> {
    match v.parse::<usize>() {
        Ok(0) => Err("must be at least 1".into()),
        Ok(n) => Ok(n),
        Err(e) => Err(e.to_string()),
    }
}

/// A finite number (NaN and infinity make every comparison with it false).
pub fn finite_f64(v: &str) -> Result<f64, String> {
    match v.parse::<f64>() {
        Ok(x) if x.is_finite() => Ok(x),
        Ok(_) => Err("must be a finite number".into()),
        Err(e) => Err(e.to_string()),
    }
}

impl WindowArgs {
    /// The window, with `default_frames` when `--frames` is not given.
    pub fn window(&self, default_frames: Option<usize>) -> Window {
        Window {
            start: self.start,
            frames: self.frames.or(default_frames),
            step: self.step as usize,
        }
    }
}

/// `--seed-motion`: the motion prior starts from the ground truth's first motion.
#[derive(clap::Args)]
pub struct SeedArg {
    /// Seed the motion prior with the ground truth's first motion, as wheel odometry would
    /// at start-up (otherwise the first motion is measured, or assumed standing still where
    /// the scene cannot measure it: a tunnel, a road with rails and ground only).
    #[arg(long)]
    pub seed_motion: bool,
}

/// `--json`: one machine-readable object on stdout (logs go to stderr).
#[derive(clap::Args)]
pub struct JsonArg {
    /// Print exactly one JSON object on stdout instead of the tables.
    #[arg(long)]
    pub json: bool,
}

/// `--deskew`: overrides `deskew.mode` of the config.
#[derive(clap::Args)]
pub struct DeskewArg {
    /// Deskew raw sweeps: off, azimuth (time from the azimuth and `deskew.spin`: raw
    /// sweeps without per-point time, e.g. KITTI raw as .bin), timestamps (the sweep's
    /// per-point times), auto (timestamps when present, else off). Default: the config's
    /// `deskew.mode` (auto).
    #[arg(long, value_name = "MODE")]
    pub deskew: Option<DeskewMode>,
}

impl DeskewArg {
    /// `cfg` (loaded from `config`) with `--deskew` applied when it was given.
    pub fn apply(&self, mut cfg: Config, config: &ConfigArg) -> Config {
        if let Some(m) = self.deskew {
            let was = format!("{:?}", cfg.deskew.mode.as_str());
            config.note_override("--deskew", m.as_str(), "deskew.mode", was);
            cfg.deskew.mode = m;
        }
        cfg
    }
}

/// `--motion-distortion`: raw simulated sweeps.
#[derive(clap::Args)]
pub struct DistortionArg {
    /// Simulate raw sweeps: each column cast from the sensor pose at its firing time, the
    /// points in the sensor frame of that time, with per-point times (off: motion-
    /// compensated sweeps, as KITTI odometry's).
    #[arg(long)]
    pub motion_distortion: bool,
}
