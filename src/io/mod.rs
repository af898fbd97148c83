//! Input and output: KITTI odometry files ([`kitti`]), PCD ([`pcd`]) and PLY (`ply`)
//! sweeps, ROS 2 bags (`rosbag`, feature `mcap`), the sweep sources ([`source`]), the
//! trajectory files ([`pose_writer`]), files written whole or not at all ([`atomic`]),
//! files that end on a whole line after any failure ([`lines`]) and the bounded opening of
//! the files a user names ([`files`]).

pub mod atomic;
pub mod files;
pub mod kitti;
pub mod lines;
pub mod pcd;
#[doc(hidden)]
pub mod ply;
pub mod pose_writer;
#[cfg(feature = "mcap")]
pub mod rosbag;
pub mod source;
