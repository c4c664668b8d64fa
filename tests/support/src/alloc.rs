//! [`CountingAllocator`] counts heap allocations per thread; a test file installs it with
//! `#[global_allocator]` and measures a closure with [`counting`].

use std::alloc::{GlobalAlloc, Layout, System};
use std::cell::Cell;

/// Counts allocations per thread, so tests running in parallel do not disturb each other.
pub struct CountingAllocator;

thread_local! {
    static ALLOCATIONS: Cell<usize> = const { Cell::new(0) };
    static BYTES: Cell<usize> = const { Cell::new(0) };
}

unsafe impl GlobalAlloc for CountingAllocator {
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        let _ = ALLOCATIONS.try_with(|c| c.set(c.get() + 1));
        let _ = BYTES.try_with(|c| c.set(c.get() + layout.size()));
        unsafe { System.alloc(layout) }
    }

    unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
        unsafe { System.dealloc(ptr, layout) }
    }

    unsafe fn realloc(&self, ptr: *mut u8, layout: Layout, new_size: usize) -> *mut u8 {
        let _ = ALLOCATIONS.try_with(|c| c.set(c.get() + 1));
        let _ = BYTES.try_with(|c| c.set(c.get() + new_size));
        unsafe { System.realloc(ptr, layout, new_size) }
    }
}

/// Heap allocations made by this thread so far.
pub fn allocations() -> usize {
    ALLOCATIONS.with(Cell::get)
}

/// Runs `f` and returns its result with the number of heap allocations it made.
pub fn counting<T>(f: impl FnOnce() -> T) -> (T, usize) {
    let before = allocations();
    let out = f();
    (out, allocations() - before)
}

/// Bytes requested from the heap by this thread so far (a reallocation counts its new size).
pub fn bytes_allocated() -> usize {
    BYTES.with(Cell::get)
}

/// Runs `f` and returns its result with the allocations and bytes it requested.
pub fn counting_bytes<T>(f: impl FnOnce() -> T) -> (T, usize, usize) {
    let (count, bytes) = (allocations(), bytes_allocated());
    let out = f();
    (out, allocations() - count, bytes_allocated() - bytes)
}

/// Installs [`CountingAllocator`] as the global allocator of this test binary, with the test
/// `the_counter_sees_allocations` that proves it counts (so that a zero elsewhere means no
/// allocation, not no counting). Once per test binary, at the top level.
#[macro_export]
macro_rules! count_allocations {
    () => {
        #[global_allocator]
        static GLOBAL: $crate::CountingAllocator = $crate::CountingAllocator;

        #[test]
        fn the_counter_sees_allocations() {
            let (v, count) = $crate::counting(|| vec![1u8; 64]);
            assert_eq!(v.len(), 64);
            assert!(count >= 1);
        }
    };
}
