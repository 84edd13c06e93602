//! GEMM rates of this machine: the float32 GEMM and the bf16 AMX GEMM at the shapes the
//! engine runs (the official size's Newton-Schulz, the small config's projections).
//!
//!     cargo bench -p ttt-kernels --bench gemm

use std::time::Instant;

use ttt_kernels::amx::{self, gemm_bf16};
use ttt_kernels::{gemm, Mat, MatMut, Threads};

fn median(mut v: Vec<f64>) -> f64 {
    v.sort_by(|a, b| a.total_cmp(b));
    v[v.len() / 2]
}

fn rate(m: usize, k: usize, n: usize, f: &mut dyn FnMut()) -> f64 {
    f();
    let reps = ((4e9 / (2.0 * (m * k * n) as f64)) as usize).max(2);
    let times = (0..5)
        .map(|_| {
            let t = Instant::now();
            for _ in 0..reps {
                f();
            }
            t.elapsed().as_secs_f64() / reps as f64
        })
        .collect();
    2.0 * (m * k * n) as f64 / median(times) / 1e9
}

fn main() {
    println!("AMX-BF16 available: {}", amx::available());
    for (m, k, n) in [(1024, 1024, 1024), (768, 3072, 768), (768, 768, 3072), (4096, 256, 768), (256, 512, 256)] {
        let a: Vec<f32> = (0..m * k).map(|i| ((i * 7) % 13) as f32 * 0.1 - 0.6).collect();
        let b: Vec<f32> = (0..k * n).map(|i| ((i * 5) % 11) as f32 * 0.1 - 0.5).collect();
        let mut c = vec![0f32; m * n];
        let f32_rate = rate(m, k, n, &mut || {
            gemm(MatMut::new(&mut c, m, n), Mat::new(&a, m, k), Mat::new(&b, k, n), None, 1.0, Threads::Auto)
        });
        let bf16_rate =
            rate(m, k, n, &mut || gemm_bf16(MatMut::new(&mut c, m, n), Mat::new(&a, m, k), Mat::new(&b, k, n)));
        println!(
            "{m:>5}x{k:>5}x{n:>5}: f32 {f32_rate:6.1} GFLOP/s, bf16 {bf16_rate:6.1} GFLOP/s ({:.2}x)",
            bf16_rate / f32_rate
        );
    }
}
