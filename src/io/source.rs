//! Where sweeps come from: one trait over a KITTI directory, a PCD directory, ROS 2 bags
//! (`McapSource`, feature `mcap`) and the simulator, used by `replay`, `demo`, `bench`, `publish`, the offline
//! [`crate::pipeline`] and the tests.
//!
//! A source fills a buffer the caller owns ([`SweepSource::fill`]): a reused `Vec`, a
//! preloaded sweep or a loaned shared-memory sample, so reading allocates nothing per
//! sweep. Frames are indexed `0..len()` within the selected [`Window`]; what a frame is in
//! the underlying recording (the stats CSV's `frame`) is [`SweepSource::frame_index`].

use std::path::{Path, PathBuf};

use nalgebra::Matrix4;

use crate::io::kitti::{self, Dataset};
use crate::io::pcd::PcdReader;
use crate::{Error, RawPoint, Result};

/// Which frames of a sequence or trajectory: `start, start + step, ...`, at most `frames`
/// of them (all when `None`). `step` > 1 drops frames, as a slow consumer would.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Window {
    /// The first frame of the window.
    pub start: usize,
    /// Most frames in the window, `None` for every frame from `start` on.
    pub frames: Option<usize>,
    /// Frame stride (1 keeps every frame; 0 counts as 1).
    pub step: usize,
}

impl Default for Window {
    fn default() -> Self {
        Window {
            start: 0,
            frames: None,
            step: 1,
        }
    }
}

/// Where a source's sweeps come from.
pub trait SweepSource {
    /// Frames in the selected window.
    fn len(&self) -> usize;
    /// Whether the window holds no frames.
    fn is_empty(&self) -> bool {
        self.len() == 0
    }
    /// Points frame `i` holds before cleaning (sizes a loan or a buffer).
    fn points_in(&mut self, i: usize) -> Result<usize>;
    /// Writes frame `i` into `buf` (at most `buf.len()` points, in sensor order); returns
    /// the points kept at the front of `buf`, whether non-finite ones were dropped and how
    /// many did not fit.
    fn fill(&mut self, i: usize, buf: &mut [RawPoint]) -> Result<Filled>;
    /// Per-point times of frame `i` (s from its stamp, see [`crate::Sweep::times`]), one for
    /// each point [`fill`](Self::fill) kept, written to the front of `times`; returns how
    /// many, or `None` when the source has no per-point time (motion-compensated sweeps).
    fn fill_times(&mut self, _i: usize, _times: &mut [f32]) -> Result<Option<usize>> {
        Ok(None)
    }
    /// Name of the sensor frame when the recording has one (a ROS bag's `frame_id`).
    fn frame_id(&self) -> Option<&str> {
        None
    }
    /// Timestamp of frame `i` (ns).
    fn stamp_ns(&self, i: usize) -> u64;
    /// Ground truth of frame `i` in KITTI's cam0 convention, relative to frame 0 of the
    /// window (`P_0 = I`), when the source knows it.
    fn gt_cam(&self, _i: usize) -> Option<Matrix4<f64>> {
        None
    }
    /// velodyne -> cam0: converts the odometry's sensor-frame poses to KITTI poses.
    fn tr(&self) -> Matrix4<f64>;
    /// Index of frame `i` in the underlying recording or trajectory.
    fn frame_index(&self, i: usize) -> usize {
        i
    }
    /// What the source reads, for reports ("kitti ROOT seq 00: 3 frames from 0 step 1").
    fn describe(&self) -> String;
    /// Where frame `i`'s stamp comes from, for errors (`times.txt:12`, `bag.mcap: /points
    /// message 7`).
    fn stamp_origin(&self, i: usize) -> String {
        format!("{}: frame {}", self.describe(), self.frame_index(i))
    }
}

