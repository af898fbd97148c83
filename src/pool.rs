//! The thread pool every parallel stage of a workspace runs on.
//!
//! One pool per [`Registration`](crate::registration::Registration) (and so per
//! [`Odometry`](crate::Odometry)), of `threads` threads named `houghlo-reg-N`, so a caller
//! controls exactly how many cores houghlo uses and `houghlo bench` can count them. Work
//! handed to it from outside goes through rayon's injector queue, which allocates a
//! ~1.5 KB block per 63 jobs; a loop run inside [`Pool::install`] hands nothing across
//! threads, so a streaming loop that pushes sweeps there allocates nothing per sweep.

use std::sync::Arc;

use crate::{Error, Result};

/// A shared handle on a workspace's rayon pool (cloning it clones an `Arc`).
#[derive(Clone)]
pub struct Pool(Arc<rayon::ThreadPool>);

/// Thread name prefix of every pool thread.
pub const THREAD_PREFIX: &str = "houghlo-reg-";

impl Pool {
    pub(crate) fn new(threads: usize) -> Result<Pool> {
        Pool::build(
            rayon::ThreadPoolBuilder::new().thread_name(|i| format!("{THREAD_PREFIX}{i}")),
            threads,
        )
    }

    fn build(builder: rayon::ThreadPoolBuilder, threads: usize) -> Result<Pool> {
        builder
            .num_threads(threads)
            .build()
            .map(|p| Pool(Arc::new(p)))
            .map_err(|e| Error::Input(format!("cannot start the thread pool: {e}")))
    }

    /// Runs `f` on a thread of the pool and waits for it (inline when already there).
    /// A pool whose threads run at the lowest CPU priority ([`lower_priority`]): work that
    /// must yield to the odometry, as the loop-closure back end's.
    pub(crate) fn background(threads: usize) -> Result<Pool> {
        let builder = rayon::ThreadPoolBuilder::new()
            .thread_name(|i| format!("houghlo-loop-{i}"))
            .start_handler(|_| lower_priority());
        Pool::build(builder, threads)
    }

    /// Runs `f` on one of the pool's threads (parallel work inside it stays in the pool).
    pub fn install<R: Send>(&self, f: impl FnOnce() -> R + Send) -> R {
        self.0.install(f)
    }

    /// Threads of the pool.
    pub fn threads(&self) -> usize {
        self.0.current_num_threads()
    }

    /// Runs `f` once on every thread of the pool (e.g. to check which OS threads they are).
    pub fn broadcast<R: Send>(&self, f: impl Fn() -> R + Sync) -> Vec<R> {
        self.0.broadcast(|_| f())
    }
}

/// Lowers the calling thread to the lowest CPU priority (nice 19), so that it runs on what
/// the odometry's threads leave. Linux keeps the nice value per thread; elsewhere this does
/// nothing. A failure (a sandbox refusing it) leaves the priority as it was.
pub(crate) fn lower_priority() {
    #[cfg(target_os = "linux")]
    {
        // SAFETY: `gettid` takes nothing and cannot fail. `setpriority` takes plain integers
        // (no pointers: nothing to be valid or aligned) and only changes the scheduling
        // weight of the thread whose id it is given, this one; its error is ignored.
        unsafe {
            let tid = libc::gettid();
            let _ = libc::setpriority(libc::PRIO_PROCESS, tid as libc::id_t, 19);
        }
    }
}
