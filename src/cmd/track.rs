//! `houghlo track`: the odometry process. Receives sweeps over iceoryx2, runs the odometry
//! on each sample in shared memory and publishes one pose per sweep.

use std::path::PathBuf;
use std::time::Duration;

use anyhow::Context;
use houghlo::ipc::Endpoints;
use houghlo::ipc::tracker::{TrackOptions, Tracker};
use houghlo::kitti;
use houghlo::pose_writer::{self, PoseRecord, Queue as PoseQueue};

use super::args::DeskewArg;
use super::publish::{IpcArgs, node_name};

#[derive(clap::Args)]
pub struct Args {
    #[command(flatten)]
    pub ipc: IpcArgs,
    #[command(flatten)]
    pub deskew: DeskewArg,
    /// Write the trajectory here on exit: `poses.txt` (first segment, KITTI cam0 format),
    /// `poses_segN.txt` for later segments, `track.json` (counts).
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
    let cfg = a.deskew.apply(a.ipc.config()?);
    let tr = match &a.calib {
        Some(p) => kitti::read_calib_tr(p)?,
        None => kitti::default_tr(),
    };
    if let Some(out) = &a.out {
        std::fs::create_dir_all(out).with_context(|| format!("creating {}", out.display()))?;
    }
    let mut tracker = Tracker::new(&cfg)?;
    let opts = TrackOptions {
        count: a.count,
        delay: Duration::from_millis(a.delay_ms),
        reap_interval: Duration::from_millis(a.reap_ms.max(10)),
        ..TrackOptions::default()
    };
    // The whole service loop runs on the odometry's pool thread, ports included: then a
    // sweep's receive -> push allocates nothing (`track.json` counts it, and the one
    // allocation iceoryx2 0.10 makes per pose publish separately).
    let serve = |tracker: &mut Tracker, poses: &mut (dyn FnMut(PoseRecord) + Send)| {
        tracker.in_pool(|tracker| {
            let ep = Endpoints::open(&node_name("track"), &cfg)?;
            tracker.run(&ep, &opts, &mut |e| eprintln!("track: {e}"), poses)
        })
    };
    let Some(out) = &a.out else {
        serve(&mut tracker, &mut |_| {})?;
        print_counts(&tracker);
        return Ok(());
    };
    // With --out, each pose goes to its segment's file as it is tracked, written by a
    // writer thread: file I/O stays off the odometry thread, and poses written before a
    // failure are kept.
    let mut queue = PoseQueue::new();
    let (result, written) = pose_writer::write_in_background(&mut queue, out, &tr, |p| {
        let r = serve(&mut tracker, &mut |rec| p.send(rec));
        (r, p.stalls())
    });
    let (result, stalls) = result;
    let json = out.join("track.json");
    let mut counts = serde_json::to_value(tracker.counts)?;
    counts["pose_writer_stalls"] = stalls.into();
    let text = serde_json::to_string_pretty(&counts)?;
    std::fs::write(&json, text).with_context(|| format!("writing {}", json.display()))?;
    written?;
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
