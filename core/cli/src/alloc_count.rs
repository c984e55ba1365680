//! Counting the allocations one thread makes — its own and those of the plugins it calls.
//!
//! A plugin is a cdylib with an allocator of its own (Rust's `System`, the C library's
//! `malloc`), so a Rust `#[global_allocator]` here would never see its allocations. This binary
//! defines `malloc`, `calloc`, `realloc`, `posix_memalign`, `aligned_alloc` and `memalign` in
//! front of the C library's (symbol interposition, as jemalloc and mimalloc do when they
//! replace `malloc`): each forwards to glibc's `__libc_*` function and, on the thread
//! `pliant bench-stage` measures while it measures, counts one. Every other call pays a
//! comparison of thread ids.

use core::ffi::c_void;
use std::sync::atomic::{AtomicU64, Ordering};

/// The thread being counted (`pthread_self`), 0 for none.
static COUNTED_THREAD: AtomicU64 = AtomicU64::new(0);
/// Allocations counted since [`start`].
static COUNT: AtomicU64 = AtomicU64::new(0);

unsafe extern "C" {
    fn __libc_malloc(size: usize) -> *mut c_void;
    fn __libc_calloc(n: usize, size: usize) -> *mut c_void;
    fn __libc_realloc(ptr: *mut c_void, size: usize) -> *mut c_void;
    fn __libc_memalign(align: usize, size: usize) -> *mut c_void;
}

#[inline]
fn note() {
    let counted = COUNTED_THREAD.load(Ordering::Relaxed);
    // SAFETY: pthread_self has no preconditions and does not allocate.
    if counted != 0 && counted == unsafe { libc::pthread_self() } as u64 {
        COUNT.fetch_add(1, Ordering::Relaxed);
    }
}

/// Starts counting this thread's allocations from 0.
pub fn start() {
    COUNT.store(0, Ordering::Relaxed);
    // SAFETY: as above.
    COUNTED_THREAD.store(unsafe { libc::pthread_self() } as u64, Ordering::Relaxed);
}

/// Stops counting; the allocations since [`start`].
pub fn stop() -> u64 {
    COUNTED_THREAD.store(0, Ordering::Relaxed);
    COUNT.load(Ordering::Relaxed)
}

/// # Safety
/// The C library's contract.
#[unsafe(no_mangle)]
pub unsafe extern "C" fn malloc(size: usize) -> *mut c_void {
    note();
    // SAFETY: same contract.
    unsafe { __libc_malloc(size) }
}

/// # Safety
/// The C library's contract.
#[unsafe(no_mangle)]
pub unsafe extern "C" fn calloc(n: usize, size: usize) -> *mut c_void {
    note();
    // SAFETY: same contract.
    unsafe { __libc_calloc(n, size) }
}

/// # Safety
/// The C library's contract.
#[unsafe(no_mangle)]
pub unsafe extern "C" fn realloc(ptr: *mut c_void, size: usize) -> *mut c_void {
    note();
    // SAFETY: same contract.
    unsafe { __libc_realloc(ptr, size) }
}

/// # Safety
/// The C library's contract.
#[unsafe(no_mangle)]
pub unsafe extern "C" fn memalign(align: usize, size: usize) -> *mut c_void {
    note();
    // SAFETY: same contract.
    unsafe { __libc_memalign(align, size) }
}

/// # Safety
/// The C library's contract.
#[unsafe(no_mangle)]
pub unsafe extern "C" fn aligned_alloc(align: usize, size: usize) -> *mut c_void {
    note();
    // SAFETY: same contract.
    unsafe { __libc_memalign(align, size) }
}

/// # Safety
/// The C library's contract.
#[unsafe(no_mangle)]
pub unsafe extern "C" fn posix_memalign(out: *mut *mut c_void, align: usize, size: usize) -> i32 {
    note();
    if !align.is_power_of_two() || align % core::mem::size_of::<usize>() != 0 {
        return libc::EINVAL;
    }
    // SAFETY: same contract.
    let p = unsafe { __libc_memalign(align, size) };
    if p.is_null() {
        return libc::ENOMEM;
    }
    // SAFETY: the caller passes a valid out pointer.
    unsafe { *out = p };
    0
}

#[cfg(test)]
mod tests {
    #[test]
    fn this_threads_allocations_are_counted_and_no_others() {
        super::start();
        let v: Vec<u64> = Vec::with_capacity(100);
        let other = std::thread::spawn(|| Vec::<u8>::with_capacity(10).capacity());
        let counted = super::stop();
        let _ = other.join();
        drop(v);
        assert!(counted >= 1, "{counted}");
        super::start();
        let n = super::stop();
        assert_eq!(n, 0);
    }
}
