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
//! The modules are grouped by concept: [`registration`] (a pair: features, matching, the
//! Hough vote, ICP and its voxel map, the learned scorer), [`odometry`] (the stream: motion
//! model, deskew, run records), [`slam`] (loop closure: keyframes, Scan Context, closures
//! verified by the global vote, the pose graph), [`io`] (files, bags and sweep sources) and
//! [`eval`] (the metric, and above the core the benchmark, the allocation counter, the
//! recall and the trainer). The paths of the flat layout (`houghlo::kitti`, `houghlo::hough`, ...) are
//! re-exports of these.
//!
//! Cargo features (see `Cargo.toml`): without any, the crate is the embeddable odometry
//! core; `sim` adds the simulator, `source::SimSource` and the `recall` benchmark, `ipc`
//! the iceoryx2 transport, `mcap` ROS 2 bags ([`rosbag`], `source::McapSource`), `plot` the trajectory PNGs, `cli` (default) all of them and the
//! `houghlo` binary.

#![warn(missing_docs)]

pub mod calibrate;
pub mod config;
pub mod error;
pub mod eval;
pub mod geometry;
pub mod io;
#[cfg(feature = "ipc")]
pub mod ipc;
pub mod odometry;
pub mod pipeline;
#[cfg(feature = "plot")]
pub mod plot;
pub mod pool;
pub mod registration;
pub mod shutdown;
#[cfg(feature = "sim")]
pub mod sim;
pub mod slam;
pub mod sweep;

// Preprocessing and the crate's fixed-capacity table (see the crate documentation).
#[doc(hidden)]
pub mod cloud;
#[doc(hidden)]
pub mod table;

// The module paths of the flat layout, kept for the binary, the tests, the benches and
// callers of the library.
#[cfg(feature = "mcap")]
pub use io::rosbag;
pub use io::{atomic, files, kitti, lines, pcd, pose_writer};
pub use odometry::deskew;

/// Where sweeps come from: the sources of [`io::source`], `McapSource` (feature `mcap`) of
/// the ROS 2 bags and `SimSource` (feature `sim`) of the simulator.
pub mod source {
    #[cfg(feature = "mcap")]
    pub use crate::io::rosbag::McapSource;
    pub use crate::io::source::*;
    #[cfg(feature = "sim")]
    pub use crate::sim::SimSource;
}

/// The learned Hough refinement: its weights file and scorer ([`registration::learned`])
/// and its trainer ([`eval::train`]).
pub mod learned {
    pub use crate::eval::train::*;
    pub use crate::registration::learned::*;
}

// The stages of the pipeline and the binary's harnesses (see the crate documentation).
#[cfg(feature = "sim")]
#[doc(hidden)]
pub use eval::recall;
#[doc(hidden)]
pub use eval::{alloc, bench};
#[doc(hidden)]
pub use io::ply;
#[doc(hidden)]
pub use registration::{compat, features, hough, icp, map, matching};

pub use config::Config;
pub use error::{Error, Result};
pub use odometry::{Health, Odometry, PoseEstimate, Status, WeakSource};
pub use pool::Pool;
pub use registration::{Failure, Registered, Registration, RegistrationReport};
pub use source::{KittiSource, PcdSource, SweepSource, Window};
pub use sweep::{RawPoint, Sweep};

/// The README's and the library page's Rust snippets, compiled as doc tests.
#[cfg(doctest)]
#[doc = include_str!("../README.md")]
#[doc = include_str!("../docs/library.md")]
pub struct ReadmeSnippets;
