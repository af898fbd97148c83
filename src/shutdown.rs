//! A process-wide stop request: the long-running loops ([`crate::pipeline::run`], the IPC
//! tracker and publisher) check it between sweeps and in every wait (which is bounded by
//! [`POLL`]), then end with their outputs complete.
//!
//! The flag is sticky: once set it stays set, and any number of threads can read it, so a
//! request cannot be lost to a reader on another thread or to a later signal. (iceoryx2's
//! own signal handling keeps only the last signal, and reading it resets it: a SIGCONT
//! right after a SIGTERM, as systemd and GNU `timeout` send, overwrote the SIGTERM, and the
//! wait that should have seen it blocked on.)
//!
//! The `houghlo` binary sets it from a signal thread (`cmd::signals`); an embedding
//! application calls [`request`] (from its own signal handling, or another thread).

use std::sync::atomic::{AtomicI32, Ordering};
use std::time::Duration;

/// The longest a loop that honours the request blocks before it looks again.
pub const POLL: Duration = Duration::from_millis(100);

/// 0: no request; > 0: the signal number that asked; -1: [`request`] without a signal.
static REQUESTED: AtomicI32 = AtomicI32::new(0);

/// Asks every loop that honours the request to finish its sweep in flight and return.
pub fn request() {
    let _ = REQUESTED.compare_exchange(0, -1, Ordering::SeqCst, Ordering::SeqCst);
}

/// As [`request`], recording the signal that asked (the first one wins).
pub fn request_by_signal(signal: i32) {
    let _ = REQUESTED.compare_exchange(0, signal.max(1), Ordering::SeqCst, Ordering::SeqCst);
}

/// Whether a stop was requested.
pub fn requested() -> bool {
    REQUESTED.load(Ordering::SeqCst) != 0
}

/// The signal that requested the stop, if a signal did.
pub fn signal() -> Option<i32> {
    match REQUESTED.load(Ordering::SeqCst) {
        s if s > 0 => Some(s),
        _ => None,
    }
}
