//! The counting global allocator of every no-allocation test and of
//! `neat-rt bench`.
//!
//! A test binary (or the bench binary) declares it once:
//!
//! ```
//! #[global_allocator]
//! static ALLOC: neat_alloc_counter::CountingAlloc = neat_alloc_counter::CountingAlloc;
//!
//! let (v, n) = neat_alloc_counter::counted(|| vec![0u8; 64]);
//! assert_eq!((v.len(), n), (64, 1));
//! let (_, n) = neat_alloc_counter::counted(|| 2 + 2);
//! assert_eq!(n, 0);
//! ```
//!
//! Counts are per thread: only the allocations (and reallocations) that a
//! thread makes while it has counting on are counted, on that thread's
//! counter. Other threads (the test harness's, a perception load) allocate
//! freely without disturbing a measured section. Freeing is never counted.
//!
//! Hand-written rather than taken from a crate: the counting crates count
//! process-wide, which other threads would disturb, and this is the whole
//! cost when nothing counts: one thread-local flag read per allocation.

#![deny(missing_docs)]

use std::alloc::{GlobalAlloc, Layout, System};
use std::cell::Cell;

/// Global allocator that forwards to [`System`] and counts the allocations
/// of threads that turned counting on ([`counted`], [`set_counting`]).
#[derive(Debug, Clone, Copy, Default)]
pub struct CountingAlloc;

thread_local! {
    // Const-initialised, no destructor: reading them never allocates, and
    // they stay usable while the thread's other locals are torn down.
    static COUNTING: Cell<bool> = const { Cell::new(false) };
    static ALLOCATIONS: Cell<u64> = const { Cell::new(0) };
}

#[inline]
fn note_allocation() {
    // `try_with`: never panics, even during thread teardown.
    if COUNTING.try_with(Cell::get).unwrap_or(false) {
        let _ = ALLOCATIONS.try_with(|c| c.set(c.get() + 1));
    }
}

// SAFETY: every call is forwarded unchanged to `System`, which upholds the
// `GlobalAlloc` contract; the bookkeeping touches only const-initialised
// thread-locals (no allocation, no re-entry into the allocator).
unsafe impl GlobalAlloc for CountingAlloc {
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        note_allocation();
        // SAFETY: the caller's contract for this call (non-zero size) is passed on unchanged.
        unsafe { System.alloc(layout) }
    }
    unsafe fn alloc_zeroed(&self, layout: Layout) -> *mut u8 {
        note_allocation();
        // SAFETY: the caller's contract for this call (non-zero size) is passed on unchanged.
        unsafe { System.alloc_zeroed(layout) }
    }
    unsafe fn realloc(&self, ptr: *mut u8, layout: Layout, new_size: usize) -> *mut u8 {
        note_allocation();
        // SAFETY: `ptr` came from this allocator, hence from `System`, with
        // `layout`; the caller's contract is passed on unchanged.
        unsafe { System.realloc(ptr, layout, new_size) }
    }
    unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
        // SAFETY: `ptr` came from this allocator, hence from `System`, with `layout`.
        unsafe { System.dealloc(ptr, layout) }
    }
}

/// Allocations counted on this thread so far (only while counting was on).
pub fn allocations_here() -> u64 {
    ALLOCATIONS.try_with(Cell::get).unwrap_or(0)
}

/// Turns counting of this thread's allocations on or off; returns its count
/// so far ([`allocations_here`]).
pub fn set_counting(on: bool) -> u64 {
    let _ = COUNTING.try_with(|c| c.set(on));
    allocations_here()
}

/// Runs `f` with this thread's counting on; returns its result and the
/// allocations it made on this thread. Counting is as before afterwards.
pub fn counted<R>(f: impl FnOnce() -> R) -> (R, u64) {
    let was = COUNTING.try_with(Cell::get).unwrap_or(false);
    let before = set_counting(true);
    let r = f();
    let after = set_counting(was);
    (r, after - before)
}

/// Whether [`CountingAlloc`] is this process's global allocator: one boxed
/// value made while counting must be counted. Without it every count is 0,
/// so a caller that reports counts checks this first.
pub fn is_installed() -> bool {
    let (b, n) = counted(|| std::hint::black_box(Box::new(0u64)));
    drop(b);
    n > 0
}

#[cfg(test)]
mod tests {
    use super::*;

    #[global_allocator]
    static ALLOC: CountingAlloc = CountingAlloc;

    #[test]
    fn counts_only_this_thread_while_on() {
        assert!(is_installed());
        // The other thread and its barrier exist before counting starts.
        let go = std::sync::Barrier::new(2);
        let done = std::sync::Barrier::new(2);
        std::thread::scope(|s| {
            s.spawn(|| {
                go.wait();
                for k in 0..1000usize {
                    drop(std::hint::black_box(vec![0u8; 1 + k]));
                }
                done.wait();
            });
            let (_, n) = counted(|| {
                go.wait();
                done.wait();
            });
            assert_eq!(n, 0, "another thread's allocations counted here");
        });
        let a0 = set_counting(true);
        let v: Vec<u8> = std::hint::black_box(Vec::with_capacity(64));
        let a1 = set_counting(false);
        let w: Vec<u8> = std::hint::black_box(Vec::with_capacity(64));
        assert_eq!(a1 - a0, 1, "one allocation while counting");
        assert_eq!(allocations_here(), a1, "nothing counted while off");
        drop((v, w));
    }

    #[test]
    fn counted_sees_growth_and_nests() {
        let ((), n) = counted(|| {
            let mut v: Vec<u64> = Vec::with_capacity(1);
            for k in 0..64 {
                v.push(std::hint::black_box(k));
            }
        });
        assert!(n >= 2, "allocation and reallocations: {n}");
        let ((_b, inner), outer) = counted(|| counted(|| std::hint::black_box(Box::new(1u8))));
        assert!(
            !COUNTING.with(Cell::get),
            "counting off again after nesting"
        );
        assert_eq!(inner, 1);
        assert!(outer >= 1);
        let ((), n) = counted(|| ());
        assert_eq!(n, 0);
    }
}
