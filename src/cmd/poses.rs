//! `houghlo poses`: prints the pose stream of `houghlo track` (one line per pose) or writes
//! it as a KITTI poses file.

use std::io::Write;
use std::path::PathBuf;

use houghlo::ipc::Endpoints;
use houghlo::ipc::messages::{PoseMsg, Reject, status_name, wall_ns};
use houghlo::kitti;
use iceoryx2::prelude::*;

use super::publish::{IpcArgs, node_name};

#[derive(clap::Args)]
pub struct Args {
    #[command(flatten)]
    pub ipc: IpcArgs,
    /// Write the received poses here (KITTI format, cam0) instead of printing them, a line
    /// per pose as it arrives, each written whole and flushed (the file is created before
    /// listening).
    #[arg(long)]
    pub out: Option<PathBuf>,
    /// calib.txt whose Tr converts to cam0 for --out (default: KITTI seq 00-02).
    #[arg(long)]
    pub calib: Option<PathBuf>,
    /// Exit after this many poses (default: until SIGINT/SIGTERM).
    #[arg(long)]
    pub count: Option<u64>,
}

/// One human-readable line: identity, position (m, segment world frame, velodyne axes),
/// status and health (with how the sweep was deskewed: no, prior, measured; for a
/// degenerate sweep its weak direction and where the motion along it came from).
pub fn format_line(p: &PoseMsg, now_ns: u64) -> String {
    let m = p.matrix();
    let yaw = m[(1, 0)].atan2(m[(0, 0)]).to_degrees();
    let mut s = format!(
        "seq {} seg {} t {:.3} {} x {:.3} y {:.3} z {:.3} yaw {:.2} points {} votes {} \
         inliers {} residual {:.3} deskew {} skipped {} rejected {} odo_ms {:.1} e2e_ms {:.2}",
        p.seq,
        p.segment,
        p.stamp_ns as f64 * 1e-9,
        status_name(p.status),
        m[(0, 3)],
        m[(1, 3)],
        m[(2, 3)],
        yaw,
        p.points,
        p.peak_votes,
        p.inliers,
        p.icp_residual,
        p.deskewed().as_str(),
        p.skipped_total,
        p.rejected_total,
        p.odometry_ms,
        now_ns.saturating_sub(p.sweep_sent_ns) as f64 * 1e-6,
    );
    if p.weak_source != 0 {
        let [x, y, z] = p.weak_axis;
        let from = p.weak().as_str();
        s.push_str(&format!(
            " weak_axis {x:.3},{y:.3},{z:.3} weak_source {from}"
        ));
    }
    if p.reject != 0 {
        s.push_str(&format!(" reason {}", Reject::name(p.reject)));
    }
    s
}

pub fn run(a: Args) -> anyhow::Result<()> {
    if let Some(out) = &a.out {
        super::paths::Paths::new()
            .input("--config", a.ipc.config.config.as_deref())
            .input("--calib", a.calib.as_deref())
            .file("--out", out)?;
    }
    let cfg = a.ipc.config()?;
    let tr = match &a.calib {
        Some(p) => kitti::read_calib_tr(p)?,
        None => kitti::default_tr(),
    };
    // The output file is created before listening (a path that cannot be written fails
    // now), and each pose is written and flushed as it arrives: an interrupted run keeps
    // every pose received.
    let mut out = match &a.out {
        Some(p) => {
            let f = std::fs::File::create(p).map_err(|e| houghlo::Error::io(p, e))?;
            Some((std::io::BufWriter::new(f), p))
        }
        None => None,
    };
    let ep = Endpoints::open(&node_name("poses"), &cfg)?;
    // The stream, or the newest-pose blackboard when `ipc.pose_output = "latest"`.
    let mut source = houghlo::ipc::board::PoseSource::open(&ep)?;
    let listener = ep.pose_listener()?;
    let waitset = WaitSetBuilder::new().create::<ipc::Service>()?;
    let guard = waitset.attach_notification(&listener)?;
    let from = match ep.pose_output().stream() {
        true => &ep.names.poses,
        false => &ep.names.pose_latest,
    };
    eprintln!("poses: ready: listening on `{from}`");
    let mut got = 0u64;
    let mut failure = None;
    let mut on_wake = |id: WaitSetAttachmentId<ipc::Service>| {
        if id.has_event_from(&guard) {
            let _ = listener.try_wait(|_| {});
            let mut written = Ok(());
            let stop = source.drain(&ep, |p| {
                match out.as_mut() {
                    Some((w, path)) => {
                        // One write of the whole line, then the flush: a failure
                        // leaves no torn last line.
                        let mut line = kitti::format_pose(&kitti::velo_to_cam(&p.matrix(), &tr));
                        line.push('\n');
                        written = w
                            .write_all(line.as_bytes())
                            .and_then(|_| w.flush())
                            .map_err(|e| houghlo::Error::io(path.as_path(), e));
                        if written.is_err() {
                            return false;
                        }
                    }
                    None => println!("{}", format_line(p, wall_ns())),
                }
                got += 1;
                a.count.is_none_or(|n| got < n)
            });
            if let Err(e) = written {
                failure = Some(e.into());
                return CallbackProgression::Stop;
            }
            match stop {
                Ok(true) => return CallbackProgression::Stop,
                Ok(false) => {}
                Err(e) => {
                    failure = Some(anyhow::anyhow!("{e}"));
                    return CallbackProgression::Stop;
                }
            }
        }
        CallbackProgression::Continue
    };
    let run = houghlo::ipc::wait_until_stopped(&waitset, &mut on_wake);
    if let Some((_, path)) = &out {
        eprintln!("poses: wrote {got} poses to {}", path.display());
    }
    if let Some(e) = failure {
        return Err(e);
    }
    run?;
    Ok(())
}
