//! Evaluation, and the harnesses above the odometry core: the trajectory metric
//! ([`metric`], re-exported here), the latency benchmark (`bench`) with its allocation
//! counter (`alloc`), the global registration recall (`recall`, feature `sim`) and the
//! trainer of the learned refinement ([`train`]). The core imports only [`metric`].

pub mod metric;
pub use metric::*;

#[doc(hidden)]
pub mod alloc;
#[doc(hidden)]
pub mod bench;
#[cfg(feature = "sim")]
#[doc(hidden)]
pub mod recall;
pub mod train;
