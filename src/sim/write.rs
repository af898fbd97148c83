//! Writing a simulated sequence in KITTI layout or as a PCD directory, one sweep at a time.

use std::path::Path;

use super::Simulator;
use crate::RawPoint;
use crate::error::{Error, Result};
use crate::io::kitti;

/// What [`write_sequence`] produced.
#[derive(Clone, Copy, Debug, Default)]
pub struct WriteStats {
    /// Sweeps written.
    pub frames: usize,
    /// Points written over all sweeps.
    pub points: usize,
    /// Wall time of the run (s), set by the caller.
    pub seconds: f64,
}

/// Renders every sweep of `sim` in order into one buffer (so memory stays flat), hands it
/// to `write`, counts it and then passes it to `inspect`. `seconds` is left to the caller,
/// whose files are not finished yet.
fn for_each_sweep(
    sim: &mut Simulator,
    mut write: impl FnMut(usize, &Simulator, &[RawPoint]) -> Result<()>,
    mut inspect: impl FnMut(usize, &Simulator, &[RawPoint]),
) -> Result<WriteStats> {
    let mut buf = Vec::with_capacity(sim.max_points());
    let mut stats = WriteStats::default();
    for i in 0..sim.len() {
        sim.sweep_into(i, &mut buf);
        write(i, sim, &buf)?;
        stats.frames += 1;
        stats.points += buf.len();
        inspect(i, sim, &buf);
    }
    Ok(stats)
}

/// Writes `ROOT/sequences/SEQ/{velodyne/NNNNNN.bin, calib.txt, times.txt}` and
/// `ROOT/poses/SEQ.txt` (cam0 poses relative to the first frame, exactly the ray-cast
/// ones). Sweeps are written as they are rendered, so memory stays flat. `progress` is
/// called after each frame with (done, total).
pub fn write_sequence(
    sim: &mut Simulator,
    root: &Path,
    seq: &str,
    mut progress: impl FnMut(usize, usize),
) -> Result<WriteStats> {
    write_sequence_inspect(sim, root, seq, |i, sim, _| progress(i + 1, sim.len()))
}

/// [`write_sequence`], calling `inspect` with each frame's index, the simulator and the
/// sweep's points after the frame is written.
pub fn write_sequence_inspect(
    sim: &mut Simulator,
    root: &Path,
    seq: &str,
    inspect: impl FnMut(usize, &Simulator, &[RawPoint]),
) -> Result<WriteStats> {
    let seq = crate::io::files::plain_name("sequence", seq)?;
    let seq_dir = root.join("sequences").join(seq);
    let velo = seq_dir.join("velodyne");
    std::fs::create_dir_all(&velo).map_err(|e| Error::io(&velo, e))?;
    let poses_dir = root.join("poses");
    std::fs::create_dir_all(&poses_dir).map_err(|e| Error::io(&poses_dir, e))?;
    kitti::write_calib(&seq_dir.join("calib.txt"), &sim.tr())?;

    let t0 = std::time::Instant::now();
    let n = sim.len();
    let mut poses = Vec::with_capacity(n);
    let mut times = Vec::with_capacity(n);
    let mut stats = for_each_sweep(
        sim,
        |i, sim, buf| {
            kitti::write_bin(&velo.join(format!("{i:06}.bin")), buf)?;
            poses.push(sim.pose_cam(i));
            times.push(sim.stamp_ns(i) as f64 * 1e-9);
            Ok(())
        },
        inspect,
    )?;
    kitti::write_times(&seq_dir.join("times.txt"), &times)?;
    kitti::write_poses(&poses_dir.join(format!("{seq}.txt")), &poses)?;
    stats.seconds = t0.elapsed().as_secs_f64();
    Ok(stats)
}

/// Writes `dir/{NNNNNN.pcd, times.txt, poses.txt}`: each sweep as PCD in `format` (with a
/// `time` field of per-point times when the simulator makes raw sweeps), the stamps, and
/// the ground truth in the sensor frame (`Tr^-1 P Tr` of the cam0 poses, relative to the
/// first frame), which is what `replay --pcd DIR --gt DIR/poses.txt` takes without
/// `--calib`. `inspect` as in [`write_sequence_inspect`].
pub fn write_pcd_sequence(
    sim: &mut Simulator,
    dir: &Path,
    format: crate::io::pcd::Format,
    inspect: impl FnMut(usize, &Simulator, &[RawPoint]),
) -> Result<WriteStats> {
    std::fs::create_dir_all(dir).map_err(|e| Error::io(dir, e))?;
    let t0 = std::time::Instant::now();
    let n = sim.len();
    let tr = sim.tr();
    let mut poses = Vec::with_capacity(n);
    let mut times = Vec::with_capacity(n);
    let mut stats = for_each_sweep(
        sim,
        |i, sim, buf| {
            let point_times = sim.motion_distortion().then(|| sim.times());
            let path = dir.join(format!("{i:06}.pcd"));
            crate::io::pcd::write_pcd_timed(&path, buf, point_times, format)?;
            poses.push(kitti::cam_to_velo(&sim.pose_cam(i), &tr));
            times.push(sim.stamp_ns(i) as f64 * 1e-9);
            Ok(())
        },
        inspect,
    )?;
    kitti::write_times(&dir.join("times.txt"), &times)?;
    kitti::write_poses(&dir.join("poses.txt"), &poses)?;
    stats.seconds = t0.elapsed().as_secs_f64();
    Ok(stats)
}

/// Writes the sequence as a ROS 2 bag at `path` ([`crate::io::rosbag::SweepWriter`]): each sweep
/// on `/points` (frame `velodyne`, with its per-point `time` when the sweeps are raw) and its
/// ground-truth sensor pose relative to the first sweep on `/ground_truth`, both at the
/// sweep's stamp. `inspect` as in [`write_sequence_inspect`].
#[cfg(feature = "mcap")]
pub fn write_mcap_inspect(
    sim: &mut Simulator,
    path: &Path,
    inspect: impl FnMut(usize, &Simulator, &[RawPoint]),
) -> Result<WriteStats> {
    let mut w = crate::io::rosbag::SweepWriter::create(path, "velodyne")?;
    let t0 = std::time::Instant::now();
    let mut stats = for_each_sweep(
        sim,
        |i, sim, buf| {
            let times = sim.motion_distortion().then(|| sim.times());
            w.push(sim.stamp_ns(i), buf, times, &sim.pose_velo(i))
        },
        inspect,
    )?;
    w.finish()?;
    stats.seconds = t0.elapsed().as_secs_f64();
    Ok(stats)
}
