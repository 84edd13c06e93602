//! One Newton-Schulz call (5 steps) on a fast-weight gradient of the official size
//! (768 x 3072) and of the small config (256 x 512), float32 and bf16, through the
//! inference path's kernels and through the op-by-op candle reference.
//!
//!     cargo bench -p ttt-model --bench newton_schulz -- [--runs N] [--only RxC]

use std::time::Instant;

use candle_core::{Device, Tensor};
use ttt_model::lact::{newton_schulz, newton_schulz_fused};
use ttt_model::NsPrecision;

// The shared helpers; this bench needs no cameras.
#[allow(dead_code)]
mod support;

use support::{arg, median};

fn main() {
    let runs: usize = arg("--runs").and_then(|s| s.parse().ok()).unwrap_or(5);
    println!("AMX-BF16: {}", ttt_kernels::amx::available());
    let only = arg("--only");
    for (r, c) in [(768, 3072), (3072, 768), (256, 512)] {
        if only.as_deref().is_some_and(|o| o != format!("{r}x{c}")) {
            continue;
        }
        let g = Tensor::randn(0f32, 1.0, (1, r, c), &Device::Cpu).unwrap();
        let (m, n) = (r.min(c) as f64, r.max(c) as f64);
        let flop = 5.0 * (4.0 * m * m * n + 2.0 * m * m * m);
        for precision in [NsPrecision::F32, NsPrecision::Bf16] {
            for (path, fused) in [("fused", true), ("candle", false)] {
                let run = || {
                    if fused {
                        newton_schulz_fused(&g, 5, precision).unwrap()
                    } else {
                        newton_schulz(&g, 5, precision).unwrap()
                    }
                };
                let _ = run();
                let times: Vec<f64> = (0..runs)
                    .map(|_| {
                        let t = Instant::now();
                        std::hint::black_box(run());
                        t.elapsed().as_secs_f64()
                    })
                    .collect();
                let s = median(times);
                println!("{r:>5}x{c:<5} {precision:?} {path:>6}: {:8.2} ms  {:7.1} GFLOP/s", s * 1e3, flop / s / 1e9);
            }
        }
    }
}
