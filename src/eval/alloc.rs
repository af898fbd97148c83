//! A counting global allocator: proves "no heap allocation per sweep" by measurement.
//!
//! [`CountingAlloc`] forwards every call to [`System`] and bumps process-wide counters.
//! It only counts when a binary installs it:
//!
//! ```ignore
//! #[global_allocator]
//! static GLOBAL: houghlo::alloc::CountingAlloc = houghlo::alloc::CountingAlloc;
//! ```
//!
//! The `houghlo` binary installs it (so `houghlo bench` can report allocations per sweep);
//! a test binary may install it too. Read the counters before and after a region with
//! [`snapshot`] and subtract ([`Counts::since`]); [`is_installed`] tells whether the
//! counters are live at all.
//!
//! [`live_bytes`] follows the heap in use (allocated minus freed): the memory a structure
//! keeps is the difference around its construction (`houghlo bench --memory`).
//!
//! **Cost.** Three relaxed atomic adds per allocation (count, bytes, live bytes), two per
//! deallocation: a few ns each, against tens to hundreds of ns for the allocation itself,
//! and nothing at all on the allocation-free hot path this is meant to watch. The counters
//! sit on separate cache lines so threads allocating at once do not also fight over one
//! line for the count and the bytes.

use std::alloc::{GlobalAlloc, Layout, System};
use std::sync::atomic::{AtomicU64, Ordering};

/// Counters of the process (all threads). Never reset: subtract readings.
#[repr(align(64))]
struct Counter(AtomicU64);

static ALLOCS: Counter = Counter(AtomicU64::new(0));
static BYTES: Counter = Counter(AtomicU64::new(0));
static DEALLOCS: Counter = Counter(AtomicU64::new(0));
/// Live heap bytes (allocated minus freed), wrapping: differences of two readings are exact.
static LIVE: Counter = Counter(AtomicU64::new(0));

/// Global allocator wrapper around [`System`] that counts allocations (including
/// reallocations and zeroed allocations), deallocations and requested bytes.
pub struct CountingAlloc;

#[inline]
fn count_alloc(size: usize) {
    ALLOCS.0.fetch_add(1, Ordering::Relaxed);
    BYTES.0.fetch_add(size as u64, Ordering::Relaxed);
    LIVE.0.fetch_add(size as u64, Ordering::Relaxed);
}

#[inline]
fn count_free(size: usize) {
    LIVE.0.fetch_sub(size as u64, Ordering::Relaxed);
}

// SAFETY: every method forwards its arguments unchanged to `System`, which upholds the
// `GlobalAlloc` contract; the added work is relaxed atomic increments on statics, which
// neither allocate nor unwind, so the wrapper adds no way to violate the contract.
unsafe impl GlobalAlloc for CountingAlloc {
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        count_alloc(layout.size());
        // SAFETY: forwarded with the caller's layout, whose validity the caller guarantees.
        unsafe { System.alloc(layout) }
    }

    unsafe fn alloc_zeroed(&self, layout: Layout) -> *mut u8 {
        count_alloc(layout.size());
        // SAFETY: as for `alloc`.
        unsafe { System.alloc_zeroed(layout) }
    }

    unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
        DEALLOCS.0.fetch_add(1, Ordering::Relaxed);
        count_free(layout.size());
        // SAFETY: the caller guarantees `ptr` came from this allocator (hence from
        // `System`, as every allocation is forwarded) with this `layout`.
        unsafe { System.dealloc(ptr, layout) }
    }

    unsafe fn realloc(&self, ptr: *mut u8, layout: Layout, new_size: usize) -> *mut u8 {
        count_alloc(new_size);
        count_free(layout.size());
        // SAFETY: as for `dealloc`; `new_size` validity is the caller's guarantee.
        unsafe { System.realloc(ptr, layout, new_size) }
    }
}

/// The counters at one instant.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, serde::Serialize)]
pub struct Counts {
    /// Allocations, zeroed allocations and reallocations.
    pub allocs: u64,
    /// Bytes requested by them (a reallocation counts its new size).
    pub bytes: u64,
    pub deallocs: u64,
}

impl Counts {
    /// What happened between `earlier` and `self`.
    pub fn since(&self, earlier: &Counts) -> Counts {
        Counts {
            allocs: self.allocs - earlier.allocs,
            bytes: self.bytes - earlier.bytes,
            deallocs: self.deallocs - earlier.deallocs,
        }
    }
}

/// Reads the counters (all threads). Allocates nothing.
#[inline]
pub fn snapshot() -> Counts {
    Counts {
        allocs: ALLOCS.0.load(Ordering::Relaxed),
        bytes: BYTES.0.load(Ordering::Relaxed),
        deallocs: DEALLOCS.0.load(Ordering::Relaxed),
    }
}

/// Live heap bytes of the process (allocated minus freed) as a wrapping counter: subtract
/// two readings (`wrapping_sub`, as `i64`) for what was kept in between. Allocates nothing.
#[inline]
pub fn live_bytes() -> u64 {
    LIVE.0.load(Ordering::Relaxed)
}

/// Whether [`CountingAlloc`] is the global allocator of this process (the counters move
/// when something allocates). Performs one small allocation to find out.
pub fn is_installed() -> bool {
    let before = snapshot().allocs;
    drop(std::hint::black_box(Box::new(0u64)));
    snapshot().allocs > before
}
