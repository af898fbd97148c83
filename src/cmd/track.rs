//! `houghlo track`: the odometry process. Receives sweeps over iceoryx2, runs the odometry
//! on each sample in shared memory and publishes one pose per sweep.

use std::path::PathBuf;
use std::time::Duration;

use anyhow::Context;
use houghlo::ipc::Endpoints;
use houghlo::ipc::tracker::{TrackOptions, Tracker};
use houghlo::kitti;
use houghlo::pose_writer::Trajectory;

use super::args::DeskewArg;
use super::publish::{IpcArgs, node_name};

#[derive(clap::Args)]
pub struct Args {
    #[command(flatten)]
    pub ipc: IpcArgs,
    #[command(flatten)]
    pub deskew: DeskewArg,
    /// Output directory: `poses.txt` (first segment, KITTI cam0 format) and
    /// `poses_segN.txt` for later segments, a line per pose as it is tracked; `track.json`
    /// (counts, files written) on exit. A directory that holds an earlier run's
    /// trajectory keeps it: this run's files continue the numbering after it.
    #[arg(long)]
    pub out: Option<PathBuf>,
    /// calib.txt whose Tr converts velodyne poses to cam0 (default: KITTI seq 00-02).
    #[arg(long)]
    pub calib: Option<PathBuf>,
    /// Exit after this many poses (default: until SIGINT/SIGTERM).
    #[arg(long)]
    pub count: Option<u64>,
    /// Testing: hold each sample this long after the odometry (a slow odometry).
    #[arg(long, hide = true, default_value_t = 0)]
    pub delay_ms: u64,
    /// How often dead peers are reaped and publishers counted (ms).
    #[arg(long, hide = true, default_value_t = 1000)]
    pub reap_ms: u64,
}

pub fn run(a: Args) -> anyhow::Result<()> {
    if let Some(out) = &a.out {
        super::paths::Paths::new()
            .input("--config", a.ipc.config.config.as_deref())
            .input("--calib", a.calib.as_deref())
            .dir("--out", out, &["poses.txt", "track.json"])?;
    }
    let cfg = a.deskew.apply(a.ipc.config()?, &a.ipc.config);
    let tr = match &a.calib {
        Some(p) => kitti::read_calib_tr(p)?,
        None => kitti::default_tr(),
    };
    // The outputs are created before the first sweep (a path that cannot be written fails
    // now, not after the work), and each pose is written and flushed before it is
    // published: a kill or a later error leaves every pose computed so far on disk.
    // `track.json` is written whole on exit (an old one stays as it was until then).
    let mut outputs = match &a.out {
        Some(out) => {
            super::offline::create_dir(out)?;
            let json = out.join("track.json");
            houghlo::atomic::check_writable(&json)?;
            let t = Trajectory::continuing(out, &tr)?;
            if t.first_file_segment() > 0 {
                eprintln!(
                    "track: {} holds an earlier run's trajectory: kept; this run's poses go \
                     to {} and on",
                    out.display(),
                    houghlo::pose_writer::segment_file(out, t.first_file_segment()).display()
                );
            }
            Some((t, json))
        }
        None => None,
    };
    let mut tracker = Tracker::new(&cfg)?;
    let opts = TrackOptions {
        count: a.count,
        delay: Duration::from_millis(a.delay_ms),
        reap_interval: Duration::from_millis(a.reap_ms.max(10)),
        ..TrackOptions::default()
    };
    let mut trajectory = outputs.as_mut().map(|(t, _)| t);
    // The whole service loop runs on the odometry's pool thread, ports included: then a
    // sweep's receive -> push allocates nothing (`track.json` counts it, and the one
    // allocation iceoryx2 0.10 makes per pose publish separately). One flushed line per
    // pose costs one write to the page cache on that thread, about what waking a writer
    // thread would cost, and it allocates nothing.
    let result = tracker.in_pool(|tracker| {
        let ep = Endpoints::open(&node_name("track"), &cfg)?;
        tracker.run(
            &ep,
            &opts,
            &mut |e| eprintln!("track: {e}"),
            &mut |rec| match trajectory.as_deref_mut() {
                Some(t) => t.push(&rec),
                None => Ok(()),
            },
        )
    });
    if let Some((t, json)) = outputs {
        let mut summary = serde_json::to_value(tracker.counts)?;
        summary["files"] = t
            .written()
            .files
            .iter()
            .map(|(p, n)| serde_json::json!({ "path": p, "poses": n }))
            .collect();
        let text = serde_json::to_string_pretty(&summary)?;
        houghlo::atomic::write(&json, text.as_bytes())
            .with_context(|| format!("writing {}", json.display()))?;
    }
    result?;
    print_counts(&tracker);
    Ok(())
}

fn print_counts(tracker: &Tracker) {
    let c = &tracker.counts;
    println!(
        "track: {} poses ({} tracked, {} rejected), {} skipped, {} non-finite points cleaned, \
         {} with per-point times ({} deskewed), {} segment(s), {} publisher(s) lost",
        c.poses,
        c.accepted,
        c.rejected,
        c.skipped,
        c.cleaned_points,
        c.timed,
        c.deskewed,
        c.segments,
        c.publishers_lost
    );
}
