//! houghlo: LiDAR odometry by sparse 6D Hough voting (DHVR, ICCV 2021) for small computers.
//!
//! One sweep in, one pose out: [`Odometry::push`] predicts the motion, prepares the sweep
//! (crop, voxel grid, normals, FPFH), estimates its pose (a Hough vote against the previous
//! sweep, then ICP against a local map; a global vote when the prediction fails), and
//! updates the motion model and the map. Every buffer is sized once from the [`Config`];
//! `push` allocates nothing in steady state and never fails (a sweep it cannot register
//! keeps the motion prior and says so in its [`Status`]).
//!
//! ```no_run
//! use houghlo::{Config, KittiSource, Odometry, Sweep, SweepSource, Window};
//!
//! let cfg = Config::load(None)?; // the built-in defaults = configs/kitti.toml
//! let mut odo = Odometry::new(&cfg)?;
//! let mut source = KittiSource::open("/data/kitti".as_ref(), "00", Window::default())?;
//! let mut points = vec![[0.0f32; 4]; cfg.capacity.max_points];
//! for i in 0..source.len() {
//!     let kept = source.fill(i, &mut points)?.kept;
//!     let sweep = Sweep::new(i as u64, source.stamp_ns(i), &points[..kept]);
//!     let est = odo.push(&sweep);
//!     println!("{i} {} {:?}", est.status.as_str(), est.pose.translation.vector);
//! }
//! # Ok::<(), houghlo::Error>(())
//! ```
//!
//! The API: [`Odometry`] and what it returns ([`PoseEstimate`], [`Status`], [`Health`]),
//! the pairwise [`Registration`] ([`RegistrationReport`], [`Failure`]), the [`Config`], the
//! sweep sources ([`SweepSource`], [`KittiSource`], [`PcdSource`]; `SimSource` with
//! `sim`), the offline loop ([`pipeline::run`]), KITTI I/O ([`kitti`]), PCD I/O ([`pcd`]),
//! the devkit metric ([`eval`]), the thread [`Pool`], and the trajectory [`pose_writer`]. The stage modules (`cloud`, `features`,
//! `matching`, `hough`, `compat`, `icp`, `map`, `table`) and the harnesses of the binary (`bench`,
//! `recall`, `alloc`, `ply`) are public for the `houghlo` binary, the tests and the
//! benches, hidden from the documentation, and carry no stability promise.
//!
//! Cargo features (see `Cargo.toml`): without any, the crate is the embeddable odometry
//! core; `sim` adds the simulator, `source::SimSource` and the `recall` benchmark, `ipc`
//! the iceoryx2 transport, `mcap` ROS 2 bags ([`rosbag`], `source::McapSource`), `plot` the trajectory PNGs, `cli` (default) all of them and the
//! `houghlo` binary.

pub mod calibrate;
pub mod config;
pub mod deskew;
pub mod error;
pub mod eval;
pub mod files;
pub mod geometry;
#[cfg(feature = "ipc")]
pub mod ipc;
pub mod kitti;
pub mod learned;
pub mod odometry;
pub mod pcd;
pub mod pipeline;
#[cfg(feature = "plot")]
pub mod plot;
pub mod pool;
pub mod pose_writer;
pub mod registration;
#[cfg(feature = "mcap")]
pub mod rosbag;
#[cfg(feature = "sim")]
pub mod sim;
pub mod source;

// The stages of the pipeline and the binary's harnesses (see the crate documentation).
#[doc(hidden)]
pub mod alloc;
#[doc(hidden)]
pub mod bench;
#[doc(hidden)]
pub mod cloud;
#[doc(hidden)]
pub mod compat;
#[doc(hidden)]
pub mod features;
#[doc(hidden)]
pub mod hough;
#[doc(hidden)]
pub mod icp;
#[doc(hidden)]
pub mod map;
#[doc(hidden)]
pub mod matching;
#[doc(hidden)]
pub mod ply;
#[cfg(feature = "sim")]
#[doc(hidden)]
pub mod recall;
#[doc(hidden)]
pub mod table;

pub use config::Config;
pub use error::{Error, Result};
pub use odometry::{Health, Odometry, PoseEstimate, Status, WeakSource};
pub use pool::Pool;
pub use registration::{Failure, Registered, Registration, RegistrationReport};
pub use source::{KittiSource, PcdSource, SweepSource, Window};

/// One LiDAR return: x, y, z in metres (sensor frame), reflectance. Same layout as a KITTI
/// `.bin` record and as the iceoryx2 sweep payload, so a sweep can be used where it lies.
pub type RawPoint = [f32; 4];

/// A sweep as the odometry sees it: borrowed points (a file buffer, a simulator buffer or a
/// shared-memory sample) plus its identity, and per-point times when the source has them.
#[derive(Clone, Copy, Debug)]
pub struct Sweep<'a> {
    /// The source's sweep counter.
    pub seq: u64,
    /// Acquisition time (ns): the moment the sensor faces forward (+x), mid-sweep. The
    /// constant-velocity model scales its prediction by the gap between stamps.
    pub stamp_ns: u64,
    pub points: &'a [RawPoint],
    /// Per-point time (s) as an offset from `stamp_ns` (negative for the first half of the
    /// turn), one per point; `None` for motion-compensated or untimed sweeps. Times of the
    /// wrong length are ignored (see [`deskew`]).
    pub times: Option<&'a [f32]>,
}

impl<'a> Sweep<'a> {
    /// A sweep without per-point times.
    pub fn new(seq: u64, stamp_ns: u64, points: &'a [RawPoint]) -> Sweep<'a> {
        Sweep {
            seq,
            stamp_ns,
            points,
            times: None,
        }
    }

    /// This sweep with per-point times (offsets from the stamp, s).
    pub fn with_times(self, times: &'a [f32]) -> Sweep<'a> {
        Sweep {
            times: Some(times),
            ..self
        }
    }
}
