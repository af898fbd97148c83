//! [`SimSource`]: the simulator as a [`SweepSource`] (also `houghlo::source::SimSource`).

use nalgebra::Matrix4;

use super::{SimSpec, Simulator, TrajectorySource};
use crate::io::source::{Filled, SweepSource, Window};
use crate::{RawPoint, Result};

/// Simulated sweeps. The simulator renders into its own buffer (its API takes a
/// `Vec`), which is then copied into the caller's: one copy of the sweep that a real
/// driver or the KITTI source does not need (its cost: BENCHMARKS.md, "Figures moved
/// out of code comments").
pub struct SimSource {
    /// The simulator the sweeps are rendered by.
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
