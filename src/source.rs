//! Where sweeps come from: one trait over a KITTI directory, the simulator and ROS 2 bags
//! (`McapSource`, feature `mcap`; PCD logs fit the same shape), used by `replay`, `demo`, `bench`, `publish`, the offline
//! [`crate::pipeline`] and the tests.
//!
//! A source fills a buffer the caller owns ([`SweepSource::fill`]): a reused `Vec`, a
//! preloaded sweep or a loaned shared-memory sample, so reading allocates nothing per
//! sweep. Frames are indexed `0..len()` within the selected [`Window`]; what a frame is in
//! the underlying recording (the stats CSV's `frame`) is [`SweepSource::frame_index`].

use std::path::Path;

use nalgebra::Matrix4;

use crate::kitti::{self, Dataset};
use crate::{Error, RawPoint, Result};

/// Which frames of a sequence or trajectory: `start, start + step, ...`, at most `frames`
/// of them (all when `None`). `step` > 1 drops frames, as a slow consumer would.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Window {
    pub start: usize,
    pub frames: Option<usize>,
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
    /// Name of the sensor frame when the recording has one (a ROS bag's `frame_id`).
    fn frame_id(&self) -> Option<&str> {
        None
    }
    /// What the source reads, for reports ("kitti ROOT seq 00: 3 frames from 0 step 1").
    fn describe(&self) -> String;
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

#[cfg(feature = "mcap")]
pub use crate::rosbag::McapSource;
#[cfg(feature = "sim")]
pub use simulated::SimSource;

#[cfg(feature = "sim")]
mod simulated {
    use nalgebra::Matrix4;

    use super::{Filled, SweepSource, Window};
    use crate::sim::{SimSpec, Simulator, TrajectorySource};
    use crate::{RawPoint, Result};

    /// Simulated sweeps. The simulator renders into its own buffer (its API takes a
    /// `Vec`), which is then copied into the caller's: one copy of the sweep that a real
    /// driver or the KITTI source does not need (its cost: BENCHMARKS.md, "Figures moved
    /// out of code comments").
    pub struct SimSource {
        pub sim: Simulator,
        buf: Vec<RawPoint>,
        rendered: Option<usize>,
        label: String,
    }

    impl SimSource {
        /// Wraps a simulator; [`SweepSource::describe`] names its scene preset.
        pub fn new(sim: Simulator) -> SimSource {
            let label = format!("sim {:?}", sim.config().scene.preset);
            SimSource::labelled(sim, label)
        }

        /// Builds the simulator of `spec`; the label names preset, route, seed and window.
        pub fn from_spec(spec: &SimSpec) -> Result<SimSource> {
            let route = match &spec.trajectory {
                TrajectorySource::KittiFile { path, .. } => path.display().to_string(),
                TrajectorySource::Builtin => "built-in route".to_string(),
                TrajectorySource::Cam0 { poses, .. } => format!("{} poses in memory", poses.len()),
            };
            let label = format!(
                "sim {:?} along {route}, seed {}, start {}, step {}",
                spec.config.scene.preset, spec.seed, spec.start, spec.step
            );
            Ok(SimSource::labelled(Simulator::new(spec)?, label))
        }

        fn labelled(sim: Simulator, label: String) -> SimSource {
            let buf = Vec::with_capacity(sim.max_points());
            SimSource {
                sim,
                buf,
                rendered: None,
                label,
            }
        }
    }

    impl Window {
        /// Applies the window to a simulator spec (start pose, frame count, step).
        pub fn apply(&self, spec: &mut SimSpec) {
            spec.start = self.start;
            spec.frames = self.frames;
            spec.step = self.step;
        }
    }

    impl SweepSource for SimSource {
        fn len(&self) -> usize {
            self.sim.len()
        }
        fn points_in(&mut self, i: usize) -> Result<usize> {
            if self.rendered != Some(i) {
                self.sim.sweep_into(i, &mut self.buf);
                self.rendered = Some(i);
            }
            Ok(self.buf.len())
        }
        fn fill(&mut self, i: usize, buf: &mut [RawPoint]) -> Result<Filled> {
            self.points_in(i)?;
            let n = self.buf.len().min(buf.len());
            buf[..n].copy_from_slice(&self.buf[..n]);
            Ok(Filled {
                kept: n,
                cleaned: false,
                truncated: self.buf.len() - n,
            })
        }
        fn fill_times(&mut self, i: usize, times: &mut [f32]) -> Result<Option<usize>> {
            if !self.sim.motion_distortion() {
                return Ok(None);
            }
            self.points_in(i)?;
            let t = self.sim.times();
            let n = t.len().min(times.len());
            times[..n].copy_from_slice(&t[..n]);
            Ok(Some(n))
        }
        fn stamp_ns(&self, i: usize) -> u64 {
            self.sim.stamp_ns(i)
        }
        fn gt_cam(&self, i: usize) -> Option<Matrix4<f64>> {
            Some(self.sim.pose_cam(i))
        }
        fn tr(&self) -> Matrix4<f64> {
            self.sim.tr()
        }
        fn frame_index(&self, i: usize) -> usize {
            self.sim.source_index(i)
        }
        fn describe(&self) -> String {
            format!("{}: {} sweeps", self.label, self.sim.len())
        }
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
