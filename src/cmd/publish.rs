//! `houghlo publish`: the LiDAR process. Streams a KITTI sequence, a PCD directory, a ROS 2
//! bag or simulated sweeps into shared memory (iceoryx2) for `houghlo track`.

use std::time::{Duration, Instant};

use houghlo::Config;
use houghlo::ipc::Endpoints;
use houghlo::ipc::lidar::{self, PublishOptions};
use houghlo::odometry::record::Percentiles;
use houghlo::sim::ScenePreset;
use houghlo::source::{PcdOptions, SimSource, SweepSource};

use super::args::{ConfigArg, DistortionArg, WindowArgs};
use super::input::{Input, RecordingArgs};

#[derive(clap::Args)]
#[command(
    group(clap::ArgGroup::new("input").required(true).args(["kitti", "pcd", "mcap", "sim"])),
    mut_arg("frames", |a| a.help("At most this many frames (per pass with --loop)")),
    mut_arg("motion_distortion", |a| a
        .requires("sim")
        .conflicts_with_all(["kitti", "pcd", "mcap"])
        .help("With --sim: raw sweeps (each column cast from the sensor pose at its firing \
               time), each sent with its per-point times for the tracker's deskew"))
)]
pub struct Args {
    /// The recording to publish (each KITTI `.bin` is read straight into the shared-memory
    /// sample).
    #[command(flatten)]
    pub rec: RecordingArgs,
    /// Publish simulated sweeps (built-in route) instead of a recording.
    #[arg(long)]
    pub sim: bool,
    /// Scene preset of --sim.
    #[arg(long, visible_alias = "preset", value_enum, requires = "sim")]
    pub scene: Option<ScenePreset>,
    /// Seed of --sim.
    #[arg(long, default_value_t = 0, requires = "sim")]
    pub seed: u64,
    #[command(flatten)]
    pub window: WindowArgs,
    #[command(flatten)]
    pub distortion: DistortionArg,
    /// Sweeps per second; 0 = as fast as the tracker keeps up (each sweep is sent when the
    /// pose of the previous one arrived; the next is read meanwhile).
    #[arg(long, default_value_t = 10.0)]
    pub rate: f64,
    /// Start over after the last frame (each pass is a new track segment).
    #[arg(long = "loop")]
    pub looping: bool,
    /// Do not wait for a subscriber before the first sweep.
    #[arg(long)]
    pub no_wait: bool,
    #[command(flatten)]
    pub ipc: IpcArgs,
    /// Sensor id written into each sweep header.
    #[arg(long, default_value_t = 0)]
    pub sensor_id: u32,
    /// Rate 0: longest wait (ms) for the previous sweep's pose before sending anyway.
    #[arg(long, default_value_t = 2000)]
    pub pose_timeout_ms: u64,
}

/// `--config` and `--prefix`, shared by `publish`, `track` and `poses` (processes on one
/// prefix must agree on both).
#[derive(clap::Args)]
#[command(mut_arg("config", |a| a.help(
    "Config file (defaults = configs/kitti.toml): [ipc] and capacity.max_points"
)))]
pub struct IpcArgs {
    #[command(flatten)]
    pub config: ConfigArg,
    /// Service prefix (overrides ipc.prefix).
    #[arg(long)]
    pub prefix: Option<String>,
}

impl IpcArgs {
    /// Loads the config and applies `--prefix`.
    pub fn config(&self) -> anyhow::Result<Config> {
        ipc_config(self.config.config.as_deref(), self.prefix.as_deref())
    }
}

fn ipc_config(config: Option<&std::path::Path>, prefix: Option<&str>) -> anyhow::Result<Config> {
    let mut cfg = Config::load(config)?;
    if let Some(p) = prefix {
        let was = format!("{:?}", cfg.ipc.prefix);
        super::args::note_override(config, "--prefix", p, "ipc.prefix", was);
        cfg.ipc.prefix = p.to_string();
        cfg.validate(std::path::Path::new("--prefix"))?;
    }
    Ok(cfg)
}

/// A node name that tells `iox2 node list` users which process this is.
pub(crate) fn node_name(role: &str) -> String {
    format!("houghlo-{role}-{}", std::process::id())
}

pub fn run(a: Args) -> anyhow::Result<()> {
    anyhow::ensure!(
        a.rate.is_finite() && a.rate >= 0.0,
        "--rate must be >= 0 (0 = as fast as the tracker keeps up), got {}",
        a.rate
    );
    let cfg = a.ipc.config()?;
    let window = a.window.window(None);
    let input = Input::from_args(
        &a.rec,
        PcdOptions::default(),
        houghlo::rosbag::GroundTruth::None,
    )?;
    let mut source: Box<dyn SweepSource> = if let Some(input) = input {
        input.open(window, cfg.input.max_gap)?
    } else {
        let scene = a.scene.unwrap_or(ScenePreset::Urban);
        let raw = a.distortion.motion_distortion;
        let spec = super::sim_spec(None, None, scene, a.seed, window, raw);
        Box::new(SimSource::from_spec(&spec)?)
    };
    anyhow::ensure!(
        !source.is_empty(),
        "no frames selected (--start {} is past the end)",
        window.start
    );
    let ep = Endpoints::open(&node_name("publish"), &cfg)?;
    let opts = PublishOptions {
        rate_hz: a.rate,
        looping: a.looping,
        wait_for_subscriber: !a.no_wait,
        pose_timeout: Duration::from_millis(a.pose_timeout_ms),
        sensor_id: a.sensor_id,
        max_sweeps: None,
    };
    let t0 = Instant::now();
    let r = lidar::publish(&ep, source.as_mut(), &opts, &mut |e| {
        eprintln!("publish: {e}")
    })?;
    let secs = t0.elapsed().as_secs_f64();
    let lat = Percentiles::of(&r.latency_ms);
    println!(
        "publish: sent {} sweeps in {:.2} s ({:.1} Hz){}; {} poses back, tracker skipped {}; \
         sweep->pose latency p50 {:.2} ms p99 {:.2} ms max {:.2} ms; longest send+notify {:.3} ms; \
         truncated {}, cleaned {}, with per-point times {}, pose timeouts {}, unreadable {}",
        r.sent,
        secs,
        r.sent as f64 / secs.max(1e-9),
        if r.interrupted { " (interrupted)" } else { "" },
        r.poses,
        r.skipped_by_tracker,
        lat.p50,
        lat.p99,
        lat.max,
        r.max_send_ms,
        r.truncated,
        r.cleaned,
        r.timed,
        r.pose_timeouts,
        r.unreadable
    );
    Ok(())
}
