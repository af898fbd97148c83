//! `houghlo calibrate`: estimates the sensor's elevation offset (`intrinsics.elevation_offset`)
//! from a drive, without ground truth ([`houghlo::calibrate`]), and prints it as a config
//! line.

use anyhow::Context;
use houghlo::calibrate::{self, Criterion, Options};
use houghlo::rosbag::GroundTruth;
use houghlo::source::PcdOptions;

use super::args::{ConfigArg, DeskewArg, JsonArg, WindowArgs, finite_f64};
use super::input::{Input, RecordingArgs};

#[derive(clap::Args)]
#[command(
    group(clap::ArgGroup::new("input").required(true).args(["kitti", "pcd", "mcap"])),
    mut_arg("kitti", |a| a.requires("seq")),
)]
pub struct Args {
    #[command(flatten)]
    pub rec: RecordingArgs,
    #[command(flatten)]
    pub window: WindowArgs,
    #[command(flatten)]
    pub config: ConfigArg,
    #[command(flatten)]
    pub deskew: DeskewArg,
    /// Smallest candidate offset (deg).
    #[arg(long, default_value_t = -0.4, value_parser = finite_f64, allow_negative_numbers = true)]
    pub from: f64,
    /// Largest candidate offset (deg).
    #[arg(long, default_value_t = 0.4, value_parser = finite_f64, allow_negative_numbers = true)]
    pub to: f64,
    /// Spacing of the candidates (deg); one odometry run each.
    #[arg(long, default_value_t = 0.1, value_parser = finite_f64)]
    pub by: f64,
    /// What makes an offset right: `pitch` (the pitch drift against the ground truth, a
    /// KITTI sequence's poses/XX.txt, is zero: a survey drive) or `ground` (the ground seen
    /// from different ranges agrees; no ground truth needed). Default: pitch when the input
    /// has ground truth, else ground.
    #[arg(long, value_parser = ["pitch", "ground"])]
    pub criterion: Option<String>,
    /// Measure the ground of every K-th sweep (every sweep is registered).
    #[arg(long, default_value_t = 2, value_parser = clap::value_parser!(u64).range(1..))]
    pub every: u64,
    #[command(flatten)]
    pub json: JsonArg,
}

pub fn run(a: Args) -> anyhow::Result<()> {
    let cfg = a.deskew.apply(a.config.load()?, &a.config);
    if !(a.by > 0.0 && a.to > a.from) {
        anyhow::bail!("--from must be below --to and --by positive");
    }
    let n = ((a.to - a.from) / a.by + 1e-9).floor() as usize + 1;
    if !(3..=41).contains(&n) {
        anyhow::bail!("--from/--to/--by give {n} candidates: use 3 to 41");
    }
    let input = Input::from_args(&a.rec, PcdOptions::default(), GroundTruth::None)?
        .context("give --kitti DIR --seq XX, --pcd DIR or --mcap FILE")?;
    let mut src = input.open(a.window.window(None), cfg.input.max_gap)?;
    let has_gt = (0..src.len()).all(|i| src.gt_cam(i).is_some());
    let criterion = match a.criterion.as_deref() {
        Some("pitch") => Criterion::Pitch,
        Some(_) => Criterion::Ground,
        None if has_gt => Criterion::Pitch,
        None => Criterion::Ground,
    };
    let opts = Options {
        criterion,
        candidates: (0..n).map(|k| a.from + k as f64 * a.by).collect(),
        every: a.every as usize,
        ..Options::default()
    };
    eprintln!(
        "calibrate: {n} candidate offsets, one odometry run of {} sweeps each (-v logs each)",
        src.len()
    );
    let c = calibrate::calibrate(&cfg, src.as_mut(), &opts)?;
    if a.json.json {
        println!("{}", serde_json::to_string(&c)?);
    } else {
        let opt = |v: Option<f64>| v.map_or_else(|| "n/a".into(), |v| format!("{v:.3}"));
        println!(
            "{:>10} {:>16} {:>8} {:>8} {:>14} {:>15}",
            "offset deg",
            "ground spread m",
            "columns",
            "t_err %",
            "r_err deg/100m",
            "pitch deg/100m"
        );
        for k in &c.candidates {
            println!(
                "{:>10.3} {:>16.5} {:>8} {:>8} {:>14} {:>15}",
                k.offset_deg,
                k.ground_spread_m,
                k.columns,
                opt(k.t_err_pct),
                opt(k.r_err_deg_per_100m),
                opt(k.pitch_deg_per_100m)
            );
        }
        let how = match c.criterion {
            Criterion::Pitch => "the pitch drift against the ground truth crosses zero",
            Criterion::Ground => "the ground agrees best across sweeps",
        };
        println!(
            "estimate over {} sweeps (where {how}); in the sensor's config:\n\n[intrinsics]\nelevation_offset = {:.3}",
            c.sweeps, c.elevation_offset_deg
        );
    }
    Ok(())
}
