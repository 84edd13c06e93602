//! Thread counts fixed once per process.
//!
//! candle 0.11 asks `get_num_threads()` on every matmul; without `RAYON_NUM_THREADS`
//! that re-parses `/proc/cpuinfo` (`num_cpus::get_physical`), about 900 times a
//! training step at the bundled recipe. Setting the variable to the value candle
//! would have computed keeps every pool its size and turns those reads into one.

/// Sets `RAYON_NUM_THREADS` to candle's own default when it is unset, and builds
/// rayon's global pool at rayon's own default first-hand (logical CPUs), so neither
/// count changes. Call it at the start of `main`, before any thread starts.
pub fn fix_thread_counts() {
    if std::env::var_os("RAYON_NUM_THREADS").is_some() {
        return;
    }
    let logical = std::thread::available_parallelism().map_or(1, |n| n.get());
    let candle = candle_core::utils::get_num_threads();
    std::env::set_var("RAYON_NUM_THREADS", candle.to_string());
    // Fails only when the global pool already exists, whose size then stands.
    let _ = rayon::ThreadPoolBuilder::new().num_threads(logical).build_global();
}

/// Keeps candle's element-wise ops on the calling thread: sets `CANDLE_NUM_THREADS=1` when
/// it is unset, which sizes candle's barrier pool only (its GEMMs keep `RAYON_NUM_THREADS`
/// threads). For training, where the graph's remaining candle element-wise ops are small and
/// the pool's worker would spin between them on a core the step's own parallel ops need.
/// Call it before the process's first candle op (the pool is built once, on first use).
pub fn serial_candle_elementwise() {
    if std::env::var_os("CANDLE_NUM_THREADS").is_none() {
        std::env::set_var("CANDLE_NUM_THREADS", "1");
    }
}

#[cfg(test)]
mod tests {
    #[test]
    fn candle_reads_the_fixed_count() {
        super::fix_thread_counts();
        let n: usize = std::env::var("RAYON_NUM_THREADS").unwrap().parse().unwrap();
        assert_eq!(candle_core::utils::get_num_threads(), n);
        assert!(n >= 1);
    }
}
