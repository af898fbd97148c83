//! `houghlo` command line: a thin layer over the library. Each subcommand lives in
//! `src/cmd/<name>.rs` and only parses arguments, calls the library and prints.

use clap::{Parser, Subcommand};

mod cmd;

#[derive(Parser)]
#[command(name = "houghlo", version, about = "LiDAR odometry by sparse 6D Hough voting")]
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
    /// Synthetic LiDAR sweeps along a trajectory, written in KITTI layout.
    Simulate(cmd::simulate::Args),
    /// Register two sweeps by Hough voting.
    Register(cmd::register::Args),
}

fn main() -> std::process::ExitCode {
    let cli = Cli::parse();
    init_logging(cli.verbose);
    let result = match cli.command {
        Command::Eval(a) => cmd::eval::run(a),
        Command::Simulate(a) => cmd::simulate::run(a),
        Command::Register(a) => cmd::register::run(a),
    };
    match result {
        Ok(()) => std::process::ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("error: {e:#}");
            std::process::ExitCode::FAILURE
        }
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
