//! Zero-copy IPC over iceoryx2: a LiDAR process publishes sweeps into shared memory, the
//! odometry process (`houghlo track`) runs [`crate::odometry::Odometry::push`] on each
//! sample where it lies and publishes one pose per sweep.
//!
//! Services, all under one prefix (`ipc.prefix`, default `houghlo/v3`: the wire version,
//! see [`messages`]), so instances with different prefixes never see each other:
//! - `<prefix>/sweeps`: publish-subscribe, payload `[[f32; 4]]` (up to
//!   `capacity.max_points` points and a block of their per-point times, 4 per element),
//!   user header [`messages::SweepHeader`]; safe overflow (the newest sweep wins, the
//!   publisher never blocks);
//! - `<prefix>/sweeps/event`: event, notified after each sweep (the tracker's wake-up);
//! - `<prefix>/poses`: publish-subscribe of [`messages::PoseMsg`];
//! - `<prefix>/poses/event`: event, notified after each pose;
//! - `<prefix>/poses/latest`: blackboard holding the newest pose, when `ipc.pose_output` is
//!   `"latest"` or `"both"` (allocation-free; see [`board`]).
//!
//! Modules: [`messages`] (wire types, validation), [`channel`] (QoS, ports), [`board`]
//! (the newest-pose blackboard, and [`board::PoseSource`] for readers), [`lidar`]
//! (the publishing side: pacing, filling samples), [`tracker`] (the odometry service loop).

pub mod board;
pub mod channel;
pub mod lidar;
pub mod messages;
pub mod tracker;

pub use channel::{Endpoints, ServiceNames};
pub use messages::{PoseMsg, Reject, SweepHeader, validate_sweep};

/// Converts any iceoryx2 error into [`crate::Error::Ipc`] with what was being done.
pub(crate) fn ipc_err(what: impl std::fmt::Display, e: impl std::fmt::Debug) -> crate::Error {
    crate::Error::Ipc(format!("{what}: {e:?}"))
}
