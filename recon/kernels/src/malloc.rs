//! glibc malloc settings for an engine that allocates a fresh buffer per tensor op.
//!
//! By default glibc serves blocks past a moving threshold (128 KiB at first) with
//! `mmap`, and hands the top of the heap back to the kernel once 128 KiB of it is
//! free. candle allocates every op's output anew, so each training step unmapped its
//! buffers and faulted zeroed pages back in: a tenth of a step in page faults at the
//! bundled recipe. A fixed `mmap` threshold at glibc's ceiling and a trim threshold of
//! 1 GiB keep that memory in the process for the next tensor of its size.

/// The largest `M_MMAP_THRESHOLD` glibc accepts on 64-bit targets (`HEAP_MAX_SIZE / 2`).
pub const MMAP_THRESHOLD: i32 = 32 << 20;
/// Free heap top kept before glibc trims it.
pub const TRIM_THRESHOLD: i32 = 1 << 30;

/// Applies [`MMAP_THRESHOLD`] and [`TRIM_THRESHOLD`] (glibc on Linux; elsewhere a no-op).
/// Returns whether both were taken. Call it at the start of `main`.
pub fn retain_freed_memory() -> bool {
    #[cfg(all(target_os = "linux", target_env = "gnu"))]
    {
        const M_TRIM_THRESHOLD: i32 = -1;
        const M_MMAP_THRESHOLD: i32 = -3;
        extern "C" {
            fn mallopt(param: i32, value: i32) -> i32;
        }
        // SAFETY: mallopt only changes the allocator's tuning parameters; glibc takes
        // its own lock for it, so other threads may allocate meanwhile.
        #[allow(unsafe_code)]
        let taken =
            unsafe { mallopt(M_MMAP_THRESHOLD, MMAP_THRESHOLD) == 1 && mallopt(M_TRIM_THRESHOLD, TRIM_THRESHOLD) == 1 };
        taken
    }
    #[cfg(not(all(target_os = "linux", target_env = "gnu")))]
    {
        false
    }
}

#[cfg(test)]
mod tests {
    #[test]
    #[cfg(all(target_os = "linux", target_env = "gnu"))]
    fn glibc_takes_both_settings() {
        assert!(super::retain_freed_memory());
        // Allocation still works either side of the new threshold.
        let big = vec![1u8; (super::MMAP_THRESHOLD as usize) + 1];
        let small = vec![2u8; 4096];
        assert_eq!(big[big.len() - 1] + small[0], 3);
    }
}