/// The stamp rule every source is held to: the window's stamps strictly increase, and two
/// consecutive frames are at most `max_gap` s apart (`input.max_gap`; K times it when the
/// frames are K sweeps apart in the recording, a `--step K` window). The error names where
/// the offending stamp comes from ([`SweepSource::stamp_origin`]) and the one before it.
pub fn check_stamps(src: &dyn SweepSource, max_gap: f64) -> Result<()> {
    let max_gap_ns = (max_gap * 1e9).round() as u64;
    for i in 1..src.len() {
        let (prev, now) = (src.stamp_ns(i - 1), src.stamp_ns(i));
        let s = |ns: u64| ns as f64 * 1e-9;
        if now <= prev {
            return Err(Error::Input(format!(
                "{}: stamp {:.9} s is not after the previous sweep's ({:.9} s, {}): sweep \
                 stamps must strictly increase",
                src.stamp_origin(i),
                s(now),
                s(prev),
                src.stamp_origin(i - 1)
            )));
        }
        let apart = src
            .frame_index(i)
            .saturating_sub(src.frame_index(i - 1))
            .max(1) as u64;
        let bound = max_gap_ns.saturating_mul(apart);
        if now - prev > bound {
            return Err(Error::Input(format!(
                "{}: stamp {:.9} s is {:.3} s after the previous sweep's ({}), more than \
                 input.max_gap = {max_gap} s{}",
                src.stamp_origin(i),
                s(now),
                s(now - prev),
                src.stamp_origin(i - 1),
                if apart > 1 {
                    format!(" x {apart} (the frames' distance in the recording)")
                } else {
                    String::new()
                }
            )));
        }
    }
    Ok(())
}

/// What [`SweepSource::fill`] wrote.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct Filled {
    /// Points at the front of the buffer.
    pub kept: usize,
    /// Non-finite points were dropped.
    pub cleaned: bool,
    /// Points beyond the buffer's length, not written.
    pub truncated: usize,
}

/// Frames of a KITTI sequence, each `.bin` read straight into the caller's buffer.
pub struct KittiSource {
    /// The KITTI sequence on disk.
    pub dataset: Dataset,
    /// Dataset frame of each window frame.
    pub frames: Vec<usize>,
    window: Window,
    /// Ground truth of the window, re-based on its first frame ([`Dataset::gt_for`]).
    gt: Option<Vec<Matrix4<f64>>>,
}

impl KittiSource {
    /// Opens `root/sequences/<seq>` (and `root/poses/<seq>.txt` when present) and selects
    /// `window`.
    pub fn open(root: &Path, seq: &str, window: Window) -> Result<KittiSource> {
        KittiSource::new(Dataset::open(root, seq)?, window)
    }

    /// Selects `window` of an opened dataset; an empty selection is an error.
    pub fn new(dataset: Dataset, window: Window) -> Result<KittiSource> {
        let frames = dataset.frame_indices(window.start, window.frames, window.step);
        if frames.is_empty() {
            return Err(Error::Input(format!(
                "{}: no frames selected (sequence {} has {} sweeps, start {} is past its end)",
                dataset.root.display(),
                dataset.seq,
                dataset.len(),
                window.start
            )));
        }
        let gt = dataset.gt_for(&frames);
        Ok(KittiSource {
            dataset,
            frames,
            window,
            gt,
        })
    }
}

impl SweepSource for KittiSource {
    fn len(&self) -> usize {
        self.frames.len()
    }
    fn points_in(&mut self, i: usize) -> Result<usize> {
        kitti::bin_len(&self.dataset.scans[self.frames[i]])
    }
    fn fill(&mut self, i: usize, buf: &mut [RawPoint]) -> Result<Filled> {
        let s = kitti::read_bin_into(&self.dataset.scans[self.frames[i]], buf)?;
        Ok(Filled {
            kept: s.kept,
            cleaned: s.non_finite > 0,
            truncated: s.truncated,
        })
    }
    fn stamp_ns(&self, i: usize) -> u64 {
        self.dataset.stamp_ns(self.frames[i])
    }
    fn gt_cam(&self, i: usize) -> Option<Matrix4<f64>> {
        self.gt.as_ref().map(|g| g[i])
    }
    fn tr(&self) -> Matrix4<f64> {
        self.dataset.tr
    }
    fn frame_index(&self, i: usize) -> usize {
        self.frames[i]
    }
    fn stamp_origin(&self, i: usize) -> String {
        let f = self.frames[i];
        let seq = self.dataset.root.join("sequences").join(&self.dataset.seq);
        match self.dataset.times {
            Some(_) => format!("{}:{}", seq.join("times.txt").display(), f + 1),
            None => format!("{} (10 Hz, no times.txt)", self.dataset.scans[f].display()),
        }
    }
    fn describe(&self) -> String {
        format!(
            "kitti {} seq {}: {} frames from {} step {}",
            self.dataset.root.display(),
            self.dataset.seq,
            self.frames.len(),
            self.window.start,
            self.window.step
        )
    }
}

