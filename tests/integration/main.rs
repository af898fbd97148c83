//! The integration tests that need no allocator of their own and no quiet machine, in one
//! binary: one link instead of six (the IPC tests, the simulator tests with their counting
//! allocator and the allocation tests stay separate processes).

#[macro_use]
#[path = "../common/mod.rs"]
mod common;

mod bench;
mod deskew;
mod docs_commands;
mod eval;
mod frontend;
mod highway;
mod intrinsics;
mod kitti_io;
mod loop_closure;
mod mcap;
mod messages;
mod odometry;
mod outputs;
mod pcd;
mod registration;
mod sensors;
mod signals;
mod stamps;
