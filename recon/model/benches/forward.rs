//! tttLRM forward time, peak memory, tokens per second and share of the
//! machine's measured f32 GEMM rate, with random weights (official init).
//!
//!     cargo bench -p ttt-model --bench forward -- [--runs N] [--out FILE] [--only small|official|official-bf16|official-bf16-fw]
//!     cargo bench -p ttt-model --bench forward -- --write-small DIR   (files for a whole `ttt-studio forward`)
//!
//! Configurations (issue 3):
//! - small: d=256, attention head dim 64, one LaCT head, inter_multi 2, 6 layers,
//!   patch 8, 8 input + 8 virtual views at 128x128, full schedule;
//! - official: d=768, 24 layers (attention head dim 64, one LaCT head of 768,
//!   inter_multi 4 as in the release's configs/dl3dv.yaml, MLP x4), 4 + 4 views
//!   at 64x112, full schedule;
//! - official-bf16: the same with Newton-Schulz in bfloat16 (`--ns-precision bf16`), on
//!   AMX tiles where the CPU has them;
//! - official-bf16-fw: that, and the fast-weight products in bfloat16 too
//!   (`--fast-weight-precision bf16`).
//!
//! FLOPs count the matmuls only (Newton-Schulz as it runs, without the symmetric
//! blocks the fused path skips), so GFLOP/s is comparable with the official code's.

use std::time::Instant;

use candle_core::{Device, Tensor};
use ttt_model::random_init::random_state_dict;
use ttt_model::{ModelConfig, SceneViews, Schedule, TttLrm, ViewCamera};

mod support;

use support::{arg, camera, median};

/// Peak resident memory of this process so far, in MiB (Linux).
fn peak_rss_mib() -> Option<f64> {
    let s = std::fs::read_to_string("/proc/self/status").ok()?;
    let line = s.lines().find(|l| l.starts_with("VmHWM:"))?;
    Some(line.split_whitespace().nth(1)?.parse::<f64>().ok()? / 1024.0)
}

/// Resets the peak-RSS counter (Linux: write 5 to clear_refs).
fn reset_peak() {
    let _ = std::fs::write("/proc/self/clear_refs", "5");
}

fn config(d: usize, layers: usize, lact_head: usize, inter_multi: usize) -> ModelConfig {
    ModelConfig::new(d, layers, 64, lact_head, inter_multi)
}

fn gemm_gflops(dev: &Device) -> f64 {
    let a = Tensor::randn(0f32, 1.0, (1024, 1024), dev).unwrap();
    let b = Tensor::randn(0f32, 1.0, (1024, 1024), dev).unwrap();
    let _ = a.matmul(&b).unwrap();
    let times: Vec<f64> = (0..7)
        .map(|_| {
            let t = Instant::now();
            std::hint::black_box(a.matmul(&b).unwrap());
            t.elapsed().as_secs_f64()
        })
        .collect();
    2.0 * 1024f64.powi(3) / median(times) / 1e9
}

/// Writes the small config as files for a whole `ttt-studio forward` process:
/// `model.safetensors` (random weights, official init), `config.json`, `inputs.safetensors`.
fn write_small(dir: &std::path::Path) {
    let dev = Device::Cpu;
    let mut cfg = config(256, 6, 256, 2);
    cfg.image_size = Some((128, 128));
    std::fs::create_dir_all(dir).unwrap();
    let sd = random_state_dict(&cfg, 1, &dev).unwrap();
    candle_core::safetensors::save(sd.tensors(), dir.join("model.safetensors")).unwrap();
    std::fs::write(dir.join("config.json"), serde_json::to_string_pretty(&cfg.to_json()).unwrap()).unwrap();
    let (views, h, w) = (8, 128, 128);
    let cams: Vec<ViewCamera> = (0..views).map(|i| camera(i, views, h, w)).collect();
    let k: Vec<f32> = cams.iter().flat_map(|c| c.fxfycxcy).collect();
    let m: Vec<f32> = cams.iter().flat_map(|c| c.c2w.iter().flatten().copied().collect::<Vec<_>>()).collect();
    let k = Tensor::from_vec(k, (1, views, 4), &dev).unwrap();
    let m = Tensor::from_vec(m, (1, views, 4, 4), &dev).unwrap();
    let tensors = std::collections::HashMap::from([
        ("image".to_string(), Tensor::rand(0f32, 1.0, (1, views, 3, h, w), &dev).unwrap()),
        ("fxfycxcy".to_string(), k.clone()),
        ("c2w".to_string(), m.clone()),
        ("virtual_fxfycxcy".to_string(), k),
        ("virtual_c2w".to_string(), m),
        ("virtual_input_indices".to_string(), Tensor::arange(0i64, views as i64, &dev).unwrap().unsqueeze(0).unwrap()),
    ]);
    candle_core::safetensors::save(&tensors, dir.join("inputs.safetensors")).unwrap();
    println!("wrote the small config's model.safetensors, config.json, inputs.safetensors to {}", dir.display());
}

