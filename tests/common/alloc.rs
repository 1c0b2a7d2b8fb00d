//! The counting global allocator behind every "the per-frame path allocates nothing" test.
//!
//! The rule it checks (DESIGN.md, COMMON.md): the per-frame path — wire parse/emit, the sans-IO
//! client, the geometry `*_into` calls, the pipeline threads — never touches the heap. Each test
//! binary is its own crate, so the allocator lives here once and a test binary installs it by
//! including `mod common;`.
//!
//! Every allocation (`alloc`, `alloc_zeroed`, `realloc`; frees are not counted, a free on the
//! hot path implies an allocation somewhere) is counted three ways, so a test can pick what it
//! needs:
//!
//! * **This thread** — [`on_this_thread`] / [`this_thread`]: a thread-local counter. Tests in
//!   one binary run in parallel on their own threads, so this is the mode that never mixes one
//!   test's allocations into another's; use it whenever the measured work runs on the test
//!   thread.
//! * **Opted-in threads** — [`opt_in`] marks the calling thread (the pipeline's `thread_hook`
//!   does it for the reader, solver and emitter), [`arm`] / [`disarm`] open and close the window
//!   (the source arms after its warm-up), [`opted_in`] is the total over all opted-in threads
//!   while armed. For work that runs on threads the test does not own.
//! * **Every thread** — [`on_all_threads`]: the process-wide count, for a binary whose single
//!   test must also catch allocations on helper threads it does not know about. Another test
//!   running at the same time would be counted too, so only use it in a binary with one test.
//!
//! The bookkeeping itself never allocates: atomics and const-initialised thread-local `Cell`s
//! (no lazy initialisation, no destructor); `try_with` tolerates allocations made while a
//! thread's locals are being torn down.
#![allow(dead_code)] // each test binary uses the part it needs

use std::alloc::{GlobalAlloc, Layout, System};
use std::cell::Cell;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};

/// Forwards to [`System`], counting every allocation.
pub struct Counting;

#[global_allocator]
static GLOBAL: Counting = Counting;

/// Allocations on every thread since the process started.
static ALL: AtomicU64 = AtomicU64::new(0);
/// Whether allocations on opted-in threads are counted in [`OPTED_IN`].
static ARMED: AtomicBool = AtomicBool::new(false);
/// Allocations on opted-in threads while armed.
static OPTED_IN: AtomicU64 = AtomicU64::new(0);

thread_local! {
    /// Allocations made by this thread since it started.
    static MINE: Cell<u64> = const { Cell::new(0) };
    /// Whether this thread called [`opt_in`].
    static COUNTED: Cell<bool> = const { Cell::new(false) };
}

fn note() {
    ALL.fetch_add(1, Ordering::Relaxed);
    let _ = MINE.try_with(|c| c.set(c.get() + 1));
    if ARMED.load(Ordering::Relaxed) && COUNTED.try_with(Cell::get).unwrap_or(false) {
        OPTED_IN.fetch_add(1, Ordering::Relaxed);
    }
}

// SAFETY: every method forwards to `System` unchanged with the caller's layout and pointer, so
// `System`'s guarantees hold; `note` only touches atomics and const-initialised thread-local
// `Cell`s, which neither allocate nor unwind.
unsafe impl GlobalAlloc for Counting {
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        note();
        // SAFETY: same layout contract as our caller's.
        unsafe { System.alloc(layout) }
    }
    unsafe fn alloc_zeroed(&self, layout: Layout) -> *mut u8 {
        note();
        // SAFETY: same layout contract as our caller's.
        unsafe { System.alloc_zeroed(layout) }
    }
    unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
        // SAFETY: `ptr` was allocated by `System` with `layout` (all our allocations are).
        unsafe { System.dealloc(ptr, layout) }
    }
    unsafe fn realloc(&self, ptr: *mut u8, layout: Layout, new_size: usize) -> *mut u8 {
        note();
        // SAFETY: forwarded unchanged; `ptr`/`layout` come from `System` as above.
        unsafe { System.realloc(ptr, layout, new_size) }
    }
}

/// Allocations made by the calling thread so far (take two readings and subtract).
pub fn this_thread() -> u64 {
    MINE.with(Cell::get)
}

/// Runs `f` and returns its result with the number of allocations the calling thread made
/// meanwhile.
pub fn on_this_thread<R>(f: impl FnOnce() -> R) -> (R, u64) {
    let before = this_thread();
    let r = f();
    (r, this_thread() - before)
}

/// Runs `f` and returns its result with the number of allocations made meanwhile by every
/// thread of the process (see the module docs for when that is the right count).
pub fn on_all_threads<R>(f: impl FnOnce() -> R) -> (R, u64) {
    let before = ALL.load(Ordering::SeqCst);
    let r = f();
    (r, ALL.load(Ordering::SeqCst) - before)
}

/// Counts the calling thread's allocations in [`opted_in`] from now on, while armed. Its
/// signature fits the pipeline's `thread_hook` through a closure, e.g.
/// `thread_hook: Some(|_| alloc::opt_in())`.
pub fn opt_in() {
    COUNTED.with(|c| c.set(true));
}

/// Starts counting allocations on opted-in threads.
pub fn arm() {
    ARMED.store(true, Ordering::SeqCst);
}

/// Stops counting allocations on opted-in threads.
pub fn disarm() {
    ARMED.store(false, Ordering::SeqCst);
}

/// Allocations made on opted-in threads while armed, since the process started.
pub fn opted_in() -> u64 {
    OPTED_IN.load(Ordering::SeqCst)
}
