//! The integration tests of `mts3` as one binary
//! (`cargo test -p mts3 --test integration`): each former test file is a module, kept at
//! its path, so proptest's persisted failures beside it are still read (the root is not
//! `main.rs`: proptest would then look for them under `proptest-regressions/` instead).

mod checkpoint;
mod checkpoint_integrity;
mod config;
mod config_bounds;
mod control;
mod fuzz_corpus;
mod fuzz_replay;
mod library;
mod library_deps;
mod long_rollout;
mod resume;

/// Counts the allocations a test thread makes while it asks ([`allocations_during`]): the test
/// that a warmed-up call allocates nothing. Other threads are not counted.
mod counting {
    use std::alloc::{GlobalAlloc, Layout, System};
    use std::cell::Cell;

    struct Counting;

    thread_local! {
        static COUNTING: Cell<bool> = const { Cell::new(false) };
        static COUNT: Cell<usize> = const { Cell::new(0) };
    }

    // SAFETY: forwards to the system allocator; only counts calls made by a counting thread.
    unsafe impl GlobalAlloc for Counting {
        unsafe fn alloc(&self, l: Layout) -> *mut u8 {
            if COUNTING.with(Cell::get) {
                COUNT.with(|c| c.set(c.get() + 1));
            }
            // SAFETY: same contract as the caller's.
            unsafe { System.alloc(l) }
        }
        unsafe fn dealloc(&self, p: *mut u8, l: Layout) {
            // SAFETY: same contract as the caller's.
            unsafe { System.dealloc(p, l) }
        }
        unsafe fn realloc(&self, p: *mut u8, l: Layout, n: usize) -> *mut u8 {
            if COUNTING.with(Cell::get) {
                COUNT.with(|c| c.set(c.get() + 1));
            }
            // SAFETY: same contract as the caller's.
            unsafe { System.realloc(p, l, n) }
        }
    }

    #[global_allocator]
    static GLOBAL: Counting = Counting;

    /// The allocations `f` makes on this thread.
    pub fn allocations_during(f: impl FnOnce()) -> usize {
        COUNT.with(|c| c.set(0));
        COUNTING.with(|c| c.set(true));
        f();
        COUNTING.with(|c| c.set(false));
        COUNT.with(Cell::get)
    }
}