/// Where [`PcdSource`] takes what a PCD directory does not hold.
#[derive(Clone, Debug, Default)]
pub struct PcdOptions {
    /// Sweep stamps, one line a sweep in the directory's order (KITTI `times.txt`
    /// layout); 10 Hz from 0 without it.
    pub times: Option<PathBuf>,
    /// Ground truth, one KITTI pose line a sweep, in the frame `calib`'s `Tr` maps to.
    pub gt: Option<PathBuf>,
    /// A KITTI `calib.txt` whose `Tr` maps the sensor frame to the ground truth's (cam0);
    /// without it `Tr` is the identity: ground truth and output poses in the sensor frame.
    pub calib: Option<PathBuf>,
}

/// A directory of `*.pcd` sweeps ordered by the number in their names, each read into the
/// caller's buffer by one [`PcdReader`] whose scratch is kept between sweeps.
///
/// `Tr` is the identity unless [`PcdOptions::calib`] gives one: a PCD sequence comes in
/// the sensor frame with no camera, so ground truth for it is naturally the sensor's poses,
/// and the written trajectory is too (a KITTI sequence converted to PCD replays in cam0
/// with its `calib.txt`).
pub struct PcdSource {
    /// The directory the `.pcd` files are in.
    pub dir: PathBuf,
    /// Every `.pcd` of the directory, in order.
    pub files: Vec<PathBuf>,
    /// File of each window frame.
    pub frames: Vec<usize>,
    window: Window,
    times: Option<Vec<f64>>,
    times_path: Option<PathBuf>,
    gt: Option<Vec<Matrix4<f64>>>,
    tr: Matrix4<f64>,
    reader: PcdReader,
    /// Window frame whose header the reader holds.
    opened: Option<usize>,
}

impl PcdSource {
    /// Lists `dir`'s `.pcd` files, reads the optional files of `opts` and selects `window`.
    pub fn open(dir: &Path, opts: &PcdOptions, window: Window) -> Result<PcdSource> {
        let files = numbered_pcd_files(dir)?;
        let n = files.len();
        let times = match &opts.times {
            Some(p) => {
                let t = kitti::read_times(p)?;
                // One stamp a sweep, as a KITTI sequence's times.txt (`Dataset::open`).
                if t.len() != n {
                    return Err(Error::Mismatch(format!(
                        "{}: {} timestamps for {n} sweeps in {} (one line a sweep)",
                        p.display(),
                        t.len(),
                        dir.display()
                    )));
                }
                Some(t)
            }
            None => None,
        };
        let poses = match &opts.gt {
            Some(p) => {
                let g = kitti::read_poses(p)?;
                if g.len() != n {
                    return Err(Error::Mismatch(format!(
                        "{}: {} poses for {n} sweeps in {}",
                        p.display(),
                        g.len(),
                        dir.display()
                    )));
                }
                Some(g)
            }
            None => None,
        };
        let tr = match &opts.calib {
            Some(p) => kitti::read_calib_tr(p)?,
            None => Matrix4::identity(),
        };
        let frames: Vec<usize> = (window.start..n)
            .step_by(window.step.max(1))
            .take(window.frames.unwrap_or(usize::MAX))
            .collect();
        if frames.is_empty() {
            return Err(Error::Input(format!(
                "{}: no frames selected ({n} sweeps, start {} is past the end)",
                dir.display(),
                window.start
            )));
        }
        // Re-based on the window's first frame, as `Dataset::gt_for`.
        let gt = poses.and_then(|p| {
            let first = p[frames[0]].try_inverse()?;
            Some(frames.iter().map(|&i| first * p[i]).collect())
        });
        Ok(PcdSource {
            dir: dir.to_path_buf(),
            files,
            frames,
            window,
            times,
            times_path: opts.times.clone(),
            gt,
            tr,
            reader: PcdReader::new(),
            opened: None,
        })
    }

