//! Streaming cost per chunk: what the workbench's Play does, chunk after
//! chunk, for both merge policies, with the bundled model's shape (d 64,
//! 4 layers, 96x64 images) and random weights (official init).
//!
//!     cargo bench -p ttt-recon --bench stream -- [--views 32] [--chunk 4] [--runs 3] [--out FILE]
//!
//! Causal mode: each chunk updates the fast weights once, so the update cost
//! is flat; Regenerate then decodes every virtual view so far (grows with the
//! views), Predict&Merge only the chunk's (flat). Reports the median latency
//! of each chunk over the runs, the fast-weight state size, and the ratio of
//! the last chunk's latency to the first's.

use std::sync::Arc;
use std::time::Instant;

use candle_core::{Device, Tensor};
use ttt_model::random_init::random_state_dict;
use ttt_model::stream::StreamMode;
use ttt_model::{MergePolicy, ModelConfig, StreamSession, TttLrm, ViewCamera};

mod support;

use support::{arg, camera, median};

fn main() -> candle_core::Result<()> {
    ttt_kernels::malloc::retain_freed_memory();
    ttt_model::threads::fix_thread_counts();
    let views: usize = arg("--views").and_then(|v| v.parse().ok()).unwrap_or(32);
    let chunk: usize = arg("--chunk").and_then(|v| v.parse().ok()).unwrap_or(4).max(1);
    let runs: usize = arg("--runs").and_then(|v| v.parse().ok()).unwrap_or(3).max(1);
    let dev = Device::Cpu;
    // The bundled tttlrm-small's shape (app/src/train_command.rs small_config).
    let mut cfg = ModelConfig::new(64, 4, 32, 64, 2);
    cfg.image_size = Some((64, 96));
    let (h, w) = (64, 96);
    let model = Arc::new(
        TttLrm::from_state_dict(cfg.clone(), &random_state_dict(&cfg, 0, &dev)?, &dev)
            .map_err(candle_core::Error::wrap)?,
    );
    let images = Tensor::rand(0f32, 1.0, (views, 3, h, w), &dev)?;
    let cams: Vec<ViewCamera> = (0..views).map(|i| camera(i, views, h, w)).collect();
    let mut report = serde_json::Map::new();
    println!("{views} views at {w}x{h}, {chunk} per chunk, medians of {runs} runs");
    for (name, policy) in [("regenerate", MergePolicy::Regenerate), ("predict_merge", MergePolicy::PredictMerge)] {
        let chunks = views.div_ceil(chunk);
        let mut seconds = vec![Vec::new(); chunks];
        let mut state_bytes = 0;
        for _ in 0..runs {
            let mut s = StreamSession::new(model.clone(), h, w, policy, StreamMode::Causal)?;
            for (c, start) in (0..views).step_by(chunk).enumerate() {
                let end = (start + chunk).min(views);
                let vv: Vec<(ViewCamera, usize)> = (start..end).map(|i| (cams[i], i - start)).collect();
                let t = Instant::now();
                let r = s.push(&images.narrow(0, start, end - start)?, &cams[start..end], &vv)?;
                seconds[c].push(t.elapsed().as_secs_f64());
                state_bytes = r.state_bytes;
            }
        }
        let med: Vec<f64> = seconds.into_iter().map(median).collect();
        let ratio = med[med.len() - 1] / med[0];
        println!("{name:>14}: first chunk {:.1} ms, last chunk {:.1} ms (x{ratio:.2}), fast-weight state {state_bytes} bytes", 1e3 * med[0], 1e3 * med[med.len() - 1]);
        println!(
            "{:>14}  per chunk (ms): {}",
            "",
            med.iter().map(|s| format!("{:.1}", 1e3 * s)).collect::<Vec<_>>().join(" ")
        );
        report.insert(
            name.into(),
            serde_json::json!({ "chunk_seconds": med, "last_over_first": ratio, "state_bytes": state_bytes }),
        );
    }
    report.insert("setup".into(), serde_json::json!({ "views": views, "chunk": chunk, "runs": runs, "width": w, "height": h, "model": "d64, 4 layers, random init" }));
    if let Some(out) = arg("--out") {
        // Relative to the workspace root, like the other benches (cargo runs benches in the package folder).
        let out = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../..").join(out);
        std::fs::write(&out, serde_json::to_string_pretty(&serde_json::Value::Object(report)).unwrap_or_default())
            .map_err(candle_core::Error::wrap)?;
        println!("wrote {}", out.display());
    }
    Ok(())
}
