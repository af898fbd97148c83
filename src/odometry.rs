//! Streaming odometry. PLACEHOLDER API (issue 5 replaces the body): the IPC service and the
//! benches are written against `Odometry::new` / `Odometry::push`.

use nalgebra::Isometry3;

use crate::{Config, Result, Sweep};

#[derive(Clone, Copy, Debug, PartialEq, Eq, serde::Serialize)]
#[serde(rename_all = "snake_case")]
pub enum Status {
    Ok,
    Recovered,
    Degenerate,
    Fallback,
}

/// Evidence behind an estimate.
#[derive(Clone, Copy, Debug, Default, serde::Serialize)]
pub struct Health {
    pub peak_votes: u32,
    pub peak_ratio: f32,
    pub inliers: u32,
    pub icp_residual: f32,
    pub dropped_votes: u32,
}

#[derive(Clone, Copy, Debug)]
pub struct PoseEstimate {
    pub seq: u64,
    pub stamp_ns: u64,
    /// Pose of this sweep in the world (= first sweep) frame, velodyne convention.
    pub pose: Isometry3<f64>,
    /// Motion from the previous sweep: maps points of this sweep into the previous one.
    pub delta: Isometry3<f64>,
    pub status: Status,
    pub health: Health,
    /// Time spent in `push` (ms).
    pub latency_ms: f64,
}

pub struct Odometry {
    pose: Isometry3<f64>,
}

impl Odometry {
    pub fn new(_cfg: &Config) -> Result<Odometry> {
        Ok(Odometry {
            pose: Isometry3::identity(),
        })
    }

    pub fn push(&mut self, sweep: &Sweep) -> PoseEstimate {
        PoseEstimate {
            seq: sweep.seq,
            stamp_ns: sweep.stamp_ns,
            pose: self.pose,
            delta: Isometry3::identity(),
            status: Status::Fallback,
            health: Health::default(),
            latency_ms: 0.0,
        }
    }
}