fn main() {
    ttt_kernels::malloc::retain_freed_memory();
    ttt_model::threads::fix_thread_counts();
    if let Some(dir) = arg("--write-small") {
        return write_small(std::path::Path::new(&dir));
    }
    let runs: usize = arg("--runs").and_then(|s| s.parse().ok()).unwrap_or(5);
    let only = arg("--only");
    let dev = Device::Cpu;
    let gemm = gemm_gflops(&dev);
    println!("f32 GEMM 1024^3: {gemm:.1} GFLOP/s; {runs} runs each, medians");
    let mut rows = Vec::new();
    let mut official_bf16 = config(768, 24, 768, 4);
    official_bf16.ns_precision = ttt_model::NsPrecision::Bf16;
    let official_bf16_fw =
        ModelConfig { fast_weight_precision: ttt_model::FastWeightPrecision::Bf16, ..official_bf16.clone() };
    for (name, cfg, views, virt, h, w) in [
        ("small", config(256, 6, 256, 2), 8, 8, 128, 128),
        ("official", config(768, 24, 768, 4), 4, 4, 64, 112),
        ("official-bf16", official_bf16, 4, 4, 64, 112),
        ("official-bf16-fw", official_bf16_fw, 4, 4, 64, 112),
    ] {
        if only.as_deref().is_some_and(|o| o != name) {
            continue;
        }
        let sd = random_state_dict(&cfg, 1, &dev).unwrap();
        let model = TttLrm::from_state_dict(cfg.clone(), &sd, &dev).unwrap();
        let images = Tensor::rand(0f32, 1.0, (views, 3, h, w), &dev).unwrap();
        let cams: Vec<ViewCamera> = (0..views).map(|i| camera(i, views, h, w)).collect();
        let idx: Vec<usize> = (0..virt).map(|i| i % views).collect();
        let vcams: Vec<ViewCamera> = idx.iter().map(|&i| cams[i]).collect();
        let scene = SceneViews { images: &images, cameras: &cams, virtual_cameras: &vcams, virtual_indices: &idx };
        let _ = model.forward(&scene, Schedule::Full, &mut None).unwrap(); // warm-up
        reset_peak();
        let times: Vec<f64> = (0..runs)
            .map(|_| {
                let t = Instant::now();
                std::hint::black_box(model.forward(&scene, Schedule::Full, &mut None).unwrap());
                t.elapsed().as_secs_f64()
            })
            .collect();
        let secs = median(times);
        let n = (h / 8) * (w / 8);
        let tokens = (views + virt) * n;
        let f = cfg.forward_flops(views, virt, n).0;
        let peak = peak_rss_mib();
        println!(
            "{name:>8}: {:8.1} ms  {:9.0} tokens/s  {:6.1} GFLOP/s ({:4.1}% of GEMM)  peak RSS {} MiB  ({} tokens, {:.2} GFLOP)",
            secs * 1e3,
            tokens as f64 / secs,
            f / secs / 1e9,
            100.0 * f / secs / 1e9 / gemm,
            peak.map_or("?".into(), |p| format!("{p:.0}")),
            tokens,
            f / 1e9
        );
        rows.push(serde_json::json!({"config": name, "ms_median": secs * 1e3, "tokens": tokens, "tokens_per_s": tokens as f64 / secs, "gflop": f / 1e9, "gflops": f / secs / 1e9, "share_of_gemm": f / secs / 1e9 / gemm, "peak_rss_mib": peak}));
    }
    let root = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../..");
    let out = root.join(arg("--out").unwrap_or_else(|| "target/bench-forward.json".into()));
    let doc = serde_json::json!({"gemm_gflops": gemm, "runs": runs, "threads": std::thread::available_parallelism().map(|n| n.get()).unwrap_or(1), "results": rows});
    std::fs::write(&out, serde_json::to_string_pretty(&doc).unwrap()).unwrap();
    println!("wrote {}", out.display());
}
