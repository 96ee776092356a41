//! `neat-rt bench`: the allocation counter of its control thread.

#[allow(unused_imports)]
use super::*;

/// Global allocator that counts the allocations of threads that opted in
/// (the bench's control thread). Hand-written because it must observe single
/// threads while others (the perception load) allocate freely: a thread-local
/// flag, read once per allocation, is its whole cost when nothing counts; the
/// memory itself comes from the system allocator.
pub(super) struct CountingAlloc;

thread_local! {
    static COUNTING: Cell<bool> = const { Cell::new(false) };
    static ALLOCATIONS: Cell<u64> = const { Cell::new(0) };
}

#[inline]
pub(super) fn note_allocation() {
    // `try_with`: never panics, even during thread teardown.
    if COUNTING.try_with(Cell::get).unwrap_or(false) {
        let _ = ALLOCATIONS.try_with(|c| c.set(c.get() + 1));
    }
}

/// Allocations counted on this thread so far.
pub(super) fn allocations_here() -> u64 {
    ALLOCATIONS.with(Cell::get)
}

// SAFETY: every call is forwarded unchanged to `System`; the flag and the
// counter are const-initialised thread-locals without destructors (no allocation).
unsafe impl GlobalAlloc for CountingAlloc {
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        note_allocation();
        // SAFETY: the caller's contract for this call is passed on unchanged.
        unsafe { System.alloc(layout) }
    }
    unsafe fn alloc_zeroed(&self, layout: Layout) -> *mut u8 {
        note_allocation();
        // SAFETY: the caller's contract for this call is passed on unchanged.
        unsafe { System.alloc_zeroed(layout) }
    }
    unsafe fn realloc(&self, ptr: *mut u8, layout: Layout, new_size: usize) -> *mut u8 {
        note_allocation();
        // SAFETY: the caller's contract for this call is passed on unchanged.
        unsafe { System.realloc(ptr, layout, new_size) }
    }
    unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
        // SAFETY: the caller's contract for this call is passed on unchanged.
        unsafe { System.dealloc(ptr, layout) }
    }
}

#[global_allocator]
pub(super) static GLOBAL: CountingAlloc = CountingAlloc;

/// Starts or stops counting this thread's allocations; returns its count now.
pub(super) fn count_allocations(on: bool) -> u64 {
    COUNTING.with(|c| c.set(on));
    allocations_here()
}