    fn open_frame(&mut self, i: usize) -> Result<usize> {
        self.opened = None;
        let n = self.reader.open(&self.files[self.frames[i]])?.points;
        self.opened = Some(i);
        Ok(n)
    }
}

/// The `.pcd` files of `dir` ordered by the numbers in their names
/// ([`crate::files::numbered_files`]).
fn numbered_pcd_files(dir: &Path) -> Result<Vec<PathBuf>> {
    crate::io::files::numbered_files(dir, "pcd", "PCD sweeps")
}

/// The last number of a file name (directories are ordered by all of them:
/// [`crate::files::numbered_files`]): the last run of digits of the name, with
/// the digits before it when a `.` joins them (`1318.05` of a `<sec>.<nsec>` stamp, as
/// `pcl_ros` names them), as (integer part, fraction digits without trailing zeros), which
/// compares as the decimal number does. `None` when the name has no digit.
pub fn name_number(stem: &str) -> Option<(u128, String)> {
    let b = stem.as_bytes();
    let end = b.iter().rposition(u8::is_ascii_digit)? + 1;
    let run_start = |end: usize| {
        b[..end]
            .iter()
            .rposition(|c| !c.is_ascii_digit())
            .map_or(0, |k| k + 1)
    };
    let start = run_start(end);
    let (int, frac) = if start >= 2 && b[start - 1] == b'.' && b[start - 2].is_ascii_digit() {
        (&stem[run_start(start - 1)..start - 1], &stem[start..end])
    } else {
        (&stem[start..end], "")
    };
    // Leading zeros do not change the number; a longer one than u128 holds is not a frame
    // number or a stamp.
    let int = int.trim_start_matches('0');
    let int = if int.is_empty() { 0 } else { int.parse().ok()? };
    Some((int, frac.trim_end_matches('0').to_string()))
}

