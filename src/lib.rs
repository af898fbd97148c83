//! houghlo: LiDAR odometry by sparse 6D Hough voting.
//!
//! Data flow of one sweep (see `README.md` and the module docs):
//! a [`source::SweepSource`] (`kitti`, `sim`) or `ipc` produces a sweep (`&[[f32; 4]]`,
//! x y z reflectance) -> [`odometry::Odometry::push`] -> `registration` (`cloud` voxel
//! grid + normals -> `features` FPFH -> `matching` correspondences -> `hough` triplet
//! voting -> re-fit -> `icp`) -> a chained pose -> poses file / iceoryx2 pose stream / `eval` metric.
//! [`pipeline::run`] is the offline loop (`replay`, `demo`).
//!
//! Cargo features (see `Cargo.toml`): without any, the crate is the embeddable odometry
//! core; `sim` adds the simulator, `source::SimSource` and the `recall` benchmark, `ipc`
//! the iceoryx2 transport, `plot` the trajectory PNGs, `cli` (default) all of them and the
//! `houghlo` binary.

pub mod alloc;
pub mod bench;
pub mod cloud;
pub mod config;
pub mod error;
pub mod eval;
pub mod features;
pub mod geometry;
pub mod hough;
pub mod icp;
#[cfg(feature = "ipc")]
pub mod ipc;
pub mod kitti;
pub mod map;
pub mod matching;
pub mod odometry;
pub mod pipeline;
#[cfg(feature = "plot")]
pub mod plot;
pub mod ply;
pub mod pool;
pub mod pose_writer;
#[cfg(feature = "sim")]
pub mod recall;
pub mod registration;
#[cfg(feature = "sim")]
pub mod sim;
pub mod source;
pub mod table;

pub use config::Config;
pub use error::{Error, Result};
pub use odometry::{Health, Odometry, PoseEstimate, Status};
pub use pool::Pool;
pub use registration::Registration;

/// One LiDAR return: x, y, z in metres (sensor frame), reflectance. Same layout as a KITTI
/// `.bin` record and as the iceoryx2 sweep payload, so a sweep can be used where it lies.
pub type RawPoint = [f32; 4];

/// A sweep as the odometry sees it: borrowed points (a file buffer, a simulator buffer or a
/// shared-memory sample) plus its identity.
#[derive(Clone, Copy, Debug)]
pub struct Sweep<'a> {
    pub seq: u64,
    pub stamp_ns: u64,
    pub points: &'a [RawPoint],
}
