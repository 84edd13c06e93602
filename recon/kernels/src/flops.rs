//! A process-wide count of the floating-point operations the GEMMs here did
//! (2 m n k each), for benchmarks that report work next to time. Relaxed
//! atomics: one add per GEMM call, never on the inner loops.

use std::sync::atomic::{AtomicU64, Ordering};

static GEMM_FLOPS: AtomicU64 = AtomicU64::new(0);

/// Adds one `m x k` by `k x n` product.
pub(crate) fn count(m: usize, n: usize, k: usize) {
    GEMM_FLOPS.fetch_add(2 * (m as u64) * (n as u64) * (k as u64), Ordering::Relaxed);
}

/// FLOPs of every GEMM so far (f32 and bf16), in this process.
pub fn gemm_flops() -> u64 {
    GEMM_FLOPS.load(Ordering::Relaxed)
}

#[cfg(test)]
mod tests {
    use crate::{gemm, Mat, MatMut, Threads};

    #[test]
    fn a_gemm_counts_two_m_n_k() {
        let (a, b) = (vec![1f32; 6 * 4], vec![1f32; 4 * 5]);
        let mut d = vec![0f32; 6 * 5];
        let before = super::gemm_flops();
        gemm(MatMut::new(&mut d, 6, 5), Mat::new(&a, 6, 4), Mat::new(&b, 4, 5), None, 1.0, Threads::One);
        // Other tests may run GEMMs at the same time: at least this one's count.
        assert!(super::gemm_flops() - before >= 2 * 6 * 5 * 4);
        assert_eq!(d[0], 4.0);
    }
}