impl SweepSource for PcdSource {
    fn len(&self) -> usize {
        self.frames.len()
    }
    fn points_in(&mut self, i: usize) -> Result<usize> {
        if self.opened == Some(i) {
            return Ok(self.reader.header().points);
        }
        self.open_frame(i)
    }
    fn fill(&mut self, i: usize, buf: &mut [RawPoint]) -> Result<Filled> {
        if self.opened != Some(i) {
            self.open_frame(i)?;
        }
        self.opened = None;
        let path = &self.files[self.frames[i]];
        if self.times.is_none() && self.reader.header().absolute_time {
            // Offsets from made-up 10 Hz stamps would be decades: the deskew would fling
            // every point away.
            return Err(Error::format(
                path,
                None,
                "per-point `timestamp` is absolute: give the sweeps' stamps (--times FILE)",
            ));
        }
        let stamp_s = self.stamp_ns(i) as f64 * 1e-9;
        let s = self.reader.read_opened(path, buf, stamp_s)?;
        Ok(Filled {
            kept: s.kept,
            cleaned: s.non_finite > 0,
            truncated: s.truncated,
        })
    }
    fn fill_times(&mut self, _i: usize, times: &mut [f32]) -> Result<Option<usize>> {
        // The times of the sweep `fill` read last (the pipeline asks right after it).
        Ok(self.reader.times().map(|t| {
            let n = t.len().min(times.len());
            times[..n].copy_from_slice(&t[..n]);
            n
        }))
    }
    fn stamp_ns(&self, i: usize) -> u64 {
        let f = self.frames[i];
        let t = self.times.as_ref().map_or(f as f64 * 0.1, |t| t[f]);
        (t * 1e9).round() as u64
    }
    fn gt_cam(&self, i: usize) -> Option<Matrix4<f64>> {
        self.gt.as_ref().map(|g| g[i])
    }
    fn tr(&self) -> Matrix4<f64> {
        self.tr
    }
    fn frame_index(&self, i: usize) -> usize {
        self.frames[i]
    }
    fn stamp_origin(&self, i: usize) -> String {
        let f = self.frames[i];
        match &self.times_path {
            Some(p) => format!("{}:{}", p.display(), f + 1),
            None => format!("{} (10 Hz, no --times)", self.files[f].display()),
        }
    }
    fn describe(&self) -> String {
        format!(
            "pcd {}: {} frames from {} step {}",
            self.dir.display(),
            self.frames.len(),
            self.window.start,
            self.window.step
        )
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A KITTI layout with `n` sweeps of `i + 1` points (sweep 1 has a NaN point) and
    /// ground truth moving 1 m along z per frame.
    fn dataset(root: &Path, n: usize) -> Vec<Matrix4<f64>> {
        let seq = root.join("sequences/00");
        std::fs::create_dir_all(seq.join("velodyne")).unwrap();
        std::fs::create_dir_all(root.join("poses")).unwrap();
        let mut gt = Vec::new();
        for i in 0..n {
            let mut pts: Vec<RawPoint> = (0..=i).map(|k| [k as f32, 1.0, 2.0, 0.5]).collect();
            if i == 1 {
                pts[0][0] = f32::NAN;
            }
            kitti::write_bin(&seq.join(format!("velodyne/{i:06}.bin")), &pts).unwrap();
            let mut p = Matrix4::identity();
            p[(2, 3)] = i as f64;
            gt.push(p);
        }
        kitti::write_calib(&seq.join("calib.txt"), &kitti::default_tr()).unwrap();
        let times: Vec<f64> = (0..n).map(|i| i as f64 * 0.1).collect();
        kitti::write_times(&seq.join("times.txt"), &times).unwrap();
        kitti::write_poses(&root.join("poses/00.txt"), &gt).unwrap();
        gt
    }

    #[test]
    fn kitti_window_fills_the_callers_buffer_and_rebases_ground_truth() {
        let dir = tempfile::tempdir().unwrap();
        dataset(dir.path(), 6);
        let window = Window {
            start: 1,
            frames: Some(2),
            step: 2,
        };
        let mut src = KittiSource::open(dir.path(), "00", window).unwrap();
        assert_eq!(src.len(), 2);
        assert_eq!((src.frame_index(0), src.frame_index(1)), (1, 3));
        assert_eq!(src.stamp_ns(1), 300_000_000);
        // Frame 1: two records, one NaN.
        let mut buf = [[0.0f32; 4]; 3];
        assert_eq!(src.points_in(0).unwrap(), 2);
        let f = src.fill(0, &mut buf).unwrap();
        assert_eq!((f.kept, f.cleaned, f.truncated), (1, true, 0));
        assert_eq!(buf[0], [1.0, 1.0, 2.0, 0.5]);
        // Frame 3: four records into a buffer of three.
        let f = src.fill(1, &mut buf).unwrap();
        assert_eq!((f.kept, f.cleaned, f.truncated), (3, false, 1));
        // Ground truth relative to the window's first frame, as `Dataset::gt_for`.
        assert_eq!(src.gt_cam(0), Some(Matrix4::identity()));
        assert_eq!(src.gt_cam(1).unwrap()[(2, 3)], 2.0);
        assert_eq!(src.tr(), kitti::default_tr());
        assert!(src.describe().ends_with("seq 00: 2 frames from 1 step 2"));
    }

    #[test]
    fn an_empty_kitti_window_is_an_error() {
        let dir = tempfile::tempdir().unwrap();
        dataset(dir.path(), 2);
        let window = Window {
            start: 5,
            ..Window::default()
        };
        let err = KittiSource::open(dir.path(), "00", window)
            .err()
            .expect("no frames")
            .to_string();
        assert!(
            err.contains("no frames selected") && err.contains("2 sweeps"),
            "{err}"
        );
    }
}
