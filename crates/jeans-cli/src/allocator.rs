//! The allocator's share of the resident set (issue 27: peak memory per particle).
//!
//! glibc raises its mmap threshold up to 32 MiB each time a large block is freed, after
//! which the stages' per-particle arrays (8-24 MB at 1e6 particles) come from the heap and
//! stay resident once freed: about 100 MB above the live heap at the peak of a 1e6 run.
//! Fixing the thresholds keeps every block of 1 MiB or more mmapped and returned to the
//! system when freed, and the heap trimmed (docs/performance.md, Memory).

/// Large blocks mmapped at a fixed threshold and the heap's top returned from 1 MiB; a
/// no-op away from glibc. Call once, first thing in `main`, before any thread starts.
#[cfg(all(target_os = "linux", target_env = "gnu"))]
#[allow(unsafe_code)]
pub fn return_freed_memory() {
    const THRESHOLD: libc::c_int = 1 << 20;
    // SAFETY: mallopt only sets allocator parameters; it is called before any other
    // thread exists, and a refusal (return value 0) leaves the defaults, which is harmless.
    unsafe {
        libc::mallopt(libc::M_MMAP_THRESHOLD, THRESHOLD);
        libc::mallopt(libc::M_TRIM_THRESHOLD, THRESHOLD);
    }
}

#[cfg(not(all(target_os = "linux", target_env = "gnu")))]
pub fn return_freed_memory() {}
