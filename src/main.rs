//! `houghlo` command line: a thin layer over the library. Each subcommand lives in
//! `src/cmd/<name>.rs` and only parses arguments, calls the library and prints.

use clap::{Parser, Subcommand};

mod cmd;

/// Counts allocations (`houghlo bench` reports them per sweep). Cost: relaxed atomic
/// increments per allocation, see `houghlo::alloc`.
#[global_allocator]
static GLOBAL: houghlo::alloc::CountingAlloc = houghlo::alloc::CountingAlloc;

#[derive(Parser)]
#[command(
    name = "houghlo",
    version,
    about = "LiDAR odometry by sparse 6D Hough voting"
)]
struct Cli {
    /// More logging (-v info, -vv debug, -vvv trace). RUST_LOG overrides.
    #[arg(short, long, action = clap::ArgAction::Count, global = true)]
    verbose: u8,
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand)]
enum Command {
    /// KITTI odometry metric (devkit), ATE and RPE of an estimate against ground truth.
    Eval(cmd::eval::Args),
    /// Synthetic LiDAR sweeps along a trajectory, written in KITTI layout or as a ROS 2 bag.
    Simulate(cmd::simulate::Args),
    /// Register two sweeps by Hough voting.
    Register(cmd::register::Args),
    /// Stream a KITTI sequence, a PCD directory or a ROS 2 bag through the odometry; write
    /// poses, stats and the metric.
    Replay(cmd::replay::Args),
    /// Estimate the sensor's elevation offset (`intrinsics.elevation_offset`) from a drive,
    /// without ground truth.
    Calibrate(cmd::calibrate::Args),
    /// Simulate a drive in process and run the odometry on it (no download needed).
    Demo(cmd::demo::Args),
    /// LiDAR process: publish sweeps (KITTI, a ROS 2 bag or simulated) over iceoryx2 shared
    /// memory.
    Publish(cmd::publish::Args),
    /// Odometry process: track sweeps from shared memory, publish one pose per sweep.
    Track(cmd::track::Args),
    /// Print (or save) the pose stream of `houghlo track`.
    Poses(cmd::poses::Args),
    /// Latency, memory and allocations of the odometry on 2 cores (or --threads).
    Bench(cmd::bench::Args),
    /// Global registration recall and time on KITTI-protocol pairs (>= 10 m apart).
    Recall(cmd::recall::Args),
    /// Train the learned Hough refinement on simulated pairs; write its weights file.
    TrainRefine(cmd::train_refine::Args),
}

fn main() -> std::process::ExitCode {
    let cli = parse();
    init_logging(cli.verbose);
    // The commands that run until stopped end cleanly on the first SIGINT/SIGTERM (see
    // `cmd::signals`); the others keep the default action (they end at once).
    if matches!(
        cli.command,
        Command::Replay(_) | Command::Publish(_) | Command::Track(_) | Command::Poses(_)
    ) && let Err(e) = cmd::signals::install()
    {
        eprintln!("error: {e:#}");
        return std::process::ExitCode::FAILURE;
    }
    let result = match cli.command {
        Command::Eval(a) => cmd::eval::run(a),
        Command::Simulate(a) => cmd::simulate::run(a),
        Command::Register(a) => cmd::register::run(a),
        Command::Replay(a) => cmd::replay::run(a),
        Command::Calibrate(a) => cmd::calibrate::run(a),
        Command::Demo(a) => cmd::demo::run(a),
        Command::Publish(a) => cmd::publish::run(a),
        Command::Track(a) => cmd::track::run(a),
        Command::Poses(a) => cmd::poses::run(a),
        Command::Bench(a) => cmd::bench::run(a),
        Command::Recall(a) => cmd::recall::run(a),
        Command::TrainRefine(a) => cmd::train_refine::run(a),
    };
    match result {
        Ok(()) => {
            cmd::signals::finish();
            std::process::ExitCode::SUCCESS
        }
        Err(e) => {
            eprintln!("error: {e:#}");
            std::process::ExitCode::FAILURE
        }
    }
}

/// Parses the command line. Every option that takes a value accepts a negative number as
/// that value (`--prior -1 0 ...`, `--rate -1`): clap would otherwise take `-1` for an
/// unknown flag and say "unexpected argument", where the option's own check names the
/// option and the allowed range. Only values that read as numbers are let through, so a
/// mistyped flag is still reported as one.
fn parse() -> Cli {
    use clap::{CommandFactory, FromArgMatches};
    let cmd = Cli::command().mut_subcommands(|sc| {
        sc.mut_args(|a| match a.get_action().takes_values() {
            true => a.allow_negative_numbers(true),
            false => a,
        })
    });
    let args = std::env::args_os().map(positional_negative);
    Cli::from_arg_matches(&cmd.get_matches_from(args)).unwrap_or_else(|e| e.exit())
}

/// A negative number in exponent form with a signed exponent (`-3e-6`, as `--json` prints
/// values below 1e-5: a transform copied into `--prior`) in positional notation, the same
/// `f64` (`Display` prints the shortest digits that read back exactly): clap's number test
/// allows no sign after the `e` and would take it for flags.
fn positional_negative(arg: std::ffi::OsString) -> std::ffi::OsString {
    match arg.to_str() {
        Some(s) if s.starts_with('-') && s.contains(['e', 'E']) => match s.parse::<f64>() {
            Ok(v) if v.is_finite() => v.to_string().into(),
            _ => arg,
        },
        _ => arg,
    }
}

fn init_logging(verbose: u8) {
    use tracing_subscriber::EnvFilter;
    let default = match verbose {
        0 => "warn",
        1 => "info",
        2 => "debug",
        _ => "trace",
    };
    let filter = EnvFilter::try_from_default_env().unwrap_or_else(|_| EnvFilter::new(default));
    // Logs go to stderr so `--json` output on stdout stays one parseable object.
    tracing_subscriber::fmt()
        .with_env_filter(filter)
        .with_writer(std::io::stderr)
        .init();
}
